//! Primary visibility by rasterising the cuboids' front faces: which object
//! the ray through each pixel centre meets first, for a frame's pixels at
//! once instead of one ray at a time.
//!
//! Seen from the camera, a cuboid's front face is the set of pixels where
//! five affine functions of the pixel coordinates are non-negative: the
//! inverse depth `q` of the face's plane along the ray (positive in front of
//! the camera), and, scaled by `q`, the four slabs of the face's other two
//! axes. So a face is a convex region, filled row by row between bounds that
//! take a few operations per row, with its inverse depth one multiply-add
//! per pixel. (Written here: no rasteriser crate takes oriented f64 boxes
//! seen through an arbitrary pinhole, clipped at the camera plane.)
//!
//! The result must name the object the caster's slab test would find, not
//! an approximation of it: the renders are compared bit for bit. So a pixel
//! whose centre lies within [`EDGE_MARGIN_PX`] of a face's edge, or whose two
//! nearest faces are within rounding of each other ([`DEPTH_TIE`]), is marked
//! [`UNSURE`], and the caller casts its ray as before. Everywhere else the
//! rounding of either method is many orders of magnitude below the margins,
//! and the caller computes the hit on the face found as the slab test
//! computes it. Cylinders and spheres are not rasterised: their boxes only
//! make the pixels they may cover unsure, where they may be nearest.

use crate::scene::{Prepared, Scene, Shape};
use kitpick_geometry::{PinholeIntrinsics, Vec3};
use nalgebra::Matrix3;
use std::cell::RefCell;

/// No object is hit through the pixel centre.
pub(crate) const MISS: u32 = u32::MAX;
/// Too close to an edge or a depth tie to decide here: cast the ray.
pub(crate) const UNSURE: u32 = u32::MAX - 1;

/// Pixel centres this close to a face's edge (pixels, Euclidean) are unsure.
const EDGE_MARGIN_PX: f64 = 1e-3;
/// Relative inverse-depth difference below which two faces tie.
const DEPTH_TIE: f32 = 1e-6;
/// Absolute inverse-depth difference (1/m) below which two faces tie.
const DEPTH_TIE_ABS: f32 = 1e-9;
/// A camera this close (metres) to the plane of one of a cuboid's faces
/// leaves the cuboid to the ray caster (its slab test rejects hits closer
/// than 1e-9 m, and on which side of the plane the camera is is rounding).
const PLANE_CLEARANCE: f64 = 1e-6;

/// Whether a cuboid of half extents `half` can be rasterised for a camera
/// at `p.origin_local` (its own frame): the camera is not too close to the
/// planes of its faces.
fn clear_of_planes(half: &Vec3, p: &Prepared) -> bool {
    (0..3).all(|a| (p.origin_local[a].abs() - half[a]).abs() > PLANE_CLEARANCE)
}

/// Per-pixel working state, kept per thread between frames (a greyscale
/// frame's is 2.5 MB: fresh pages for it each frame would cost more than
/// the filling).
#[derive(Default)]
struct Depths {
    /// Inverse depth of the nearest sure face so far (0 = none).
    best: Vec<f32>,
    /// Largest inverse depth of any other face that may cover the pixel.
    rival: Vec<f32>,
    /// A face's clipped outline, and the next clip of it ([`rows`]).
    poly: Vec<(f64, f64)>,
    next: Vec<(f64, f64)>,
}

thread_local! {
    static DEPTHS: RefCell<Depths> = RefCell::new(Depths::default());
}

/// A cuboid face that some pixel sees for sure, with what its hits share.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Face {
    /// The object.
    pub object: usize,
    /// The face's axis in the object frame.
    pub axis: usize,
    /// Its side: +1 or -1.
    pub sign: f64,
    /// The object's half extent along `axis`.
    pub half: f64,
    /// Outward normal in the object frame.
    pub n_local: Vec3,
    /// Outward normal in the world, computed as the slab test's hit does.
    pub normal: Vec3,
}

/// `a·u + b·v + c`.
#[derive(Clone, Copy, Debug)]
struct Affine {
    a: f64,
    b: f64,
    c: f64,
}

