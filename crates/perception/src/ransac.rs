//! Iterative RANSAC plane fitting with inlier removal (the study's first
//! step), made fast and robust:
//! - hypotheses are scored on a regular sub-grid of ~3000 points (a plane
//!   worth keeping covers hundreds of them), and the winner is refined by
//!   least squares before its inliers are removed;
//! - the 2nd and 3rd sample points are drawn near the first in the image, so a
//!   sample lies on one surface far more often than three random points do;
//! - the inlier threshold grows with depth like ToF noise (σ ∝ z²);
//! - with gravity known, a hypothesis within `gravity_snap` of vertical or
//!   horizontal is snapped to it and refined under that constraint: shelf
//!   boards are level and fronts upright, and a narrow band such as a shelf
//!   front otherwise tilts freely into a compromise with the surface behind it.

use crate::grid::Grid;
use kitpick_geometry::{Plane, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How far from a plane a point may be and still belong to it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Threshold {
    /// A fixed distance, metres.
    Fixed(f64),
    /// `base + k·z²`, capped at `max` (matches ToF noise growing with z²).
    DepthScaled {
        /// Distance at zero depth, metres.
        base: f64,
        /// Growth with the squared depth, 1/m.
        k: f64,
        /// Upper bound, metres.
        max: f64,
    },
}

impl Threshold {
    /// The threshold at depth `z`.
    #[inline]
    pub fn at(&self, z: f64) -> f64 {
        match *self {
            Threshold::Fixed(t) => t,
            Threshold::DepthScaled { base, k, max } => (base + k * z * z).min(max),
        }
    }
}

/// Settings of the iterative plane search.
#[derive(Debug, Clone)]
pub struct RansacConfig {
    /// Inlier threshold.
    pub threshold: Threshold,
    /// Planes to extract at most.
    pub max_planes: usize,
    /// Hypotheses per plane at most (fewer when the plane is found early).
    pub max_iterations: usize,
    /// Stop when the best plane holds fewer than this fraction of the scored points.
    pub min_fraction: f64,
    /// Scored points (size of the sub-grid).
    pub sample_points: usize,
    /// Random seed (same seed, same planes).
    pub seed: u64,
    /// Snap hypotheses within this angle of vertical/horizontal (radians); `None` disables.
    pub gravity_snap: Option<f64>,
}

impl Default for RansacConfig {
    fn default() -> Self {
        Self {
            threshold: Threshold::DepthScaled {
                base: 0.004,
                k: 0.03,
                max: 0.05,
            },
            max_planes: 10,
            max_iterations: 80,
            min_fraction: 0.012,
            sample_points: 3000,
            seed: 0x006b_6974_7069_636b,
            gravity_snap: Some(20f64.to_radians()),
        }
    }
}

/// Orientation class of a plane with respect to gravity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlaneKind {
    /// Contains the up direction (snapped).
    Vertical,
    /// Normal along up (snapped).
    Horizontal,
    /// Neither (not snapped).
    Free,
}

/// A plane found by RANSAC, refined by least squares, normal towards the camera.
#[derive(Debug, Clone)]
pub struct FoundPlane {
    /// The plane.
    pub plane: Plane,
    /// Its class (snapped planes are exactly vertical/horizontal).
    pub kind: PlaneKind,
    /// Inliers among the scored sub-grid points (its connected piece).
    pub sample_inliers: usize,
    /// Grid cells of those inliers, the seeds of region growing.
    pub seeds: Vec<u32>,
}

/// Partial sums of the hypothesis score (see `find_planes`).
const LANES: usize = 8;

#[derive(Default)]
struct Sub {
    w: usize,
    h: usize,
    // (point, threshold) per sub-cell, None where the cell has no point.
    cells: Vec<Option<(Vec3, f64)>>,
    // Grid cell of each sub-cell.
    full: Vec<u32>,
}

/// The alive points in f32, one array per coordinate and one of 1/threshold
/// (the scoring loop then works on 4 points per instruction).
#[derive(Default)]
struct Packed {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    inv_t: Vec<f32>,
}

/// The buffers of [`find_planes`], kept between calls by a [`crate::Locator`].
#[derive(Default)]
pub(crate) struct Buffers {
    sub: Sub,
    alive: Vec<usize>,
    is_alive: Vec<bool>,
    comp: Vec<u32>,
    packed: Packed,
    band: Vec<usize>,
    piece: Vec<usize>,
    stack: Vec<usize>,
    visited: Vec<usize>,
    /// The list of planes and the planes' seed lists of the last call
    /// (given back by [`Buffers::keep`]), for the next.
    planes: Vec<FoundPlane>,
    seeds: Vec<Vec<u32>>,
}

