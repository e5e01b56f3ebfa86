//! `kitpick demo` and `kitpick run`: a kitting order end to end against the
//! simulated warehouse, with the journal, the evidence and a report.

use clap::Args;
use kitpick_mission::site::{Footprint, SiteContainer, SiteRack, SiteTrolley};
use kitpick_mission::{KitOutcome, LineProgress, Mission, MissionConfig, Order, SiteMap};
use kitpick_robot::CameraId;
use kitpick_safety::{DepthPersonDetector, SafetyConfig, SafetyMonitor};
use kitpick_sim::{Scenario, SimDriver, World};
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
    /// Output folder: journal.sqlite, evidence/, report.html.
    #[arg(long, value_name = "DIR", default_value = "kitpick-demo")]
    pub out: PathBuf,
    /// Continue the order recorded in DIR/journal.sqlite after an interruption.
    #[arg(long)]
    pub resume: bool,
    /// Protective distance of the safety layer, metres.
    #[arg(long, default_value_t = 2.0)]
    pub protective_distance: f64,
    /// Inject faults (repeatable): slip, hide-marker, localization, person, stale-camera.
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
}

/// The site map the robot is given: the scenario's layout (not the seeded
/// container placements, which it must perceive).
pub fn site_from_world(world: &World) -> SiteMap {
    let sc = &world.scenario;
    let racks = sc
        .racks
        .iter()
        .zip(&world.racks)
        .map(|(spec, r)| {
            let s = spec.get_ref();
            let t = r.t_world_rack.translation.vector;
            let yaw = kitpick_sim::robot::yaw_of(&r.t_world_rack);
            SiteRack {
                id: s.id.clone(),
                marker_id: s.marker_id,
                marker_size: s.marker_size,
                pose: [t.x, t.y, yaw],
                board_heights: s.board_heights.clone(),
                columns: s.columns,
                location_width: s.location_width,
                location_marker_size: s.location_marker_size,
                first_location_marker_id: s.first_location_marker_id,
            }
        })
        .collect();
    let containers = sc
        .racks
        .iter()
        .flat_map(|r| {
            let r = r.get_ref();
            r.containers.iter().map(move |c| {
                let c = c.get_ref();
                SiteContainer {
                    label: c.label.clone(),
                    rack: r.id.clone(),
                    row: c.row,
                    column: c.column,
                    size: c.size,
                }
            })
        })
        .collect();
    let t = sc.trolley.get_ref();
    let tp = world.trolley.t_world_trolley.translation.vector;
    let mut slots = Vec::new();
    for row in 1..=t.rows {
        for column in 1..=t.columns {
            slots.push([
                (column as f64 - (t.columns as f64 + 1.0) / 2.0) * t.slot_pitch[0],
                t.size[1] / 2.0 + (row as f64 - (t.rows as f64 + 1.0) / 2.0) * t.slot_pitch[1],
            ]);
        }
    }
    SiteMap {
        dictionary: sc.dictionary.get_ref().clone(),
        floor: sc.floor.size,
        racks,
        trolley: SiteTrolley {
            id: t.id.clone(),
            marker_id: t.marker_id,
            marker_size: t.marker_size,
            pose: [
                tp.x,
                tp.y,
                kitpick_sim::robot::yaw_of(&world.trolley.t_world_trolley),
            ],
            top_height: t.top_height,
            rows: t.rows,
            columns: t.columns,
            slots,
        },
        containers,
        footprints: world
            .footprints
            .iter()
            .map(|f| Footprint {
                center: f.center,
                yaw: f.yaw,
                half: f.half,
                what: f.what.clone(),
            })
            .collect(),
    }
}

fn fail(msg: String) -> ExitCode {
    eprintln!("kitpick demo: {msg}");
    ExitCode::from(2)
}

/// Applies named faults to the simulator (for fault tests and demonstrations).
pub fn apply_faults(
    driver: &mut SimDriver,
    faults: &[String],
    order: &Order,
    site: &SiteMap,
) -> Result<(), String> {
    for f in faults {
        match f.as_str() {
            "slip" => driver.robot.inject_slip = true,
            "hide-marker" => {
                // The first line's location marker is covered in the first hand image that would show it.
                let l = &order.lines[0];
                let id = site
                    .rack(&l.rack)
                    .map(|r| r.location_marker(l.row, l.column))
                    .ok_or("unknown rack")?;
                driver.faults.hidden_markers.push((id, 1));
            }
            "localization" => driver.faults.corrupt_hand_depth = 1,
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
            other => {
                return Err(format!(
                "unknown fault {other:?} (slip, hide-marker, localization, person, stale-camera)"
            ))
            }
        }
    }
    driver.apply_faults();
    Ok(())
}

