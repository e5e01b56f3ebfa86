//! Casting a pinhole camera's rays: the image is cut into 16 × 16-pixel
//! tiles, each tile's frustum is intersected with the BVH once, and every ray
//! of the tile is tested only against the few objects its tile can see.
//! This keeps a frame's cost close to one primitive test per pixel whatever
//! the size of the warehouse.

use crate::scene::{Hit, Prepared, Scene};
use kitpick_geometry::{PinholeIntrinsics, Pose, Vec3};
use nalgebra::Matrix3;

const TILE: usize = 16;

/// Ray caster for one camera pose.
pub struct FrameCaster<'a> {
    scene: &'a Scene,
    prep: Vec<Prepared>,
    origin: Vec3,
    r_world_camera: Matrix3<f64>,
    k: PinholeIntrinsics,
    tiles_x: usize,
    candidates: Vec<Vec<usize>>,
}

impl<'a> FrameCaster<'a> {
    /// Prepares the casts of camera `k` at `t_world_camera`.
    pub fn new(scene: &'a Scene, k: &PinholeIntrinsics, t_world_camera: &Pose) -> Self {
        let origin = t_world_camera.translation.vector;
        let r = *t_world_camera.rotation.to_rotation_matrix().matrix();
        let prep = scene.prepare(&origin);
        let (w, h) = (k.width as usize, k.height as usize);
        let tiles_x = w.div_ceil(TILE);
        let tiles_y = h.div_ceil(TILE);
        let mut candidates = Vec::with_capacity(tiles_x * tiles_y);
        let mut buf = Vec::new();
        for ty in 0..tiles_y {
            for tx in 0..tiles_x {
                // Frustum through the tile's corners, widened by a pixel so
                // sub-pixel samples near the tile edge stay inside it.
                let u0 = (tx * TILE) as f64 - 1.0;
                let u1 = ((tx + 1) * TILE) as f64;
                let v0 = (ty * TILE) as f64 - 1.0;
                let v1 = ((ty + 1) * TILE) as f64;
                let c = [
                    r * k.ray(u0, v0),
                    r * k.ray(u1, v0),
                    r * k.ray(u1, v1),
                    r * k.ray(u0, v1),
                ];
                // Inward normals of the four side planes (corners run clockwise
                // in the image, which is counter-clockwise seen from behind).
                let planes: Vec<Vec3> = (0..4).map(|i| c[i].cross(&c[(i + 1) % 4])).collect();
                scene.candidates_in_frustum(&origin, &planes, &mut buf);
                candidates.push(buf.clone());
            }
        }
        Self {
            scene,
            prep,
            origin,
            r_world_camera: r,
            k: *k,
            tiles_x,
            candidates,
        }
    }

    /// World direction of the ray through pixel (u, v) (its camera z is 1, so
    /// a hit's `t` is the depth along the optical axis).
    #[inline]
    pub fn dir(&self, u: f64, v: f64) -> Vec3 {
        self.r_world_camera * self.k.ray(u, v)
    }

    /// The camera centre in the world.
    pub fn origin(&self) -> Vec3 {
        self.origin
    }

    /// Nearest hit through image point (u, v); `(ui, vi)` is the pixel whose
    /// tile holds the sample (a sample at most half a pixel outside it).
    #[inline]
    pub fn cast(&self, ui: usize, vi: usize, u: f64, v: f64) -> Option<Hit> {
        let t = (vi / TILE) * self.tiles_x + ui / TILE;
        let dir = self.dir(u, v);
        self.scene
            .cast_candidates(&self.prep, &self.candidates[t], &dir)
    }

    /// Mean number of candidate objects per tile (diagnostics).
    pub fn mean_candidates(&self) -> f64 {
        self.candidates.iter().map(Vec::len).sum::<usize>() as f64 / self.candidates.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Object, ObjectKind};

    #[test]
    fn tiled_casts_equal_full_casts() {
        let mut s = Scene::default();
        for i in 0..200 {
            let f = i as f64;
            s.add(Object::cuboid(
                Vec3::new(
                    (f * 0.37).sin() * 3.0,
                    2.0 + (f * 0.73).cos() * 1.5,
                    (f * 0.11).sin(),
                ),
                f * 0.3,
                Vec3::new(0.2, 0.3, 0.4),
                ObjectKind::Structure,
            ));
        }
        s.build_index();
        let k = PinholeIntrinsics::from_fov(120, 90, 1.4, 1.1);
        // Camera looking along world +y: optical x = world x, y = -z, z = y.
        let pose = kitpick_geometry::pose_from_axes(
            Vec3::x(),
            -Vec3::z(),
            Vec3::y(),
            Vec3::new(0.0, -1.0, 0.0),
        );
        let fc = FrameCaster::new(&s, &k, &pose);
        assert!(fc.mean_candidates() < 200.0);
        for v in 0..90 {
            for u in 0..120 {
                let (uf, vf) = (u as f64 + 0.3, v as f64 - 0.4);
                let a = fc.cast(u, v, uf, vf).map(|h| h.object);
                let b = s.cast(&fc.origin(), &fc.dir(uf, vf)).map(|h| h.object);
                assert_eq!(a, b, "pixel {u},{v}");
            }
        }
    }
}
