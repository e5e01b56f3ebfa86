//! The chosen front against its registered size: completed where a dark
//! or glossy front broke apart, split where two coplanar fronts merged,
//! and looked for above its location marker where no segment holds it.
//!
//! Both work on the front's *column profile*: every pixel's ray is
//! intersected with the front's plane and binned along the plane's
//! horizontal axis, and each bin (within the front's rows) says what its
//! rays see there: the front (points in its plane, or a little behind it in
//! a glossy front's multipath band), nothing (dropout, a ToF camera's
//! saturated highlight), something in front (a strap, a label) or
//! something behind (a gap between two fronts, the space beside a
//! container). Only a bin that sees *behind* the plane separates two
//! fronts; dropout and occluders do not. Region growing cannot tell these
//! apart over more than a few pixels (a saturated disc is tens of pixels
//! wide), the profile can, because it looks at whole columns. Rows are
//! profiled the same way to complete a front's height.

use crate::container::{
    fit_container, fit_container_reusing, ContainerEstimate, Front2d, FrontHint,
};
use crate::grid::Grid;
use crate::ransac::{PlaneKind, Threshold};
use crate::regions::{
    cell_owners, make_surface, neck_split, plane_axes, surface_on_plane, Role, Surface,
};
use kitpick_geometry::Vec3;

/// How far behind the plane a point still counts as the front: a glossy
/// front's multipath reads long by up to about 15 mm near its edges.
const BEHIND_BAND: f64 = 0.02;
/// Widest run of occluded (in-front) bins crossed: a strap or a label.
const MAX_OCCLUDER: f64 = 0.045;
/// A front is completed only when it is at least this much narrower than registered.
const SHORT_BY: f64 = 0.015;
/// Completion stops at the registered width plus this.
const GROW_MARGIN: f64 = 0.01;
/// A front is split only when it is at least this much wider than registered.
const WIDE_BY: f64 = 0.04;
/// Fewest bins of "behind" in a row that make a gap.
const MIN_GAP_BINS: usize = 2;

/// What one column bin's rays see.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Column {
    /// Mostly the front.
    Front,
    /// Mostly no returns.
    Missing,
    /// Mostly something in front of the plane.
    Occluded,
    /// Mostly something behind it: a gap or the front's end.
    Behind,
}

/// The column profile of a plane over a range of its horizontal axis.
struct Profile {
    /// Horizontal coordinate of bin 0's left edge, metres.
    a0: f64,
    /// Bin width, metres.
    bin: f64,
    /// What each bin sees, in order along the axis.
    cols: Vec<Column>,
}

impl Profile {
    /// Bins `[a_lo, a_hi]` of the plane's horizontal axis over its rows
    /// `[b_lo, b_hi]` (with `rows`: `[a_lo, a_hi]` of its up axis over the
    /// columns `[b_lo, b_hi]`).
    #[allow(clippy::too_many_arguments)]
    fn new(
        grid: &Grid,
        pl: &kitpick_geometry::Plane,
        thr: &Threshold,
        up: &Vec3,
        (a_lo, a_hi): (f64, f64),
        (b_lo, b_hi): (f64, f64),
        bin: f64,
        rows: bool,
    ) -> Profile {
        let (hx, vx) = plane_axes(&pl.normal, up);
        let (hx, vx) = if rows { (vx, hx) } else { (hx, vx) };
        let n = ((a_hi - a_lo) / bin).ceil().max(1.0) as usize;
        // Per bin: front, missing, in front, behind.
        let mut counts = vec![[0u32; 4]; n];
        for i in 0..grid.pts.len() {
            let Some(q) = pl.intersect_ray_from_origin(&grid.ray(i)) else {
                continue;
            };
            let (a, b) = (q.dot(&hx), q.dot(&vx));
            if a < a_lo || a >= a_hi || b < b_lo || b > b_hi {
                continue;
            }
            let k = (((a - a_lo) / bin) as usize).min(n - 1);
            let what = match grid.point(i) {
                None => 1,
                Some(p) => {
                    let sd = pl.signed_distance(&p);
                    let t = thr.at(p.z);
                    if sd > t {
                        2
                    } else if sd < -t.max(BEHIND_BAND) {
                        3
                    } else {
                        0
                    }
                }
            };
            counts[k][what] += 1;
        }
        let cols = counts
            .iter()
            .map(|c| {
                let total = c.iter().sum::<u32>();
                let valid = total - c[1];
                if total == 0 || (valid as f64) < 0.25 * total as f64 {
                    Column::Missing
                } else if c[0] as f64 >= 0.5 * valid as f64 {
                    Column::Front
                } else if c[3] >= c[2] {
                    Column::Behind
                } else {
                    Column::Occluded
                }
            })
            .collect();
        Profile {
            a0: a_lo,
            bin,
            cols,
        }
    }

