//! `kitpick locate`.

use crate::args::parse_floats;
use crate::error::{CliError, EXIT_REFUSED};
use clap::Args;
use kitpick_cloud::{
    depth_to_cloud, read_cloud, read_depth_png, write_pcd_file, PcdEncoding, PointCloud,
};
use kitpick_geometry::{orientation_error, translation_error, PinholeIntrinsics, Pose, Vec3};
use kitpick_perception::{debug, FrontHint, Localization, LocateConfig, Locator};
use kitpick_sim::{ShelfScene, ShelfSceneConfig};
use serde_json::{json, Value};
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `kitpick locate`.
#[derive(Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["cloud", "depth", "demo", "replay"])))]
pub struct LocateArgs {
    /// Point cloud file (.pcd or .ply) in the camera optical frame, metres.
    #[arg(long, value_name = "FILE")]
    cloud: Option<PathBuf>,
    /// 16-bit depth PNG (value × depth-scale = metres along the optical axis, 0 = missing); needs --intrinsics.
    #[arg(long, value_name = "FILE.png", requires = "intrinsics")]
    depth: Option<PathBuf>,
    /// Run a journaled localization again: the hand depth cloud of record
    /// --seq of this journal, with the up vector, registered size and marker
    /// position the mission used, measured against the simulator's truth
    /// when the record has it (--up and --expect-* override).
    #[arg(long, value_name = "JOURNAL", requires = "seq")]
    replay: Option<PathBuf>,
    /// With --replay: the record's number (`kitpick journal show` lists them).
    #[arg(long, value_name = "N", requires = "replay")]
    seq: Option<i64>,
    /// Pinhole intrinsics of the depth image, pixels.
    #[arg(long, value_name = "FX,FY,CX,CY", allow_hyphen_values = true)]
    intrinsics: Option<String>,
    /// Metres per depth-PNG unit.
    #[arg(long, value_name = "S", default_value_t = 0.001)]
    depth_scale: f64,
    /// Simulate a shelf scene as the hand ToF camera sees it after marker alignment, and report the error against ground truth.
    #[arg(long)]
    demo: bool,
    /// Seed of the --demo scene.
    #[arg(long, default_value_t = 1, requires = "demo")]
    seed: u64,
    /// With --demo: a 640×480 camera instead of the 224×171 hand ToF.
    #[arg(long, requires = "demo")]
    vga: bool,
    /// With --demo: an ideal sensor (no noise, dropouts or flying pixels), to check for biases.
    #[arg(long, requires = "demo")]
    ideal: bool,
    /// With --demo: also write the simulated cloud to this PCD file (binary_compressed).
    #[arg(long, value_name = "FILE.pcd", requires = "demo")]
    save_cloud: Option<PathBuf>,
    /// Gravity-up direction in the camera frame [default: 0,-1,0; with --demo the scene's true up].
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    up: Option<String>,
    /// Registered front width and height, metres: among the candidate
    /// fronts prefer the one of this size (as the mission does with the site map's size).
    #[arg(long, value_name = "W,H")]
    expect_size: Option<String>,
    /// A point on the expected front's vertical centre line (e.g. the
    /// location marker under it), camera frame, metres: among the candidate
    /// fronts prefer the one there. Needs --expect-size.
    #[arg(
        long,
        value_name = "X,Y,Z",
        allow_hyphen_values = true,
        requires = "expect_size"
    )]
    expect_at: Option<String>,
    /// Print one JSON object on stdout instead of a summary.
    #[arg(long)]
    json: bool,
    /// Run the pipeline this many times and report the fastest (for benchmarks).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=1000))]
    repeat: u32,
    /// Write the segmentation and the container front's 2-D fit to this PNG.
    #[arg(long, value_name = "OUT.png")]
    debug_image: Option<PathBuf>,
}

/// Bad input or usage (exit 2).
fn bad(msg: impl std::fmt::Display) -> CliError {
    CliError::BadInput(msg.to_string())
}

