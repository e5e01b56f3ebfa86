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

/// A path in this test process's own temporary folder.
pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("kitpick-cli-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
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
