//! `kitpick`: the command-line front end of the kitting system.

mod args;
mod locate_cmd;
mod markers_cmd;
mod sim_cmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// kitpick — container kitting for a mobile manipulator (simulated by default).
///
/// Finds shelf containers in depth-camera point clouds, computes grasp poses,
/// and (in later releases) runs whole kitting missions against the built-in
/// warehouse simulator. All coordinates are metres in the camera optical
/// frame (x right, y down, z forward) unless stated otherwise.
#[derive(Parser)]
#[command(
    name = "kitpick",
    version,
    about = "kitpick — container kitting for a mobile manipulator (simulated by default)",
    long_about = None,
    after_help = "Try:\n  kitpick locate --demo                 localize a container in a simulated shelf scene\n  kitpick locate --cloud scan.pcd --json\n  kitpick markers --image shelf.png --dictionary aruco_6x6_250\n  kitpick sim markers --out DIR         write synthetic marker images with ground truth\n\nCoordinates are metres in the camera optical frame (x right, y down, z forward)."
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
    /// Write simulator outputs (synthetic marker images with ground truth).
    Sim(sim_cmd::SimArgs),
}

fn main() -> ExitCode {
    // Like other Unix tools, end quietly when the reader of our output goes
    // away (`kitpick … | head`) instead of panicking on a failed print.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread
    // starts; no handler is installed.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    match cli.command {
        Command::Locate(args) => locate_cmd::run(args),
        Command::Markers(args) => markers_cmd::run(args),
        Command::Sim(args) => sim_cmd::run(args),
    }
}