/// The person detector: the built-in depth one, or a user's ONNX model.
pub fn person_detector(
    model: Option<&Path>,
) -> Result<Box<dyn kitpick_safety::PersonDetector>, String> {
    match model {
        None => Ok(Box::new(DepthPersonDetector::default())),
        #[cfg(feature = "onnx")]
        Some(p) => Ok(Box::new(kitpick_safety::onnx::OnnxPersonDetector::load(p, kitpick_safety::onnx::OnnxConfig::default())?)),
        #[cfg(not(feature = "onnx"))]
        Some(p) => Err(format!("{}: this kitpick was built without ONNX support (cargo build --release --features onnx)", p.display())),
    }
}

/// Runs a kit; returns the outcome (for `demo`, `run` and the evaluation).
pub struct KitRun {
    /// The outcome.
    pub outcome: KitOutcome,
    /// Frames the simulator rendered.
    pub frames: u64,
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
    /// ONNX person model (None: the depth detector).
    pub person_model: Option<&'a Path>,
}

/// Runs the order in a fresh simulated world (journal optional); with
/// `resume` (the order's journal records) it continues an interrupted run.
pub fn run_kit(
    spec: KitSpec,
    journal: Option<&mut kitpick_journal::Journal>,
    resume: Option<&[kitpick_journal::Record]>,
    mut progress: Option<&mut dyn FnMut(&str)>,
) -> Result<KitRun, String> {
    let KitSpec {
        scenario,
        order,
        seed,
        faults,
        mission: cfg,
        safety,
        person_model,
    } = spec;
    let detector = person_detector(person_model)?;
    let world = World::new(scenario, seed);
    let site = site_from_world(&world);
    let order = order
        .cloned()
        .unwrap_or_else(|| Order::default_for(&site, &format!("KIT-{seed:04}")));
    order.validate(&site).map_err(|e| e.join("; "))?;
    let mut driver = SimDriver::new(world, seed);
    apply_faults(&mut driver, faults, &order, &site)?;
    // After a restart the simulated world must look as the journal says it is.
    if let Some(records) = resume {
        let prog = kitpick_mission::progress_from_journal(records);
        for (i, l) in order.lines.iter().enumerate() {
            match prog.get(&(i as u32 + 1)) {
                Some(LineProgress::Placed) => {
                    driver.restore_placed(&l.container, l.slot[0], l.slot[1]);
                }
                Some(LineProgress::Done) => {
                    let ok = records
                        .iter()
                        .rev()
                        .find(|r| r.kind == "line_outcome" && r.line == Some(i as u32 + 1))
                        .is_some_and(|r| r.payload["ok"] == true);
                    if ok {
                        driver.restore_placed(&l.container, l.slot[0], l.slot[1]);
                    }
                }
                Some(LineProgress::Picked) => {
                    driver.restore_held(&l.container);
                }
                _ => {}
            }
        }
    }
    let monitor = SafetyMonitor::new(safety, detector);
    let outcome = {
        let mut m = Mission::new(&mut driver, &site, cfg, journal, monitor)?;
        if let Some(p) = progress.as_mut() {
            m.on_progress(|s| p(s));
        }
        m.run(&order, resume)?
    };
    Ok(KitRun {
        outcome,
        frames: driver.frames_rendered,
    })
}