    fn bin_of(&self, a: f64) -> usize {
        (((a - self.a0) / self.bin).max(0.0) as usize).min(self.cols.len() - 1)
    }

    /// Walks from bin `from` in direction `dir` (±1) over the front, through
    /// dropout of any length and occluders up to [`MAX_OCCLUDER`], and
    /// returns the last front bin before something behind the plane (or the
    /// profile's end, or `limit` bins).
    fn walk(&self, from: usize, dir: isize, limit: usize) -> usize {
        self.walk_through(from, dir, limit, MAX_OCCLUDER)
    }

    /// [`Profile::walk`] crossing occluders up to `max_occluder` metres.
    fn walk_through(&self, from: usize, dir: isize, limit: usize, max_occluder: f64) -> usize {
        let max_occ = (max_occluder / self.bin).floor() as usize;
        let (mut last, mut occ) = (from, 0usize);
        let mut k = from as isize;
        for _ in 0..limit {
            k += dir;
            if k < 0 || k as usize >= self.cols.len() {
                break;
            }
            match self.cols[k as usize] {
                Column::Front => {
                    last = k as usize;
                    occ = 0;
                }
                Column::Missing => {}
                Column::Occluded => {
                    occ += 1;
                    if occ > max_occ {
                        break;
                    }
                }
                Column::Behind => break,
            }
        }
        last
    }
}

/// 2nd and 98th percentiles of the surface's points along `axis`.
fn extent(grid: &Grid, s: &Surface, axis: &Vec3) -> Option<(f64, f64)> {
    extent_within(grid, s, axis, 50)
}

/// The `n/div`-th smallest and largest of the surface's points along `axis`
/// (`div` = 50: 2nd and 98th percentiles; `usize::MAX`: all of them).
fn extent_within(grid: &Grid, s: &Surface, axis: &Vec3, div: usize) -> Option<(f64, f64)> {
    let mut v: Vec<f64> = s
        .cells
        .iter()
        .filter_map(|&c| grid.point(c as usize))
        .filter_map(|p| s.plane.intersect_ray_from_origin(&p))
        .map(|q| q.dot(axis))
        .collect();
    if v.len() < 20 {
        return None;
    }
    let n = v.len();
    let lo = *v.select_nth_unstable_by(n / div, f64::total_cmp).1;
    let hi = *v.select_nth_unstable_by(n - 1 - n / div, f64::total_cmp).1;
    Some((lo, hi))
}

/// The bin width: a pixel's footprint on the front.
fn pixel_pitch(grid: &Grid, s: &Surface) -> f64 {
    (s.centroid.z / grid.k.fx).max(1e-4)
}

/// How far in from a completed front's sides its plane is refitted: a
/// glossy front's multipath band tilts a plane fitted to all its points.
const REFIT_INSET: f64 = 0.04;

