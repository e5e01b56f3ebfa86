//! From planes to surfaces: label every pixel with its best plane, split each
//! vertical plane into connected surfaces, and give each surface a role.
//!
//! Why each step is here:
//! - **Labelling every pixel** (not only RANSAC's sub-grid) with the plane it
//!   fits best puts points near plane intersections with the closer plane.
//! - **Core filter** (the study's k-NN filter, on the 4 grid neighbours): a
//!   point is kept only when at least 3 neighbours lie on its plane or in front
//!   of it. This drops points at plane intersections, isolated flying pixels
//!   and one-pixel bridges across gaps, but keeps points beside a strap.
//! - **Connected components**: coplanar neighbours with 5–20 mm gaps fall in
//!   one RANSAC band; the band is split where no surface connects them.
//! - **Occluder filling**: a strap or cable in front of a container is a short
//!   run of closer pixels between two pieces of the same surface; filling such
//!   runs keeps the front in one piece.
//! - **Neck split**: a few flying pixels can still bridge a gap; a column
//!   profile across the surface with a near-empty column marks two surfaces.

use crate::grid::{Grid, DIRS};
use crate::pool::{lock, lock_mut, Pool};
use crate::ransac::{fit_kind, FoundPlane, PlaneKind, Threshold};
use kitpick_geometry::{Plane, Vec3};
use serde::Serialize;
use std::ops::Range;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// What a plane or surface is in the shelf scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// The front face of the container to grasp.
    ContainerFront,
    /// The front of a shelf board (carries the shelf-location marker).
    ShelfFront,
    /// A horizontal plane (shelf board, board above).
    Horizontal,
    /// Anything else (neighbours' sides, back panel, other containers).
    Other,
}

/// A connected planar surface.
#[derive(Debug, Clone)]
pub struct Surface {
    /// Index of the RANSAC plane it came from.
    pub plane_index: usize,
    /// Least-squares plane of its own points, normal towards the camera.
    pub plane: Plane,
    /// Grid cells of its points.
    pub cells: Vec<u32>,
    /// Cells of occluders filled in (a strap in front), not points of the surface.
    pub filled: Vec<u32>,
    /// Whether the plane is vertical (w.r.t. gravity).
    pub vertical: bool,
    /// Role, once assigned.
    pub role: Role,
    /// Centroid, camera frame.
    pub centroid: Vec3,
    /// Extent along the gravity-horizontal in-plane axis, metres.
    pub width: f64,
    /// Extent along the in-plane up axis, metres.
    pub height: f64,
    /// Approximate area, m².
    pub area: f64,
    /// RMS distance of its points to its plane, metres.
    pub rms: f64,
}

/// Gravity-aligned in-plane axes: `h` to the right as seen from the camera, `v` up.
pub fn plane_axes(n: &Vec3, up: &Vec3) -> (Vec3, Vec3) {
    let v = (up - n * n.dot(up)).try_normalize(1e-9).unwrap_or_else(|| {
        // Plane is horizontal: any in-plane axis will do.
        let a = if n.x.abs() < 0.9 {
            Vec3::x()
        } else {
            Vec3::y()
        };
        (a - n * n.dot(&a)).normalize()
    });
    let mut h = v.cross(n);
    if h.x < 0.0 && n.z.abs() > 0.3 {
        // Keep "right" as the camera sees it for a front-facing plane.
        h = -h;
    }
    (h, v)
}

/// Assigns cells to planes by region growing: each plane, largest first,
/// grows from its RANSAC seeds over 4-connected cells within its band.
/// Unlike "nearest plane wins", a plane cannot claim a patch of another
/// surface that merely lies in its band (e.g. where two fronts' planes cross),
/// so surfaces are not speckled with foreign labels. Each plane's cells,
/// in ascending order, go to `done` as soon as the plane has grown: a later
/// plane cannot take them.
pub fn label_cells(
    grid: &Grid,
    planes: &[FoundPlane],
    thr: &Threshold,
    max_fill: f64,
    done: impl FnMut(usize, Vec<u32>),
) {
    label_cells_with(
        grid,
        planes,
        thr,
        max_fill,
        &mut LabelBuffers::default(),
        None,
        &Lists::default(),
        done,
    )
}

/// The per-cell buffers of [`label_cells`].
#[derive(Default)]
struct LabelBuffers {
    labels: Vec<u8>,
    // Per cell: (plane + 1) << 2 | its band state for that plane, 0 = none
    // yet (one load per look-up; planes are at most `MAX_LABELLED`).
    memo: Vec<std::cell::Cell<u16>>,
    order: Vec<usize>,
    stack: Vec<usize>,
}

/// Labellings made ahead, while RANSAC still looks for planes: a plane
/// with more sample inliers than every one before it would be the first of
/// the labelling order if no later one beat it, and the first plane's cells
/// depend on that plane alone (no cell is taken yet). On two threads the
/// other one labels it meanwhile (it had nothing to do); the labelling
/// takes the one made for the plane that does come first, if any, and the
/// result is the same.
///
/// The other planes found meanwhile are labelled on speculation when the
/// thread has time (until RANSAC ends or a new first plane is wanted), as
/// if no cell were taken: a plane's growth sees the cells of the planes
/// before it only as cells it cannot enter, so such a labelling is the
/// plane's own wherever none of its cells has been taken before it in the
/// order, and is grown anew where one has.
///
/// All of this runs in one scope with the labelling in order and the
/// splits ([`find_and_extract`]): the labelling in order waits for the first
/// plane's labelling if it has not ended (RANSAC's thread labels the second
/// meanwhile), and a first plane labelled after RANSAC ended is split at
/// once by the thread that labelled it.
#[derive(Default)]
pub(crate) struct Ahead {
    /// Spare label buffers, one per labelling made ahead at once.
    pool: Mutex<Vec<LabelBuffers>>,
    /// The plane last asked for; a labelling asked for earlier is skipped,
    /// or stopped when it has started.
    latest: AtomicUsize,
    /// Whether RANSAC has ended: labellings on speculation stop.
    over: std::sync::atomic::AtomicBool,
    /// The plane whose labelling as the first of the order has begun, + 1
    /// (0: none).
    started: AtomicUsize,
    /// The plane whose labelling as the first of the order was spawned and
    /// has not ended, + 1 (0: none): the labelling in order waits for it.
    outstanding: AtomicUsize,
    /// The plane that its labelling ahead also split, + 1 (0: none): it
    /// ended after RANSAC, as the first of the order.
    split_ahead: AtomicUsize,
    /// (plane, its buffers, its cells) of each labelling made.
    made: Mutex<Vec<(usize, LabelBuffers, Vec<u32>)>>,
}

impl Ahead {
    /// Forgets the labellings of the last cloud (their buffers and cell
    /// lists kept).
    pub(crate) fn clear(&mut self, lists: &Lists) {
        let (made, pool) = (lock_mut(&mut self.made), lock_mut(&mut self.pool));
        for (_, l, members) in made.drain(..) {
            pool.push(l);
            lists.give(members);
        }
        *self.over.get_mut() = false;
        *self.started.get_mut() = 0;
        *self.outstanding.get_mut() = 0;
        *self.split_ahead.get_mut() = 0;
    }

    /// Marks plane `k` as the one wanted, before [`Ahead::label`] is spawned for it.
    pub(crate) fn want(&self, k: usize) {
        self.latest.store(k, Ordering::Release);
    }

    /// Marks plane `k`'s labelling as the first of the order as spawned:
    /// [`label_cells_with`] waits for it to end.
    fn spawned_first(&self, k: usize) {
        self.outstanding.store(k + 1, Ordering::Release);
    }

    /// Waits until no labelling of plane `f` as the first of the order is
    /// spawned and not ended, running queued jobs meanwhile (the labelling
    /// itself, if no thread has begun it).
    fn wait_for_first(&self, f: usize) {
        while self.outstanding.load(Ordering::Acquire) == f + 1 {
            if rayon::yield_now() != Some(rayon::Yield::Executed) {
                std::hint::spin_loop();
            }
        }
    }

    /// Whether plane `k`'s labelling ahead also split it.
    fn split_ahead(&self, k: usize) -> bool {
        self.split_ahead.load(Ordering::Acquire) == k + 1
    }

    /// RANSAC has ended: labellings on speculation not done yet are not
    /// waited for.
    pub(crate) fn finish(&self) {
        self.over.store(true, Ordering::Release);
    }

    /// Labels plane `k` (`plane`) with no cell taken, for `wanted`, the
    /// plane wanted first when the labelling was asked for: as the first of
    /// the order would be (`k` is `wanted`), unless a later plane is wanted
    /// before it is done; or on speculation, unless RANSAC ends or another
    /// plane is wanted first (its labelling waits for this thread) before
    /// it is done.
    ///
    /// A copy of its cells when RANSAC had ended and `k` is the first of
    /// the order: its split needs nothing else, so the caller splits it
    /// at once (and the labelling in order does not).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn label(
        &self,
        grid: &Grid,
        k: usize,
        plane: &FoundPlane,
        thr: &Threshold,
        max_fill: f64,
        lists: &Lists,
        wanted: usize,
    ) -> Option<Vec<u32>> {
        let stop = || {
            self.latest.load(Ordering::Acquire) != wanted
                || (k != wanted && self.over.load(Ordering::Acquire))
        };
        let mut split = None;
        if !stop() {
            if k == wanted {
                self.started.store(k + 1, Ordering::Release);
            }
            let mut l = lock(&self.pool).pop().unwrap_or_default();
            l.reset(grid.pts.len());
            // Stopped half way when told: this thread is then free for what
            // is wanted more.
            match grow_plane(grid, plane, k, thr, max_fill, &mut l, lists, stop) {
                Some(members) => {
                    // `latest` is final once RANSAC has ended.
                    if k == wanted && self.over.load(Ordering::Acquire) && !stop() {
                        split = Some(lists.copy(&members));
                        self.split_ahead.store(k + 1, Ordering::Release);
                    }
                    lock(&self.made).push((k, l, members));
                }
                None => self.give_back(l),
            }
        }
        if k == wanted {
            // Ended (made, stopped or skipped): the labelling in order may go on.
            let _ =
                self.outstanding
                    .compare_exchange(k + 1, 0, Ordering::AcqRel, Ordering::Relaxed);
        }
        split
    }

    /// For RANSAC's thread when RANSAC has ended (`planes`) and the first
    /// plane of the labelling order is still being labelled on the other
    /// thread: the labelling in order cannot begin before it is done, so
    /// this thread labels the second plane of the order meanwhile, as if no
    /// cell were taken (unless a labelling of it was made already). The
    /// labelling in order takes it where the first plane took none of its
    /// cells, as it takes any made on speculation. It is not stopped when
    /// the first is done: it is the next labelling in order anyway.
    pub(crate) fn label_second(
        &self,
        grid: &Grid,
        planes: &[FoundPlane],
        thr: &Threshold,
        max_fill: f64,
        lists: &Lists,
    ) {
        let first = self.latest.load(Ordering::Acquire);
        let made = |k: usize| lock(&self.made).iter().any(|m| m.0 == k);
        if self.started.load(Ordering::Acquire) != first + 1 || made(first) {
            return;
        }
        // The order's second.
        let Some(k) = (0..planes.len().min(MAX_LABELLED))
            .filter(|&k| k != first)
            .min_by_key(|&k| order_key(planes, k))
        else {
            return;
        };
        let plane = &planes[k];
        if made(k) {
            return;
        }
        let mut l = lock(&self.pool).pop().unwrap_or_default();
        l.reset(grid.pts.len());
        match grow_plane(grid, plane, k, thr, max_fill, &mut l, lists, || false) {
            Some(members) => lock(&self.made).push((k, l, members)),
            None => self.give_back(l),
        }
    }

    /// Every labelling made, by plane (the buffers to be given back).
    fn take_made(&self) -> Vec<(usize, LabelBuffers, Vec<u32>)> {
        let mut made = std::mem::take(&mut *lock(&self.made));
        made.sort_unstable_by_key(|m| m.0);
        made
    }

    fn give_back(&self, l: LabelBuffers) {
        lock(&self.pool).push(l);
    }
}

impl LabelBuffers {
    /// No cell labelled, no band state known.
    fn reset(&mut self, cells: usize) {
        self.labels.clear();
        self.labels.resize(cells, u8::MAX);
        self.memo.clear();
        self.memo.resize(cells, std::cell::Cell::new(0));
    }
}

/// Most planes the labelling takes (labels are bytes, `u8::MAX` for none).
const MAX_LABELLED: usize = 250;

/// Where plane `k` comes in the labelling order: the most sample inliers
/// first, the lower index first among equals.
fn order_key(planes: &[FoundPlane], k: usize) -> (std::cmp::Reverse<usize>, usize) {
    (std::cmp::Reverse(planes[k].sample_inliers), k)
}

