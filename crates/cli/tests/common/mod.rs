#![allow(dead_code)] // each test binary uses a different subset
//! Helpers shared by the CLI end-to-end tests.

use std::path::PathBuf;
use std::process::{Command, Output};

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