impl Buffers {
    /// Keeps the lists of `planes` (a [`find_planes_with`] result) for the next call.
    pub(crate) fn keep(&mut self, mut planes: Vec<FoundPlane>) {
        // Last first: the next call takes them from the end, the first plane's first.
        self.seeds.extend(planes.drain(..).rev().map(|p| p.seeds));
        self.planes = planes;
    }
}

/// Finds up to `max_planes` planes in the grid.
pub fn find_planes(grid: &Grid, cfg: &RansacConfig, up: Option<Vec3>) -> Vec<FoundPlane> {
    find_planes_with(grid, cfg, up, &mut Buffers::default(), |_, _| {})
}

/// [`find_planes`] with the buffers of `b`; `found(k, plane)` is called with
/// each plane as soon as it is found, while the search goes on.
pub(crate) fn find_planes_with(
    grid: &Grid,
    cfg: &RansacConfig,
    up: Option<Vec3>,
    b: &mut Buffers,
    mut found: impl FnMut(usize, &FoundPlane),
) -> Vec<FoundPlane> {
    let snap = up.zip(cfg.gravity_snap);
    let step = ((grid.valid.len() as f64 / cfg.sample_points.max(10) as f64)
        .sqrt()
        .floor() as usize)
        .max(1);
    let (w, h) = (grid.width.div_ceil(step), grid.height.div_ceil(step));
    let Buffers {
        sub,
        alive,
        is_alive,
        comp: scratch,
        packed,
        band,
        piece,
        stack,
        visited,
        planes: kept_planes,
        seeds: kept_seeds,
    } = b;
    let Sub { cells, full, .. } = sub;
    cells.clear();
    cells.resize(w * h, None);
    full.clear();
    full.resize(w * h, 0);
    for sv in 0..h {
        for su in 0..w {
            // Centre of the block, so the sub-grid is not biased to one border.
            let (u, v) = (
                (su * step + step / 2).min(grid.width - 1),
                (sv * step + step / 2).min(grid.height - 1),
            );
            let gi = v * grid.width + u;
            full[sv * w + su] = gi as u32;
            if let Some(p) = grid.point(gi) {
                cells[sv * w + su] = Some((p, cfg.threshold.at(p.z)));
            }
        }
    }
    (sub.w, sub.h) = (w, h);
    let sub = &*sub;
    alive.clear();
    alive.extend((0..sub.cells.len()).filter(|&i| sub.cells[i].is_some()));
    let total = alive.len();
    let min_inliers = ((total as f64 * cfg.min_fraction) as usize).max(12);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    is_alive.clear();
    is_alive.resize(sub.cells.len(), false);
    for &i in alive.iter() {
        is_alive[i] = true;
    }
    let radius = (w.max(h) / 5).max(2) as i64;
    let mut planes = std::mem::take(kept_planes);
    planes.clear();
    scratch.clear();
    scratch.resize(sub.cells.len(), u32::MAX);
    for _ in 0..2 * cfg.max_planes {
        if planes.len() >= cfg.max_planes || alive.len() < min_inliers {
            break;
        }
        let mut best: Option<(Plane, usize, f64, PlaneKind)> = None;
        let mut iters = cfg.max_iterations;
        // Interleaved order (stride 7 through the raster), so that any prefix
        // samples the whole view: the preemptive test below scores a prefix.
        let m = alive.len();
        let gcd = |mut a: usize, mut b: usize| {
            while b != 0 {
                (a, b) = (b, a % b);
            }
            a
        };
        // A stride coprime with m visits every point exactly once.
        let stride = (7..).find(|&s| gcd(s, m.max(1)) == 1).unwrap_or(1);
        let Packed { x, y, z, inv_t } = packed;
        for a in [&mut *x, &mut *y, &mut *z, &mut *inv_t] {
            a.clear();
        }
        // Point `k` is alive point `(k · stride) mod m`, stepped to
        // without a division per point.
        let (step, mut at) = (stride % m.max(1), 0);
        for _ in 0..m {
            let (p, t) = sub.cells[alive[at]].unwrap();
            x.push(p.x as f32);
            y.push(p.y as f32);
            z.push(p.z as f32);
            inv_t.push((1.0 / t) as f32);
            at += step;
            if at >= m {
                at -= m;
            }
        }
        let prefix = (m / 4).max(1);
        let mut it = 0;
        while it < iters {
            it += 1;
            let Some((pl, centre)) = sample_plane(sub, alive, is_alive, radius, &mut rng) else {
                continue;
            };
            let (pl, kind) = snap_plane(pl, &centre, snap);
            // MSAC score: inliers weighted by how well they fit, so a plane
            // tilted to straddle two nearby surfaces loses to the surface itself.
            // The hot loop: a packed f32 copy of the alive points with 1/t.
            let (nx, ny, nz, d) = (
                pl.normal.x as f32,
                pl.normal.y as f32,
                pl.normal.z as f32,
                pl.d as f32,
            );
            let mut count = 0usize;
            let mut score = 0.0f32;
            // Eight partial sums (summed in a fixed order, so the result is
            // still the same on every run): with one running sum each point
            // waits for the last, with eight the loop is vectorised.
            let eval = |r: std::ops::Range<usize>, count: &mut usize, score: &mut f32| {
                let (x, y, z, it) = (&x[r.clone()], &y[r.clone()], &z[r.clone()], &inv_t[r]);
                let mut n = [0u32; LANES];
                let mut acc = [0.0f32; LANES];
                let full = x.len() / LANES * LANES;
                let chunks = x[..full]
                    .chunks_exact(LANES)
                    .zip(y[..full].chunks_exact(LANES))
                    .zip(z[..full].chunks_exact(LANES))
                    .zip(it[..full].chunks_exact(LANES));
                for (((cx, cy), cz), ci) in chunks {
                    for l in 0..LANES {
                        let r = (nx * cx[l] + ny * cy[l] + nz * cz[l] + d) * ci[l];
                        let inside = r.abs() < 1.0;
                        n[l] += inside as u32;
                        acc[l] += if inside { 1.0 - r * r } else { 0.0 };
                    }
                }
                for l in 0..x.len() - full {
                    let q = full + l;
                    let r = (nx * x[q] + ny * y[q] + nz * z[q] + d) * it[q];
                    if r.abs() < 1.0 {
                        n[l] += 1;
                        acc[l] += 1.0 - r * r;
                    }
                }
                *count += n.iter().sum::<u32>() as usize;
                *score += acc.iter().sum::<f32>();
            };
            eval(0..prefix, &mut count, &mut score);
            // Preemption: a hypothesis far behind the best on a quarter of
            // the points will not win on all of them.
            let best_so_far = best.map(|b| b.2).unwrap_or(0.0) as f32;
            if score * (m as f32 / prefix as f32) < 0.5 * best_so_far {
                continue;
            }
            eval(prefix..m, &mut count, &mut score);
            let score = score as f64;
            if best.is_none_or(|b| score > b.2) {
                best = Some((pl, count, score, kind));
                // Adaptive stop for 99.9 % confidence, with the local sampling's higher hit rate.
                let wgt = (count as f64 / alive.len() as f64).clamp(1e-3, 1.0);
                let need = ((1.0 - 0.999f64).ln() / (1.0 - wgt.powi(2)).max(1e-12).ln()).ceil();
                iters = iters.min((need as usize).max(12));
            }
        }
        let Some((mut pl, _, _, kind)) = best else {
            break;
        };
        // Least-squares refinement on the largest connected piece of the band:
        // a plane describes one surface, not every coplanar patch in the
        // scene, so neighbours a few cm away get planes of their own. Later
        // rounds use a tighter band, which pulls the plane onto the surface
        // instead of a compromise with the one beside or in front of it.
        let band_of = |pl: &Plane, width: f64, band: &mut Vec<usize>| {
            band.clear();
            band.extend(alive.iter().copied().filter(|&i| {
                let (p, t) = sub.cells[i].unwrap();
                pl.signed_distance(&p).abs() < width * t
            }));
        };
        let mut component = |members: &[usize], piece: &mut Vec<usize>| {
            largest_component(sub, members, scratch, stack, visited, piece)
        };
        for width in [1.0, 0.6, 0.6] {
            band_of(&pl, width, band);
            component(band, piece);
            if let Some((refit, _)) = fit(sub, piece, kind, up.as_ref()) {
                pl = refit;
            }
        }
        band_of(&pl, 1.0, band);
        component(band, piece);
        if piece.len() < min_inliers {
            // Nothing coherent here: drop the band from the search and go on.
            for &i in band.iter() {
                is_alive[i] = false;
            }
            alive.retain(|&i| is_alive[i]);
            continue;
        }
        for &i in piece.iter() {
            is_alive[i] = false;
        }
        alive.retain(|&i| is_alive[i]);
        let mut seeds = kept_seeds.pop().unwrap_or_default();
        seeds.clear();
        seeds.extend(piece.iter().map(|&i| sub.full[i]));
        planes.push(FoundPlane {
            plane: pl.facing_origin(),
            kind,
            sample_inliers: piece.len(),
            seeds,
        });
        found(planes.len() - 1, &planes[planes.len() - 1]);
    }
    planes
}

