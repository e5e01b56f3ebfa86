//! `kitpick eval`: the study's two experiments in the simulator, with the
//! same protocol and metrics, and at scale.
//!
//! - `localization` (Table I): three container placements × five approaches
//!   to the rack, full pipeline (navigate, align, localize), translation
//!   error and the angle of q_truth · q_est⁻¹ against ground truth.
//! - `kitting` (Table II): N kits of six containers, per-container and
//!   per-kit success with Wilson 95 % intervals, a failure taxonomy, retries
//!   and safety stops per kit; placements, container sizes, spacing,
//!   lighting, people and marker wear vary with each kit's seed.

use crate::demo_cmd::{kit_scenario, run_kit, site_from_world, KitSpec, WorldArg};
use crate::error::{CliError, EXIT_FAILED};
use clap::{Args, Subcommand};
use kitpick_eval::table::KitResult;
use kitpick_eval::{mean_p95, KitRecord, Shard, ShardFile, TableII};
use kitpick_mission::{Mission, MissionConfig, Order};
use kitpick_report::{histogram_svg, Cell, Page};
use kitpick_safety::{DepthPersonDetector, SafetyConfig, SafetyMonitor};
use kitpick_sim::{Scenario, SimDriver, World};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Arguments of `kitpick eval`.
#[derive(Args)]
pub struct EvalArgs {
    #[command(subcommand)]
    what: EvalCommand,
}

#[derive(Subcommand)]
enum EvalCommand {
    /// Table I: localization error in the full loop (navigate, align, localize).
    Localization(LocArgs),
    /// Table II: success rates over whole kits.
    Kitting(KitArgs),
    /// Merge the shard results of `kitting --shard K/M --json` into the table of one run.
    Merge(MergeArgs),
}

