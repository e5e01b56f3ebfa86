//! The registered size and the location marker as the mission passes them
//! (`FrontHint`): a dark, glossy front that breaks apart is completed to
//! its width, two fronts merged are split, and a front no segment holds is
//! found above its marker, while a front that fits is left as it is.

mod shelf;

use kitpick_geometry::Vec3;
use kitpick_perception::{locate, ContainerEstimate, FrontHint, LocateConfig};
use kitpick_sim::{DepthCamera, Scene, TofSurface};

const DEPTH: f64 = 0.28;
const H: f64 = 0.2;
/// The location marker: on the shelf front strip's face, under the target.
const MARKER: [f64; 3] = [0.0, -0.012, -0.01];

struct Case {
    scene: Scene,
    camera: DepthCamera,
    truth: Vec3,
}

fn case(w: f64, gap: f64, albedo: f64, tof: TofSurface, cam_z: f64) -> Case {
    let mut s = shelf::shelf(H + 0.08);
    let boxed = |x: f64, width: f64| {
        shelf::container(x, width, DEPTH, H)
            .with_albedo(albedo)
            .with_tof(tof)
    };
    s.add(boxed(0.0, w));
    s.add(boxed(w / 2.0 + gap + 0.1, 0.2));
    s.add(boxed(-w / 2.0 - gap - 0.1, 0.2));
    s.build_index();
    let (t_world_camera, grasp) = shelf::camera_facing(0.35, cam_z, H);
    Case {
        scene: s,
        camera: DepthCamera::hand_tof(t_world_camera),
        truth: grasp,
    }
}

/// The front found, with or without the hint of size `w` × H.
fn seen(c: &Case, w: f64, hint: bool, seed: u64) -> Option<ContainerEstimate> {
    let frame = c.camera.render(&c.scene, seed);
    let up = c.camera.t_world_camera.rotation.inverse() * Vec3::z();
    let at = c.camera.t_world_camera.inverse() * nalgebra::Point3::from(Vec3::from(MARKER));
    let mut cfg = LocateConfig::default();
    if hint {
        cfg.container.expect = Some(FrontHint {
            size: [w, H],
            at: Some(at.coords),
        });
    }
    locate(&frame.cloud, up, &cfg).unwrap().container
}

fn report(c: &Case, w: f64, hint: bool, seed: u64) -> (f64, f64) {
    match seen(c, w, hint, seed) {
        Some(e) => {
            let err = (e.t_camera_grasp.translation.vector - c.truth).norm() * 1e3;
            println!(
                "hint {hint} seed {seed}: {:.0} × {:.0} mm, conf {:.2}, grasp {err:.1} mm off",
                e.width * 1e3,
                e.height * 1e3,
                e.confidence
            );
            (e.width, err)
        }
        None => {
            println!("hint {hint} seed {seed}: none");
            (0.0, f64::INFINITY)
        }
    }
}

fn glossy_dark() -> TofSurface {
    TofSurface {
        multipath_bias: 0.015,
        wrap: false,
    }
}

#[test]
fn a_dark_glossy_front_that_breaks_apart_is_completed_to_its_registered_width() {
    // Head-on: a saturated disc in the middle, dropout everywhere, the
    // sides reading long. Without the hint the front comes out in pieces.
    let c = case(0.24, 0.012, 0.08, glossy_dark(), H / 2.0 + 0.03);
    let mut short_without = 0;
    for seed in 1..=4 {
        let (w0, _) = report(&c, 0.24, false, seed);
        short_without += usize::from((w0 - 0.24).abs() > 0.03);
        let (w, err) = report(&c, 0.24, true, seed);
        assert!((w - 0.24).abs() < 0.015, "seed {seed}: width {w:.3}");
        assert!(err < 5.0, "seed {seed}: grasp {err:.1} mm off");
    }
    assert!(
        short_without >= 3,
        "the case is no longer hard without the hint"
    );
}

#[test]
fn a_dark_front_seen_near_its_top_is_found_above_its_marker() {
    // The camera level with the front's top: of a dark front only the top
    // few centimetres are in view, and no segment holds them.
    let c = case(0.24, 0.012, 0.08, glossy_dark(), H + 0.07);
    for seed in 1..=4 {
        let (w, err) = report(&c, 0.24, true, seed);
        assert!((w - 0.24).abs() < 0.015, "seed {seed}: width {w:.3}");
        assert!(err < 5.0, "seed {seed}: grasp {err:.1} mm off");
    }
}

#[test]
fn a_front_that_fits_its_registered_size_is_left_as_it_is() {
    let c = case(0.24, 0.012, 0.5, glossy_dark(), H / 2.0 + 0.03);
    for seed in 1..=3 {
        let a = seen(&c, 0.24, false, seed).unwrap();
        let b = seen(&c, 0.24, true, seed).unwrap();
        assert_eq!(a.t_camera_grasp, b.t_camera_grasp);
        assert_eq!(
            (a.width, a.height, a.inliers),
            (b.width, b.height, b.inliers)
        );
    }
}

#[test]
fn the_same_seed_gives_the_same_completed_front() {
    let c = case(0.24, 0.012, 0.08, glossy_dark(), H + 0.07);
    let a = seen(&c, 0.24, true, 2).unwrap();
    let b = seen(&c, 0.24, true, 2).unwrap();
    assert_eq!(a.t_camera_grasp, b.t_camera_grasp);
}
