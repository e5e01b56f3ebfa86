//! A kit in the simulated warehouse, end to end: the world built from a
//! scenario and a seed (with named faults injected, and after a restart made
//! to look as the journal says), the mission run over it. What `kitpick
//! demo`, `kitpick run` and the evaluation run. Built with the `sim` feature.

use crate::sim_site::site_from_world;
use crate::{
    KitOutcome, LineProgress, Mission, MissionConfig, MissionError, Order, OrderProgress, SiteMap,
};
use kitpick_journal::{Journal, Record};
use kitpick_robot::CameraId;
use kitpick_safety::{PersonDetector, SafetyConfig, SafetyMonitor};
use kitpick_sim::motion_truth::{MotionWatch, NearMotionSummary};
use kitpick_sim::{Scenario, SimDriver, World};

/// Why a simulated kit could not run.
#[derive(Debug, thiserror::Error)]
pub enum SimRunError {
    /// The order cannot be done in this world (nothing moved).
    #[error("{}", .0.join("; "))]
    InvalidOrder(Vec<String>),
    /// A fault name or count that does not exist.
    #[error("{0}")]
    Fault(String),
    /// The mission ended early (storage, interruption, robot fault).
    #[error(transparent)]
    Mission(#[from] MissionError),
}

/// Applies named faults to the simulator (for fault tests and demonstrations).
pub fn apply_faults(
    driver: &mut SimDriver,
    faults: &[String],
    order: &Order,
    site: &SiteMap,
) -> Result<(), SimRunError> {
    for f in faults {
        match f.as_str() {
            "slip" => driver.robot.inject_slip = true,
            n if n == "hide-marker" || n.starts_with("hide-marker:") => {
                // The first line's location marker is covered in the first
                // hand image (hide-marker:N: N images) that would show it.
                let images = match n.strip_prefix("hide-marker:") {
                    None => 1,
                    Some(k) => k.parse().map_err(|_| {
                        SimRunError::Fault(format!("--fault {n}: the number of images must be a whole number"))
                    })?,
                };
                let l = &order.lines[0];
                let id = site
                    .rack(&l.rack)
                    .map(|r| r.location_marker(l.row, l.column))
                    .ok_or_else(|| SimRunError::Fault("--fault hide-marker: the first line's rack is unknown".into()))?;
                driver.faults.hidden_markers.push((id, images));
            }
            "localization" => driver.faults.corrupt_hand_depth = 1,
            // N broken hand depth frames in a row (2: the line's localization fails with its retry).
            n if n.starts_with("localization:") => {
                driver.faults.corrupt_hand_depth = n["localization:".len()..]
                    .parse()
                    .map_err(|_| SimRunError::Fault(format!("--fault {n}: the number of broken frames must be a whole number")))?;
            }
            "person" => {
                // Someone stands 1.2 m in front of the first rack for 30 s, from 5 s on.
                let r = &site.racks[0];
                let [x, y, yaw] = r.pose;
                let (nx, ny) = (yaw.sin(), -yaw.cos());
                driver.world.add_standing_person(
                    x + nx * 1.9 + 0.6 * yaw.cos(),
                    y + ny * 1.9 + 0.6 * yaw.sin(),
                    5.0,
                    35.0,
                );
            }
            "stale-camera" => driver.faults.stale_camera = Some((CameraId::Back, 10.0, 14.0)),
            // The trolley marker covered all along: found from depth (without
            // that, the first place fails with the container held and later
            // lines fail at the trolley before they pick).
            "cover-trolley" => driver.faults.covered_markers.push((
                site.trolley.marker_id,
                0.0,
                f64::INFINITY,
            )),
            other => {
                return Err(SimRunError::Fault(format!(
                "unknown fault {other:?} (slip, hide-marker, hide-marker:N, localization, localization:N, person, stale-camera, cover-trolley, storage:N, evidence-storage:N)"
            )))
            }
        }
    }
    driver.apply_faults();
    Ok(())
}

/// A kit run: the outcome (for `demo`, `run` and the evaluation).
pub struct KitRun {
    /// The outcome.
    pub outcome: KitOutcome,
    /// Frames the simulator rendered.
    pub frames: u64,
    /// Protective stops with nobody within the protective distance (simulator ground truth).
    pub needless_stops: u32,
    /// Commanded motion with a person within the protective distance
    /// (simulator ground truth): what the safety layer let happen.
    pub near_motion: NearMotionSummary,
}

/// How long the robot may move under a command with a person inside the
/// protective distance before that counts as late, seconds: the time from
/// one safety check to the next (the mission checks on its ticks), plus a
/// simulation step for where in it the person came in.
pub fn late_after_s(safety: &SafetyConfig, mission: &MissionConfig) -> f64 {
    // The mission checks at its first tick a period after the last check.
    let ticks = (safety.check_period / mission.tick - 1e-9).ceil().max(1.0);
    ticks * mission.tick + kitpick_sim::driver::STEP
}

/// What kit to run, and how.
pub struct KitSpec<'a> {
    /// The warehouse.
    pub scenario: &'a Scenario,
    /// The order (default: every registered container).
    pub order: Option<&'a Order>,
    /// Seed of the world and all noise.
    pub seed: u64,
    /// Faults to inject.
    pub faults: &'a [String],
    /// Mission settings.
    pub mission: MissionConfig,
    /// Safety settings.
    pub safety: SafetyConfig,
    /// The safety layer's person detector.
    pub detector: Box<dyn PersonDetector>,
}