/// Runs the command.
pub fn run(a: LocateArgs) -> Result<ExitCode, CliError> {
    let mut truth: Option<Pose> = None;
    let mut up_default = Vec3::new(0.0, -1.0, 0.0);
    let mut hint_default: Option<FrontHint> = None;
    let mut journaled: Option<bool> = None;
    let replay = match (&a.replay, a.seq) {
        (Some(j), Some(seq)) => Some(kitpick_mission::localization_replay(j, seq).map_err(bad)?),
        _ => None,
    };
    let cloud: PointCloud = if let Some(r) = &replay {
        truth = r.truth_camera_grasp;
        journaled = Some(r.ok);
        if let Some(q) = &r.query {
            up_default = Vec3::from(q.up);
            hint_default = Some(FrontHint {
                size: q.expect_size_m,
                at: q.expect_at_m.map(Vec3::from),
            });
        }
        read_cloud(&r.cloud).map_err(bad)?
    } else if let Some(p) = &a.cloud {
        match read_cloud(p) {
            Ok(c) => c,
            Err(e) => return Err(bad(e)),
        }
    } else if let Some(p) = &a.depth {
        let Some(ks) = a.intrinsics.as_deref() else {
            return Err(bad("--depth needs --intrinsics FX,FY,CX,CY"));
        };
        let k = match parse_floats(ks, 4, "--intrinsics") {
            Ok(v) => v,
            Err(e) => return Err(bad(e)),
        };
        if !(a.depth_scale.is_finite() && a.depth_scale > 0.0) {
            return Err(bad(format!(
                "--depth-scale must be a positive number, got {}",
                a.depth_scale
            )));
        }
        let img = match read_depth_png(p) {
            Ok(i) => i,
            Err(e) => return Err(bad(e)),
        };
        let k = PinholeIntrinsics {
            fx: k[0],
            fy: k[1],
            cx: k[2],
            cy: k[3],
            width: img.width,
            height: img.height,
        };
        if let Err(e) = k.validate() {
            return Err(bad(format!("--intrinsics: {e}")));
        }
        depth_to_cloud(&img, &k, a.depth_scale)
    } else {
        let cfg = ShelfSceneConfig {
            vga: a.vga,
            ideal: a.ideal,
            ..ShelfSceneConfig::default()
        };
        let scene = ShelfScene::generate(a.seed, &cfg);
        let frame = scene.render();
        truth = Some(scene.t_camera_grasp());
        up_default = scene.up_in_camera();
        if let Some(p) = &a.save_cloud {
            if let Err(e) = write_pcd_file(p, &frame.cloud, PcdEncoding::BinaryCompressed) {
                return Err(bad(e));
            }
        }
        frame.cloud
    };
    let up = match a.up.as_deref() {
        Some(s) => match parse_floats(s, 3, "--up") {
            Ok(v) => Vec3::new(v[0], v[1], v[2]),
            Err(e) => return Err(bad(e)),
        },
        None => up_default,
    };
    let mut cfg = LocateConfig::default();
    cfg.container.expect = hint_default;
    if let Some(s) = a.expect_size.as_deref() {
        let at = match a.expect_at.as_deref() {
            Some(s) => match parse_floats(s, 3, "--expect-at") {
                Ok(v) if v.iter().all(|x| x.is_finite()) => Some(Vec3::new(v[0], v[1], v[2])),
                Ok(_) => return Err(bad("--expect-at: coordinates must be finite")),
                Err(e) => return Err(bad(e)),
            },
            None => None,
        };
        match parse_floats(s, 2, "--expect-size") {
            Ok(v) if v.iter().all(|x| x.is_finite() && *x > 0.0) => {
                cfg.container.expect = Some(FrontHint {
                    size: [v[0], v[1]],
                    at,
                });
            }
            Ok(_) => return Err(bad("--expect-size: width and height must be positive")),
            Err(e) => return Err(bad(e)),
        }
    }
    // With --repeat, keep the fastest run (warm caches and one Locator's
    // buffers, as a robot calls it in a loop).
    let mut locator = Locator::new();
    let total = |l: &Localization| l.timing_ms.last().map_or(f64::MAX, |t| t.1);
    let mut result = locator.locate(&cloud, up, &cfg).cloned();
    for _ in 1..a.repeat {
        if let Ok(l) = locator.locate(&cloud, up, &cfg) {
            if result.as_ref().ok().is_none_or(|r| total(l) < total(r)) {
                result = Ok(l.clone());
            }
        }
    }
    let loc = match result {
        Ok(l) => l,
        Err(e) => {
            let name = a
                .cloud
                .as_ref()
                .or(a.depth.as_ref())
                .map(|p| p.display().to_string())
                .unwrap_or_else(|| "demo scene".into());
            return Err(bad(format!("{name}: {e}")));
        }
    };
    if let Some(p) = &a.debug_image {
        if let Err(e) = debug::render(&loc).save(p) {
            return Err(bad(format!(
                "{}: cannot write debug image: {e}",
                p.display()
            )));
        }
    }
    if a.json {
        let mut out = to_json(&loc, truth.as_ref());
        if let Some(ok) = journaled {
            out["journaled_accepted"] = json!(ok);
        }
        outln!("{out}");
    } else {
        print_summary(&loc, truth.as_ref(), cloud.len());
        if let Some(ok) = journaled {
            outln!(
                "  as journaled  {}",
                if ok { "accepted" } else { "rejected" }
            );
        }
    }
    Ok(if loc.container.is_some() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_REFUSED)
    })
}

