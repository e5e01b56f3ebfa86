//! `kitpick demo` and `kitpick run`: a kitting order end to end against the
//! simulated warehouse, with the journal, the evidence and a report.

use crate::error::{CliError, EXIT_FAILED};
use clap::Args;
use kitpick_journal::{Journal, StorageFault};
pub use kitpick_mission::sim_run::{run_kit, KitSpec, RunHooks};
pub use kitpick_mission::sim_site::site_from_world;
use kitpick_mission::{Event, MissionConfig, OnFailure, Order, OrderProgress, SiteMap};
use kitpick_safety::{DepthPersonDetector, SafetyConfig};
use kitpick_sim::World;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Arguments of `kitpick demo` / `kitpick run`.
#[derive(Args, Clone)]
pub struct DemoArgs {
    /// Scenario file (TOML); the built-in default when not given.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Order file (TOML or JSON); default: every registered container, in slot order.
    #[arg(long, value_name = "FILE")]
    pub order: Option<PathBuf>,
    /// Seed of the world's variation and all noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Run the evaluation's kit of this seed in this world (`kitpick eval
    /// kitting --world W` kit with seed N replays as `--world W --seed N`):
    /// the scenario's tier set to W and the kit's variation of container
    /// sizes and people applied. Without it the scenario runs as written.
    #[arg(long, value_enum, value_name = "WORLD")]
    pub world: Option<WorldArg>,
    /// Output folder: journal.sqlite, evidence/, report.html.
    #[arg(long, value_name = "DIR", default_value = "kitpick-demo")]
    pub out: PathBuf,
    /// Continue the order recorded in DIR/journal.sqlite after an interruption.
    #[arg(long)]
    pub resume: bool,
    /// Protective distance of the safety layer, metres.
    #[arg(long, default_value_t = 2.0)]
    pub protective_distance: f64,
    /// Inject faults (repeatable): slip, hide-marker (the first line's
    /// location marker covered in one hand image; hide-marker:N in N), localization (one
    /// broken hand depth frame; localization:N for N in a row), person,
    /// stale-camera, cover-trolley (the trolley marker covered: the trolley
    /// is found from depth; with `trolley_from_depth = false` the first
    /// place fails holding the container, which goes back to its shelf
    /// location, and later lines look at the trolley first and pick nothing);
    /// storage:N (every journal record after the N-th of this
    /// run fails, as on a full disk), evidence-storage:N (the same for
    /// evidence files).
    #[arg(long, value_name = "FAULT")]
    pub fault: Vec<String>,
    /// No progress output (only the summary).
    #[arg(long)]
    pub quiet: bool,
    /// Person detector model (YOLO-family ONNX, 640×640 input, class 0 =
    /// person) instead of the built-in depth detector; needs a build with
    /// `--features onnx`.
    #[arg(long, value_name = "FILE")]
    pub person_model: Option<PathBuf>,
    /// Do not store evidence files (faster; the journal still records every step).
    #[arg(long)]
    pub no_evidence: bool,
    /// The robot's Ed25519 signing key (32-byte file, created with mode 0600
    /// on first use), kept outside the output folder; every record is
    /// signed with it. Default: $XDG_CONFIG_HOME/kitpick/robot.key or
    /// ~/.config/kitpick/robot.key.
    #[arg(long, value_name = "FILE")]
    pub signing_key: Option<PathBuf>,
    /// After a line failed (after its retry): go on with the next line, or
    /// stop the order [default: continue, or the mission config's].
    #[arg(long, value_enum, value_name = "WHAT")]
    pub on_failure: Option<OnFailureArg>,
    /// Mission settings (TOML: the fields of `order_received`'s
    /// `mission_config`, e.g. `attempts = 2` and `[behaviour]`
    /// `navigation_timeout_s = 90.0`; every field defaulted).
    #[arg(long, value_name = "FILE")]
    pub mission_config: Option<PathBuf>,
    /// The robot: `sim` (the built-in simulator, the default) or a Spot,
    /// spot://HOST[:PORT] (then --site, --order and --ca are needed).
    #[arg(long, value_name = "ROBOT", default_value = "sim")]
    pub robot: String,
    /// Site file (TOML) for a robot without a simulated world; `kitpick sim
    /// scenario --site-of SCENARIO` writes the one a scenario implies.
    #[arg(long, value_name = "FILE")]
    pub site: Option<PathBuf>,
    /// How to log in to a Spot.
    #[cfg(feature = "spot")]
    #[command(flatten)]
    pub spot: crate::robot_cmd::SpotArgs,
    /// Recording and live view for Foxglove.
    #[cfg(feature = "record")]
    #[command(flatten)]
    pub watch: crate::watch::WatchArgs,
}

