//! Container localization from a hand depth camera's point cloud — the
//! study's pipeline, made robust where it failed (segmentation):
//!
//! 1. lay the cloud out as an image grid ([`grid`]);
//! 2. iterative RANSAC planes with inlier removal, refined by least squares ([`ransac`]);
//! 3. every pixel to its best plane, the k-NN (grid-neighbour) filter,
//!    connected surfaces per plane, strap filling and neck splitting ([`regions`]);
//! 4. roles: horizontal planes dropped, the nearest vertical band is the
//!    shelf front (with all its pieces), the largest, nearest front centred in
//!    the view is the container front ([`container`]);
//! 5. the front in 2-D: bounding box and convex hull (the study's corners),
//!    then straight edge lines fitted to sub-pixel edge samples; the grasp point
//!    is the middle of the top edge, oriented along the plane normal.
//!
//! Input clouds are in the camera optical frame (x right, y down, z forward).

mod complete;
pub mod container;
pub mod debug;
pub mod front;
pub mod grid;
pub mod hull;
mod pool;
pub mod ransac;
pub mod regions;

pub use container::{ContainerConfig, ContainerEstimate, Front2d, FrontHint};
pub use front::{fit_vertical_front, FrontError, FrontFit, FrontPrior};
pub use ransac::{RansacConfig, Threshold};
pub use regions::{Role, SurfaceConfig};

use kitpick_cloud::PointCloud;
use kitpick_geometry::Vec3;
use std::time::Instant;

/// Why the cloud cannot be processed at all (bad input, not "no container").
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LocateError {
    /// Nothing finite in the cloud.
    #[error("the cloud has no finite points ({total} stored, all NaN/inf or empty)")]
    NoFinitePoints {
        /// Points stored.
        total: usize,
    },
    /// The gravity direction is unusable.
    #[error("the up vector must be finite and non-zero")]
    BadUp,
}

/// All settings of [`locate`].
#[derive(Debug, Clone, Default)]
pub struct LocateConfig {
    /// Plane search.
    pub ransac: RansacConfig,
    /// Surface extraction.
    pub surfaces: SurfaceConfig,
    /// Roles and corners.
    pub container: ContainerConfig,
}

/// A plane (surface) in the result.
#[derive(Debug, Clone)]
pub struct PlaneReport {
    /// Unit normal, towards the camera.
    pub normal: Vec3,
    /// Offset: `normal · p + d = 0`.
    pub d: f64,
    /// Points on it.
    pub inliers: usize,
    /// Its role.
    pub role: Role,
    /// Extent along the gravity-horizontal in-plane axis, metres.
    pub width: f64,
    /// Extent along the in-plane up axis, metres.
    pub height: f64,
}

/// The result of [`locate`].
#[derive(Debug, Clone, Default)]
pub struct Localization {
    /// The container front, if found.
    pub container: Option<ContainerEstimate>,
    /// Why there is no container (when `container` is `None`).
    pub reason: Option<String>,
    /// The surfaces, largest first.
    pub planes: Vec<PlaneReport>,
    /// Stage timings, milliseconds, in pipeline order, ending with "total".
    pub timing_ms: Vec<(&'static str, f64)>,
    /// Per grid cell the index into `planes` of its surface (`u32::MAX` = none), for pictures.
    pub cell_surface: Vec<u32>,
    /// The grid's width and height.
    pub grid_size: (usize, usize),
    /// Grid points (camera frame; NaN = none), for pictures.
    pub grid_points: Vec<[f32; 3]>,
}

/// Unorganized clouds are laid out on at most this many cells.
const MAX_GRID_CELLS: usize = 1_500_000;

/// Finds the container front and its grasp pose in `cloud`.
/// `up` is gravity-up in the cloud's frame. One call with buffers of its
/// own: a [`Locator`] keeps them for the next cloud.
pub fn locate(
    cloud: &PointCloud,
    up: Vec3,
    cfg: &LocateConfig,
) -> Result<Localization, LocateError> {
    let mut out = Localization::default();
    run_on_pool(&mut Workspace::default(), &mut out, cloud, up, cfg)?;
    Ok(out)
}

/// [`locate`] for a stream of clouds: the grid, the per-cell buffers of
/// every stage, the surfaces' cell lists and the result's arrays are kept
/// and reused (like `MarkerDetector` for images). A call on a cloud like the
/// last (the same size, a scene alike) allocates nothing on one rayon
/// thread; on more, only rayon's records of the jobs that run beside each
/// other (about 25–35 a call, depending on which thread takes which job).
/// A cloud that needs more than the last grows the kept lists once; the
/// Locator keeps as many lists as the last eight calls had in use at once.
/// The registered size's alternatives (tried only when the first choice
/// misfits it) are made anew each time.
#[derive(Default)]
pub struct Locator {
    work: Workspace,
    last: Localization,
}

impl Locator {
    /// A locator with empty buffers (sized by the first cloud).
    pub fn new() -> Self {
        Self::default()
    }

