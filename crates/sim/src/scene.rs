//! The world's geometry: oriented boxes, upright cylinders and spheres with
//! materials (albedo, marker textures, speckle), and ray casting against them
//! through a bounding-volume hierarchy.
//!
//! Objects are static (indexed by the BVH) or dynamic (people, a carried
//! container: tested one by one, so moving them costs nothing).

use crate::bvh::{Aabb, Bvh};
use kitpick_geometry::{Pose, Vec3};
use nalgebra::{Matrix3, Translation3, UnitQuaternion};
use std::sync::Arc;

/// What an object in the scene is, for ground-truth labels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectKind {
    /// A horizontal shelf board.
    ShelfBoard,
    /// The front strip of a shelf board (carries the shelf-location markers).
    ShelfFront,
    /// A container standing on a shelf.
    Container,
    /// A thin strap, cable or label on or in front of things.
    Strap,
    /// Rack uprights, back panels, walls and other static structure.
    Structure,
    /// A printed fiducial marker plate.
    Marker,
    /// The floor.
    Floor,
    /// The kitting trolley.
    Trolley,
    /// A static obstacle.
    Obstacle,
    /// A person.
    Person,
    /// The robot's own body (the gripper in its cameras' view, hard tier).
    Robot,
}

/// A solid's shape in its own frame (centred on the frame origin).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A box with half extents along the object's x, y, z axes, metres.
    Cuboid {
        /// Half extents, metres.
        half: Vec3,
    },
    /// A cylinder along the object's z axis.
    Cylinder {
        /// Radius, metres.
        radius: f64,
        /// Half of the length along z, metres.
        half_length: f64,
    },
    /// A sphere.
    Sphere {
        /// Radius, metres.
        radius: f64,
    },
}

/// Surface pattern that modulates an object's albedo in greyscale renders.
#[derive(Debug, Clone, PartialEq)]
pub enum Texture {
    /// Uniform albedo (stereo matching finds nothing to match on it).
    Plain,
    /// A fiducial on the object's +z face: the cell grid (black border
    /// included, `true` = white) covering a black square of side `side`
    /// metres centred on the face; the rest of the face is white.
    Marker {
        /// Cell grid, rows from the marker's top.
        grid: Arc<Vec<Vec<bool>>>,
        /// Side of the black square, metres.
        side: f64,
        /// Ink wear in [0, 1): fraction by which black cells are lightened.
        wear: f64,
    },
    /// Fine random albedo variation (concrete floor, cardboard).
    Speckle {
        /// Feature size, metres.
        scale: f64,
        /// Relative albedo variation.
        amplitude: f64,
    },
}

/// The edge of a cast shadow across a flat face: the side where
/// `x·cos(angle) + y·sin(angle) > offset` (face coordinates, metres)
/// receives only `light` of the lamp's light. Placed in a scene as a
/// [`CastShadow`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShadowEdge {
    /// Direction of the edge's normal in the face, radians.
    pub angle: f64,
    /// Distance of the edge from the face centre along that normal, metres.
    pub offset: f64,
    /// Share of the light that reaches the shadowed side, (0, 1].
    pub light: f64,
}

impl ShadowEdge {
    /// The light factor at face point (x, y), and whether it is in the shadow.
    #[inline]
    fn at(&self, x: f64, y: f64) -> (f64, bool) {
        let (s, c) = self.angle.sin_cos();
        if x * c + y * s > self.offset {
            (self.light, true)
        } else {
            (1.0, false)
        }
    }
}

/// A cast shadow falling across a marker and the surface around it: the
/// shadow of a post, a person or the arm does not end at the label's edge.
/// It darkens what lies within `reach` of the face centre, within
/// [`CastShadow::BAND`] of the face's plane, on the edge's shadowed side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CastShadow {
    /// The face frame (origin at its centre, z out of it), world to face.
    t_face_world: Pose,
    /// The face centre, world frame: most pixels are rejected on the
    /// distance to it alone (this runs for every pixel of a grey frame).
    centre: Vec3,
    /// The edge in face coordinates.
    pub edge: ShadowEdge,
    /// Radius of the shadowed patch around the face centre, metres.
    pub reach: f64,
}