#[derive(Args)]
struct LocArgs {
    /// Base seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Random placements (one approach each) instead of the 3 × 5 protocol.
    #[arg(long)]
    trials: Option<usize>,
    /// Parallel jobs (results do not depend on it).
    #[arg(long)]
    jobs: Option<usize>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Report folder (report.html and plots).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct MergeArgs {
    /// Shard results (`kitpick eval kitting --shard K/M --json > FILE`).
    #[arg(required = true, value_name = "SHARD.json")]
    files: Vec<PathBuf>,
    /// Print JSON (the same as one run's `--json`).
    #[arg(long)]
    json: bool,
    /// Report folder (report.html and plots).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct KitArgs {
    /// Number of kits.
    #[arg(long, default_value_t = 20)]
    kits: usize,
    /// Base seed: kit k uses seed + k.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The simulated world: `nominal` (the study's mock set-up) or `hard`
    /// (what physical shelves add; see docs/hard-world.md). A kit replays
    /// with `kitpick demo --world W --seed N`.
    #[arg(long, value_enum, default_value = "nominal", value_name = "WORLD")]
    world: WorldArg,
    /// Parallel jobs (results do not depend on it).
    #[arg(long)]
    jobs: Option<usize>,
    /// Run only every M-th kit from the K-th (1-based), for an array job;
    /// with --json, print the shard result that `eval merge` takes.
    #[arg(long, value_name = "K/M")]
    shard: Option<Shard>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Report folder (report.html and plots).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

fn pool(jobs: Option<usize>) -> Result<rayon::ThreadPool, CliError> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(j) = jobs {
        if j == 0 {
            return Err(CliError::BadInput("--jobs must be at least 1".into()));
        }
        b = b.num_threads(j);
    }
    b.build()
        .map_err(|e| CliError::BadInput(format!("--jobs: {e}")))
}

/// Runs the command.
pub fn run(a: EvalArgs) -> Result<ExitCode, CliError> {
    match a.what {
        EvalCommand::Localization(l) => localization(l),
        EvalCommand::Kitting(k) => kitting(k),
        EvalCommand::Merge(m) => merge(m),
    }
}

struct LocRow {
    placement: usize,
    approach: usize,
    label: String,
    te: Option<f64>,
    re: Option<f64>,
    retries: u32,
    failure: Option<String>,
}

fn localization(a: LocArgs) -> Result<ExitCode, CliError> {
    let base = Scenario::default_scenario();
    // Table I: three placements of the container of row 1, column 2, five approaches each.
    let runs: Vec<(usize, usize)> = match a.trials {
        Some(0) => return Err(CliError::BadInput("--trials must be at least 1".into())),
        Some(n) => (0..n).map(|i| (i, 0)).collect(),
        None => (0..3).flat_map(|p| (0..5).map(move |k| (p, k))).collect(),
    };
    let t0 = std::time::Instant::now();
    let rows: Vec<LocRow> = pool(a.jobs)?.install(|| {
        runs.par_iter()
            .map(|&(p, k)| {
                let world_seed = a.seed.wrapping_mul(1000).wrapping_add(p as u64);
                let world = World::new(&base, world_seed);
                let site = site_from_world(&world);
                let order = Order::default_for(&site, "TABLE-I");
                let line = if a.trials.is_some() {
                    order.lines[p % order.lines.len()].clone()
                } else {
                    order.lines[1].clone()
                };
                let mut driver = SimDriver::new(world, world_seed ^ ((k as u64 + 1) * 0x9E37));
                // Each approach starts from a different spot of the aisle.
                let mut rng =
                    ChaCha8Rng::seed_from_u64(world_seed.wrapping_mul(31).wrapping_add(k as u64));
                let (x, y, yaw) = (
                    rng.gen_range(0.8..4.5),
                    rng.gen_range(0.6..1.4),
                    rng.gen_range(-3.1..3.1),
                );
                driver.robot.t_world_base = kitpick_geometry::Pose::from_parts(
                    nalgebra::Translation3::new(x, y, 0.0),
                    nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), yaw),
                );
                driver.robot.t_odom_base = driver.robot.t_world_base;
                let monitor = SafetyMonitor::new(
                    SafetyConfig::default(),
                    Box::new(DepthPersonDetector::default()),
                );
                let cfg = MissionConfig {
                    evidence: a.out.is_some(),
                    ..MissionConfig::default()
                };
                // With a report folder, each run keeps a journal with its
                // evidence, so the report can show the worst cases' pictures.
                // A journal that cannot be kept ends the evaluation (exit 4), as in a kit.
                let mut journal = match a.out.as_ref().map(|o| {
                    kitpick_journal::Journal::open(
                        &o.join(format!("run_{}_{}", p + 1, k + 1))
                            .join("journal.sqlite"),
                        "spot-01",
                    )
                }) {
                    Some(Err(e)) => return Err(CliError::from(e)),
                    Some(Ok(j)) => Some(j),
                    None => None,
                };
                let mut m = Mission::new(&mut driver, &site, cfg, journal.as_mut(), monitor)?;
                let res = match m.localize_line("TABLE-I", 1, &line) {
                    Ok(v) => Ok(v),
                    Err(kitpick_mission::StepError::Failed(f)) => {
                        Err(format!("{}: {}", f.step, f.reason.code()))
                    }
                    Err(kitpick_mission::StepError::Storage(e)) => return Err(e.into()),
                    Err(kitpick_mission::StepError::Interrupted) => {
                        return Err(CliError::Interrupted)
                    }
                    Err(kitpick_mission::StepError::Robot(e)) => return Err(CliError::Robot(e)),
                };
                Ok(match res {
                    Ok((te, re, retries)) => LocRow {
                        placement: p + 1,
                        approach: k + 1,
                        label: line.container.clone(),
                        te: Some(te),
                        re: Some(re),
                        retries,
                        failure: None,
                    },
                    Err(e) => LocRow {
                        placement: p + 1,
                        approach: k + 1,
                        label: line.container.clone(),
                        te: None,
                        re: None,
                        retries: 1,
                        failure: Some(e),
                    },
                })
            })
            .collect::<Result<Vec<LocRow>, CliError>>()
    })?;
    let te: Vec<f64> = rows.iter().filter_map(|r| r.te).map(|v| v * 1e3).collect();
    let re: Vec<f64> = rows
        .iter()
        .filter_map(|r| r.re)
        .map(f64::to_degrees)
        .collect();
    let (tm, tp) = mean_p95(&te);
    let (rm, rp) = mean_p95(&re);
    if a.json {
        let j = json!({"runs": rows.len(), "localized": te.len(),
            "translation_error_mm": {"mean": tm, "p95": tp}, "orientation_error_deg": {"mean": rm, "p95": rp},
            "rows": rows.iter().map(|r| json!({"placement": r.placement, "approach": r.approach, "container": r.label,
                "translation_error_mm": r.te.map(|v| v * 1e3), "orientation_error_deg": r.re.map(f64::to_degrees), "retries": r.retries, "failure": r.failure})).collect::<Vec<_>>()});
        outln!("{}", serde_json::to_string_pretty(&j).unwrap_or_default());
    } else {
        outln!(
            "{:>9} {:>8} {:>9} {:>16} {:>16}",
            "placement",
            "approach",
            "container",
            "translation mm",
            "orientation °"
        );
        for r in &rows {
            match (r.te, r.re) {
                (Some(t), Some(o)) => outln!(
                    "{:>9} {:>8} {:>9} {:>16.2} {:>16.3}",
                    r.placement,
                    r.approach,
                    r.label,
                    t * 1e3,
                    o.to_degrees()
                ),
                _ => outln!(
                    "{:>9} {:>8} {:>9} {:>33}",
                    r.placement,
                    r.approach,
                    r.label,
                    r.failure.clone().unwrap_or_default()
                ),
            }
        }
        outln!("mean: {tm:.2} mm / {rm:.3}° (p95 {tp:.2} mm / {rp:.3}°) over {} of {} runs; study: 6 mm / 1.6°; {:.1} s", te.len(), rows.len(), t0.elapsed().as_secs_f64());
    }
    if let Some(out) = &a.out {
        std::fs::create_dir_all(out)
            .map_err(|e| CliError::Output(format!("{}: {e}", out.display())))?;
        let p = table_i_page(out, &rows, &te, &re)?;
        write_page(out, &p)?;
    }
    Ok(ExitCode::SUCCESS)
}

