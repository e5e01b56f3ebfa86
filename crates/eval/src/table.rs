//! Table II (success per container and per kit, failures by step and
//! reason, retries and protective stops) from the records of the kits run.

use crate::stats::{mean_p95, wilson};
use kitpick_mission::KitOutcome;
use kitpick_sim::motion_truth::{NearMotion, NearMotionSummary};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One kit of an evaluation: its index (0-based), its seed and what happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KitRecord {
    /// Index of the kit in the evaluation, 0-based.
    pub kit: usize,
    /// The kit's seed (the evaluation's base seed + `kit`).
    pub seed: u64,
    /// The kit's outcome, or why it could not be set up.
    pub result: KitResult,
    /// Protective stops with nobody within the protective distance, by the
    /// simulator's ground truth.
    #[serde(default)]
    pub needless_stops: u32,
    /// Frames the simulator rendered for the kit.
    #[serde(default)]
    pub frames_rendered: u64,
    /// Commanded motion with a person within the protective distance, by
    /// the simulator's ground truth.
    #[serde(default)]
    pub near_motion: NearMotionSummary,
}

/// What running one kit gave.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KitResult {
    /// The mission ran the order to its end.
    Outcome(KitOutcome),
    /// The kit could not be run (its setup failed).
    Error(String),
}

/// Mean and 95th percentile of one error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeanP95 {
    /// Mean.
    pub mean: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
}

/// Localization errors against the simulator's ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LocalizationErrors {
    /// Translation error, millimetres.
    pub translation_error_mm: MeanP95,
    /// Orientation error, degrees.
    pub orientation_error_deg: MeanP95,
}

/// Table II of the study over a set of kits.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TableII {
    /// Kits run.
    pub kits: usize,
    /// Kits with every line placed.
    pub complete_kits: usize,
    /// Containers (order lines) in all kits.
    pub containers: usize,
    /// Containers placed and verified.
    pub placed_containers: usize,
    /// Placed / all containers.
    pub container_success_rate: f64,
    /// Complete / all kits.
    pub kit_success_rate: f64,
    /// Wilson 95 % interval of the container success rate.
    pub container_ci95: [f64; 2],
    /// Wilson 95 % interval of the kit success rate.
    pub kit_ci95: [f64; 2],
    /// Localization errors over the lines localized.
    pub localization: LocalizationErrors,
    /// Lines that failed, by `step:reason` (`setup:…` for kits that could not run).
    pub failures: BTreeMap<String, usize>,
    /// Failures a retry recovered from, by `step:reason`.
    pub recovered_by_retry: BTreeMap<String, usize>,
    /// Retries per kit.
    pub retries_per_kit: f64,
    /// Protective stops per kit.
    pub safety_stops_per_kit: f64,
    /// Protective stops per kit with nobody within the protective distance
    /// (simulator ground truth).
    pub needless_stops_per_kit: f64,
    /// Frames the simulator rendered per kit (what a kit costs to simulate).
    pub frames_per_kit: f64,
    /// Seconds per kit the robot was commanded to move (base or arm) while
    /// a person was within the protective distance (simulator ground truth).
    pub unprotected_motion_s_per_kit: f64,
    /// Late stops per kit: a person's visit inside the protective distance
    /// (up to a protective stop) in which the robot moved under a command
    /// for longer than one check interval, so the safety layer saw the
    /// person late or not at all.
    pub late_stops_per_kit: f64,
    /// The nearest a person came to the base while the robot was commanded
    /// to move, over all kits, metres (None: nobody came inside the distance).
    pub nearest_person_in_motion_m: Option<f64>,
    /// The nearest a person came during a late stop's motion, over all
    /// kits, metres (None: no late stops).
    pub nearest_person_in_late_stop_m: Option<f64>,
}

