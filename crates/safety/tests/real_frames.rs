//! The depth person detector on real depth frames that hold no person
//! (../shared/data/pointclouds, see its SOURCES.md): an office, a corridor,
//! a basement, boxes and bottles on floors, seen by Kinect-type and stereo
//! cameras. With no site map every object in them is unmapped, so what the
//! detector calls a person here is what a robot would stop for beside an
//! unmapped object. The rule that takes a cluster from 0.3 m tall for a
//! person when the frame does not show what is above it (a close person's
//! legs at a body camera's edge) may add such stops only where the frame's
//! edge cuts an object off, never for an object the frame shows whole with
//! a hole or a nearer surface above it. (Dropping the frame's check from the
//! rule adds 36 persons to the 67 of the rule before on these 81 views, 7 of
//! them inside the frame; with it, 11, all at the edge.) Skipped, with a
//! notice, when the folder is not there.

use kitpick_cloud::{depth_to_cloud, read_cloud, read_depth_png, DepthImage, PointCloud};
use kitpick_geometry::{pose_from_axes, PinholeIntrinsics, Vec3};
use kitpick_perception::grid::Grid;
use kitpick_perception::ransac::{find_planes, RansacConfig, Threshold};
use kitpick_robot::DepthFrame;
use kitpick_safety::{DepthPersonDetector, PersonDetector, SceneContext};
use std::path::{Path, PathBuf};

fn shared() -> Option<PathBuf> {
    let dir = std::env::var_os("KITPICK_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    let pc = dir.join("pointclouds");
    if pc.is_dir() {
        Some(pc)
    } else {
        println!(
            "notice: {} not found, real-frame test skipped (set KITPICK_SHARED_DATA)",
            pc.display()
        );
        None
    }
}

/// The PrimeSense default intrinsics (SOURCES.md's camera_primesense.json),
/// which Open3D also uses for the TUM, SUN and NYU frames.
fn primesense() -> PinholeIntrinsics {
    PinholeIntrinsics {
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
        width: 640,
        height: 480,
    }
}

/// NYU Depth v2's PGM: P5, maxval 65535, little-endian samples of raw
/// Kinect disparity (2047 = none), turned into metres as Open3D does.
fn read_nyu(path: &Path) -> PointCloud {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    // The header: four whitespace-separated fields, then one whitespace byte.
    let (mut fields, mut at) = (Vec::new(), 0);
    while fields.len() < 4 {
        while bytes[at].is_ascii_whitespace() {
            at += 1;
        }
        let start = at;
        while !bytes[at].is_ascii_whitespace() {
            at += 1;
        }
        fields.push(String::from_utf8_lossy(&bytes[start..at]).into_owned());
    }
    at += 1;
    assert_eq!(fields[0], "P5", "{}", path.display());
    let (w, h): (usize, usize) = (fields[1].parse().unwrap(), fields[2].parse().unwrap());
    let data = bytes[at..at + 2 * w * h]
        .chunks_exact(2)
        .map(|b| {
            let disparity = u16::from_le_bytes([b[0], b[1]]) as f64;
            if disparity >= 2047.0 {
                0
            } else {
                // In 0.1 mm, so the cloud keeps the depth's resolution.
                (351.3 / (1092.5 - disparity) * 1e4).round() as u16
            }
        })
        .collect();
    let img = DepthImage {
        width: w as u32,
        height: h as u32,
        data,
    };
    depth_to_cloud(&img, &primesense(), 1e-4)
}

/// The person-free real frames with a camera (not a fused fragment, not the
/// rendered Redwood frames): name and organized cloud in the optical frame.
fn frames(dir: &Path) -> Vec<(String, PointCloud)> {
    let mut out = Vec::new();
    for name in [
        "office1.pcd",
        "milk_cartoon_all_small_clorox.pcd",
        "frame_20121214T142255.814212.pcd",
        "frame_20121214T142256.068683.pcd",
        "frame_20121214T142256.332395.pcd",
        "table_scene_mug_stereo_textured.pcd",
    ] {
        let cloud = read_cloud(&dir.join("pcl").join(name)).unwrap_or_else(|e| panic!("{e}"));
        out.push((name.to_string(), cloud));
    }
    let rgbd = dir.join("open3d_testdata/RGBD/other_formats");
    let tum = read_depth_png(&rgbd.join("TUM_depth.png")).unwrap_or_else(|e| panic!("{e}"));
    out.push((
        "TUM_depth.png".into(),
        depth_to_cloud(&tum, &primesense(), 1.0 / 5000.0),
    ));
    let mut sun = read_depth_png(&rgbd.join("SUN_depth.png")).unwrap_or_else(|e| panic!("{e}"));
    for d in &mut sun.data {
        *d = d.rotate_right(3);
    }
    out.push((
        "SUN_depth.png".into(),
        depth_to_cloud(&sun, &primesense(), 1e-3),
    ));
    out.push((
        "NYU_depth.pgm".into(),
        read_nyu(&rgbd.join("NYU_depth.pgm")),
    ));
    out
}

/// The floor: the plane RANSAC finds with its normal within 50° of the
/// camera's up (−y) and farthest below the camera, as (unit normal pointing
/// up, camera height). None when no such plane holds 3 % of the points.
fn floor(cloud: &PointCloud) -> Option<(Vec3, f64)> {
    let grid = Grid::from_cloud(cloud, 1 << 21).expect("finite points");
    let cfg = RansacConfig {
        threshold: Threshold::Fixed(0.02),
        gravity_snap: None,
        max_planes: 8,
        min_fraction: 0.03,
        ..RansacConfig::default()
    };
    let up = Vec3::new(0.0, -1.0, 0.0);
    find_planes(&grid, &cfg, None)
        .into_iter()
        .filter_map(|p| {
            let (n, d) = if p.plane.normal.dot(&up) >= 0.0 {
                (p.plane.normal, p.plane.d)
            } else {
                (-p.plane.normal, -p.plane.d)
            };
            // The camera (the origin) lies above the plane by d.
            (n.dot(&up) > 50f64.to_radians().cos() && d > 0.2).then_some((n, d))
        })
        .max_by(|a, b| a.1.total_cmp(&b.1))
}

/// Part of a frame: `width` × `height` pixels from column `left` and row
/// `top` on (what a camera with the same centre and a narrower view sees).
struct View {
    left: usize,
    top: usize,
    width: usize,
    height: usize,
}

/// `view` of `cloud` as a body camera's safety frame: sampled every `step`
/// pixels per axis (as a driver decimates), with the base on the floor
/// `camera_height` below the camera, its x axis the optical axis's heading.
fn safety_frame(
    cloud: &PointCloud,
    view: &View,
    up: Vec3,
    camera_height: f64,
    step: usize,
) -> DepthFrame {
    let (w, h) = (view.width / step, view.height / step);
    let mut points = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            points.push(cloud.points[(view.top + v * step) * cloud.width + view.left + u * step]);
        }
    }
    let k = primesense();
    let s = step as f64;
    let intrinsics = PinholeIntrinsics {
        fx: k.fx / s,
        fy: k.fy / s,
        cx: (k.cx - view.left as f64) / s,
        cy: (k.cy - view.top as f64) / s,
        width: w as u32,
        height: h as u32,
    };
    // The base in the optical frame: z up, x the optical axis on the floor,
    // its origin on the floor below the camera.
    let z = up;
    let x = (Vec3::z() - z * z.dot(&Vec3::z())).normalize();
    let t_camera_base = pose_from_axes(x, z.cross(&x), z, -z * camera_height);
    DepthFrame {
        cloud: PointCloud::organized(points, w, h).expect("w × h points"),
        intrinsics,
        t_base_camera: t_camera_base.inverse(),
        stamp: 0.0,
    }
}