fn kitting(a: KitArgs) -> Result<ExitCode, CliError> {
    if a.kits == 0 {
        return Err(CliError::BadInput("--kits must be at least 1".into()));
    }
    let shard = a.shard.unwrap_or(Shard::WHOLE);
    let base = Scenario::default_scenario();
    let t0 = std::time::Instant::now();
    let mine: Vec<usize> = shard.kits(a.kits).collect();
    let records: Vec<KitRecord> = pool(a.jobs)?.install(|| {
        mine.par_iter()
            .map(|&k| {
                let seed = a.seed.wrapping_add(k as u64);
                let sc = kit_scenario(&base, a.world, seed);
                let (result, needless_stops, frames_rendered, near_motion) =
                    match run_kit(eval_kit(&sc, seed, false), None, None, Default::default()) {
                        Ok(r) => (
                            KitResult::Outcome(r.outcome),
                            r.needless_stops,
                            r.frames,
                            r.near_motion,
                        ),
                        Err(e) => (KitResult::Error(e.to_string()), 0, 0, Default::default()),
                    };
                KitRecord {
                    kit: k,
                    seed,
                    result,
                    needless_stops,
                    frames_rendered,
                    near_motion,
                }
            })
            .collect()
    });
    let wall = t0.elapsed().as_secs_f64();
    // Wall time goes to stderr: the table on stdout depends on the seeds
    // alone, so a merged run prints the same.
    errln!(
        "kitpick eval kitting: {} kit{}{} in {wall:.1} s wall",
        records.len(),
        if records.len() == 1 { "" } else { "s" },
        if a.shard.is_some() {
            format!(" (shard {shard} of {} kits)", a.kits)
        } else {
            String::new()
        }
    );
    let table = TableII::from_records(&records);
    if a.shard.is_some() && a.json {
        outln!(
            "{}",
            ShardFile::new(a.kits, a.seed, a.world.tier(), shard, wall, records.clone()).to_json()
        );
    } else if a.json {
        outln!("{}", table.to_json());
    } else {
        outln!("{table}");
    }
    if let Some(out) = &a.out {
        kitting_report(out, &table, &records, a.world, a.jobs)?;
    }
    Ok(if table.all_complete() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_FAILED)
    })
}

