//! Casting a pinhole camera's rays: the image is cut into 16 × 16-pixel
//! tiles, each tile's frustum is intersected with the BVH once, and every ray
//! of the tile is tested only against the few objects its tile can see.
//! This keeps a frame's cost close to one primitive test per pixel whatever
//! the size of the warehouse. A whole frame's pixels go through
//! [`FrameCaster::visibility`] first (the cuboids rasterised, see
//! `visibility`), so most of them need no search at all.

use crate::bvh::Aabb;
use crate::scene::{box_meets_cone, Hit, Prepared, Scene, Shape};
use crate::visibility::{rasterise, Face, MISS, UNSURE};
use kitpick_geometry::{PinholeIntrinsics, Pose, Vec3};
use nalgebra::Matrix3;

/// Ray caster for one camera pose.
pub struct FrameCaster<'a> {
    scene: &'a Scene,
    prep: Vec<Prepared>,
    origin: Vec3,
    r_world_camera: Matrix3<f64>,
    k: PinholeIntrinsics,
    tile: usize,
    tiles_x: usize,
    aabbs: Vec<Aabb>,
    /// Per object: lower bound of its depth; NaN for the objects no tile's
    /// BVH query returned (their `prep` and `aabbs` entries are not made).
    near_bound: Vec<f64>,
    /// Per tile: (lower bound of the hit depth, object), nearest bound first.
    candidates: Vec<Vec<(f64, usize)>>,
    /// Per tile: the one cuboid face (object, axis, sign) that covers it with
    /// nothing in front, when there is one.
    faces: Vec<Option<(usize, usize, f64)>>,
}

/// Which object each pixel centre of a frame sees, found for all pixels at
/// once by rasterising the cuboids' front faces ([`FrameCaster::visibility`]);
/// [`FrameCaster::cast_pixel`] turns it into the hits the rays would give.
pub struct Visibility {
    /// Per pixel: index into `faces`, or `MISS` / `UNSURE` (cast the ray).
    owner: Vec<u32>,
    /// The faces seen for sure.
    faces: Vec<Face>,
}

impl Visibility {
    /// Fraction of the frame's pixels the rasterising leaves unsure: their
    /// rays are cast, unless a tile's single face covers them (diagnostics).
    pub fn unsure_fraction(&self) -> f64 {
        let unsure = self.owner.iter().filter(|&&o| o == UNSURE).count();
        unsure as f64 / self.owner.len().max(1) as f64
    }
}

/// What a frame's ray cast depends on: the camera, and the state of every
/// object any of its rays is tested against. Two frames with equal keys cast
/// the same hits, so a frame taken with nothing in view moved (most of the
/// safety layer's frames, taken while the robot stands or works its arm out
/// of a camera's view) can reuse the last one's cast.
#[derive(Debug, Clone, PartialEq)]
pub struct CastKey {
    intrinsics: PinholeIntrinsics,
    origin: Vec3,
    r_world_camera: Matrix3<f64>,
    /// (index, pose, shape, plain texture) of each object in some tile's
    /// candidate list, by index.
    objects: Vec<(usize, Pose, Shape, bool)>,
}

/// The state of every object of a scene that a cast depends on (pose, shape,
/// plain texture), taken when a [`CastKey`] was: with it, a later frame from
/// the same camera pose can be shown to have the same key without preparing
/// its caster ([`CastKey::holds`]). That preparation was a tenth of an
/// evaluated kit, most of it spent on frames whose cast was then reused.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SceneStates(Vec<(Pose, Shape, bool)>);

/// What of object `o` a cast depends on.
fn state(o: &crate::scene::Object) -> (Pose, Shape, bool) {
    (
        o.t_world_object,
        o.shape,
        matches!(o.texture, crate::scene::Texture::Plain),
    )
}

impl SceneStates {
    /// The states of `scene`'s objects now.
    pub fn of(scene: &Scene) -> Self {
        Self(scene.objects.iter().map(state).collect())
    }

    /// Takes the states of `scene`'s objects now, keeping the allocation.
    pub fn refresh(&mut self, scene: &Scene) {
        self.0.clear();
        self.0.extend(scene.objects.iter().map(state));
    }
}

