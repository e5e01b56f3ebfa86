//! End-to-end tests of `kitpick locate`: outputs, exit codes, and bad input
//! that must give a one-line error (exit 2), never a panic.

use kitpick_cloud::{write_depth_png, write_pcd, write_ply_binary, PcdEncoding, PointCloud};
use kitpick_geometry::Vec3;
use kitpick_sim::{ShelfScene, ShelfSceneConfig};
mod common;

use common::{assert_bad_input, kitpick, stderr, tmp};
use std::path::Path;
use std::process::Output;

fn scene_cloud(seed: u64) -> (ShelfScene, PointCloud) {
    let s = ShelfScene::generate(seed, &ShelfSceneConfig::default());
    let c = s.render().cloud;
    (s, c)
}

fn up_arg(s: &ShelfScene) -> String {
    let u: Vec3 = s.up_in_camera();
    format!("{},{},{}", u.x, u.y, u.z)
}

/// Distance of the JSON grasp position from the scene's true grasp point, metres.
fn grasp_error(o: &Output, s: &ShelfScene) -> f64 {
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    let pos: Vec<f64> = v["container"]["grasp"]["position"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let t = s.t_camera_grasp().translation.vector;
    ((pos[0] - t.x).powi(2) + (pos[1] - t.y).powi(2) + (pos[2] - t.z).powi(2)).sqrt()
}

#[test]
fn demo_json_has_the_documented_shape() {
    let png = tmp("debug.png");
    let o = kitpick(&[
        "locate",
        "--demo",
        "--seed",
        "3",
        "--json",
        "--debug-image",
        png.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    let c = &v["container"];
    assert_eq!(c["grasp"]["position"].as_array().unwrap().len(), 3);
    assert_eq!(c["grasp"]["orientation_xyzw"].as_array().unwrap().len(), 4);
    assert_eq!(c["corners"].as_array().unwrap().len(), 4);
    assert!(c["confidence"].as_f64().unwrap() > 0.0);
    assert!(v["planes"]
        .as_array()
        .unwrap()
        .iter()
        .any(|p| p["role"] == "container_front"));
    assert!(v["timing_ms"]["total"].as_f64().unwrap() > 0.0);
    assert!(v["ground_truth_error"]["translation_mm"].as_f64().unwrap() < 10.0);
    // Corners: top-left is left of top-right and above bottom-left (camera y down).
    let corner = |k: usize, a: usize| c["corners"][k][a].as_f64().unwrap();
    assert!(corner(0, 0) < corner(1, 0));
    assert!(corner(0, 1) < corner(3, 1));
    let img = image::open(&png).expect("debug image written");
    assert!(img.width() > 400 && img.height() >= 400);
}

#[test]
fn every_cloud_format_gives_the_same_answer() {
    let (s, cloud) = scene_cloud(11);
    let up = up_arg(&s);
    let mut positions = Vec::new();
    let files: Vec<(String, Vec<u8>)> = vec![
        ("a.pcd".into(), write_pcd(&cloud, PcdEncoding::Ascii)),
        ("b.pcd".into(), write_pcd(&cloud, PcdEncoding::Binary)),
        (
            "c.pcd".into(),
            write_pcd(&cloud, PcdEncoding::BinaryCompressed),
        ),
        ("d.ply".into(), write_ply_binary(&cloud)),
    ];
    for (name, bytes) in files {
        let p = tmp(&name);
        std::fs::write(&p, bytes).unwrap();
        let o = kitpick(&[
            "locate",
            "--cloud",
            p.to_str().unwrap(),
            "--up",
            &up,
            "--json",
        ]);
        assert_eq!(o.status.code(), Some(0), "{name}: {}", stderr(&o));
        positions.push((name, grasp_error(&o, &s)));
    }
    for (name, err) in &positions {
        let err = *err;
        // The PLY holds only the finite points, unorganized, so it goes through the virtual grid.
        let tol = if name.ends_with(".ply") { 0.02 } else { 0.01 };
        assert!(err < tol, "{name}: {:.1} mm off", err * 1e3);
    }
}

#[test]
fn depth_png_input() {
    let s = ShelfScene::generate(5, &ShelfSceneConfig::default());
    let f = s.render();
    let p = tmp("depth.png");
    write_depth_png(&p, &f.to_depth_image()).unwrap();
    let k = f.intrinsics;
    let intr = format!("{},{},{},{}", k.fx, k.fy, k.cx, k.cy);
    let o = kitpick(&[
        "locate",
        "--depth",
        p.to_str().unwrap(),
        "--intrinsics",
        &intr,
        "--up",
        &up_arg(&s),
        "--json",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let err = grasp_error(&o, &s);
    assert!(err < 0.01, "{:.1} mm (depth quantised to 1 mm)", err * 1e3);
}

#[test]
fn human_summary_without_json() {
    let o = kitpick(&["locate", "--demo", "--seed", "2"]);
    assert_eq!(o.status.code(), Some(0));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("container front found") && out.contains("grasp point"),
        "{out}"
    );
}

#[test]
fn bad_files_are_clear_errors() {
    let empty = tmp("empty.pcd");
    std::fs::write(&empty, b"").unwrap();
    assert_bad_input(
        &kitpick(&["locate", "--cloud", empty.to_str().unwrap()]),
        &["empty.pcd", "empty"],
    );

    let missing = tmp("nope.pcd");
    assert_bad_input(
        &kitpick(&["locate", "--cloud", missing.to_str().unwrap()]),
        &["nope.pcd"],
    );

    let (_, cloud) = scene_cloud(1);
    let bin = write_pcd(&cloud, PcdEncoding::Binary);
    let trunc = tmp("trunc.pcd");
    std::fs::write(&trunc, &bin[..bin.len() / 2]).unwrap();
    assert_bad_input(
        &kitpick(&["locate", "--cloud", trunc.to_str().unwrap()]),
        &["trunc.pcd", "truncated"],
    );

    let comp = write_pcd(&cloud, PcdEncoding::BinaryCompressed);
    let ctrunc = tmp("ctrunc.pcd");
    std::fs::write(&ctrunc, &comp[..comp.len() - 100]).unwrap();
    assert_bad_input(
        &kitpick(&["locate", "--cloud", ctrunc.to_str().unwrap()]),
        &["ctrunc.pcd"],
    );

    let ascii = String::from_utf8(write_pcd(
        &PointCloud::unorganized(vec![[0.1, 0.2, 0.5]; 10]),
        PcdEncoding::Ascii,
    ))
    .unwrap();
    let lie = tmp("lie.pcd");
    std::fs::write(&lie, ascii.replace("POINTS 10", "POINTS 11")).unwrap();
    assert_bad_input(
        &kitpick(&["locate", "--cloud", lie.to_str().unwrap()]),
        &["lie.pcd", "POINTS"],
    );

    let nan = tmp("nan.pcd");
    std::fs::write(
        &nan,
        write_pcd(
            &PointCloud::organized(vec![[f32::NAN, f32::INFINITY, f32::NAN]; 64], 8, 8).unwrap(),
            PcdEncoding::Binary,
        ),
    )
    .unwrap();
    assert_bad_input(
        &kitpick(&["locate", "--cloud", nan.to_str().unwrap()]),
        &["nan.pcd", "no finite points"],
    );

    let junk = tmp("junk.ply");
    std::fs::write(
        &junk,
        b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n",
    )
    .unwrap();
    assert_bad_input(
        &kitpick(&["locate", "--cloud", junk.to_str().unwrap()]),
        &["junk.ply"],
    );

    let grey = tmp("grey.png");
    image::GrayImage::new(8, 8).save(&grey).unwrap();
    assert_bad_input(
        &kitpick(&[
            "locate",
            "--depth",
            grey.to_str().unwrap(),
            "--intrinsics",
            "100,100,4,4",
        ]),
        &["grey.png", "16-bit"],
    );

    let notpng = tmp("text.png");
    std::fs::write(&notpng, b"hello").unwrap();
    assert_bad_input(
        &kitpick(&[
            "locate",
            "--depth",
            notpng.to_str().unwrap(),
            "--intrinsics",
            "100,100,4,4",
        ]),
        &["text.png"],
    );
}

#[test]
fn bad_arguments_are_clear_errors() {
    let o = kitpick(&["locate", "--demo", "--up", "0,0"]);
    assert_bad_input(&o, &["--up"]);
    let o = kitpick(&["locate", "--demo", "--up", "0,0,0"]);
    assert_bad_input(&o, &["up"]);
    let p = tmp("d2.png");
    write_depth_png(
        &p,
        &kitpick_cloud::DepthImage {
            width: 2,
            height: 2,
            data: vec![500; 4],
        },
    )
    .unwrap();
    let o = kitpick(&[
        "locate",
        "--depth",
        p.to_str().unwrap(),
        "--intrinsics",
        "a,b,c,d",
    ]);
    assert_bad_input(&o, &["--intrinsics"]);
    let o = kitpick(&[
        "locate",
        "--depth",
        p.to_str().unwrap(),
        "--intrinsics",
        "-5,100,1,1",
    ]);
    assert_bad_input(&o, &["focal"]);
    // No input at all is a usage error (clap's exit 2).
    assert_eq!(kitpick(&["locate"]).status.code(), Some(2));
}

#[test]
fn tiny_clouds_are_no_container_not_errors() {
    for n in [1usize, 5, 99] {
        let p = tmp(&format!("tiny{n}.pcd"));
        std::fs::write(
            &p,
            write_pcd(
                &PointCloud::unorganized(vec![[0.0, 0.0, 0.5]; n]),
                PcdEncoding::Binary,
            ),
        )
        .unwrap();
        let o = kitpick(&["locate", "--cloud", p.to_str().unwrap(), "--json"]);
        assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert!(v["container"].is_null());
        assert!(v["reason"].as_str().unwrap().contains("usable points"));
    }
}

/// Five million points (an unorganized scan of a wall and a box), read and
/// processed without running out of time or memory.
#[test]
fn five_million_points() {
    let mut pts = Vec::with_capacity(5_000_000);
    let mut state = 12345u64;
    let mut rnd = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    for i in 0..5_000_000 {
        let (x, y) = (rnd() - 0.5, rnd() - 0.5);
        let z = if x.abs() < 0.15 && y.abs() < 0.1 && i % 2 == 0 {
            0.5
        } else {
            0.8
        };
        pts.push([x * z, y * z, z]);
    }
    let p = tmp("big.pcd");
    std::fs::write(
        &p,
        write_pcd(&PointCloud::unorganized(pts), PcdEncoding::Binary),
    )
    .unwrap();
    let o = kitpick(&["locate", "--cloud", p.to_str().unwrap(), "--json"]);
    let code = o.status.code();
    assert!(
        code == Some(0) || code == Some(3),
        "exit {code:?}: {}",
        stderr(&o)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(!v["planes"].as_array().unwrap().is_empty());
    std::fs::remove_file(Path::new(&p)).ok();
}