fn v3(v: &Vec3) -> Value {
    json!([v.x, v.y, v.z])
}

fn errors(loc: &Localization, truth: Option<&Pose>) -> Option<(f64, f64)> {
    let (c, t) = (loc.container.as_ref()?, truth?);
    Some((
        translation_error(t, &c.t_camera_grasp),
        orientation_error(t, &c.t_camera_grasp),
    ))
}

fn to_json(loc: &Localization, truth: Option<&Pose>) -> Value {
    let planes: Vec<Value> = loc
        .planes
        .iter()
        .map(|p| json!({"normal": v3(&p.normal), "d": p.d, "inliers": p.inliers, "role": p.role}))
        .collect();
    let timing: serde_json::Map<String, Value> = loc
        .timing_ms
        .iter()
        .map(|(k, v)| (k.to_string(), json!(v)))
        .collect();
    let mut out = match &loc.container {
        Some(c) => {
            json!({
                "container": {
                    "grasp": kitpick_geometry::PoseRecord::from(&c.t_camera_grasp),
                    "corners": c.corners.iter().map(v3).collect::<Vec<_>>(),
                    "normal": v3(&c.normal),
                    "width": c.width,
                    "height": c.height,
                    "inliers": c.inliers,
                    "confidence": c.confidence,
                    "bottom_occluded": c.bottom_occluded,
                },
                "planes": planes,
                "timing_ms": timing,
            })
        }
        None => {
            json!({"container": null, "reason": loc.reason, "planes": planes, "timing_ms": timing})
        }
    };
    if let Some((te, re)) = errors(loc, truth) {
        out["ground_truth_error"] =
            json!({"translation_mm": te * 1e3, "orientation_deg": re.to_degrees()});
    }
    out
}

fn print_summary(loc: &Localization, truth: Option<&Pose>, n: usize) {
    let total = loc.timing_ms.last().map(|t| t.1).unwrap_or(0.0);
    match &loc.container {
        Some(c) => {
            let p = c.t_camera_grasp.translation.vector;
            outln!(
                "container front found ({} points of {n}, confidence {:.2})",
                c.inliers,
                c.confidence
            );
            outln!(
                "  grasp point   x {:+.1} mm  y {:+.1} mm  z {:+.1} mm (camera frame)",
                p.x * 1e3,
                p.y * 1e3,
                p.z * 1e3
            );
            let (r, pch, y) = c.t_camera_grasp.rotation.euler_angles();
            outln!(
                "  grasp frame   roll {:+.2}°  pitch {:+.2}°  yaw {:+.2}°",
                r.to_degrees(),
                pch.to_degrees(),
                y.to_degrees()
            );
            outln!(
                "  front         {:.0} mm wide, {:.0} mm high{}",
                c.width * 1e3,
                c.height * 1e3,
                if c.bottom_occluded {
                    " (bottom hidden)"
                } else {
                    ""
                }
            );
        }
        None => outln!(
            "no container found: {}",
            loc.reason.as_deref().unwrap_or("unknown")
        ),
    }
    let roles: Vec<String> = loc
        .planes
        .iter()
        .map(|p| format!("{:?}({})", p.role, p.inliers))
        .collect();
    outln!("  surfaces      {}", roles.join(" "));
    if let Some((te, re)) = errors(loc, truth) {
        outln!(
            "  vs. truth     {:.2} mm, {:.3}°",
            te * 1e3,
            re.to_degrees()
        );
    }
    outln!("  time          {total:.2} ms");
}
