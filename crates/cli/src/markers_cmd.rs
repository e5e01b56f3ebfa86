//! `kitpick markers`.

use crate::args::parse_floats;
use crate::error::CliError;
use clap::Args;
use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_filled_circle_mut, draw_line_segment_mut};
use kitpick_geometry::PinholeIntrinsics;
use kitpick_markers::{
    estimate_pose, DetectorConfig, Dictionary, Distortion, Marker, MarkerDetector, MarkerPose,
};
use serde_json::{json, Value};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Arguments of `kitpick markers`.
#[derive(Args)]
pub struct MarkersArgs {
    /// Image file (PNG, JPEG, PGM/PPM; colour is converted to grey).
    #[arg(long, value_name = "FILE")]
    image: PathBuf,
    /// Marker dictionary.
    #[arg(long, value_name = "NAME", long_help = dictionary_help())]
    dictionary: String,
    /// Marker side length (the black square), metres; with --intrinsics gives poses.
    #[arg(
        long,
        value_name = "M",
        requires = "intrinsics",
        allow_hyphen_values = true
    )]
    marker_size: Option<f64>,
    /// Camera intrinsics, pixels.
    #[arg(
        long,
        value_name = "FX,FY,CX,CY",
        requires = "marker_size",
        allow_hyphen_values = true
    )]
    intrinsics: Option<String>,
    /// Brown–Conrady distortion coefficients (OpenCV order).
    #[arg(
        long,
        value_name = "K1,K2,P1,P2,K3",
        requires = "intrinsics",
        allow_hyphen_values = true
    )]
    distortion: Option<String>,
    /// Print one JSON object on stdout instead of a summary.
    #[arg(long)]
    json: bool,
    /// Write the image with the detected markers drawn on it.
    #[arg(long, value_name = "OUT.png")]
    debug_image: Option<PathBuf>,
    /// Run the detection this many times and report the fastest (for benchmarks).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=1000))]
    repeat: u32,
}

fn dictionary_help() -> String {
    let names: Vec<&str> = Dictionary::names().collect();
    format!("Marker dictionary, one of: {}", names.join(", "))
}

/// Bad input or usage (exit 2).
fn bad(msg: impl std::fmt::Display) -> CliError {
    CliError::BadInput(msg.to_string())
}