/// The rows and columns of `frame` that hold any depth: (first row, last
/// row, first column, last column). A Kinect's frame has empty borders.
fn measured_extent(frame: &DepthFrame) -> (usize, usize, usize, usize) {
    let w = frame.cloud.width;
    let (mut r0, mut r1, mut c0, mut c1) = (usize::MAX, 0, usize::MAX, 0);
    for (i, p) in frame.cloud.points.iter().enumerate() {
        if p[2].is_finite() {
            let (u, v) = (i % w, i / w);
            (r0, r1, c0, c1) = (r0.min(v), r1.max(v), c0.min(u), c1.max(u));
        }
    }
    (r0, r1, c0, c1)
}

#[test]
fn the_cut_off_rule_adds_a_person_only_where_the_frame_cuts_an_object_off() {
    let Some(dir) = shared() else { return };
    // Spot's body depth decimated 4× for the safety check: 106 columns over
    // 86°, so about 57 px of focal length; the Kinect's 525 sampled every
    // 9th pixel comes closest (58 px).
    let step = 9;
    let new = DepthPersonDetector::default();
    let old = DepthPersonDetector {
        min_cut_off_height: f64::INFINITY,
        ..DepthPersonDetector::default()
    };
    let ctx = SceneContext::default();
    // The whole frame, and narrower views whose edges cut through the scene.
    let mut views = Vec::new();
    for top in [0, 120, 240] {
        for (left, width) in [(0, 640), (0, 426), (214, 426)] {
            views.push(View {
                left,
                top,
                width,
                height: 480 - top,
            });
        }
    }
    let (mut frames_used, mut views_used, mut found_old, mut extra) = (0, 0, 0, Vec::new());
    for (name, cloud) in frames(&dir) {
        let Some((up, height)) = floor(&cloud) else {
            println!("{name}: no floor in view, left out");
            continue;
        };
        frames_used += 1;
        println!(
            "{name}: camera {height:.2} m above the floor, tilted {:.0}°",
            up.angle(&Vec3::new(0.0, -1.0, 0.0)).to_degrees()
        );
        for view in &views {
            let frame = safety_frame(&cloud, view, up, height, step);
            let (r0, r1, c0, c1) = measured_extent(&frame);
            if r0 > r1 {
                continue;
            }
            views_used += 1;
            let a = old.clone().detect(None, &frame, &ctx);
            let b = new.clone().detect(None, &frame, &ctx);
            found_old += a.len();
            // Every person the rule before found is still found.
            for d in &a {
                assert!(
                    b.contains(d),
                    "{name} {:?}: lost {d:?}",
                    (view.left, view.top)
                );
            }
            for d in b.iter().filter(|d| !a.contains(d)) {
                let [u0, v0, u1, v1] = d.bbox.map(|x| x as usize);
                let at_edge = v0 <= r0 + 1 || v1 + 1 >= r1 || u0 <= c0 + 1 || u1 + 1 >= c1;
                println!(
                    "  view from ({}, {}): a person by the cut-off rule at {:.2} m, box {:?}{}",
                    view.left,
                    view.top,
                    d.distance.unwrap_or(f64::NAN),
                    d.bbox,
                    if at_edge { "" } else { " (inside the frame)" }
                );
                extra.push((name.clone(), at_edge));
            }
        }
    }
    let inside = extra.iter().filter(|e| !e.1).count();
    println!(
        "{frames_used} frames with a floor, {views_used} views: {found_old} persons by the rule \
         before, {} more with the cut-off rule ({inside} not at the frame's edge)",
        extra.len()
    );
    assert!(frames_used >= 8, "only {frames_used} frames show a floor");
    assert_eq!(
        inside, 0,
        "the cut-off rule fired inside the frame: {extra:?}"
    );
}
