//! Two container fronts in one plane, side by side with a narrow gap (clean,
//! or partly filled by a thin divider standing in it, its face inside the
//! plane's band), must stay two fronts: the grasp lands on the one in the
//! middle of the view, not between them. Camera 0.35 m away (a 1 cm gap is
//! about 6 hand-ToF pixels), fronts 20 cm tall.

mod shelf;

use kitpick_geometry::Vec3;
use kitpick_sim::{DepthCamera, Object, ObjectKind, Scene};

/// Container depth, metres.
const DEPTH: f64 = 0.28;
/// Camera distance to the fronts, metres.
const DIST: f64 = 0.35;
/// Gap with the divider, metres.
const GAP: f64 = 0.012;
/// The divider's height, as a fraction of the fronts'.
const TOP: f64 = 0.6;

/// A board, its front strip, the board above, a back panel; the target
/// (`w` × `h`, front centre at x = 0, y = 0.04) and a coplanar neighbour of
/// width `nw` to its right with a `gap`; optionally a divider standing in
/// the gap up to `divider_top`. Returns the scene, camera and true grasp
/// point in the camera frame.
fn scene(
    w: f64,
    h: f64,
    nw: f64,
    gap: f64,
    divider_top: Option<f64>,
    vga: bool,
) -> (Scene, DepthCamera, Vec3) {
    let mut s = shelf::shelf(h + 0.08);
    let y_front = shelf::Y_FRONT;
    let boxed = |x: f64, width: f64| shelf::container(x, width, DEPTH, h).with_albedo(0.6);
    s.add(boxed(0.0, w));
    s.add(boxed(w / 2.0 + gap + nw / 2.0, nw));
    // A neighbour on the left too, farther off (the usual shelf).
    s.add(boxed(-w / 2.0 - 0.03 - 0.1, 0.2));
    if let Some(top) = divider_top {
        // A thin divider standing in the gap, its face 3 mm behind the fronts
        // (inside the plane's band), up to `top`: above it the gap shows the back.
        let sx = w / 2.0 + gap / 2.0;
        s.add(
            Object::cuboid(
                Vec3::new(sx, y_front + 0.003 + DEPTH / 2.0, top / 2.0),
                0.0,
                Vec3::new(0.95 * gap, DEPTH, top),
                ObjectKind::Container,
            )
            .with_albedo(0.5),
        );
    }
    s.build_index();
    let (t_world_camera, grasp) = shelf::camera_facing(DIST, h / 2.0 + 0.03, h);
    let camera = if vga {
        DepthCamera::vga(t_world_camera)
    } else {
        DepthCamera::hand_tof(t_world_camera)
    };
    (s, camera, grasp)
}

fn grasp_error_mm(w: f64, nw: f64, gap: f64, divider: Option<f64>, vga: bool, seed: u64) -> f64 {
    let h = 0.2;
    let (s, camera, truth) = scene(w, h, nw, gap, divider, vga);
    let c = shelf::front_seen(&s, &camera, seed);
    let got = c.t_camera_grasp.translation.vector;
    let e = (got - truth).norm() * 1e3;
    println!(
        "w {w} nw {nw} gap {gap} divider {divider:?} vga {vga} seed {seed}: front {:.0} mm wide, grasp off by {e:.1} mm ({:+.1}, {:+.1}, {:+.1})",
        c.width * 1e3,
        (got.x - truth.x) * 1e3,
        (got.y - truth.y) * 1e3,
        (got.z - truth.z) * 1e3
    );
    e
}

#[test]
fn coplanar_neighbours_one_centimetre_apart_are_two_fronts() {
    for seed in 1..=3 {
        for (w, nw) in [(0.24, 0.2), (0.2, 0.3)] {
            for vga in [false, true] {
                let e = grasp_error_mm(w, nw, 0.01, None, vga, seed);
                assert!(e < 6.0, "clean 1 cm gap (vga {vga}): grasp {e:.1} mm off");
            }
        }
    }
}

#[test]
fn coplanar_neighbours_with_a_thin_divider_in_the_gap_are_two_fronts() {
    for seed in 1..=3 {
        for (w, nw) in [(0.24, 0.2), (0.2, 0.3)] {
            let e = grasp_error_mm(w, nw, GAP, Some(TOP * 0.2), false, seed);
            assert!(e < 6.0, "1.2 cm gap with a divider: grasp {e:.1} mm off");
        }
    }
}