impl Affine {
    fn at(&self, u: f64, v: f64) -> f64 {
        self.a * u + self.b * v + self.c
    }

    fn scaled(&self, s: f64) -> Affine {
        Affine {
            a: self.a * s,
            b: self.b * s,
            c: self.c * s,
        }
    }

    fn plus(&self, o: &Affine) -> Affine {
        Affine {
            a: self.a + o.a,
            b: self.b + o.b,
            c: self.c + o.c,
        }
    }
}

/// The owner of every pixel centre of a `k` camera at `r_world_camera`
/// (origin prepared in `prep`) among `objects`: an index into the faces
/// returned, [`MISS`] or [`UNSURE`]; row-major. Cuboids [`clear_of_planes`]
/// are rasterised; the others (cylinders, spheres) only bound: wherever the box around one may
/// be seen no farther than a pixel's nearest face, that pixel is unsure.
///
/// With `rows`, only the pixels from `rows[v].0` up to (not including)
/// `rows[v].1` of each row `v` are filled; the others are left [`MISS`].
pub(crate) fn rasterise(
    prep: &[Prepared],
    scene: &Scene,
    objects: &[usize],
    k: &PinholeIntrinsics,
    r_world_camera: &Matrix3<f64>,
    rows: Option<&[(usize, usize)]>,
) -> (Vec<u32>, Vec<Face>) {
    let (w, h) = (k.width as usize, k.height as usize);
    let mut owner = vec![MISS; w * h];
    let mut faces = Vec::new();
    DEPTHS.with_borrow_mut(|d| {
        d.best.clear();
        d.best.resize(w * h, 0.0);
        d.rival.clear();
        d.rival.resize(w * h, f32::NEG_INFINITY);
        for &i in objects {
            let p = &prep[i];
            // Object-frame direction of the ray through pixel (u, v), per
            // axis as an affine function: r = ((u-cx)/fx, (v-cy)/fy, 1).
            let m = p.r_object_world * r_world_camera;
            let half = match scene.objects[i].shape {
                Shape::Cuboid { half } if clear_of_planes(&half, p) => half,
                _ => {
                    bound(&m, p, scene.objects[i].local_half(), k, d);
                    continue;
                }
            };
            let dir: [Affine; 3] = std::array::from_fn(|a| Affine {
                a: m[(a, 0)] / k.fx,
                b: m[(a, 1)] / k.fy,
                c: m[(a, 2)] - m[(a, 0)] * k.cx / k.fx - m[(a, 1)] * k.cy / k.fy,
            });
            let o = p.origin_local;
            for a in 0..3 {
                // The face the camera is in front of, if either.
                let s = if o[a] > half[a] {
                    1.0
                } else if o[a] < -half[a] {
                    -1.0
                } else {
                    continue;
                };
                // Ray parameter of the face's plane: t = g / dir_a.
                let g = s * half[a] - o[a];
                let q = dir[a].scaled(1.0 / g);
                let mut fns = [q; 5];
                let mut n = 1;
                for b in (0..3).filter(|&b| b != a) {
                    // q · p_b = o_b q + dir_b (t q = 1), within ±half_b · q.
                    let qp = q.scaled(o[b]).plus(&dir[b]);
                    fns[n] = q.scaled(half[b]).plus(&qp.scaled(-1.0));
                    fns[n + 1] = q.scaled(half[b]).plus(&qp);
                    n += 2;
                }
                if fill_face(&fns, &q, faces.len() as u32, w, h, rows, &mut owner, d) {
                    let mut n_local = Vec3::zeros();
                    n_local[a] = s;
                    faces.push(Face {
                        object: i,
                        axis: a,
                        sign: s,
                        half: half[a],
                        n_local,
                        normal: scene.objects[i].t_world_object.rotation * n_local,
                    });
                }
            }
        }
        for ((o, &b), &r) in owner.iter_mut().zip(&d.best).zip(&d.rival) {
            if *o == MISS {
                if r > f32::NEG_INFINITY {
                    *o = UNSURE;
                }
            } else if b <= r * (1.0 + DEPTH_TIE) + DEPTH_TIE_ABS {
                *o = UNSURE;
            }
        }
    });
    (owner, faces)
}