impl CastShadow {
    /// Distance from the face's plane within which surfaces are shadowed,
    /// metres: the panel or shelf front the label is stuck on, also where a
    /// tilted label stands off it.
    pub const BAND: f64 = 0.025;

    /// A shadow across the face `t_world_face` (z out of the face).
    pub fn new(t_world_face: &Pose, edge: ShadowEdge, reach: f64) -> Self {
        Self {
            t_face_world: t_world_face.inverse(),
            centre: t_world_face.translation.vector,
            edge,
            reach,
        }
    }

    /// The light factor at a world point, and whether it is in the shadow.
    #[inline]
    pub fn at(&self, p_world: &Vec3) -> (f64, bool) {
        // Outside the patch's bounding sphere: lit (the test below would say so too).
        let bound = self.reach * self.reach + Self::BAND * Self::BAND;
        if (p_world - self.centre).norm_squared() > bound {
            return (1.0, false);
        }
        let q = self.t_face_world * nalgebra::Point3::from(*p_world);
        if q.z.abs() > Self::BAND || q.x * q.x + q.y * q.y > self.reach * self.reach {
            return (1.0, false);
        }
        self.edge.at(q.x, q.y)
    }
}

/// How a surface looks to a time-of-flight camera beyond its albedo.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TofSurface {
    /// Glossy: the largest multipath bias (range read long) at the face's
    /// concave corners (bottom and side edges), metres; 0 for matte. A
    /// glossy face also saturates (drops out) near normal incidence.
    pub multipath_bias: f64,
    /// Transparent wrap over the surface: depth through it is noisy and
    /// biased towards the camera.
    pub wrap: bool,
}

/// A solid in the world.
#[derive(Debug, Clone)]
pub struct Object {
    /// Geometry in the object frame.
    pub shape: Shape,
    /// Pose of the object frame in the world.
    pub t_world_object: Pose,
    /// What it is.
    pub kind: ObjectKind,
    /// Diffuse reflectivity in [0, 1]; dark surfaces drop out on ToF sensors.
    pub albedo: f64,
    /// Surface pattern.
    pub texture: Texture,
    /// Time-of-flight behaviour beyond the albedo (matte by default).
    pub tof: TofSurface,
}

impl Object {
    /// A box with the given centre, yaw about world z, and full size.
    pub fn cuboid(center: Vec3, yaw: f64, size: Vec3, kind: ObjectKind) -> Self {
        Self {
            shape: Shape::Cuboid { half: size / 2.0 },
            t_world_object: Pose::from_parts(
                Translation3::from(center),
                UnitQuaternion::from_axis_angle(&Vec3::z_axis(), yaw),
            ),
            kind,
            albedo: 0.6,
            texture: Texture::Plain,
            tof: TofSurface::default(),
        }
    }

    /// An upright cylinder standing with its axis along world z.
    pub fn upright_cylinder(center: Vec3, radius: f64, length: f64, kind: ObjectKind) -> Self {
        Self {
            shape: Shape::Cylinder {
                radius,
                half_length: length / 2.0,
            },
            t_world_object: Pose::translation(center.x, center.y, center.z),
            kind,
            albedo: 0.5,
            texture: Texture::Plain,
            tof: TofSurface::default(),
        }
    }

    /// A sphere.
    pub fn sphere(center: Vec3, radius: f64, kind: ObjectKind) -> Self {
        Self {
            shape: Shape::Sphere { radius },
            t_world_object: Pose::translation(center.x, center.y, center.z),
            kind,
            albedo: 0.5,
            texture: Texture::Plain,
            tof: TofSurface::default(),
        }
    }

    /// Sets the albedo (builder style).
    pub fn with_albedo(mut self, albedo: f64) -> Self {
        self.albedo = albedo;
        self
    }

    /// Sets the time-of-flight behaviour (builder style).
    pub fn with_tof(mut self, tof: TofSurface) -> Self {
        self.tof = tof;
        self
    }

