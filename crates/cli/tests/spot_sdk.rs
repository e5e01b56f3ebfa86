//! `kitpick sim serve --spot` held to the official Spot SDK: the SDK
//! (bosdyn-client 5.2.0, installed into a virtual environment this test
//! creates) drives the served simulator through `tools/spot_sdk_check.py`,
//! and every check of its figures must pass. Skipped with a notice where the
//! virtual environment cannot be made (no Python, no package index).
#![cfg(feature = "spot")]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const SDK: &str = "bosdyn-client==5.2.0";

/// A Python with the official SDK, or `None` (with the reason printed).
fn sdk_python() -> Option<PathBuf> {
    common::python_with(
        "spot-sdk-venv",
        "import bosdyn.client, numpy",
        &[SDK],
        "the Spot SDK check",
    )
}

struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn wait_for(path: &Path, timeout: Duration) -> Option<String> {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if let Ok(s) = std::fs::read_to_string(path) {
            if s.ends_with('\n') {
                return Some(s.trim().to_string());
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    None
}

#[test]
fn official_sdk_drives_the_served_simulator() {
    let Some(python) = sdk_python() else { return };
    let dir = common::tmp("spot-sdk");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let port_file = dir.join("port");
    let tls = dir.join("tls");
    let skew = "3.7";
    let child = Command::new(env!("CARGO_BIN_EXE_kitpick"))
        .args([
            "sim",
            "serve",
            "--spot",
            "127.0.0.1:0",
            "--seed",
            "3",
            "--clock-skew",
            skew,
        ])
        .arg("--port-file")
        .arg(&port_file)
        .arg("--tls-dir")
        .arg(&tls)
        .env("KITPICK_SPOT_PASSWORD", "s3cret pass")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start kitpick sim serve");
    let mut server = Server(child);
    let port = wait_for(&port_file, Duration::from_secs(60)).expect("the server writes its port");

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/spot_sdk_check.py");
    let report = dir.join("report.json");
    let out = Command::new(&python)
        .arg(&script)
        .args([
            "--host",
            "127.0.0.1",
            "--port",
            &port,
            "--expect-skew",
            skew,
        ])
        .arg("--ca")
        .arg(tls.join("ca.pem"))
        .arg("--report")
        .arg(&report)
        .env("KITPICK_SPOT_PASSWORD", "s3cret pass")
        .output()
        .expect("run the SDK check");
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    assert!(
        out.status.success(),
        "SDK check failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let checks = report["checks"].as_array().unwrap();
    assert!(checks.len() >= 40, "{} checks", checks.len());
    assert!(checks.iter().all(|c| c["ok"] == true));

    // SIGTERM stops the server cleanly, after the line it printed on start.
    #[cfg(unix)]
    {
        // SAFETY: sending a signal to our own child process.
        unsafe {
            libc::kill(server.0.id() as i32, libc::SIGTERM);
        }
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = server.0.try_wait().unwrap() {
                break s;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "server did not stop on SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        assert!(status.success(), "{status:?}");
        let mut served = String::new();
        use std::io::Read;
        server
            .0
            .stdout
            .take()
            .unwrap()
            .read_to_string(&mut served)
            .unwrap();
        assert!(
            served.starts_with("serving simulated Spot spot-01 on 127.0.0.1:"),
            "{served}"
        );
    }
}

#[test]
fn serve_rejects_bad_options_in_one_line() {
    let o = common::kitpick(&["sim", "serve", "--spot", "127.0.0.1:0", "--time-scale=-1"]);
    common::assert_bad_input(&o, &["time-scale"]);
    let o = common::kitpick(&[
        "sim",
        "serve",
        "--spot",
        "127.0.0.1:0",
        "--scenario",
        "/nonexistent.toml",
    ]);
    common::assert_bad_input(&o, &["/nonexistent.toml"]);
}