/// The front `s` completed sideways over the columns that see it (in its
/// plane, dropout or an occluder), up to what is behind it or the
/// registered width, when it is short of that width: its cells then are
/// every point in its plane's band (and its multipath band) over those
/// columns and its rows, what other surfaces held there included. The
/// plane is refitted to the completed front's middle and the columns found
/// again with it (a plane fitted to a fragment beside a glossy band is
/// tilted by degrees). `None` when nothing was added.
pub(crate) fn complete_front(
    grid: &Grid,
    s: &Surface,
    hint: &FrontHint,
    thr: &Threshold,
    up: &Vec3,
) -> Option<Surface> {
    if s.width > hint.size[0] - SHORT_BY && s.height > hint.size[1] - SHORT_BY {
        return None;
    }
    let bin = pixel_pitch(grid, s);
    let mut pl = s.plane;
    let (hx, vx) = plane_axes(&pl.normal, up);
    let (mut a_lo, mut a_hi) = extent(grid, s, &hx)?;
    let (mut b_lo, mut b_hi) = extent(grid, s, &vx)?;
    let mut grew = false;
    for _pass in 0..2 {
        if a_hi - a_lo > hint.size[0] - SHORT_BY {
            break;
        }
        let (nb_lo, nb_hi) = (b_lo - 2.0 * bin, b_hi + 2.0 * bin);
        let h = b_hi - b_lo;
        // The middle rows: clear of the shelf front below and the top's crease.
        let rows = (b_lo + 0.15 * h, b_hi - 0.15 * h);
        let reach = hint.size[0] + GROW_MARGIN - (a_hi - a_lo);
        if reach <= bin {
            break;
        }
        let prof = Profile::new(
            grid,
            &pl,
            thr,
            up,
            (a_lo - reach - bin, a_hi + reach + bin),
            rows,
            bin,
            false,
        );
        let limit = (reach / bin).floor() as usize;
        let (l0, r0) = (prof.bin_of(a_lo), prof.bin_of(a_hi));
        let mut right = prof.walk(r0, 1, limit);
        let mut left = prof.walk(l0, -1, limit);
        // Both sides together stay within the registered width: the side
        // that grew more is cut back.
        let max_bins = ((hint.size[0] + GROW_MARGIN) / bin).floor() as usize;
        while right + 1 - left > max_bins.max(r0 + 1 - l0) {
            if right - r0 >= l0 - left {
                right -= 1;
            } else {
                left += 1;
            }
        }
        if right == r0 && left == l0 {
            break;
        }
        grew = true;
        a_lo = a_lo.min(prof.a0 + left as f64 * bin);
        a_hi = a_hi.max(prof.a0 + (right + 1) as f64 * bin);
        // The plane again, from the completed front's middle.
        let middle = (a_lo + REFIT_INSET, a_hi - REFIT_INSET);
        let inner = classify(grid, &pl, thr, up, middle, (nb_lo, nb_hi)).0;
        let new = match kitpick_geometry::fit_vertical_plane(
            inner.iter().filter_map(|&c| grid.point(c as usize)),
            up,
        ) {
            Some((p, _)) if inner.len() >= 50 => p.facing_origin(),
            _ => break,
        };
        // In-plane coordinates belong to their plane: carry the extent over
        // along the rays through its ends.
        let b_mid = (b_lo + b_hi) / 2.0;
        let (Some(lo), Some(hi)) = (
            reproject(&pl, &new, up, [a_lo, b_mid]),
            reproject(&pl, &new, up, [a_hi, b_mid]),
        ) else {
            break;
        };
        let (Some(blo), Some(bhi)) = (
            reproject(&pl, &new, up, [(a_lo + a_hi) / 2.0, b_lo]),
            reproject(&pl, &new, up, [(a_lo + a_hi) / 2.0, b_hi]),
        ) else {
            break;
        };
        (a_lo, a_hi, b_lo, b_hi) = (lo[0], hi[0], blo[1], bhi[1]);
        pl = new;
    }
    // Up and down the same way over the middle columns, to the registered
    // height: the part the first fragment lacked may reach higher or lower.
    // Downwards nothing in front is crossed (the shelf front hides the
    // foot); upwards a strap over the lip is.
    let reach = hint.size[1] + GROW_MARGIN - (b_hi - b_lo);
    if reach > bin {
        let w = a_hi - a_lo;
        let prof = Profile::new(
            grid,
            &pl,
            thr,
            up,
            (b_lo - reach - bin, b_hi + reach + bin),
            (a_lo + 0.15 * w, a_hi - 0.15 * w),
            bin,
            true,
        );
        let limit = (reach / bin).floor() as usize;
        let (l0, r0) = (prof.bin_of(b_lo), prof.bin_of(b_hi));
        let top = prof.walk(r0, 1, limit);
        let foot = prof.walk_through(l0, -1, limit, 0.0);
        let up_to = prof.a0 + (top + 1) as f64 * bin;
        let down_to = prof.a0 + foot as f64 * bin;
        grew |= top > r0 || foot < l0;
        // Within the registered height, the foot cut back first.
        b_hi = b_hi.max(up_to);
        b_lo = down_to.max(b_hi - hint.size[1] - GROW_MARGIN).min(b_lo);
    }
    let (nb_lo, nb_hi) = (b_lo - 2.0 * bin, b_hi + 2.0 * bin);
    if !grew {
        return None;
    }
    let (cells, band) = classify(grid, &pl, thr, up, (a_lo, a_hi), (nb_lo, nb_hi));
    let strict = make_surface(
        grid,
        s.plane_index,
        cells,
        s.filled.clone(),
        true,
        PlaneKind::Vertical,
        up,
    )?;
    let mut all = strict.cells;
    all.extend(band);
    surface_on_plane(
        grid,
        s.plane_index,
        strict.plane,
        strict.rms,
        all,
        s.filled.clone(),
        true,
        up,
    )
    .filter(|c| c.width > s.width || c.height > s.height)
}