/// `--world`: which simulated world.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum WorldArg {
    /// The study's mock set-up.
    Nominal,
    /// What physical shelves add (tight, uneven, dark, glossy, labelled
    /// containers; worn, covered, tilted markers; harsh to dim light; people at the racks).
    Hard,
}

impl WorldArg {
    /// The scenario tier.
    pub fn tier(self) -> kitpick_sim::Tier {
        match self {
            WorldArg::Nominal => kitpick_sim::Tier::Nominal,
            WorldArg::Hard => kitpick_sim::Tier::Hard,
        }
    }
}

/// `scenario` as the evaluation's kit of `seed` in `world` sees it: its tier
/// set and the kit's variation applied.
pub fn kit_scenario(
    scenario: &kitpick_sim::Scenario,
    world: WorldArg,
    seed: u64,
) -> kitpick_sim::Scenario {
    let mut s = scenario.clone();
    s.randomize.tier = world.tier();
    kitpick_eval::varied_scenario(&s, seed)
}

/// `--on-failure`: what the mission does after a line failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum OnFailureArg {
    /// Go on with the next line (the kit is reported incomplete, exit 1).
    Continue,
    /// Stop the order after the failed line (exit 1).
    Stop,
}

/// The person detector: the built-in depth one, or a user's ONNX model.
pub fn person_detector(
    model: Option<&Path>,
) -> Result<Box<dyn kitpick_safety::PersonDetector>, CliError> {
    match model {
        None => Ok(Box::new(DepthPersonDetector::default())),
        #[cfg(feature = "onnx")]
        Some(p) => Ok(Box::new(kitpick_safety::onnx::OnnxPersonDetector::load(p, kitpick_safety::onnx::OnnxConfig::default()).map_err(CliError::BadInput)?)),
        #[cfg(not(feature = "onnx"))]
        Some(p) => Err(CliError::BadInput(format!("{}: this kitpick was built without ONNX support (cargo build --release --features onnx)", p.display()))),
    }
}

/// Splits the storage faults (`storage:N`, `evidence-storage:N`) from the
/// simulator's faults.
fn storage_faults(faults: &[String]) -> Result<(StorageFault, Vec<String>), CliError> {
    let mut storage = StorageFault::default();
    let mut rest = Vec::new();
    for f in faults {
        let count = |n: &str| {
            n.parse::<u64>().map_err(|_| {
                CliError::BadInput(format!(
                    "--fault {f}: the number of writes before the failure must be a whole number"
                ))
            })
        };
        if let Some(n) = f.strip_prefix("storage:") {
            storage.records_before_failure = Some(count(n)?);
        } else if let Some(n) = f.strip_prefix("evidence-storage:") {
            storage.evidence_before_failure = Some(count(n)?);
        } else {
            rest.push(f.clone());
        }
    }
    Ok((storage, rest))
}

/// `kitpick run`: as `demo`, with the scenario and the order required.
pub fn run_given(a: DemoArgs) -> Result<ExitCode, CliError> {
    if a.robot == "sim" && (a.scenario.is_none() || a.order.is_none()) {
        return Err(CliError::BadInput(
            "--scenario FILE and --order FILE are required (kitpick demo runs the defaults)".into(),
        ));
    }
    run(a)
}

