//! Roles of the surfaces, and the container front's corners and grasp pose.

use crate::grid::Grid;
use crate::hull::{convex_hull_with, nearest_hull_corners};
use crate::ransac::{fit_kind, PlaneKind, Threshold};
use crate::regions::{plane_axes, Role, Surface};
use kitpick_geometry::{pose_from_axes, Pose, Vec3};

/// Settings of role assignment and corner fitting.
#[derive(Debug, Clone)]
pub struct ContainerConfig {
    /// A shelf front is a band at most this tall, metres.
    pub max_shelf_front_height: f64,
    /// Surfaces within this distance of the shelf-front plane (and parallel)
    /// are shelf front too, metres.
    pub shelf_front_tolerance: f64,
    /// Smallest container front side, metres.
    pub min_container_side: f64,
    /// Angular scale of the centrality preference, radians.
    pub centrality_scale: f64,
    /// Largest angle between a container front's normal and the view ray, radians.
    pub max_front_angle: f64,
    /// A container front stands at most this far behind the shelf front,
    /// metres: what is deeper is the rack's back panel or a wall seen
    /// beside a narrow container.
    pub max_depth_behind_shelf: f64,
    /// What should be found, if known (e.g. from the site map): among the
    /// candidate fronts the one of that size and place is preferred.
    pub expect: Option<FrontHint>,
}

/// The front the caller expects to see.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrontHint {
    /// Registered width and height of the front, metres.
    pub size: [f64; 2],
    /// A point on the front's vertical centre line, e.g. the shelf-location
    /// marker under it, in the cloud's frame; `None`: anywhere.
    pub at: Option<Vec3>,
}

impl FrontHint {
    /// How well a surface `width` × `height` with centroid `centroid` and
    /// gravity-horizontal in-plane axis `h` matches, in (0, 1]. Surfaces can
    /// come out a few centimetres small (a glossy front's multipath band,
    /// dropout at the rim), so the size scales are generous; a fragment half
    /// the size or two fronts merged score near zero.
    pub(crate) fn score(&self, width: f64, height: f64, centroid: &Vec3, h: &Vec3) -> f64 {
        let (dw, dh) = (width - self.size[0], height - self.size[1]);
        let size = (-(dw / 0.06).powi(2) - (dh / 0.06).powi(2)).exp();
        let place = self.at.map_or(1.0, |a| {
            let lateral = (centroid - a).dot(h);
            (-(lateral / 0.15).powi(2)).exp()
        });
        (size * place).max(1e-6)
    }
}

impl Default for ContainerConfig {
    fn default() -> Self {
        Self {
            max_shelf_front_height: 0.09,
            shelf_front_tolerance: 0.02,
            min_container_side: 0.06,
            centrality_scale: 0.2,
            max_depth_behind_shelf: 0.3,
            max_front_angle: 60f64.to_radians(),
            expect: None,
        }
    }
}

/// Points and fitted geometry of the container front in its plane's 2-D frame,
/// kept for the debug picture.
#[derive(Debug, Clone, Default)]
pub struct Front2d {
    /// The front's points (a = right, b = up), metres.
    pub points: Vec<[f64; 2]>,
    /// Convex hull, counter-clockwise.
    pub hull: Vec<[f64; 2]>,
    /// Gravity-aligned bounding box: min and max corners.
    pub bbox: [[f64; 2]; 2],
    /// The study's corners: hull points nearest the box corners (TL, TR, BR, BL).
    pub hull_corners: [[f64; 2]; 4],
    /// Our corners from fitted edge lines (TL, TR, BR, BL).
    pub corners: [[f64; 2]; 4],
    /// Edge samples used for the line fits, per side (top, right, bottom, left).
    pub edge_samples: [Vec<[f64; 2]>; 4],
    /// The grasp point.
    pub grasp: [f64; 2],
}

/// The container front found in the cloud.
#[derive(Debug, Clone)]
pub struct ContainerEstimate {
    /// Grasp pose `T_camera_grasp`: origin at the middle of the top edge,
    /// z into the container, x along the top edge to the right, y = z × x.
    pub t_camera_grasp: Pose,
    /// Corners, camera frame: top-left, top-right, bottom-right, bottom-left as seen from the camera.
    pub corners: [Vec3; 4],
    /// Front normal, pointing towards the camera.
    pub normal: Vec3,
    /// Width of the front, metres.
    pub width: f64,
    /// Visible height of the front, metres.
    pub height: f64,
    /// Points on the front.
    pub inliers: usize,
    /// Confidence in [0, 1].
    pub confidence: f64,
    /// Whether the bottom edge was hidden (e.g. behind the shelf front) and taken from the lowest points.
    pub bottom_occluded: bool,
    /// The 2-D picture of the front.
    pub front2d: Front2d,
}

