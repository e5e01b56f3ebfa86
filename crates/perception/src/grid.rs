//! An image-like grid over the cloud. Every later step works on pixel
//! neighbourhoods: they are the k nearest neighbours of a depth camera for free
//! (no k-d tree), they tell "behind", "in front" and "missing" apart along a
//! viewing ray, and connected components on them cost O(N).

use crate::LocateError;
use kitpick_cloud::{is_finite, PointCloud};
use kitpick_geometry::{PinholeIntrinsics, Vec3};

/// Closest depth kept; anything nearer is sensor garbage for a hand camera.
const MIN_Z: f32 = 0.02;

/// Organized clouds with more finite points than this are decimated.
const MAX_ORGANIZED: usize = 80_000;

/// The cloud laid out as an image, with a pinhole model of its rays.
#[derive(Debug, Clone)]
pub struct Grid {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Points (camera frame), NaN where there is none.
    pub pts: Vec<[f32; 3]>,
    /// Indices of the cells holding a point.
    pub valid: Vec<u32>,
    /// Pinhole model of the grid's rays: the sensor's intrinsics for an
    /// organized cloud (fitted to the points), or the virtual camera that
    /// laid out an unorganized one.
    pub k: PinholeIntrinsics,
    /// `k.ray`'s x per column and y per row: the splits intersect every
    /// surface cell's ray with a plane, and two divisions per ray were a
    /// good part of that.
    ray_x: Vec<f64>,
    ray_y: Vec<f64>,
    // Scratch of an unorganized layout: (x/z, y/z, point) and occupancy.
    layout: Vec<(f64, f64, usize)>,
    occupied: Vec<bool>,
}

impl Default for Grid {
    /// An empty grid, to be filled by [`Grid::lay_out`].
    fn default() -> Self {
        Grid {
            width: 0,
            height: 0,
            pts: Vec::new(),
            valid: Vec::new(),
            k: PinholeIntrinsics {
                fx: 1.0,
                fy: 1.0,
                cx: 0.0,
                cy: 0.0,
                width: 0,
                height: 0,
            },
            ray_x: Vec::new(),
            ray_y: Vec::new(),
            layout: Vec::new(),
            occupied: Vec::new(),
        }
    }
}

impl Grid {
    /// Builds the grid. Organized clouds keep their layout; unorganized ones
    /// are projected into a virtual pinhole image with about two points per
    /// cell (the nearest one kept), capped at `max_cells`.
    pub fn from_cloud(cloud: &PointCloud, max_cells: usize) -> Result<Grid, LocateError> {
        let mut g = Grid::default();
        g.lay_out(cloud, max_cells)?;
        Ok(g)
    }