/// The mission settings: `--mission-config FILE` (or the defaults) with
/// `--no-evidence` and `--on-failure` on top.
pub fn mission_config(a: &DemoArgs) -> Result<MissionConfig, CliError> {
    let mut cfg = match &a.mission_config {
        None => MissionConfig::default(),
        Some(p) => std::fs::read_to_string(p)
            .map_err(|e| e.to_string())
            .and_then(|t| toml::from_str::<MissionConfig>(&t).map_err(|e| e.to_string()))
            .map_err(|e| {
                CliError::BadInput(format!("{}: {}", p.display(), e.replace('\n', " ")))
            })?,
    };
    if a.no_evidence {
        cfg.evidence = false;
    }
    if let Some(f) = a.on_failure {
        cfg.on_failure = match f {
            OnFailureArg::Continue => OnFailure::Continue,
            OnFailureArg::Stop => OnFailure::Stop,
        };
    }
    Ok(cfg)
}

/// `kitpick demo` / `kitpick run`.
pub fn run(a: DemoArgs) -> Result<ExitCode, CliError> {
    if a.robot != "sim" {
        #[cfg(feature = "spot")]
        {
            let url = a.robot.clone();
            return crate::spot_run::run(a, &url);
        }
        #[cfg(not(feature = "spot"))]
        return Err(CliError::BadInput(format!(
            "--robot {}: this kitpick was built without the `spot` feature",
            a.robot
        )));
    }
    if a.site.is_some() {
        return Err(CliError::BadInput(
            "--site is for a robot without a simulated world (--robot spot://…); the simulator takes --scenario".into(),
        ));
    }
    let mut scenario = crate::sim_cmd::load_scenario(a.scenario.as_deref())
        .map_err(|e| CliError::BadInput(e.to_string()))?;
    if let Some(w) = a.world {
        scenario = kit_scenario(&scenario, w, a.seed);
    }
    let order = match &a.order {
        None => None,
        Some(p) => Some(
            std::fs::read_to_string(p)
                .map_err(|e| e.to_string())
                .and_then(|t| Order::parse(&t).map_err(|e| e.to_string()))
                .map_err(|e| CliError::BadInput(format!("{}: {e}", p.display())))?,
        ),
    };
    if !(a.protective_distance.is_finite() && a.protective_distance > 0.0) {
        return Err(CliError::BadInput(format!(
            "--protective-distance {} must be a positive number of metres",
            a.protective_distance
        )));
    }
    let (storage_fault, sim_faults) = storage_faults(&a.fault)?;
    let mission_config = mission_config(&a)?;
    // Validate before anything moves or is written.
    let site = site_from_world(&World::new(&scenario, a.seed));
    let order_id = order
        .as_ref()
        .map(|o| o.order_id.clone())
        .unwrap_or_else(|| format!("KIT-{:04}", a.seed));
    if let Some(o) = &order {
        if let Err(errs) = o.validate(&site) {
            return Err(CliError::BadInput(format!(
                "{}: {}",
                a.order
                    .as_ref()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default(),
                errs.join("; ")
            )));
        }
    }
    person_detector(a.person_model.as_deref())?;
    let key = crate::keys::signing_key(a.signing_key.as_deref(), &a.out)?;
    std::fs::create_dir_all(&a.out)
        .map_err(|e| CliError::Output(format!("{}: {e}", a.out.display())))?;
    let jpath = a.out.join("journal.sqlite");
    let mut journal = Journal::open(&jpath, &scenario.robot.id)?;
    journal.sign_with(key);
    let previous = journal.records(Some(&order_id))?;
    let resume = match (a.resume, previous.is_empty()) {
        (false, false) => {
            return Err(CliError::BadInput(format!(
                "{} already holds order {order_id}; continue it with --resume, or use another --out (or remove that folder)",
                jpath.display()
            )))
        }
        (true, true) => None, // nothing to resume: a fresh start
        (true, false) => Some(previous),
        (false, true) => None,
    };
    if resume
        .as_ref()
        .is_some_and(|r| OrderProgress::from_records(r).finished())
    {
        outln!(
            "order {order_id} is already finished in {}",
            jpath.display()
        );
        return report_and_exit(&a.out, &jpath, &order_id, Some(&site));
    }
    let t0 = std::time::Instant::now();
    let quiet = a.quiet;
    // A bar over the order's lines under the live line per step.
    let n_lines = order.as_ref().map(|o| o.lines.len()).unwrap_or_else(|| {
        site.containers
            .len()
            .min(site.trolley.rows * site.trolley.columns)
    });
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(n_lines as u64)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} lines  {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut say = |s: &str| {
        if !quiet {
            // Not a terminal (piped, logged): plain lines, no bar.
            if bar.is_hidden() {
                outln!("{s}");
            } else {
                bar.println(s);
            }
        }
        if s.starts_with("line ") && (s.contains("✓") || s.contains("✗")) {
            bar.inc(1);
        }
    };
    let cfg = mission_config;
    let safety = SafetyConfig {
        protective_distance: a.protective_distance,
        ..SafetyConfig::default()
    };
    let spec = KitSpec {
        scenario: &scenario,
        order: order.as_ref(),
        seed: a.seed,
        faults: &sim_faults,
        mission: cfg,
        safety,
        detector: person_detector(a.person_model.as_deref())?,
    };
    journal.inject_fault(storage_fault);
    #[cfg(feature = "record")]
    let mut recorder = a.watch.open()?;
    let interrupt = crate::interrupt::install();
    let run = run_kit(
        spec,
        Some(&mut journal),
        resume.as_deref(),
        RunHooks {
            progress: Some(&mut say),
            interrupt: Some(interrupt),
            #[cfg(feature = "record")]
            observer: recorder
                .as_mut()
                .map(|r| r as &mut dyn kitpick_mission::Observer),
            #[cfg(not(feature = "record"))]
            observer: None,
        },
    );
    bar.finish_and_clear();
    // The recording is finished even when the run ended early: it shows how.
    #[cfg(feature = "record")]
    crate::watch::close(recorder)?;
    let run = run?;
    let wall = t0.elapsed().as_secs_f64();
    let o = &run.outcome;
    outln!(
        "order {}: {}/{} containers placed, {} retries, {} safety stops ({} needless, {} late by the simulator's ground truth); {:.0} s simulated in {:.1} s ({} frames rendered)",
        o.order_id,
        o.lines.iter().filter(|l| l.ok).count(),
        o.lines.len(),
        o.lines.iter().map(|l| l.retries).sum::<u32>(),
        o.safety_stops,
        run.needless_stops,
        run.near_motion.late.len(),
        o.end_time_s,
        wall,
        run.frames
    );
    for m in &run.near_motion.late {
        outln!("  late stop {m}");
    }
    report_and_exit(&a.out, &jpath, &order_id, Some(&site))
}