/// [`label_cells`] with the buffers of `b`, taking the first plane's
/// labelling from `ahead` when one was made for it.
#[allow(clippy::too_many_arguments)]
fn label_cells_with(
    grid: &Grid,
    planes: &[FoundPlane],
    thr: &Threshold,
    max_fill: f64,
    b: &mut LabelBuffers,
    ahead: Option<&Ahead>,
    lists: &Lists,
    mut done: impl FnMut(usize, Vec<u32>),
) {
    let mut order = std::mem::take(&mut b.order);
    order.clear();
    order.extend(0..planes.len().min(MAX_LABELLED));
    order.sort_unstable_by_key(|&k| order_key(planes, k));
    let mut todo = &order[..];
    if let (Some(a), Some(&f)) = (ahead, order.first()) {
        a.wait_for_first(f);
    }
    let mut made = ahead.map(Ahead::take_made).unwrap_or_default();
    let made_for = |made: &[(usize, LabelBuffers, Vec<u32>)], k: usize| {
        made.binary_search_by_key(&k, |m| m.0).ok()
    };
    let first = order.first().zip(ahead);
    match first.and_then(|(&k, a)| Some((k, a, made_for(&made, k)?))) {
        Some((k, a, i)) => {
            // Its labels and band states become this labelling's.
            let (_, mut l, members) = made.remove(i);
            std::mem::swap(b, &mut l);
            a.give_back(l);
            done(k, members);
            todo = &order[1..];
        }
        None => b.reset(grid.pts.len()),
    }
    for &k in todo {
        if let (Some(i), Some(a)) = (made_for(&made, k), ahead) {
            let (_, l, members) = made.remove(i);
            a.give_back(l);
            if members.iter().all(|&c| b.labels[c as usize] == u8::MAX) {
                // None of its cells taken before it: its own (see [`Ahead`]).
                for &c in &members {
                    b.labels[c as usize] = k as u8;
                }
                done(k, members);
                continue;
            }
            lists.give(members);
        }
        let members = grow_plane(grid, &planes[k], k, thr, max_fill, b, lists, || false);
        // Never stopped (`stop` is always false).
        done(k, members.unwrap_or_default());
    }
    if let Some(a) = ahead {
        // Made twice (a first plane stopped too late), or for planes the
        // order does not hold (beyond its `MAX_LABELLED`).
        for (_, l, members) in made {
            a.give_back(l);
            lists.give(members);
        }
    }
    b.order = order;
}

/// The band state of each cell for one plane, computed once per cell: 1 in
/// the band, 2 in front of it, 0 behind it, 3 no point.
struct Bands<'a> {
    grid: &'a Grid,
    plane: Plane,
    thr: &'a Threshold,
    // `LabelBuffers::memo`; `tag` is this plane's (plane + 1) << 2.
    memo: &'a [std::cell::Cell<u16>],
    tag: u16,
}

impl Bands<'_> {
    /// The state of cell `i`. Asked up to five times per cell: the look-up
    /// is inlined into each asker, the first computation is not.
    #[inline(always)]
    fn get(&self, i: usize) -> i8 {
        let m = self.memo[i].get();
        if m & !3 == self.tag {
            (m & 3) as i8
        } else {
            self.compute(i)
        }
    }

    #[inline(never)]
    fn compute(&self, i: usize) -> i8 {
        let b = band_state(self.grid, &self.plane, self.thr, i);
        self.memo[i].set(self.tag | b as u16);
        b
    }
}

/// Where cell `i` lies for plane `pl`: 1 in its band (`thr`), 2 in front of
/// it, 0 behind it, 3 no point.
#[inline]
fn band_state(grid: &Grid, pl: &Plane, thr: &Threshold, i: usize) -> i8 {
    match grid.point(i) {
        Some(p) => {
            let sd = pl.signed_distance(&p);
            if sd.abs() < thr.at(p.z) {
                1
            } else if sd > 0.0 {
                2
            } else {
                0
            }
        }
        None => 3,
    }
}

/// Grows plane `k` (`plane`) from its seeds over the cells no plane has
/// taken yet, labelling them `k`; its cells in ascending order. None when
/// `stop()` says so (asked every 64 cells), with the labels half made.
#[allow(clippy::too_many_arguments)]
fn grow_plane(
    grid: &Grid,
    plane: &FoundPlane,
    k: usize,
    thr: &Threshold,
    max_fill: f64,
    b: &mut LabelBuffers,
    lists: &Lists,
    stop: impl Fn() -> bool,
) -> Option<Vec<u32>> {
    let (labels, memo, stack) = (&mut b.labels, &b.memo, &mut b.stack);
    let pl = plane.plane;
    let max_gap = {
        let z = plane
            .seeds
            .first()
            .and_then(|&c| grid.point(c as usize))
            .map_or(0.5, |p| p.z);
        dropout_run(grid, z)
    };
    // A cell joins when it is in the band and at least 3 of its 4
    // neighbours are in the band or in front of it (outside the image
    // counts as support). A one-pixel bridge of flying pixels across a gap
    // has only 2 such neighbours, so growth does not leak into the
    // coplanar neighbour; a strap in front does not stop it.
    let bands = Bands {
        grid,
        plane: pl,
        thr,
        memo,
        tag: (k as u16 + 1) << 2,
    };
    let band = |i: usize| bands.get(i);
    // With `bi` = band(i).
    let within = |i: usize, bi: i8| bi == 1 && supported(grid, i, max_gap, band);
    // The range of cells the plane takes, for listing them afterwards.
    let (mut lo, mut hi, mut taken) = (usize::MAX, 0usize, 0usize);
    for &s in &plane.seeds {
        let s = s as usize;
        if labels[s] == u8::MAX && within(s, band(s)) {
            labels[s] = k as u8;
            (lo, hi, taken) = (lo.min(s), hi.max(s), taken + 1);
            stack.push(s);
        }
    }
    let mut popped = 0u32;
    while let Some(i) = stack.pop() {
        popped = popped.wrapping_add(1);
        if popped.is_multiple_of(64) && stop() {
            stack.clear();
            return None;
        }
        for (nb, (du, dv)) in grid.neighbours(i).into_iter().zip(DIRS) {
            let Some(mut j) = nb else {
                continue;
            };
            // The band state of `j`, kept as `j` moves on.
            let mut bj = band(j);
            // Jump over a short run of occluders (a strap or cable in
            // front): the surface goes on behind it.
            if bj == 2 {
                let z = grid.pts[i][2] as f64;
                let max_run = (max_fill * grid.k.fx / z.max(0.05)).ceil() as usize;
                let mut steps = 1;
                while steps <= max_run && bj == 2 {
                    match grid.step(j, du, dv) {
                        Some(n) => (j, bj) = (n, band(n)),
                        None => break,
                    }
                    steps += 1;
                }
            }
            // Jump over a few missing pixels (dropout), not over a gap.
            if bj == 3 {
                match past_dropout(grid, j, du, dv, max_gap, band) {
                    Some(n) => (j, bj) = (n, band(n)),
                    None => continue,
                }
            }
            if labels[j] == u8::MAX && within(j, bj) {
                labels[j] = k as u8;
                (lo, hi, taken) = (lo.min(j), hi.max(j), taken + 1);
                stack.push(j);
            }
        }
    }
    // In ascending order: the range the plane grew over, scanned
    // (sorting the cells took longer), into a list of at least its size.
    let mut members = lists.take(taken);
    if lo <= hi {
        members.extend((lo as u32..=hi as u32).filter(|&i| labels[i as usize] == k as u8));
    }
    Some(members)
}

/// Whether at least 3 of cell `i`'s 4 neighbours support it, by their band
/// states (`band`): in the band or in front of it, outside the image, or
/// missing with a cell in front of or in the band within `max_gap` beyond
/// (a missing neighbour supports a cell when the surface, or an occluder,
/// goes on just beyond it: dark or glossy fronts drop pixels at random, a
/// gap between two fronts drops a whole run). Decided as soon as 3
/// neighbours support it or 2 do not.
#[inline]
fn supported(grid: &Grid, i: usize, max_gap: usize, band: impl Fn(usize) -> i8 + Copy) -> bool {
    let (mut yes, mut no) = (0, 0);
    for (nb, (du, dv)) in grid.neighbours(i).into_iter().zip(DIRS) {
        let s = match nb {
            None => true,
            Some(j) => match band(j) {
                1 | 2 => true,
                3 => past_dropout(grid, j, du, dv, max_gap, band).is_some_and(|q| band(q) != 0),
                _ => false,
            },
        };
        if s {
            yes += 1;
            if yes == 3 {
                return true;
            }
        } else {
            no += 1;
            if no == 2 {
                return false;
            }
        }
    }
    false
}

/// Longest run of missing pixels treated as dropout (not a gap), for a
/// surface `z` metres away: the run must span well under the 1 cm gap
/// between two coplanar fronts, and never more than 4 pixels.
pub(crate) fn dropout_run(grid: &Grid, z: f64) -> usize {
    ((0.006 * grid.k.fx / z.max(0.05)).floor() as usize).clamp(1, 4)
}

/// From a missing cell `j`, the first cell with a point further along
/// (du, dv), if it comes within `max_gap` missing cells; `state(q) == 3`
/// marks a missing cell.
pub(crate) fn past_dropout(
    grid: &Grid,
    j: usize,
    du: i32,
    dv: i32,
    max_gap: usize,
    state: impl Fn(usize) -> i8,
) -> Option<usize> {
    let mut q = j;
    for _ in 0..max_gap {
        if state(q) != 3 {
            return Some(q);
        }
        q = grid.step(q, du, dv)?;
    }
    (state(q) != 3).then_some(q)
}

/// Settings for surface extraction.
#[derive(Debug, Clone)]
pub struct SurfaceConfig {
    /// Angle from gravity within which a normal counts as horizontal/vertical, radians.
    pub axis_tolerance: f64,
    /// Widest strap or cable that is filled in, metres.
    pub max_fill: f64,
    /// Fewest points of a surface.
    pub min_points: usize,
}

impl Default for SurfaceConfig {
    fn default() -> Self {
        Self {
            axis_tolerance: 25f64.to_radians(),
            max_fill: 0.045,
            min_points: 40,
        }
    }
}

const NONE: u32 = u32::MAX;

/// Which surface each grid cell belongs to (index into `surfaces`;
/// `u32::MAX` for none).
pub fn cell_owners(cells: usize, surfaces: &[Surface]) -> Vec<u32> {
    let mut owner = Vec::new();
    cell_owners_into(&mut owner, cells, surfaces);
    owner
}

/// [`cell_owners`] into `owner`'s buffer.
pub(crate) fn cell_owners_into(owner: &mut Vec<u32>, cells: usize, surfaces: &[Surface]) {
    owner.clear();
    owner.resize(cells, NONE);
    for (k, s) in surfaces.iter().enumerate() {
        for &c in &s.cells {
            owner[c as usize] = k as u32;
        }
    }
}

/// The buffers of surface extraction, merging and growing, kept between
/// calls by a [`crate::Locator`].
#[derive(Default)]
pub(crate) struct Buffers {
    labels: LabelBuffers,
    // Split scratch, one per split running at once (all clear when here).
    scratch: std::sync::Mutex<Vec<Scratch>>,
    /// Labellings made while RANSAC runs.
    pub(crate) ahead: Ahead,
    owner: Vec<u32>,
    /// Whether `owner` is the map of the surfaces [`merge_coplanar_with`]
    /// just returned (it merged none): [`grow_fronts_with`] then takes it
    /// as it is.
    owner_holds: bool,
    seen: Vec<u32>,
    stack: Vec<usize>,
    cells: Vec<u32>,
    /// The lists the surfaces are made of, kept between calls.
    pub(crate) kept: Kept,
    // Each plane's surfaces, as its split ends.
    slots: Slots,
    merge: MergeBuffers,
    grow: GrowBuffers,
}

/// The working lists of [`merge_coplanar_with`].
#[derive(Default)]
struct MergeBuffers {
    /// Per pair of touching surfaces, the cells where they touch.
    touch: std::collections::HashMap<(u32, u32), usize>,
    pairs: Vec<((u32, u32), usize)>,
    parent: Vec<usize>,
    /// (group's root, member), sorted: each group's members in order.
    groups: Vec<(usize, usize)>,
    slots: Vec<Option<Surface>>,
}

/// The working lists of [`grow_fronts_with`].
#[derive(Default)]
struct GrowBuffers {
    order: Vec<usize>,
    absorbed_into: Vec<u32>,
    finished: Vec<Mutex<Option<Vec<Surface>>>>,
    pending: Vec<(usize, Vec<u32>, bool)>,
    verdict: std::collections::HashMap<u32, bool>,
    absorbed: Vec<usize>,
}

/// Labels the cells ([`label_cells`]) and splits each plane into surfaces
/// (`plane_surfaces`); the surfaces in plane order.
///
/// A plane's split needs only its own cells, so on more than one rayon
/// thread each plane is split while the next ones grow, each split with
/// scratch buffers of its own; the result is the same as in sequence.
pub fn extract_surfaces(
    grid: &Grid,
    planes: &[FoundPlane],
    thr: &Threshold,
    up: &Vec3,
    cfg: &SurfaceConfig,
) -> Vec<Surface> {
    extract_surfaces_with(grid, planes, thr, up, cfg, &mut Buffers::default())
}

