//! `kitpick eval` as a regression guard: the study's Table I protocol must
//! stay within the localization targets, a small Table II run must keep its
//! success rates, and results must not depend on the number of jobs.

mod common;
use common::{kitpick, tmp};

fn json(args: &[&str]) -> serde_json::Value {
    let o = kitpick(args);
    assert!(
        o.status.code().is_some_and(|c| c <= 1),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("JSON")
}

#[test]
fn table_i_localization_in_the_full_loop_meets_the_targets() {
    let out = tmp("eval-loc");
    let j = json(&[
        "eval",
        "localization",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(j["runs"], 15);
    assert_eq!(j["localized"], 15);
    let t = j["translation_error_mm"]["mean"].as_f64().unwrap();
    let r = j["orientation_error_deg"]["mean"].as_f64().unwrap();
    println!("Table I: {t:.2} mm / {r:.3}°");
    assert!(t <= 3.0 && r <= 0.5, "{t} mm {r}°");
    assert!(out.join("report.html").exists() && out.join("translation_error.svg").exists());
}

#[test]
fn twenty_kits_keep_their_success_rates() {
    let out = tmp("eval-kit");
    let j = json(&[
        "eval",
        "kitting",
        "--kits",
        "20",
        "--seed",
        "100",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    let c = j["container_success_rate"].as_f64().unwrap();
    let k = j["kit_success_rate"].as_f64().unwrap();
    println!(
        "20 kits: containers {c:.3}, kits {k:.3}, failures {}",
        j["failures"]
    );
    assert_eq!(j["containers"], 120);
    assert!(c >= 0.98, "per-container success {c}");
    assert!(k >= 0.9, "per-kit success {k}");
    assert!(
        j["localization"]["translation_error_mm"]["mean"]
            .as_f64()
            .unwrap()
            <= 3.0
    );
    // Every failure is attributed to a step and a reason.
    for (key, _) in j["failures"].as_object().unwrap() {
        assert!(key.contains(':') && !key.starts_with("setup"), "{key}");
    }
    // The safety layer misses nobody inside a metre (by ground truth) and
    // seldom anyone inside the protective distance: these kits had late
    // stops with a person 0.12 m away (0.8 per kit) before the detector took
    // legs cut off by the frame for a person and held people lost between
    // cameras; 0.2 per kit, none nearer than 1.5 m, after.
    let late = j["late_stops_per_kit"].as_f64().unwrap();
    assert!(late <= 0.5, "late stops per kit {late}");
    if let Some(d) = j["nearest_person_in_late_stop_m"].as_f64() {
        assert!(d >= 1.0, "a late stop with a person {d:.2} m away");
    }
}

#[test]
fn results_do_not_depend_on_the_number_of_jobs_nor_on_shards() {
    let args = ["eval", "kitting", "--kits", "2", "--seed", "7", "--json"];
    let one = kitpick(&[&args[..], &["--jobs", "1"]].concat());
    let two = kitpick(&[&args[..], &["--jobs", "2"]].concat());
    assert!(
        one.status.code().is_some_and(|c| c <= 1),
        "{}",
        String::from_utf8_lossy(&one.stderr)
    );
    assert_eq!(
        serde_json::from_slice::<serde_json::Value>(&one.stdout).expect("JSON"),
        serde_json::from_slice::<serde_json::Value>(&two.stdout).expect("JSON")
    );
    // Three shards of two kits (the third has none) merged print what one run prints.
    let dir = tmp("eval-shards");
    std::fs::create_dir_all(&dir).unwrap();
    let mut files = Vec::new();
    for k in 1..=3 {
        let shard = format!("{k}/3");
        let o = kitpick(&[&args[..], &["--shard", &shard]].concat());
        assert!(
            o.status.code().is_some_and(|c| c <= 1),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        let f = dir.join(format!("shard-{k}.json"));
        std::fs::write(&f, &o.stdout).unwrap();
        files.push(f.to_str().unwrap().to_string());
    }
    // In another order than they were run: merging sorts the kits.
    let out = dir.join("report");
    let merged = kitpick(&[
        "eval",
        "merge",
        &files[2],
        &files[0],
        &files[1],
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(merged.status.code(), one.status.code());
    // Byte for byte: the same figures to the last bit, the same keys.
    assert_eq!(
        String::from_utf8_lossy(&merged.stdout),
        String::from_utf8_lossy(&one.stdout)
    );
    assert!(out.join("report.html").exists());
    // A shard missing, or given twice, is bad input (exit 2) naming it.
    let o = kitpick(&["eval", "merge", &files[0], &files[1]]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("shards missing: 3/3"));
    let o = kitpick(&["eval", "merge", &files[0], &files[0], &files[1]]);
    assert_eq!(o.status.code(), Some(2));
    let o = kitpick(&["eval", "kitting", "--kits", "4", "--shard", "4/3"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn a_hard_kit_replays_in_the_demo_and_its_failed_lines_are_shown() {
    let out = tmp("eval-hard");
    let j = json(&[
        "eval",
        "kitting",
        "--world",
        "hard",
        "--kits",
        "1",
        "--seed",
        "1068",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    let placed = j["placed_containers"].as_u64().unwrap();
    println!("hard kit seed 1068: {placed}/6, failures {}", j["failures"]);
    // Line 4 of this kit fails (its pick collides with the rack). If
    // kitpick learns to pick it, take a seed that still fails (the
    // evaluation's report lists them; 1065, this test's seed before, was
    // placed once a trolley read only from afar was placed by its front).
    assert!(placed < 6, "hard kit seed 1068 placed everything");
    // The report shows the failed lines with their pictures and the replay command.
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("replay with kitpick demo --world hard --seed 1068"));
    let figure = html
        .split("<img src=\"")
        .nth(1)
        .and_then(|s| s.split('"').next())
        .expect("a failed line's picture");
    assert!(out.join(figure).exists(), "{figure}");
    // The demo of the same world and seed is the same run.
    let demo = tmp("eval-hard-demo");
    let o = kitpick(&[
        "demo",
        "--world",
        "hard",
        "--seed",
        "1068",
        "--quiet",
        "--out",
        demo.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains(&format!("{placed}/6 containers placed")),
        "{text}"
    );
    // It holds its stops to the ground truth, and lists each late one.
    let late = text
        .lines()
        .filter(|l| l.starts_with("  late stop at "))
        .count();
    assert!(
        text.contains(&format!("{late} late by the simulator's ground truth")),
        "{text}"
    );
    assert_eq!(o.status.code(), Some(1), "an incomplete kit exits 1");
    // An unknown world is bad input.
    let o = kitpick(&["eval", "kitting", "--world", "easy", "--kits", "1"]);
    assert_eq!(o.status.code(), Some(2));
}