    /// Sets the texture (builder style).
    pub fn with_texture(mut self, texture: Texture) -> Self {
        self.texture = texture;
        self
    }

    /// Half extents of the shape's own bounding box.
    pub(crate) fn local_half(&self) -> Vec3 {
        match self.shape {
            Shape::Cuboid { half } => half,
            Shape::Cylinder {
                radius,
                half_length,
            } => Vec3::new(radius, radius, half_length),
            Shape::Sphere { radius } => Vec3::repeat(radius),
        }
    }

    /// World-aligned bounding box.
    pub fn aabb(&self) -> Aabb {
        let r = self.t_world_object.rotation.to_rotation_matrix();
        let abs = r.matrix().abs();
        let ext = abs * self.local_half();
        let c = self.t_world_object.translation.vector;
        Aabb {
            min: c - ext,
            max: c + ext,
        }
    }

    /// Ray (origin `o`, direction `d`, object frame) against the shape:
    /// entry distance and the outward normal (object frame). Hits closer than
    /// `1e-9` (origin inside) do not count.
    #[inline]
    pub(crate) fn intersect_local(&self, o: &Vec3, d: &Vec3) -> Option<(f64, Vec3)> {
        match self.shape {
            Shape::Cuboid { half } => intersect_cuboid(&half, o, d),
            Shape::Cylinder {
                radius,
                half_length,
            } => intersect_cylinder(radius, half_length, o, d),
            Shape::Sphere { radius } => {
                let b = o.dot(d);
                let a = d.norm_squared();
                let c = o.norm_squared() - radius * radius;
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / a;
                (t > 1e-9).then(|| (t, (o + d * t) / radius))
            }
        }
    }

    /// Albedo at a point of the surface given in the object frame, with the
    /// outward normal there (object frame). Also returns a texture key that
    /// changes where the pattern has a hard edge (for anti-aliasing).
    pub fn albedo_at(&self, p_local: &Vec3, n_local: &Vec3) -> (f64, u32) {
        match &self.texture {
            Texture::Plain => (self.albedo, 0),
            Texture::Speckle { scale, amplitude } => {
                let v = face_noise(&(p_local / *scale), n_local);
                (
                    (self.albedo * (1.0 + amplitude * (v - 0.5) * 2.0)).clamp(0.0, 1.0),
                    0,
                )
            }
            Texture::Marker { grid, side, wear } => {
                if n_local.z < 0.5 {
                    return (self.albedo, 0);
                }
                let cells = grid.len();
                let cell = side / cells as f64;
                let c = fast_floor((p_local.x + side / 2.0) / cell);
                let r = fast_floor((side / 2.0 - p_local.y) / cell);
                if c < 0.0 || r < 0.0 || c >= cells as f64 || r >= cells as f64 {
                    return (0.85, 1); // white quiet zone
                }
                let (r, c) = (r as usize, c as usize);
                let black = 0.04 + 0.8 * wear;
                let a = if grid[r][c] { 0.85 } else { black };
                (a, 2 + (r * cells + c) as u32)
            }
        }
    }
}