/// [`extract_surfaces`] with the buffers of `b`, and the first plane's
/// labelling when `b`'s [`Ahead`] made it.
pub(crate) fn extract_surfaces_with(
    grid: &Grid,
    planes: &[FoundPlane],
    thr: &Threshold,
    up: &Vec3,
    cfg: &SurfaceConfig,
    b: &mut Buffers,
) -> Vec<Surface> {
    let (labels, ahead, split) = b.for_splits(grid, thr, up, cfg);
    if rayon::current_num_threads() == 1 {
        // Each plane split as soon as it is labelled, as on more threads.
        let lists = &split.kept.cells;
        #[rustfmt::skip]
        label_cells_with(
            grid, planes, thr, cfg.max_fill, labels, Some(ahead), lists,
            |k, members| split.split(k, &planes[k], members),
        );
    } else {
        rayon::scope_fifo(|scope| label_and_split(scope, split, planes, labels, ahead));
    }
    b.slots.concat(&b.kept)
}

/// On more than one thread: RANSAC (`find`, which reports each plane as it
/// finds it), the labelling ([`Ahead`], then in order) and the splits, in
/// one scope, so that no stage waits for the end of all jobs of the one
/// before: a thread that is free takes whatever is ready. `found_all` is
/// called when RANSAC has ended. The planes and their surfaces, as
/// [`extract_surfaces_with`] gives them.
pub(crate) fn find_and_extract(
    grid: &Grid,
    thr: &Threshold,
    up: &Vec3,
    cfg: &SurfaceConfig,
    b: &mut Buffers,
    find: impl FnOnce(&mut dyn FnMut(usize, &FoundPlane)) -> Vec<FoundPlane> + Send,
    found_all: impl FnOnce() + Send,
) -> (Vec<FoundPlane>, Vec<Surface>) {
    b.ahead.clear(&b.kept.cells);
    let (labels, ahead, split) = b.for_splits(grid, thr, up, cfg);
    let (lists, max_fill) = (&split.kept.cells, cfg.max_fill);
    // Outside the scope: the splits spawned in it borrow the planes.
    let found = std::sync::OnceLock::new();
    rayon::scope_fifo(|s| {
        // Its own copy (RANSAC's list grows meanwhile), seeds in a kept list.
        let copy = |plane: &FoundPlane| FoundPlane {
            seeds: lists.copy(&plane.seeds),
            ..*plane
        };
        let spawn = |k: usize, plane: FoundPlane, first: usize| {
            if k == first {
                ahead.spawned_first(k);
            }
            s.spawn_fifo(move |_| {
                if let Some(members) = ahead.label(grid, k, &plane, thr, max_fill, lists, first) {
                    split.split(k, &plane, members);
                }
                lists.give(plane.seeds);
            })
        };
        // A plane with more sample inliers than all before it is labelled
        // on the other thread while RANSAC looks for the rest: it would come
        // first in the labelling order unless a later one beats it. The
        // others are labelled on speculation while that thread has time.
        let mut most = 0;
        // The plane wanted first, and a copy of it.
        let mut wanted: Option<(usize, FoundPlane)> = None;
        let planes = found.get_or_init(|| {
            find(&mut |k, plane| {
                if k == 0 || plane.sample_inliers > most {
                    most = plane.sample_inliers;
                    ahead.want(k);
                    spawn(k, copy(plane), k);
                    // The one it supersedes stops (the largest before it:
                    // most likely next in the order); labelled again, on
                    // speculation.
                    if let Some((p, was)) = wanted.replace((k, copy(plane))) {
                        spawn(p, was, k);
                    }
                } else if let Some(&(first, _)) = wanted.as_ref() {
                    spawn(k, copy(plane), first);
                }
            })
        });
        ahead.finish();
        found_all();
        ahead.label_second(grid, planes, thr, max_fill, lists);
        if let Some((_, was)) = wanted.take() {
            lists.give(was.seeds);
        }
        label_and_split(s, split, planes, labels, ahead);
    });
    let planes = found.into_inner().unwrap_or_default();
    (planes, b.slots.concat(&b.kept))
}

/// What a plane's split needs besides the plane and its cells, shared by
/// the splits running at once.
#[derive(Clone, Copy)]
struct Splitter<'a> {
    grid: &'a Grid,
    thr: &'a Threshold,
    up: &'a Vec3,
    cfg: &'a SurfaceConfig,
    scratch: &'a Mutex<Vec<Scratch>>,
    kept: &'a Kept,
    slots: &'a Slots,
}

impl Buffers {
    /// The labelling's buffers, the labellings made ahead, and what the
    /// splits of `grid`'s planes share.
    fn for_splits<'a>(
        &'a mut self,
        grid: &'a Grid,
        thr: &'a Threshold,
        up: &'a Vec3,
        cfg: &'a SurfaceConfig,
    ) -> (&'a mut LabelBuffers, &'a Ahead, Splitter<'a>) {
        let split = Splitter {
            grid,
            thr,
            up,
            cfg,
            scratch: &self.scratch,
            kept: &self.kept,
            slots: &self.slots,
        };
        (&mut self.labels, &self.ahead, split)
    }
}

impl Splitter<'_> {
    /// Splits plane `k` (`plane`, its cells `members`) into its slot.
    fn split(&self, k: usize, plane: &FoundPlane, members: Vec<u32>) {
        let mut scratch = Pooled::take(self.scratch);
        scratch.get().fit(self.grid.width * self.grid.height);
        let mut out = self.kept.surfaces.take(0);
        #[rustfmt::skip]
        plane_surfaces(
            self.grid, k, plane, members, self.thr, self.up, self.cfg, scratch.get(), self.kept,
            &mut out,
        );
        self.slots.put(k, out);
    }
}

/// Labels the cells in order ([`label_cells_with`]), each plane split in
/// `scope` as soon as it is labelled (unless its labelling ahead split it).
/// First in, first out: a thread that is free takes the oldest split
/// waiting, which is the largest plane's (labelled first); last in, first
/// out left the largest for last and the other thread idle meanwhile.
fn label_and_split<'s>(
    scope: &rayon::ScopeFifo<'s>,
    split: Splitter<'s>,
    planes: &'s [FoundPlane],
    labels: &mut LabelBuffers,
    ahead: &'s Ahead,
) {
    let lists = &split.kept.cells;
    #[rustfmt::skip]
    label_cells_with(
        split.grid, planes, split.thr, split.cfg.max_fill, labels, Some(ahead), lists,
        |k, members| {
            if ahead.split_ahead(k) {
                lists.give(members);
            } else {
                scope.spawn_fifo(move |_| split.split(k, &planes[k], members));
            }
        },
    );
}

/// The surfaces of tasks that end in any order, by task (the list kept
/// between calls).
#[derive(Default)]
struct Slots(Mutex<Vec<(usize, Vec<Surface>)>>);

impl Slots {
    /// Task `i`'s surfaces.
    fn put(&self, i: usize, r: Vec<Surface>) {
        lock(&self.0).push((i, r));
    }

    /// Every task's surfaces, in the tasks' order (the tasks' lists kept),
    /// leaving none.
    fn concat(&mut self, kept: &Kept) -> Vec<Surface> {
        let done = lock_mut(&mut self.0);
        done.sort_unstable_by_key(|d| d.0);
        let total = done.iter().map(|d| d.1.len()).sum();
        let mut all = kept.surfaces.take(total);
        for (_, mut v) in done.drain(..) {
            all.append(&mut v);
            kept.surfaces.give(v);
        }
        all
    }
}

/// A scratch taken from a pool (or new), put back when dropped.
struct Pooled<'a> {
    pool: &'a std::sync::Mutex<Vec<Scratch>>,
    scratch: Scratch,
}

impl<'a> Pooled<'a> {
    fn take(pool: &'a std::sync::Mutex<Vec<Scratch>>) -> Self {
        let scratch = lock(pool).pop().unwrap_or_default();
        Self { pool, scratch }
    }

    fn get(&mut self) -> &mut Scratch {
        &mut self.scratch
    }
}

impl Drop for Pooled<'_> {
    fn drop(&mut self) {
        // An empty scratch in its place allocates nothing.
        lock(self.pool).push(std::mem::take(&mut self.scratch));
    }
}

/// The cell lists of a call ([`Pool`]).
pub(crate) type Lists = Pool<u32>;

impl Lists {
    /// Keeps a surface's two lists.
    pub(crate) fn give_surface(&self, s: Surface) {
        self.give(s.cells);
        self.give(s.filled);
    }

    /// A surface of `cells` and `filled` ([`make_surface`]), or None with the
    /// two lists kept.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn surface(
        &self,
        grid: &Grid,
        plane_index: usize,
        cells: Vec<u32>,
        filled: Vec<u32>,
        vertical: bool,
        kind: PlaneKind,
        up: &Vec3,
    ) -> Option<Surface> {
        let (mut cells, mut filled) = (cells, filled);
        let s = make_surface_from(
            grid,
            plane_index,
            &mut cells,
            &mut filled,
            vertical,
            kind,
            up,
        );
        if s.is_none() {
            self.give(cells);
            self.give(filled);
        }
        s
    }

    /// Adds to `out` a vertical surface of plane `k` (`kind`) for each of a
    /// split's `parts` with at least `min_len` cells, each with a copy of
    /// `filled` (the occluders filled in the whole that was split); the
    /// other parts' lists are kept.
    #[allow(clippy::too_many_arguments)]
    fn surfaces_of(
        &self,
        grid: &Grid,
        parts: &mut Vec<Vec<u32>>,
        (k, kind): (usize, PlaneKind),
        filled: &[u32],
        min_len: usize,
        up: &Vec3,
        out: &mut Vec<Surface>,
    ) {
        for part in parts.drain(..) {
            if part.len() < min_len {
                self.give(part);
            } else if let Some(s) = self.surface(grid, k, part, self.copy(filled), true, kind, up) {
                out.push(s);
            }
        }
    }
}

/// The cell lists and the surface lists of a call.
#[derive(Default)]
pub(crate) struct Kept {
    /// Cell lists.
    pub(crate) cells: Lists,
    /// Lists of surfaces.
    pub(crate) surfaces: Pool<Surface>,
}

impl Kept {
    /// Ends a call ([`Pool::trim`]).
    pub(crate) fn trim(&mut self) {
        self.cells.trim();
        self.surfaces.trim();
    }

    /// Keeps the surfaces' lists and the list that held them.
    pub(crate) fn give_surfaces(&self, mut surfaces: Vec<Surface>) {
        for s in surfaces.drain(..) {
            self.cells.give_surface(s);
        }
        self.surfaces.give(surfaces);
    }
}

/// Per-cell scratch state of [`plane_surfaces`], all clear between planes.
#[derive(Default)]
struct Scratch {
    /// 0 = nothing, 1 = on plane, 2 = occluder (in front, close), 3 = hole.
    state: Vec<u8>,
    mask: Vec<bool>,
    comp: Vec<u32>,
    keep: Vec<bool>,
    split: SplitBuffers,
    // Connected components: their own and filled cells, as ranges of two lists.
    stack: Vec<usize>,
    comp_cells: Vec<u32>,
    comp_fill: Vec<u32>,
    comps: Vec<(Range<usize>, Range<usize>)>,
    // Filled cells (holes, then occluder runs) and the opening's core.
    filled: Vec<u32>,
    eroded: Vec<u32>,
    // A sample of the plane's depths, for their median.
    zs: Vec<f32>,
    // A component's parts after the splits.
    parts: Vec<Vec<u32>>,
}

impl Scratch {
    /// Sizes the buffers for `n_cells` (they are clear, so clear they stay).
    fn fit(&mut self, n_cells: usize) {
        self.state.resize(n_cells, 0);
        self.mask.resize(n_cells, false);
        self.comp.resize(n_cells, NONE);
        self.keep.resize(n_cells, false);
    }
}