/// `kitpick eval merge`: the table of shard results, as one run of all kits prints it.
fn merge(a: MergeArgs) -> Result<ExitCode, CliError> {
    let mut shards = Vec::with_capacity(a.files.len());
    for f in &a.files {
        let name = f.display().to_string();
        let text =
            std::fs::read_to_string(f).map_err(|e| CliError::BadInput(format!("{name}: {e}")))?;
        let shard =
            ShardFile::from_json(&text).map_err(|e| CliError::BadInput(format!("{name}: {e}")))?;
        shards.push((name, shard));
    }
    let merged = kitpick_eval::merge(&shards).map_err(|e| CliError::BadInput(e.to_string()))?;
    errln!(
        "kitpick eval merge: {} kits from {} shards ({:.1} s wall in all)",
        merged.kits_total,
        shards.len(),
        merged.wall_time_sum_s
    );
    let table = TableII::from_records(&merged.records);
    if a.json {
        outln!("{}", table.to_json());
    } else {
        outln!("{table}");
    }
    if let Some(out) = &a.out {
        let world = match merged.world {
            kitpick_sim::Tier::Nominal => WorldArg::Nominal,
            kitpick_sim::Tier::Hard => WorldArg::Hard,
        };
        kitting_report(out, &table, &merged.records, world, None)?;
    }
    Ok(if table.all_complete() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_FAILED)
    })
}

/// The Table I report: every run, the error histograms, the three worst
/// runs with their pictures (from the runs' journals under `out`).
fn table_i_page(out: &Path, rows: &[LocRow], te: &[f64], re: &[f64]) -> Result<Page, CliError> {
    let (tm, tp) = mean_p95(te);
    let (rm, rp) = mean_p95(re);
    let mut p = Page::new("Localization in the full loop (Table I protocol)");
    p.paragraph(&format!(
        "mean {tm:.2} mm / {rm:.3}° (p95 {tp:.2} mm / {rp:.3}°) over {} of {} runs — study: 6 mm / 1.6°. Target ≤ 3 mm / 0.5°: {}",
        te.len(),
        rows.len(),
        if tm <= 3.0 && rm <= 0.5 { "✓" } else { "✗" }
    ));
    let cells: Vec<Vec<Cell>> = rows
        .iter()
        .map(|r| {
            vec![
                r.placement.to_string().into(),
                r.approach.to_string().into(),
                r.label.clone().into(),
                r.te.map(|v| format!("{:.2} mm", v * 1e3))
                    .unwrap_or("–".into())
                    .into(),
                r.re.map(|v| format!("{:.3}°", v.to_degrees()))
                    .unwrap_or("–".into())
                    .into(),
                r.failure.clone().unwrap_or_default().into(),
                Cell::check(r.te.is_some_and(|t| t < 0.01)),
            ]
        })
        .collect();
    p.table(
        &[
            "placement",
            "approach",
            "container",
            "translation error",
            "orientation error",
            "failure",
            "",
        ],
        &cells,
    );
    error_histograms(&mut p, out, te, re)?;
    // The three worst runs with their localization pictures.
    let mut worst: Vec<&LocRow> = rows.iter().collect();
    worst.sort_by(|x, y| {
        y.te.unwrap_or(f64::INFINITY)
            .total_cmp(&x.te.unwrap_or(f64::INFINITY))
    });
    p.heading(2, "Worst cases");
    for r in worst.iter().take(3) {
        let dir = format!("run_{}_{}", r.placement, r.approach);
        p.heading(
            3,
            &format!(
                "placement {} approach {}: {}",
                r.placement,
                r.approach,
                r.te.map(|v| format!(
                    "{:.2} mm / {:.3}°",
                    v * 1e3,
                    r.re.unwrap_or(0.0).to_degrees()
                ))
                .unwrap_or_else(|| r.failure.clone().unwrap_or_default())
            ),
        );
        if let Ok(recs) = kitpick_journal::read(&out.join(&dir).join("journal.sqlite"), None) {
            for (rec, e) in recs
                .iter()
                .flat_map(|x| x.evidence.iter().map(move |e| (x, e)))
            {
                if e.file.ends_with(".png") {
                    p.figure(
                        &format!("{dir}/evidence/{}", e.file),
                        &format!("{} · {}", rec.kind, e.role),
                    );
                }
            }
        }
    }
    Ok(p)
}

