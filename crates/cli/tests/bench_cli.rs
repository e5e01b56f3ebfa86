//! End-to-end tests of `kitpick bench` (the output's shape, not its timings).

mod common;

use common::{assert_bad_input, kitpick, tmp};

fn json_of(args: &[&str]) -> serde_json::Value {
    let o = kitpick(args);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("one JSON object")
}

#[test]
fn bench_locate_on_the_simulator() {
    let v = json_of(&[
        "bench",
        "locate",
        "--source",
        "sim",
        "--count",
        "1",
        "--repeat",
        "1",
        "--threads",
        "1",
        "--json",
    ]);
    assert_eq!(v["benchmark"], "locate");
    let groups = v["groups"].as_array().unwrap();
    let names: Vec<&str> = groups
        .iter()
        .map(|g| g["group"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["sim ToF 224x171", "sim ToF unorganized", "sim VGA 640x480"]
    );
    for g in groups {
        assert_eq!(g["threads"], 1);
        assert_eq!(g["clouds"], 1);
        assert!(g["total"]["median_ms"].as_f64().unwrap() > 0.0);
        let stages: Vec<&str> = g["stages"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s[0].as_str().unwrap())
            .collect();
        assert_eq!(stages.first(), Some(&"grid"), "{stages:?}");
        assert_eq!(stages.last(), Some(&"total"), "{stages:?}");
        assert_eq!(g["with_truth"], 1);
        // A simulated scene's container is found to within a few centimetres.
        assert!(g["median_error_mm"].as_f64().unwrap() < 30.0, "{g}");
    }
    // The table names every stage and both thread counts by default.
    let o = kitpick(&["bench", "locate", "--count", "1", "--repeat", "1"]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0));
    assert!(
        text.contains("ransac") && text.contains("surfaces"),
        "{text}"
    );
    assert!(text.lines().count() >= 4, "{text}");
}

#[test]
fn bench_markers_on_a_file_and_the_simulator() {
    let img = format!(
        "{}/../markers/tests/data/aruco_6x6_250_23.png",
        env!("CARGO_MANIFEST_DIR")
    );
    let v = json_of(&[
        "bench",
        "markers",
        "--source",
        &img,
        "sim",
        "--count",
        "1",
        "--repeat",
        "1",
        "--threads",
        "2",
        "--json",
    ]);
    let groups = v["groups"].as_array().unwrap();
    assert_eq!(groups.len(), 3);
    // A file has no reference: markers counted, no recall.
    assert_eq!(groups[0]["detected"], 1);
    assert!(groups[0]["recall"].is_null());
    for g in &groups[1..] {
        assert_eq!(g["threads"], 2);
        assert_eq!(g["images"], 5);
        assert!(g["recall"].as_f64().unwrap() > 0.5, "{g}");
        assert!(g["corner_rms_px"].as_f64().unwrap() < 1.0, "{g}");
    }
}

#[test]
fn bench_bad_input() {
    let missing = tmp("no-such.pcd");
    let o = kitpick(&["bench", "locate", "--source", missing.to_str().unwrap()]);
    assert_bad_input(&o, &["no-such.pcd"]);
    let o = kitpick(&[
        "bench",
        "markers",
        "--source",
        "x.png",
        "--dictionary",
        "nope",
    ]);
    assert_bad_input(&o, &["nope"]);
    let o = kitpick(&["bench", "locate", "--threads", "0"]);
    assert_eq!(o.status.code(), Some(2));
    for w in ["61", "-1", "soon"] {
        let o = kitpick(&["bench", "locate", &format!("--warmup={w}")]);
        assert_eq!(o.status.code(), Some(2), "--warmup {w}");
        assert!(String::from_utf8_lossy(&o.stderr).contains("--warmup"));
    }
}

#[test]
fn bench_warms_up_for_as_long_as_asked() {
    // One cloud, timed once: well under a second without the warm-up.
    let cloud = tmp("warmup.pcd");
    let o = kitpick(&["locate", "--demo", "--save-cloud", cloud.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0));
    let cloud = cloud.to_str().unwrap();
    let args = [
        "bench",
        "locate",
        "--source",
        cloud,
        "--repeat",
        "1",
        "--threads",
        "1",
    ];
    let t = std::time::Instant::now();
    let v = json_of(&[&args[..], &["--warmup", "3", "--json"]].concat());
    assert!(t.elapsed().as_secs_f64() >= 3.0, "{:?}", t.elapsed());
    assert_eq!(v["groups"][0]["found"], 1);
}