/// The surfaces of plane `k` (cells `members`), leaving `scratch` clear.
#[allow(clippy::too_many_arguments)]
fn plane_surfaces(
    grid: &Grid,
    k: usize,
    fp: &FoundPlane,
    members: Vec<u32>,
    thr: &Threshold,
    up: &Vec3,
    cfg: &SurfaceConfig,
    scratch: &mut Scratch,
    kept: &Kept,
    out: &mut Vec<Surface>,
) {
    let lists = &kept.cells;
    let (w, h) = (grid.width, grid.height);
    let Scratch {
        state,
        mask,
        comp,
        keep,
        split,
        stack,
        comp_cells,
        comp_fill,
        comps,
        filled,
        eroded,
        zs,
        parts,
    } = scratch;
    let pl = fp.plane;
    let cos_up = pl.normal.dot(up).abs();
    let horizontal = fp.kind == PlaneKind::Horizontal || cos_up > cfg.axis_tolerance.cos();
    let vertical = fp.kind == PlaneKind::Vertical || cos_up < cfg.axis_tolerance.sin();
    if members.len() < cfg.min_points {
        lists.give(members);
        return;
    }
    if !vertical {
        // Horizontal and oblique planes are not split: their role does not depend on it.
        if let Some(mut s) = lists.surface(grid, k, members, Vec::new(), false, fp.kind, up) {
            s.role = if horizontal {
                Role::Horizontal
            } else {
                Role::Other
            };
            out.push(s);
        }
        return;
    }
    // Work inside the members' bounding box, widened by the longest fill
    // run: everything this plane can touch lies there.
    let z_med = {
        zs.clear();
        zs.extend(
            members
                .iter()
                .step_by((members.len() / 200).max(1))
                .map(|&i| grid.pts[i as usize][2]),
        );
        let mid = zs.len() / 2;
        *zs.select_nth_unstable_by(mid, f32::total_cmp).1 as f64
    };
    let max_run = ((cfg.max_fill * grid.k.fx / z_med).ceil() as usize).max(1);
    let (mut u0, mut u1, mut v0, mut v1) = (usize::MAX, 0usize, usize::MAX, 0usize);
    for &i in &members {
        let (u, v) = (i as usize % w, i as usize / w);
        u0 = u0.min(u);
        u1 = u1.max(u);
        v0 = v0.min(v);
        v1 = v1.max(v);
    }
    let (u0, u1) = (
        u0.saturating_sub(max_run + 2),
        (u1 + max_run + 2).min(w - 1),
    );
    let (v0, v1) = (
        v0.saturating_sub(max_run + 2),
        (v1 + max_run + 2).min(h - 1),
    );
    // The box's rows as index ranges (plain loops over them, not one
    // flattened iterator, in the passes below).
    let rows = || (v0..=v1).map(move |v| v * w + u0..v * w + u1 + 1);
    // Per-cell state relative to this plane: its own cells, then the rest.
    for &i in &members {
        state[i as usize] = 1;
    }
    for r in rows() {
        for i in r {
            if !grid.pts[i][2].is_finite() || state[i] == 1 {
                continue;
            }
            let p = grid.point(i).unwrap();
            let s = pl.signed_distance(&p);
            state[i] = if s > thr.at(p.z) && s < 0.3 { 2 } else { 0 };
        }
    }
    // Holes: missing cells with this surface within a few pixels on both
    // sides (along the row or the column) are dropout on it (dark or
    // glossy fronts lose many pixels), not a gap: they join the surface
    // as filled cells, so it stays in one piece. A gap between two fronts
    // is a longer run, or shows what is behind.
    let max_gap = dropout_run(grid, z_med);
    let is_missing = |q: usize| {
        if grid.pts[q][2].is_finite() {
            0
        } else {
            3
        }
    };
    // The holes found here are the first filled cells.
    let holes = &mut *filled;
    holes.clear();
    for i in rows().flatten() {
        if grid.pts[i][2].is_finite() {
            continue;
        }
        // The run through this cell, end to end, is at most `max_gap` long.
        let run = |du: i32, dv: i32| -> bool {
            let mut n = 1;
            let mut ends = [false; 2];
            for (e, s) in [1, -1].into_iter().enumerate() {
                let mut q = i;
                loop {
                    match grid.step(q, s * du, s * dv) {
                        Some(r) if is_missing(r) == 3 => {
                            n += 1;
                            q = r;
                            if n > max_gap {
                                return false;
                            }
                        }
                        Some(r) => {
                            ends[e] = state[r] == 1;
                            break;
                        }
                        None => break,
                    }
                }
            }
            ends[0] && ends[1]
        };
        if run(1, 0) || run(0, 1) {
            holes.push(i as u32);
        }
    }
    for &i in holes.iter() {
        state[i as usize] = 3;
    }
    // Core filter.
    let support = |j: Option<usize>, state: &[u8]| j.is_none_or(|j| state[j] != 0);
    for &i in &members {
        let i = i as usize;
        let c = grid
            .neighbours(i)
            .into_iter()
            .filter(|&j| support(j, state))
            .count();
        mask[i] = c >= 3;
    }
    // Occluder filling: short runs of occluders between core cells, along rows and columns.
    for &i in filled.iter() {
        mask[i as usize] = true;
    }
    let fill_runs =
        |len: usize, stride: usize, start: usize, mask: &mut [bool], filled: &mut Vec<u32>| {
            let mut last_core: Option<usize> = None;
            let mut run_ok = true;
            for t in 0..len {
                let i = start + t * stride;
                if mask[i] && state[i] == 1 {
                    if let Some(lc) = last_core {
                        if run_ok && t - lc > 1 && t - lc - 1 <= max_run {
                            for q in lc + 1..t {
                                let j = start + q * stride;
                                if !mask[j] {
                                    mask[j] = true;
                                    filled.push(j as u32);
                                }
                            }
                        }
                    }
                    last_core = Some(t);
                    run_ok = true;
                } else if state[i] != 2 && state[i] != 3 {
                    run_ok = false;
                }
            }
        };
    for v in v0..=v1 {
        fill_runs(u1 - u0 + 1, 1, v * w + u0, mask, filled);
    }
    for u in u0..=u1 {
        fill_runs(v1 - v0 + 1, w, v0 * w + u, mask, filled);
    }
    // Morphological opening (3×3 cross): removes strips one or two
    // pixels thick, e.g. where the band crosses the shelf board right in
    // front of the container, while a rectangle keeps its straight edges.
    let in_mask = |j: Option<usize>, m: &[bool]| j.is_none_or(|j| m[j]);
    eroded.clear();
    eroded.extend(members.iter().chain(filled.iter()).copied().filter(|&i| {
        let i = i as usize;
        mask[i] && grid.neighbours(i).into_iter().all(|j| in_mask(j, mask))
    }));
    for &i in eroded.iter() {
        let i = i as usize;
        keep[i] = true;
        for j in grid.neighbours(i).into_iter().flatten() {
            if mask[j] {
                keep[j] = true;
            }
        }
    }
    for &i in members.iter().chain(filled.iter()) {
        mask[i as usize] = keep[i as usize];
    }
    // Connected components (4-connected) over core + filled cells.
    stack.clear();
    comps.clear();
    comp_cells.clear();
    comp_fill.clear();
    for &seed in &members {
        let seed = seed as usize;
        if !mask[seed] || comp[seed] != NONE || state[seed] != 1 {
            continue;
        }
        let id = comps.len() as u32;
        let (c0, f0) = (comp_cells.len(), comp_fill.len());
        comp[seed] = id;
        stack.push(seed);
        while let Some(i) = stack.pop() {
            if state[i] == 1 {
                comp_cells.push(i as u32);
            } else {
                comp_fill.push(i as u32);
            }
            for j in grid.neighbours(i).into_iter().flatten() {
                if mask[j] && comp[j] == NONE {
                    comp[j] = id;
                    stack.push(j);
                }
            }
        }
        comps.push((c0..comp_cells.len(), f0..comp_fill.len()));
    }
    for (cells, fill) in comps.iter() {
        let (cells, fill) = (&comp_cells[cells.clone()], &comp_fill[fill.clone()]);
        if cells.len() < cfg.min_points {
            continue;
        }
        neck_split_with(grid, &pl, up, thr, cells, fill, split, lists, parts);
        lists.surfaces_of(grid, parts, (k, fp.kind), fill, cfg.min_points, up, out);
    }
    lists.give(members);
    // Reset the scratch buffers touched by this plane.
    for r in rows() {
        mask[r.clone()].fill(false);
        keep[r.clone()].fill(false);
        comp[r.clone()].fill(NONE);
        state[r].fill(0);
    }
}

/// A surface point with its in-plane coordinates (a right, b up; from its
/// ray's intersection with the plane, which removes the range noise) and its
/// signed distance to the plane. Computed once per component: the splits
/// below look at them many times.
#[derive(Clone, Copy, Default)]
struct Pt {
    c: u32,
    ab: [f64; 2],
    res: f64,
    /// The point's top-view coordinates (along the plane's horizontal
    /// axis, along its normal), for the kink splits along either axis.
    uw: [f64; 2],
}

/// Splits a component first across its columns (slices along the
/// gravity-horizontal axis: gaps between containers), then across its rows
/// (two shelf fronts joined by something standing between them).
pub(crate) fn neck_split(
    grid: &Grid,
    pl: &Plane,
    up: &Vec3,
    thr: &Threshold,
    cells: &[u32],
    filled: &[u32],
) -> Vec<Vec<u32>> {
    let mut parts = Vec::new();
    neck_split_with(
        grid,
        pl,
        up,
        thr,
        cells,
        filled,
        &mut SplitBuffers::default(),
        &Lists::default(),
        &mut parts,
    );
    parts
}

/// The buffers of the splits. Every split reorders its cells within their
/// range of one list (stably, so each part keeps the order it had) and
/// gives its parts as ranges of it.
#[derive(Default)]
pub(crate) struct SplitBuffers {
    pts: Vec<Pt>,
    filled_ab: Vec<[f64; 2]>,
    // Ranges found at each of the four split levels.
    levels: [Vec<Range<usize>>; 4],
    // A split's own per-cell and per-slice working arrays.
    moments: Vec<[f64; 6]>,
    count: Vec<usize>,
    res_sum: Vec<f64>,
    pre: Vec<usize>,
    suf: Vec<usize>,
    neck: Vec<bool>,
    cuts: Vec<f64>,
    part: Vec<u32>,
    moved: Vec<Pt>,
    // Where each part starts, per depth of the splits (a split looks at
    // its parts' starts while the parts are split further), and the next
    // free place of each part while they are moved.
    starts: Vec<Vec<usize>>,
    next: Vec<usize>,
}

/// Reorders `cells` stably by `part[i]` (below `parts`) and puts in
/// `start` where each part starts (and, last, where the last one ends).
fn stable_split(
    cells: &mut [Pt],
    part: &[u32],
    parts: usize,
    moved: &mut Vec<Pt>,
    next: &mut Vec<usize>,
    start: &mut Vec<usize>,
) {
    start.clear();
    start.resize(parts + 1, 0);
    for &k in part {
        start[k as usize + 1] += 1;
    }
    for k in 0..parts {
        start[k + 1] += start[k];
    }
    next.clear();
    next.extend_from_slice(start);
    // Every place of `moved[..n]` is written below (a permutation), so it
    // is only sized, not cleared (a pass over points of 48 bytes each).
    let n = cells.len();
    if moved.len() < n {
        moved.resize(n, Pt::default());
    }
    for (q, &k) in cells.iter().zip(part) {
        moved[next[k as usize]] = *q;
        next[k as usize] += 1;
    }
    cells.copy_from_slice(&moved[..n]);
}

/// [`neck_split`] with the buffers of `b`, the parts (lists from `lists`)
/// added to `out`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn neck_split_with(
    grid: &Grid,
    pl: &Plane,
    up: &Vec3,
    thr: &Threshold,
    cells: &[u32],
    filled: &[u32],
    b: &mut SplitBuffers,
    lists: &Lists,
    out: &mut Vec<Vec<u32>>,
) {
    let (hx, vx) = plane_axes(&pl.normal, up);
    let ab = |i: u32| -> Option<[f64; 2]> {
        let r = grid.ray(i as usize);
        pl.intersect_ray_from_origin(&r)
            .map(|q| [q.dot(&hx), q.dot(&vx)])
    };
    let mut pts = std::mem::take(&mut b.pts);
    pts.clear();
    pts.extend(cells.iter().filter_map(|&c| {
        let p = grid.point(c as usize)?;
        Some(Pt {
            c,
            ab: ab(c)?,
            res: pl.signed_distance(&p),
            uw: [p.dot(&hx), p.dot(&pl.normal)],
        })
    }));
    let mut filled_ab = std::mem::take(&mut b.filled_ab);
    filled_ab.clear();
    filled_ab.extend(filled.iter().filter_map(|&c| ab(c)));
    let bin = slice_width(grid, pl, cells);
    let mut levels = std::mem::take(&mut b.levels);
    let [l1, l2, l3, l4] = &mut levels;
    l1.clear();
    neck_split_axis(pl, 0, bin, Some(thr), &mut pts, 0, &filled_ab, 2, b, l1);
    for r1 in l1.iter() {
        l2.clear();
        kink_split(0, &mut pts[r1.clone()], r1.start, 3, b, l2);
        for r2 in l2.iter() {
            l3.clear();
            let p2 = &mut pts[r2.clone()];
            neck_split_axis(pl, 1, bin, None, p2, r2.start, &filled_ab, 2, b, l3);
            for r3 in l3.iter() {
                // Rows too: a shelf front crossing a turned container's band
                // joins it from below, as a second plane.
                l4.clear();
                kink_split(1, &mut pts[r3.clone()], r3.start, 2, b, l4);
                out.extend(l4.iter().map(|r| {
                    let mut part = lists.take(r.len());
                    part.extend(pts[r.clone()].iter().map(|p| p.c));
                    part
                }));
            }
        }
    }
    (b.pts, b.filled_ab, b.levels) = (pts, filled_ab, levels);
}

/// Slices as wide as the widest pixel footprint on the surface (its far,
/// oblique end), so no slice falls between two pixel columns and looks empty.
fn slice_width(grid: &Grid, pl: &Plane, cells: &[u32]) -> f64 {
    let z = -pl.d / pl.normal.z.abs().max(0.2);
    let footprint = cells
        .iter()
        .step_by((cells.len() / 200).max(1))
        .filter_map(|&c| grid.point(c as usize))
        .map(|p| (p.z / grid.k.fx) / (pl.normal.dot(&p) / p.norm()).abs().max(0.3))
        .fold(0.0f64, f64::max);
    (1.1 * footprint).max(z.abs() / grid.k.fx).max(1e-4)
}

