//! `kitpick bench`: perception figures on several sources (the work is in kitpick-bench).

use crate::error::CliError;
use clap::{Args, Subcommand};
use kitpick_bench::{all_cores, locate as lb, markers as mb, Source, Timing};
use serde_json::json;
use std::process::ExitCode;

/// Arguments of `kitpick bench`.
#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Container localization: time per stage, and the error where the truth is known.
    Locate(Common),
    /// Marker detection: time, and recall / false positives / corner RMS against a reference.
    Markers(MarkersArgs),
}

#[derive(Args)]
struct Common {
    /// Sources: `sim` (seeded simulator output), `shared` (the real data in
    /// KITPICK_SHARED_DATA, default ../shared/data) or files.
    #[arg(long, value_name = "sim|shared|FILE", num_args = 1.., default_value = "sim")]
    source: Vec<String>,
    /// Rayon threads; without it, both one thread and all cores are measured.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=256))]
    threads: Option<u32>,
    /// Timed runs per cloud or image after a warm-up; the fastest counts.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=1000))]
    repeat: u32,
    /// Seconds of untimed runs of the first item before any is timed: a
    /// host's clock may need sustained load to rise (criterion warms up
    /// too). Zero: only each item's one untimed run.
    #[arg(long, value_name = "SECONDS", default_value_t = 0.0, value_parser = warmup_seconds)]
    warmup: f64,
    /// Simulated items per group (locate: scenes per camera; markers: images per dictionary and size).
    #[arg(long, value_name = "N", default_value_t = 6, value_parser = clap::value_parser!(u64).range(1..=1000))]
    count: u64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct MarkersArgs {
    #[command(flatten)]
    common: Common,
    /// Dictionary searched for in image files (the simulated and shared images bring their own).
    #[arg(long, value_name = "NAME", default_value = "aruco_6x6_250")]
    dictionary: String,
}

/// A warm-up of 0–60 s.
fn warmup_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (0.0..=60.0).contains(&v) => Ok(v),
        Ok(_) => Err("must be 0 to 60 seconds".into()),
        Err(e) => Err(e.to_string()),
    }
}

fn bad(e: impl std::fmt::Display) -> CliError {
    CliError::BadInput(e.to_string())
}

/// The timing loop's settings at `threads` threads.
fn timing(c: &Common, threads: usize) -> Timing {
    Timing {
        repeat: c.repeat as usize,
        threads,
        warmup: std::time::Duration::from_secs_f64(c.warmup),
    }
}

fn thread_counts(c: &Common) -> Vec<usize> {
    match c.threads {
        Some(n) => vec![n as usize],
        None if all_cores() > 1 => vec![1, all_cores()],
        None => vec![1],
    }
}

/// Runs the command.
pub fn run(a: BenchArgs) -> Result<ExitCode, CliError> {
    match a.what {
        BenchWhat::Locate(c) => locate(c),
        BenchWhat::Markers(m) => markers(m),
    }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.digits$}"))
}

fn locate(c: Common) -> Result<ExitCode, CliError> {
    let mut cases = Vec::new();
    for s in &c.source {
        cases.extend(lb::cases(&Source::parse(s), c.count).map_err(bad)?);
    }
    let mut reports = Vec::new();
    for threads in thread_counts(&c) {
        let timing = timing(&c, threads);
        reports.extend(lb::run(&cases, &timing).map_err(bad)?);
    }
    if c.json {
        outln!("{}", json!({"benchmark": "locate", "groups": reports}));
        return Ok(ExitCode::SUCCESS);
    }
    outln!(
        "{:<40} {:>3} {:>5} {:>7} {:>9} {:>9}  {:<44} {:>7} {:>9} {:>9}",
        "group",
        "thr",
        "n",
        "points",
        "median",
        "fastest",
        "stages (median ms)",
        "found",
        "err mm",
        "max mm"
    );
    for r in &reports {
        let stages: Vec<String> = r
            .stages
            .iter()
            .filter(|s| s.0 != "total")
            .map(|(n, v)| format!("{n} {v:.2}"))
            .collect();
        outln!(
            "{:<40} {:>3} {:>5} {:>7} {:>7.2}ms {:>7.2}ms  {:<44} {:>7} {:>9} {:>9}",
            r.group,
            r.threads,
            r.clouds,
            r.points,
            r.total.median_ms,
            r.total.fastest_ms,
            stages.join(", "),
            format!("{}/{}", r.found, r.clouds),
            opt(r.median_error_mm, 2),
            opt(r.max_error_mm, 1),
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn markers(m: MarkersArgs) -> Result<ExitCode, CliError> {
    let c = &m.common;
    let mut cases = Vec::new();
    for s in &c.source {
        cases.extend(mb::cases(&Source::parse(s), c.count, &m.dictionary).map_err(bad)?);
    }
    let mut reports = Vec::new();
    for threads in thread_counts(c) {
        let timing = timing(c, threads);
        reports.extend(mb::run(&cases, &timing).map_err(bad)?);
    }
    if c.json {
        outln!("{}", json!({"benchmark": "markers", "groups": reports}));
        return Ok(ExitCode::SUCCESS);
    }
    outln!(
        "{:<28} {:>3} {:>6} {:>9} {:>9} {:>9} {:>8} {:>7} {:>4} {:>8}",
        "group",
        "thr",
        "images",
        "median",
        "fastest",
        "slowest",
        "markers",
        "recall",
        "FP",
        "RMS px"
    );
    for r in &reports {
        outln!(
            "{:<28} {:>3} {:>6} {:>7.2}ms {:>7.2}ms {:>7.2}ms {:>8} {:>7} {:>4} {:>8}",
            r.group,
            r.threads,
            r.images,
            r.detect.median_ms,
            r.detect.fastest_ms,
            r.detect.slowest_ms,
            r.detected,
            opt(r.recall, 3),
            r.false_positives.map_or("-".into(), |v| v.to_string()),
            opt(r.corner_rms_px, 3),
        );
    }
    Ok(ExitCode::SUCCESS)
}
