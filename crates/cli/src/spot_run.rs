//! `kitpick run --robot spot://HOST …`: the kitting order on a Spot (or on
//! `kitpick sim serve --spot`) through the Spot driver. There is no
//! simulated world on this side: the site comes from the site file.

use std::path::Path;
use std::process::ExitCode;

use kitpick_journal::Journal;
use kitpick_mission::{Mission, Order, OrderProgress, SiteMap};
use kitpick_robot::Robot;
use kitpick_safety::{SafetyConfig, SafetyMonitor};

use crate::demo_cmd::DemoArgs;
use crate::error::CliError;

fn read(path: &Path) -> Result<String, CliError> {
    std::fs::read_to_string(path)
        .map_err(|e| CliError::BadInput(format!("{}: {e}", path.display())))
}

/// Runs the order on the robot at `url`.
pub fn run(a: DemoArgs, url: &str) -> Result<ExitCode, CliError> {
    let site_path = a
        .site
        .as_ref()
        .ok_or_else(|| CliError::BadInput("--robot spot://… needs --site FILE (kitpick sim scenario --site-of SCENARIO writes one)".into()))?;
    let site = SiteMap::from_toml(&read(site_path)?)
        .map_err(|e| CliError::BadInput(format!("{}: {e}", site_path.display())))?;
    let order_path = a
        .order
        .as_ref()
        .ok_or_else(|| CliError::BadInput("--robot spot://… needs --order FILE".into()))?;
    let order = Order::parse(&read(order_path)?)
        .map_err(|e| CliError::BadInput(format!("{}: {e}", order_path.display())))?;
    order
        .validate(&site)
        .map_err(|e| CliError::BadInput(format!("{}: {}", order_path.display(), e.join("; "))))?;
    if !a.fault.is_empty() {
        return Err(CliError::BadInput(
            "--fault injects simulator faults; it does not apply to a robot".into(),
        ));
    }
    if !(a.protective_distance.is_finite() && a.protective_distance > 0.0) {
        return Err(CliError::BadInput(format!(
            "--protective-distance {} must be a positive number of metres",
            a.protective_distance
        )));
    }
    let detector = crate::demo_cmd::person_detector(a.person_model.as_deref())?;
    let cfg = crate::demo_cmd::mission_config(&a)?;
    let config = a.spot.config(url)?;
    let key = crate::keys::signing_key(a.signing_key.as_deref(), &a.out)?;
    std::fs::create_dir_all(&a.out)
        .map_err(|e| CliError::Output(format!("{}: {e}", a.out.display())))?;
    let jpath = a.out.join("journal.sqlite");

    // The robot, started up to standing with the arm out.
    if !a.quiet {
        outln!("connecting to {} …", config.url);
    }
    let mut robot = kitpick_spot::SpotRobot::connect(&config)
        .map_err(|e| CliError::Robot(format!("{}: {e}", config.url)))?;
    let mut journal = Journal::open(&jpath, &robot.id())?;
    journal.sign_with(key);
    let previous = journal.records(Some(&order.order_id))?;
    let resume = match (a.resume, previous.is_empty()) {
        (false, false) => {
            let _ = robot.close(a.spot.sit_on_exit);
            return Err(CliError::BadInput(format!(
                "{} already holds order {}; continue it with --resume, or use another --out",
                jpath.display(),
                order.order_id
            )));
        }
        (true, false) => Some(previous),
        _ => None,
    };
    if resume
        .as_ref()
        .is_some_and(|r| OrderProgress::from_records(r).finished())
    {
        let _ = robot.close(a.spot.sit_on_exit);
        outln!(
            "order {} is already finished in {}",
            order.order_id,
            jpath.display()
        );
        return crate::demo_cmd::report_and_exit(&a.out, &jpath, &order.order_id, Some(&site));
    }
    let safety = SafetyConfig {
        protective_distance: a.protective_distance,
        ..SafetyConfig::default()
    };
    let interrupt = crate::interrupt::install();
    let quiet = a.quiet;
    let t0 = std::time::Instant::now();
    let say = |s: &str| {
        if !quiet {
            outln!("{s}");
        }
    };
    #[cfg(feature = "record")]
    let mut recorder = a.watch.open()?;
    let outcome = {
        let monitor = SafetyMonitor::new(safety, detector);
        let mut m = Mission::new(&mut robot, &site, cfg, Some(&mut journal), monitor)?;
        m.on_progress(say);
        m.on_interrupt(interrupt);
        #[cfg(feature = "record")]
        if let Some(r) = recorder.as_mut() {
            m.observe_with(r);
        }
        m.run(&order, resume.as_deref())
    };
    #[cfg(feature = "record")]
    let recorded = crate::watch::close(recorder);
    let fault = robot.fault();
    let closed = robot.close(a.spot.sit_on_exit);
    let outcome = outcome?;
    #[cfg(feature = "record")]
    recorded?;
    if let Some(f) = fault {
        errln!("kitpick run: robot fault during the run: {f}");
    }
    if let Err(e) = closed {
        errln!("kitpick run: while handing the robot back: {e}");
    }
    outln!(
        "order {}: {}/{} containers placed, {} retries, {} safety stops; {:.0} s on the robot clock in {:.1} s",
        outcome.order_id,
        outcome.lines.iter().filter(|l| l.ok).count(),
        outcome.lines.len(),
        outcome.lines.iter().map(|l| l.retries).sum::<u32>(),
        outcome.safety_stops,
        outcome.end_time_s,
        t0.elapsed().as_secs_f64()
    );
    crate::demo_cmd::report_and_exit(&a.out, &jpath, &order.order_id, Some(&site))
}