/// Splits a vertical surface in two where two planes fit far better than
/// one. Seen from above a vertical surface is a line; a RANSAC band that
/// straddles a container and a neighbour standing a little deeper (or turned
/// a few degrees) is two line pieces. Moments per slice make every split
/// position O(1) to test.
///
/// The parts go to `out` as ranges (`cells` is `base..` of the list).
fn kink_split(
    along: usize,
    cells: &mut [Pt],
    base: usize,
    depth: usize,
    b: &mut SplitBuffers,
    out: &mut Vec<Range<usize>>,
) {
    let range = cells.iter().fold(EMPTY_RANGE, |r, q| widen(r, q.ab[along]));
    kink_split_in(along, cells, range, base, depth, b, out);
}

/// The range of no value, which [`widen`] widens.
const EMPTY_RANGE: (f64, f64) = (f64::MAX, f64::MIN);

/// `(lo, hi)` widened to hold `t`.
#[inline]
fn widen((lo, hi): (f64, f64), t: f64) -> (f64, f64) {
    (lo.min(t), hi.max(t))
}

/// [`kink_split`] of cells whose positions along the axis span `(lo, hi)`
/// (found while the part before was split).
fn kink_split_in(
    along: usize,
    cells: &mut [Pt],
    (lo, hi): (f64, f64),
    base: usize,
    depth: usize,
    b: &mut SplitBuffers,
    out: &mut Vec<Range<usize>>,
) {
    let whole = base..base + cells.len();
    // Cheap exit first (most components are narrow or small).
    if depth == 0 || hi - lo <= 0.08 || hi < lo || cells.len() < 100 {
        out.push(whole);
        return;
    }
    let bin = 0.005;
    let nb = (((hi - lo) / bin) as usize + 1).min(2048);
    // Per-slice moments: n, Σu, Σw, Σuu, Σuw, Σww.
    let m = &mut b.moments;
    m.clear();
    m.resize(nb, [0.0f64; 6]);
    // (position along the split axis, top-view u, top-view w)
    for q in cells.iter() {
        let (t, [u, w]) = (q.ab[along], q.uw);
        let b = (((t - lo) / bin) as usize).min(nb - 1);
        let e = &mut m[b];
        e[0] += 1.0;
        e[1] += u;
        e[2] += w;
        e[3] += u * u;
        e[4] += u * w;
        e[5] += w * w;
    }
    let sse = |e: &[f64; 6]| -> f64 {
        let n = e[0];
        if n < 3.0 {
            return 0.0;
        }
        let (mu, mw) = (e[1] / n, e[2] / n);
        let (cuu, cuw, cww) = (e[3] / n - mu * mu, e[4] / n - mu * mw, e[5] / n - mw * mw);
        let tr = cuu + cww;
        let disc = ((cuu - cww).powi(2) + 4.0 * cuw * cuw).sqrt();
        (n * (tr - disc) / 2.0).max(0.0)
    };
    let add = |a: &[f64; 6], b: &[f64; 6]| -> [f64; 6] { std::array::from_fn(|k| a[k] + b[k]) };
    let sub = |a: &[f64; 6], b: &[f64; 6]| -> [f64; 6] { std::array::from_fn(|k| a[k] - b[k]) };
    let total = m.iter().fold([0.0; 6], |a, e| add(&a, e));
    // The one-plane (top-view line) fit of all points, as unit normal (nu, nw) and offset c.
    let line_of = |e: &[f64; 6]| -> (f64, f64, f64) {
        let n = e[0].max(1.0);
        let (mu, mw) = (e[1] / n, e[2] / n);
        let (cuu, cuw, cww) = (e[3] / n - mu * mu, e[4] / n - mu * mw, e[5] / n - mw * mw);
        let lmin = ((cuu + cww) - ((cuu - cww).powi(2) + 4.0 * cuw * cuw).sqrt()) / 2.0;
        let (mut nu, mut nw) = if cuw.abs() > 1e-15 {
            (cuw, lmin - cuu)
        } else if cuu < cww {
            (1.0, 0.0)
        } else {
            (0.0, 1.0)
        };
        let norm = (nu * nu + nw * nw).sqrt().max(1e-15);
        nu /= norm;
        nw /= norm;
        (nu, nw, -(nu * mu + nw * mw))
    };
    let (nu, nw, c0) = line_of(&total);
    // Squared residuals of a part's points against the one-plane fit.
    let sse_under_union = |e: &[f64; 6]| -> f64 {
        (nu * nu * e[3]
            + nw * nw * e[5]
            + 2.0 * nu * nw * e[4]
            + 2.0 * c0 * (nu * e[1] + nw * e[2])
            + e[0] * c0 * c0)
            .max(0.0)
    };
    let min_bins = (0.03 / bin) as usize;
    // 0.5 mm noise floor per point (an ideal sensor has no noise to compare against).
    let floor = |e: &[f64; 6]| e[0] * 0.25e-6;
    let mut left = [0.0; 6];
    let mut best: Option<(f64, usize)> = None;
    for (b, mb) in m.iter().enumerate() {
        left = add(&left, mb);
        if b + 1 < min_bins || nb - (b + 1) < min_bins {
            continue;
        }
        let right = sub(&total, &left);
        if left[0] < 30.0 || right[0] < 30.0 {
            continue;
        }
        // How much better a part fits its own plane than the common one; the
        // worse-served part decides, so a small foreign piece (a shelf front
        // crossing a turned container's band) is found too.
        let gain = |e: &[f64; 6]| (sse_under_union(e) + floor(e)) / (sse(e) + floor(e));
        let g = gain(&left).max(gain(&right));
        if best.is_none_or(|(bg, _)| g > bg) {
            best = Some((g, b));
        }
    }
    match best {
        Some((g, at)) if g > 3.0 => {
            let cut = lo + (at + 1) as f64 * bin;
            // Left of the cut first, each side in its order: the left side
            // moved forward in place, the right one by way of `moved`; and
            // each side's span along the axis found on the way (the points
            // are 48 bytes each: the passes over them were most of a split).
            let moved = &mut b.moved;
            moved.clear();
            let (mut left, mut right) = (EMPTY_RANGE, EMPTY_RANGE);
            let mut at = 0;
            for i in 0..cells.len() {
                let q = cells[i];
                let t = q.ab[along];
                if t < cut {
                    cells[at] = q;
                    at += 1;
                    left = widen(left, t);
                } else {
                    moved.push(q);
                    right = widen(right, t);
                }
            }
            cells[at..].copy_from_slice(moved);
            let (l, r) = cells.split_at_mut(at);
            kink_split_in(along, l, left, base, depth - 1, b, out);
            kink_split_in(along, r, right, base + at, depth - 1, b, out);
        }
        _ => out.push(whole),
    }
}

/// Splits where the profile of points per slice along `axis` has a valley
/// far below the fullest slices on both sides (or, with `groove`, a slice
/// whose points lie behind the plane on average).
///
/// The parts go to `out` as ranges (`cells` is `base..` of the list).
#[allow(clippy::too_many_arguments)]
fn neck_split_axis(
    pl: &Plane,
    axis: usize,
    bin: f64,
    groove: Option<&Threshold>,
    cells: &mut [Pt],
    base: usize,
    filled: &[[f64; 2]],
    depth: usize,
    bufs: &mut SplitBuffers,
    out: &mut Vec<Range<usize>>,
) {
    let whole = base..base + cells.len();
    let (lo, hi) = cells
        .iter()
        .map(|p| p.ab[axis])
        .filter(|v| v.is_finite())
        .fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(v), h.max(v)));
    if hi < lo || hi - lo <= 0.06 {
        out.push(whole);
        return;
    }
    let z = -pl.d / pl.normal.z.abs().max(0.2);
    let nb = (((hi - lo) / bin) as usize + 1).min(4096);
    let SplitBuffers {
        count,
        res_sum,
        pre,
        suf,
        neck,
        cuts,
        ..
    } = bufs;
    count.clear();
    count.resize(nb, 0);
    res_sum.clear();
    res_sum.resize(nb, 0.0);
    let to_bin = |v: f64| (((v - lo) / bin) as usize).min(nb - 1);
    for q in cells.iter() {
        let b = to_bin(q.ab[axis]);
        count[b] += 1;
        res_sum[b] += q.res;
    }
    for f in filled {
        let v = f[axis];
        if v >= lo && v <= hi {
            count[to_bin(v)] += 1;
        }
    }
    // Valley test against the fullest slice on each side.
    pre.clear();
    pre.resize(nb, 0);
    suf.clear();
    suf.resize(nb, 0);
    for b in 0..nb {
        pre[b] = count[b].max(if b > 0 { pre[b - 1] } else { 0 });
    }
    for b in (0..nb).rev() {
        suf[b] = count[b].max(if b + 1 < nb { suf[b + 1] } else { 0 });
    }
    // A groove: through a gap of a few mm between two coplanar fronts the
    // camera sees a side face just behind them, inside the band; one point of
    // it is noise, a whole column of it lies behind the plane on average.
    let groove_depth = groove.map(|t| 0.3 * t.at(z.abs()));
    neck.clear();
    neck.extend((0..nb).map(|b| {
        let c = count[b] as f64;
        let side = pre[b].min(suf[b]) as f64;
        let valley = c < 0.15 * side;
        let grooved = groove_depth.is_some_and(|g| c >= 0.3 * side && res_sum[b] / c < -g);
        valley || grooved
    }));
    // Cut positions: neck runs with at least 3 cm of full columns on one side
    // and a few full columns on the other (slivers of a neighbour are cut off too).
    let min_side = (0.03 / bin) as usize;
    let min_sliver = 2usize;
    cuts.clear();
    let mut b = 0;
    let mut last_cut_end = 0usize;
    while b < nb {
        if neck[b] {
            let start = b;
            while b < nb && neck[b] {
                b += 1;
            }
            let left_full = (last_cut_end..start).filter(|&q| !neck[q]).count();
            let right_full = (b..nb).filter(|&q| !neck[q]).count();
            let ok = (left_full >= min_side && right_full >= min_sliver)
                || (left_full >= min_sliver && right_full >= min_side);
            if ok {
                cuts.push(lo + (start + b) as f64 / 2.0 * bin);
                last_cut_end = b;
            }
        } else {
            b += 1;
        }
    }
    if cuts.is_empty() && groove.is_none() {
        // Across rows, a step in width is two objects: a shelf front (the
        // full view wide) under a narrower front that stands in its plane.
        // Both parts must be substantial (a shelf front is 5 cm tall): a
        // strip of a container's top rows joined to a neighbour is no step.
        let k = ((0.02 / bin) as usize).max(2);
        let min_part = ((0.035 / bin) as usize).max(k);
        let mean = |r: std::ops::Range<usize>| {
            r.clone().map(|b| count[b] as f64).sum::<f64>() / r.len().max(1) as f64
        };
        let mut best: Option<(f64, usize)> = None;
        for b in min_part..nb.saturating_sub(min_part) {
            let (l, r) = (mean(b - k..b), mean(b..b + k));
            let ratio = l.max(r) / l.min(r).max(1.0);
            if ratio > 3.0 && best.is_none_or(|(q, _)| ratio > q) {
                best = Some((ratio, b));
            }
        }
        if let Some((_, b)) = best {
            cuts.push(lo + b as f64 * bin);
        }
    }
    if cuts.is_empty() {
        out.push(whole);
        return;
    }
    bufs.part.clear();
    bufs.part.extend(cells.iter().map(|q| {
        let v = q.ab[axis];
        bufs.cuts.iter().filter(|&&x| v > x).count() as u32
    }));
    if bufs.starts.len() <= depth {
        bufs.starts.resize_with(depth + 1, Vec::new);
    }
    let mut start = std::mem::take(&mut bufs.starts[depth]);
    let parts = bufs.cuts.len() + 1;
    stable_split(
        cells,
        &bufs.part,
        parts,
        &mut bufs.moved,
        &mut bufs.next,
        &mut start,
    );
    if depth == 0 {
        out.extend(start.windows(2).map(|w| base + w[0]..base + w[1]));
        bufs.starts[depth] = start;
        return;
    }
    // The pieces may hold further necks or steps of their own.
    for w in start.windows(2).filter(|w| w[1] > w[0]) {
        let p = &mut cells[w[0]..w[1]];
        neck_split_axis(
            pl,
            axis,
            bin,
            groove,
            p,
            base + w[0],
            filled,
            depth - 1,
            bufs,
            out,
        );
    }
    bufs.starts[depth] = start;
}

pub(crate) fn make_surface(
    grid: &Grid,
    plane_index: usize,
    cells: Vec<u32>,
    filled: Vec<u32>,
    vertical: bool,
    kind: PlaneKind,
    up: &Vec3,
) -> Option<Surface> {
    let (mut cells, mut filled) = (cells, filled);
    make_surface_from(
        grid,
        plane_index,
        &mut cells,
        &mut filled,
        vertical,
        kind,
        up,
    )
}