/// `kitpick demo` / `kitpick run`.
pub fn run(a: DemoArgs) -> ExitCode {
    let scenario = match crate::sim_cmd::load_scenario(a.scenario.as_deref()) {
        Ok(s) => s,
        Err(e) => return fail(e),
    };
    let order = match &a.order {
        None => None,
        Some(p) => match std::fs::read_to_string(p)
            .map_err(|e| e.to_string())
            .and_then(|t| Order::parse(&t))
        {
            Ok(o) => Some(o),
            Err(e) => return fail(format!("{}: {e}", p.display())),
        },
    };
    if !(a.protective_distance.is_finite() && a.protective_distance > 0.0) {
        return fail(format!(
            "--protective-distance {} must be a positive number of metres",
            a.protective_distance
        ));
    }
    // Validate before anything moves or is written.
    let site = site_from_world(&World::new(&scenario, a.seed));
    let order_id = order
        .as_ref()
        .map(|o| o.order_id.clone())
        .unwrap_or_else(|| format!("KIT-{:04}", a.seed));
    if let Some(o) = &order {
        if let Err(errs) = o.validate(&site) {
            return fail(format!(
                "{}: {}",
                a.order
                    .as_ref()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default(),
                errs.join("; ")
            ));
        }
    }
    if let Err(e) = person_detector(a.person_model.as_deref()) {
        return fail(e);
    }
    if let Err(e) = std::fs::create_dir_all(&a.out) {
        return fail(format!("{}: {e}", a.out.display()));
    }
    let jpath = a.out.join("journal.sqlite");
    let mut journal = match kitpick_journal::Journal::open(&jpath, &scenario.robot.id) {
        Ok(j) => j,
        Err(e) => return fail(e.to_string()),
    };
    let previous = match journal.records(Some(&order_id)) {
        Ok(r) => r,
        Err(e) => return fail(e.to_string()),
    };
    let resume = match (a.resume, previous.is_empty()) {
        (false, false) => {
            return fail(format!(
                "{} already holds order {order_id}; continue it with --resume, or use another --out (or remove that folder)",
                jpath.display()
            ))
        }
        (true, true) => None, // nothing to resume: a fresh start
        (true, false) => Some(previous),
        (false, true) => None,
    };
    if resume
        .as_ref()
        .is_some_and(|r| r.iter().any(|x| x.kind == "order_finished"))
    {
        println!(
            "order {order_id} is already finished in {}",
            jpath.display()
        );
        return report_and_exit(&a.out, &jpath, &order_id);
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
                println!("{s}");
            } else {
                bar.println(s);
            }
        }
        if s.starts_with("line ") && (s.contains("✓") || s.contains("✗")) {
            bar.inc(1);
        }
    };
    let cfg = MissionConfig {
        evidence: !a.no_evidence,
        ..MissionConfig::default()
    };
    let safety = SafetyConfig {
        protective_distance: a.protective_distance,
        ..SafetyConfig::default()
    };
    let spec = KitSpec {
        scenario: &scenario,
        order: order.as_ref(),
        seed: a.seed,
        faults: &a.fault,
        mission: cfg,
        safety,
        person_model: a.person_model.as_deref(),
    };
    let run = run_kit(spec, Some(&mut journal), resume.as_deref(), Some(&mut say));
    let run = match run {
        Ok(r) => r,
        Err(e) => return fail(e),
    };
    bar.finish_and_clear();
    let wall = t0.elapsed().as_secs_f64();
    let o = &run.outcome;
    println!(
        "order {}: {}/{} containers placed, {} retries, {} safety stops; {:.0} s simulated in {:.1} s ({} frames rendered)",
        o.order_id,
        o.lines.iter().filter(|l| l.ok).count(),
        o.lines.len(),
        o.lines.iter().map(|l| l.retries).sum::<u32>(),
        o.safety_stops,
        o.end_time_s,
        wall,
        run.frames
    );
    report_and_exit(&a.out, &jpath, &order_id)
}

fn report_and_exit(out: &Path, jpath: &Path, order_id: &str) -> ExitCode {
    let records = match kitpick_journal::read(jpath, Some(order_id)) {
        Ok(r) => r,
        Err(e) => return fail(e.to_string()),
    };
    let outcomes: Vec<kitpick_mission::LineOutcome> = {
        let mut by_line = std::collections::BTreeMap::new();
        for r in records.iter().filter(|r| r.kind == "line_outcome") {
            if let (Some(l), Ok(o)) = (
                r.line,
                serde_json::from_value::<kitpick_mission::LineOutcome>(r.payload.clone()),
            ) {
                by_line.insert(l, o);
            }
        }
        by_line.into_values().collect()
    };
    let order_lines = records
        .iter()
        .find(|r| r.kind == "order_received")
        .and_then(|r| r.payload["order"]["lines"].as_array().map(|a| a.len()))
        .unwrap_or(outcomes.len());
    let complete = outcomes.len() == order_lines && outcomes.iter().all(|o| o.ok);
    if let Err(e) =
        crate::report::write_kit_report(&out.join("report.html"), order_id, &records, &outcomes)
    {
        return fail(e);
    }
    println!(
        "journal {}  report {}",
        jpath.display(),
        out.join("report.html").display()
    );
    if complete {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}