    /// [`Grid::from_cloud`] into this grid's buffers, which are reused (a
    /// [`crate::Locator`] lays out every cloud in the same grid).
    pub fn lay_out(&mut self, cloud: &PointCloud, max_cells: usize) -> Result<(), LocateError> {
        let no_finite = || LocateError::NoFinitePoints {
            total: cloud.points.len(),
        };
        let finite = || cloud.points.iter().filter(|p| is_finite(p)).count();
        let usable = |p: &[f32; 3]| is_finite(p) && p[2] > MIN_Z;
        let pts = &mut self.pts;
        pts.clear();
        if cloud.is_organized() {
            // Large organized clouds are decimated to about MAX_ORGANIZED
            // points by keeping every s-th row and column: 320 × 240 of a
            // 640 × 480 camera still samples a container front every 2–3 mm,
            // finer than the hand ToF, at a quarter of the cost. A cloud of
            // no more cells than that is kept whole, without counting.
            let s = if cloud.points.len() <= MAX_ORGANIZED {
                1
            } else {
                ((finite() as f64 / MAX_ORGANIZED as f64).sqrt().ceil() as usize).max(1)
            };
            let (w, h) = (cloud.width.div_ceil(s), cloud.height.div_ceil(s));
            // The kept rows of the cloud, in order.
            let rows = || {
                (0..cloud.height)
                    .step_by(s)
                    .map(|v| &cloud.points[v * cloud.width..(v + 1) * cloud.width])
            };
            let valid = &mut self.valid;
            let mut copy = || {
                pts.reserve(w * h);
                valid.clear();
                for row in rows() {
                    for p in row.iter().step_by(s) {
                        if usable(p) {
                            valid.push(pts.len() as u32);
                            pts.push(*p);
                        } else {
                            pts.push([f32::NAN; 3]);
                        }
                    }
                }
            };
            // On two threads the intrinsics are fitted to the cloud's usable
            // points beside the copy (the same points in the same order, so
            // the same sums): the fit is about half of this stage.
            let k = if rayon::current_num_threads() > 1 {
                let fit = || {
                    let n: usize = rows()
                        .map(|row| row.iter().step_by(s).filter(|p| usable(p)).count())
                        .sum();
                    let mut sums = IntrinsicSums::new(n);
                    for (v, row) in rows().enumerate() {
                        for (u, p) in row.iter().step_by(s).enumerate() {
                            if usable(p) {
                                sums.add(u, v, p);
                            }
                        }
                    }
                    sums.fit(w, h)
                };
                rayon::join(copy, fit).1
            } else {
                copy();
                // Summed over the grid just written, with its cheaper test of
                // a kept point: the two-thread loop over the cloud's rows
                // took 0.75 M more instructions a call here (callgrind,
                // scene01). (A cloud 0 columns wide has no rows here.)
                let mut sums = IntrinsicSums::new(self.valid.len());
                for (v, row) in self.pts.chunks_exact(w.max(1)).enumerate() {
                    for (u, p) in row.iter().enumerate() {
                        if p[2].is_finite() {
                            sums.add(u, v, p);
                        }
                    }
                }
                sums.fit(w, h)
            };
            if self.valid.is_empty() && finite() == 0 {
                return Err(no_finite());
            }
            self.assemble(w, h, k);
            return Ok(());
        }
        // Unorganized: normalised image coordinates X = x/z, Y = y/z.
        let xy = &mut self.layout;
        xy.clear();
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for (i, p) in cloud.points.iter().enumerate() {
            if !usable(p) {
                continue;
            }
            let (x, y) = (p[0] as f64 / p[2] as f64, p[1] as f64 / p[2] as f64);
            // Rays beyond ~80° off axis are not a depth camera's view.
            if x.abs() > 6.0 || y.abs() > 6.0 {
                continue;
            }
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
            xy.push((x, y, i));
        }
        if xy.is_empty() {
            // No usable point (an unorganized cloud has no grid to report it on).
            return Err(no_finite());
        }
        let n = xy.len() as f64;
        let (span_x, span_y) = ((x1 - x0).max(1e-6), (y1 - y0).max(1e-6));
        // Spacing: start from area / N, then shrink by the occupied fraction
        // (holes in the scan would otherwise make cells too coarse).
        let mut s = (span_x * span_y / n).sqrt().max(1e-6);
        let occ = &mut self.occupied;
        for _ in 0..2 {
            let (w, h) = (
                ((span_x / s) as usize + 1).min(1 << 14),
                ((span_y / s) as usize + 1).min(1 << 14),
            );
            occ.clear();
            occ.resize(w * h, false);
            let mut m = 0usize;
            for &(x, y, _) in xy.iter() {
                let c =
                    (((y - y0) / s) as usize).min(h - 1) * w + (((x - x0) / s) as usize).min(w - 1);
                if !occ[c] {
                    occ[c] = true;
                    m += 1;
                }
            }
            s *= (m as f64 / n).sqrt().clamp(0.05, 1.0);
        }
        // About two points per cell, so scattered samples still leave few holes.
        s *= 2f64.sqrt();
        let mut w = (span_x / s) as usize + 1;
        let mut h = (span_y / s) as usize + 1;
        if w * h > max_cells {
            let f = ((w * h) as f64 / max_cells as f64).sqrt();
            s *= f;
            w = (span_x / s) as usize + 1;
            h = (span_y / s) as usize + 1;
        }
        pts.resize(w * h, [f32::NAN; 3]);
        for &(x, y, i) in xy.iter() {
            let c = (((y - y0) / s) as usize).min(h - 1) * w + (((x - x0) / s) as usize).min(w - 1);
            let p = cloud.points[i];
            // Keep the nearest point of the cell (NaN = empty cell).
            if pts[c][2].is_nan() || p[2] < pts[c][2] {
                pts[c] = p;
            }
        }
        self.find_valid();
        let k = PinholeIntrinsics {
            fx: 1.0 / s,
            fy: 1.0 / s,
            cx: -x0 / s - 0.5,
            cy: -y0 / s - 0.5,
            width: w as u32,
            height: h as u32,
        };
        self.assemble(w, h, k);
        Ok(())
    }