/// Assigns roles and returns the index of the container front, or why there is none.
/// `up` is gravity-up in the cloud's frame.
pub fn assign_roles(
    surfaces: &mut [Surface],
    cfg: &ContainerConfig,
    up: &Vec3,
) -> Result<usize, String> {
    let up = *up;
    let faces_camera = |s: &Surface| {
        let view = -s.centroid.normalize();
        s.plane.normal.dot(&view) > cfg.max_front_angle.cos()
    };
    let is_band = |s: &Surface| s.height <= cfg.max_shelf_front_height && s.width >= 2.5 * s.height;
    // The nearest front-facing band is the shelf front; every band in its plane is too
    // (after the split it breaks into pieces: this board's front and the one above).
    // The shelf front is near: at most 12 cm behind the nearest front-facing
    // surface, never the back panel seen between the containers. Depth is the
    // centroid's (a plane's offset d is small for a side face seen obliquely).
    let z_near = surfaces
        .iter()
        .filter(|s| s.vertical && faces_camera(s) && s.cells.len() >= 100)
        .map(|s| s.centroid.z)
        .fold(f64::MAX, f64::min);
    let shelf = surfaces
        .iter()
        .enumerate()
        .filter(|(_, s)| {
            s.vertical
                && s.cells.len() >= 100
                && faces_camera(s)
                && is_band(s)
                && s.centroid.z <= z_near + 0.12
        })
        .min_by(|a, b| a.1.centroid.z.total_cmp(&b.1.centroid.z))
        .map(|(i, _)| surfaces[i].plane);
    if let Some(sf) = shelf {
        for s in surfaces.iter_mut() {
            let parallel = s.plane.normal.dot(&sf.normal) > 3f64.to_radians().cos();
            if s.vertical
                && parallel
                && is_band(s)
                && (s.plane.d - sf.d).abs() < cfg.shelf_front_tolerance
            {
                s.role = Role::ShelfFront;
            }
        }
    }
    // The surface the location marker lies on is the shelf front, however
    // tall it looks (seen from above, a board's front and the board's edge
    // can come out as one surface taller than a band), never a container.
    let mut shelf = shelf;
    if let Some(at) = cfg.expect.and_then(|h| h.at) {
        for s in surfaces.iter_mut() {
            if s.vertical && s.role == Role::Other && holds_point(s, &at, &up) {
                s.role = Role::ShelfFront;
                shelf.get_or_insert(s.plane);
            }
        }
    }
    let mut best: Option<(usize, f64)> = None;
    let d_min = surfaces
        .iter()
        .filter(|s| s.vertical && s.role == Role::Other && faces_camera(s))
        .map(|s| s.plane.d)
        .fold(f64::MAX, f64::min);
    let candidate = |s: &Surface| {
        s.vertical
            && s.role == Role::Other
            && faces_camera(s)
            && s.width >= cfg.min_container_side
            && s.height >= cfg.min_container_side
            // A container stands behind the shelf front, never in front of it.
            && shelf.is_none_or(|sf| {
                s.plane.d >= sf.d - 0.01 && s.plane.d <= sf.d + cfg.max_depth_behind_shelf
            })
    };
    // Without a shelf front in view, what stands far behind the nearest
    // candidate is the back panel or a wall seen past the containers, not
    // a container (it can be far larger in the view than the one in front).
    let z_front = surfaces
        .iter()
        .filter(|s| candidate(s) && s.cells.len() >= 100)
        .map(|s| s.centroid.z)
        .fold(f64::MAX, f64::min);
    for (i, s) in surfaces.iter().enumerate() {
        if !candidate(s) {
            continue;
        }
        if shelf.is_none() && s.centroid.z > z_front + cfg.max_depth_behind_shelf {
            continue;
        }
        // Prefer the front centred in front of the camera (alignment put it
        // there); among those the largest, then the nearest (the study's rule).
        let theta = s
            .centroid
            .normalize()
            .dot(&Vec3::z())
            .clamp(-1.0, 1.0)
            .acos();
        let centrality = (-(theta / cfg.centrality_scale).powi(2)).exp();
        let proximity = (-(s.plane.d - d_min) / 0.5).exp();
        let mut score = s.area * centrality * proximity;
        if let Some(hint) = &cfg.expect {
            let (hx, _) = plane_axes(&s.plane.normal, &up);
            score *= hint.score(s.width, s.height, &s.centroid, &hx);
        }
        if best.is_none_or(|b| score > b.1) {
            best = Some((i, score));
        }
    }
    match best {
        Some((i, _)) => {
            surfaces[i].role = Role::ContainerFront;
            Ok(i)
        }
        None => Err(if surfaces.iter().any(|s| s.vertical) {
            "no front-facing vertical surface large enough for a container front".into()
        } else {
            "no vertical plane found".into()
        }),
    }
}