/// [`make_surface`], taking the two lists only when it makes the surface
/// (so the caller can keep them otherwise).
fn make_surface_from(
    grid: &Grid,
    plane_index: usize,
    cells: &mut Vec<u32>,
    filled: &mut Vec<u32>,
    vertical: bool,
    kind: PlaneKind,
    up: &Vec3,
) -> Option<Surface> {
    let pts = cells.iter().filter_map(|&i| grid.point(i as usize));
    let (plane, rms) = fit_kind(pts, kind, Some(up))?;
    surface_on_plane_from(
        grid,
        plane_index,
        plane.facing_origin(),
        rms,
        cells,
        filled,
        vertical,
        up,
    )
}

/// The plane [`make_surface`] gives `cells` (and `None` where it gives no
/// surface), for where only the plane is needed: a union that is split
/// again at once needs no extents or area.
fn plane_of(grid: &Grid, cells: &[u32], kind: PlaneKind, up: &Vec3) -> Option<Plane> {
    if cells.is_empty() || cells.iter().any(|&i| !grid.pts[i as usize][2].is_finite()) {
        return None;
    }
    let pts = cells.iter().filter_map(|&i| grid.point(i as usize));
    fit_kind(pts, kind, Some(up)).map(|(plane, _)| plane.facing_origin())
}

/// A surface of `cells` on a given `plane` (fitted to other points, e.g.
/// without a glossy front's multipath band that belongs to it but reads long).
#[allow(clippy::too_many_arguments)]
pub(crate) fn surface_on_plane(
    grid: &Grid,
    plane_index: usize,
    plane: Plane,
    rms: f64,
    cells: Vec<u32>,
    filled: Vec<u32>,
    vertical: bool,
    up: &Vec3,
) -> Option<Surface> {
    let (mut cells, mut filled) = (cells, filled);
    surface_on_plane_from(
        grid,
        plane_index,
        plane,
        rms,
        &mut cells,
        &mut filled,
        vertical,
        up,
    )
}

/// [`surface_on_plane`], taking the two lists only when it makes the surface.
#[allow(clippy::too_many_arguments)]
fn surface_on_plane_from(
    grid: &Grid,
    plane_index: usize,
    plane: Plane,
    rms: f64,
    cells: &mut Vec<u32>,
    filled: &mut Vec<u32>,
    vertical: bool,
    up: &Vec3,
) -> Option<Surface> {
    let n = cells.len();
    if n == 0 {
        return None;
    }
    let (hx, vx) = plane_axes(&plane.normal, up);
    // Extents from the 1st to the 99th percentile: a few stray points must
    // not turn a shelf-front band into a tall surface.
    EXTENT_SCRATCH.with_borrow_mut(|lists| {
        measure(
            grid,
            plane_index,
            plane,
            rms,
            cells,
            filled,
            vertical,
            (hx, vx),
            lists,
        )
    })
}

thread_local! {
    /// The in-plane coordinates [`surface_on_plane`] selects its extents
    /// from and their tails, one set of lists per thread: it is called from every stage,
    /// on whichever rayon thread runs it, and should not allocate them
    /// for every surface.
    static EXTENT_SCRATCH: std::cell::RefCell<[Vec<f64>; 4]> = Default::default();
}

/// [`surface_on_plane`] with its plane axes and lists (two for the
/// coordinates, two for [`tail_spread`]'s tails).
#[allow(clippy::too_many_arguments)]
fn measure(
    grid: &Grid,
    plane_index: usize,
    plane: Plane,
    rms: f64,
    cells: &mut Vec<u32>,
    filled: &mut Vec<u32>,
    vertical: bool,
    (hx, vx): (Vec3, Vec3),
    [av, bv, lo, hi]: &mut [Vec<f64>; 4],
) -> Option<Surface> {
    let n = cells.len();
    av.clear();
    bv.clear();
    let mut area = 0.0;
    let inv_f = 1.0 / (grid.k.fx * grid.k.fy);
    let mut sum = Vec3::zeros();
    for &i in cells.iter() {
        let p = grid.point(i as usize)?;
        sum += p;
        av.push(p.dot(&hx));
        bv.push(p.dot(&vx));
        let cos = (plane.normal.dot(&p) / p.norm()).abs().max(0.2);
        area += p.z * p.z * inv_f / cos;
    }
    let mean = sum / n as f64;
    let (a_ext, b_ext) = (tail_spread(av, lo, hi), tail_spread(bv, lo, hi));
    Some(Surface {
        plane_index,
        plane,
        cells: std::mem::take(cells),
        filled: std::mem::take(filled),
        vertical,
        role: Role::Other,
        centroid: mean,
        width: a_ext,
        height: b_ext,
        area,
        rms,
    })
}

/// The `k`-th largest minus the `k`-th smallest of `v` (`k` = 1 % of its
/// length, so a few stray points do not count), exactly as sorting would
/// give it (`f64::total_cmp`). Every surface is measured, so this runs on
/// tens of thousands of values per cloud, and two selections over all of
/// `v` were 5 % of `locate`: see [`tail_ranks`].
fn tail_spread(v: &mut [f64], lo: &mut Vec<f64>, hi: &mut Vec<f64>) -> f64 {
    let n = v.len();
    if n == 0 {
        return 0.0;
    }
    let k = n / 100;
    let (low, high) = tail_ranks(v, k, n - 1 - k, lo, hi);
    high - low
}

/// The values of ranks `r_lo` and `r_hi` in `v` (`r_lo <= r_hi < v.len()`),
/// exactly as sorting would give them (`f64::total_cmp`), for ranks in the
/// tails (within a few per cent of the ends; others are right too, only
/// slower). Selecting among all of `v` twice is what this saves: sample
/// ranks 2 % of the sample beyond the ranks sought, among every 32nd value,
/// bound the two tails; one pass collects the values beyond those bounds
/// into `lo` and `hi`, and the ranks are selected there. When a tail holds
/// too few values (or a value is NaN) all of `v` is selected among, as for
/// short lists.
pub(crate) fn tail_ranks(
    v: &mut [f64],
    r_lo: usize,
    r_hi: usize,
    lo: &mut Vec<f64>,
    hi: &mut Vec<f64>,
) -> (f64, f64) {
    let n = v.len();
    if n < 2048 {
        return select_ranks(v, r_lo, r_hi);
    }
    // Ranks counted from the top for the upper tail.
    let from_top = n - 1 - r_hi;
    // `lo` holds the sample first, then the lower tail.
    lo.clear();
    lo.extend(v.iter().step_by(32));
    let m = lo.len();
    let q_lo = ((r_lo + n / 50) * m / n).min(m - 1);
    let q_hi = ((from_top + n / 50) * m / n).min(m - 1);
    let t_lo = *lo.select_nth_unstable_by(q_lo, f64::total_cmp).1;
    let t_hi = *lo.select_nth_unstable_by(m - 1 - q_hi, f64::total_cmp).1;
    lo.clear();
    hi.clear();
    let mut nan = false;
    for &x in v.iter() {
        if x > t_lo && x < t_hi {
            continue;
        }
        if x <= t_lo {
            lo.push(x);
        } else if x >= t_hi {
            hi.push(x);
        } else {
            nan = true;
        }
    }
    // A tail with more values than the rank holds it: every value on its
    // side of the bound is in it.
    if nan || lo.len() <= r_lo || hi.len() <= from_top {
        return select_ranks(v, r_lo, r_hi);
    }
    let h = hi.len();
    let low = *lo.select_nth_unstable_by(r_lo, f64::total_cmp).1;
    let high = *hi
        .select_nth_unstable_by(h - 1 - from_top, f64::total_cmp)
        .1;
    (low, high)
}

/// The values of ranks `r_lo` and `r_hi` in `v` (`r_lo <= r_hi`): the upper
/// one selected among the values above the lower one.
fn select_ranks(v: &mut [f64], r_lo: usize, r_hi: usize) -> (f64, f64) {
    let (_, &mut lo, above) = v.select_nth_unstable_by(r_lo, f64::total_cmp);
    let hi = if r_hi > r_lo {
        *above
            .select_nth_unstable_by(r_hi - r_lo - 1, f64::total_cmp)
            .1
    } else {
        lo
    };
    (lo, hi)
}

/// Merges touching vertical surfaces that lie in one plane. Two RANSAC
/// planes a degree apart can both pass through one container front (one of
/// them a compromise with a neighbour); region growing then gives each part
/// of the front to a different plane. Merged surfaces are split again at
/// necks and grooves, so a neighbour that came along is cut off again.
pub fn merge_coplanar(
    grid: &Grid,
    surfaces: Vec<Surface>,
    thr: &Threshold,
    up: &Vec3,
) -> Vec<Surface> {
    merge_coplanar_with(grid, surfaces, thr, up, &mut Buffers::default())
}

/// [`merge_coplanar`] with the buffers of `b`.
pub(crate) fn merge_coplanar_with(
    grid: &Grid,
    mut surfaces: Vec<Surface>,
    thr: &Threshold,
    up: &Vec3,
    b: &mut Buffers,
) -> Vec<Surface> {
    let n = surfaces.len();
    b.owner_holds = false;
    if n < 2 {
        return surfaces;
    }
    cell_owners_into(&mut b.owner, grid.pts.len(), &surfaces);
    let owner = &b.owner;
    let MergeBuffers {
        touch,
        pairs,
        parent,
        groups,
        slots,
    } = &mut b.merge;
    touch.clear();
    for (k, s) in surfaces.iter().enumerate() {
        if !s.vertical {
            continue;
        }
        for &c in &s.cells {
            for (du, dv) in [(1, 0), (0, 1)] {
                if let Some(j) = grid.step(c as usize, du, dv) {
                    let o = owner[j];
                    if o != u32::MAX && o != k as u32 && surfaces[o as usize].vertical {
                        *touch.entry((o.min(k as u32), o.max(k as u32))).or_insert(0) += 1;
                    }
                }
            }
        }
    }
    let mean_dist = |from: &Surface, to: &Surface| -> f64 {
        let step = (from.cells.len() / 300).max(1);
        let (mut s, mut m) = (0.0, 0usize);
        for &c in from.cells.iter().step_by(step) {
            if let Some(p) = grid.point(c as usize) {
                s += to.plane.signed_distance(&p).abs() / thr.at(p.z);
                m += 1;
            }
        }
        if m == 0 {
            f64::MAX
        } else {
            s / m as f64
        }
    };
    parent.clear();
    parent.extend(0..n);
    fn find(p: &mut [usize], i: usize) -> usize {
        let mut r = i;
        while p[r] != r {
            r = p[r];
        }
        let mut i = i;
        while p[i] != r {
            let nx = p[i];
            p[i] = r;
            i = nx;
        }
        r
    }
    // Sorted: the map's order is not the same from run to run.
    pairs.clear();
    pairs.extend(touch.drain().filter(|(_, c)| *c >= 8));
    pairs.sort();
    let mut merged_any = false;
    for &((a, b), _) in pairs.iter() {
        let (sa, sb) = (&surfaces[a as usize], &surfaces[b as usize]);
        // A narrow strip's own normal is mostly noise: then only its points'
        // distance to the wide surface's plane decides.
        let narrow = sa.width.min(sb.width) < 0.08;
        let parallel = narrow || sa.plane.normal.dot(&sb.plane.normal) > 2.5f64.to_radians().cos();
        let (wide, thin) = if sa.width >= sb.width {
            (sa, sb)
        } else {
            (sb, sa)
        };
        let close = mean_dist(thin, wide) < 0.35 && (narrow || mean_dist(wide, thin) < 0.35);
        if parallel && close {
            let (ra, rb) = (find(parent, a as usize), find(parent, b as usize));
            if ra != rb {
                parent[rb] = ra;
                merged_any = true;
            }
        }
    }
    if !merged_any {
        b.owner_holds = true;
        return surfaces;
    }
    // The groups by root, in the order of their roots, each one's members in order.
    groups.clear();
    for k in 0..n {
        groups.push((find(parent, k), k));
    }
    groups.sort_unstable();
    slots.clear();
    slots.extend(surfaces.drain(..).map(Some));
    b.kept.surfaces.give(surfaces);
    let (kept, lists) = (&b.kept, &b.kept.cells);
    let mut out = kept.surfaces.take(n);
    for group in groups.chunk_by(|x, y| x.0 == y.0) {
        if let [(_, k)] = group {
            out.push(slots[*k].take().expect("each surface in one group"));
            continue;
        }
        let members = || {
            group
                .iter()
                .map(|&(_, k)| slots[k].as_ref().expect("not taken yet"))
        };
        // The largest part's plane (the last of equal ones).
        let mut plane_index = 0;
        let mut largest = 0;
        for s in members() {
            if s.cells.len() >= largest {
                (largest, plane_index) = (s.cells.len(), s.plane_index);
            }
        }
        let mut cells = lists.take(members().map(|s| s.cells.len()).sum());
        let mut filled = lists.take(members().map(|s| s.filled.len()).sum());
        for &(_, k) in group {
            let s = slots[k].take().expect("not taken yet");
            cells.extend_from_slice(&s.cells);
            filled.extend_from_slice(&s.filled);
            lists.give_surface(s);
        }
        if let Some(pl) = plane_of(grid, &cells, PlaneKind::Vertical, up) {
            let mut scratch = Pooled::take(&b.scratch);
            let Scratch { split, parts, .. } = scratch.get();
            neck_split_with(grid, &pl, up, thr, &cells, &filled, split, lists, parts);
            let plane = (plane_index, PlaneKind::Vertical);
            lists.surfaces_of(grid, parts, plane, &filled, 0, up, &mut out);
        }
        lists.give(cells);
        lists.give(filled);
    }
    out
}

