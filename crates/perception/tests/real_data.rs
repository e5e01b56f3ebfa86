//! Real scans from ../shared/data/pointclouds (see its SOURCES.md): they
//! must load and their dominant planes must segment. Skipped, with a notice,
//! when the folder is not there.

use kitpick_cloud::{depth_to_cloud, read_cloud, read_depth_png};
use kitpick_geometry::{PinholeIntrinsics, Vec3};
use kitpick_perception::grid::Grid;
use kitpick_perception::ransac::{find_planes, RansacConfig, Threshold};
use kitpick_perception::{locate, LocateConfig};
use std::path::PathBuf;

fn shared() -> Option<PathBuf> {
    let dir = std::env::var_os("KITPICK_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    let pc = dir.join("pointclouds");
    if pc.is_dir() {
        Some(pc)
    } else {
        println!(
            "notice: {} not found, real-data test skipped (set KITPICK_SHARED_DATA)",
            pc.display()
        );
        None
    }
}

/// Points within `t` of the plane over the whole cloud (PCL's inlier count).
fn band_count(grid: &Grid, n: &Vec3, d: f64, t: f64) -> usize {
    grid.valid
        .iter()
        .filter(|&&i| {
            grid.point(i as usize)
                .is_some_and(|p| (n.dot(&p) + d).abs() < t)
        })
        .count()
}

#[test]
fn pcl_scans_segment_their_dominant_planes() {
    let Some(dir) = shared() else { return };
    // PCL's pcl_sac_segmentation_plane (threshold 1 cm) reference counts from SOURCES.md.
    let reference = [
        ("table_scene_mug_stereo_textured.pcd", 123727usize),
        ("milk_cartoon_all_small_clorox.pcd", 196597),
    ];
    let cfg = RansacConfig {
        threshold: Threshold::Fixed(0.01),
        gravity_snap: None,
        max_planes: 4,
        ..RansacConfig::default()
    };
    for (name, pcl) in reference {
        let cloud = read_cloud(&dir.join("pcl").join(name)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((cloud.width, cloud.height), (640, 480));
        let grid = Grid::from_cloud(&cloud, 1 << 21).unwrap();
        let planes = find_planes(&grid, &cfg, None);
        assert!(!planes.is_empty(), "{name}: no plane");
        let best = planes
            .iter()
            .map(|p| band_count(&grid, &p.plane.normal, p.plane.d, 0.01))
            .max()
            .unwrap();
        // The grid is decimated 2× per axis for a 640×480 cloud: scale the count back.
        let full = best * (cloud.width * cloud.height) / (grid.width * grid.height);
        println!(
            "{name}: largest plane ≈ {full} inliers at 1 cm (PCL 1-plane SAC: {pcl}), {} planes",
            planes.len()
        );
        assert!(
            full as f64 > 0.9 * pcl as f64,
            "{name}: {full} vs PCL {pcl}"
        );
    }
}

#[test]
fn every_shared_cloud_runs_through_locate() {
    let Some(dir) = shared() else { return };
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir.join("pcl"))
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "pcd"))
        .collect();
    files.push(dir.join("open3d_testdata/fragment.pcd"));
    files.sort();
    for f in files {
        let cloud = read_cloud(&f).unwrap_or_else(|e| panic!("{e}"));
        let loc = locate(&cloud, Vec3::new(0.0, -1.0, 0.0), &LocateConfig::default()).unwrap();
        let roles: Vec<String> = loc
            .planes
            .iter()
            .take(4)
            .map(|p| format!("{:?}:{}", p.role, p.inliers))
            .collect();
        println!(
            "{}: {} points ({} finite), {} surfaces [{}], container {}, {:.1} ms",
            f.file_name().unwrap().to_string_lossy(),
            cloud.len(),
            cloud.finite_count(),
            loc.planes.len(),
            roles.join(" "),
            loc.container
                .as_ref()
                .map(|c| format!(
                    "{:.0}×{:.0} mm conf {:.2}",
                    c.width * 1e3,
                    c.height * 1e3,
                    c.confidence
                ))
                .unwrap_or_else(|| format!("none ({})", loc.reason.unwrap_or_default())),
            loc.timing_ms.last().unwrap().1
        );
        assert!(
            !loc.planes.is_empty(),
            "{}: no plane segmented",
            f.display()
        );
    }
}

#[test]
fn tum_depth_png_segments_the_desk() {
    let Some(dir) = shared() else { return };
    let img =
        read_depth_png(&dir.join("open3d_testdata/RGBD/other_formats/TUM_depth.png")).unwrap();
    // TUM RGB-D: 5000 units per metre; Kinect v1 default intrinsics.
    let k = PinholeIntrinsics {
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
        width: img.width,
        height: img.height,
    };
    let cloud = depth_to_cloud(&img, &k, 1.0 / 5000.0);
    assert_eq!(cloud.finite_count(), 248250);
    let loc = locate(&cloud, Vec3::new(0.0, -1.0, 0.0), &LocateConfig::default()).unwrap();
    println!(
        "TUM_depth.png: {} surfaces, largest {:?}",
        loc.planes.len(),
        loc.planes.first().map(|p| (p.role, p.inliers))
    );
    assert!(loc.planes.iter().any(|p| p.inliers > 5000));
}
