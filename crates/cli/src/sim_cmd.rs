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
    /// Render the warehouse from standard robot viewpoints (an overview of
    /// each rack, the hand in front of each shelf location after alignment,
    /// the trolley): every body and hand camera's greyscale PNG, 16-bit depth
    /// PNG (mm), PCD cloud and label image, with intrinsics, camera poses and
    /// ground truth as JSON.
    Render(RenderArgs),
    /// Print or check scenario files.
    Scenario(ScenarioArgs),
    /// Serve the simulated warehouse as a Boston Dynamics Spot over Spot's
    /// gRPC API (TLS, user/password auth, E-Stop, lease, power, state,
    /// commands, images), for the official Spot SDK or `kitpick run`.
    #[cfg(feature = "spot")]
    Serve(crate::serve_cmd::ServeArgs),
}

#[derive(Args)]
struct RenderArgs {
    /// Scenario file (TOML); the built-in default when not given.
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Seed of the world's variation and the sensor noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output folder (created).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Simulated time of the renders, seconds (moves the people).
    #[arg(long, default_value_t = 0.0)]
    time: f64,
    /// Also record the views with their ground truth for Foxglove into
    /// FILE (MCAP; README: "Watch a run").
    #[cfg(feature = "record")]
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
}

#[derive(Args)]
struct ScenarioArgs {
    /// Print the built-in default scenario (a documented TOML file).
    #[arg(long)]
    print_default: bool,
    /// Check a scenario file and print what it describes.
    #[arg(long, value_name = "FILE")]
    check: Option<PathBuf>,
    /// Print the site file (TOML) a scenario implies ("default" for the
    /// built-in one): what `kitpick run --robot spot://… --site FILE` reads.
    #[arg(long, value_name = "SCENARIO")]
    site_of: Option<PathBuf>,
}

pub use kitpick_sim::Scenario;

/// Reads and validates a scenario file, or the default; errors name the file and line.
pub fn load_scenario(
    path: Option<&std::path::Path>,
) -> Result<Scenario, kitpick_sim::ScenarioFileError> {
    Scenario::load(path)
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
        SimCommand::Render(r) => render(r),
        SimCommand::Scenario(s) => scenario(s),
        #[cfg(feature = "spot")]
        SimCommand::Serve(s) => crate::serve_cmd::run(s),
    }
}

fn render(a: RenderArgs) -> ExitCode {
    let fail = |m: String| {
        errln!("kitpick sim render: {m}");
        ExitCode::from(2)
    };
    let scenario = match load_scenario(a.scenario.as_deref()) {
        Ok(s) => s,
        Err(e) => return fail(e.to_string()),
    };
    if !(a.time.is_finite() && a.time >= 0.0) {
        return fail(format!(
            "--time {} must be a non-negative number of seconds",
            a.time
        ));
    }
    let mut world = kitpick_sim::World::new(&scenario, a.seed);
    world.set_time(a.time);
    let t0 = std::time::Instant::now();
    #[cfg(feature = "record")]
    let written = match &a.record {
        None => kitpick_sim::export::write_render_set(&world, &a.out),
        Some(p) => {
            let sinks = match kitpick_record::Sinks::open(Some(p), None) {
                Ok(s) => s,
                Err(e) => return fail(e.to_string()),
            };
            let mut rec = kitpick_record::RenderRecorder::new(sinks, &world);
            let r = kitpick_sim::export::write_render_set_with(
                &world,
                &a.out,
                &mut |view, cam, _, f| rec.on_render(&world, view, cam, f),
            );
            match rec.close() {
                Ok(()) => r,
                Err(e) => r.and(Err(e.to_string())),
            }
        }
    };
    #[cfg(not(feature = "record"))]
    let written = kitpick_sim::export::write_render_set(&world, &a.out);
    match written {
        Ok(views) => {
            outln!(
                "rendered {} views of \"{}\" (seed {}) to {} in {:.1} s: {}",
                views.len(),
                scenario.name,
                a.seed,
                a.out.display(),
                t0.elapsed().as_secs_f64(),
                views.join(", ")
            );
            ExitCode::SUCCESS
        }
        Err(e) => fail(e),
    }
}

fn scenario(a: ScenarioArgs) -> ExitCode {
    if a.print_default {
        out!("{}", kitpick_sim::DEFAULT_SCENARIO);
        return ExitCode::SUCCESS;
    }
    if let Some(p) = a.site_of {
        let path = (p.as_os_str() != "default").then_some(p.as_path());
        return match load_scenario(path) {
            Ok(s) => {
                let site = crate::demo_cmd::site_from_world(&kitpick_sim::World::new(&s, 0));
                out!("{}", site.to_toml());
                ExitCode::SUCCESS
            }
            Err(e) => {
                errln!("kitpick sim scenario: {e}");
                ExitCode::from(2)
            }
        };
    }
    let Some(path) = a.check else {
        errln!("kitpick sim scenario: give --print-default, --check FILE or --site-of SCENARIO");
        return ExitCode::from(2);
    };
    match load_scenario(Some(&path)) {
        Ok(s) => {
            let w = kitpick_sim::World::new(&s, 0);
            outln!(
                "{}: \"{}\" — {} rack(s), {} shelf locations, {} containers, trolley {} with {} slots, {} obstacle(s), {} person(s), {} scene objects",
                path.display(),
                s.name,
                w.racks.len(),
                w.racks.iter().map(|r| r.locations.len()).sum::<usize>(),
                w.containers.len(),
                w.trolley.id,
                w.trolley.slots.len(),
                s.obstacles.len(),
                s.people.len(),
                w.scene.objects.len()
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            errln!("kitpick sim scenario: {e}");
            ExitCode::from(2)
        }
    }
}

fn markers(a: MarkerSetArgs) -> ExitCode {
    let fail = |m: String| {
        errln!("kitpick sim markers: {m}");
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
    outln!(
        "wrote {} images of {} to {}",
        a.count,
        dict.name,
        a.out.display()
    );
    ExitCode::SUCCESS
}