#[inline]
fn intersect_cuboid(half: &Vec3, o: &Vec3, d: &Vec3) -> Option<(f64, Vec3)> {
    let mut t_near = f64::NEG_INFINITY;
    let mut t_far = f64::INFINITY;
    let mut axis = 0usize;
    let mut sign = 1.0;
    for a in 0..3 {
        let h = half[a];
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
        // `hi` is finite here (|d| ≥ 1e-15): a plain comparison does what
        // f64::min does, without its NaN handling.
        if hi < t_far {
            t_far = hi;
        }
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

#[inline]
fn intersect_cylinder(r: f64, hl: f64, o: &Vec3, d: &Vec3) -> Option<(f64, Vec3)> {
    let mut best: Option<(f64, Vec3)> = None;
    // Side.
    let a = d.x * d.x + d.y * d.y;
    if a > 1e-18 {
        let b = o.x * d.x + o.y * d.y;
        let c = o.x * o.x + o.y * o.y - r * r;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            if t > 1e-9 {
                let z = o.z + t * d.z;
                if z.abs() <= hl {
                    let p = o + d * t;
                    best = Some((t, Vec3::new(p.x / r, p.y / r, 0.0)));
                }
            }
        }
    }
    // Caps.
    if d.z.abs() > 1e-15 {
        for s in [-1.0, 1.0] {
            let t = (s * hl - o.z) / d.z;
            if t > 1e-9 && best.is_none_or(|b| t < b.0) {
                let (x, y) = (o.x + t * d.x, o.y + t * d.y);
                if x * x + y * y <= r * r && s * d.z < 0.0 {
                    best = Some((t, Vec3::new(0.0, 0.0, s)));
                }
            }
        }
    }
    best
}

/// `x.floor()` without the libm call (not inlined on baseline x86-64).
#[inline]
fn fast_floor(x: f64) -> f64 {
    let i = x as i64 as f64;
    if i > x {
        i - 1.0
    } else {
        i
    }
}

/// Lattice values of the noise, 256 × 256 and periodic: a table lookup costs
/// a fraction of hashing the lattice point for every sample.
fn lattice_table() -> &'static [f32] {
    static TABLE: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        (0..65536)
            .map(|k| lattice_hash(k & 255, k >> 8, 0) as f32)
            .collect()
    })
}

