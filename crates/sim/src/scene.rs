//! The world: oriented boxes and ray casting against them.

use kitpick_geometry::{Pose, Vec3};
use nalgebra::{Translation3, UnitQuaternion};

/// What an object in the scene is, for ground-truth labels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjectKind {
    /// A horizontal shelf board.
    ShelfBoard,
    /// The front strip of a shelf board (carries the shelf-location markers).
    ShelfFront,
    /// A container standing on a shelf.
    Container,
    /// A thin strap or cable hanging in front of things.
    Strap,
    /// Walls and other static structure.
    Structure,
}

/// A box of half-extents `half` centred on the origin of its pose `T_world_box`.
#[derive(Debug, Clone)]
pub struct OrientedBox {
    /// Pose of the box centre in the world.
    pub t_world_box: Pose,
    /// Half extents along the box's own x, y, z axes, metres.
    pub half: Vec3,
    /// What the box is.
    pub kind: ObjectKind,
    /// Diffuse reflectivity in [0, 1]; dark surfaces drop out on ToF sensors.
    pub albedo: f64,
}

impl OrientedBox {
    /// A box with the given centre, yaw about world z, and full size.
    pub fn new(center: Vec3, yaw: f64, size: Vec3, kind: ObjectKind) -> Self {
        Self {
            t_world_box: Pose::from_parts(
                Translation3::from(center),
                UnitQuaternion::from_axis_angle(&Vec3::z_axis(), yaw),
            ),
            half: size / 2.0,
            kind,
            albedo: 0.6,
        }
    }

    /// Ray (origin `o`, direction `d`, both in the box frame) against the
    /// axis-aligned box: entry distance and the outward face normal (box frame).
    #[inline]
    fn intersect_local(&self, o: &Vec3, d: &Vec3) -> Option<(f64, Vec3)> {
        let mut t_near = f64::NEG_INFINITY;
        let mut t_far = f64::INFINITY;
        let mut axis = 0usize;
        let mut sign = 1.0;
        for a in 0..3 {
            let h = self.half[a];
            if d[a].abs() < 1e-15 {
                if o[a] < -h || o[a] > h {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / d[a];
            let (t0, t1) = ((-h - o[a]) * inv, (h - o[a]) * inv);
            let (lo, hi, s) = if t0 < t1 {
                (t0, t1, -1.0)
            } else {
                (t1, t0, 1.0)
            };
            if lo > t_near {
                t_near = lo;
                axis = a;
                sign = s;
            }
            t_far = t_far.min(hi);
            if t_near > t_far {
                return None;
            }
        }
        if t_near <= 1e-9 {
            return None; // origin inside or box behind
        }
        let mut n = Vec3::zeros();
        n[axis] = sign;
        Some((t_near, n))
    }
}

/// A set of boxes.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    /// The objects; their index is the label in rendered ground truth.
    pub objects: Vec<OrientedBox>,
}

/// Per-box data precomputed for one ray origin.
pub(crate) struct PreparedBox {
    pub inv_rot: UnitQuaternion<f64>,
    pub origin_local: Vec3,
}

impl Scene {
    /// Adds an object and returns its index.
    pub fn add(&mut self, b: OrientedBox) -> usize {
        self.objects.push(b);
        self.objects.len() - 1
    }

    pub(crate) fn prepare(&self, origin: &Vec3) -> Vec<PreparedBox> {
        self.objects
            .iter()
            .map(|b| {
                let inv_rot = b.t_world_box.rotation.inverse();
                PreparedBox {
                    inv_rot,
                    origin_local: inv_rot * (origin - b.t_world_box.translation.vector),
                }
            })
            .collect()
    }

    /// Nearest hit of the ray `origin + t·dir` (world frame): distance t,
    /// world normal and object index.
    pub(crate) fn cast_prepared(
        &self,
        prep: &[PreparedBox],
        dir: &Vec3,
    ) -> Option<(f64, Vec3, usize)> {
        let mut best: Option<(f64, Vec3, usize)> = None;
        for (i, (b, p)) in self.objects.iter().zip(prep).enumerate() {
            let d_local = p.inv_rot * dir;
            if let Some((t, n)) = b.intersect_local(&p.origin_local, &d_local) {
                if best.as_ref().is_none_or(|bb| t < bb.0) {
                    best = Some((t, b.t_world_box.rotation * n, i));
                }
            }
        }
        best
    }

    /// Nearest hit of a world-frame ray: distance, world normal, object index.
    pub fn cast(&self, origin: &Vec3, dir: &Vec3) -> Option<(f64, Vec3, usize)> {
        let prep = self.prepare(origin);
        self.cast_prepared(&prep, dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_hits_front_face() {
        let mut s = Scene::default();
        s.add(OrientedBox::new(
            Vec3::new(0.0, 1.0, 0.0),
            0.0,
            Vec3::new(0.2, 0.2, 0.2),
            ObjectKind::Container,
        ));
        let (t, n, i) = s.cast(&Vec3::zeros(), &Vec3::new(0.0, 1.0, 0.0)).unwrap();
        assert!((t - 0.9).abs() < 1e-12);
        assert_eq!(i, 0);
        assert!((n - Vec3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        assert!(s.cast(&Vec3::zeros(), &Vec3::new(0.0, -1.0, 0.0)).is_none());
    }
}