/// Largest container front side that [`grow_fronts`] grows, metres.
const MAX_FRONT_SIDE: f64 = 0.6;

/// Grows each front-facing vertical surface, largest first, over the cells
/// no surface took and over smaller surfaces in its plane, through short runs
/// of missing pixels. A dark or glossy front loses many pixels and RANSAC
/// cuts it into several planes a degree apart, leaving cells between them
/// to none: growing from the largest piece puts it together again. Growth
/// stays in the plane's band and needs 3 supporting neighbours per cell
/// (as in [`label_cells`]), so it does not cross a gap that shows what is
/// behind, nor a run of missing pixels longer than dropout; a grown surface
/// is split again at necks and grooves (a divider standing in a gap) when
/// what it took could hold a surface of its own: another surface, or at
/// least `min_points` cells ([`SurfaceConfig::min_points`]). A rim of fewer
/// cells cannot have brought a neighbour along, and the surface was split
/// before (most fronts grow by a fraction of a percent, and the split was a
/// tenth of the pipeline's time); it is only fitted and measured again.
pub fn grow_fronts(
    grid: &Grid,
    surfaces: Vec<Surface>,
    thr: &Threshold,
    up: &Vec3,
    min_points: usize,
) -> Vec<Surface> {
    grow_fronts_with(grid, surfaces, thr, up, min_points, &mut Buffers::default())
}

/// [`grow_fronts`] with the buffers of `b`.
pub(crate) fn grow_fronts_with(
    grid: &Grid,
    mut surfaces: Vec<Surface>,
    thr: &Threshold,
    up: &Vec3,
    min_points: usize,
    b: &mut Buffers,
) -> Vec<Surface> {
    let n = surfaces.len();
    if !std::mem::take(&mut b.owner_holds) {
        cell_owners_into(&mut b.owner, grid.pts.len(), &surfaces);
    }
    let (owner, seen, stack, cells) = (&mut b.owner, &mut b.seen, &mut b.stack, &mut b.cells);
    let GrowBuffers {
        order,
        absorbed_into,
        finished,
        pending,
        verdict,
        absorbed,
    } = &mut b.grow;
    let kept = &b.kept;
    // Front-facing vertical surfaces no larger than a container front grow
    // (walls and back panels need not: they are never the container).
    let front = |s: &Surface| {
        s.vertical
            && s.cells.len() >= 100
            && s.plane.normal.z.abs() > 0.5
            && s.width <= MAX_FRONT_SIDE
            && s.height <= MAX_FRONT_SIDE
    };
    order.clear();
    order.extend((0..n).filter(|&k| front(&surfaces[k])));
    order.sort_by_key(|&k| std::cmp::Reverse(surfaces[k].cells.len()));
    absorbed_into.clear();
    absorbed_into.resize(n, NONE);
    seen.clear();
    seen.resize(grid.pts.len(), NONE);
    stack.clear();
    // What each front that grew becomes (None: it stays as it was). A
    // front is refitted or split as soon as it is final, on the other
    // thread while the next fronts grow when there is one.
    finished.clear();
    finished.resize_with(n, || Mutex::new(None));
    let (pool, all, done) = (&b.scratch, &surfaces, &*finished);
    let finish = move |k: usize, cells: Vec<u32>, split: bool| {
        let mut scratch = Pooled::take(pool);
        let r = refit_or_split(grid, &all[k], cells, split, thr, up, scratch.get(), kept);
        *lock(&done[k]) = r;
    };
    let mut grow_all = |release: &mut dyn FnMut(usize, Vec<u32>, bool)| {
        // Fronts that grew, largest first, not yet final.
        pending.clear();
        for &k in order.iter() {
            // Only a front at least as large may absorb a front that grew: once
            // the fronts left are smaller, those that grew are final.
            let len = surfaces[k].cells.len();
            release_larger(pending, len, &surfaces, absorbed_into, &kept.cells, release);
            if absorbed_into[k] != NONE {
                continue;
            }
            let pl = surfaces[k].plane;
            let z = surfaces[k].centroid.z;
            let max_gap = dropout_run(grid, z);
            let in_band = |i: usize| band_state(grid, &pl, thr, i);
            // Whether surface `t` lies in this one's plane (and may be absorbed).
            let coplanar = |t: &Surface| {
                t.vertical
                    && t.cells.len() <= surfaces[k].cells.len()
                    && t.plane.normal.dot(&pl.normal) > 3f64.to_radians().cos()
                    && {
                        let step = (t.cells.len() / 100).max(1);
                        let (mut s, mut m) = (0.0, 0usize);
                        for &c in t.cells.iter().step_by(step) {
                            if let Some(p) = grid.point(c as usize) {
                                s += pl.signed_distance(&p).abs() / thr.at(p.z);
                                m += 1;
                            }
                        }
                        m > 0 && s / (m as f64) < 0.4
                    }
            };
            verdict.clear();
            // A list kept from front to front; a front that grew gets a copy.
            let cells = &mut *cells;
            cells.clear();
            cells.extend_from_slice(&surfaces[k].cells);
            for &c in cells.iter() {
                seen[c as usize] = k as u32;
            }
            // Only the rim can grow: start from cells with a neighbour outside.
            stack.extend(cells.iter().map(|&c| c as usize).filter(|&c| {
                grid.neighbours(c)
                    .into_iter()
                    .any(|j| j.is_some_and(|j| owner[j] != k as u32))
            }));
            absorbed.clear();
            while let Some(i) = stack.pop() {
                for (nb, (du, dv)) in grid.neighbours(i).into_iter().zip(DIRS) {
                    let Some(mut j) = nb else {
                        continue;
                    };
                    // A cell of this front has a point (its band state is
                    // not 3): skipped before its state is computed.
                    if seen[j] == k as u32 {
                        continue;
                    }
                    let mut bj = in_band(j);
                    if bj == 3 {
                        match past_dropout(grid, j, du, dv, max_gap, in_band) {
                            Some(q) => (j, bj) = (q, in_band(q)),
                            None => continue,
                        }
                    }
                    if bj != 1 || seen[j] == k as u32 {
                        continue;
                    }
                    let o = owner[j];
                    if o == NONE {
                        if supported(grid, j, max_gap, in_band) {
                            seen[j] = k as u32;
                            cells.push(j as u32);
                            stack.push(j);
                        }
                    } else if o as usize != k && absorbed_into[o as usize] == NONE {
                        let t = o as usize;
                        let ok = *verdict.entry(o).or_insert_with(|| coplanar(&surfaces[t]));
                        if ok {
                            absorbed_into[t] = k as u32;
                            absorbed.push(t);
                            for &c in &surfaces[t].cells {
                                if seen[c as usize] != k as u32 {
                                    seen[c as usize] = k as u32;
                                    cells.push(c);
                                    stack.push(c as usize);
                                }
                            }
                        }
                    }
                }
            }
            for &c in cells.iter() {
                owner[c as usize] = k as u32;
            }
            if cells.len() > surfaces[k].cells.len() {
                let split =
                    !absorbed.is_empty() || cells.len() - surfaces[k].cells.len() >= min_points;
                pending.push((k, kept.cells.copy(cells), split));
            }
        }
        // The rest are final now (every front holds at least 100 cells).
        release_larger(pending, 0, &surfaces, absorbed_into, &kept.cells, release);
    };
    if rayon::current_num_threads() == 1 {
        grow_all(&mut |k, cells, split| finish(k, cells, split));
    } else {
        rayon::scope_fifo(|scope| {
            grow_all(&mut |k, cells, split| scope.spawn_fifo(move |_| finish(k, cells, split)))
        });
    }
    let mut out = kept.surfaces.take(n);
    for (k, (s, f)) in surfaces.drain(..).zip(finished.iter_mut()).enumerate() {
        let f = lock_mut(f).take();
        match (absorbed_into[k], f) {
            (NONE, Some(mut parts)) => {
                out.append(&mut parts);
                kept.surfaces.give(parts);
                kept.cells.give_surface(s);
            }
            (NONE, None) => out.push(s),
            (_, parts) => {
                kept.cells.give_surface(s);
                if let Some(parts) = parts {
                    kept.give_surfaces(parts);
                }
            }
        }
    }
    kept.surfaces.give(surfaces);
    out
}

/// Releases the fronts of `pending` (largest first) with more than `len`
/// cells, those not absorbed meanwhile by a front as large (their cells
/// kept in `lists`).
fn release_larger(
    pending: &mut Vec<(usize, Vec<u32>, bool)>,
    len: usize,
    surfaces: &[Surface],
    absorbed_into: &[u32],
    lists: &Lists,
    release: &mut dyn FnMut(usize, Vec<u32>, bool),
) {
    let larger = pending.partition_point(|&(p, _, _)| surfaces[p].cells.len() > len);
    for (p, cells, split) in pending.drain(..larger) {
        if absorbed_into[p] == NONE {
            release(p, cells, split);
        } else {
            lists.give(cells);
        }
    }
}