/// Runs the command.
pub fn run(a: MarkersArgs) -> Result<ExitCode, CliError> {
    let t0 = Instant::now();
    let Some(dict) = Dictionary::by_name(&a.dictionary) else {
        return Err(bad(format!(
            "unknown dictionary '{}' (see --help for the list)",
            a.dictionary
        )));
    };
    let camera = match (a.marker_size, a.intrinsics.as_deref()) {
        (Some(side), Some(k)) => {
            if !(side.is_finite() && side > 0.0) {
                return Err(bad(format!(
                    "--marker-size must be a positive length in metres, got {side}"
                )));
            }
            let k = match parse_floats(k, 4, "--intrinsics") {
                Ok(v) => v,
                Err(e) => return Err(bad(e)),
            };
            let dist = match a
                .distortion
                .as_deref()
                .map(|d| parse_floats(d, 5, "--distortion"))
            {
                Some(Err(e)) => return Err(bad(e)),
                Some(Ok(d)) => Some(Distortion {
                    k1: d[0],
                    k2: d[1],
                    p1: d[2],
                    p2: d[3],
                    k3: d[4],
                }),
                None => None,
            };
            Some((side, k, dist))
        }
        _ => None,
    };
    let img = match image::ImageReader::open(&a.image).and_then(|r| r.with_guessed_format()) {
        Ok(r) => match r.decode() {
            Ok(i) => i.to_luma8(),
            Err(e) => {
                return Err(bad(format!(
                    "{}: not a readable image: {e}",
                    a.image.display()
                )))
            }
        },
        Err(e) => return Err(bad(format!("{}: {e}", a.image.display()))),
    };
    let intrinsics = camera.as_ref().map(|(_, k, _)| PinholeIntrinsics {
        fx: k[0],
        fy: k[1],
        cx: k[2],
        cy: k[3],
        width: img.width(),
        height: img.height(),
    });
    if let Some(Err(e)) = intrinsics.map(|k| k.validate()) {
        return Err(bad(format!("--intrinsics: {e}")));
    }
    let mut markers = Vec::new();
    let mut detect_ms = f64::MAX;
    let mut detector = MarkerDetector::default();
    for _ in 0..a.repeat {
        let td = Instant::now();
        markers = detector.detect(&img, &dict, &DetectorConfig::default());
        detect_ms = detect_ms.min(td.elapsed().as_secs_f64() * 1e3);
    }
    let poses: Vec<Option<MarkerPose>> = markers
        .iter()
        .map(|m| match (&camera, &intrinsics) {
            (Some((side, _, dist)), Some(k)) => estimate_pose(&m.corners, *side, k, dist.as_ref()),
            _ => None,
        })
        .collect();
    if let Some(p) = &a.debug_image {
        if let Err(e) = draw(&img, &markers).save(p) {
            return Err(bad(format!(
                "{}: cannot write debug image: {e}",
                p.display()
            )));
        }
    }
    let total_ms = t0.elapsed().as_secs_f64() * 1e3;
    if a.json {
        let list: Vec<Value> = markers
            .iter()
            .zip(&poses)
            .map(|(m, p)| {
                let mut v = json!({"id": m.id, "corners": m.corners, "hamming": m.hamming});
                if let Some(p) = p {
                    let t = kitpick_geometry::PoseRecord::from(&p.best.t_camera_marker);
                    v["pose"] = json!({
                        "position": t.position,
                        "orientation_xyzw": t.orientation_xyzw,
                        "reprojection_error_px": p.best.reprojection_error_px,
                        "ambiguity": p.ambiguity,
                        "orientation_std_deg": p.best.orientation_std.to_degrees(),
                        "position_std_m": p.best.position_std,
                    });
                }
                v
            })
            .collect();
        outln!(
            "{}",
            json!({"markers": list, "timing_ms": {"detect": detect_ms, "total": total_ms}})
        );
    } else {
        outln!(
            "{} marker(s) of {} in {}",
            markers.len(),
            dict.name,
            a.image.display()
        );
        for (m, p) in markers.iter().zip(&poses) {
            let c = m.corners[0];
            out!("  id {:4}  top-left ({:.1}, {:.1})", m.id, c[0], c[1]);
            if let Some(p) = p {
                let t = p.best.t_camera_marker.translation;
                out!(
                    "  at ({:+.3}, {:+.3}, {:+.3}) m, reprojection {:.2} px, ambiguity {:.2}",
                    t.x,
                    t.y,
                    t.z,
                    p.best.reprojection_error_px,
                    p.ambiguity
                );
            }
            outln!();
        }
        outln!("  detection {detect_ms:.2} ms");
    }
    Ok(ExitCode::SUCCESS)
}

fn draw(img: &image::GrayImage, markers: &[Marker]) -> RgbImage {
    let mut out = RgbImage::from_fn(img.width(), img.height(), |x, y| {
        let v = img.get_pixel(x, y).0[0];
        Rgb([v, v, v])
    });
    for m in markers {
        for k in 0..4 {
            let (a, b) = (m.corners[k], m.corners[(k + 1) % 4]);
            draw_line_segment_mut(
                &mut out,
                (a[0] as f32, a[1] as f32),
                (b[0] as f32, b[1] as f32),
                Rgb([40, 220, 60]),
            );
        }
        let c = m.corners[0];
        draw_filled_circle_mut(
            &mut out,
            (c[0].round() as i32, c[1].round() as i32),
            3,
            Rgb([255, 40, 40]),
        );
    }
    out
}