/// Smooth 2-D value noise in [0, 1] on the integer lattice (hash-based, so
/// it is the same for every run and needs no stored texture).
#[inline]
fn value_noise2(x: f64, y: f64) -> f64 {
    let (x0, y0) = (fast_floor(x), fast_floor(y));
    let (fx, fy) = (x - x0, y - y0);
    let sx = fx * fx * (3.0 - 2.0 * fx);
    let sy = fy * fy * (3.0 - 2.0 * fy);
    let t = lattice_table();
    let (i, j) = ((x0 as i64 & 255) as usize, (y0 as i64 & 255) as usize);
    let (i1, j1) = ((i + 1) & 255, (j + 1) & 255);
    let a = t[(j << 8) | i] as f64;
    let b = t[(j << 8) | i1] as f64;
    let c = t[(j1 << 8) | i] as f64;
    let d = t[(j1 << 8) | i1] as f64;
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

/// Noise on a box face: the two in-plane coordinates of the point.
#[inline]
fn face_noise(p: &Vec3, n: &Vec3) -> f64 {
    let (ax, ay, az) = (n.x.abs(), n.y.abs(), n.z.abs());
    if az >= ax && az >= ay {
        value_noise2(p.x, p.y)
    } else if ay >= ax {
        value_noise2(p.x, p.z)
    } else {
        value_noise2(p.y, p.z)
    }
}

/// A deterministic hash of a lattice point to [0, 1).
pub(crate) fn lattice_hash(i: i64, j: i64, k: i64) -> f64 {
    let mut h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (k as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth noise in [0, 1] at a world point (for hole patterns and lighting):
/// 2-D noise on an oblique projection, so floors and walls both vary.
#[inline]
pub(crate) fn smooth_noise(p: Vec3) -> f64 {
    value_noise2(p.x + 0.71 * p.z, p.y - 0.37 * p.z)
}

/// Whether box `b` may meet the convex cone with apex `origin` bounded by
/// `planes` (inward normals through the apex): for each plane, the box's
/// corner farthest along its normal lies on its inner side. Conservative.
#[inline]
pub(crate) fn box_meets_cone(b: &Aabb, origin: &Vec3, planes: &[Vec3]) -> bool {
    planes.iter().all(|n| {
        let p = Vec3::new(
            if n.x >= 0.0 { b.max.x } else { b.min.x },
            if n.y >= 0.0 { b.max.y } else { b.min.y },
            if n.z >= 0.0 { b.max.z } else { b.min.z },
        );
        n.dot(&(p - origin)) >= 0.0
    })
}

/// A ray hit.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    /// Distance along the ray direction as given (in units of its length).
    pub t: f64,
    /// Outward surface normal, world frame.
    pub normal: Vec3,
    /// Index of the object hit.
    pub object: usize,
    /// Hit point in the object frame.
    pub p_local: Vec3,
    /// Outward normal in the object frame.
    pub n_local: Vec3,
}

/// A set of objects with a BVH over the static ones.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    /// The objects; their index is the label in rendered ground truth.
    pub objects: Vec<Object>,
    /// Cast shadows (greyscale renders only: a ToF camera brings its own light).
    pub shadows: Vec<CastShadow>,
    dynamic: Vec<bool>,
    dynamic_list: Vec<usize>,
    bvh: Option<Bvh>,
}

/// Per-object data precomputed for one ray origin.
#[derive(Debug, Clone, Default)]
pub(crate) struct Prepared {
    pub r_object_world: Matrix3<f64>,
    pub origin_local: Vec3,
}

impl Scene {
    /// Adds a static object and returns its index. Call [`Scene::build_index`]
    /// after the last one (until then casts test every object).
    pub fn add(&mut self, o: Object) -> usize {
        self.objects.push(o);
        self.dynamic.push(false);
        self.bvh = None;
        self.objects.len() - 1
    }

    /// The light factor of the cast shadows at a world point, and whether
    /// one darkens it (its edge is then a texture edge for anti-aliasing).
    #[inline]
    pub fn light_at(&self, p_world: &Vec3) -> (f64, bool) {
        self.shadows
            .iter()
            .map(|s| s.at(p_world))
            .fold((1.0, false), |a, b| (a.0 * b.0, a.1 | b.1))
    }

    /// Adds an object that will move (tested outside the BVH).
    pub fn add_dynamic(&mut self, o: Object) -> usize {
        let i = self.add(o);
        self.make_dynamic(i);
        i
    }

    fn make_dynamic(&mut self, i: usize) {
        if !self.dynamic[i] {
            self.dynamic[i] = true;
            self.dynamic_list.push(i);
        }
    }

    /// Moves object `i`; a static object becomes dynamic (the BVH skips it).
    pub fn set_pose(&mut self, i: usize, t_world_object: Pose) {
        self.make_dynamic(i);
        self.objects[i].t_world_object = t_world_object;
    }

    /// Builds the BVH over the static objects.
    pub fn build_index(&mut self) {
        let items: Vec<(usize, Aabb)> = self
            .objects
            .iter()
            .enumerate()
            .filter(|(i, _)| !self.dynamic[*i])
            .map(|(i, o)| (i, o.aabb()))
            .collect();
        self.bvh = Some(Bvh::build(items));
    }

    /// Number of BVH nodes (0 without an index); for diagnostics.
    pub fn index_nodes(&self) -> usize {
        self.bvh.as_ref().map_or(0, |b| b.nodes.len())
    }

    pub(crate) fn prepare(&self, origin: &Vec3) -> Vec<Prepared> {
        (0..self.objects.len())
            .map(|i| self.prepare_one(i, origin))
            .collect()
    }

    /// Object `i`'s part of [`Scene::prepare`].
    #[inline]
    pub(crate) fn prepare_one(&self, i: usize, origin: &Vec3) -> Prepared {
        let b = &self.objects[i];
        let inv_rot = b.t_world_object.rotation.inverse().to_rotation_matrix();
        Prepared {
            r_object_world: *inv_rot.matrix(),
            origin_local: inv_rot * (origin - b.t_world_object.translation.vector),
        }
    }

    /// Tests object `i`, keeping the nearer of its hit and `best`.
    #[inline]
    pub(crate) fn test_object(
        &self,
        i: usize,
        prep: &[Prepared],
        dir: &Vec3,
        best: &mut Option<Hit>,
    ) {
        self.test_prepared(i, &prep[i], dir, best);
    }

    /// As [`Scene::test_object`], with object `i`'s per-origin data `p`.
    #[inline]
    pub(crate) fn test_prepared(&self, i: usize, p: &Prepared, dir: &Vec3, best: &mut Option<Hit>) {
        let d_local = p.r_object_world * dir;
        if let Some((t, n)) = self.objects[i].intersect_local(&p.origin_local, &d_local) {
            if best.as_ref().is_none_or(|b| t < b.t) {
                *best = Some(Hit {
                    t,
                    normal: self.objects[i].t_world_object.rotation * n,
                    object: i,
                    p_local: p.origin_local + d_local * t,
                    n_local: n,
                });
            }
        }
    }

    /// Nearest hit of the ray `origin + t·dir` with the origin prepared.
    pub(crate) fn cast_prepared(
        &self,
        prep: &[Prepared],
        origin: &Vec3,
        dir: &Vec3,
    ) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        match &self.bvh {
            Some(bvh) => {
                bvh.traverse(origin, dir, |i, t_max| {
                    if !self.dynamic[i] {
                        self.test_object(i, prep, dir, &mut best);
                    }
                    let _ = t_max;
                    best.map_or(f64::INFINITY, |b| b.t)
                });
                for &i in &self.dynamic_list {
                    self.test_object(i, prep, dir, &mut best);
                }
            }
            None => {
                for i in 0..self.objects.len() {
                    self.test_object(i, prep, dir, &mut best);
                }
            }
        }
        best
    }

    /// Nearest hit of a world-frame ray.
    pub fn cast(&self, origin: &Vec3, dir: &Vec3) -> Option<Hit> {
        let prep = self.prepare(origin);
        self.cast_prepared(&prep, origin, dir)
    }

    /// Boxes of the objects the BVH does not hold (the dynamic ones; every
    /// object before the index is built), for [`Scene::candidates_in_frustum`]:
    /// made once per frame, not once per tile.
    pub(crate) fn dynamic_boxes(&self) -> Vec<(usize, Aabb)> {
        match &self.bvh {
            Some(_) => self
                .dynamic_list
                .iter()
                .map(|&i| (i, self.objects[i].aabb()))
                .collect(),
            None => self.objects.iter().map(Object::aabb).enumerate().collect(),
        }
    }

    /// Objects whose bounding boxes may meet the convex cone with apex
    /// `origin` bounded by `planes` (inward normals through the apex);
    /// `dynamic` is [`Scene::dynamic_boxes`].
    pub(crate) fn candidates_in_frustum(
        &self,
        origin: &Vec3,
        planes: &[Vec3],
        dynamic: &[(usize, Aabb)],
        out: &mut Vec<usize>,
    ) {
        out.clear();
        let inside = |b: &Aabb| box_meets_cone(b, origin, planes);
        if let Some(bvh) = &self.bvh {
            bvh.collect(&inside, |i| {
                if !self.dynamic[i] {
                    out.push(i)
                }
            });
        }
        out.extend(dynamic.iter().filter(|(_, b)| inside(b)).map(|&(i, _)| i));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> Scene {
        let mut s = Scene::default();
        s.add(Object::cuboid(
            Vec3::new(0.0, 1.0, 0.0),
            0.0,
            Vec3::new(0.2, 0.2, 0.2),
            ObjectKind::Container,
        ));
        s.add(Object::upright_cylinder(
            Vec3::new(1.0, 0.0, 0.0),
            0.1,
            1.0,
            ObjectKind::Person,
        ));
        s.add(Object::sphere(
            Vec3::new(0.0, 0.0, 2.0),
            0.5,
            ObjectKind::Person,
        ));
        s
    }

    #[test]
    fn rays_hit_each_shape_where_expected() {
        for indexed in [false, true] {
            let mut s = scene();
            if indexed {
                s.build_index();
            }
            let h = s.cast(&Vec3::zeros(), &Vec3::new(0.0, 1.0, 0.0)).unwrap();
            assert!((h.t - 0.9).abs() < 1e-12);
            assert_eq!(h.object, 0);
            assert!((h.normal - Vec3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
            let h = s.cast(&Vec3::zeros(), &Vec3::new(1.0, 0.0, 0.0)).unwrap();
            assert!((h.t - 0.9).abs() < 1e-12 && h.object == 1);
            let h = s.cast(&Vec3::zeros(), &Vec3::new(0.0, 0.0, 1.0)).unwrap();
            assert!((h.t - 1.5).abs() < 1e-12 && h.object == 2);
            // Cylinder cap from above.
            let h = s
                .cast(&Vec3::new(1.0, 0.0, 2.0), &Vec3::new(0.0, 0.0, -1.0))
                .unwrap();
            assert!((h.t - 1.5).abs() < 1e-12 && (h.normal.z - 1.0).abs() < 1e-12);
            assert!(s.cast(&Vec3::zeros(), &Vec3::new(0.0, -1.0, 0.0)).is_none());
        }
    }

    #[test]
    fn bvh_agrees_with_brute_force_on_many_objects() {
        let mut s = Scene::default();
        for i in 0..300 {
            let f = i as f64;
            s.add(Object::cuboid(
                Vec3::new(
                    (f * 0.37).sin() * 5.0,
                    (f * 0.73).cos() * 5.0,
                    (f * 0.11).sin(),
                ),
                f * 0.3,
                Vec3::new(0.2, 0.3, 0.4),
                ObjectKind::Structure,
            ));
        }
        let brute = s.clone();
        s.build_index();
        let o = Vec3::new(0.1, 0.2, 0.3);
        for k in 0..2000 {
            let a = k as f64 * 0.0314;
            let d = Vec3::new(a.cos(), a.sin(), (a * 7.0).sin() * 0.2);
            let (x, y) = (brute.cast(&o, &d), s.cast(&o, &d));
            assert_eq!(x.map(|h| h.object), y.map(|h| h.object));
        }
    }

    #[test]
    fn marker_texture_reads_the_grid() {
        let grid = Arc::new(vec![
            vec![false, false, false],
            vec![false, true, false],
            vec![false, false, false],
        ]);
        let plate = Object::cuboid(
            Vec3::zeros(),
            0.0,
            Vec3::new(0.1, 0.1, 0.002),
            ObjectKind::Marker,
        )
        .with_texture(Texture::Marker {
            grid,
            side: 0.06,
            wear: 0.0,
        });
        let up = Vec3::z();
        assert!(plate.albedo_at(&Vec3::new(0.0, 0.0, 0.001), &up).0 > 0.8); // white centre cell
        assert!(plate.albedo_at(&Vec3::new(0.025, 0.0, 0.001), &up).0 < 0.1); // black border
        assert!(plate.albedo_at(&Vec3::new(0.045, 0.0, 0.001), &up).0 > 0.8); // quiet zone
    }

    #[test]
    fn a_cast_shadow_darkens_the_marker_and_the_surface_around_it_on_its_side() {
        // A marker face at (1, 2, 0.5) looking along world -y; the edge along
        // face x = 0.01: the right side gets 40 % of the light within 0.2 m.
        let t_world_face = Pose::from_parts(
            nalgebra::Translation3::new(1.0, 2.0, 0.5),
            UnitQuaternion::from_axis_angle(&Vec3::x_axis(), std::f64::consts::FRAC_PI_2),
        );
        let edge = ShadowEdge {
            angle: 0.0,
            offset: 0.01,
            light: 0.4,
        };
        let mut scene = Scene::default();
        scene
            .shadows
            .push(CastShadow::new(&t_world_face, edge, 0.2));
        let at = |x: f64, y: f64, z: f64| {
            scene.light_at(&(t_world_face * nalgebra::Point3::new(x, y, z)).coords)
        };
        assert_eq!(at(0.0, 0.0, 0.0), (1.0, false), "lit side");
        assert_eq!(at(0.02, 0.0, 0.0), (0.4, true), "on the plate");
        assert_eq!(
            at(0.15, 0.05, -0.004),
            (0.4, true),
            "on the panel beside it"
        );
        assert_eq!(at(0.25, 0.0, 0.0), (1.0, false), "beyond its reach");
        assert_eq!(at(0.02, 0.0, -0.1), (1.0, false), "on what stands behind");
    }
}