/// Writes the kit report (the route drawn on `site`'s map when given),
/// prints where the journal and report are, and returns the run's exit code.
pub fn report_and_exit(
    out: &Path,
    jpath: &Path,
    order_id: &str,
    site: Option<&SiteMap>,
) -> Result<ExitCode, CliError> {
    let records = kitpick_journal::read(jpath, Some(order_id))?;
    let mut by_line = std::collections::BTreeMap::new();
    let mut order_lines = None;
    for (_, e) in kitpick_mission::event::events(&records) {
        match e.event {
            // The last outcome of a line counts (a line is only redone after a restart).
            Event::LineOutcome(o) => {
                by_line.insert(o.line, *o);
            }
            Event::OrderReceived(o) => order_lines = Some(o.order.lines.len()),
            _ => {}
        }
    }
    let outcomes: Vec<kitpick_mission::LineOutcome> = by_line.into_values().collect();
    let order_lines = order_lines.unwrap_or(outcomes.len());
    let complete = outcomes.len() == order_lines && outcomes.iter().all(|o| o.ok);
    let path = out.join("report.html");
    crate::report::write_kit_report(&path, order_id, &records, &outcomes, site)
        .map_err(|e| CliError::Output(format!("{}: {e}", path.display())))?;
    outln!(
        "journal {}  report {}  head {}",
        jpath.display(),
        out.join("report.html").display(),
        records.last().map(|r| r.hash.as_str()).unwrap_or("-")
    );
    Ok(if complete {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_FAILED)
    })
}

