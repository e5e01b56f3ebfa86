//! `kitpick`: the command-line front end of the kitting system.

// First, so that every module below has its print macros.
#[macro_use]
mod out;
mod args;
mod bench_cmd;
mod demo_cmd;
mod error;
mod eval_cmd;
mod interrupt;
mod journal_cmd;
mod keys;
mod locate_cmd;
mod markers_cmd;
mod report;
#[cfg(feature = "spot")]
mod robot_cmd;
#[cfg(feature = "spot")]
mod serve_cmd;
mod sim_cmd;
#[cfg(feature = "spot")]
mod spot_run;
#[cfg(feature = "record")]
mod watch;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// kitpick — container kitting for a mobile manipulator (simulated by default).
///
/// Runs whole kitting missions against the built-in warehouse simulator,
/// finds shelf containers in depth-camera point clouds, detects fiducial
/// markers, and keeps a tamper-evident journal of every step. Coordinates
/// are metres; camera optical frames are x right, y down, z forward.
#[derive(Parser)]
#[command(
    name = "kitpick",
    version,
    about = "kitpick — container kitting for a mobile manipulator (simulated by default)",
    long_about = None,
    after_help = "Try:\n  kitpick demo                          a whole simulated kitting run (journal, evidence, report)\n  kitpick journal verify kitpick-demo/journal.sqlite\n  kitpick sim render --out DIR          renders of the simulated warehouse with ground truth\n  kitpick locate --demo                 localize a container in a simulated shelf scene\n  kitpick locate --cloud scan.pcd --json\n  kitpick markers --image shelf.png --dictionary aruco_6x6_250\n  kitpick sim markers --out DIR         write synthetic marker images with ground truth\n\nCoordinates are metres in the camera optical frame (x right, y down, z forward).\n\nExit codes: 0 kit complete (or the command did its work), 1 a line failed (journal verify: a bad record), 2 bad input or usage, 3 robot refused (locate: no container found), 4 storage failure (journal or evidence not written; the robot was stopped), 130 interrupted."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Localize the container in front of the hand camera and print its grasp pose.
    ///
    /// Reads a point cloud (PCD ascii/binary/binary_compressed, PLY ascii or
    /// binary little-endian) or a 16-bit depth PNG with intrinsics, or makes
    /// a simulated shelf scene with --demo. Exit codes: 0 container found,
    /// 3 no container found, 2 bad input.
    Locate(locate_cmd::LocateArgs),
    /// Detect ArUco / AprilTag markers in an image and estimate their poses.
    ///
    /// Dictionaries are OpenCV's predefined ones, bit for bit, so printed
    /// markers decode to the same IDs. Corners are in OpenCV's order (the
    /// printed marker's top-left, top-right, bottom-right, bottom-left) and
    /// pixel convention (centre of the top-left pixel = 0,0). Exit codes:
    /// 0 done (also when nothing was found), 2 bad input.
    Markers(markers_cmd::MarkersArgs),
    /// Write simulator outputs: renders of the warehouse, scenario files, synthetic marker images.
    Sim(sim_cmd::SimArgs),
    /// Run a whole simulated kitting order: navigate, align, localize, pick,
    /// place, with retries, the safety layer and the journal.
    ///
    /// Writes DIR/journal.sqlite, DIR/evidence/ and DIR/report.html. Exit
    /// codes: 0 the kit is complete, 1 a line failed (after its retry),
    /// 2 bad input (nothing moved), 4 storage failure (a journal record or
    /// evidence file could not be written: the robot was stopped at once;
    /// continue with --resume once the storage works), 130 interrupted.
    Demo(demo_cmd::DemoArgs),
    /// As `demo`, for a given scenario and order (same exit codes).
    Run(demo_cmd::DemoArgs),
    /// Verify or show a journal (exit codes: 0 verified, 1 a bad record, 2 bad input).
    Journal(journal_cmd::JournalArgs),
    /// Reproduce the study's experiments in the simulator: `localization`
    /// (Table I) and `kitting` (Table II).
    Eval(eval_cmd::EvalArgs),
    /// Perception benchmarks on several sources: `bench locate` and `bench
    /// markers` print time (single thread and all cores), the per-stage
    /// breakdown, and accuracy against the truth or OpenCV's detections.
    /// Exit codes: 0 done, 2 bad input.
    Bench(bench_cmd::BenchArgs),
    /// A real robot: `robot check spot://HOST` reads what it offers (moves nothing).
    #[cfg(feature = "spot")]
    Robot(robot_cmd::RobotArgs),
}

fn main() -> ExitCode {
    // SIGPIPE is left ignored, as Rust sets it: see `out` for why.
    let cli = Cli::parse();
    // Every command's error becomes its exit code here, and only here.
    let (name, result) = match cli.command {
        Command::Locate(args) => ("locate", locate_cmd::run(args)),
        Command::Markers(args) => ("markers", markers_cmd::run(args)),
        // `sim` prints its own one-line errors and exit codes (2 bad input).
        Command::Sim(args) => ("sim", Ok(sim_cmd::run(args))),
        Command::Demo(args) => ("demo", demo_cmd::run(args)),
        Command::Run(args) => ("run", demo_cmd::run_given(args)),
        Command::Journal(args) => ("journal", journal_cmd::run(args)),
        Command::Eval(args) => ("eval", eval_cmd::run(args)),
        Command::Bench(args) => ("bench", bench_cmd::run(args)),
        #[cfg(feature = "spot")]
        Command::Robot(args) => ("robot", robot_cmd::run(args)),
    };
    error::exit(name, result)
}