/// The Table II report: the summary, the figures as JSON, one row per kit, the error histograms.
fn table_ii_page(out: &Path, table: &TableII, records: &[KitRecord]) -> Result<Page, CliError> {
    let mut p = Page::new("Kitting success (Table II protocol)");
    p.paragraph(&format!(
        "{}/{} containers ({:.2} %, study 96.66 %) · {}/{} kits ({:.2} %, study 80 %)",
        table.placed_containers,
        table.containers,
        table.container_success_rate * 100.0,
        table.complete_kits,
        table.kits,
        table.kit_success_rate * 100.0
    ))
    .preformatted(&table.to_json());
    let cells: Vec<Vec<Cell>> = TableII::rows(records)
        .into_iter()
        .map(|r| {
            vec![
                r.kit.to_string().into(),
                r.seed.to_string().into(),
                format!("{}/{}", r.placed, r.lines).into(),
                r.retries.to_string().into(),
                r.safety_stops.to_string().into(),
                if r.late_stops.is_empty() {
                    "0".to_string().into()
                } else {
                    format!(
                        "{}: {}",
                        r.late_stops.len(),
                        r.late_stops
                            .iter()
                            .map(|m| m.to_string())
                            .collect::<Vec<_>>()
                            .join("; ")
                    )
                    .into()
                },
                r.error.unwrap_or_default().into(),
                Cell::check(r.complete),
            ]
        })
        .collect();
    p.table(
        &[
            "kit",
            "seed",
            "placed",
            "retries",
            "safety stops",
            "late stops",
            "error",
            "",
        ],
        &cells,
    );
    let (te, re) = TableII::localization_errors(records);
    error_histograms(&mut p, out, &te, &re)?;
    Ok(p)
}

/// An evaluation kit: the default mission and safety settings, evidence
/// kept or not (it changes nothing in the run, only what is stored).
fn eval_kit(scenario: &Scenario, seed: u64, evidence: bool) -> KitSpec<'_> {
    KitSpec {
        scenario,
        order: None,
        seed,
        faults: &[],
        mission: MissionConfig {
            evidence,
            ..MissionConfig::default()
        },
        safety: SafetyConfig::default(),
        detector: Box::new(DepthPersonDetector::default()),
    }
}

/// Writes the Table II report into `out`, with a section per incomplete kit.
fn kitting_report(
    out: &Path,
    table: &TableII,
    records: &[KitRecord],
    world: WorldArg,
    jobs: Option<usize>,
) -> Result<(), CliError> {
    std::fs::create_dir_all(out)
        .map_err(|e| CliError::Output(format!("{}: {e}", out.display())))?;
    let mut p = table_ii_page(out, table, records)?;
    failed_kits(&mut p, out, records, world, jobs)?;
    write_page(out, &p)
}