    /// Lists the cells holding a point.
    fn find_valid(&mut self) {
        let pts = &self.pts;
        self.valid.clear();
        self.valid
            .extend((0..pts.len() as u32).filter(|&i| pts[i as usize][2].is_finite()));
    }

    /// Makes this a `w` × `h` grid seen through `k`, with its ray tables.
    fn assemble(&mut self, w: usize, h: usize, k: PinholeIntrinsics) {
        self.width = w;
        self.height = h;
        self.ray_x.clear();
        self.ray_x.extend((0..w).map(|u| k.ray(u as f64, 0.0).x));
        self.ray_y.clear();
        self.ray_y.extend((0..h).map(|v| k.ray(0.0, v as f64).y));
        self.k = k;
    }

    /// Hands the point buffer over (for a result) and takes `spare` in
    /// its place, to be filled by the next [`Grid::lay_out`].
    pub(crate) fn swap_points(&mut self, spare: &mut Vec<[f32; 3]>) {
        std::mem::swap(&mut self.pts, spare);
    }

    /// The point in cell `i`, if any.
    #[inline]
    pub fn point(&self, i: usize) -> Option<Vec3> {
        let p = self.pts[i];
        p[2].is_finite()
            .then(|| Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
    }

    /// The viewing ray of cell `i` (z = 1).
    #[inline]
    pub fn ray(&self, i: usize) -> Vec3 {
        // The same numbers as `k.ray` of the cell's column and row.
        Vec3::new(self.ray_x[i % self.width], self.ray_y[i / self.width], 1.0)
    }

    /// The 4-neighbours of cell `i` in the order of [`DIRS`], `None`
    /// outside the grid: [`Grid::step`] of each, for one division (the
    /// loops over a cell's neighbours run tens of times per cell).
    #[inline]
    pub fn neighbours(&self, i: usize) -> [Option<usize>; 4] {
        let (u, v, w) = (i % self.width, i / self.width, self.width);
        [
            (v > 0).then(|| i - w),
            (u + 1 < w).then(|| i + 1),
            (v + 1 < self.height).then(|| i + w),
            (u > 0).then(|| i - 1),
        ]
    }

    /// The 4-neighbour of cell `i` one step along (du, dv), if inside the grid.
    #[inline]
    pub fn step(&self, i: usize, du: i32, dv: i32) -> Option<usize> {
        let (u, v) = (
            (i % self.width) as i64 + du as i64,
            (i / self.width) as i64 + dv as i64,
        );
        (u >= 0 && v >= 0 && (u as usize) < self.width && (v as usize) < self.height)
            .then(|| v as usize * self.width + u as usize)
    }
}

/// The steps (du, dv) to the 4-neighbours: up, right, down, left.
pub const DIRS: [(i32, i32); 4] = [(0, -1), (1, 0), (0, 1), (-1, 0)];

/// The sums of a least-squares fit of u = fx·x/z + cx and v = fy·y/z + cy
/// to the points of an organized cloud, which recovers the sensor's pinhole
/// model (exact for pinhole data). Every `stride`-th usable cell counts, in
/// grid order.
struct IntrinsicSums {
    stride: usize,
    skip: usize,
    // x, u, x², x·u; y, v, y², y·v; and the count.
    sx: f64,
    su: f64,
    sxx: f64,
    sxu: f64,
    sy: f64,
    sv: f64,
    syy: f64,
    syv: f64,
    n: f64,
}

impl IntrinsicSums {
    /// Sums over `count` usable cells (about 20,000 of them are taken).
    fn new(count: usize) -> Self {
        IntrinsicSums {
            stride: (count / 20000).max(1),
            skip: 0,
            sx: 0.0,
            su: 0.0,
            sxx: 0.0,
            sxu: 0.0,
            sy: 0.0,
            sv: 0.0,
            syy: 0.0,
            syv: 0.0,
            n: 0.0,
        }
    }