    /// [`locate`] on `cloud`: the result stays here until the next call.
    pub fn locate(
        &mut self,
        cloud: &PointCloud,
        up: Vec3,
        cfg: &LocateConfig,
    ) -> Result<&Localization, LocateError> {
        run_on_pool(&mut self.work, &mut self.last, cloud, up, cfg)?;
        Ok(&self.last)
    }
}

/// [`run`] on a thread of rayon's pool when called from outside it with
/// more than one thread. Called from outside, every stage that runs in
/// parallel hands its work to the pool and waits to be woken, and the
/// pool's threads fall asleep while this thread works alone between the
/// stages: on a 2-core VM every third call took 2–3 ms longer, waiting for
/// a thread to wake. On a thread of the pool only the stages' second
/// halves are handed over, and one thread is awake throughout. The time
/// reported includes the hand-over.
fn run_on_pool(
    work: &mut Workspace,
    out: &mut Localization,
    cloud: &PointCloud,
    up: Vec3,
    cfg: &LocateConfig,
) -> Result<(), LocateError> {
    let t0 = Instant::now();
    if rayon::current_thread_index().is_none() && rayon::current_num_threads() > 1 {
        rayon::scope(|_| run(work, out, cloud, up, cfg, t0))
    } else {
        run(work, out, cloud, up, cfg, t0)
    }
}

/// The buffers of every stage.
#[derive(Default)]
struct Workspace {
    grid: grid::Grid,
    ransac: ransac::Buffers,
    regions: regions::Buffers,
}

/// The pipeline, into `out` (its arrays reused), timed from `t0`.
fn run(
    work: &mut Workspace,
    out: &mut Localization,
    cloud: &PointCloud,
    up: Vec3,
    cfg: &LocateConfig,
    t0: Instant,
) -> Result<(), LocateError> {
    let up = up
        .try_normalize(1e-9)
        .filter(|u| u.iter().all(|v| v.is_finite()))
        .ok_or(LocateError::BadUp)?;
    let mut timing = std::mem::take(&mut out.timing_ms);
    timing.clear();
    let mut lap = {
        let mut last = t0;
        move |name: &'static str, timing: &mut Vec<(&'static str, f64)>| {
            let now = Instant::now();
            timing.push((name, (now - last).as_secs_f64() * 1e3));
            last = now;
        }
    };
    let grid = &mut work.grid;
    grid.lay_out(cloud, MAX_GRID_CELLS)?;
    lap("grid", &mut timing);
    // The result takes the grid's points (the grid takes the result's old
    // buffer for the next cloud), and its per-cell owners.
    let finish = |out: &mut Localization,
                  grid: &mut grid::Grid,
                  container: Option<ContainerEstimate>,
                  reason: Option<String>,
                  mut timing: Vec<(&'static str, f64)>| {
        timing.push(("total", t0.elapsed().as_secs_f64() * 1e3));
        out.container = container;
        out.reason = reason;
        out.timing_ms = timing;
        out.grid_size = (grid.width, grid.height);
        grid.swap_points(&mut out.grid_points);
    };
    if grid.valid.len() < 100 {
        out.planes.clear();
        out.cell_surface.clear();
        out.cell_surface.resize(grid.pts.len(), u32::MAX);
        let reason = format!(
            "only {} usable points (at least 100 needed)",
            grid.valid.len()
        );
        finish(out, grid, None, Some(reason), timing);
        return Ok(());
    }
    let grid = &*grid;
    let thr = &cfg.ransac.threshold;
    let (b, ransac) = (&mut work.regions, &mut work.ransac);
    let (planes, surfaces) = if rayon::current_num_threads() > 1 {
        // RANSAC, labelling and splits overlap (see `regions::Ahead`).
        regions::find_and_extract(
            grid,
            thr,
            &up,
            &cfg.surfaces,
            b,
            |found| ransac::find_planes_with(grid, &cfg.ransac, Some(up), ransac, found),
            || lap("ransac", &mut timing),
        )
    } else {
        let planes = ransac::find_planes_with(grid, &cfg.ransac, Some(up), ransac, |_, _| {});
        lap("ransac", &mut timing);
        let surfaces = regions::extract_surfaces_with(grid, &planes, thr, &up, &cfg.surfaces, b);
        (planes, surfaces)
    };
    let surfaces = regions::merge_coplanar_with(grid, surfaces, thr, &up, b);
    lap("surfaces", &mut timing);
    let min_points = cfg.surfaces.min_points;
    let mut surfaces = regions::grow_fronts_with(grid, surfaces, thr, &up, min_points, b);
    surfaces.sort_by_key(|s| std::cmp::Reverse(s.cells.len()));
    lap("grow", &mut timing);
    let chosen = container::assign_roles(&mut surfaces, &cfg.container, &up);
    // With a registered size: a front cut short is completed, two merged
    // are split, a front no surface holds is looked for above its marker.
    let cell_surface = &mut out.cell_surface;
    regions::cell_owners_into(cell_surface, grid.pts.len(), &surfaces);
    // The last result's lists become this one's.
    let spare = out.container.take().map(|c| c.front2d);
    let fitted = match &cfg.container.expect {
        Some(hint) => complete::fit_to_hint(
            grid,
            &mut surfaces,
            cell_surface,
            chosen,
            hint,
            thr,
            &up,
            cfg.ransac.seed,
            spare,
        ),
        None => chosen.and_then(|i| {
            let s = &surfaces[i];
            container::fit_container_reusing(grid, s, cell_surface, i as u32, thr, &up, spare)
                .map(|c| (i, c))
        }),
    };
    let (container, reason) = match fitted {
        Ok((_, c)) => (Some(c), None),
        Err(e) => (None, Some(e)),
    };
    lap("container", &mut timing);
    out.planes.clear();
    out.planes.extend(surfaces.iter().map(|s| PlaneReport {
        normal: s.plane.normal,
        d: s.plane.d,
        inliers: s.cells.len(),
        role: s.role,
        width: s.width,
        height: s.height,
    }));
    // Their lists are kept for the next cloud.
    b.kept.give_surfaces(surfaces);
    b.kept.trim();
    ransac.keep(planes);
    finish(out, &mut work.grid, container, reason, timing);
    Ok(())
}
