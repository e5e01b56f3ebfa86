//! `kitpick sim`: the simulator's outputs on disk, for kitpick's own
//! commands and outside tools.

use clap::{Args, Subcommand};
use kitpick_markers::Dictionary;
use kitpick_sim::marker_images::{marker_image, MarkerImageConfig};
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `kitpick sim`.
#[derive(Args)]
pub struct SimArgs {
    #[command(subcommand)]
    what: SimCommand,
}

#[derive(Subcommand)]
enum SimCommand {
    /// Write seeded synthetic marker images (PNG) and their ground truth
    /// (truth.json: per image the IDs and corners, OpenCV pixel convention).
    Markers(MarkerSetArgs),
}

#[derive(Args)]
struct MarkerSetArgs {
    /// Output folder (created).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Marker dictionary (see `kitpick markers --help`).
    #[arg(long, value_name = "NAME", default_value = "aruco_6x6_250")]
    dictionary: String,
    /// Number of images.
    #[arg(long, default_value_t = 20)]
    count: u64,
    /// First seed; image k uses seed + k.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Image width, pixels.
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Image height, pixels.
    #[arg(long, default_value_t = 480)]
    height: u32,
}

/// Runs the command.
pub fn run(a: SimArgs) -> ExitCode {
    match a.what {
        SimCommand::Markers(m) => markers(m),
    }
}

fn markers(a: MarkerSetArgs) -> ExitCode {
    let fail = |m: String| {
        eprintln!("kitpick sim markers: {m}");
        ExitCode::from(2)
    };
    let Some(dict) = Dictionary::by_name(&a.dictionary) else {
        return fail(format!("unknown dictionary '{}'", a.dictionary));
    };
    if a.width < 64 || a.height < 64 || a.width > 8192 || a.height > 8192 {
        return fail(format!(
            "image size {}x{} must be between 64 and 8192 pixels a side",
            a.width, a.height
        ));
    }
    if let Err(e) = std::fs::create_dir_all(&a.out) {
        return fail(format!("{}: {e}", a.out.display()));
    }
    let big = a.width.min(a.height) >= 700;
    let cfg = MarkerImageConfig {
        width: a.width,
        height: a.height,
        side_px: (14.0, if big { 400.0 } else { 160.0 }),
        clutter: if big { 60 } else { 25 },
        ..MarkerImageConfig::default()
    };
    let mut images = Vec::new();
    for k in 0..a.count {
        let seed = a.seed + k;
        let img = marker_image(seed, &dict, &cfg);
        let name = format!("{}_{seed:05}.png", dict.name);
        if let Err(e) = img.image.save(a.out.join(&name)) {
            return fail(format!("{}: {e}", a.out.join(&name).display()));
        }
        images.push(json!({"file": name, "seed": seed, "markers": img.markers.iter().map(|m| json!({"id": m.id, "corners": m.corners})).collect::<Vec<_>>()}));
    }
    let truth =
        json!({"dictionary": dict.name, "width": a.width, "height": a.height, "images": images});
    if let Err(e) = std::fs::write(
        a.out.join("truth.json"),
        serde_json::to_string_pretty(&truth).unwrap_or_default(),
    ) {
        return fail(format!("{}: {e}", a.out.join("truth.json").display()));
    }
    println!(
        "wrote {} images of {} to {}",
        a.count,
        dict.name,
        a.out.display()
    );
    ExitCode::SUCCESS
}
