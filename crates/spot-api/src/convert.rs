//! Conversions between kitpick's types (SI units, `Pose` = `T_parent_child`)
//! and Spot's messages (`SE3Pose`, `google.protobuf.Timestamp`, frame trees).

use crate::api;
use kitpick_geometry::{Pose, Vec3};
use nalgebra::{Quaternion, Translation3, UnitQuaternion};

/// Seconds (robot clock, UNIX epoch) as a protobuf timestamp.
pub fn timestamp(t: f64) -> prost_types::Timestamp {
    let t = if t.is_finite() { t } else { 0.0 };
    let mut seconds = t.floor();
    let mut nanos = ((t - seconds) * 1e9).round();
    if nanos >= 1e9 {
        seconds += 1.0;
        nanos -= 1e9;
    }
    prost_types::Timestamp {
        seconds: seconds as i64,
        nanos: nanos as i32,
    }
}

/// A protobuf timestamp as seconds; `None` for out-of-range nanoseconds.
pub fn seconds(t: &prost_types::Timestamp) -> Option<f64> {
    if !(0..1_000_000_000).contains(&t.nanos) {
        return None;
    }
    Some(t.seconds as f64 + t.nanos as f64 * 1e-9)
}

/// A duration in seconds as a protobuf duration.
pub fn duration(d: f64) -> prost_types::Duration {
    let d = if d.is_finite() { d } else { 0.0 };
    let seconds = d.trunc();
    prost_types::Duration {
        seconds: seconds as i64,
        nanos: ((d - seconds) * 1e9).round() as i32,
    }
}

/// A protobuf duration in seconds; `None` when its parts disagree in sign or overflow.
pub fn duration_seconds(d: &prost_types::Duration) -> Option<f64> {
    if d.nanos.abs() >= 1_000_000_000
        || (d.seconds > 0 && d.nanos < 0)
        || (d.seconds < 0 && d.nanos > 0)
    {
        return None;
    }
    Some(d.seconds as f64 + d.nanos as f64 * 1e-9)
}

/// A kitpick pose as Spot's `SE3Pose`.
pub fn se3(p: &Pose) -> api::Se3Pose {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    api::Se3Pose {
        position: Some(api::Vec3 {
            x: t.x,
            y: t.y,
            z: t.z,
        }),
        rotation: Some(api::Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }),
    }
}

/// Why a pose in a request is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    /// A coordinate is NaN or infinite.
    #[error("pose has a non-finite value")]
    NotFinite,
    /// The quaternion has (near) zero length.
    #[error("pose rotation is not a quaternion (zero length)")]
    ZeroRotation,
}

/// Spot's `SE3Pose` as a kitpick pose: a missing position is the origin and
/// a missing rotation the identity (as the SDK reads them); the rotation is
/// normalised.
pub fn pose(p: &api::Se3Pose) -> Result<Pose, PoseError> {
    let t = p
        .position
        .as_ref()
        .map(|v| Vec3::new(v.x, v.y, v.z))
        .unwrap_or_else(Vec3::zeros);
    let q = p
        .rotation
        .as_ref()
        .map(|q| Quaternion::new(q.w, q.x, q.y, q.z))
        .unwrap_or_else(Quaternion::identity);
    if !t.iter().all(|v| v.is_finite()) || !q.coords.iter().all(|v| v.is_finite()) {
        return Err(PoseError::NotFinite);
    }
    if q.norm() < 1e-9 {
        return Err(PoseError::ZeroRotation);
    }
    Ok(Pose::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// Builds a `FrameTreeSnapshot` from `(child, parent, t_parent_child)` edges;
/// the root is the edge with an empty parent.
pub fn frame_tree(edges: &[(String, String, Pose)]) -> api::FrameTreeSnapshot {
    let mut snapshot = api::FrameTreeSnapshot::default();
    for (child, parent, t) in edges {
        snapshot.child_to_parent_edge_map.insert(
            child.clone(),
            api::frame_tree_snapshot::ParentEdge {
                parent_frame_name: parent.clone(),
                parent_tform_child: Some(se3(t)),
            },
        );
    }
    snapshot
}

/// `T_a_b` from a frame tree snapshot (walking both frames up to the root),
/// or `None` when a frame is missing or the tree is broken.
pub fn a_tform_b(snapshot: &api::FrameTreeSnapshot, a: &str, b: &str) -> Option<Pose> {
    Some(t_root_frame(snapshot, a)?.inverse() * t_root_frame(snapshot, b)?)
}

fn t_root_frame<'a>(snapshot: &'a api::FrameTreeSnapshot, mut frame: &'a str) -> Option<Pose> {
    let mut t = Pose::identity();
    for _ in 0..snapshot.child_to_parent_edge_map.len() + 1 {
        let edge = snapshot.child_to_parent_edge_map.get(frame)?;
        if edge.parent_frame_name.is_empty() {
            return Some(t);
        }
        let t_parent_child = match edge.parent_tform_child.as_ref() {
            Some(p) => pose(p).ok()?,
            None => Pose::identity(),
        };
        t = t_parent_child * t;
        frame = &edge.parent_frame_name;
    }
    None // a cycle
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps_round_trip() {
        for t in [0.0, 1.5, 1_765_000_000.123_456_7, 12.999_999_999_9] {
            let ts = timestamp(t);
            assert!((0..1_000_000_000).contains(&ts.nanos));
            assert!((seconds(&ts).unwrap() - t).abs() < 1e-6, "{t}");
        }
        assert_eq!(
            seconds(&prost_types::Timestamp {
                seconds: 1,
                nanos: -1
            }),
            None
        );
    }

    #[test]
    fn poses_round_trip_and_missing_fields_mean_identity() {
        let p = Pose::from_parts(
            Translation3::new(0.1, -0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.1, 0.2, -0.7),
        );
        let back = pose(&se3(&p)).unwrap();
        assert!((back.translation.vector - p.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&p.rotation) < 1e-12);
        assert_eq!(pose(&api::Se3Pose::default()).unwrap(), Pose::identity());
        let zero = api::Se3Pose {
            position: None,
            rotation: Some(api::Quaternion::default()),
        };
        assert_eq!(pose(&zero), Err(PoseError::ZeroRotation));
    }

    #[test]
    fn frame_tree_lookup_composes_edges() {
        let t_body_odom = Pose::translation(1.0, 2.0, 0.0);
        let t_body_hand = Pose::translation(0.5, 0.0, 0.3);
        let tree = frame_tree(&[
            ("body".into(), String::new(), Pose::identity()),
            ("odom".into(), "body".into(), t_body_odom),
            ("hand".into(), "body".into(), t_body_hand),
        ]);
        let t_odom_hand = a_tform_b(&tree, "odom", "hand").unwrap();
        let want = t_body_odom.inverse() * t_body_hand;
        assert!((t_odom_hand.translation.vector - want.translation.vector).norm() < 1e-12);
        assert!(a_tform_b(&tree, "odom", "nowhere").is_none());
    }
}
