//! `kitpick sim serve --spot ADDR`: the warehouse simulator served as a
//! Boston Dynamics Spot over Spot's gRPC API, for the official Spot SDK,
//! spot_ros2 or `kitpick run --robot spot://…`.

use clap::Args;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// Environment variable holding the served robot's password.
pub const PASSWORD_ENV: &str = "KITPICK_SPOT_PASSWORD";

/// Arguments of `kitpick sim serve`.
#[derive(Args)]
#[command(
    after_help = "The password is read from the environment variable KITPICK_SPOT_PASSWORD \
(default `kitpick` when unset), never from the command line.\n\n\
Try it with the Spot SDK:\n  kitpick sim serve --spot 127.0.0.1:50051 --tls-dir /tmp/spot\n  \
python: sdk = bosdyn.client.create_standard_sdk('me'); sdk.load_robot_cert('/tmp/spot/ca.pem')\n          \
robot = sdk.create_robot('127.0.0.1'); robot.update_secure_channel_port(50051)\n          \
robot.authenticate('user', 'kitpick')"
)]
pub struct ServeArgs {
    /// Serve Spot's gRPC API on this address (port 0 picks a free port).
    #[arg(long, value_name = "ADDR")]
    spot: SocketAddr,
    /// Scenario file (TOML); the built-in default when not given.
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Seed of the world's variation and the sensor noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Simulated seconds per wall-clock second (the served robot clock runs this much faster).
    #[arg(long, default_value_t = 1.0, value_name = "X")]
    time_scale: f64,
    /// Folder for the test CA certificate `ca.pem` (and the server's certificate);
    /// a new temporary folder, printed, when not given.
    #[arg(long, value_name = "DIR")]
    tls_dir: Option<PathBuf>,
    /// User name clients log in with.
    #[arg(long, default_value = "user", value_name = "NAME")]
    user: String,
    /// Write the bound port to this file once the server accepts connections.
    #[arg(long, value_name = "FILE")]
    port_file: Option<PathBuf>,
    /// Robot clock minus this host's clock, seconds (a robot whose clock is off).
    #[arg(long, default_value_t = 0.0, value_name = "S")]
    clock_skew: f64,
    /// A lease unused for this long (seconds, wall clock) may be acquired by another client.
    #[arg(long, default_value_t = 5.0, value_name = "S")]
    lease_timeout: f64,
    /// Tests only: append the simulator's ground truth at every full hand
    /// depth capture to FILE (JSON lines).
    #[arg(long, value_name = "FILE", hide = true)]
    truth_log: Option<PathBuf>,
    /// Lifetime of a user token, seconds (a real Spot's: 12 hours).
    #[arg(long, default_value_t = 12.0 * 3600.0, value_name = "S")]
    token_lifetime: f64,
}

fn positive(name: &str, v: f64) -> Result<Duration, String> {
    if v.is_finite() && v > 0.0 && v < 1e9 {
        Ok(Duration::from_secs_f64(v))
    } else {
        Err(format!("--{name} {v} must be a positive number of seconds"))
    }
}

/// Runs `kitpick sim serve`.
pub fn run(a: ServeArgs) -> ExitCode {
    let fail = |m: String| {
        errln!("kitpick sim serve: {m}");
        ExitCode::from(2)
    };
    let scenario = match crate::sim_cmd::load_scenario(a.scenario.as_deref()) {
        Ok(s) => s,
        Err(e) => return fail(e.to_string()),
    };
    let (lease_stale_after, token_lifetime) = match (
        positive("lease-timeout", a.lease_timeout),
        positive("token-lifetime", a.token_lifetime),
    ) {
        (Ok(l), Ok(t)) => (l, t),
        (Err(e), _) | (_, Err(e)) => return fail(e),
    };
    let tls_dir = match a.tls_dir {
        Some(d) => d,
        // Printed with the address once serving.
        None => std::env::temp_dir().join(format!("kitpick-spot-{}", std::process::id())),
    };
    if !(a.time_scale.is_finite() && a.time_scale > 0.0 && a.time_scale <= 1000.0) {
        return fail(format!(
            "--time-scale {} must be in (0, 1000]",
            a.time_scale
        ));
    }
    if !a.clock_skew.is_finite() {
        return fail(format!(
            "--clock-skew {} must be a number of seconds",
            a.clock_skew
        ));
    }
    let password = std::env::var(PASSWORD_ENV).unwrap_or_else(|_| "kitpick".into());
    let config = kitpick_spot_sim::ServeConfig {
        addr: a.spot,
        scenario,
        seed: a.seed,
        time_scale: a.time_scale,
        clock_skew: a.clock_skew,
        credentials: kitpick_spot_sim::Credentials {
            user: a.user,
            password,
            token_lifetime,
        },
        tls_dir,
        lease_stale_after,
        truth_log: a.truth_log,
    };
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => return fail(format!("cannot start the async runtime: {e}")),
    };
    runtime.block_on(async move {
        let mut running = match kitpick_spot_sim::start(config).await {
            Ok(r) => r,
            Err(e) => return fail(e.to_string()),
        };
        if let Some(p) = &a.port_file {
            if let Err(e) = std::fs::write(p, format!("{}\n", running.addr.port())) {
                return fail(format!("{}: {e}", p.display()));
            }
        }
        outln!(
            "serving simulated Spot {} on {} (CA certificate {})",
            running.robot_id,
            running.addr,
            running.ca_path.display()
        );
        use std::io::Write;
        let _ = std::io::stdout().flush();
        let stopped = tokio::select! {
            _ = stop_signal() => true,
            r = running.wait() => {
                if let Err(e) = r {
                    return fail(e.to_string());
                }
                false
            }
        };
        if stopped {
            if let Err(e) = running.shutdown().await {
                return fail(e.to_string());
            }
            errln!("kitpick sim serve: stopped");
        }
        ExitCode::SUCCESS
    })
}

/// SIGINT or SIGTERM.
async fn stop_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match (
            signal(SignalKind::interrupt()),
            signal(SignalKind::terminate()),
        ) {
            (Ok(mut int), Ok(mut term)) => {
                tokio::select! {
                    _ = int.recv() => {}
                    _ = term.recv() => {}
                }
            }
            _ => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}