    /// The next usable cell, column `u` and row `v`, holding `p`.
    #[inline]
    fn add(&mut self, u: usize, v: usize, p: &[f32; 3]) {
        if self.skip > 0 {
            self.skip -= 1;
            return;
        }
        self.skip = self.stride - 1;
        let (x, y) = (p[0] as f64 / p[2] as f64, p[1] as f64 / p[2] as f64);
        let (u, v) = (u as f64, v as f64);
        self.sx += x;
        self.su += u;
        self.sxx += x * x;
        self.sxu += x * u;
        self.sy += y;
        self.sv += v;
        self.syy += y * y;
        self.syv += y * v;
        self.n += 1.0;
    }

    /// The fitted model of a `w` × `h` grid.
    fn fit(self, w: usize, h: usize) -> PinholeIntrinsics {
        let IntrinsicSums {
            sx,
            su,
            sxx,
            sxu,
            sy,
            sv,
            syy,
            syv,
            n,
            ..
        } = self;
        let fit = |s_a: f64, s_b: f64, s_aa: f64, s_ab: f64, size: usize| {
            let var = s_aa - s_a * s_a / n;
            if n < 3.0 || var <= 1e-12 {
                // Degenerate (a single column, a handful of points): a nominal 60° camera.
                let f = size as f64 / (2.0 * 30f64.to_radians().tan());
                return (f, (size as f64 - 1.0) / 2.0);
            }
            let f = (s_ab - s_a * s_b / n) / var;
            let c = (s_b - f * s_a) / n;
            (f, c)
        };
        let (fx, cx) = fit(sx, su, sxx, sxu, w);
        let (fy, cy) = fit(sy, sv, syy, syv, h);
        let (fx, fy) = if fx.is_finite() && fx > 0.0 && fy.is_finite() && fy > 0.0 {
            (fx, fy)
        } else {
            (w as f64, w as f64)
        };
        PinholeIntrinsics {
            fx,
            fy,
            cx,
            cy,
            width: w as u32,
            height: h as u32,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Grid;
    use crate::LocateError;
    use kitpick_cloud::PointCloud;

    #[test]
    fn an_organized_cloud_without_points_is_refused_on_one_thread_and_on_two() {
        let nan = [f32::NAN; 3];
        let clouds = [
            PointCloud::organized(vec![], 0, 2).unwrap(),
            PointCloud::organized(vec![nan; 6], 3, 2).unwrap(),
        ];
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            for cloud in &clouds {
                let r = pool.install(|| Grid::from_cloud(cloud, 1000));
                assert!(
                    matches!(r, Err(LocateError::NoFinitePoints { .. })),
                    "{threads} threads, {}×{}",
                    cloud.width,
                    cloud.height
                );
            }
        }
    }
}
