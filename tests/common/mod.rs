//! Helpers shared by the binary-level tests (`mod common;` in each).
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

/// The workspace root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `scenarios/<name>/scenario.toml`, absolute.
pub fn scenario(name: &str) -> String {
    root()
        .join(format!("scenarios/{name}/scenario.toml"))
        .display()
        .to_string()
}

/// `scenarios/grid4/scenario.toml`, absolute.
pub fn grid4() -> String {
    scenario("grid4")
}

/// `destine ARGS` from the workspace root, run to its end.
pub fn destine<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_destine"))
        .args(args)
        .current_dir(root())
        .output()
        .expect("running destine")
}

/// Asserts that `destine` succeeded, showing its output when it did not.
pub fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "destine failed:\nstdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

pub fn read_json(p: &Path) -> Value {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap()
}

/// The pids of `pid`'s children named `name`.
pub fn children_named(pid: u32, name: &str) -> Vec<u32> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(child) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{child}/stat")) else {
            continue;
        };
        // pid (comm) state ppid ...
        let Some(close) = stat.rfind(')') else {
            continue;
        };
        let comm = &stat[stat.find('(').map_or(0, |i| i + 1)..close];
        let ppid: Option<u32> = stat[close + 1..]
            .split_whitespace()
            .nth(1)
            .and_then(|p| p.parse().ok());
        if ppid == Some(pid) && comm == name {
            out.push(child);
        }
    }
    out
}

/// The viewer's own tooling (rerun-sdk of the crate's version) accepts `rrd`.
pub fn rerun_verify(rrd: &Path) {
    let python =
        destine_sim::sumo::venv_python().expect("the project .venv is missing: run `make setup`");
    let rerun = python.with_file_name("rerun");
    assert!(
        rerun.is_file(),
        "{} missing: run `make setup`",
        rerun.display()
    );
    let verify = Command::new(&rerun)
        .args(["rrd", "verify"])
        .arg(rrd)
        .env("RERUN_TELEMETRY_ENABLED", "false")
        .output()
        .unwrap();
    assert!(
        verify.status.success(),
        "rerun rrd verify {} failed: {}{}",
        rrd.display(),
        String::from_utf8_lossy(&verify.stdout),
        String::from_utf8_lossy(&verify.stderr)
    );
}
