//! The two SUMO backends through the binary: `trace` and `run` give the
//! same results in process (libsumo) and over TCP (traci).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn destine(args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_destine"))
        .args(args)
        .current_dir(root())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "destine {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn grid4() -> String {
    root()
        .join("scenarios/grid4/scenario.toml")
        .display()
        .to_string()
}

#[test]
fn libsumo_and_traci_traces_are_byte_identical() {
    let dir = tempfile::tempdir().unwrap();
    let mut csv = Vec::new();
    for backend in ["libsumo", "traci"] {
        let out = dir.path().join(format!("{backend}.csv"));
        destine(&[
            "trace",
            &grid4(),
            "--steps",
            "600",
            "--out",
            out.to_str().unwrap(),
            "--backend",
            backend,
        ]);
        csv.push(std::fs::read(&out).unwrap());
    }
    assert!(csv[0].len() > 10_000, "{} bytes", csv[0].len());
    assert!(csv[0] == csv[1], "the traces differ");
}

#[test]
fn libsumo_and_traci_runs_give_the_same_summary() {
    let dir = tempfile::tempdir().unwrap();
    let mut summaries = Vec::new();
    for backend in ["libsumo", "traci"] {
        let out = dir.path().join(format!("{backend}.json"));
        destine(&[
            "run",
            &grid4(),
            "--predictor",
            "cv",
            "--duration-s",
            "60",
            "--warmup-s",
            "10",
            "--behaviours",
            root()
                .join("tests/data/behaviours_mixed.toml")
                .to_str()
                .unwrap(),
            "--summary",
            out.to_str().unwrap(),
            "--backend",
            backend,
        ]);
        let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        v.as_object_mut().unwrap().remove("wall_s");
        summaries.push(v);
    }
    assert!(summaries[0]["scored"].as_u64().unwrap() > 100);
    assert_eq!(summaries[0], summaries[1]);
}