impl CastKey {
    /// Whether a frame of camera `k` at `t_world_camera` in `scene` has this
    /// key, where `then` is the scene this key was taken in: told without
    /// the frame's caster when it is so, and `false` (prepare the caster and
    /// compare keys) when it cannot be told cheaply.
    ///
    /// It is so when the camera is the same and every object either is as
    /// it was or lies outside this key now and then: not listed in it, and
    /// its box meets no tile's frustum (so no tile lists it now). Only the
    /// objects a tile lists are tested by its rays or its occlusion cull
    /// (see [`FrameCaster::key`]), so the lists, and the key, stay as they were.
    pub fn holds(
        &self,
        then: &SceneStates,
        scene: &Scene,
        k: &PinholeIntrinsics,
        t_world_camera: &Pose,
    ) -> bool {
        let r = *t_world_camera.rotation.to_rotation_matrix().matrix();
        if self.intrinsics != *k
            || self.origin != t_world_camera.translation.vector
            || self.r_world_camera != r
            || then.0.len() != scene.objects.len()
        {
            return false;
        }
        // The tiles' frusta, made only when some object moved.
        let mut cones: Vec<[Vec3; 5]> = Vec::new();
        scene
            .objects
            .iter()
            .zip(&then.0)
            .enumerate()
            .all(|(i, (o, was))| {
                if state(o) == *was {
                    return true;
                }
                if self.objects.binary_search_by_key(&i, |e| e.0).is_ok() {
                    return false;
                }
                if cones.is_empty() {
                    let (tile, tx, ty) = tiling(k);
                    cones.extend(
                        (0..ty)
                            .flat_map(|y| (0..tx).map(move |x| (x, y)))
                            .map(|(x, y)| tile_cone(k, &r, tile, x, y).1),
                    );
                }
                let b = o.aabb();
                !cones
                    .iter()
                    .any(|planes| box_meets_cone(&b, &self.origin, planes))
            })
    }
}

/// A frame's square tiles: their side in pixels, and how many there are
/// across and down. Tiles of similar angular size whatever the resolution:
/// low-resolution cameras (ToF, stereo) get 8-pixel tiles. A tiny frame
/// (the safety layer's decimated depth, 106 × 60) gets 16: there the
/// tiles' set-up outweighs the longer candidate lists (6 % fewer
/// instructions).
fn tiling(k: &PinholeIntrinsics) -> (usize, usize, usize) {
    let (w, h) = (k.width as usize, k.height as usize);
    let tile = if w >= 480 || w * h < 10_000 { 16 } else { 8 };
    (tile, w.div_ceil(tile), h.div_ceil(tile))
}

/// Tile `(tx, ty)`'s frustum (camera rotation `r`): the world directions
/// through its four corners, widened by a pixel so sub-pixel samples near
/// the tile edge stay inside it, and the inward normals of its four side
/// planes (corners run clockwise in the image, which is counter-clockwise
/// seen from behind) and of the camera plane.
fn tile_cone(
    k: &PinholeIntrinsics,
    r: &Matrix3<f64>,
    tile: usize,
    tx: usize,
    ty: usize,
) -> ([Vec3; 4], [Vec3; 5]) {
    let u0 = (tx * tile) as f64 - 1.0;
    let u1 = ((tx + 1) * tile) as f64;
    let v0 = (ty * tile) as f64 - 1.0;
    let v1 = ((ty + 1) * tile) as f64;
    let corners = [
        r * k.ray(u0, v0),
        r * k.ray(u1, v0),
        r * k.ray(u1, v1),
        r * k.ray(u0, v1),
    ];
    let planes = [
        corners[0].cross(&corners[1]),
        corners[1].cross(&corners[2]),
        corners[2].cross(&corners[3]),
        corners[3].cross(&corners[0]),
        r.column(2).into_owned(),
    ];
    (corners, planes)
}

