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
}

#[test]
fn results_do_not_depend_on_the_number_of_jobs() {
    let strip = |mut v: serde_json::Value| {
        v.as_object_mut().unwrap().remove("wall_time_s");
        v
    };
    let a = strip(json(&[
        "eval", "kitting", "--kits", "2", "--seed", "7", "--jobs", "1", "--json",
    ]));
    let b = strip(json(&[
        "eval", "kitting", "--kits", "2", "--seed", "7", "--jobs", "2", "--json",
    ]));
    assert_eq!(a, b);
}