#[cfg(test)]
mod tests {
    //! No lost record: a journal store that fails after the N-th record (or
    //! evidence file) stops the run with a storage error; the same simulated
    //! robot, resumed with the journal, completes the kit with each line
    //! picked and placed once.

    use super::*;
    use kitpick_journal::Record;
    use kitpick_mission::sim_run::{kit_world, run_mission, KitWorld};
    use kitpick_mission::{KitOutcome, MissionError, Step, StepDetail, StepRecord};
    use kitpick_robot::Robot;
    use kitpick_sim::world::ContainerState;
    use kitpick_sim::Scenario;
    use std::sync::OnceLock;

    const SEED: u64 = 1;

    /// A fresh folder, removed when the test ends (a kit's evidence is
    /// hundreds of megabytes).
    fn tmpdir(name: &str) -> tempfile::TempDir {
        tempfile::Builder::new()
            .prefix(&format!("kitpick-storage-{name}-"))
            .tempdir()
            .unwrap()
    }

    fn scenario() -> &'static Scenario {
        static S: OnceLock<Scenario> = OnceLock::new();
        S.get_or_init(Scenario::default_scenario)
    }

    /// The default order's first, third and last lines: a first, a middle
    /// and a last line, as in the six-line kit, at half its cost per run
    /// (these tests run the kit about 30 times).
    fn order() -> &'static Order {
        static O: OnceLock<Order> = OnceLock::new();
        O.get_or_init(|| {
            let site = site_from_world(&World::new(scenario(), SEED));
            let mut o = Order::default_for(&site, "KIT-STORAGE");
            let last = o.lines.len() - 1;
            assert!(last >= 3, "the default order has {} lines", last + 1);
            o.lines = [0, 2, last].map(|i| o.lines[i].clone()).to_vec();
            o
        })
    }

    fn spec() -> KitSpec<'static> {
        KitSpec {
            scenario: scenario(),
            order: Some(order()),
            seed: SEED,
            faults: &[],
            mission: MissionConfig::default(),
            safety: SafetyConfig::default(),
            detector: Box::new(DepthPersonDetector::default()),
        }
    }

    fn run(
        kit: &mut KitWorld,
        journal: &mut Journal,
        resume: Option<&[Record]>,
    ) -> Result<KitOutcome, MissionError> {
        run_mission(
            kit,
            MissionConfig::default(),
            SafetyConfig::default(),
            Box::new(DepthPersonDetector::default()),
            Some(journal),
            resume,
            RunHooks::default(),
        )
    }

    /// The records of the kit run without a fault (the runs with one are the
    /// same up to the failure: the simulation is seeded).
    fn reference() -> &'static [Record] {
        static R: OnceLock<Vec<Record>> = OnceLock::new();
        R.get_or_init(|| {
            let d_dir = tmpdir("reference");
            let d = d_dir.path();
            let mut j = Journal::open(&d.join("journal.sqlite"), "spot-01").unwrap();
            let mut kit = kit_world(&spec(), None).unwrap();
            assert!(run(&mut kit, &mut j, None).unwrap().complete);
            j.records(None).unwrap()
        })
    }

    fn event(r: &Record) -> Event {
        Event::from_record(r).unwrap().event
    }

    /// A successful step record of `step` (`pick` or `place`), and whether it was recovered.
    fn done(r: &Record, step: Step) -> Option<bool> {
        match event(r) {
            Event::Step(StepRecord {
                ok: true,
                detail: StepDetail::Pick(p),
            }) if step == Step::Pick => Some(p.recovered),
            Event::Step(StepRecord {
                ok: true,
                detail: StepDetail::Place(p),
            }) if step == Step::Place => Some(p.recovered),
            _ => None,
        }
    }

    fn step_is(r: &Record, step: Step) -> bool {
        done(r, step).is_some()
    }

    /// Runs the kit with `fault` until it stops, checks the stop, resumes on
    /// the same simulated robot and checks the finished kit. `failing` is the
    /// reference record whose write (or whose evidence) fails.
    fn fail_then_resume(name: &str, fault: StorageFault, failing: &Record) {
        let d_dir = tmpdir(name);
        let d = d_dir.path();
        let jp = d.join("journal.sqlite");
        let mut kit = kit_world(&spec(), None).unwrap();
        let mut j = Journal::open(&jp, "spot-01").unwrap();
        j.inject_fault(fault);
        let err = run(&mut kit, &mut j, None).unwrap_err();
        let MissionError::Storage(e) = &err else {
            panic!("{name}: not a storage error: {err}")
        };
        assert!(e.to_string().contains("no space left"), "{name}: {e}");
        drop(j);
        // Stopped at once, and what was written before verifies.
        assert!(!kit.driver.arm_moving(), "{name}: the hand is held still");
        let v = kitpick_journal::verify(&jp).unwrap();
        assert_eq!(v.first_bad, None, "{name}");
        assert_eq!(
            v.records as i64,
            failing.seq - 1,
            "{name}: stopped at the failing write"
        );
        let label = |r: &Record| {
            let n = r.line.unwrap() as usize;
            kit.order.lines[n - 1].container.clone()
        };
        if step_is(failing, Step::Pick) {
            assert!(
                kit.driver.gripper().holding,
                "{name}: the picked container is kept"
            );
        }
        if step_is(failing, Step::Place) {
            assert!(!kit.driver.gripper().holding, "{name}");
            let c = kit
                .driver
                .world
                .container_by_label(&label(failing))
                .unwrap();
            assert_eq!(
                kit.driver.world.containers[c].state,
                ContainerState::Released
            );
        }
        // Space freed: the same robot continues the order from its journal.
        let mut j = Journal::open(&jp, "spot-01").unwrap();
        let before = j.records(None).unwrap();
        let resume = (!before.is_empty()).then_some(before.as_slice());
        let kit_outcome = run(&mut kit, &mut j, resume).unwrap();
        assert!(kit_outcome.complete, "{name}: {kit_outcome:?}");
        let v = kitpick_journal::verify(&jp).unwrap();
        assert_eq!(v.first_bad, None, "{name}");
        let recs = j.records(None).unwrap();
        for (i, l) in kit.order.lines.iter().enumerate() {
            let n = Some(i as u32 + 1);
            let count =
                |f: &dyn Fn(&Record) -> bool| recs.iter().filter(|r| r.line == n && f(r)).count();
            assert_eq!(
                count(&|r| step_is(r, Step::Pick)),
                1,
                "{name}: line {} picked once",
                i + 1
            );
            assert_eq!(
                count(&|r| step_is(r, Step::Place)),
                1,
                "{name}: line {} placed once",
                i + 1
            );
            assert_eq!(
                count(&|r| matches!(event(r), Event::LineOutcome(o) if o.ok)),
                1,
                "{name}: line {} done once",
                i + 1
            );
            // And in the world: on its own slot.
            let w = &kit.driver.world;
            let c = w.container_by_label(&l.container).unwrap();
            let slot = w
                .trolley
                .slots
                .iter()
                .find(|s| s.row == l.slot[0] && s.column == l.slot[1])
                .unwrap();
            let off =
                w.t_world_container(c).translation.vector - slot.t_world_slot.translation.vector;
            assert!(
                w.containers[c].state == ContainerState::Released && off.x.hypot(off.y) < 0.03,
                "{name}: {} is {:.3} m from its slot",
                l.container,
                off.x.hypot(off.y)
            );
        }
        if step_is(failing, Step::Pick) || step_is(failing, Step::Place) {
            assert!(
                recs.iter().any(|r| r.line == failing.line
                    && (done(r, Step::Pick) == Some(true) || done(r, Step::Place) == Some(true))),
                "{name}: the lost pick or place is journaled as recovered"
            );
        }
    }

    /// Every record when KITPICK_EVERY_RECORD is set (80 kit runs: 53 records, 27
    /// evidence files), else a sample.
    fn every() -> bool {
        std::env::var_os("KITPICK_EVERY_RECORD").is_some()
    }

    #[test]
    fn a_journal_write_failing_at_each_pick_and_place_record_stops_and_resumes_to_a_complete_kit() {
        let refs = reference();
        let picks: Vec<&Record> = refs
            .iter()
            .filter(|r| step_is(r, Step::Pick) || step_is(r, Step::Place))
            .collect();
        // Each line's: the first, the middle and the last (each a kit run,
        // about 4 s of CPU).
        assert_eq!(picks.len(), 6);
        for r in picks {
            let fault = StorageFault {
                records_before_failure: Some(r.seq as u64 - 1),
                ..Default::default()
            };
            fail_then_resume(&format!("record-{}", r.seq), fault, r);
        }
    }

    #[test]
    fn a_journal_write_failing_at_other_records_stops_and_resumes_to_a_complete_kit() {
        let refs = reference();
        let sample: Vec<&Record> = if every() {
            refs.iter().collect()
        } else {
            // The first and last records, one of each other kind, and a
            // record written while a container is held (between pick and place).
            let mut kinds = std::collections::BTreeSet::new();
            let mut s: Vec<&Record> = refs
                .iter()
                .filter(|r| !step_is(r, Step::Pick) && !step_is(r, Step::Place))
                .filter(|r| {
                    let e = event(r);
                    kinds.insert((r.kind.clone(), e.headline().step))
                })
                .collect();
            let held = refs
                .iter()
                .skip_while(|r| !step_is(r, Step::Pick))
                .find(|r| matches!(event(r), Event::SafetyStop { .. }))
                .unwrap();
            for r in [refs.last().unwrap(), held] {
                if !s.iter().any(|x| x.seq == r.seq) {
                    s.push(r);
                }
            }
            s
        };
        for r in sample {
            let fault = StorageFault {
                records_before_failure: Some(r.seq as u64 - 1),
                ..Default::default()
            };
            fail_then_resume(&format!("record-{}", r.seq), fault, r);
        }
    }

    #[test]
    fn an_evidence_write_failing_stops_and_resumes_to_a_complete_kit() {
        let refs = reference();
        // Evidence files in the order they are stored, with the record naming them.
        let stored: Vec<(&Record, &str)> = refs
            .iter()
            .flat_map(|r| r.evidence.iter().map(move |e| (r, e.role.as_str())))
            .collect();
        let picked: Vec<usize> = if every() {
            (0..stored.len()).collect()
        } else {
            // Each line's place verification (stored after the container is
            // put down, before the place record), the first file and one of each role.
            let mut roles = std::collections::BTreeSet::new();
            (0..stored.len())
                .filter(|&k| stored[k].1 == "place_verification_depth" || roles.insert(stored[k].1))
                .collect()
        };
        for k in picked {
            let fault = StorageFault {
                evidence_before_failure: Some(k as u64),
                ..Default::default()
            };
            fail_then_resume(&format!("evidence-{k}"), fault, stored[k].0);
        }
    }
}
