//! `--record` and `--live` held to independent readers: the recording of a
//! one-line kit (with a person in the way) is read back by the Python `mcap`
//! package with `mcap-protobuf-support` (installed into a virtual
//! environment this test creates) through `tools/check_mcap.py`; a
//! WebSocket client speaking Foxglove's protocol subscribes to a live run.
//! The Python check is skipped with a notice where the virtual environment
//! cannot be made (no Python, no package index).
#![cfg(feature = "record")]

mod common;

use common::{kitpick, stderr, tmp};
use futures_util::{SinkExt, StreamExt};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::{client::IntoClientRequest, Message};

const PACKAGES: [&str; 2] = ["mcap==1.6.0", "mcap-protobuf-support==0.6.0"];

const ONE_LINE: &str = "order_id = \"K-1\"\n[[lines]]\nrack = \"R1\"\nrow = 1\ncolumn = 2\ncontainer = \"C-1002\"\nslot = [1, 1]\n";

/// A Python with the MCAP reader, or `None` (with the reason printed); made
/// once for the tests of this file (they run in parallel).
fn mcap_python() -> Option<PathBuf> {
    static PYTHON: std::sync::OnceLock<Option<PathBuf>> = std::sync::OnceLock::new();
    PYTHON.get_or_init(make_mcap_python).clone()
}

fn make_mcap_python() -> Option<PathBuf> {
    common::python_with(
        "mcap-venv",
        "import mcap.reader, mcap_protobuf.decoder",
        &PACKAGES,
        "the MCAP check",
    )
}

/// The simulated robot's grey cameras' intrinsics by frame id: the mission's
/// (`front_left_camera`, …) or, with `mounts`, the render's (`frontleft_grey`, …).
fn cameras_json(mounts: bool) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    for c in kitpick_sim::robot::spot_cameras() {
        let Some(stem) = c.name.strip_suffix("_grey") else {
            continue;
        };
        let frame = match (mounts, stem) {
            (true, _) => c.name.to_string(),
            (false, "frontleft") => "front_left_camera".into(),
            (false, "frontright") => "front_right_camera".into(),
            (false, s) => format!("{s}_camera"),
        };
        let k = c.intrinsics;
        m.insert(
            frame,
            serde_json::json!({"width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy}),
        );
    }
    serde_json::Value::Object(m)
}

/// Runs `tools/check_mcap.py` on `mcap` with `args`; its report.
fn check(python: &Path, mcap: &Path, args: &[&std::ffi::OsStr]) -> String {
    let checker = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/check_mcap.py");
    let c = Command::new(python)
        .arg(&checker)
        .arg(mcap)
        .args(args)
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&c.stdout).to_string();
    println!("{report}");
    assert!(
        c.status.success() && report.contains("all checks passed"),
        "{report}\n{}",
        String::from_utf8_lossy(&c.stderr)
    );
    report
}

