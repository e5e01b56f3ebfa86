//! `kitpick robot check spot://HOST`: the first thing to run on a new
//! robot (read-only: nothing moves), and the Spot connection options that
//! `kitpick run --robot spot://…` shares with it.

use clap::{Args, Subcommand, ValueEnum};
use kitpick_spot::{EstopMode, SpotConfig, SpotUrl};
use std::path::PathBuf;
use std::process::ExitCode;

use crate::error::CliError;

/// Environment variable holding the robot user's password.
pub const PASSWORD_ENV: &str = "KITPICK_SPOT_PASSWORD";

/// How kitpick logs in to a Spot.
#[derive(Args, Clone, Debug)]
pub struct SpotArgs {
    /// The robot's CA certificate (PEM): Boston Dynamics' root CA for a real
    /// Spot (from your SDK), the `ca.pem` that `kitpick sim serve` writes for the simulator.
    #[arg(long, value_name = "FILE")]
    pub ca: Option<PathBuf>,
    /// Robot user name (the password is read from $KITPICK_SPOT_PASSWORD, never from the command line).
    #[arg(long, value_name = "NAME", default_value = "user")]
    pub user: String,
    /// Take the lease from whoever holds it (else a held lease refuses the run, exit 3).
    #[arg(long)]
    pub take_lease: bool,
    /// Who keeps the E-Stop: kitpick registers its own endpoint (`self`), or
    /// the site runs an E-Stop client of its own (`external`).
    #[arg(long, value_enum, default_value = "self", value_name = "WHO")]
    pub estop: EstopArg,
    /// Timeout of kitpick's E-Stop endpoint, seconds (the robot cuts its
    /// motors when kitpick has not checked in for this long).
    #[arg(long, default_value_t = 9.0, value_name = "S")]
    pub estop_timeout: f64,
    /// Sit the robot down and power it off when the run ends or is interrupted.
    #[arg(long)]
    pub sit_on_exit: bool,
}

/// `--estop`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum EstopArg {
    /// kitpick's own E-Stop endpoint.
    #[value(name = "self")]
    SelfManaged,
    /// An E-Stop client the site runs.
    External,
}

impl SpotArgs {
    /// The driver's configuration for `url`; bad arguments are exit 2.
    pub fn config(&self, url: &str) -> Result<SpotConfig, CliError> {
        let url: SpotUrl = url
            .parse()
            .map_err(|e: kitpick_spot::url::UrlError| CliError::BadInput(e.to_string()))?;
        let ca = self
            .ca
            .as_ref()
            .ok_or_else(|| CliError::BadInput(format!("--ca FILE is required to trust {url}")))?;
        let ca_pem = std::fs::read_to_string(ca)
            .map_err(|e| CliError::BadInput(format!("{}: {e}", ca.display())))?;
        if !ca_pem.contains("BEGIN CERTIFICATE") {
            return Err(CliError::BadInput(format!(
                "{}: not a PEM certificate",
                ca.display()
            )));
        }
        if !(self.estop_timeout.is_finite()
            && self.estop_timeout >= 0.3
            && self.estop_timeout <= 60.0)
        {
            return Err(CliError::BadInput(format!(
                "--estop-timeout {} must be between 0.3 and 60 seconds",
                self.estop_timeout
            )));
        }
        let password = std::env::var(PASSWORD_ENV).map_err(|_| {
            CliError::BadInput(format!("set the robot user's password in ${PASSWORD_ENV}"))
        })?;
        Ok(SpotConfig {
            url,
            ca_pem,
            user: self.user.clone(),
            password,
            client_name: format!("kitpick-{}", std::process::id()),
            take_lease: self.take_lease,
            estop: match self.estop {
                EstopArg::SelfManaged => EstopMode::SelfManaged {
                    timeout: self.estop_timeout,
                },
                EstopArg::External => EstopMode::External,
            },
        })
    }
}

/// Arguments of `kitpick robot`.
#[derive(Args)]
pub struct RobotArgs {
    #[command(subcommand)]
    what: RobotCommand,
}

#[derive(Subcommand)]
enum RobotCommand {
    /// Log in, read the directory, sync clocks, read the state and take one
    /// image from each camera, and print what was found. Moves nothing (no
    /// lease, no E-Stop, no power). Exit codes: 0 all answered, 2 bad
    /// arguments, 3 the robot refused or could not be reached.
    Check(CheckArgs),
}

#[derive(Args)]
struct CheckArgs {
    /// The robot: spot://HOST[:PORT] (port 443 when not given).
    #[arg(value_name = "URL")]
    url: String,
    #[command(flatten)]
    spot: SpotArgs,
}

/// Runs `kitpick robot`.
pub fn run(a: RobotArgs) -> Result<ExitCode, CliError> {
    match a.what {
        RobotCommand::Check(c) => check(c),
    }
}

fn check(a: CheckArgs) -> Result<ExitCode, CliError> {
    let config = a.spot.config(&a.url)?;
    let r = kitpick_spot::SpotRobot::check(&config)
        .map_err(|e| CliError::Robot(format!("{}: {e}", config.url)))?;
    outln!("robot {} at {}", r.robot_id, config.url);
    outln!(
        "clock: robot − this host = {:+.3} s (round trip {:.1} ms)",
        r.clock_skew,
        r.round_trip * 1e3
    );
    outln!("{}", r.power);
    outln!("services:");
    for (name, authority) in &r.services {
        outln!("  {name:<24} {authority}");
    }
    outln!("cameras:");
    let mut failed = 0;
    for (name, cols, rows, k, depth_scale, outcome) in &r.cameras {
        let depth = if *depth_scale > 0.0 {
            format!(", depth scale {depth_scale}")
        } else {
            String::new()
        };
        outln!(
            "  {name:<26} {cols}×{rows}  fx {:.1} fy {:.1} cx {:.1} cy {:.1}{depth}  — {outcome}",
            k[0],
            k[1],
            k[2],
            k[3]
        );
        if !outcome.starts_with("ok") {
            failed += 1;
        }
    }
    if failed > 0 {
        return Err(CliError::Robot(format!("{failed} camera(s) gave no image")));
    }
    Ok(ExitCode::SUCCESS)
}