/// Front `s` grown to `cells`: refitted and measured, or split again at
/// necks and grooves (`split`); None where it stays as it was (no plane fits).
#[allow(clippy::too_many_arguments)]
fn refit_or_split(
    grid: &Grid,
    s: &Surface,
    cells: Vec<u32>,
    split: bool,
    thr: &Threshold,
    up: &Vec3,
    scratch: &mut Scratch,
    kept: &Kept,
) -> Option<Vec<Surface>> {
    let lists = &kept.cells;
    let (k, kind) = (s.plane_index, PlaneKind::Vertical);
    if !split {
        let g = lists.surface(grid, k, cells, lists.copy(&s.filled), true, kind, up)?;
        let mut one = kept.surfaces.take(1);
        one.push(g);
        return Some(one);
    }
    let Some(pl) = plane_of(grid, &cells, kind, up) else {
        lists.give(cells);
        return None;
    };
    let (bufs, parts) = (&mut scratch.split, &mut scratch.parts);
    neck_split_with(grid, &pl, up, thr, &cells, &s.filled, bufs, lists, parts);
    let mut out = kept.surfaces.take(parts.len());
    lists.surfaces_of(grid, parts, (k, kind), &s.filled, 0, up, &mut out);
    lists.give(cells);
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use kitpick_cloud::PointCloud;
    use proptest::prelude::*;

    /// A wall 0.5 m ahead filling a 64 × 48 view, and two RANSAC planes
    /// that compete for part of it: plane 0 is the wall's own plane (seeded
    /// on the right), plane 1 a plane turned 6° about the vertical that
    /// crosses the wall at x = −0.1 m, so only a strip 0.2 m wide lies in its
    /// band. `inliers` are their sample inlier counts (the labelling order).
    fn wall_with_two_planes(inliers: [usize; 2]) -> (Grid, Vec<FoundPlane>) {
        wall_of_size_with_two_planes(inliers, 64, 48)
    }

    /// [`wall_with_two_planes`] seen in a view `w` × `h` pixels (the same
    /// focal length, the view centred at the same place).
    fn wall_of_size_with_two_planes(
        inliers: [usize; 2],
        w: usize,
        h: usize,
    ) -> (Grid, Vec<FoundPlane>) {
        let f = 60.0f32;
        let points = (0..w * h)
            .map(|i| {
                let (u, v) = ((i % w) as f32 - 31.5, (i / w) as f32 - 23.5);
                [0.5 * u / f, 0.5 * v / f, 0.5]
            })
            .collect();
        let cloud = PointCloud::organized(points, w, h).unwrap();
        let grid = Grid::from_cloud(&cloud, 1 << 20).unwrap();
        let wall = Plane {
            normal: Vec3::new(0.0, 0.0, -1.0),
            d: 0.5,
        };
        let (sin, cos) = 0.1f64.asin().sin_cos();
        let turned = Plane {
            normal: Vec3::new(sin, 0.0, -cos),
            d: 0.5 * cos + 0.1 * sin,
        };
        // Columns 50–57 (x ≈ 0.16–0.22 m) and 18–25 (x ≈ −0.11 to −0.05 m).
        let seeds = |u0: usize| (0..8).map(|k| (20 * w + u0 + k) as u32).collect();
        let planes = vec![
            FoundPlane {
                plane: wall,
                kind: PlaneKind::Vertical,
                sample_inliers: inliers[0],
                seeds: seeds(50),
            },
            FoundPlane {
                plane: turned,
                kind: PlaneKind::Vertical,
                sample_inliers: inliers[1],
                seeds: seeds(18),
            },
        ];
        (grid, planes)
    }

    /// The band, the up direction and the settings the wall is labelled with.
    fn wall_settings() -> (Threshold, Vec3, SurfaceConfig) {
        (
            Threshold::Fixed(0.01),
            Vec3::new(0.0, -1.0, 0.0),
            SurfaceConfig::default(),
        )
    }

    fn owners(surfaces: &[Surface]) -> Vec<(usize, Vec<u32>)> {
        surfaces
            .iter()
            .map(|s| (s.plane_index, s.cells.clone()))
            .collect()
    }

    /// A labelling made ahead is taken for the plane that comes first in
    /// the order, and for a later one only where none of its cells was
    /// taken before it: the same surfaces as without one. (With plane 1
    /// first, plane 0's labelling ahead, taken in its place, would give
    /// plane 0 the strip as well.)
    #[test]
    fn a_labelling_made_ahead_gives_the_surfaces_of_one_made_in_order() {
        let (thr, up, cfg) = wall_settings();
        for inliers in [[30, 20], [20, 30], [30, 30]] {
            let (grid, planes) = wall_with_two_planes(inliers);
            let plain = extract_surfaces(&grid, &planes, &thr, &up, &cfg);
            // Plane 0 first takes the whole wall; plane 1 first, its strip.
            let mut got: Vec<usize> = plain.iter().map(|s| s.plane_index).collect();
            got.dedup();
            let want = if inliers[1] > inliers[0] {
                vec![0, 1]
            } else {
                vec![0]
            };
            assert_eq!(got, want, "{inliers:?}");
            // Made ahead for plane 0, for plane 1, for both; and a second
            // cloud through the same buffers.
            let mut b = Buffers::default();
            // (plane, the plane wanted first then): as the first plane, or
            // on speculation for the other.
            let cases: [&[(usize, usize)]; 7] = [
                &[(0, 0)],
                &[(1, 1)],
                &[(0, 0), (1, 1)],
                &[(1, 1), (0, 0)],
                &[(0, 0), (1, 0)],
                &[(1, 1), (0, 1)],
                &[],
            ];
            for made in cases {
                b.ahead.clear(&b.kept.cells);
                for &(k, first) in made {
                    b.ahead.want(first);
                    let lists = &b.kept.cells;
                    b.ahead
                        .label(&grid, k, &planes[k], &thr, cfg.max_fill, lists, first);
                }
                let got = extract_surfaces_with(&grid, &planes, &thr, &up, &cfg, &mut b);
                assert_eq!(
                    owners(&got),
                    owners(&plain),
                    "{inliers:?}, made for {made:?}"
                );
            }
        }
    }

    /// While the first plane of the order is being labelled, the second is
    /// labelled beside it (and not when the first is done or not begun);
    /// the surfaces are those of a labelling in order.
    #[test]
    fn the_second_plane_is_labelled_while_the_first_is_being_labelled() {
        let (thr, up, cfg) = wall_settings();
        for (inliers, first, second) in [([30, 20], 0, 1), ([20, 30], 1, 0)] {
            let (grid, planes) = wall_with_two_planes(inliers);
            let plain = extract_surfaces(&grid, &planes, &thr, &up, &cfg);
            let mut b = Buffers::default();
            let made =
                |b: &Buffers| -> Vec<usize> { lock(&b.ahead.made).iter().map(|m| m.0).collect() };
            let second_of = |b: &mut Buffers| {
                b.ahead
                    .label_second(&grid, &planes, &thr, cfg.max_fill, &b.kept.cells)
            };
            // Not begun (its job still queued): nothing.
            b.ahead.clear(&b.kept.cells);
            b.ahead.want(first);
            second_of(&mut b);
            assert!(made(&b).is_empty(), "{inliers:?}");
            // Begun on the other thread, not done.
            b.ahead.started.store(first + 1, Ordering::Release);
            second_of(&mut b);
            assert_eq!(made(&b), [second], "{inliers:?}");
            let got = extract_surfaces_with(&grid, &planes, &thr, &up, &cfg, &mut b);
            assert_eq!(owners(&got), owners(&plain), "{inliers:?}");
            // Done: the labelling in order can begin, nothing more is made.
            b.ahead.clear(&b.kept.cells);
            b.ahead.want(first);
            let lists = &b.kept.cells;
            b.ahead.label(
                &grid,
                first,
                &planes[first],
                &thr,
                cfg.max_fill,
                lists,
                first,
            );
            second_of(&mut b);
            assert_eq!(made(&b), [first], "{inliers:?}");
            let got = extract_surfaces_with(&grid, &planes, &thr, &up, &cfg, &mut b);
            assert_eq!(owners(&got), owners(&plain), "{inliers:?}");
        }
    }

    /// RANSAC, the labelling and the splits in one scope on two threads
    /// give the surfaces of one thread, whether the first plane's
    /// labelling ends while RANSAC runs (RANSAC slow) or after it (then it
    /// is split by the thread that labelled it, while the other labels the
    /// second and waits for it).
    #[test]
    fn ransac_labelling_and_splits_overlapping_give_the_surfaces_of_one_thread() {
        let (thr, up, cfg) = wall_settings();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("thread pool");
        // Large enough that labelling the wall takes a few milliseconds.
        for inliers in [[30, 20], [20, 30]] {
            let (grid, planes) = wall_of_size_with_two_planes(inliers, 640, 480);
            let plain = extract_surfaces(&grid, &planes, &thr, &up, &cfg);
            let mut b = Buffers::default();
            for ransac_takes in [0, 50] {
                let find = |found: &mut dyn FnMut(usize, &FoundPlane)| {
                    for (k, p) in planes.iter().enumerate() {
                        found(k, p);
                    }
                    std::thread::sleep(std::time::Duration::from_millis(ransac_takes));
                    planes.clone()
                };
                let (got_planes, got) =
                    pool.install(|| find_and_extract(&grid, &thr, &up, &cfg, &mut b, find, || {}));
                assert_eq!(got_planes.len(), 2);
                assert_eq!(
                    owners(&got),
                    owners(&plain),
                    "{inliers:?}, {ransac_takes} ms"
                );
            }
        }
    }

    /// A kink split puts the points on either side of the kink in two
    /// ranges, left first, each in the points' order; a straight line is
    /// not split.
    #[test]
    fn a_kink_split_keeps_each_sides_points_in_order() {
        // A top view 0.4 m long, bent 27° halfway, its points in a
        // scrambled order along it (c = the place in that order).
        let n = 400usize;
        let points = |bent: bool| -> Vec<Pt> {
            (0..n)
                .map(|i| {
                    let t = ((i * 151) % n) as f64 * 0.001;
                    let w = if bent && t >= 0.2 {
                        (t - 0.2) * 0.5
                    } else {
                        0.0
                    };
                    Pt {
                        c: i as u32,
                        ab: [t, 0.0],
                        res: 0.0,
                        uw: [t, w],
                    }
                })
                .collect()
        };
        let mut b = SplitBuffers::default();
        let mut pts = points(true);
        let mut out = Vec::new();
        kink_split(0, &mut pts, 10, 2, &mut b, &mut out);
        assert_eq!(out.first().map(|r| r.start), Some(10));
        assert_eq!(out.last().map(|r| r.end), Some(10 + n));
        assert!(out.len() >= 2, "{out:?}");
        for w in out.windows(2) {
            assert_eq!(w[0].end, w[1].start);
            let (l, r) = (
                &pts[w[0].start - 10..w[0].end - 10],
                &pts[w[1].start - 10..w[1].end - 10],
            );
            let left_max = l.iter().map(|q| q.ab[0]).fold(f64::MIN, f64::max);
            assert!(r.iter().all(|q| q.ab[0] > left_max), "{out:?}");
        }
        for r in &out {
            let part = &pts[r.start - 10..r.end - 10];
            assert!(
                part.windows(2).all(|w| w[0].c < w[1].c),
                "{r:?} out of order"
            );
        }
        // Every point once.
        let mut seen: Vec<u32> = pts.iter().map(|q| q.c).collect();
        seen.sort_unstable();
        assert!(seen.iter().copied().eq(0..n as u32));
        let mut straight = points(false);
        out.clear();
        kink_split(0, &mut straight, 0, 2, &mut b, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0], 0..n);
    }

    /// A labelling told to stop half way gives nothing, and one not told
    /// to gives the plane's cells.
    #[test]
    fn a_labelling_stops_when_told() {
        let (grid, planes) = wall_with_two_planes([30, 20]);
        let mut l = LabelBuffers::default();
        let mut grow = |stop_after: usize| {
            l.reset(grid.pts.len());
            let asked = std::cell::Cell::new(0);
            let stop = || {
                asked.set(asked.get() + 1);
                asked.get() > stop_after
            };
            let out = grow_plane(
                &grid,
                &planes[0],
                0,
                &Threshold::Fixed(0.01),
                0.045,
                &mut l,
                &Lists::default(),
                stop,
            );
            (out, asked.get())
        };
        let (all, asked) = grow(usize::MAX);
        assert_eq!(all.map(|c| c.len()), Some(64 * 48));
        assert!(asked > 10, "asked {asked} times");
        let (stopped, _) = grow(3);
        assert_eq!(stopped, None);
        assert!(l.stack.is_empty());
    }

    /// A labelling asked for is skipped once a later plane is wanted.
    #[test]
    fn a_superseded_labelling_is_not_made() {
        let (grid, planes) = wall_with_two_planes([20, 30]);
        let (ahead, lists) = (Ahead::default(), Lists::default());
        let thr = Threshold::Fixed(0.01);
        ahead.want(1);
        ahead.label(&grid, 0, &planes[0], &thr, 0.045, &lists, 0);
        assert!(ahead.take_made().is_empty());
        ahead.label(&grid, 1, &planes[1], &thr, 0.045, &lists, 1);
        let made = ahead.take_made();
        assert!(made.len() == 1 && made[0].0 == 1 && !made[0].2.is_empty());
    }

    /// A labelling on speculation is made until RANSAC ends or another
    /// plane is wanted first, and not after; a plane no longer wanted first
    /// may be labelled so for the one that is.
    #[test]
    fn a_speculation_stops_when_ransac_ends_or_another_plane_is_first() {
        let (grid, planes) = wall_with_two_planes([30, 20]);
        let (thr, lists) = (Threshold::Fixed(0.01), Lists::default());
        let mut ahead = Ahead::default();
        let made_for =
            |ahead: &Ahead| -> Vec<usize> { ahead.take_made().into_iter().map(|m| m.0).collect() };
        ahead.want(0);
        ahead.label(&grid, 1, &planes[1], &thr, 0.045, &lists, 0);
        assert_eq!(made_for(&ahead), [1]);
        ahead.want(2);
        ahead.label(&grid, 1, &planes[1], &thr, 0.045, &lists, 0);
        assert!(made_for(&ahead).is_empty(), "plane 2 is wanted first");
        ahead.want(1);
        ahead.label(&grid, 0, &planes[0], &thr, 0.045, &lists, 1);
        assert_eq!(made_for(&ahead), [0], "for plane 1");
        ahead.clear(&lists);
        ahead.finish();
        ahead.label(&grid, 0, &planes[0], &thr, 0.045, &lists, 1);
        assert!(made_for(&ahead).is_empty(), "RANSAC has ended");
        ahead.label(&grid, 1, &planes[1], &thr, 0.045, &lists, 1);
        assert_eq!(made_for(&ahead), [1], "the plane wanted first goes on");
        ahead.clear(&lists);
        ahead.label(&grid, 0, &planes[0], &thr, 0.045, &lists, 1);
        assert_eq!(made_for(&ahead), [0], "a new cloud");
    }

    /// The spread as its definition says: sort, take the 1 % points.
    fn spread_by_sorting(v: &[f64]) -> f64 {
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        let k = s.len() / 100;
        s[s.len() - 1 - k] - s[k]
    }

    proptest! {
        /// Exactly the sorted answer, for short and long vectors, with ties
        /// (values from a few levels), long runs of one value and a few values far out.
        #[test]
        fn tail_spread_is_the_sorted_spread(
            len in 1usize..6000,
            levels in 1u32..4000,
            skew in 0usize..4,
            far in 0usize..4,
            seed in any::<u64>(),
        ) {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut v: Vec<f64> = (0..len)
                .map(|_| rng.gen_range(0..levels) as f64 * 1e-3 - 0.5)
                .collect();
            // A run of equal values.
            for x in v.iter_mut().take(len * skew / 20) {
                *x = -0.0;
            }
            // Values far out, at the ends of the tails the sample bounds.
            for (i, x) in v.iter_mut().rev().take(far).enumerate() {
                *x = if i % 2 == 0 { 1e3 } else { -1e3 } * (i + 1) as f64;
            }
            let want = spread_by_sorting(&v);
            let (mut lo, mut hi) = (Vec::new(), Vec::new());
            let mut w = v.clone();
            prop_assert_eq!(tail_spread(&mut w, &mut lo, &mut hi).to_bits(), want.to_bits());
            // Other ranks: the container fit's 2 % and 98 %, and any pair.
            let mut sorted = v.clone();
            sorted.sort_by(f64::total_cmp);
            let n = len - 1;
            let pick = (seed % len as u64) as usize;
            let pairs = [
                ((n as f64 * 0.02) as usize, (n as f64 * 0.98) as usize),
                (n / 20, n - n / 20),
                (pick.min(n - pick), pick.max(n - pick)),
            ];
            for (r_lo, r_hi) in pairs {
                let mut w = v.clone();
                let (a, b) = tail_ranks(&mut w, r_lo, r_hi, &mut lo, &mut hi);
                prop_assert_eq!(a.to_bits(), sorted[r_lo].to_bits(), "rank {}", r_lo);
                prop_assert_eq!(b.to_bits(), sorted[r_hi].to_bits(), "rank {}", r_hi);
            }
        }
    }
}