/// Lower bound of the depth (along `fwd`, the optical axis) of anything in
/// box `b` seen from `origin`: the depth of its nearest corner, at least 0.
fn nearest_depth(b: &Aabb, origin: &Vec3, fwd: &Vec3) -> f64 {
    let mut lo = f64::INFINITY;
    for k in 0..8 {
        let p = Vec3::new(
            if k & 1 == 0 { b.min.x } else { b.max.x },
            if k & 2 == 0 { b.min.y } else { b.max.y },
            if k & 4 == 0 { b.min.z } else { b.max.z },
        );
        lo = lo.min((p - origin).dot(fwd));
    }
    lo.max(0.0)
}

impl<'a> FrameCaster<'a> {
    /// Prepares the casts of camera `k` at `t_world_camera`.
    pub fn new(scene: &'a Scene, k: &PinholeIntrinsics, t_world_camera: &Pose) -> Self {
        let origin = t_world_camera.translation.vector;
        let r = *t_world_camera.rotation.to_rotation_matrix().matrix();
        // Boxes and per-origin data only for the objects some tile can see
        // (a frame sees a few dozen of the scene's hundreds), made the first
        // time a tile lists the object; no ray tests any other object.
        let n = scene.objects.len();
        let mut prep = vec![Prepared::default(); n];
        let mut aabbs = vec![Aabb::empty(); n];
        let (tile, tiles_x, tiles_y) = tiling(k);
        let mut candidates = Vec::with_capacity(tiles_x * tiles_y);
        let mut faces = vec![None; tiles_x * tiles_y];
        let mut buf = Vec::new();
        let fwd = r.column(2).into_owned();
        let mut near_bound = vec![f64::NAN; n];
        let dynamic = scene.dynamic_boxes();
        for ty in 0..tiles_y {
            for tx in 0..tiles_x {
                let (corners, planes) = tile_cone(k, &r, tile, tx, ty);
                scene.candidates_in_frustum(&origin, &planes[..4], &dynamic, &mut buf);
                // The BVH hands over a leaf's objects together: each one's own
                // box is tested here, also against the camera plane (a box
                // wholly behind the camera cannot be hit). Fewer candidates,
                // and objects out of view left out of the frame's key.
                // Rays have camera z = 1, so a hit's t is its depth, which is at
                // least the depth of the nearest corner of the object's box:
                // testing nearest-bound first lets a ray stop early.
                // The bound does not depend on the tile: computed once per object.
                let mut c: Vec<(f64, usize)> = buf
                    .iter()
                    .filter_map(|&i| {
                        if near_bound[i].is_nan() {
                            aabbs[i] = scene.objects[i].aabb();
                            prep[i] = scene.prepare_one(i, &origin);
                            near_bound[i] = nearest_depth(&aabbs[i], &origin, &fwd);
                        }
                        box_meets_cone(&aabbs[i], &origin, &planes).then_some((near_bound[i], i))
                    })
                    .collect();
                c.sort_by(|a, b| a.0.total_cmp(&b.0));
                // Occlusion: when the four corner rays all hit the same flat
                // face, that face covers the whole tile (a convex face projects
                // to a convex region), so only objects that reach into the
                // pyramid between the camera and the face can be seen here.
                // (Nearest bound first, a corner ray stops as a pixel's does.)
                let corner_hits: Vec<Option<Hit>> = corners
                    .iter()
                    .map(|d| {
                        let mut best: Option<Hit> = None;
                        for &(lo, i) in &c {
                            if best.is_some_and(|b| b.t <= lo) {
                                break;
                            }
                            scene.test_object(i, &prep, d, &mut best);
                        }
                        best
                    })
                    .collect();
                if let Some(Some(h0)) = corner_hits.first() {
                    let flat = matches!(
                        scene.objects[h0.object].shape,
                        crate::scene::Shape::Cuboid { .. }
                    );
                    let same = corner_hits.iter().all(|h| {
                        h.is_some_and(|h| {
                            h.object == h0.object && (h.n_local - h0.n_local).norm() < 1e-9
                        })
                    });
                    if flat && same {
                        let mut lo = origin;
                        let mut hi = origin;
                        for (h, d) in corner_hits.iter().zip(&corners) {
                            let p = origin + d * h.expect("all hit").t;
                            lo = lo.inf(&p);
                            hi = hi.sup(&p);
                        }
                        let eps = 1e-6;
                        c.retain(|&(_, i)| {
                            let b = aabbs[i];
                            i == h0.object
                                || (b.min.x <= hi.x + eps
                                    && b.max.x >= lo.x - eps
                                    && b.min.y <= hi.y + eps
                                    && b.max.y >= lo.y - eps
                                    && b.min.z <= hi.z + eps
                                    && b.max.z >= lo.z - eps)
                        });
                        if c.len() == 1 {
                            // Every ray of the tile enters this one face: a
                            // ray–plane intersection is all a ray needs.
                            let n = h0.n_local;
                            let axis = (0..3)
                                .max_by(|&a, &b| n[a].abs().total_cmp(&n[b].abs()))
                                .unwrap_or(0);
                            faces[candidates.len()] = Some((h0.object, axis, n[axis].signum()));
                        }
                    }
                }
                candidates.push(c);
            }
        }
        Self {
            scene,
            aabbs,
            near_bound,
            prep,
            origin,
            r_world_camera: r,
            k: *k,
            tile,
            tiles_x,
            candidates,
            faces,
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
        self.cast_hinted(ui, vi, u, v, None)
    }

    /// As [`FrameCaster::cast`], testing the object `hint` first (the object a
    /// neighbouring ray hit): its hit bounds the search from the start.
    #[inline]
    pub fn cast_hinted(
        &self,
        ui: usize,
        vi: usize,
        u: f64,
        v: f64,
        hint: Option<usize>,
    ) -> Option<Hit> {
        let t = (vi / self.tile) * self.tiles_x + ui / self.tile;
        let dir = self.dir(u, v);
        if let Some((obj, axis, sign)) = self.faces[t] {
            let p = &self.prep[obj];
            let o = &self.scene.objects[obj];
            if let crate::scene::Shape::Cuboid { half } = o.shape {
                let d_local = p.r_object_world * dir;
                let tt = (sign * half[axis] - p.origin_local[axis]) / d_local[axis];
                let mut n_local = Vec3::zeros();
                n_local[axis] = sign;
                return Some(Hit {
                    t: tt,
                    normal: o.t_world_object.rotation * n_local,
                    object: obj,
                    p_local: p.origin_local + d_local * tt,
                    n_local,
                });
            }
        }
        let mut best: Option<Hit> = None;
        if let Some(h) = hint {
            self.scene.test_object(h, &self.prep, &dir, &mut best);
        }
        let inv_d = Vec3::new(1.0 / dir.x, 1.0 / dir.y, 1.0 / dir.z);
        for &(lo, i) in &self.candidates[t] {
            let t_best = best.as_ref().map_or(f64::INFINITY, |b| b.t);
            if t_best <= lo {
                break;
            }
            // The world box test is cheap and, for the many axis-aligned
            // objects, exact: most candidates stop here.
            if Some(i) != hint && self.aabbs[i].hit(&self.origin, &inv_d, t_best).is_some() {
                self.scene.test_object(i, &self.prep, &dir, &mut best);
            }
        }
        best
    }

    /// Which object every pixel centre sees ([`Visibility`]), for
    /// [`FrameCaster::cast_pixel`].
    pub fn visibility(&self) -> Visibility {
        self.visibility_in(None)
    }

    /// As [`FrameCaster::visibility`], for the pixels `rows[v].0..rows[v].1`
    /// of each row `v` only: the others are left to be cast
    /// ([`FrameCaster::cast_hinted`]), as [`FrameCaster::cast_pixel`] would
    /// report them a miss.
    pub fn visibility_in(&self, rows: Option<&[(usize, usize)]>) -> Visibility {
        let ids = self.listed_objects();
        let (owner, faces) = rasterise(
            &self.prep,
            self.scene,
            &ids,
            &self.k,
            &self.r_world_camera,
            rows,
        );
        Visibility { owner, faces }
    }

    /// Every object in some tile's candidate list, by index, once.
    fn listed_objects(&self) -> Vec<usize> {
        let mut ids: Vec<usize> = self.candidates.iter().flatten().map(|&(_, i)| i).collect();
        ids.sort_unstable();
        ids.dedup();
        ids
    }

    /// The hit through the centre of pixel (u, v): what
    /// `cast_hinted(u, v, u, v, hint)` gives, bit for bit, but with the
    /// object known from `vis` where it is sure, one shape test instead of
    /// the tile's candidates.
    #[inline]
    pub fn cast_pixel(
        &self,
        vis: &Visibility,
        u: usize,
        v: usize,
        hint: Option<usize>,
    ) -> Option<Hit> {
        let t = (v / self.tile) * self.tiles_x + u / self.tile;
        if self.faces[t].is_some() {
            return self.cast_hinted(u, v, u as f64, v as f64, hint);
        }
        match vis.owner[v * self.k.width as usize + u] {
            MISS => None,
            UNSURE => self.cast_hinted(u, v, u as f64, v as f64, hint),
            f => {
                // The slab test's hit on the face it enters, computed as it
                // computes it (same operations on the same numbers), without
                // the other axes' slabs: their bounds are what made it sure.
                let f = &vis.faces[f as usize];
                let p = &self.prep[f.object];
                let d_local = p.r_object_world * self.dir(u as f64, v as f64);
                let da = d_local[f.axis];
                if da.abs() < 1e-15 {
                    return self.cast_hinted(u, v, u as f64, v as f64, hint);
                }
                let t = (f.sign * f.half - p.origin_local[f.axis]) * (1.0 / da);
                Some(Hit {
                    t,
                    normal: f.normal,
                    object: f.object,
                    p_local: p.origin_local + d_local * t,
                    n_local: f.n_local,
                })
            }
        }
    }

    /// Hit of the ray through (u, v) with object `i` alone.
    #[inline]
    pub fn cast_object(&self, i: usize, u: f64, v: f64) -> Option<Hit> {
        let mut best = None;
        let dir = self.dir(u, v);
        if self.near_bound[i].is_nan() {
            // An object no tile lists: its per-origin data is not made.
            let p = self.scene.prepare_one(i, &self.origin);
            self.scene.test_prepared(i, &p, &dir, &mut best);
        } else {
            self.scene.test_object(i, &self.prep, &dir, &mut best);
        }
        best
    }

    /// The key of this frame's cast ([`CastKey`]).
    ///
    /// Every object a ray is tested against is in its tile's candidate list
    /// (a hint is an earlier ray's hit, a face a candidate), and an object
    /// outside every list in both frames cannot be reached by either: the
    /// occlusion cull drops only objects behind a face that covers the tile.
    pub fn key(&self) -> CastKey {
        let objects = self
            .listed_objects()
            .into_iter()
            .map(|i| {
                let (pose, shape, plain) = state(&self.scene.objects[i]);
                (i, pose, shape, plain)
            })
            .collect();
        CastKey {
            intrinsics: self.k,
            origin: self.origin,
            r_world_camera: self.r_world_camera,
            objects,
        }
    }

    /// Fraction of tiles covered by a single face (diagnostics).
    pub fn face_tile_fraction(&self) -> f64 {
        self.faces.iter().filter(|f| f.is_some()).count() as f64 / self.faces.len() as f64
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
        let pose = looking_along_y(Vec3::new(0.0, -1.0, 0.0));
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

    /// A camera at `at` looking along world +y (optical x = world x, y = -z).
    fn looking_along_y(at: Vec3) -> Pose {
        kitpick_geometry::pose_from_axes(Vec3::x(), -Vec3::z(), Vec3::y(), at)
    }

    /// Every field of two hits, bit for bit.
    fn same(a: &Option<Hit>, b: &Option<Hit>) -> bool {
        let bits = |v: &Vec3| [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()];
        match (a, b) {
            (None, None) => true,
            (Some(a), Some(b)) => {
                a.object == b.object
                    && a.t.to_bits() == b.t.to_bits()
                    && bits(&a.normal) == bits(&b.normal)
                    && bits(&a.p_local) == bits(&b.p_local)
                    && bits(&a.n_local) == bits(&b.n_local)
            }
            _ => false,
        }
    }

    /// A cluttered scene of tilted boxes, boxes flush side by side (faces in
    /// one plane), a floor reaching behind the camera, a box around the
    /// last camera, cylinders (one beside the first camera, reaching behind
    /// it) and a sphere.
    fn cluttered() -> Scene {
        let mut s = Scene::default();
        let mut floor = Object::cuboid(
            Vec3::new(0.0, 0.0, -0.55),
            0.0,
            Vec3::new(20.0, 20.0, 0.1),
            ObjectKind::Structure,
        );
        floor.t_world_object.rotation = nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2);
        s.add(floor);
        for i in 0..150 {
            let f = i as f64;
            let mut o = Object::cuboid(
                Vec3::new(
                    (f * 0.37).sin() * 3.0,
                    2.5 + (f * 0.73).cos() * 1.5,
                    (f * 0.11).sin() * 0.5,
                ),
                f * 0.3,
                Vec3::new(
                    0.05 + 0.3 * (f * 0.9).sin().abs(),
                    0.3,
                    0.02 + 0.4 * (f * 1.3).cos().abs(),
                ),
                ObjectKind::Structure,
            );
            if i % 3 == 0 {
                o.t_world_object.rotation =
                    nalgebra::UnitQuaternion::from_euler_angles(f * 0.2, f * 0.1, f * 0.3);
            }
            s.add(o);
        }
        // Flush neighbours: equal fronts in one plane, touching sides.
        for j in 0..4 {
            s.add(Object::cuboid(
                Vec3::new(-0.6 + 0.3 * j as f64, 1.2, 0.1),
                0.0,
                Vec3::new(0.3, 0.2, 0.25),
                ObjectKind::Container,
            ));
        }
        // Around the camera at (0, -1, 0): not seen from inside.
        s.add(Object::cuboid(
            Vec3::new(0.0, -1.0, 3.0),
            0.0,
            Vec3::new(0.5, 0.5, 0.5),
            ObjectKind::Structure,
        ));
        s.add(Object::upright_cylinder(
            Vec3::new(0.3, 1.0, -0.2),
            0.05,
            0.4,
            ObjectKind::Person,
        ));
        s.add(Object::sphere(
            Vec3::new(-0.4, 1.5, 0.3),
            0.1,
            ObjectKind::Person,
        ));
        // Beside the first camera, reaching behind its image plane.
        s.add(Object::upright_cylinder(
            Vec3::new(0.45, -1.0, -0.3),
            0.3,
            0.6,
            ObjectKind::Trolley,
        ));
        s.build_index();
        s
    }

    #[test]
    fn visibility_casts_equal_ray_casts_bit_for_bit() {
        let s = cluttered();
        let tilted = {
            let base = looking_along_y(Vec3::new(0.2, -0.8, 0.4));
            let r = nalgebra::UnitQuaternion::from_euler_angles(0.4, -0.3, 0.25);
            Pose::from_parts(base.translation, r * base.rotation)
        };
        let cameras = [
            (
                PinholeIntrinsics::from_fov(160, 120, 1.4, 1.1),
                looking_along_y(Vec3::new(0.0, -1.0, 0.0)),
            ),
            (PinholeIntrinsics::from_fov(106, 60, 1.5, 0.9), tilted),
            (
                PinholeIntrinsics::from_fov(640, 480, 1.0, 0.8),
                looking_along_y(Vec3::new(0.05, 0.2, 0.0)),
            ),
            (
                PinholeIntrinsics::from_fov(224, 171, 1.1, 0.9),
                looking_along_y(Vec3::new(0.0, -1.0, 3.0)),
            ),
        ];
        let mut used = 0;
        for (n, (k, pose)) in cameras.iter().enumerate() {
            let fc = FrameCaster::new(&s, k, pose);
            let vis = fc.visibility();
            let (w, h) = (k.width as usize, k.height as usize);
            let (mut h_ray, mut h_vis) = (None, None);
            for v in 0..h {
                for u in 0..w {
                    let a = fc.cast_hinted(u, v, u as f64, v as f64, h_ray.map(|x: Hit| x.object));
                    let b = fc.cast_pixel(&vis, u, v, h_vis.map(|x: Hit| x.object));
                    assert!(same(&a, &b), "camera {n}, pixel {u},{v}: {a:?} vs {b:?}");
                    (h_ray, h_vis) = (a, b);
                }
            }
            if n < 3 {
                // Most rays of a view into the clutter are not cast.
                assert!(
                    vis.unsure_fraction() < 0.5,
                    "camera {n}: {}",
                    vis.unsure_fraction()
                );
                used += 1;
            }
        }
        assert_eq!(used, 3);
    }

    #[test]
    fn objects_out_of_view_stay_out_of_the_cast_key() {
        // Two boxes share a BVH leaf: one in front of the camera, one behind it.
        let mut s = Scene::default();
        let front = s.add(Object::cuboid(
            Vec3::new(0.0, 2.0, 0.0),
            0.0,
            Vec3::new(0.4, 0.4, 0.4),
            ObjectKind::Structure,
        ));
        let behind = s.add(Object::cuboid(
            Vec3::new(0.3, -1.5, 0.0),
            0.0,
            Vec3::new(0.4, 0.4, 0.4),
            ObjectKind::Structure,
        ));
        s.build_index();
        let k = PinholeIntrinsics::from_fov(106, 60, 1.5, 0.9);
        let pose = looking_along_y(Vec3::new(0.0, -0.5, 0.0));
        let key = FrameCaster::new(&s, &k, &pose).key();
        let ids: Vec<usize> = key.objects.iter().map(|o| o.0).collect();
        assert_eq!(ids, vec![front]);
        // Moving the box behind the camera leaves the key, so the cast, as it was.
        s.set_pose(
            behind,
            Pose::translation(0.1, -1.6, 0.2) * s.objects[behind].t_world_object,
        );
        assert_eq!(FrameCaster::new(&s, &k, &pose).key(), key);
    }

    #[test]
    fn a_key_said_to_hold_is_the_key_a_new_caster_gives() {
        use rand::{Rng, SeedableRng};
        let mut s = cluttered();
        let k = PinholeIntrinsics::from_fov(106, 60, 1.5, 0.9);
        let pose = looking_along_y(Vec3::new(0.0, -1.0, 0.0));
        let mut key = FrameCaster::new(&s, &k, &pose).key();
        let mut then = SceneStates::of(&s);
        assert!(key.holds(&then, &s, &k, &pose), "nothing moved");
        let other = Pose::translation(0.0, 0.0, 0.01) * pose;
        assert!(!key.holds(&then, &s, &k, &other), "the camera moved");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (mut held, mut moved_unseen, mut refused) = (0, 0, 0);
        for _ in 0..400 {
            // A random object jumps: mostly far out of view (behind the
            // camera, or beside the scene), else a little in place or into
            // the view.
            let i = rng.gen_range(0..s.objects.len());
            let t = &mut s.objects[i].t_world_object;
            t.translation.vector = match rng.gen_range(0..6) {
                0 | 1 => Vec3::new(rng.gen_range(-5.0..5.0), rng.gen_range(-9.0..-2.0), 0.0),
                2 | 3 => Vec3::new(rng.gen_range(8.0..12.0), rng.gen_range(-5.0..5.0), 0.0),
                4 => t.translation.vector + Vec3::new(0.0, 0.0, rng.gen_range(-0.05..0.05)),
                _ => Vec3::new(rng.gen_range(-0.5..0.5), rng.gen_range(0.0..1.0), 0.0),
            };
            let now = FrameCaster::new(&s, &k, &pose).key();
            if key.holds(&then, &s, &k, &pose) {
                assert_eq!(now, key, "said to hold, but the key changed");
                held += 1;
                moved_unseen += usize::from(SceneStates::of(&s) != then);
            } else {
                refused += 1;
                key = now;
                then = SceneStates::of(&s);
            }
        }
        // The shortcut is taken across moves out of view, and refused too.
        assert!(
            held > 50 && moved_unseen > 50 && refused > 20,
            "{held} {moved_unseen} {refused}"
        );
    }
}