/// The incomplete kits, each run again with evidence into `out/kit_<seed>/`
/// (a kit's run depends on its seed alone, so this is the run the table
/// counted): per failed line its failures, its pictures and the command that
/// replays it.
fn failed_kits(
    p: &mut Page,
    out: &Path,
    records: &[KitRecord],
    world: WorldArg,
    jobs: Option<usize>,
) -> Result<(), CliError> {
    let failed: Vec<&KitRecord> = records
        .iter()
        .filter(|r| !matches!(&r.result, KitResult::Outcome(o) if o.complete))
        .collect();
    if failed.is_empty() {
        return Ok(());
    }
    let base = Scenario::default_scenario();
    let world_name = world.tier().name();
    let runs: Vec<Result<(u64, PathBuf, kitpick_mission::KitOutcome), CliError>> = pool(jobs)?
        .install(|| {
            failed
                .par_iter()
                .map(|r| {
                    let dir = out.join(format!("kit_{}", r.seed));
                    // Our own folder of an earlier report: its journal would hold the order already.
                    let _ = std::fs::remove_dir_all(&dir);
                    std::fs::create_dir_all(&dir)
                        .map_err(|e| CliError::Output(format!("{}: {e}", dir.display())))?;
                    let sc = kit_scenario(&base, world, r.seed);
                    let mut journal =
                        kitpick_journal::Journal::open(&dir.join("journal.sqlite"), &sc.robot.id)?;
                    let run = run_kit(
                        eval_kit(&sc, r.seed, true),
                        Some(&mut journal),
                        None,
                        Default::default(),
                    )
                    .map_err(|e| CliError::Output(format!("kit {} again: {e}", r.seed)))?;
                    Ok((r.seed, dir, run.outcome))
                })
                .collect()
        });
    p.heading(2, &format!("Failed lines ({world_name} world)"));
    for run in runs {
        let (seed, dir, outcome) = run?;
        let rel = dir
            .file_name()
            .map(|d| d.to_string_lossy().to_string())
            .unwrap_or_default();
        p.heading(
            3,
            &format!(
                "kit seed {seed}: replay with kitpick demo --world {world_name} --seed {seed}"
            ),
        );
        for l in outcome.lines.iter().filter(|l| !l.ok) {
            let failures: Vec<String> =
                l.failures.iter().map(|(s, r)| format!("{s}:{r}")).collect();
            p.paragraph(&format!(
                "line {} ({}): {} — failures on the way: {}",
                l.line,
                l.label,
                match (l.failed_step, l.reason) {
                    (Some(s), Some(r)) => format!("{s}:{r}"),
                    _ => "not placed".into(),
                },
                if failures.is_empty() {
                    "none".into()
                } else {
                    failures.join(", ")
                }
            ));
            for e in l.evidence.iter().filter(|e| e.ends_with(".png")) {
                p.figure(
                    &format!("{rel}/evidence/{e}"),
                    &format!("line {} · {e}", l.line),
                );
            }
        }
    }
    Ok(())
}

/// The two localization error histograms (0–10 mm, 0–1°, 20 bins), each
/// written as an SVG file beside the report and shown in it.
fn error_histograms(
    p: &mut Page,
    out: &Path,
    te_mm: &[f64],
    re_deg: &[f64],
) -> Result<(), CliError> {
    for (name, v, hi, axis) in [
        ("translation_error", te_mm, 10.0, "translation error (mm)"),
        ("orientation_error", re_deg, 1.0, "orientation error (°)"),
    ] {
        let svg =
            histogram_svg(v, 0.0, hi, 20, axis).map_err(|e| CliError::Output(e.to_string()))?;
        let path = out.join(format!("{name}.svg"));
        std::fs::write(&path, svg.as_str())
            .map_err(|e| CliError::Output(format!("{}: {e}", path.display())))?;
        p.heading(2, &format!("{axis}, {} runs", v.len())).svg(&svg);
    }
    Ok(())
}

fn write_page(out: &Path, p: &Page) -> Result<(), CliError> {
    let path = out.join("report.html");
    std::fs::write(&path, p.finish())
        .map_err(|e| CliError::Output(format!("{}: {e}", path.display())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_evaluation_reports_escape_labels_and_failure_texts() {
        let evil = "<script>alert(1)</script>";
        let out = std::env::temp_dir().join(format!("kitpick-eval-escape-{}", std::process::id()));
        std::fs::create_dir_all(&out).unwrap();
        let rows = [LocRow {
            placement: 1,
            approach: 1,
            label: evil.into(),
            te: None,
            re: None,
            retries: 1,
            failure: Some(evil.into()),
        }];
        let html = table_i_page(&out, &rows, &[1.0], &[0.1]).unwrap().finish();
        assert!(
            !html.contains("<script>") && html.contains("&lt;script&gt;"),
            "{html}"
        );
        let kit = KitRecord {
            kit: 0,
            seed: 1,
            result: KitResult::Error(evil.into()),
            needless_stops: 0,
            frames_rendered: 0,
            near_motion: Default::default(),
        };
        let table = TableII::from_records(std::slice::from_ref(&kit));
        let html = table_ii_page(&out, &table, &[kit]).unwrap().finish();
        assert!(
            !html.contains("<script>") && html.contains("&lt;script&gt;"),
            "{html}"
        );
        assert!(out.join("translation_error.svg").exists());
        let _ = std::fs::remove_dir_all(&out);
    }
}