/// The in-plane coordinates `ab` of plane `from` (along its horizontal and
/// up axes) as coordinates of plane `to`, along the camera ray through them.
fn reproject(
    from: &kitpick_geometry::Plane,
    to: &kitpick_geometry::Plane,
    up: &Vec3,
    ab: [f64; 2],
) -> Option<[f64; 2]> {
    let (hx, vx) = plane_axes(&from.normal, up);
    let p = hx * ab[0] + vx * ab[1] - from.normal * from.d;
    let q = to.intersect_ray_from_origin(&p)?;
    let (hx2, vx2) = plane_axes(&to.normal, up);
    Some([q.dot(&hx2), q.dot(&vx2)])
}

/// The valid cells whose rays cross the plane `pl` within `[a_lo, a_hi]` ×
/// `[b_lo, b_hi]` (in its horizontal and up axes): those in its band, and
/// those a little behind it (a glossy front's multipath band).
fn classify(
    grid: &Grid,
    pl: &kitpick_geometry::Plane,
    thr: &Threshold,
    up: &Vec3,
    (a_lo, a_hi): (f64, f64),
    (b_lo, b_hi): (f64, f64),
) -> (Vec<u32>, Vec<u32>) {
    let (hx, vx) = plane_axes(&pl.normal, up);
    let (mut cells, mut band) = (Vec::new(), Vec::new());
    for &c in &grid.valid {
        let Some(p) = grid.point(c as usize) else {
            continue;
        };
        let sd = pl.signed_distance(&p);
        let t = thr.at(p.z);
        if sd > t || sd < -t.max(BEHIND_BAND) {
            continue;
        }
        let Some(q) = pl.intersect_ray_from_origin(&p) else {
            continue;
        };
        let (a, b) = (q.dot(&hx), q.dot(&vx));
        if a >= a_lo && a <= a_hi && b >= b_lo && b <= b_hi {
            if sd >= -t {
                cells.push(c);
            } else {
                band.push(c);
            }
        }
    }
    (cells, band)
}

/// The front `s`, wider than registered, split at the gaps its column
/// profile shows (bins behind the plane between two runs of front), as
/// parts in left-to-right order; `None` when it is not too wide or has no gap.
pub(crate) fn split_front(
    grid: &Grid,
    s: &Surface,
    hint: &FrontHint,
    thr: &Threshold,
    up: &Vec3,
) -> Option<Vec<Surface>> {
    if s.width < hint.size[0] + WIDE_BY {
        return None;
    }
    split_front_at_gaps(grid, s, thr, up, false).filter(|p| p.len() >= 2)
}

