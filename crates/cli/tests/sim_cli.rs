//! `kitpick sim render` and `kitpick sim scenario` end to end: the renders
//! feed `kitpick locate` and `kitpick markers`, and bad scenario files are
//! reported with their line.

mod common;
use common::{assert_bad_input, kitpick, tmp};

fn json(o: &std::process::Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("JSON on stdout")
}

#[test]
fn render_writes_views_that_kitpick_itself_can_read() {
    let out = tmp("render");
    let o = kitpick(&[
        "sim",
        "render",
        "--seed",
        "4",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let world: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("world.json")).unwrap()).unwrap();
    assert_eq!(world["containers"].as_array().unwrap().len(), 6);

    // The aligned view of row 2, column 3: locate on its PCD, compare with the truth.
    let dir = out.join("rack_R1_r2c3");
    let view: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("view.json")).unwrap()).unwrap();
    let cam = view["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "hand_depth")
        .unwrap();
    let up: Vec<String> = cam["up_in_camera"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.to_string())
        .collect();
    let loc = json(&kitpick(&[
        "locate",
        "--cloud",
        dir.join("hand_depth.pcd").to_str().unwrap(),
        "--up",
        &up.join(","),
        "--json",
    ]));
    let est = &loc["container"]["grasp"]["position"];
    let truth = &cam["target"]["t_camera_grasp"]["position"];
    let err: f64 = (0..3)
        .map(|i| (est[i].as_f64().unwrap() - truth[i].as_f64().unwrap()).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(err < 0.006, "grasp error {:.1} mm", err * 1e3);
    // The same frame as a 16-bit depth PNG with intrinsics.
    let k = &cam["intrinsics"];
    let kk = format!("{},{},{},{}", k["fx"], k["fy"], k["cx"], k["cy"]);
    let loc2 = json(&kitpick(&[
        "locate",
        "--depth",
        dir.join("hand_depth.png").to_str().unwrap(),
        "--intrinsics",
        &kk,
        "--up",
        &up.join(","),
        "--json",
    ]));
    assert!(loc2["container"].is_object());

    // The overview: every shelf-location marker is read from the hand image.
    let dir = out.join("rack_R1_overview");
    let m = json(&kitpick(&[
        "markers",
        "--image",
        dir.join("hand_grey.png").to_str().unwrap(),
        "--dictionary",
        "aruco_4x4_50",
        "--json",
    ]));
    let mut ids: Vec<u64> = m["markers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["id"].as_u64().unwrap())
        .collect();
    ids.sort();
    assert_eq!(ids, vec![1, 2, 3, 4, 5, 6]);
    for name in [
        "frontleft_grey.png",
        "frontleft_depth.png",
        "frontleft_depth.pcd",
        "back_grey_labels.png",
        "hand_depth.pcd",
    ] {
        assert!(dir.join(name).exists(), "{name}");
    }
}

#[test]
fn the_default_scenario_prints_and_checks() {
    let o = kitpick(&["sim", "scenario", "--print-default"]);
    assert!(o.status.success());
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(text.contains("[[racks]]") && text.contains("[trolley]"));
    let p = tmp("default.toml");
    std::fs::write(&p, &text).unwrap();
    let o = kitpick(&["sim", "scenario", "--check", p.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("6 containers"));
}

#[test]
fn bad_scenarios_name_the_line() {
    let text = String::from_utf8(kitpick(&["sim", "scenario", "--print-default"]).stdout).unwrap();
    let line_of = |needle: &str| text.lines().position(|l| l.starts_with(needle)).unwrap() + 1;
    let cases = [
        (
            text.replace("columns = 3\n", "columns = [3]\n"),
            format!("line {}", line_of("columns = 3")),
        ),
        (
            text.replace("speed = 1.2", "speed = -1.0"),
            "walking speed".to_string(),
        ),
        (
            text.replace("row = 2\ncolumn = 3", "row = 2\ncolumn = 2"),
            "already holds".to_string(),
        ),
        (text.replace("[trolley]", "[trolly]"), "trolly".to_string()),
        ("this is not toml".to_string(), "line 1".to_string()),
    ];
    for (i, (bad, needle)) in cases.iter().enumerate() {
        let p = tmp(&format!("bad{i}.toml"));
        std::fs::write(&p, bad).unwrap();
        let o = kitpick(&[
            "sim",
            "render",
            "--scenario",
            p.to_str().unwrap(),
            "--out",
            tmp("never").to_str().unwrap(),
        ]);
        assert_bad_input(&o, &[needle, p.to_str().unwrap()]);
        let o = kitpick(&["sim", "scenario", "--check", p.to_str().unwrap()]);
        assert_bad_input(&o, &[needle]);
    }
    let o = kitpick(&[
        "sim",
        "render",
        "--scenario",
        "/no/such/file.toml",
        "--out",
        tmp("never").to_str().unwrap(),
    ]);
    assert_bad_input(&o, &["/no/such/file.toml"]);
}
