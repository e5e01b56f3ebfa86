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
#[derive(Debug, Clone)]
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
/// `up` is gravity-up in the cloud's frame.
pub fn locate(
    cloud: &PointCloud,
    up: Vec3,
    cfg: &LocateConfig,
) -> Result<Localization, LocateError> {
    let t0 = Instant::now();
    let up = up
        .try_normalize(1e-9)
        .filter(|u| u.iter().all(|v| v.is_finite()))
        .ok_or(LocateError::BadUp)?;
    let mut timing = Vec::new();
    let mut lap = {
        let mut last = t0;
        move |name: &'static str, timing: &mut Vec<(&'static str, f64)>| {
            let now = Instant::now();
            timing.push((name, (now - last).as_secs_f64() * 1e3));
            last = now;
        }
    };
    let grid = grid::Grid::from_cloud(cloud, MAX_GRID_CELLS)?;
    lap("grid", &mut timing);
    let empty =
        |reason: String, grid: &grid::Grid, timing: Vec<(&'static str, f64)>| Localization {
            container: None,
            reason: Some(reason),
            planes: Vec::new(),
            timing_ms: timing,
            cell_surface: vec![u32::MAX; grid.pts.len()],
            grid_size: (grid.width, grid.height),
            grid_points: grid.pts.clone(),
        };
    if grid.valid.len() < 100 {
        let mut timing = timing;
        timing.push(("total", t0.elapsed().as_secs_f64() * 1e3));
        return Ok(empty(
            format!(
                "only {} usable points (at least 100 needed)",
                grid.valid.len()
            ),
            &grid,
            timing,
        ));
    }
    let planes = ransac::find_planes(&grid, &cfg.ransac, Some(up));
    lap("ransac", &mut timing);
    let surfaces =
        regions::extract_surfaces(&grid, &planes, &cfg.ransac.threshold, &up, &cfg.surfaces);
    let surfaces = regions::merge_coplanar(&grid, surfaces, &cfg.ransac.threshold, &up);
    lap("surfaces", &mut timing);
    let mut surfaces = regions::grow_fronts(&grid, surfaces, &cfg.ransac.threshold, &up);
    surfaces.sort_by_key(|s| std::cmp::Reverse(s.cells.len()));
    lap("grow", &mut timing);
    let chosen = container::assign_roles(&mut surfaces, &cfg.container, &up);
    // With a registered size: a front cut short is completed, two merged
    // are split, a front no surface holds is looked for above its marker.
    let mut cell_surface = regions::cell_owners(grid.pts.len(), &surfaces);
    let fitted = match &cfg.container.expect {
        Some(hint) => complete::fit_to_hint(
            &grid,
            &mut surfaces,
            &mut cell_surface,
            chosen,
            hint,
            &cfg.ransac.threshold,
            &up,
            cfg.ransac.seed,
        ),
        None => chosen.and_then(|i| {
            container::fit_container(
                &grid,
                &surfaces[i],
                &cell_surface,
                i as u32,
                &cfg.ransac.threshold,
                &up,
            )
            .map(|c| (i, c))
        }),
    };
    let (container, reason) = match fitted {
        Ok((_, c)) => (Some(c), None),
        Err(e) => (None, Some(e)),
    };
    lap("container", &mut timing);
    let planes = surfaces
        .iter()
        .map(|s| PlaneReport {
            normal: s.plane.normal,
            d: s.plane.d,
            inliers: s.cells.len(),
            role: s.role,
            width: s.width,
            height: s.height,
        })
        .collect();
    timing.push(("total", t0.elapsed().as_secs_f64() * 1e3));
    Ok(Localization {
        container,
        reason,
        planes,
        timing_ms: timing,
        cell_surface,
        grid_size: (grid.width, grid.height),
        grid_points: grid.pts,
    })
}
