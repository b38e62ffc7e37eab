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

fn write_suite(dir: &std::path::Path) -> PathBuf {
    let suite = dir.join("pair.toml");
    std::fs::write(
        &suite,
        format!(
            "name = \"pair\"\nduration_s = 40\nwarmup_s = 10\n[[run]]\nscenario = \"{}\"\nseeds = [1, 2]\n",
            grid4()
        ),
    )
    .unwrap();
    suite
}

/// `suite --jobs 2` with libsumo runs each job in a child process; its
/// results equal one process running them in turn, and TCP side by side.
#[test]
fn suite_jobs_in_child_processes_give_the_same_results() {
    let dir = tempfile::tempdir().unwrap();
    let suite = write_suite(dir.path());
    let mut results = Vec::new();
    for (name, extra) in [
        ("children", vec!["--jobs", "2"]),
        ("inline", vec!["--jobs", "1"]),
        ("tcp", vec!["--jobs", "2", "--backend", "traci"]),
    ] {
        let out = dir.path().join(name);
        let mut args = vec![
            "suite",
            suite.to_str().unwrap(),
            "--predictor",
            "cv",
            "--no-record",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(extra);
        destine(&args);
        let v: Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("suite_pair.json")).unwrap())
                .unwrap();
        assert_eq!(v["complete"], true, "{name}: {v}");
        assert!(
            !out.join("grid4_s1_cv.job.json").exists(),
            "{name}: the job's result file stays behind"
        );
        results.push(v["by_predictor"].clone());
    }
    assert!(results[0]["cv"]["scored"].as_u64().unwrap() > 100);
    assert_eq!(results[0], results[1], "children against one process");
    assert_eq!(results[0], results[2], "libsumo children against TCP");
}