#[test]
fn a_recorded_kit_reads_back_with_every_topic_a_connected_frame_tree_and_the_journals_grasp() {
    let dir = tmp("record");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let order = dir.join("order.toml");
    std::fs::write(&order, ONE_LINE).unwrap();
    let mcap = dir.join("run.mcap");
    let out = dir.join("out");
    let o = kitpick(&[
        "demo",
        "--seed",
        "2",
        "--order",
        order.to_str().unwrap(),
        "--fault",
        "person",
        "--no-evidence",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
        "--record",
        mcap.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let size = std::fs::metadata(&mcap).expect("the recording").len();
    assert!(size > 100_000, "recording of {size} bytes");
    // The recorder only reads: the same kit without it simulates the same
    // seconds and renders the same frames.
    let plain = kitpick(&[
        "demo",
        "--seed",
        "2",
        "--order",
        order.to_str().unwrap(),
        "--fault",
        "person",
        "--no-evidence",
        "--quiet",
        "--out",
        dir.join("plain").to_str().unwrap(),
    ]);
    assert_eq!(plain.status.code(), Some(0), "{}", stderr(&plain));
    let summary = |o: &std::process::Output| {
        let s = String::from_utf8_lossy(&o.stdout).to_string();
        let line = s
            .lines()
            .find(|l| l.starts_with("order "))
            .unwrap_or_default()
            .to_string();
        // Without the wall time: "… placed, … stops; N s simulated" and "(M frames rendered)".
        let (head, rest) = line.split_once(" in ").unwrap_or((&line, ""));
        (
            head.to_string(),
            rest.split_once('(').map(|r| r.1.to_string()),
        )
    };
    assert_eq!(summary(&o), summary(&plain));

    let Some(python) = mcap_python() else { return };
    let j = kitpick(&[
        "journal",
        "show",
        out.join("journal.sqlite").to_str().unwrap(),
        "--json",
    ]);
    assert!(j.status.success(), "{}", stderr(&j));
    let journal = dir.join("journal.jsonl");
    std::fs::write(&journal, &j.stdout).unwrap();
    let cameras = dir.join("cameras.json");
    std::fs::write(&cameras, cameras_json(false).to_string()).unwrap();
    let report = check(
        &python,
        &mcap,
        &[
            "--journal".as_ref(),
            journal.as_os_str(),
            "--cameras".as_ref(),
            cameras.as_os_str(),
            "--expect-person".as_ref(),
        ],
    );
    assert!(
        report.contains("grasp poses equal the journal's"),
        "{report}"
    );
}

#[test]
fn rendered_views_are_recorded_with_their_ground_truth() {
    let dir = tmp("render-record");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mcap = dir.join("views.mcap");
    let o = kitpick(&[
        "sim",
        "render",
        "--out",
        dir.join("out").to_str().unwrap(),
        "--record",
        mcap.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let Some(python) = mcap_python() else { return };
    let cameras = dir.join("cameras.json");
    std::fs::write(&cameras, cameras_json(true).to_string()).unwrap();
    check(
        &python,
        &mcap,
        &[
            "--render".as_ref(),
            "--cameras".as_ref(),
            cameras.as_os_str(),
        ],
    );
}

#[test]
fn a_bad_record_path_is_refused_before_the_robot_moves() {
    let dir = tmp("record-bad");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("out");
    let o = kitpick(&[
        "demo",
        "--out",
        out.to_str().unwrap(),
        "--record",
        "/nonexistent-dir/x.mcap",
    ]);
    common::assert_bad_input(&o, &["--record", "/nonexistent-dir/x.mcap"]);
    let o = kitpick(&["demo", "--out", out.to_str().unwrap(), "--live", "nowhere"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

/// Subscriptions (id, channel id, topic) for the advertised channels of `topics`.
fn subscriptions(
    advertise: &serde_json::Value,
    topics: &[&str],
    next_id: &mut u32,
) -> Vec<(u32, u64, String)> {
    let mut subs = Vec::new();
    for ch in advertise["channels"].as_array().into_iter().flatten() {
        let topic = ch["topic"].as_str().unwrap_or_default();
        if let (true, Some(id)) = (topics.contains(&topic), ch["id"].as_u64()) {
            subs.push((*next_id, id, topic.to_string()));
            *next_id += 1;
        }
    }
    subs
}

#[test]
fn a_foxglove_client_subscribed_to_a_live_run_receives_the_hand_camera_and_the_frame_tree() {
    let dir = tmp("live");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let order = dir.join("order.toml");
    std::fs::write(&order, ONE_LINE).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_kitpick"))
        .args(["demo", "--seed", "2", "--no-evidence", "--quiet", "--order"])
        .arg(&order)
        .arg("--out")
        .arg(dir.join("out"))
        .args(["--live", "127.0.0.1:0"])
        .env("XDG_CONFIG_HOME", common::config_home())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The port chosen, from the one line the CLI prints.
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    err.read_line(&mut line).unwrap();
    let url = line
        .trim()
        .rsplit(' ')
        .next()
        .filter(|u| u.starts_with("ws://"))
        .unwrap_or_else(|| panic!("no live address in: {line}"))
        .to_string();
    std::thread::spawn(move || {
        // Drain the rest so the child never blocks on a full pipe.
        let mut rest = String::new();
        while err.read_line(&mut rest).is_ok_and(|n| n > 0) {}
    });
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let got = rt.block_on(async {
        let mut req = url.as_str().into_client_request().unwrap();
        req.headers_mut().insert(
            "sec-websocket-protocol",
            "foxglove.sdk.v1".parse().unwrap(),
        );
        let (mut ws, resp) = tokio_tungstenite::connect_async(req).await.expect("connect");
        assert_eq!(
            resp.headers()
                .get("sec-websocket-protocol")
                .and_then(|v| v.to_str().ok()),
            Some("foxglove.sdk.v1")
        );
        let want = ["/camera/hand/image", "/tf"];
        let mut next_id = 1;
        let mut subscribed: Vec<(u32, u64, String)> = Vec::new();
        let mut received: std::collections::HashMap<String, usize> = Default::default();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(300) {
            let Ok(Some(Ok(msg))) =
                tokio::time::timeout(Duration::from_secs(30), ws.next()).await
            else {
                break;
            };
            match msg {
                Message::Text(t) => {
                    let v: serde_json::Value = serde_json::from_str(&t).unwrap();
                    if v["op"] == "advertise" {
                        let subs = subscriptions(&v, &want, &mut next_id);
                        if subs.is_empty() {
                            continue;
                        }
                        let body = serde_json::json!({
                            "op": "subscribe",
                            "subscriptions": subs.iter().map(|(id, ch, _)| serde_json::json!({"id": id, "channelId": ch})).collect::<Vec<_>>(),
                        });
                        subscribed.extend(subs);
                        ws.send(Message::Text(body.to_string().into())).await.unwrap();
                    }
                }
                // Message data: opcode 1, subscription id (u32 LE), log time (u64 LE), payload.
                Message::Binary(b) if b.len() > 13 && b[0] == 1 => {
                    let sub = u32::from_le_bytes([b[1], b[2], b[3], b[4]]);
                    if let Some((_, _, topic)) = subscribed.iter().find(|s| s.0 == sub) {
                        *received.entry(topic.clone()).or_default() += 1;
                    }
                }
                _ => {}
            }
            if want.iter().all(|t| received.get(*t).is_some_and(|n| *n >= 1)) {
                break;
            }
        }
        received
    });
    let status = child.wait().unwrap();
    assert!(
        got.get("/tf").is_some_and(|n| *n > 0)
            && got.get("/camera/hand/image").is_some_and(|n| *n > 0),
        "received {got:?} (run ended {status:?})"
    );
    assert_eq!(status.code(), Some(0));
}