/// An object that is not rasterised, as a rival of every pixel its box
/// (half extents `half` in its frame; `m` maps camera to object axes) may
/// cover, at the inverse depth of the box's nearest point.
fn bound(
    m: &Matrix3<f64>,
    p: &Prepared,
    half: kitpick_geometry::Vec3,
    k: &PinholeIntrinsics,
    d: &mut Depths,
) {
    let (w, h) = (k.width as usize, k.height as usize);
    let mt = m.transpose();
    // The box in camera coordinates, as a camera-aligned box around it.
    let mut lo = kitpick_geometry::Vec3::repeat(f64::INFINITY);
    let mut hi = kitpick_geometry::Vec3::repeat(f64::NEG_INFINITY);
    for c in 0..8 {
        let corner = kitpick_geometry::Vec3::new(
            if c & 1 == 0 { -half.x } else { half.x },
            if c & 2 == 0 { -half.y } else { half.y },
            if c & 4 == 0 { -half.z } else { half.z },
        );
        let q = mt * (corner - p.origin_local);
        lo = lo.inf(&q);
        hi = hi.sup(&q);
    }
    if hi.z <= 0.0 {
        // Wholly behind the camera (the tiles test a looser, world-aligned
        // box against the camera plane): no ray meets it.
        return;
    }
    // Rays are (x', y', 1)·t, t the depth: a point (x, y, t) of the box is
    // seen at x' = x / t for t in (max(lo.z, 0), hi.z]. A box reaching
    // behind the camera is seen out to the image's edge on its side.
    let range = |l: f64, u: f64| -> (f64, f64) {
        if lo.z > 0.0 {
            let r = [l / lo.z, l / hi.z, u / lo.z, u / hi.z];
            (
                r.iter().copied().fold(f64::INFINITY, f64::min),
                r.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            )
        } else if l > 0.0 {
            (l / hi.z, f64::INFINITY)
        } else if u < 0.0 {
            (f64::NEG_INFINITY, u / hi.z)
        } else {
            (f64::NEG_INFINITY, f64::INFINITY)
        }
    };
    let ((x0, x1), (y0, y1)) = (range(lo.x, hi.x), range(lo.y, hi.y));
    // A pixel of margin around it.
    let (u0, u1) = (k.fx * x0 + k.cx - 1.0, k.fx * x1 + k.cx + 1.0);
    let (v0, v1) = (k.fy * y0 + k.cy - 1.0, k.fy * y1 + k.cy + 1.0);
    if u1 < 0.0 || v1 < 0.0 || u0 > (w - 1) as f64 || v0 > (h - 1) as f64 {
        return;
    }
    let q_hi = if lo.z > 1e-9 {
        (1.0 / lo.z * (1.0 + 1e-6)) as f32
    } else {
        f32::INFINITY
    };
    let clamp = |x: f64, n: usize| x.clamp(0.0, (n - 1) as f64);
    let (u0, u1) = (clamp(u0.floor(), w) as usize, clamp(u1.ceil(), w) as usize);
    let (v0, v1) = (clamp(v0.floor(), h) as usize, clamp(v1.ceil(), h) as usize);
    for v in v0..=v1 {
        for r in &mut d.rival[v * w + u0..=v * w + u1] {
            *r = r.max(q_hi);
        }
    }
}