/// The parts of `s` between the gaps of its column profile (`s` itself,
/// as one part, when it has none and `keep_whole`).
fn split_front_at_gaps(
    grid: &Grid,
    s: &Surface,
    thr: &Threshold,
    up: &Vec3,
    keep_whole: bool,
) -> Option<Vec<Surface>> {
    let pl = s.plane;
    let (hx, vx) = plane_axes(&pl.normal, up);
    let (a_lo, a_hi) = extent_within(grid, s, &hx, usize::MAX)?;
    let (b_lo, b_hi) = extent(grid, s, &vx)?;
    let h = b_hi - b_lo;
    let bin = pixel_pitch(grid, s);
    let prof = Profile::new(
        grid,
        &pl,
        thr,
        up,
        (a_lo, a_hi + bin),
        (b_lo + 0.15 * h, b_hi - 0.15 * h),
        bin,
        false,
    );
    // Cuts: the middle of every run of at least MIN_GAP_BINS behind bins
    // with front on both sides (missing and occluded bins within the run
    // belong to the gap: a thin occluder may stand in it).
    let mut cuts: Vec<f64> = Vec::new();
    let mut k = 0;
    let n = prof.cols.len();
    let mut seen_front = false;
    while k < n {
        if prof.cols[k] == Column::Front {
            seen_front = true;
            k += 1;
            continue;
        }
        let start = k;
        let mut behind = 0;
        while k < n && prof.cols[k] != Column::Front {
            behind += usize::from(prof.cols[k] == Column::Behind);
            k += 1;
        }
        if seen_front && k < n && behind >= MIN_GAP_BINS {
            cuts.push(prof.a0 + (start + k) as f64 / 2.0 * bin);
        }
    }
    if cuts.is_empty() && !keep_whole {
        return None;
    }
    // Cells beyond the outermost front columns go: a strip in the plane at
    // the front's foot (a board's edge) is no front in its middle rows.
    let first = prof.cols.iter().position(|&c| c == Column::Front)?;
    let last = prof.cols.iter().rposition(|&c| c == Column::Front)?;
    let (keep_lo, keep_hi) = (
        prof.a0 + first as f64 * bin - bin,
        prof.a0 + (last + 1) as f64 * bin + bin,
    );
    let mut parts: Vec<Vec<u32>> = vec![Vec::new(); cuts.len() + 1];
    for &c in &s.cells {
        let Some(q) = grid
            .point(c as usize)
            .and_then(|p| pl.intersect_ray_from_origin(&p))
        else {
            continue;
        };
        let a = q.dot(&hx);
        if a < keep_lo || a > keep_hi {
            continue;
        }
        let k = cuts.iter().take_while(|&&x| a > x).count();
        parts[k].push(c);
    }
    let parts: Vec<Surface> = parts
        .into_iter()
        .filter(|p| p.len() >= 40)
        .filter_map(|p| {
            make_surface(
                grid,
                s.plane_index,
                p,
                s.filled.clone(),
                true,
                PlaneKind::Vertical,
                up,
            )
        })
        .collect();
    (!parts.is_empty()).then_some(parts)
}

/// A fitted front misfits its registered size beyond these (width, height),
/// metres (under the mission's default tolerances, 3 and 4 cm).
const MISFIT: (f64, f64) = (0.025, 0.04);

/// Fits the chosen front and checks it against the registered size. When
/// there is none, or it misfits, the alternatives are fitted too: its part
/// between gaps that the hint says (two fronts merged), it completed (a
/// front cut short), and the front found above the location marker
/// ([`find_front_at`]); the one whose fitted size and place match the hint
/// best is taken (the first choice unless another matches better). Cells
/// the taken front gained leave the other surfaces. `owners` is the
/// surfaces' [`cell_owners`], on return the updated list's. Returns the
/// front's index in the updated list and its fit. The first choice's fit
/// makes its lists of `spare`'s ([`crate::container::fit_container_reusing`]):
/// when it matches, nothing else is fitted.
#[allow(clippy::too_many_arguments)]
pub(crate) fn fit_to_hint(
    grid: &Grid,
    surfaces: &mut Vec<Surface>,
    owners: &mut Vec<u32>,
    chosen: Result<usize, String>,
    hint: &FrontHint,
    thr: &Threshold,
    up: &Vec3,
    seed: u64,
    spare: Option<Front2d>,
) -> Result<(usize, ContainerEstimate), String> {
    let fit = |ss: &[Surface], owners: &[u32], i: usize| {
        fit_container(grid, &ss[i], owners, i as u32, thr, up).map(|e| (i, e))
    };
    let matches = |e: &ContainerEstimate| {
        let (hx, _) = plane_axes(&e.normal, up);
        hint.score(e.width, e.height, &e.t_camera_grasp.translation.vector, &hx)
    };
    let misfits = |e: &ContainerEstimate| {
        (e.width - hint.size[0]).abs() > MISFIT.0 || (e.height - hint.size[1]).abs() > MISFIT.1
    };
    let first = chosen.clone().and_then(|i| {
        fit_container_reusing(grid, &surfaces[i], owners, i as u32, thr, up, spare).map(|e| (i, e))
    });
    if first.as_ref().is_ok_and(|(_, e)| !misfits(e)) {
        return first;
    }
    let by_size = |p: &Surface| {
        let (hx, _) = plane_axes(&p.plane.normal, up);
        hint.score(p.width, p.height, &p.centroid, &hx)
    };
    // (surface, whether it takes the place of the first choice)
    let mut alternatives: Vec<(Surface, bool)> = Vec::new();
    if let Ok(i) = chosen {
        let s = &surfaces[i];
        if let Some(parts) = split_front(grid, s, hint, thr, up) {
            alternatives.extend(
                parts
                    .into_iter()
                    .max_by(|a, b| by_size(a).total_cmp(&by_size(b)))
                    .map(|p| (p, true)),
            );
        }
        alternatives.extend(complete_front(grid, s, hint, thr, up).map(|p| (p, true)));
    }
    alternatives.extend(find_front_at(grid, hint, thr, up, seed).map(|p| (p, false)));
    let mut best = first;
    let mut best_match = best.as_ref().map_or(0.0, |(_, e)| matches(e));
    let mut best_list: Option<(Vec<Surface>, Vec<u32>)> = None;
    for (alt, replaces) in alternatives {
        let mut ss = surfaces.clone();
        let replace = chosen.as_ref().ok().and_then(|&i| {
            ss[i].role = Role::Other;
            replaces.then_some(i)
        });
        let k = install(grid, &mut ss, alt, replace, up);
        let oo = cell_owners(grid.pts.len(), &ss);
        if let Ok((k, e)) = fit(&ss, &oo, k) {
            let m = matches(&e);
            if m > best_match {
                best_match = m;
                best = Ok((k, e));
                best_list = Some((ss, oo));
            }
        }
    }
    if let Some((ss, oo)) = best_list {
        *surfaces = ss;
        *owners = oo;
    }
    best
}