/// Snaps a hypothesis to vertical/horizontal when it is close to it.
pub fn snap_plane(pl: Plane, through: &Vec3, snap: Option<(Vec3, f64)>) -> (Plane, PlaneKind) {
    let Some((up, tol)) = snap else {
        return (pl, PlaneKind::Free);
    };
    let c = pl.normal.dot(&up);
    if c.abs() < tol.sin() {
        let n = (pl.normal - up * c).normalize();
        (
            Plane {
                normal: n,
                d: -n.dot(through),
            },
            PlaneKind::Vertical,
        )
    } else if c.abs() > tol.cos() {
        let n = up * c.signum();
        (
            Plane {
                normal: n,
                d: -n.dot(through),
            },
            PlaneKind::Horizontal,
        )
    } else {
        (pl, PlaneKind::Free)
    }
}

/// Least-squares plane of points under the constraint of `kind`.
pub fn fit_kind<I>(points: I, kind: PlaneKind, up: Option<&Vec3>) -> Option<(Plane, f64)>
where
    I: IntoIterator<Item = Vec3> + Clone,
{
    match (kind, up) {
        (PlaneKind::Vertical, Some(u)) => kitpick_geometry::fit_vertical_plane(points, u),
        (PlaneKind::Horizontal, Some(u)) => kitpick_geometry::fit_horizontal_plane(points, u),
        _ => kitpick_geometry::fit_plane(points),
    }
}

