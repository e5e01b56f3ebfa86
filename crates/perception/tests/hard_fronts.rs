//! The hard world's container fronts: dark (the ToF camera loses about half
//! the pixels) and glossy (a saturated disc head-on, multipath reading long
//! near the side and bottom edges) must come out as one front of the right
//! size, confident, with the grasp where it belongs; two dark fronts 1 cm
//! apart in one plane stay two. Camera 0.35 m away, fronts 20 cm tall.

mod shelf;

use kitpick_geometry::Vec3;
use kitpick_sim::{DepthCamera, Scene, TofSurface};

/// Container depth, metres.
const DEPTH: f64 = 0.28;
/// Front height, metres.
const H: f64 = 0.2;

/// A board with its front strip, the board above and a back panel; the
/// target (`w` wide, front centre at x = 0) and a neighbour of the same look
/// `gap` to its right. Returns the scene, camera and true grasp point (camera frame).
fn scene(w: f64, gap: f64, albedo: f64, tof: TofSurface) -> (Scene, DepthCamera, Vec3) {
    let mut s = shelf::shelf(H + 0.08);
    let boxed = |x: f64, width: f64| {
        shelf::container(x, width, DEPTH, H)
            .with_albedo(albedo)
            .with_tof(tof)
    };
    s.add(boxed(0.0, w));
    s.add(boxed(w / 2.0 + gap + 0.1, 0.2));
    s.add(boxed(-w / 2.0 - 0.03 - 0.1, 0.2).with_albedo(0.6));
    s.build_index();
    let (t_world_camera, grasp) = shelf::camera_facing(0.35, H / 2.0 + 0.03, H);
    (s, DepthCamera::hand_tof(t_world_camera), grasp)
}

/// Grasp error (mm), confidence and width (m) of the front found.
fn run(w: f64, gap: f64, albedo: f64, tof: TofSurface, seed: u64) -> (f64, f64, f64) {
    let (s, camera, truth) = scene(w, gap, albedo, tof);
    let c = shelf::front_seen(&s, &camera, seed);
    let e = (c.t_camera_grasp.translation.vector - truth).norm() * 1e3;
    println!(
        "w {w} gap {gap} albedo {albedo} {tof:?} seed {seed}: {:.0} × {:.0} mm, conf {:.2}, grasp off by {e:.1} mm",
        c.width * 1e3,
        c.height * 1e3,
        c.confidence
    );
    (e, c.confidence, c.width)
}

#[test]
fn a_dark_front_is_one_confident_front_of_its_size() {
    for seed in 1..=3 {
        let (e, conf, width) = run(0.24, 0.03, 0.08, TofSurface::default(), seed);
        assert!(e < 6.0, "grasp {e:.1} mm off");
        assert!(conf >= 0.5, "confidence {conf:.2}");
        assert!((width - 0.24).abs() < 0.03, "width {width:.3}");
    }
}

#[test]
fn a_glossy_front_is_one_confident_front_of_its_size() {
    let glossy = TofSurface {
        multipath_bias: 0.015,
        wrap: false,
    };
    for seed in 1..=3 {
        let (e, conf, width) = run(0.24, 0.03, 0.5, glossy, seed);
        assert!(e < 6.0, "grasp {e:.1} mm off");
        assert!(conf >= 0.5, "confidence {conf:.2}");
        assert!((width - 0.24).abs() < 0.03, "width {width:.3}");
    }
}

#[test]
fn dark_coplanar_neighbours_one_centimetre_apart_are_two_fronts() {
    for seed in 1..=3 {
        let (e, _, width) = run(0.24, 0.01, 0.08, TofSurface::default(), seed);
        assert!(e < 6.0, "grasp {e:.1} mm off");
        assert!((width - 0.24).abs() < 0.03, "width {width:.3}");
    }
}