/// Puts `front` into the list as the container front, in place of the
/// surface `replace` (else at the end), and takes its cells from the others
/// (dropping those left with too few). Returns its index.
fn install(
    grid: &Grid,
    surfaces: &mut Vec<Surface>,
    mut front: Surface,
    replace: Option<usize>,
    up: &Vec3,
) -> usize {
    front.role = Role::ContainerFront;
    let mut taken = vec![false; grid.pts.len()];
    for &c in &front.cells {
        taken[c as usize] = true;
    }
    let old = std::mem::take(surfaces);
    let mut front = Some(front);
    let mut index = usize::MAX;
    for (k, s) in old.into_iter().enumerate() {
        if Some(k) == replace {
            index = surfaces.len();
            surfaces.extend(front.take());
            continue;
        }
        if !s.cells.iter().any(|&c| taken[c as usize]) {
            surfaces.push(s);
            continue;
        }
        let rest: Vec<u32> = s
            .cells
            .iter()
            .copied()
            .filter(|&c| !taken[c as usize])
            .collect();
        if rest.len() < 40 {
            continue;
        }
        let kind = if s.vertical {
            PlaneKind::Vertical
        } else {
            // Refitted freely: a horizontal board losing a crease cell keeps its role.
            PlaneKind::Free
        };
        if let Some(mut r) = make_surface(grid, s.plane_index, rest, s.filled, s.vertical, kind, up)
        {
            r.role = s.role;
            surfaces.push(r);
        }
    }
    if let Some(f) = front {
        index = surfaces.len();
        surfaces.push(f);
    }
    index
}

/// Draws of [`find_front_at`]'s plane search.
const SEEDED_DRAWS: usize = 200;
/// The search box reaches this far beside and above the registered front, metres.
const SEEDED_MARGIN: f64 = 0.04;
/// A container front stands between these distances behind its location
/// marker (the shelf front's own depth excluded), metres.
const SEEDED_DEPTH: (f64, f64) = (0.015, 0.15);