/// A simulated world ready for an order: the robot's driver, the site map
/// it is given and the order (defaulted and validated).
pub struct KitWorld {
    /// The simulated robot and world.
    pub driver: SimDriver,
    /// The site map.
    pub site: SiteMap,
    /// The order.
    pub order: Order,
}

/// Builds the world of a kit: seeded, with its faults; with `resume` (the
/// order's journal records) the world is made to look as the journal says it
/// is after a restart (placed containers on their slots, a picked one in the
/// gripper).
pub fn kit_world(spec: &KitSpec, resume: Option<&[Record]>) -> Result<KitWorld, SimRunError> {
    let world = World::new(spec.scenario, spec.seed);
    let site = site_from_world(&world);
    let order = spec
        .order
        .cloned()
        .unwrap_or_else(|| Order::default_for(&site, &format!("KIT-{:04}", spec.seed)));
    order.validate(&site).map_err(SimRunError::InvalidOrder)?;
    let mut driver = SimDriver::new(world, spec.seed);
    apply_faults(&mut driver, spec.faults, &order, &site)?;
    if let Some(records) = resume {
        let prog = OrderProgress::from_records(records);
        for (i, l) in order.lines.iter().enumerate() {
            let n = i as u32 + 1;
            match prog.line(n) {
                LineProgress::Placed => {
                    driver.restore_placed(&l.container, l.slot[0], l.slot[1]);
                }
                LineProgress::Done if prog.outcome(n).is_some_and(|o| o.ok) => {
                    driver.restore_placed(&l.container, l.slot[0], l.slot[1]);
                }
                LineProgress::Picked => {
                    driver.restore_held(&l.container);
                }
                _ => {}
            }
        }
    }
    Ok(KitWorld {
        driver,
        site,
        order,
    })
}

/// What a run reports to and listens to besides the journal.
#[derive(Default)]
pub struct RunHooks<'a> {
    /// Called with a one-line description of every step.
    pub progress: Option<&'a mut dyn FnMut(&str)>,
    /// Set (by the SIGINT handler) to stop the run.
    pub interrupt: Option<&'a std::sync::atomic::AtomicBool>,
    /// Shown what the mission does (a recording, a live view).
    pub observer: Option<&'a mut dyn crate::Observer>,
}

/// Runs (or, with `resume`, continues) the order on a world as it stands.
pub fn run_mission(
    kit: &mut KitWorld,
    mission: MissionConfig,
    safety: SafetyConfig,
    detector: Box<dyn PersonDetector>,
    journal: Option<&mut Journal>,
    resume: Option<&[Record]>,
    hooks: RunHooks,
) -> Result<KitOutcome, MissionError> {
    let RunHooks {
        mut progress,
        interrupt,
        observer,
    } = hooks;
    let monitor = SafetyMonitor::new(safety, detector);
    let mut m = Mission::new(&mut kit.driver, &kit.site, mission, journal, monitor)?;
    if let Some(p) = progress.as_mut() {
        m.on_progress(|s| p(s));
    }
    if let Some(flag) = interrupt {
        m.on_interrupt(flag);
    }
    if let Some(o) = observer {
        m.observe_with(o);
    }
    m.run(&kit.order, resume)
}

/// Runs the order in a fresh simulated world (journal optional); with
/// `resume` (the order's journal records) it continues an interrupted run.
pub fn run_kit(
    spec: KitSpec,
    journal: Option<&mut Journal>,
    resume: Option<&[Record]>,
    hooks: RunHooks,
) -> Result<KitRun, SimRunError> {
    let protective = spec.safety.protective_distance;
    let late = late_after_s(&spec.safety, &spec.mission);
    let mut kit = kit_world(&spec, resume)?;
    kit.driver.motion_watch = Some(MotionWatch::new(protective));
    let outcome = run_mission(
        &mut kit,
        spec.mission,
        spec.safety,
        spec.detector,
        journal,
        resume,
        hooks,
    )?;
    let needless_stops = kitpick_sim::driver::needless_stops(
        &kit.driver.stop_log,
        &outcome.stop_times_s,
        protective,
    );
    Ok(KitRun {
        outcome,
        frames: kit.driver.frames_rendered,
        needless_stops,
        near_motion: kit
            .driver
            .motion_watch
            .as_ref()
            .map(|w| NearMotionSummary::of(&w.motions(), late))
            .unwrap_or_default(),
    })
}
