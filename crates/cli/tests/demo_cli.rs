//! `kitpick demo`, `kitpick run` and `kitpick journal` end to end: a whole
//! simulated kit, the injected faults of the mission issue, orders that must
//! be refused before the robot moves, tampering, and kill -9 at random points
//! followed by `--resume`.

mod common;
use common::{assert_bad_input, kitpick, tmp};
use std::process::{Command, Stdio};

fn records(journal: &std::path::Path) -> Vec<serde_json::Value> {
    let o = kitpick(&["journal", "show", journal.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn count(recs: &[serde_json::Value], f: impl Fn(&serde_json::Value) -> bool) -> usize {
    recs.iter().filter(|r| f(r)).count()
}

fn step_ok(r: &serde_json::Value, step: &str) -> bool {
    r["kind"] == "step" && r["payload"]["step"] == step && r["payload"]["ok"] == true
}

#[test]
fn the_demo_kit_completes_with_a_verified_journal_and_a_report() {
    let out = tmp("demo");
    let o = kitpick(&[
        "demo",
        "--seed",
        "3",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let j = out.join("journal.sqlite");
    let v = kitpick(&["journal", "verify", j.to_str().unwrap()]);
    assert!(v.status.success(), "{}", String::from_utf8_lossy(&v.stderr));
    let recs = records(&j);
    assert_eq!(
        count(&recs, |r| r["kind"] == "line_outcome"
            && r["payload"]["ok"] == true),
        6
    );
    for line in 1..=6 {
        assert_eq!(
            count(&recs, |r| r["line"] == line && step_ok(r, "pick")),
            1,
            "line {line} picked once"
        );
    }
    // Every record carries time, robot and a chained hash; localization errors are recorded.
    assert!(recs
        .iter()
        .all(|r| r["robot_id"] == "spot-01" && r["hash"].as_str().unwrap().len() == 64));
    let errs: Vec<f64> = recs
        .iter()
        .filter(|r| step_ok(r, "localize"))
        .map(|r| r["payload"]["translation_error_mm"].as_f64().unwrap())
        .collect();
    assert_eq!(errs.len(), 6);
    assert!(errs.iter().all(|e| *e < 10.0), "{errs:?}");
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(report.contains("6 of 6 containers placed") && report.contains("evidence/"));
    // A second run into the same journal without --resume is refused.
    let o = kitpick(&[
        "demo",
        "--seed",
        "3",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert_bad_input(&o, &["--resume"]);

    // Tampering with an evidence file is found, at its record.
    let ev = recs
        .iter()
        .find(|r| !r["evidence"].as_array().unwrap().is_empty())
        .unwrap();
    let file = out
        .join("evidence")
        .join(ev["evidence"][0]["file"].as_str().unwrap());
    let mut bytes = std::fs::read(&file).unwrap();
    bytes[10] ^= 0xFF;
    std::fs::write(&file, bytes).unwrap();
    let v = kitpick(&["journal", "verify", j.to_str().unwrap()]);
    assert_eq!(v.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&v.stderr).contains(&format!("record {}", ev["seq"])),
        "{}",
        String::from_utf8_lossy(&v.stderr)
    );
}

/// Runs the demo with one injected fault; returns the exit code and the records.
fn with_fault(fault: &str, seed: &str) -> (Option<i32>, Vec<serde_json::Value>, String) {
    let out = tmp(&format!("fault-{fault}"));
    let o = kitpick(&[
        "demo",
        "--seed",
        seed,
        "--out",
        out.to_str().unwrap(),
        "--fault",
        fault,
    ]);
    let log = String::from_utf8_lossy(&o.stdout).to_string();
    (o.status.code(), records(&out.join("journal.sqlite")), log)
}

#[test]
fn injected_faults_are_handled_and_recorded() {
    // Grasp slip: the weak grip is noticed while closing, the line retried.
    let (code, recs, log) = with_fault("slip", "2");
    assert_eq!(code, Some(0), "{log}");
    assert_eq!(
        count(&recs, |r| r["kind"] == "step_failed"
            && (r["payload"]["reason"] == "grasp_weak"
                || r["payload"]["reason"] == "grasp_slipped")),
        1
    );
    assert_eq!(count(&recs, |r| r["line"] == 1 && step_ok(r, "pick")), 1);

    // A location marker covered in the overview: read at the hand where the
    // layout puts it, so nothing fails.
    let (code, recs, log) = with_fault("hide-marker", "2");
    assert_eq!(code, Some(0), "{log}");
    assert_eq!(count(&recs, |r| r["kind"] == "step_failed"), 0, "{log}");
    assert_eq!(
        count(&recs, |r| r["line"] == 1 && step_ok(r, "overview")),
        0
    );
    let aligned = |recs: &[serde_json::Value]| {
        recs.iter()
            .find(|r| r["line"] == 1 && step_ok(r, "align_location"))
            .map(|r| r["payload"].clone())
    };
    assert_eq!(aligned(&recs).unwrap()["source"], serde_json::Value::Null);
    // Covered in every look: the location comes from the layout, the record
    // says so with the hand image, and the container is still picked.
    let (code, recs, log) = with_fault("hide-marker:20", "2");
    assert_eq!(code, Some(0), "{log}");
    let a = aligned(&recs).unwrap();
    assert_eq!(a["source"], "layout", "{a}");
    assert!(recs.iter().any(|r| r["line"] == 1
        && step_ok(r, "align_location")
        && r["evidence"][0]["role"] == "location_marker_unread"));
    assert_eq!(count(&recs, |r| r["line"] == 1 && step_ok(r, "pick")), 1);

    // A broken hand depth frame: localization fails once, then succeeds.
    let (code, recs, log) = with_fault("localization", "2");
    assert_eq!(code, Some(0), "{log}");
    assert_eq!(
        count(&recs, |r| r["kind"] == "step_failed"
            && r["payload"]["step"] == "localize"),
        1
    );

    // A stale back camera counts as a person: stop, then resume once frames are fresh.
    let (code, recs, log) = with_fault("stale-camera", "2");
    assert_eq!(code, Some(0), "{log}");
    assert!(
        recs.iter().any(|r| r["kind"] == "safety_stop"
            && r["payload"]["reason"].as_str().unwrap().contains("stale")),
        "{log}"
    );
}

#[test]
fn a_person_in_the_way_for_30_s_stops_the_robot_until_they_leave() {
    let (code, recs, log) = with_fault("person", "2");
    assert_eq!(code, Some(0), "{log}");
    let stops: Vec<f64> = recs
        .iter()
        .filter(|r| r["kind"] == "safety_resume")
        .map(|r| r["payload"]["stopped_for_s"].as_f64().unwrap())
        .collect();
    assert!(stops.iter().any(|s| *s >= 25.0), "stops {stops:?}");
    assert_eq!(
        count(&recs, |r| r["kind"] == "safety_stop"),
        stops.len(),
        "every stop resumed"
    );
}

#[test]
fn orders_that_cannot_be_done_are_refused_before_the_robot_moves() {
    let good = "order_id = \"K-1\"\n[[lines]]\nrack = \"R1\"\nrow = 1\ncolumn = 2\ncontainer = \"C-1002\"\nslot = [1, 1]\n";
    let cases = [
        (good.replace("rack = \"R1\"", "rack = \"R9\""), "unknown rack"),
        (good.replace("row = 1", "row = 3"), "rows 1..2"),
        (good.replace("C-1002", "C-9999"), "holds \"C-1002\""),
        (format!("{good}[[lines]]\nrack = \"R1\"\nrow = 1\ncolumn = 3\ncontainer = \"C-1003\"\nslot = [1, 1]\n"), "already used by line 1"),
        (good.replace("slot = [1, 1]", "slot = [3, 1]"), "slot rows 1..2"),
        ("order_id = \"K-1\"\nlines = []\n".to_string(), "no lines"),
        ("{ not json".to_string(), "JSON"),
    ];
    for (i, (text, needle)) in cases.iter().enumerate() {
        let p = tmp(&format!("order{i}.toml"));
        std::fs::write(&p, text).unwrap();
        let out = tmp(&format!("refused{i}"));
        let o = kitpick(&[
            "run",
            "--scenario",
            "/dev/null",
            "--order",
            p.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2));
        let o = kitpick(&[
            "demo",
            "--order",
            p.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_bad_input(&o, &[needle]);
        assert!(
            !out.join("journal.sqlite").exists(),
            "nothing written for a refused order"
        );
    }
    let o = kitpick(&["journal", "verify", "/no/such/journal.sqlite"]);
    assert_bad_input(&o, &["no such journal"]);
}

/// The chain rewritten by an auditor's nightmare (a localization error set
/// to 0.1 mm, the triggers dropped, every hash from there recomputed with the
/// documented scheme) and a journal checked against another key fail
/// `journal verify`, naming the first bad record.
#[test]
fn signed_records_expose_a_rechained_forgery_and_another_key() {
    let out = tmp("signed");
    let _ = std::fs::remove_dir_all(&out);
    let j = out.join("journal.sqlite");
    let js = j.to_str().unwrap();
    // A key inside the journal's folder is refused.
    let o = kitpick(&[
        "demo",
        "--out",
        out.to_str().unwrap(),
        "--signing-key",
        out.join("robot.key").to_str().unwrap(),
    ]);
    assert_bad_input(&o, &["outside the journal's folder"]);
    let o = kitpick(&[
        "demo",
        "--seed",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--no-evidence",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    // The robot's public key, as an auditor is given it.
    let pk = kitpick(&["journal", "public-key"]);
    assert!(pk.status.success());
    let public = String::from_utf8_lossy(&pk.stdout).trim().to_string();
    let pub_file = tmp("robot.pub");
    std::fs::write(&pub_file, &public).unwrap();
    let recs = records(&j);
    let fp = recs[0]["payload"]["signing_key"]["fingerprint"]
        .as_str()
        .unwrap()
        .to_string();
    assert_eq!(recs[0]["payload"]["signing_key"]["public_key"], public);
    let head = recs.last().unwrap()["hash"].as_str().unwrap().to_string();
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        report.contains(&fp) && report.contains(&head),
        "key and head in the report"
    );
    for key in [None, Some(pub_file.to_str().unwrap())] {
        let mut args = vec!["journal", "verify", js];
        if let Some(k) = key {
            args.extend(["--key", k]);
        }
        let v = kitpick(&args);
        let text = String::from_utf8_lossy(&v.stdout);
        assert!(v.status.success(), "{}", common::stderr(&v));
        assert!(
            text.contains(&format!(
                "all {} signed by the trusted key {fp}",
                recs.len()
            )),
            "{text}"
        );
    }
    // Another key is not trusted: the first record is already bad.
    let other = tmp("other.key");
    let pk = kitpick(&[
        "journal",
        "public-key",
        "--signing-key",
        other.to_str().unwrap(),
    ]);
    assert!(pk.status.success());
    let v = kitpick(&["journal", "verify", js, "--key", other.to_str().unwrap()]);
    assert_eq!(v.status.code(), Some(1));
    assert!(
        common::stderr(&v).contains("record 1:"),
        "{}",
        common::stderr(&v)
    );

    // The forgery: a localization record's error set to 0.1 mm, re-chained.
    let loc = recs.iter().find(|r| step_ok(r, "localize")).unwrap()["seq"]
        .as_i64()
        .unwrap();
    {
        use sha2::Digest;
        let c = rusqlite::Connection::open(&j).unwrap();
        c.execute_batch("DROP TRIGGER records_append_only_update;")
            .unwrap();
        let payload: String = c
            .query_row("SELECT payload FROM records WHERE seq = ?1", [loc], |r| {
                r.get(0)
            })
            .unwrap();
        let mut p: serde_json::Value = serde_json::from_str(&payload).unwrap();
        p["translation_error_mm"] = serde_json::json!(0.1);
        c.execute(
            "UPDATE records SET payload = ?1 WHERE seq = ?2",
            rusqlite::params![p.to_string(), loc],
        )
        .unwrap();
        type Fields = (
            i64,
            String,
            String,
            Option<String>,
            Option<i64>,
            String,
            String,
            String,
        );
        let rows: Vec<Fields> = c
            .prepare("SELECT seq, ts_utc, robot_id, order_id, line, kind, payload, evidence FROM records ORDER BY seq")
            .unwrap()
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?, r.get(5)?, r.get(6)?, r.get(7)?)))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        let mut prev = "0".repeat(64);
        for (seq, ts, robot, order, line, kind, payload, evidence) in rows {
            let mut h = sha2::Sha256::new();
            for part in [
                prev.clone(),
                seq.to_string(),
                ts,
                robot,
                order.unwrap_or_default(),
                line.map(|l| l.to_string()).unwrap_or_default(),
                kind,
                payload,
                evidence,
            ] {
                h.update(part.as_bytes());
                h.update([0x1f]);
            }
            let hash: String = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
            if seq >= loc {
                c.execute(
                    "UPDATE records SET prev_hash = ?1, hash = ?2 WHERE seq = ?3",
                    rusqlite::params![prev, hash, seq],
                )
                .unwrap();
            }
            prev = hash;
        }
    }
    let v = kitpick(&["journal", "verify", js]);
    assert_eq!(
        v.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&v.stdout)
    );
    assert!(
        common::stderr(&v).contains(&format!("record {loc}: its signature")),
        "{}",
        common::stderr(&v)
    );
}

/// Records cut off the end of a finished order: found with the head hash its report printed.
#[test]
fn records_cut_off_the_end_fail_verification_against_the_reported_head() {
    let out = tmp("tail-cut");
    let _ = std::fs::remove_dir_all(&out);
    let j = out.join("journal.sqlite");
    let order = tmp("one-line.toml");
    std::fs::write(
        &order,
        "order_id = \"K-1\"\n[[lines]]\nrack = \"R1\"\nrow = 1\ncolumn = 2\ncontainer = \"C-1002\"\nslot = [1, 1]\n",
    )
    .unwrap();
    let o = kitpick(&[
        "demo",
        "--order",
        order.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--no-evidence",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let recs = records(&j);
    let n = recs.len() as i64;
    assert_eq!(recs.last().unwrap()["kind"], "order_finished");
    let head = recs.last().unwrap()["hash"].as_str().unwrap().to_string();
    let c = rusqlite::Connection::open(&j).unwrap();
    c.execute_batch(&format!(
        "DROP TRIGGER records_append_only_delete; DELETE FROM records WHERE seq >= {};",
        n - 2
    ))
    .unwrap();
    drop(c);
    let v = kitpick(&["journal", "verify", j.to_str().unwrap(), "--head", &head]);
    assert_eq!(v.status.code(), Some(1));
    assert!(
        common::stderr(&v).contains(&format!("record {}: missing", n - 2)),
        "{}",
        common::stderr(&v)
    );
    // Without the head the chain is intact, but the order is shown as not finished.
    let v = kitpick(&["journal", "verify", j.to_str().unwrap()]);
    assert!(v.status.success());
    assert!(String::from_utf8_lossy(&v.stdout).contains("order K-1 has no order_finished record"));
}

/// `--mission-config`: the settings are used and written into `order_received`; a bad file is refused.
#[test]
fn a_mission_config_file_sets_the_run_and_is_journaled() {
    let cfg = tmp("mission.toml");
    std::fs::write(
        &cfg,
        "attempts = 1\non_failure = \"stop\"\n[behaviour]\nnavigation_timeout_s = 120.0\n",
    )
    .unwrap();
    let out = tmp("mission-config");
    let _ = std::fs::remove_dir_all(&out);
    let o = kitpick(&[
        "demo",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--no-evidence",
        "--fault",
        "localization",
        "--mission-config",
        cfg.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", common::stderr(&o));
    let recs = records(&out.join("journal.sqlite"));
    let c = &recs[0]["payload"]["mission_config"];
    assert_eq!(
        (c["attempts"].as_u64(), c["on_failure"].as_str()),
        (Some(1), Some("stop"))
    );
    assert_eq!(c["behaviour"]["navigation_timeout_s"], 120.0);
    assert_eq!(
        c["behaviour"]["approach_distance_m"], 2.2,
        "the rest defaulted"
    );
    // One attempt only: the broken frame fails the line, and the order stops there.
    assert_eq!(count(&recs, |r| r["kind"] == "line_outcome"), 1);
    std::fs::write(&cfg, "attempts = \"two\"\n").unwrap();
    let o = kitpick(&[
        "demo",
        "--out",
        tmp("mission-config-bad").to_str().unwrap(),
        "--mission-config",
        cfg.to_str().unwrap(),
    ]);
    assert_bad_input(&o, &["mission.toml", "attempts"]);
}

/// Ctrl-C during a run: the robot stops, the interruption is journaled,
/// exit 130; `--resume` completes the kit with each line picked and placed once.
#[cfg(unix)]
#[test]
fn ctrl_c_stops_the_run_with_exit_130_and_resume_completes_the_kit() {
    let out = tmp("interrupted");
    let _ = std::fs::remove_dir_all(&out);
    let j = out.join("journal.sqlite");
    let mut child = Command::new(env!("CARGO_BIN_EXE_kitpick"))
        .args([
            "demo",
            "--seed",
            "1",
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ])
        .env("XDG_CONFIG_HOME", common::config_home())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Interrupt once the first line is under way (its pick recorded).
    loop {
        if child.try_wait().unwrap().is_some() {
            panic!("the kit finished before it could be interrupted");
        }
        if j.exists() && records(&j).iter().any(|r| step_ok(r, "pick")) {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // SAFETY: signalling our own child process.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGINT);
    }
    let o = child.wait_with_output().unwrap();
    let e = common::stderr(&o);
    assert_eq!(o.status.code(), Some(130), "{e}");
    assert!(
        e.contains("interrupted") && e.trim().lines().count() == 1,
        "{e}"
    );
    let v = kitpick(&["journal", "verify", j.to_str().unwrap()]);
    assert!(v.status.success(), "{}", common::stderr(&v));
    assert_eq!(records(&j).last().unwrap()["kind"], "order_interrupted");
    let o = kitpick(&[
        "demo",
        "--seed",
        "1",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--resume",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let recs = records(&j);
    for line in 1..=6 {
        assert_eq!(
            count(&recs, |r| r["line"] == line && step_ok(r, "pick")),
            1,
            "line {line} picked once"
        );
        assert_eq!(
            count(&recs, |r| r["line"] == line && step_ok(r, "place")),
            1,
            "line {line} placed once"
        );
    }
}

/// A line that fails with its retry: exit 1; `--on-failure stop` ends the
/// order there, `continue` (the default) goes on with the next line.
#[test]
fn on_failure_stop_ends_the_order_at_the_failed_line_and_continue_goes_on() {
    let order = tmp("two-lines.toml");
    std::fs::write(
        &order,
        "order_id = \"K-2\"\n[[lines]]\nrack = \"R1\"\nrow = 1\ncolumn = 1\ncontainer = \"C-1001\"\nslot = [1, 1]\n[[lines]]\nrack = \"R1\"\nrow = 1\ncolumn = 2\ncontainer = \"C-1002\"\nslot = [1, 2]\n",
    )
    .unwrap();
    for (mode, lines_run) in [("stop", 1), ("continue", 2)] {
        let out = tmp(&format!("on-failure-{mode}"));
        let _ = std::fs::remove_dir_all(&out);
        let o = kitpick(&[
            "demo",
            "--order",
            order.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--quiet",
            "--no-evidence",
            "--fault",
            "localization:2",
            "--on-failure",
            mode,
        ]);
        assert_eq!(o.status.code(), Some(1), "{mode}: {}", common::stderr(&o));
        let recs = records(&out.join("journal.sqlite"));
        let outcomes: Vec<&serde_json::Value> = recs
            .iter()
            .filter(|r| r["kind"] == "line_outcome")
            .collect();
        assert_eq!(outcomes.len(), lines_run, "{mode}");
        assert_eq!(outcomes[0]["payload"]["ok"], false, "{mode}");
        assert_eq!(
            outcomes[0]["payload"]["reason"], "localization_failed",
            "{mode}"
        );
        if lines_run == 2 {
            assert_eq!(outcomes[1]["payload"]["ok"], true, "{mode}");
        }
        let finished = recs.iter().find(|r| r["kind"] == "order_finished").unwrap();
        assert_eq!(finished["payload"]["lines_run"], lines_run, "{mode}");
    }
}

/// A line that fails with the container in the gripper (the trolley marker
/// covered) puts it back on its shelf location, journaled with its reason.
#[test]
fn a_container_that_cannot_be_placed_goes_back_to_its_shelf_location() {
    let order = tmp("one-line.toml");
    std::fs::write(
        &order,
        "order_id = \"K-1\"\n[[lines]]\nrack = \"R1\"\nrow = 1\ncolumn = 2\ncontainer = \"C-1002\"\nslot = [1, 2]\n",
    )
    .unwrap();
    // The trolley is not looked for in depth either.
    let cfg = tmp("markers-only.toml");
    std::fs::write(&cfg, "[behaviour]\ntrolley_from_depth = false\n").unwrap();
    let out = tmp("cover-trolley");
    let _ = std::fs::remove_dir_all(&out);
    let o = kitpick(&[
        "demo",
        "--order",
        order.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--fault",
        "cover-trolley",
        "--mission-config",
        cfg.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", common::stderr(&o));
    let recs = records(&out.join("journal.sqlite"));
    let back: Vec<&serde_json::Value> = recs
        .iter()
        .filter(|r| r["kind"] == "container_returned")
        .collect();
    assert_eq!(back.len(), 1);
    assert_eq!(back[0]["payload"]["reason"], "returned_to_shelf");
    assert!(back[0]["payload"]["position_error_m"].as_f64().unwrap() < 0.05);
    let outcome = recs.iter().find(|r| r["kind"] == "line_outcome").unwrap();
    assert_eq!(outcome["payload"]["returned"], "returned_to_shelf");
    assert_eq!(outcome["payload"]["reason"], "marker_not_found");
    let v = kitpick(&[
        "journal",
        "verify",
        out.join("journal.sqlite").to_str().unwrap(),
    ]);
    assert!(v.status.success(), "{}", String::from_utf8_lossy(&v.stdout));
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(report.contains("returned_to_shelf") && report.contains("<figcaption>"));
}

/// The trolley marker covered all along: the trolley is found from the front
/// cameras' depth, every line is placed, and the navigation records say so.
#[test]
fn a_covered_trolley_marker_is_found_from_depth_and_the_kit_completes() {
    let out = tmp("cover-trolley-depth");
    let _ = std::fs::remove_dir_all(&out);
    let o = kitpick(&[
        "demo",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--no-evidence",
        "--fault",
        "cover-trolley",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let recs = records(&out.join("journal.sqlite"));
    let placed = recs
        .iter()
        .filter(|r| r["kind"] == "line_outcome" && r["payload"]["ok"] == true)
        .count();
    assert_eq!(placed, 6);
    let by_depth: Vec<&serde_json::Value> = recs
        .iter()
        .filter(|r| r["payload"]["step"] == "navigate_trolley" && r["kind"] == "step")
        .filter_map(|r| r["payload"].get("from_depth"))
        .collect();
    assert!(by_depth.len() >= 6, "{by_depth:?}");
    for d in by_depth {
        let w = d["width_m"].as_f64().unwrap();
        assert!(
            (w - 0.9).abs() < 0.04 && d["points"].as_u64().unwrap() > 1000,
            "{d}"
        );
    }
}

/// A journal (or evidence) write that fails stops the run with exit 4 and a
/// one-line message naming the file; the journal verifies, and `--resume`
/// completes the kit with each line picked and placed once.
#[test]
fn a_storage_failure_exits_4_naming_the_file_and_resume_completes_the_kit() {
    for (fault, file) in [
        ("storage:40", "journal.sqlite".to_string()),
        ("evidence-storage:12", "evidence/".to_string()),
    ] {
        let out = tmp(&format!("storage-{}", fault.replace(':', "-")));
        let _ = std::fs::remove_dir_all(&out);
        let j = out.join("journal.sqlite");
        let o = kitpick(&[
            "demo",
            "--seed",
            "1",
            "--out",
            out.to_str().unwrap(),
            "--quiet",
            "--fault",
            fault,
        ]);
        let e = common::stderr(&o);
        assert_eq!(o.status.code(), Some(4), "{fault}: {e}");
        assert_eq!(e.trim().lines().count(), 1, "{fault}: one line: {e}");
        assert!(
            e.contains(&out.join(&file).display().to_string()) && e.contains("no space left"),
            "{fault}: names the file and the cause: {e}"
        );
        let v = kitpick(&["journal", "verify", j.to_str().unwrap()]);
        assert!(v.status.success(), "{fault}: {}", common::stderr(&v));
        let written = records(&j).len();
        if fault.starts_with("storage:") {
            assert_eq!(written, 40, "{fault}: every record before the failure kept");
        }
        let o = kitpick(&[
            "demo",
            "--seed",
            "1",
            "--out",
            out.to_str().unwrap(),
            "--quiet",
            "--resume",
        ]);
        assert_eq!(o.status.code(), Some(0), "{fault}: {}", common::stderr(&o));
        let recs = records(&j);
        assert!(recs.iter().any(|r| r["kind"] == "order_resumed"));
        for line in 1..=6 {
            assert_eq!(
                count(&recs, |r| r["line"] == line && step_ok(r, "pick")),
                1,
                "{fault}: line {line} picked once"
            );
            assert_eq!(
                count(&recs, |r| r["line"] == line && step_ok(r, "place")),
                1,
                "{fault}: line {line} placed once"
            );
        }
        assert!(kitpick(&["journal", "verify", j.to_str().unwrap()])
            .status
            .success());
    }
}

#[test]
fn kill_9_at_random_points_then_resume_loses_nothing_and_picks_each_line_once() {
    let bin = env!("CARGO_BIN_EXE_kitpick");
    let mut rng = 0x2545_F491_4F6C_DD1Du64;
    let mut kills = 0;
    // Orders are run, killed and resumed until at least 20 kills have happened
    // (how many a single order takes depends on the machine's speed).
    for campaign in 1..=12 {
        if kills >= 20 {
            break;
        }
        let out = tmp(&format!("crash{campaign}"));
        let _ = std::fs::remove_dir_all(&out);
        let j = out.join("journal.sqlite");
        let seed = (4 + campaign).to_string();
        let mut seen_records = 0usize;
        for round in 0..60 {
            let mut args = vec![
                "demo",
                "--seed",
                seed.as_str(),
                "--out",
                out.to_str().unwrap(),
                "--quiet",
            ];
            if round > 0 {
                args.push("--resume");
            }
            let mut child = Command::new(bin)
                .args(&args)
                .env("XDG_CONFIG_HOME", common::config_home())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap();
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            let delay_ms = 150 + rng % 1800;
            let t0 = std::time::Instant::now();
            let mut finished = false;
            while t0.elapsed().as_millis() < delay_ms as u128 {
                if child.try_wait().unwrap().is_some() {
                    finished = true;
                    break;
                }
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            if !finished {
                child.kill().unwrap(); // SIGKILL
                kills += 1;
            }
            child.wait().unwrap();
            if j.exists() {
                // Nothing committed before the kill is ever lost, and the chain holds.
                let v = kitpick(&["journal", "verify", j.to_str().unwrap()]);
                assert!(
                    v.status.success(),
                    "after kill {kills}: {}",
                    String::from_utf8_lossy(&v.stderr)
                );
                let n = records(&j).len();
                assert!(n >= seen_records, "records went from {seen_records} to {n}");
                seen_records = n;
            }
            if finished {
                break;
            }
        }
        // Finish the order (a no-op when the last run did) and check it.
        let o = kitpick(&[
            "demo",
            "--seed",
            seed.as_str(),
            "--out",
            out.to_str().unwrap(),
            "--quiet",
            "--resume",
        ]);
        assert!(
            o.status.code() == Some(0),
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        let recs = records(&j);
        for line in 1..=6 {
            assert_eq!(
                count(&recs, |r| r["line"] == line && step_ok(r, "pick")),
                1,
                "order {campaign} line {line} picked exactly once"
            );
            assert_eq!(
                count(&recs, |r| r["line"] == line
                    && r["kind"] == "line_outcome"
                    && r["payload"]["ok"] == true),
                1,
                "order {campaign} line {line} placed once"
            );
        }
        assert!(kitpick(&["journal", "verify", j.to_str().unwrap()])
            .status
            .success());
        println!(
            "order {campaign}: {} records, {kills} kills so far",
            recs.len()
        );
    }
    assert!(kills >= 20, "only {kills} kills");
}

#[test]
fn a_journaled_localization_replays_to_the_same_result() {
    let out = tmp("replay");
    let o = kitpick(&[
        "demo",
        "--seed",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let j = out.join("journal.sqlite");
    let recs = records(&j);
    let localized: Vec<&serde_json::Value> =
        recs.iter().filter(|r| step_ok(r, "localize")).collect();
    assert_eq!(localized.len(), 6);
    for r in &localized {
        let seq = r["seq"].as_i64().unwrap().to_string();
        let o = kitpick(&[
            "locate",
            "--replay",
            j.to_str().unwrap(),
            "--seq",
            &seq,
            "--json",
        ]);
        assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["journaled_accepted"], true);
        // The same cloud, up vector and hint give the mission's own result.
        let journaled = r["payload"]["translation_error_mm"].as_f64().unwrap();
        let replayed = v["ground_truth_error"]["translation_mm"].as_f64().unwrap();
        assert!(
            (journaled - replayed).abs() < 1e-6,
            "record {seq}: {journaled} mm journaled, {replayed} mm replayed"
        );
        let width = r["payload"]["width_m"].as_f64().unwrap();
        assert!((v["container"]["width"].as_f64().unwrap() - width).abs() < 1e-9);
    }
    let jp = j.to_str().unwrap();
    assert_bad_input(
        &kitpick(&["locate", "--replay", jp, "--seq", "1"]),
        &["record 1", "not a localization"],
    );
    assert_bad_input(
        &kitpick(&["locate", "--replay", jp, "--seq", "99999"]),
        &["no record 99999"],
    );
    // An altered cloud is refused, not localized.
    let seq = localized[0]["seq"].as_i64().unwrap().to_string();
    let file = localized[0]["evidence"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["role"] == "hand_depth")
        .unwrap()["file"]
        .as_str()
        .unwrap()
        .to_string();
    std::fs::write(out.join("evidence").join(file), b"not the cloud").unwrap();
    assert_bad_input(
        &kitpick(&["locate", "--replay", jp, "--seq", &seq]),
        &["hash mismatch"],
    );
}

/// Runs kitpick with its stdout a pipe nobody reads (the read end closed
/// before it starts, as after `kitpick … | head` has gone).
fn with_closed_stdout(args: &[&str]) -> std::process::Output {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    Command::new(env!("CARGO_BIN_EXE_kitpick"))
        .args(args)
        .env("XDG_CONFIG_HOME", common::config_home())
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .unwrap()
}

#[test]
fn a_reader_that_goes_away_neither_kills_nor_panics_the_run() {
    // SIGPIPE stays ignored (a robot's socket closing is a fault to handle,
    // not death by signal), so printing must survive a closed stdout: the run
    // goes on, places its kit and closes its journal.
    let out = tmp("closed-stdout");
    let o = with_closed_stdout(&["demo", "--seed", "3", "--out", out.to_str().unwrap()]);
    let err = common::stderr(&o);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let j = out.join("journal.sqlite");
    let v = kitpick(&["journal", "verify", j.to_str().unwrap()]);
    assert!(v.status.success(), "{}", common::stderr(&v));
    let recs = records(&j);
    assert_eq!(
        count(&recs, |r| r["kind"] == "line_outcome"
            && r["payload"]["ok"] == true),
        6
    );
    let o = with_closed_stdout(&["journal", "show", j.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    assert!(common::stderr(&o).is_empty(), "{}", common::stderr(&o));
}