/// One row of the per-kit table of a report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KitRow {
    /// Kit number, 1-based.
    pub kit: usize,
    /// The kit's seed.
    pub seed: u64,
    /// Lines placed.
    pub placed: usize,
    /// Lines in the order.
    pub lines: usize,
    /// Every line placed.
    pub complete: bool,
    /// Retries used.
    pub retries: u32,
    /// Protective stops.
    pub safety_stops: u32,
    /// Late stops (see [`TableII::late_stops_per_kit`]), in time order.
    pub late_stops: Vec<NearMotion>,
    /// Why the kit could not run, if it could not.
    pub error: Option<String>,
}

impl TableII {
    /// The table over `records` (in any order: they are taken in kit order,
    /// so that the same kits give the same figures to the last bit however
    /// they were split up and run).
    pub fn from_records(records: &[KitRecord]) -> Self {
        let mut sorted: Vec<&KitRecord> = records.iter().collect();
        sorted.sort_by_key(|r| r.kit);
        let (mut containers, mut placed, mut complete) = (0, 0, 0);
        let mut failures: BTreeMap<String, usize> = BTreeMap::new();
        let mut recovered: BTreeMap<String, usize> = BTreeMap::new();
        let (mut retries, mut stops, mut needless, mut frames) = (0u64, 0u64, 0u64, 0u64);
        let (mut unprotected_s, mut late) = (0.0, 0u64);
        let (mut nearest, mut nearest_late) = (None::<f64>, None::<f64>);
        let nearer = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        for r in sorted {
            needless += u64::from(r.needless_stops);
            frames += r.frames_rendered;
            unprotected_s += r.near_motion.seconds;
            late += r.near_motion.late.len() as u64;
            nearest = nearer(nearest, r.near_motion.nearest_m);
            nearest_late = nearer(nearest_late, r.near_motion.nearest_late_m());
            match &r.result {
                KitResult::Outcome(o) => {
                    containers += o.lines.len();
                    placed += o.lines.iter().filter(|l| l.ok).count();
                    complete += o.complete as usize;
                    stops += u64::from(o.safety_stops);
                    for l in &o.lines {
                        retries += u64::from(l.retries);
                        if let (Some(s), Some(why)) = (&l.failed_step, &l.reason) {
                            *failures.entry(format!("{s}:{why}")).or_default() += 1;
                        }
                        if l.ok {
                            for (s, why) in &l.failures {
                                *recovered.entry(format!("{s}:{why}")).or_default() += 1;
                            }
                        }
                    }
                }
                KitResult::Error(e) => *failures.entry(format!("setup:{e}")).or_default() += 1,
            }
        }
        let n = records.len();
        let (te, re) = Self::localization_errors(records);
        let (tm, tp) = mean_p95(&te);
        let (rm, rp) = mean_p95(&re);
        Self {
            kits: n,
            complete_kits: complete,
            containers,
            placed_containers: placed,
            container_success_rate: placed as f64 / containers.max(1) as f64,
            kit_success_rate: complete as f64 / n.max(1) as f64,
            container_ci95: wilson(placed, containers),
            kit_ci95: wilson(complete, n),
            localization: LocalizationErrors {
                translation_error_mm: MeanP95 { mean: tm, p95: tp },
                orientation_error_deg: MeanP95 { mean: rm, p95: rp },
            },
            failures,
            recovered_by_retry: recovered,
            retries_per_kit: retries as f64 / n.max(1) as f64,
            safety_stops_per_kit: stops as f64 / n.max(1) as f64,
            needless_stops_per_kit: needless as f64 / n.max(1) as f64,
            frames_per_kit: frames as f64 / n.max(1) as f64,
            unprotected_motion_s_per_kit: unprotected_s / n.max(1) as f64,
            late_stops_per_kit: late as f64 / n.max(1) as f64,
            nearest_person_in_motion_m: nearest,
            nearest_person_in_late_stop_m: nearest_late,
        }
    }

    /// The localization errors of every localized line of `records`, in kit
    /// order: translation (mm) and orientation (degrees).
    pub fn localization_errors(records: &[KitRecord]) -> (Vec<f64>, Vec<f64>) {
        let mut sorted: Vec<&KitRecord> = records.iter().collect();
        sorted.sort_by_key(|r| r.kit);
        let (mut te, mut re) = (Vec::new(), Vec::new());
        for r in sorted {
            if let KitResult::Outcome(o) = &r.result {
                for l in &o.lines {
                    te.extend(l.translation_error_mm);
                    re.extend(l.orientation_error_deg);
                }
            }
        }
        (te, re)
    }

