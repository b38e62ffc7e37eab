//! The two SUMO backends through the binary: `trace` and `run` give the
//! same results in process (libsumo) and over TCP (traci).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use common::{grid4, root};
use serde_json::Value;

/// `destine ARGS`, which must succeed.
fn destine(args: &[&str]) {
    let out = common::destine(args);
    assert!(
        out.status.success(),
        "destine {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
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

/// Every file under `dir` (relative path -> bytes).
fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// `harvest --jobs 2` with libsumo harvests each run in a child process;
/// it writes the same files as TCP in one process, and the same counts.
#[test]
fn harvest_jobs_in_child_processes_write_the_same_windows() {
    let dir = tempfile::tempdir().unwrap();
    let suite = write_suite(dir.path());
    let mut trees = Vec::new();
    let mut summaries = Vec::new();
    for (name, extra) in [
        ("children", vec!["--jobs", "2"]),
        ("tcp", vec!["--jobs", "1", "--backend", "traci"]),
    ] {
        let out = dir.path().join(name);
        let summary = dir.path().join(format!("{name}.json"));
        let mut args = vec![
            "harvest",
            suite.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--stride-s",
            "4",
            "--quiet",
            "--summary",
            summary.to_str().unwrap(),
        ];
        args.extend(extra);
        destine(&args);
        trees.push(tree(&out));
        summaries.push(common::read_json(&summary));
    }
    assert!(trees[0].len() >= 8, "{} files", trees[0].len());
    assert!(
        trees[0].keys().all(|k| !k.contains(".harvest-job")),
        "a job's result file stays behind"
    );
    assert_eq!(
        trees[0].keys().collect::<Vec<_>>(),
        trees[1].keys().collect::<Vec<_>>()
    );
    for (k, v) in &trees[0] {
        assert!(
            v == &trees[1][k],
            "{k} differs between libsumo children and TCP"
        );
    }
    for key in [
        "windows",
        "windows_skipped",
        "rows",
        "bytes",
        "vehicle_steps",
        "windows_by_scenario",
    ] {
        assert_eq!(summaries[0][key], summaries[1][key], "{key}");
    }
    let runs = |v: &Value| {
        v["runs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["run_id"].clone())
            .collect::<Vec<_>>()
    };
    assert_eq!(runs(&summaries[0]), runs(&summaries[1]));
}
