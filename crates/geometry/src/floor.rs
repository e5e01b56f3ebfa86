//! Geometry on the floor plane: a planar pose ([`Pose2`]), an oriented
//! rectangle with what it is ([`Footprint`]: a rack, the trolley, an
//! obstacle, a wall) — the one type the simulator's collision check, the
//! planner and the safety layer's static map share — and a pose as the
//! journal and JSON outputs write it ([`PoseRecord`]).

use crate::{Pose, Vec3};
use nalgebra::{Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

/// Heading (yaw about z) of a pose, radians: the angle of its x axis on the floor.
pub fn yaw_of(p: &Pose) -> f64 {
    let x = p.rotation * Vec3::x();
    x.y.atan2(x.x)
}

/// A pose on the floor: position (x, y), metres, and heading, radians.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose2 {
    /// x, metres.
    pub x: f64,
    /// y, metres.
    pub y: f64,
    /// Heading about z, radians.
    pub yaw: f64,
}

impl Pose2 {
    /// The planar pose (x, y, yaw).
    pub fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self { x, y, yaw }
    }

    /// The 3-D pose on the floor (z = 0, turned about z by `yaw`).
    pub fn to_pose(self) -> Pose {
        Pose::from_parts(
            Translation3::new(self.x, self.y, 0.0),
            UnitQuaternion::from_axis_angle(&Vec3::z_axis(), self.yaw),
        )
    }

    /// The floor part of a 3-D pose (its height and tilt dropped).
    pub fn from_pose(p: &Pose) -> Self {
        let t = p.translation.vector;
        Self::new(t.x, t.y, yaw_of(p))
    }

    /// As `[x, y, yaw]`.
    pub fn to_array(self) -> [f64; 3] {
        [self.x, self.y, self.yaw]
    }
}

/// A floor rectangle the base must keep clear of: centre, heading and half
/// extents along its own axes, with what it is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Footprint {
    /// Centre (x, y), metres.
    pub center: [f64; 2],
    /// Heading, radians.
    pub yaw: f64,
    /// Half extents along its own x and y, metres.
    pub half: [f64; 2],
    /// What it is.
    pub what: String,
}

impl Footprint {
    /// A floor point in the rectangle's own axes.
    fn local(&self, x: f64, y: f64) -> (f64, f64) {
        let (c, s) = (self.yaw.cos(), self.yaw.sin());
        let (dx, dy) = (x - self.center[0], y - self.center[1]);
        (c * dx + s * dy, -s * dx + c * dy)
    }

    /// Distance from a floor point to the rectangle, metres (0 inside).
    pub fn distance(&self, x: f64, y: f64) -> f64 {
        let (lx, ly) = self.local(x, y);
        (lx.abs() - self.half[0])
            .max(0.0)
            .hypot((ly.abs() - self.half[1]).max(0.0))
    }

    /// Whether a floor point lies inside the rectangle grown by `margin`
    /// metres on every side (its edges count as inside).
    pub fn contains(&self, x: f64, y: f64, margin: f64) -> bool {
        self.contains_turned(x, y, margin, self.yaw.cos(), self.yaw.sin())
    }

    /// [`Footprint::contains`], with the heading's cosine and sine given
    /// (`yaw.cos()`, `yaw.sin()`): callers testing many points against one
    /// rectangle compute them once (the safety layer tests every depth point).
    pub fn contains_turned(&self, x: f64, y: f64, margin: f64, cos: f64, sin: f64) -> bool {
        // Outside the circle round the grown rectangle (with room for
        // rounding) it cannot be inside: no rotation needed.
        let (dx, dy) = (x - self.center[0], y - self.center[1]);
        let (rx, ry) = (self.half[0] + margin, self.half[1] + margin);
        if dx * dx + dy * dy > (rx * rx + ry * ry) * (1.0 + 1e-9) + 1e-12 {
            return false;
        }
        let (lx, ly) = (cos * dx + sin * dy, -sin * dx + cos * dy);
        lx.abs() <= self.half[0] + margin && ly.abs() <= self.half[1] + margin
    }
}

/// A pose as the journal and the JSON outputs write it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseRecord {
    /// Position, metres.
    pub position: [f64; 3],
    /// Orientation quaternion (x, y, z, w).
    pub orientation_xyzw: [f64; 4],
}