    /// Whether every kit was completed.
    pub fn all_complete(&self) -> bool {
        self.complete_kits == self.kits
    }

    /// The table as pretty JSON with sorted keys (the `--json` output).
    pub fn to_json(&self) -> String {
        // Through a Value, whose maps are sorted: the key order of earlier
        // releases, and one text for one table.
        serde_json::to_value(self)
            .and_then(|v| serde_json::to_string_pretty(&v))
            .unwrap_or_default()
    }

    /// The per-kit rows of `records`, in kit order.
    pub fn rows(records: &[KitRecord]) -> Vec<KitRow> {
        let mut rows: Vec<KitRow> = records
            .iter()
            .map(|r| match &r.result {
                KitResult::Outcome(o) => KitRow {
                    kit: r.kit + 1,
                    seed: r.seed,
                    placed: o.lines.iter().filter(|l| l.ok).count(),
                    lines: o.lines.len(),
                    complete: o.complete,
                    retries: o.lines.iter().map(|l| l.retries).sum(),
                    safety_stops: o.safety_stops,
                    late_stops: r.near_motion.late.clone(),
                    error: None,
                },
                KitResult::Error(e) => KitRow {
                    kit: r.kit + 1,
                    seed: r.seed,
                    placed: 0,
                    lines: 0,
                    complete: false,
                    retries: 0,
                    safety_stops: 0,
                    late_stops: Vec::new(),
                    error: Some(e.clone()),
                },
            })
            .collect();
        rows.sort_by_key(|r| r.kit);
        rows
    }
}

/// A distance for the terminal, or "none".
fn metres(d: Option<f64>) -> String {
    d.map_or_else(|| "none".into(), |d| format!("{d:.2} m"))
}

impl std::fmt::Display for TableII {
    /// The table as the terminal shows it, beside the study's figures.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (ci, kci) = (self.container_ci95, self.kit_ci95);
        let loc = &self.localization;
        writeln!(f, "kits {}, containers {}", self.kits, self.containers)?;
        writeln!(
            f,
            "per container: {}/{} = {:.2} % (95 % CI {:.2}–{:.2} %); study 96.66 %",
            self.placed_containers,
            self.containers,
            self.container_success_rate * 100.0,
            ci[0] * 100.0,
            ci[1] * 100.0
        )?;
        writeln!(
            f,
            "per kit:       {}/{} = {:.2} % (95 % CI {:.2}–{:.2} %); study 80 %",
            self.complete_kits,
            self.kits,
            self.kit_success_rate * 100.0,
            kci[0] * 100.0,
            kci[1] * 100.0
        )?;
        writeln!(
            f,
            "localization:  mean {:.2} mm / {:.3}°, p95 {:.2} mm / {:.3}°",
            loc.translation_error_mm.mean,
            loc.orientation_error_deg.mean,
            loc.translation_error_mm.p95,
            loc.orientation_error_deg.p95
        )?;
        write!(
            f,
            "retries per kit {:.2}, safety stops per kit {:.2} ({:.2} needless: nobody within the protective distance); {:.0} frames rendered per kit",
            self.retries_per_kit,
            self.safety_stops_per_kit,
            self.needless_stops_per_kit,
            self.frames_per_kit
        )?;
        write!(
            f,
            "\nmoving with a person inside the protective distance: {:.2} s per kit (nearest {}), {:.2} late stops per kit (longer than one check; nearest {})",
            self.unprotected_motion_s_per_kit,
            metres(self.nearest_person_in_motion_m),
            self.late_stops_per_kit,
            metres(self.nearest_person_in_late_stop_m),
        )?;
        for (k, v) in &self.failures {
            write!(f, "\n  failed  {k}: {v}")?;
        }
        for (k, v) in &self.recovered_by_retry {
            write!(f, "\n  retried {k}: {v}")?;
        }
        Ok(())
    }
}
