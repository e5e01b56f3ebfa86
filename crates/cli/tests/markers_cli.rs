//! End-to-end tests of `kitpick markers` and `kitpick sim markers`.

mod common;

use common::{assert_bad_input, kitpick, tmp};
use std::path::PathBuf;
use std::process::Output;

fn bad(o: &Output, needle: &str) {
    assert_bad_input(o, &[needle]);
}

fn sample(name: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../markers/tests/data")
        .join(name)
        .to_string_lossy()
        .to_string()
}

#[test]
fn json_with_pose() {
    let img = sample("aruco_6x6_250_23.png");
    let o = kitpick(&[
        "markers",
        "--image",
        &img,
        "--dictionary",
        "aruco_6x6_250",
        "--marker-size",
        "0.05",
        "--intrinsics",
        "600,600,78,78",
        "--json",
    ]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let m = &v["markers"][0];
    assert_eq!(m["id"], 23);
    assert_eq!(m["corners"].as_array().unwrap().len(), 4);
    let z = m["pose"]["position"][2].as_f64().unwrap();
    // 96 px wide at f = 600 px: 0.05 × 600 / 96 ≈ 0.31 m.
    assert!((z - 0.3125).abs() < 0.01, "{z}");
    assert!(
        m["pose"]["ambiguity"].as_f64().is_some()
            && m["pose"]["reprojection_error_px"].as_f64().unwrap() < 1.0
    );
    assert!(v["timing_ms"]["detect"].as_f64().is_some());
}

#[test]
fn summary_and_debug_image() {
    let out = tmp("dbg.png");
    let o = kitpick(&[
        "markers",
        "--image",
        &sample("apriltag_36h11_586.png"),
        "--dictionary",
        "apriltag_36h11",
        "--debug-image",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&o.stdout).contains("id  586"));
    assert!(image::open(&out).is_ok());
}

#[test]
fn bad_input_is_a_one_line_error() {
    let img = sample("aruco_6x6_250_23.png");
    bad(
        &kitpick(&["markers", "--image", &img, "--dictionary", "aruco_9x9_1"]),
        "unknown dictionary",
    );
    bad(
        &kitpick(&[
            "markers",
            "--image",
            "/nonexistent/x.png",
            "--dictionary",
            "aruco_6x6_250",
        ]),
        "x.png",
    );
    let junk = tmp("junk.png");
    std::fs::write(&junk, b"not an image").unwrap();
    bad(
        &kitpick(&[
            "markers",
            "--image",
            junk.to_str().unwrap(),
            "--dictionary",
            "aruco_6x6_250",
        ]),
        "junk.png",
    );
    bad(
        &kitpick(&[
            "markers",
            "--image",
            &img,
            "--dictionary",
            "aruco_6x6_250",
            "--marker-size",
            "0.05",
            "--intrinsics",
            "600,600",
        ]),
        "--intrinsics",
    );
    bad(
        &kitpick(&[
            "markers",
            "--image",
            &img,
            "--dictionary",
            "aruco_6x6_250",
            "--marker-size",
            "-1",
            "--intrinsics",
            "600,600,1,1",
        ]),
        "--marker-size",
    );
    bad(
        &kitpick(&[
            "markers",
            "--image",
            &img,
            "--dictionary",
            "aruco_6x6_250",
            "--marker-size",
            "0.05",
            "--intrinsics",
            "0,600,1,1",
        ]),
        "focal",
    );
    // Size without intrinsics is a usage error.
    assert_eq!(
        kitpick(&[
            "markers",
            "--image",
            &img,
            "--dictionary",
            "aruco_6x6_250",
            "--marker-size",
            "0.05"
        ])
        .status
        .code(),
        Some(2)
    );
}

#[test]
fn synthetic_set_round_trip() {
    let dir = tmp("set");
    let o = kitpick(&[
        "sim",
        "markers",
        "--out",
        dir.to_str().unwrap(),
        "--count",
        "3",
        "--dictionary",
        "apriltag_36h11",
        "--seed",
        "7",
    ]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
    let mut found = 0;
    let mut total = 0;
    for im in truth["images"].as_array().unwrap() {
        let file = dir.join(im["file"].as_str().unwrap());
        let o = kitpick(&[
            "markers",
            "--image",
            file.to_str().unwrap(),
            "--dictionary",
            "apriltag_36h11",
            "--json",
        ]);
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let ids: Vec<u64> = v["markers"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m["id"].as_u64().unwrap())
            .collect();
        for t in im["markers"].as_array().unwrap() {
            total += 1;
            found += ids.contains(&t["id"].as_u64().unwrap()) as usize;
        }
    }
    // Plumbing check (accuracy is measured in kitpick-sim's marker_recall test).
    assert!(total > 0 && found * 2 >= total, "{found}/{total}");
}

#[test]
fn pgm_and_colour_inputs() {
    let grey = image::open(sample("aruco_4x4_50_7.png"))
        .unwrap()
        .to_luma8();
    let pgm = tmp("m.pgm");
    grey.save(&pgm).unwrap();
    let colour = tmp("m.jpg");
    image::DynamicImage::ImageLuma8(grey)
        .to_rgb8()
        .save(&colour)
        .unwrap();
    for f in [pgm, colour] {
        let o = kitpick(&[
            "markers",
            "--image",
            f.to_str().unwrap(),
            "--dictionary",
            "aruco_4x4_50",
            "--json",
        ]);
        assert_eq!(
            o.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["markers"][0]["id"], 7, "{}", f.display());
    }
}