/// Whether `p` lies on the surface: within 2 cm of its plane and inside its
/// extent (1 cm margin) around its centroid. The extent is a percentile
/// box, so this holds for points on it, not in holes beside it.
fn holds_point(s: &Surface, p: &Vec3, up: &Vec3) -> bool {
    let (hx, vx) = plane_axes(&s.plane.normal, up);
    let r = p - s.centroid;
    s.plane.signed_distance(p).abs() < 0.02
        && r.dot(&hx).abs() < s.width / 2.0 + 0.01
        && r.dot(&vx).abs() < s.height / 2.0 + 0.01
}

/// Deepest range bias of a glossy front's multipath near its edges, metres.
const MULTIPATH_MAX: f64 = 0.02;
/// How far in from a glossy front's side and bottom edges multipath still
/// biases its points, metres.
const MULTIPATH_REACH: f64 = 0.04;
/// A depth step between neighbouring pixels at least this large ends a
/// multipath band (the edge of the front), metres.
const MULTIPATH_JUMP: f64 = 0.012;

/// A line `y = m·x + c` in a 2-D frame where x runs along the edge.
#[derive(Debug, Clone, Copy)]
struct Line {
    m: f64,
    c: f64,
    rms: f64,
    n: usize,
}

/// Robust straight-edge fit. Starts from the median (edges of an upright
/// container are axis-aligned in the gravity frame, so slope 0 is the right
/// prior and a median is immune to a minority of stray samples, e.g. from a
/// neighbour's sliver), then least squares with outlier trimming (dropouts
/// and flying pixels give a few samples a pixel off).
fn robust_line(samples: &[(f64, f64)], floor: f64, b: &mut LineScratch) -> Option<Line> {
    if samples.len() < 3 {
        return None;
    }
    // The k-th value in order, as sorting would give it (selection: the
    // fit runs for every side of every front fitted).
    let nth = |v: &mut [f64], k: usize| *v.select_nth_unstable_by(k, f64::total_cmp).1;
    let LineScratch { values, res, kept } = b;
    values.clear();
    values.extend(samples.iter().map(|p| p.1));
    let (mut m, mut c) = (0.0, nth(values, samples.len() / 2));
    let mut line = None;
    for _ in 0..4 {
        res.clear();
        res.extend(samples.iter().map(|p| p.1 - (m * p.0 + c)));
        values.clear();
        values.extend(res.iter().map(|r| r.abs()));
        let mad = nth(values, res.len() / 2) * 1.4826;
        let keep = (3.0 * mad).min(4.0 * floor) + floor;
        kept.clear();
        kept.extend(
            samples
                .iter()
                .zip(res.iter())
                .filter(|(_, r)| r.abs() <= keep)
                .map(|(p, _)| *p),
        );
        let use_ = &kept[..];
        if use_.len() < 3 {
            return line;
        }
        let n = use_.len() as f64;
        let (sx, sy) = use_.iter().fold((0.0, 0.0), |a, p| (a.0 + p.0, a.1 + p.1));
        let (mx, my) = (sx / n, sy / n);
        let (sxx, sxy) = use_.iter().fold((0.0, 0.0), |a, p| {
            (a.0 + (p.0 - mx).powi(2), a.1 + (p.0 - mx) * (p.1 - my))
        });
        m = if sxx > 1e-12 { sxy / sxx } else { 0.0 };
        c = my - m * mx;
        let rms = (use_
            .iter()
            .map(|p| (p.1 - (m * p.0 + c)).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        line = Some(Line {
            m,
            c,
            rms,
            n: use_.len(),
        });
    }
    line
}

/// The working lists of [`robust_line`]: values to select a median from,
/// the residuals and the samples kept.
#[derive(Default)]
struct LineScratch {
    values: Vec<f64>,
    res: Vec<f64>,
    kept: Vec<(f64, f64)>,
}

/// Fits the container front's edges and the grasp pose.
/// `owner` maps grid cells to surface indices (`u32::MAX` for none); `own` is this surface's index.
pub fn fit_container(
    grid: &Grid,
    s: &Surface,
    owner: &[u32],
    own: u32,
    thr: &Threshold,
    up: &Vec3,
) -> Result<ContainerEstimate, String> {
    fit_container_reusing(grid, s, owner, own, thr, up, None)
}

/// [`fit_container`] making the result's lists of `spare`'s (a former
/// result's picture), when given: a [`crate::Locator`] hands in its last.
pub(crate) fn fit_container_reusing(
    grid: &Grid,
    s: &Surface,
    owner: &[u32],
    own: u32,
    thr: &Threshold,
    up: &Vec3,
    spare: Option<Front2d>,
) -> Result<ContainerEstimate, String> {
    // Taken out for the fit and put back after, not borrowed: the fit waits
    // on rayon (`join`), and a thread that waits on rayon may run another
    // fit meanwhile (parallel callers), which then starts from empty lists.
    let mut b = FIT_SCRATCH.take();
    let fitted = fit_with(grid, s, owner, own, thr, up, &mut b, spare);
    FIT_SCRATCH.set(b);
    fitted
}

/// The working lists of a fit: a cell mask, values to select a percentile
/// from, the hull's sorted points and chain, and the edge lines' lists.
#[derive(Default)]
struct FitScratch {
    in_surface: Vec<bool>,
    values: Vec<f64>,
    sorted: Vec<[f64; 2]>,
    chain: Vec<[f64; 2]>,
    side: Vec<(f64, f64)>,
    line: LineScratch,
    // Edge samples by slice, and the outermost per slice.
    keyed: Vec<(i64, u32)>,
    outer: Vec<[f64; 2]>,
    /// Edge samples per side while they are found and thinned; the result
    /// gets a copy of each side's of its final length (one allocation a
    /// side, not one per doubling).
    edges: [Vec<[f64; 2]>; 4],
    /// The front's points of its second half of cells, projected on the
    /// other thread.
    half: Vec<[f64; 2]>,
    /// The tails a percentile is selected from.
    tails: [Vec<f64>; 2],
}

thread_local! {
    /// A fit's working lists, kept per thread: the fit runs from the
    /// pipeline and from the completion with a registered size, on
    /// whichever rayon thread, and should not allocate them every time.
    static FIT_SCRATCH: std::cell::RefCell<FitScratch> = Default::default();
}

/// [`fit_container_reusing`] with the working lists of `b`.
#[allow(clippy::too_many_arguments)]
fn fit_with(
    grid: &Grid,
    s: &Surface,
    owner: &[u32],
    own: u32,
    thr: &Threshold,
    up: &Vec3,
    b: &mut FitScratch,
    spare: Option<Front2d>,
) -> Result<ContainerEstimate, String> {
    let (mut points, mut hull, mut edge_samples) = match spare {
        Some(f) => (f.points, f.hull, f.edge_samples),
        None => Default::default(),
    };
    // An exactly vertical front (snapped to gravity) stands upright.
    let vertical = s.plane.normal.dot(up).abs() < 1e-6;
    let pl = s.plane;
    let n = pl.normal;
    let (hx, vx) = plane_axes(&n, up);
    let origin = -n * pl.d; // foot of the perpendicular from the camera
    let to2d = |q: &Vec3| [(q - origin).dot(&hx), (q - origin).dot(&vx)];
    // Ray projection: ToF noise lies along the ray, so the ray's intersection
    // with the fitted plane removes it from the in-plane coordinates.
    let proj = |i: usize| -> Option<[f64; 2]> {
        let p = grid.point(i)?;
        pl.intersect_ray_from_origin(&p).map(|q| to2d(&q))
    };
    let proj_ray = |i: usize| -> Option<[f64; 2]> {
        pl.intersect_ray_from_origin(&grid.ray(i)).map(|q| to2d(&q))
    };
    let FitScratch {
        in_surface,
        values,
        sorted,
        chain,
        side: side_scratch,
        line: line_scratch,
        keyed,
        outer,
        edges,
        half,
        tails,
    } = b;
    in_surface.clear();
    in_surface.resize(grid.pts.len(), false);
    for &c in &s.cells {
        in_surface[c as usize] = true;
    }
    // Sized up front (a filtered collect grows by doubling, copying).
    points.clear();
    points.reserve(s.cells.len());
    let project = |cells: &[u32], to: &mut Vec<[f64; 2]>| {
        to.extend(cells.iter().filter_map(|&c| proj(c as usize)));
    };
    if rayon::current_num_threads() > 1 {
        // In two halves, one per thread (a fifth of the fit), kept in order.
        let (first, second) = s.cells.split_at(s.cells.len() / 2);
        half.clear();
        rayon::join(|| project(first, &mut points), || project(second, half));
        points.extend_from_slice(half);
    } else {
        project(&s.cells, &mut points);
    }
    if points.len() < 20 {
        return Err("container front has too few points".into());
    }
    // The hull (a third of the fit) does not depend on the edges: on two
    // threads it is made beside them.
    let (occluded, biased, extent, slice) = {
        let (samples, values, keyed, outer) = (&mut *edges, &mut *values, &mut *keyed, &mut *outer);
        let [tail_lo, tail_hi] = tails;
        let (in_surface, points) = (&*in_surface, &points);
        let find_edges = move || {
            // Which grid step points "up" / "right" on the plane.
            let c3 = origin
                + hx * mean(points.iter().map(|p| p[0]))
                + vx * mean(points.iter().map(|p| p[1]));
            let img_dir = |d: &Vec3| -> (i32, i32) {
                let (u0, v0) = grid.k.project(&c3).unwrap_or((0.0, 0.0));
                let (u1, v1) = grid.k.project(&(c3 + d * 0.01)).unwrap_or((0.0, 0.0));
                let (du, dv) = (u1 - u0, v1 - v0);
                if du.abs() > dv.abs() {
                    (du.signum() as i32, 0)
                } else {
                    (0, dv.signum() as i32)
                }
            };
            let up_step = img_dir(&vx);
            let right_step = img_dir(&hx);
            let steps = [
                up_step,
                right_step,
                (-up_step.0, -up_step.1),
                (-right_step.0, -right_step.1),
            ];
            // Edge samples: a boundary point and its outward neighbour's ray bracket
            // the true edge; their midpoint is an unbiased estimate of it. Skip
            // neighbours that are missing, outside the image, or in front of the
            // plane (the edge is hidden there, e.g. by a strap or the shelf front).
            let max_gap = crate::regions::dropout_run(grid, c3.z);
            let max_band = (0.07 / (c3.z / grid.k.fx)).ceil() as usize;
            // Walks from `j` (behind the plane by -`sd0`) outward over points a little
            // behind the plane, each close in depth to the last (dropout skipped),
            // and returns the edge at the depth jump that ends the band. None when
            // the band is short (a flying pixel), long, meets the front or something
            // in its plane again, or recedes without a jump (a side face seen
            // obliquely): then the edge is where the plane's points end.
            let biased_band_edge = |j: usize, du: i32, dv: i32, sd0: f64| -> Option<[f64; 2]> {
                let (mut k, mut sd_k, mut walked) = (j, sd0, 1usize);
                let mut deepest = sd0;
                let missing = |q: usize| if grid.pts[q][2].is_finite() { 0 } else { 3 };
                loop {
                    let next = grid.step(k, du, dv)?;
                    let next = crate::regions::past_dropout(grid, next, du, dv, max_gap, missing)?;
                    let q = grid.point(next)?;
                    let sd = pl.signed_distance(&q);
                    if in_surface[next] || sd > thr.at(q.z) {
                        return None;
                    }
                    if sd_k - sd > MULTIPATH_JUMP {
                        // The jump: the edge lies between the band's last pixel and the next.
                        if walked < 3 || deepest > -thr.at(c3.z) {
                            return None;
                        }
                        let (a, b) = (proj_ray(k)?, proj_ray(next)?);
                        return Some([(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0]);
                    }
                    if sd < -MULTIPATH_MAX || walked >= max_band {
                        return None;
                    }
                    k = next;
                    sd_k = sd;
                    deepest = deepest.min(sd);
                    walked += 1;
                }
            };
            // The result's (its picture shows them), copied into it at the end.
            samples.iter_mut().for_each(Vec::clear);
            let mut occluded = [0usize; 4];
            let mut biased = [0usize; 4];
            for &c in &s.cells {
                let i = c as usize;
                for (side, &(du, dv)) in steps.iter().enumerate() {
                    let Some(j) = grid.step(i, du, dv) else {
                        continue;
                    };
                    if in_surface[j] {
                        continue;
                    }
                    let Some(q) = grid.point(j) else { continue };
                    let sd = pl.signed_distance(&q);
                    if sd > thr.at(q.z) {
                        // In front of the plane: the edge is hidden here (strap, shelf front).
                        occluded[side] += 1;
                        continue;
                    }
                    let (Some(a), Some(b)) = (proj(i), proj_ray(j)) else {
                        continue;
                    };
                    let inner = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
                    // Glossy fronts read long near their side and bottom edges
                    // (multipath in the concave corner), by up to about 15 mm: a band
                    // of pixels in or a little behind the plane that ends in a depth
                    // jump is still the front, and its edge is at the jump.
                    if side != 0 && sd > -MULTIPATH_MAX {
                        if let Some(e) = biased_band_edge(j, du, dv, sd) {
                            samples[side].push(e);
                            biased[side] += 1;
                            continue;
                        }
                    }
                    if sd > -thr.at(q.z) {
                        // A coplanar neighbour split off as a surface of its own
                        // borders the front: the edge is between the two pixels.
                        let other_surface =
                            owner.get(j).is_some_and(|&o| o != u32::MAX && o != own);
                        if side != 0 && !other_surface {
                            continue;
                        }
                        // In the band but not part of the front, above it: most often the crease
                        // where the top face (seen from above) meets the front, so the
                        // edge lies between the two pixels.
                        samples[side].push(inner);
                        continue;
                    }
                    // A mixed (flying) pixel lies between the front and what is
                    // behind it, in proportion to how much of its footprint the front
                    // covers: that fraction places the edge inside the pixel.
                    let mut edge = inner;
                    if let Some(j2) = grid.step(j, du, dv) {
                        if let (Some(q2), Some(c)) = (grid.point(j2), proj_ray(j2)) {
                            let ray = grid.ray(j);
                            let z_front = pl
                                .intersect_ray_from_origin(&ray)
                                .map(|p| p.z)
                                .unwrap_or(f64::NAN);
                            let (z_q, z_bg) = (q.z, q2.z);
                            if z_bg - z_front > 3.0 * thr.at(z_bg) && z_q < z_bg - thr.at(z_bg) {
                                let alpha = ((z_bg - z_q) / (z_bg - z_front)).clamp(0.0, 1.0);
                                let outer = [(b[0] + c[0]) / 2.0, (b[1] + c[1]) / 2.0];
                                edge = [
                                    inner[0] + alpha * (outer[0] - inner[0]),
                                    inner[1] + alpha * (outer[1] - inner[1]),
                                ];
                            }
                        }
                    }
                    samples[side].push(edge);
                }
            }
            // An edge sample must lie near the front's extent on its side (2nd/98th
            // percentile, ±3 cm): a sliver of a neighbour on the left has "right
            // edges" too, far from the front's right edge.
            let v = values;
            // The 2nd and 98th percentiles of coordinate `k`, selected in
            // the tails (four selections over all the points were a third
            // of finding the edges).
            let mut pct = |k: usize| -> (f64, f64) {
                v.clear();
                v.extend(points.iter().map(|p| p[k]));
                let last = (v.len() - 1) as f64;
                let (r_lo, r_hi) = ((last * 0.02) as usize, (last * 0.98) as usize);
                crate::regions::tail_ranks(v, r_lo, r_hi, tail_lo, tail_hi)
            };
            let ((a_lo, a_hi), (b_lo, b_hi)) = (pct(0), pct(1));
            let extent = [b_hi, a_hi, b_lo, a_lo];
            for (side, sm) in samples.iter_mut().enumerate() {
                let (k, sign) = [(1, 1.0), (0, 1.0), (1, -1.0), (0, -1.0)][side];
                let near = |p: &[f64; 2]| sign * (p[k] - extent[side]) > -0.03;
                if sm.iter().filter(|p| near(p)).count() >= 4 {
                    sm.retain(near);
                }
            }
            // Keep only the outermost sample per slice along each edge: samples from
            // holes inside the front or from a sliver beside it are not the edge.
            let slice =
                1.5 * grid.point(s.cells[0] as usize).map(|p| p.z).unwrap_or(0.5) / grid.k.fx;
            for (side, sm) in samples.iter_mut().enumerate() {
                let (along, across, sign) = match side {
                    0 => (0, 1, 1.0),
                    1 => (1, 0, 1.0),
                    2 => (0, 1, -1.0),
                    _ => (1, 0, -1.0),
                };
                // The samples by slice, each slice's in their order; per slice the
                // outermost, the first of equals.
                let keyed = &mut *keyed;
                keyed.clear();
                keyed.extend(
                    sm.iter()
                        .enumerate()
                        .map(|(i, p)| ((p[along] / slice).floor() as i64, i as u32)),
                );
                keyed.sort_unstable();
                let outer = &mut *outer;
                outer.clear();
                for group in keyed.chunk_by(|x, y| x.0 == y.0) {
                    let mut e = sm[group[0].1 as usize];
                    for &(_, i) in &group[1..] {
                        let p = sm[i as usize];
                        if sign * p[across] > sign * e[across] {
                            e = p;
                        }
                    }
                    outer.push(e);
                }
                outer.sort_by(|a, b| a[along].total_cmp(&b[along]));
                sm.clear();
                sm.extend_from_slice(outer);
            }
            (occluded, biased, extent, slice)
        };
        let hull = &mut hull;
        let make_hull = || convex_hull_with(points, sorted, chain, hull);
        rayon::join(find_edges, make_hull).0
    };
    let samples = &*edges;
    let pitch = {
        let z = grid
            .point(s.cells[s.cells.len() / 2] as usize)
            .map(|p| p.z)
            .unwrap_or(0.5);
        z / grid.k.fx
    };
    // Bounding box and hull (the study's method; ours refines it).
    let (mut a0, mut a1, mut b0, mut b1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in &points {
        a0 = a0.min(p[0]);
        a1 = a1.max(p[0]);
        b0 = b0.min(p[1]);
        b1 = b1.max(p[1]);
    }
    let hull_corners = nearest_hull_corners(&hull, [[a0, b1], [a1, b1], [a1, b0], [a0, b0]]);
    // Lines: top/bottom as b(a), left/right as a(b).
    let mut fit_side = |side: usize| -> Option<Line> {
        let sm = &mut *side_scratch;
        sm.clear();
        sm.extend(samples[side].iter().map(|p| {
            if side.is_multiple_of(2) {
                (p[0], p[1])
            } else {
                (p[1], p[0])
            }
        }));
        let min_needed = 4;
        if sm.len() < min_needed {
            return None;
        }
        robust_line(sm, 0.75 * pitch, line_scratch)
    };
    let top = fit_side(0).ok_or("container top edge not visible")?;
    let right = fit_side(1);
    let left = fit_side(3);
    let bottom = fit_side(2);
    // Hidden sides fall back to the extreme points (with the top's slope for the bottom).
    let right = right.unwrap_or(Line {
        m: 0.0,
        c: extent[1] + pitch / 2.0,
        rms: pitch,
        n: 0,
    });
    let left = left.unwrap_or(Line {
        m: 0.0,
        c: extent[3] - pitch / 2.0,
        rms: pitch,
        n: 0,
    });
    let bottom_occluded = bottom.is_none_or(|b| b.n < 4 || occluded[2] > b.n);
    let bottom = match bottom {
        Some(b) if !bottom_occluded => b,
        _ => Line {
            m: top.m,
            c: b0 - top.m * (a0 + a1) / 2.0,
            rms: pitch,
            n: 0,
        },
    };
    // Corners: intersections of a horizontal-ish line b = m a + c with a vertical-ish line a = m' b + c'.
    let meet = |hl: &Line, vl: &Line| -> [f64; 2] {
        let den = 1.0 - vl.m * hl.m;
        let a = if den.abs() > 1e-9 {
            (vl.m * hl.c + vl.c) / den
        } else {
            vl.c
        };
        [a, hl.m * a + hl.c]
    };
    let corners2 = [
        meet(&top, &left),
        meet(&top, &right),
        meet(&bottom, &right),
        meet(&bottom, &left),
    ];
    let to3d = |p: &[f64; 2]| origin + hx * p[0] + vx * p[1];
    let corners = corners2.map(|p| to3d(&p));
    let grasp2 = [
        (corners2[0][0] + corners2[1][0]) / 2.0,
        (corners2[0][1] + corners2[1][1]) / 2.0,
    ];
    let grasp = to3d(&grasp2);
    let width = (corners[1] - corners[0]).norm();
    let height = ((corners[0] - corners[3]).norm() + (corners[1] - corners[2]).norm()) / 2.0;
    if !(width > 0.0 && height > 0.0 && grasp.iter().all(|v| v.is_finite())) {
        return Err("container front edges are inconsistent".into());
    }
    // Orientation: z into the container, y down along the plane (gravity),
    // x = y × z along the top edge. Gravity is far more precise than a
    // 20 cm edge sampled every 2–3 mm; use the fitted edge only when the
    // container is visibly tilted.
    // Where a glossy front's multipath band was found at its sides, the
    // points near them read long too, by less than the band: they turn the
    // plane (the grasp's yaw) by up to a degree, so the normal comes from
    // the front's middle.
    let n = if vertical && biased[1] + biased[3] >= 4 {
        let a_left = (corners2[0][0] + corners2[3][0]) / 2.0 + MULTIPATH_REACH;
        let a_right = (corners2[1][0] + corners2[2][0]) / 2.0 - MULTIPATH_REACH;
        let b_low = (corners2[2][1] + corners2[3][1]) / 2.0 + MULTIPATH_REACH;
        let inner: Vec<Vec3> = s
            .cells
            .iter()
            .filter(|&&c| {
                proj_ray(c as usize)
                    .is_some_and(|p| p[0] > a_left && p[0] < a_right && p[1] > b_low)
            })
            .filter_map(|&c| grid.point(c as usize))
            .collect();
        if inner.len() >= 200 && inner.len() * 4 >= s.cells.len() {
            fit_kind(inner.iter().copied(), PlaneKind::Vertical, Some(up))
                .map(|(p, _)| p.facing_origin().normal)
                .filter(|m| m.dot(&n) > 5f64.to_radians().cos())
                .unwrap_or(n)
        } else {
            n
        }
    } else {
        n
    };
    let z_g = -n;
    let edge_dir = (corners[1] - corners[0]).normalize();
    let y_g = if vertical || edge_dir.dot(&hx).acos() < 5f64.to_radians() {
        -vx
    } else {
        z_g.cross(&edge_dir)
    };
    let x_g = y_g.cross(&z_g);
    let t_camera_grasp = pose_from_axes(x_g, y_g, z_g, grasp);
    // Confidence: enough points, a flat surface, a well-sampled straight top
    // edge, sides found, and a front that fills its rectangle — each
    // measured against the returns the camera gave (a dark or glossy front
    // loses many pixels at random; a well-measured one is still confident).
    let returns = rectangle_returns(
        grid, &pl, &to2d, &corners2, in_surface, &s.cells, thr, pitch,
    );
    let c_support = (s.cells.len() as f64 / 400.0).min(1.0);
    let noise = thr.at(grasp.z) / 2.5;
    // Range noise on thousands of points barely moves the plane; a large
    // rms means two surfaces taken for one.
    let c_flat = (-(s.rms / (3.0 * noise)).powi(2)).exp();
    // Top-edge samples: at most one per slice, and a slice yields one only
    // where its edge pixels returned.
    let slices = (width / slice).max(1.0);
    let expected_top = slices * (1.5 * returns.valid_share).min(1.0);
    let c_top = (top.n as f64 / (0.5 * expected_top)).min(1.0);
    // Straight within a pixel or so; a strap over the lip or a bent lip is worse.
    let c_edge = (-(top.rms / (3.0 * pitch)).powi(2)).exp();
    let c_fill = (returns.front_share / 0.8).min(1.0);
    let c_sides = if left.n >= 4 && right.n >= 4 {
        1.0
    } else {
        0.6
    };
    let confidence = (c_support * c_flat * c_top * c_edge * c_fill * c_sides).clamp(0.0, 1.0);
    for (kept, found) in edge_samples.iter_mut().zip(samples.iter()) {
        kept.clear();
        kept.extend_from_slice(found);
    }
    Ok(ContainerEstimate {
        t_camera_grasp,
        corners,
        normal: n,
        width,
        height,
        inliers: s.cells.len(),
        confidence,
        bottom_occluded,
        front2d: Front2d {
            points,
            hull,
            bbox: [[a0, b0], [a1, b1]],
            hull_corners,
            corners: corners2,
            edge_samples,
            grasp: grasp2,
        },
    })
}

/// What the camera returned inside the fitted rectangle of the front.
struct Returns {
    /// Share of the pixels inside with a point.
    valid_share: f64,
    /// Share of those points (occluders in front of the plane left out)
    /// that belong to the front.
    front_share: f64,
}

/// Counts the pixels whose rays meet the front's plane inside its fitted
/// rectangle (inset by a pixel): missing ones, the front's own, and others
/// on or behind the plane. Occluders in front of it (a strap, a label) say
/// nothing against the front and are left out.
#[allow(clippy::too_many_arguments)]
fn rectangle_returns(
    grid: &Grid,
    pl: &kitpick_geometry::Plane,
    to2d: &(impl Fn(&Vec3) -> [f64; 2] + Sync),
    corners: &[[f64; 2]; 4],
    in_surface: &[bool],
    cells: &[u32],
    thr: &Threshold,
    pitch: f64,
) -> Returns {
    let (mut u0, mut u1, mut v0, mut v1) = (usize::MAX, 0, usize::MAX, 0);
    for &c in cells {
        let (u, v) = (c as usize % grid.width, c as usize / grid.width);
        u0 = u0.min(u);
        u1 = u1.max(u);
        v0 = v0.min(v);
        v1 = v1.max(v);
    }
    let (u0, v0) = (u0.saturating_sub(3), v0.saturating_sub(3));
    let (u1, v1) = ((u1 + 3).min(grid.width - 1), (v1 + 3).min(grid.height - 1));
    // The rows in two halves, one per thread: counts add up to the same.
    // (`to2d` is generic, not `dyn`: called from a function of its own,
    // a `dyn` call per pixel took twice the time.)
    let mid = (v0 + v1).div_ceil(2);
    let count = |rows| {
        returns_in_rows(
            grid,
            pl,
            to2d,
            corners,
            in_surface,
            thr,
            pitch,
            u0..u1 + 1,
            rows,
        )
    };
    let ((m0, f0, o0), (m1, f1, o1)) = rayon::join(|| count(v0..mid), || count(mid..v1 + 1));
    let (missing, front, other) = (m0 + m1, f0 + f1, o0 + o1);
    let seen = front + other;
    Returns {
        valid_share: if seen + missing == 0 {
            1.0
        } else {
            (seen as f64 / (seen + missing) as f64).max(0.05)
        },
        front_share: if seen == 0 {
            0.0
        } else {
            front as f64 / seen as f64
        },
    }
}

/// [`rectangle_returns`]'s counts in columns `cols` of rows `rows`:
/// (missing, the front's own, others on or behind the plane).
#[allow(clippy::too_many_arguments)]
fn returns_in_rows(
    grid: &Grid,
    pl: &kitpick_geometry::Plane,
    to2d: &impl Fn(&Vec3) -> [f64; 2],
    corners: &[[f64; 2]; 4],
    in_surface: &[bool],
    thr: &Threshold,
    pitch: f64,
    cols: std::ops::Range<usize>,
    rows: std::ops::Range<usize>,
) -> (usize, usize, usize) {
    // Inside the quadrilateral TL, TR, BR, BL (counter-clockwise in a right,
    // b up is TL → BL → BR → TR), at least `pitch` from every side.
    let ccw = [corners[0], corners[3], corners[2], corners[1]];
    let inside = |p: [f64; 2]| {
        (0..4).all(|k| {
            let (a, b) = (ccw[k], ccw[(k + 1) % 4]);
            let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
            let len = (ex * ex + ey * ey).sqrt().max(1e-9);
            (ex * (p[1] - a[1]) - ey * (p[0] - a[0])) / len >= pitch
        })
    };
    let (mut missing, mut front, mut other) = (0usize, 0usize, 0usize);
    for v in rows {
        for u in cols.clone() {
            let i = v * grid.width + u;
            let Some(q) = pl.intersect_ray_from_origin(&grid.ray(i)) else {
                continue;
            };
            if !inside(to2d(&q)) {
                continue;
            }
            match grid.point(i) {
                None => missing += 1,
                Some(_) if in_surface[i] => front += 1,
                Some(p) if pl.signed_distance(&p) > thr.at(p.z) => {}
                Some(_) => other += 1,
            }
        }
    }
    (missing, front, other)
}

fn mean(it: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = it.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 {
        0.0
    } else {
        s / n as f64
    }
}
