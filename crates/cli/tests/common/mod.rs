#![allow(dead_code)] // each test binary uses a different subset
//! Helpers shared by the CLI end-to-end tests.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// Runs the built `kitpick` binary.
pub fn kitpick(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kitpick"))
        .args(args)
        .env("XDG_CONFIG_HOME", config_home())
        .output()
        .expect("run kitpick")
}

/// The tests' own config folder (the robot's signing key is created there,
/// never in the user's).
pub fn config_home() -> PathBuf {
    tmp("config")
}

/// A path in this test process's own temporary folder, under Cargo's
/// folder for test files (so `cargo clean` removes it). The folders of
/// earlier test processes that have ended go the first time: the journals
/// and images the tests write come to about 200 MB a run.
pub fn tmp(name: &str) -> PathBuf {
    static SWEPT: std::sync::Once = std::sync::Once::new();
    let root = Path::new(env!("CARGO_TARGET_TMPDIR"));
    SWEPT.call_once(|| sweep_ended(root));
    let d = root.join(format!("kitpick-cli-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// Removes the `kitpick-cli-PID` folders in `root` of processes that no
/// longer run (where `/proc` tells; elsewhere they stay).
fn sweep_ended(root: &Path) {
    let proc = Path::new("/proc");
    if !proc.join("self").exists() {
        return;
    }
    let Ok(entries) = std::fs::read_dir(root) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let pid = name
            .to_str()
            .and_then(|n| n.strip_prefix("kitpick-cli-"))
            .and_then(|p| p.parse::<u32>().ok());
        if let Some(pid) = pid {
            if pid != std::process::id() && !proc.join(pid.to_string()).exists() {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }
}

/// The process's stderr as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// Exit code 2 with a one-line message that contains every `needle`, and no panic.
pub fn assert_bad_input(o: &Output, needles: &[&str]) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(2), "expected exit 2, stderr: {e}");
    assert!(!e.contains("panicked"), "panic: {e}");
    assert_eq!(
        e.trim().lines().count(),
        1,
        "one-line message expected: {e}"
    );
    for m in needles {
        assert!(e.contains(m), "'{m}' not in: {e}");
    }
}

/// A Python in a virtual environment `name` under the tests' target folder
/// where `import` runs, pip-installing `packages` into it the first time;
/// `None` (with a printed notice naming `what` is skipped) where the
/// environment cannot be made or the packages cannot be installed.
pub fn python_with(name: &str, import: &str, packages: &[&str], what: &str) -> Option<PathBuf> {
    let venv = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let python = venv.join("bin/python");
    let has = |p: &Path| {
        Command::new(p)
            .args(["-c", import])
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if has(&python) {
        return Some(python);
    }
    let made = Command::new("python3")
        .args(["-m", "venv"])
        .arg(&venv)
        .status()
        .is_ok_and(|s| s.success());
    if !made {
        eprintln!("NOTICE: skipping {what}: cannot create a Python virtual environment");
        return None;
    }
    let installed = Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
        ])
        .args(packages)
        .status()
        .is_ok_and(|s| s.success());
    if !installed || !has(&python) {
        eprintln!("NOTICE: skipping {what}: pip could not install {packages:?}");
        return None;
    }
    Some(python)
}