impl From<&Pose> for PoseRecord {
    fn from(p: &Pose) -> Self {
        let t = p.translation.vector;
        let q = p.rotation.coords;
        Self {
            position: [t.x, t.y, t.z],
            orientation_xyzw: [q.x, q.y, q.z, q.w],
        }
    }
}

impl PoseRecord {
    /// The pose; the quaternion is normalized (records round to what JSON keeps).
    pub fn to_pose(&self) -> Pose {
        let [x, y, z] = self.position;
        let [qx, qy, qz, qw] = self.orientation_xyzw;
        Pose::from_parts(
            nalgebra::Translation3::new(x, y, z),
            nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(qw, qx, qy, qz)),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn rect(cx: f64, cy: f64, yaw: f64, hx: f64, hy: f64) -> Footprint {
        Footprint {
            center: [cx, cy],
            yaw,
            half: [hx, hy],
            what: "box".into(),
        }
    }

    proptest! {
        /// The quick reject outside the circle changes no answer: the same
        /// as the rectangle's own axes say, on and around its grown edges.
        #[test]
        fn containment_is_the_rotated_test(
            yaw in -4.0f64..4.0,
            hx in 0.01f64..2.0,
            hy in 0.01f64..2.0,
            margin in 0.0f64..0.5,
            a in -1.3f64..1.3,
            b in -1.3f64..1.3,
        ) {
            let r = rect(0.4, -0.7, yaw, hx, hy);
            let (c, s) = (yaw.cos(), yaw.sin());
            // A point at (a, b) times the grown half extents, in world axes.
            let (lx, ly) = (a * (hx + margin), b * (hy + margin));
            let (x, y) = (0.4 + c * lx - s * ly, -0.7 + s * lx + c * ly);
            let (qx, qy) = r.local(x, y);
            let rotated = qx.abs() <= hx + margin && qy.abs() <= hy + margin;
            prop_assert_eq!(r.contains(x, y, margin), rotated);
        }
    }

    #[test]
    fn distance_to_a_turned_rectangle() {
        let r = rect(1.0, 2.0, std::f64::consts::FRAC_PI_2, 0.5, 0.2);
        // Turned a quarter: its long side runs along world y.
        assert!(r.distance(1.0, 2.4) < 1e-12);
        assert!((r.distance(1.5, 2.0) - 0.3).abs() < 1e-12);
        assert!((r.distance(1.0, 3.0) - 0.5).abs() < 1e-12);
        assert!(r.contains(1.25, 2.0, 0.05) && !r.contains(1.3, 2.0, 0.05));
    }

    proptest! {
        #[test]
        fn contains_with_margin_agrees_with_the_distance(
            cx in -5.0..5.0f64, cy in -5.0..5.0f64, yaw in -4.0..4.0f64,
            hx in 0.05..2.0f64, hy in 0.05..2.0f64,
            x in -8.0..8.0f64, y in -8.0..8.0f64, margin in 0.0..1.0f64,
        ) {
            let r = rect(cx, cy, yaw, hx, hy);
            let d = r.distance(x, y);
            prop_assert!(d >= 0.0);
            // Inside the grown box means within the margin of the box along
            // each axis; within `margin` of the box (Euclidean) is inside it.
            if d <= margin - 1e-9 {
                prop_assert!(r.contains(x, y, margin));
            }
            if r.contains(x, y, 0.0) {
                prop_assert!(d == 0.0);
            }
            if !r.contains(x, y, margin) {
                prop_assert!(d > margin - 1e-9);
            }
            // The same point and rectangle moved by one rigid motion keep their distance.
            let t = Pose2::new(0.7, -1.3, 0.4).to_pose();
            let c = t * nalgebra::Point3::new(cx, cy, 0.0);
            let p = t * nalgebra::Point3::new(x, y, 0.0);
            let moved = rect(c.x, c.y, yaw + 0.4, hx, hy);
            prop_assert!((moved.distance(p.x, p.y) - d).abs() < 1e-9);
        }

        #[test]
        fn a_planar_pose_round_trips(x in -10.0..10.0f64, y in -10.0..10.0f64, yaw in -3.1..3.1f64) {
            let p = Pose2::new(x, y, yaw);
            let back = Pose2::from_pose(&p.to_pose());
            prop_assert!((back.x - x).abs() < 1e-12 && (back.y - y).abs() < 1e-12);
            prop_assert!((back.yaw - yaw).abs() < 1e-9);
        }
    }
}