/// Looks for the registered front in the box above its location marker
/// (`hint.at`), when segmentation gave no usable front: a dark front that
/// drops out every other pixel breaks region growing everywhere, but its
/// points still lie in one vertical plane. RANSAC over the box's points
/// (vertical planes through two points, facing the camera within 35°), then
/// the plane's inliers, split at gaps and completed like any front.
pub(crate) fn find_front_at(
    grid: &Grid,
    hint: &FrontHint,
    thr: &Threshold,
    up: &Vec3,
    seed: u64,
) -> Option<Surface> {
    use rand::{Rng, SeedableRng};
    let at = hint.at?;
    let horiz = |v: Vec3| (v - up * v.dot(up)).try_normalize(1e-9);
    let fwd = horiz(at)?;
    let lat = up.cross(&fwd);
    let [w, h] = hint.size;
    let in_box = |p: &Vec3| {
        let r = p - at;
        let (x, y, z) = (r.dot(&lat), r.dot(up), r.dot(&fwd));
        x.abs() <= w / 2.0 + SEEDED_MARGIN
            && (0.01..=h + SEEDED_MARGIN).contains(&y)
            && (SEEDED_DEPTH.0..=SEEDED_DEPTH.1).contains(&z)
    };
    let cand: Vec<(u32, Vec3)> = grid
        .valid
        .iter()
        .filter_map(|&c| grid.point(c as usize).map(|p| (c, p)))
        .filter(|(_, p)| in_box(p))
        .collect();
    if cand.len() < 100 {
        return None;
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    // Scored on a fixed subsample: the box holds up to ~20k points.
    let stride = (cand.len() / 2000).max(1);
    let mut best: Option<(usize, kitpick_geometry::Plane)> = None;
    for _ in 0..SEEDED_DRAWS {
        let (p1, p2) = (
            cand[rng.gen_range(0..cand.len())].1,
            cand[rng.gen_range(0..cand.len())].1,
        );
        let along = p2 - p1;
        if along.norm() < 0.03 {
            continue;
        }
        let Some(pl) = kitpick_geometry::Plane::from_point_normal(&p1, &up.cross(&along)) else {
            continue;
        };
        let pl = pl.facing_origin();
        if pl.normal.dot(&-fwd) < 35f64.to_radians().cos() {
            continue;
        }
        let n = cand
            .iter()
            .step_by(stride)
            .filter(|(_, p)| pl.signed_distance(p).abs() < thr.at(p.z))
            .count();
        if best.is_none_or(|b| n > b.0) {
            best = Some((n, pl));
        }
    }
    let (_, pl) = best?;
    let inliers = |pl: &kitpick_geometry::Plane| -> Vec<u32> {
        cand.iter()
            .filter(|(_, p)| pl.signed_distance(p).abs() < thr.at(p.z))
            .map(|(c, _)| *c)
            .collect()
    };
    let first = inliers(&pl);
    if first.len() < 100 {
        return None;
    }
    let s = make_surface(grid, 0, first, Vec::new(), true, PlaneKind::Vertical, up)?;
    // Once more with the refined plane.
    let s = make_surface(
        grid,
        0,
        inliers(&s.plane),
        Vec::new(),
        true,
        PlaneKind::Vertical,
        up,
    )?;
    // Split at necks (a strip of the board's edge in the plane joins the
    // front at its foot) and gaps, and keep the part the hint says.
    let pl = s.plane;
    let s = neck_split(grid, &pl, up, thr, &s.cells, &[])
        .into_iter()
        .filter(|p| p.len() >= 40)
        .filter_map(|p| make_surface(grid, 0, p, Vec::new(), true, PlaneKind::Vertical, up))
        .filter_map(|p| split_front_at_gaps(grid, &p, thr, up, true))
        .flatten()
        .max_by(|a, b| {
            let score = |p: &Surface| {
                let (hx, _) = plane_axes(&p.plane.normal, up);
                hint.score(p.width, p.height, &p.centroid, &hx)
            };
            score(a).total_cmp(&score(b))
        })?;
    Some(complete_front(grid, &s, hint, thr, up).unwrap_or(s))
}

#[cfg(test)]
mod tests {
    use super::*;
    use kitpick_geometry::{pose_from_axes, Plane};
    use kitpick_sim::{DepthCamera, Object, ObjectKind, Scene};

    /// Two fronts in the plane y = 0.04 (world), `gap` apart: the target
    /// 0.24 m wide centred at x = 0, a neighbour 0.2 m wide to its right;
    /// a back panel behind. The camera 0.35 m in front, level. Returns the
    /// grid, up and the fronts' plane in the camera frame.
    fn two_fronts(gap: f64) -> (Grid, Vec3, Plane) {
        let mut s = Scene::default();
        let front = |x: f64, w: f64| {
            Object::cuboid(
                Vec3::new(x, 0.04 + 0.14, 0.1),
                0.0,
                Vec3::new(w, 0.28, 0.2),
                ObjectKind::Container,
            )
            .with_albedo(0.6)
        };
        s.add(front(0.0, 0.24));
        s.add(front(0.12 + gap + 0.1, 0.2));
        s.add(
            Object::cuboid(
                Vec3::new(0.0, 0.46, 0.5),
                0.0,
                Vec3::new(2.5, 0.02, 2.0),
                ObjectKind::Structure,
            )
            .with_albedo(0.3),
        );
        s.build_index();
        let t_world_camera = pose_from_axes(
            Vec3::x(),
            -Vec3::z(),
            Vec3::y(),
            Vec3::new(0.0, 0.04 - 0.35, 0.13),
        );
        let cloud = DepthCamera::hand_tof(t_world_camera).render(&s, 1).cloud;
        let grid = Grid::from_cloud(&cloud, 1_500_000).unwrap();
        let up = t_world_camera.rotation.inverse() * Vec3::z();
        let n = t_world_camera.rotation.inverse() * -Vec3::y();
        let p = t_world_camera.inverse() * nalgebra::Point3::new(0.0, 0.04, 0.1);
        let pl = Plane::from_point_normal(&p.coords, &n)
            .unwrap()
            .facing_origin();
        (grid, up, pl)
    }

    /// Every point of the plane's band as one surface: the two fronts merged.
    fn merged(grid: &Grid, up: &Vec3, pl: &Plane, thr: &Threshold) -> Surface {
        let cells: Vec<u32> = grid
            .valid
            .iter()
            .copied()
            .filter(|&c| {
                let p = grid.point(c as usize).unwrap();
                pl.signed_distance(&p).abs() < thr.at(p.z)
            })
            .collect();
        make_surface(grid, 0, cells, Vec::new(), true, PlaneKind::Vertical, up).unwrap()
    }

    fn hint() -> FrontHint {
        FrontHint {
            size: [0.24, 0.2],
            at: None,
        }
    }

    #[test]
    fn two_fronts_merged_across_a_centimetre_are_split_at_the_gap() {
        let thr = crate::RansacConfig::default().threshold;
        let (grid, up, pl) = two_fronts(0.01);
        let s = merged(&grid, &up, &pl, &thr);
        // The neighbour is in view in part.
        assert!(s.width > 0.29, "the merged surface is {:.3} wide", s.width);
        let parts = split_front(&grid, &s, &hint(), &thr, &up).expect("split");
        let widths: Vec<f64> = parts.iter().map(|p| p.width).collect();
        assert_eq!(widths.len(), 2, "{widths:?}");
        // Left to right: the target, then the neighbour's visible part.
        assert!((widths[0] - 0.24).abs() < 0.01, "{widths:?}");
        assert!(parts[1].centroid.x > parts[0].centroid.x + 0.12);
    }

    #[test]
    fn one_front_without_a_gap_is_not_split_and_a_fitting_one_not_completed() {
        let thr = crate::RansacConfig::default().threshold;
        let (grid, up, pl) = two_fronts(0.01);
        let s = merged(&grid, &up, &pl, &thr);
        let parts = split_front(&grid, &s, &hint(), &thr, &up).unwrap();
        let target = parts
            .into_iter()
            .find(|p| (p.width - 0.24).abs() < 0.01)
            .unwrap();
        assert!(split_front(&grid, &target, &hint(), &thr, &up).is_none());
        assert!(complete_front(&grid, &target, &hint(), &thr, &up).is_none());
    }

    #[test]
    fn a_half_front_is_completed_up_to_the_gap_not_across_it() {
        let thr = crate::RansacConfig::default().threshold;
        let (grid, up, pl) = two_fronts(0.01);
        let s = merged(&grid, &up, &pl, &thr);
        // The target's right half only (camera x > 0 up to the gap).
        let (hx, _) = plane_axes(&pl.normal, &up);
        let half: Vec<u32> = s
            .cells
            .iter()
            .copied()
            .filter(|&c| {
                let a = grid.point(c as usize).unwrap().dot(&hx);
                (0.0..0.12).contains(&a)
            })
            .collect();
        let half =
            make_surface(&grid, 0, half, Vec::new(), true, PlaneKind::Vertical, &up).unwrap();
        assert!(half.width < 0.13);
        let full = complete_front(&grid, &half, &hint(), &thr, &up).expect("completed");
        assert!((full.width - 0.24).abs() < 0.01, "{:.3}", full.width);
        // Grown to the left (the target's other half), not over the gap to the right.
        let a_max = full
            .cells
            .iter()
            .map(|&c| grid.point(c as usize).unwrap().dot(&hx))
            .fold(f64::MIN, f64::max);
        assert!(a_max < 0.125, "reaches {a_max:.3}");
    }
}