fn sample_plane(
    sub: &Sub,
    alive: &[usize],
    is_alive: &[bool],
    radius: i64,
    rng: &mut ChaCha8Rng,
) -> Option<(Plane, Vec3)> {
    let i0 = alive[rng.gen_range(0..alive.len())];
    let (u0, v0) = ((i0 % sub.w) as i64, (i0 / sub.w) as i64);
    let pick = |rng: &mut ChaCha8Rng| -> Option<usize> {
        for _ in 0..12 {
            let (u, v) = (
                u0 + rng.gen_range(-radius..=radius),
                v0 + rng.gen_range(-radius..=radius),
            );
            if u < 0 || v < 0 || u >= sub.w as i64 || v >= sub.h as i64 {
                continue;
            }
            let j = v as usize * sub.w + u as usize;
            if j != i0 && is_alive[j] {
                return Some(j);
            }
        }
        None
    };
    let i1 = pick(rng)?;
    let i2 = pick(rng)?;
    let (a, b, c) = (sub.cells[i0]?.0, sub.cells[i1]?.0, sub.cells[i2]?.0);
    let n = (b - a).cross(&(c - a));
    // Reject near-collinear samples: their normal is mostly noise.
    if n.norm() < 0.2 * (b - a).norm() * (c - a).norm() {
        return None;
    }
    Plane::from_points(&a, &b, &c).map(|p| (p, (a + b + c) / 3.0))
}

/// Largest 4-connected component of `members` on the sub-grid, into
/// `best` (`visited` lists every component in turn, `stack` the frontier).
fn largest_component(
    sub: &Sub,
    members: &[usize],
    comp: &mut [u32],
    stack: &mut Vec<usize>,
    visited: &mut Vec<usize>,
    best: &mut Vec<usize>,
) {
    const IN: u32 = u32::MAX - 1;
    for &i in members {
        comp[i] = IN;
    }
    visited.clear();
    // The largest so far as a range of `visited` (the first on a tie).
    let mut top = 0..0;
    let mut id = 0u32;
    for &s0 in members {
        if comp[s0] != IN {
            continue;
        }
        let start = visited.len();
        comp[s0] = id;
        stack.push(s0);
        while let Some(i) = stack.pop() {
            visited.push(i);
            let (u, v) = (i % sub.w, i / sub.w);
            let nbs = [
                (u > 0).then(|| i - 1),
                (u + 1 < sub.w).then(|| i + 1),
                (v > 0).then(|| i - sub.w),
                (v + 1 < sub.h).then(|| i + sub.w),
            ];
            for j in nbs.into_iter().flatten() {
                if comp[j] == IN {
                    comp[j] = id;
                    stack.push(j);
                }
            }
        }
        if visited.len() - start > top.len() {
            top = start..visited.len();
        }
        id += 1;
    }
    for &i in members {
        comp[i] = u32::MAX;
    }
    best.clear();
    best.extend_from_slice(&visited[top]);
}

fn fit(sub: &Sub, idx: &[usize], kind: PlaneKind, up: Option<&Vec3>) -> Option<(Plane, f64)> {
    if idx.len() < 3 {
        return None;
    }
    fit_kind(idx.iter().map(|&i| sub.cells[i].unwrap().0), kind, up)
}
