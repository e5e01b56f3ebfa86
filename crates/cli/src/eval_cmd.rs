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

use crate::demo_cmd::{run_kit, site_from_world, KitSpec};
use crate::error::{CliError, EXIT_FAILED};
use clap::{Args, Subcommand};
use kitpick_mission::sim_run::SimRunError;
use kitpick_mission::{Mission, MissionConfig, Order};
use kitpick_report::stats::{mean_p95, wilson};
use kitpick_report::{histogram_svg, Cell, Page};
use kitpick_safety::{DepthPersonDetector, SafetyConfig, SafetyMonitor};
use kitpick_sim::scenario::PersonSpec;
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
struct KitArgs {
    /// Number of kits.
    #[arg(long, default_value_t = 20)]
    kits: usize,
    /// Base seed: kit k uses seed + k.
    #[arg(long, default_value_t = 1)]
    seed: u64,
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

/// The dynamic variation of one kit: container sizes, people walking by.
fn varied_scenario(base: &Scenario, seed: u64) -> Scenario {
    let mut s = base.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x000E_7A11);
    for r in s.racks.iter_mut() {
        let r = r.get_mut();
        let lw = r.location_width;
        let heights = r.board_heights.clone();
        for c in r.containers.iter_mut() {
            let c = c.get_mut();
            let clearance = heights[c.row] - heights[c.row - 1] - 0.025 - 0.06;
            c.size[0] = rng.gen_range(0.20..(lw - 0.08).max(0.21));
            c.size[2] = rng.gen_range(0.15..clearance.clamp(0.16, 0.23));
        }
    }
    let [fx, _] = s.floor.size;
    s.people.clear();
    for _ in 0..rng.gen_range(1..=2) {
        let y = rng.gen_range(0.6..1.4);
        let start = rng.gen_range(0.0..200.0);
        let spec = PersonSpec {
            path: vec![[fx - 0.5, y], [0.6, y]],
            speed: rng.gen_range(0.9..1.5),
            start_s: start,
            end_s: Some(start + rng.gen_range(40.0..120.0)),
        };
        s.people.push(toml::Spanned::new(0..0, spec));
    }
    s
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
        println!("{}", serde_json::to_string_pretty(&j).unwrap_or_default());
    } else {
        println!(
            "{:>9} {:>8} {:>9} {:>16} {:>16}",
            "placement", "approach", "container", "translation mm", "orientation °"
        );
        for r in &rows {
            match (r.te, r.re) {
                (Some(t), Some(o)) => println!(
                    "{:>9} {:>8} {:>9} {:>16.2} {:>16.3}",
                    r.placement,
                    r.approach,
                    r.label,
                    t * 1e3,
                    o.to_degrees()
                ),
                _ => println!(
                    "{:>9} {:>8} {:>9} {:>33}",
                    r.placement,
                    r.approach,
                    r.label,
                    r.failure.clone().unwrap_or_default()
                ),
            }
        }
        println!("mean: {tm:.2} mm / {rm:.3}° (p95 {tp:.2} mm / {rp:.3}°) over {} of {} runs; study: 6 mm / 1.6°; {:.1} s", te.len(), rows.len(), t0.elapsed().as_secs_f64());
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
    let base = Scenario::default_scenario();
    let t0 = std::time::Instant::now();
    let kits: Vec<Result<kitpick_mission::KitOutcome, SimRunError>> = pool(a.jobs)?.install(|| {
        (0..a.kits)
            .into_par_iter()
            .map(|k| {
                let seed = a.seed.wrapping_add(k as u64);
                let sc = varied_scenario(&base, seed);
                let spec = KitSpec {
                    scenario: &sc,
                    order: None,
                    seed,
                    faults: &[],
                    mission: MissionConfig {
                        evidence: false,
                        ..MissionConfig::default()
                    },
                    safety: SafetyConfig::default(),
                    detector: Box::new(DepthPersonDetector::default()),
                };
                run_kit(spec, None, None, Default::default()).map(|r| r.outcome)
            })
            .collect()
    });
    let wall = t0.elapsed().as_secs_f64();
    let mut containers = 0;
    let mut ok_containers = 0;
    let mut ok_kits = 0;
    let mut failures: std::collections::BTreeMap<String, usize> = Default::default();
    let mut recovered: std::collections::BTreeMap<String, usize> = Default::default();
    let (mut retries, mut stops) = (0u32, 0u32);
    let (mut te, mut re) = (Vec::new(), Vec::new());
    let mut per_kit = Vec::new();
    for (k, r) in kits.iter().enumerate() {
        match r {
            Ok(o) => {
                containers += o.lines.len();
                let ok = o.lines.iter().filter(|l| l.ok).count();
                ok_containers += ok;
                ok_kits += o.complete as usize;
                stops += o.safety_stops;
                for l in &o.lines {
                    retries += l.retries;
                    if let (Some(s), Some(r)) = (&l.failed_step, &l.reason) {
                        *failures.entry(format!("{s}:{r}")).or_default() += 1;
                    }
                    if l.ok {
                        for (s, r) in &l.failures {
                            *recovered.entry(format!("{s}:{r}")).or_default() += 1;
                        }
                    }
                    te.extend(l.translation_error_mm);
                    re.extend(l.orientation_error_deg);
                }
                per_kit.push(json!({"kit": k + 1, "seed": a.seed + k as u64, "placed": ok, "lines": o.lines.len(), "complete": o.complete,
                    "retries": o.lines.iter().map(|l| l.retries).sum::<u32>(), "safety_stops": o.safety_stops, "sim_time_s": o.end_time_s}));
            }
            Err(e) => {
                *failures.entry(format!("setup:{e}")).or_default() += 1;
                per_kit.push(json!({"kit": k + 1, "error": e.to_string()}));
            }
        }
    }
    let n = a.kits;
    let (tm, tp) = mean_p95(&te);
    let (rm, rp) = mean_p95(&re);
    let csr = ok_containers as f64 / containers.max(1) as f64;
    let ksr = ok_kits as f64 / n as f64;
    let j = json!({
        "kits": n, "containers": containers,
        "container_success_rate": csr, "kit_success_rate": ksr,
        "container_ci95": wilson(ok_containers, containers), "kit_ci95": wilson(ok_kits, n),
        "localization": {"translation_error_mm": {"mean": tm, "p95": tp}, "orientation_error_deg": {"mean": rm, "p95": rp}},
        "failures": failures,
        "recovered_by_retry": recovered,
        "retries_per_kit": retries as f64 / n as f64,
        "safety_stops_per_kit": stops as f64 / n as f64,
        "wall_time_s": wall,
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&j).unwrap_or_default());
    } else {
        let ci = wilson(ok_containers, containers);
        let kci = wilson(ok_kits, n);
        println!("kits {n}, containers {containers}");
        println!("per container: {ok_containers}/{containers} = {:.2} % (95 % CI {:.2}–{:.2} %); study 96.66 %", csr * 100.0, ci[0] * 100.0, ci[1] * 100.0);
        println!(
            "per kit:       {ok_kits}/{n} = {:.2} % (95 % CI {:.2}–{:.2} %); study 80 %",
            ksr * 100.0,
            kci[0] * 100.0,
            kci[1] * 100.0
        );
        println!("localization:  mean {tm:.2} mm / {rm:.3}°, p95 {tp:.2} mm / {rp:.3}°");
        println!(
            "retries per kit {:.2}, safety stops per kit {:.2}; {wall:.1} s wall",
            retries as f64 / n as f64,
            stops as f64 / n as f64
        );
        for (k, v) in &failures {
            println!("  failed  {k}: {v}");
        }
        for (k, v) in &recovered {
            println!("  retried {k}: {v}");
        }
    }
    if let Some(out) = &a.out {
        std::fs::create_dir_all(out)
            .map_err(|e| CliError::Output(format!("{}: {e}", out.display())))?;
        let p = table_ii_page(
            out,
            &format!(
                "{ok_containers}/{containers} containers ({:.2} %, study 96.66 %) · {ok_kits}/{n} kits ({:.2} %, study 80 %)",
                csr * 100.0,
                ksr * 100.0
            ),
            &j,
            &per_kit,
            &te,
            &re,
        )?;
        write_page(out, &p)?;
    }
    Ok(if ok_kits == n {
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
fn table_ii_page(
    out: &Path,
    summary: &str,
    j: &serde_json::Value,
    per_kit: &[serde_json::Value],
    te: &[f64],
    re: &[f64],
) -> Result<Page, CliError> {
    let mut p = Page::new("Kitting success (Table II protocol)");
    p.paragraph(summary)
        .preformatted(&serde_json::to_string_pretty(j).unwrap_or_default());
    let cells: Vec<Vec<Cell>> = per_kit
        .iter()
        .map(|r| {
            let text = |v: &serde_json::Value| match v {
                serde_json::Value::String(s) => s.clone(),
                serde_json::Value::Null => String::new(),
                other => other.to_string(),
            };
            vec![
                text(&r["kit"]).into(),
                text(&r["seed"]).into(),
                format!("{}/{}", text(&r["placed"]), text(&r["lines"])).into(),
                text(&r["retries"]).into(),
                text(&r["safety_stops"]).into(),
                text(&r["error"]).into(),
                Cell::check(r["complete"] == true),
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
            "error",
            "",
        ],
        &cells,
    );
    error_histograms(&mut p, out, te, re)?;
    Ok(p)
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
        let kit = json!({"kit": 1, "error": evil});
        let html = table_ii_page(
            &out,
            evil,
            &json!({"failures": {evil: 1}}),
            &[kit],
            &[],
            &[],
        )
        .unwrap()
        .finish();
        assert!(
            !html.contains("<script>") && html.contains("&lt;script&gt;"),
            "{html}"
        );
        assert!(out.join("translation_error.svg").exists());
        let _ = std::fs::remove_dir_all(&out);
    }
}