/// Fills the pixels where all `fns` are non-negative with face `id` of
/// inverse depth `q`: sure inside, unsure within the margin of an edge.
/// Returns whether any pixel took the face as its nearest so far.
#[allow(clippy::too_many_arguments)]
fn fill_face(
    fns: &[Affine; 5],
    q: &Affine,
    id: u32,
    w: usize,
    h: usize,
    wanted: Option<&[(usize, usize)]>,
    owner: &mut [u32],
    d: &mut Depths,
) -> bool {
    let margin: [f64; 5] = std::array::from_fn(|k| EDGE_MARGIN_PX * fns[k].a.hypot(fns[k].b));
    let Some((v_lo, v_hi)) = rows(fns, &margin, w, h, &mut d.poly, &mut d.next) else {
        return false;
    };
    let mut took = false;
    let u_max = (w - 1) as f64;
    for v in v_lo..=v_hi {
        let vf = v as f64;
        // Possible: every function ≥ -margin; sure: every function ≥ +margin.
        let (mut plo, mut phi) = (0.0f64, u_max);
        let (mut slo, mut shi) = (0.0f64, u_max);
        for (f, &m) in fns.iter().zip(&margin) {
            let e = f.b * vf + f.c;
            if f.a > 0.0 {
                plo = plo.max((-m - e) / f.a);
                slo = slo.max((m - e) / f.a);
            } else if f.a < 0.0 {
                phi = phi.min((-m - e) / f.a);
                shi = shi.min((m - e) / f.a);
            } else {
                if e < -m {
                    phi = -1.0;
                }
                if e < m {
                    shi = -1.0;
                }
            }
        }
        // (f64::max and min never return NaN here: they start from 0 and
        // the image width, and a = 0 is handled apart.)
        if plo > phi {
            continue;
        }
        let (mut pu0, mut pu1) = (plo.ceil() as usize, phi.floor() as usize);
        if let Some(wanted) = wanted {
            let (a, b) = wanted[v];
            if a >= b {
                continue;
            }
            (pu0, pu1) = (pu0.max(a), pu1.min(b - 1));
        }
        let (su0, su1) = if slo <= shi {
            (slo.ceil() as usize, shi.floor() as usize)
        } else {
            (usize::MAX, 0)
        };
        let row = v * w;
        let qe = q.b * vf + q.c;
        for u in pu0..=pu1.min(w - 1) {
            let qv = (q.a * u as f64 + qe) as f32;
            let i = row + u;
            if u >= su0 && u <= su1 {
                if qv > d.best[i] {
                    if owner[i] != MISS {
                        d.rival[i] = d.rival[i].max(d.best[i]);
                    }
                    d.best[i] = qv;
                    owner[i] = id;
                    took = true;
                } else {
                    d.rival[i] = d.rival[i].max(qv);
                }
            } else {
                d.rival[i] = d.rival[i].max(qv);
            }
        }
    }
    took
}

/// The rows (pixel centres) the region `fns ≥ -margin` can reach: the
/// image's centre rectangle, widened by a pixel, clipped by each half-plane
/// (`poly` and `next` are scratch, kept between faces).
fn rows(
    fns: &[Affine; 5],
    margin: &[f64; 5],
    w: usize,
    h: usize,
    poly: &mut Vec<(f64, f64)>,
    next: &mut Vec<(f64, f64)>,
) -> Option<(usize, usize)> {
    let (x1, y1) = (w as f64, h as f64);
    poly.clear();
    poly.extend([(-1.0, -1.0), (x1, -1.0), (x1, y1), (-1.0, y1)]);
    for (f, &m) in fns.iter().zip(margin) {
        next.clear();
        let val = |p: &(f64, f64)| f.at(p.0, p.1) + m;
        for j in 0..poly.len() {
            let (p, q) = (poly[j], poly[(j + 1) % poly.len()]);
            let (fp, fq) = (val(&p), val(&q));
            if fp >= 0.0 {
                next.push(p);
            }
            if (fp >= 0.0) != (fq >= 0.0) {
                let t = fp / (fp - fq);
                next.push((p.0 + (q.0 - p.0) * t, p.1 + (q.1 - p.1) * t));
            }
        }
        std::mem::swap(poly, next);
        if poly.is_empty() {
            return None;
        }
    }
    let (lo, hi) = poly
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, u), p| {
            (l.min(p.1), u.max(p.1))
        });
    // A vertex found by interpolation carries rounding: a row more on either side.
    let lo = (lo.floor() - 1.0).max(0.0) as usize;
    let hi = (hi.ceil() + 1.0).min((h - 1) as f64);
    if hi < 0.0 || lo as f64 > hi {
        return None;
    }
    Some((lo, hi as usize))
}
