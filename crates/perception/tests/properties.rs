//! Property tests: plane recovery on random planes, and `locate` never
//! panicking on arbitrary (including garbage) clouds.

use kitpick_cloud::PointCloud;
use kitpick_geometry::{angle_between, Vec3};
use kitpick_perception::grid::Grid;
use kitpick_perception::ransac::{find_planes, RansacConfig};
use kitpick_perception::{locate, LocateConfig};
use proptest::prelude::*;

/// An organized 80×60 view of the plane n·p + d = 0 (with deterministic noise).
fn plane_cloud(n: Vec3, d: f64, noise: f64) -> PointCloud {
    let (w, h, f) = (80usize, 60usize, 70.0);
    let mut pts = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let ray = Vec3::new((u as f64 - 39.5) / f, (v as f64 - 29.5) / f, 1.0);
            let t = -d / n.dot(&ray);
            let jitter = noise * (((u * 7919 + v * 104729) % 1000) as f64 / 500.0 - 1.0);
            let p = ray * (t + jitter);
            pts.push(if t > 0.0 {
                [p.x as f32, p.y as f32, p.z as f32]
            } else {
                [f32::NAN; 3]
            });
        }
    }
    PointCloud::organized(pts, w, h).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn a_single_plane_is_recovered(tx in -0.5f64..0.5, ty in -0.5f64..0.5, dist in 0.3f64..2.0, noise in 0.0f64..0.002) {
        let n = Vec3::new(tx, ty, -1.0).normalize();
        let cloud = plane_cloud(n, dist, noise);
        let grid = Grid::from_cloud(&cloud, 1 << 20).unwrap();
        let planes = find_planes(&grid, &RansacConfig { gravity_snap: None, ..RansacConfig::default() }, None);
        prop_assert!(!planes.is_empty());
        let p = planes[0].plane;
        prop_assert!(angle_between(&p.normal, &n) < 1f64.to_radians(), "normal {:?} vs {:?}", p.normal, n);
        prop_assert!((p.d - dist).abs() < 0.01);
    }

    #[test]
    fn locate_never_panics(pts in proptest::collection::vec((-3.0f32..3.0, -3.0f32..3.0, -1.0f32..4.0, 0u8..10), 0..400), organized in any::<bool>()) {
        let pts: Vec<[f32; 3]> = pts.into_iter().map(|(x, y, z, k)| match k {
            0 => [f32::NAN, y, z],
            1 => [x, f32::INFINITY, z],
            _ => [x, y, z],
        }).collect();
        let n = pts.len();
        let cloud = if organized && n >= 20 {
            let w = 20;
            PointCloud::organized(pts[..(n / w) * w].to_vec(), w, n / w).unwrap()
        } else {
            PointCloud::unorganized(pts)
        };
        let _ = locate(&cloud, Vec3::new(0.0, -1.0, 0.0), &LocateConfig::default());
    }
}
