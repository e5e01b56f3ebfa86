//! Marker pose accuracy on renders with known pose (issue targets: position
//! error ≤ 1 % of the distance, orientation ≤ 1° where the pose is not
//! ambiguous, and the ambiguity flag set where it is).

use kitpick_geometry::{orientation_error, PinholeIntrinsics, Pose};
use kitpick_markers::{detect_markers, estimate_pose, DetectorConfig, Dictionary};
use kitpick_sim::marker_images::{marker_at_pose, Look};
use nalgebra::{Translation3, UnitQuaternion, Vector3};

/// Callers reject poses whose two IPPE solutions explain the corners this
/// equally well, or whose orientation is this uncertain (1 σ).
const AMBIGUOUS: f64 = 0.6;
const MAX_ORIENTATION_STD_DEG: f64 = 0.8;

fn camera() -> PinholeIntrinsics {
    PinholeIntrinsics::from_fov(640, 480, 60f64.to_radians(), 47f64.to_radians())
}

/// Marker facing the camera, turned `angle` about a horizontal axis `axis`.
fn pose(dist: f64, angle: f64, axis: f64, offset: (f64, f64)) -> Pose {
    // Facing the camera: marker z towards the camera (−z of the camera), y up (−y).
    let facing = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let tilt = UnitQuaternion::from_axis_angle(
        &nalgebra::Unit::new_normalize(Vector3::new(axis.cos(), axis.sin(), 0.0)),
        angle,
    );
    Pose::from_parts(
        Translation3::new(offset.0 * dist, offset.1 * dist, dist),
        tilt * facing,
    )
}

#[test]
fn pose_accuracy_and_ambiguity() {
    let dict = Dictionary::by_name("aruco_6x6_250").unwrap();
    let k = camera();
    let mut worst_pos = 0.0f64;
    let mut worst_rot = 0.0f64;
    let (mut checked, mut flagged_far_faceon, mut far_faceon) = (0, 0, 0);
    let cases: Vec<(f64, f64)> = vec![(0.05, 0.3), (0.15, 1.0), (0.15, 2.0), (0.15, 3.0)];
    for (ci, &(side, dist)) in cases.iter().enumerate() {
        for (ai, deg) in [0.0f64, 15.0, 30.0, 45.0, 60.0].into_iter().enumerate() {
            for (xi, axis) in [0.3f64, 1.9, 4.0].into_iter().enumerate() {
                let seed = (ci * 100 + ai * 10 + xi) as u64;
                let truth = pose(
                    dist,
                    deg.to_radians(),
                    axis,
                    (0.05 * (xi as f64 - 1.0), 0.03),
                );
                let Some(img) = marker_at_pose(
                    &dict,
                    17,
                    side,
                    &truth,
                    &k,
                    &Look {
                        blur: 0.6,
                        noise: 2.0,
                        seed,
                    },
                ) else {
                    continue;
                };
                let det = detect_markers(&img.image, &dict, &DetectorConfig::default());
                let m = det
                    .iter()
                    .find(|m| m.id == 17)
                    .unwrap_or_else(|| panic!("{side} m at {dist} m, {deg}°: not detected"));
                let p = estimate_pose(&m.corners, side, &k, None).unwrap();
                let est = p.best.t_camera_marker;
                let pos_err = (est.translation.vector - truth.translation.vector).norm() / dist;
                let rot_err = orientation_error(&truth, &est).to_degrees();
                if deg == 0.0 && dist >= 2.0 {
                    far_faceon += 1;
                    flagged_far_faceon += (p.ambiguity > AMBIGUOUS
                        || p.best.orientation_std.to_degrees() > MAX_ORIENTATION_STD_DEG)
                        as usize;
                }
                let flagged = p.ambiguity > AMBIGUOUS
                    || p.best.orientation_std.to_degrees() > MAX_ORIENTATION_STD_DEG;
                if flagged {
                    continue;
                }
                checked += 1;
                worst_pos = worst_pos.max(pos_err);
                worst_rot = worst_rot.max(rot_err);
                assert!(
                    pos_err <= 0.01,
                    "{side} m at {dist} m, {deg}°: position {:.2} % of distance",
                    pos_err * 100.0
                );
                assert!(rot_err <= 1.0, "{side} m at {dist} m, {deg}° axis {axis}: orientation {rot_err:.2}° (ambiguity {:.2}, σ {:.2}°)", p.ambiguity, p.best.orientation_std.to_degrees());
            }
        }
    }
    println!("{checked} unambiguous views: worst position {:.2} % of distance, worst orientation {worst_rot:.2}°; far face-on views flagged ambiguous: {flagged_far_faceon}/{far_faceon}", worst_pos * 100.0);
    assert!(checked >= 30);
    assert!(
        flagged_far_faceon * 2 >= far_faceon,
        "face-on views from 2–3 m should mostly be flagged"
    );
}
