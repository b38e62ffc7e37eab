//! The closed loop end to end: the `destine` binary against a real sumo,
//! recordings read back from the file, faults, determinism, suites.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeSet;

use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;

mod common;
use common::{children_named, destine, grid4, ok, read_json, rerun_verify};

const SUMMARY_KEYS: [&str; 11] = [
    "scenario",
    "seed",
    "predictor",
    "complete",
    "steps",
    "sim_time_s",
    "wall_s",
    "agents_seen",
    "scored",
    "metrics",
    "by_behaviour",
];
const METRIC_KEYS: [&str; 9] = [
    "min_ade_m",
    "min_fde_m",
    "miss_rate",
    "brier_min_fde_m",
    "min_de_1s_m",
    "min_de_2s_m",
    "min_de_3s_m",
    "hor_pct",
    "sor_pct",
];

fn check_summary_shape(s: &Value) {
    let keys: BTreeSet<&str> = s.as_object().unwrap().keys().map(String::as_str).collect();
    for k in SUMMARY_KEYS {
        assert!(keys.contains(k), "summary lacks {k}: {s}");
    }
    for k in ["k1", "k6"] {
        for m in METRIC_KEYS {
            assert!(
                s["metrics"][k].get(m).is_some(),
                "summary lacks metrics.{k}.{m}"
            );
        }
    }
}

#[test]
fn run_records_and_inspect_reproduces_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("grid4_physics6.rrd");
    let summary = dir.path().join("grid4_physics6.json");
    let out = destine(&[
        "run",
        &grid4(),
        "--predictor",
        "physics6",
        "--duration-s",
        "40",
        "--warmup-s",
        "10",
        "--record",
        rrd.to_str().unwrap(),
        "--summary",
        summary.to_str().unwrap(),
    ]);
    ok(&out);
    let s = read_json(&summary);
    check_summary_shape(&s);
    assert_eq!(s["complete"], true);
    assert_eq!(s["steps"], 400);
    assert_eq!(s["predictor"], "physics6");
    // The modes' diversity (mean pairwise endpoint distance) is summarized.
    let diversity = s["metrics"]["diversity_m"].as_f64().unwrap();
    assert!(diversity > 0.1, "{diversity}");
    let scored = s["scored"].as_u64().unwrap();
    assert!(scored > 1000, "scored {scored}");
    // grid4 holds passenger cars only: one class, every scored prediction.
    assert_eq!(
        s["by_class"]["vehicle"]["k1"]["count"].as_u64(),
        Some(scored)
    );
    assert_eq!(
        s["by_class"].as_object().unwrap().len(),
        1,
        "{}",
        s["by_class"]
    );
    let fde = s["metrics"]["k1"]["min_fde_m"].as_f64().unwrap();
    assert!(fde.is_finite() && fde > 0.0);
    assert_eq!(
        s["by_behaviour"]["none"]["k1"]["count"].as_u64(),
        Some(scored)
    );
    // Per trajectory type of what the cars then did: every scored prediction
    // once; grid4's cars wait, drive on and turn, and a constant-motion
    // spread misses turns far more often than straight runs.
    let by_type = s["by_trajectory_type"].as_object().unwrap();
    let typed: u64 = by_type
        .values()
        .map(|m| m["k6"]["count"].as_u64().unwrap())
        .sum();
    assert_eq!(typed, scored, "{}", s["by_trajectory_type"]);
    let miss = |t: &str| by_type[t]["k6"]["miss_rate"].as_f64().unwrap();
    assert!(by_type.contains_key("stationary"), "{by_type:?}");
    assert!(miss("right_turn") > miss("straight"), "{by_type:?}");
    // Per coverage: every scored prediction once, under one of the three
    // keys; cars that entered within 2 s are predicted too (1 s of history
    // is enough). (None of grid4's cars arrives in these 40 s.)
    let by_coverage = s["by_coverage"].as_object().unwrap();
    let covered: u64 = by_coverage
        .values()
        .map(|m| m["k6"]["count"].as_u64().unwrap())
        .sum();
    assert_eq!(covered, scored, "{by_coverage:?}");
    for key in by_coverage.keys() {
        assert!(
            ["full", "short_history", "leaves_early"].contains(&key.as_str()),
            "{key}"
        );
    }
    for key in ["full", "short_history"] {
        assert!(by_coverage.contains_key(key), "{key}: {by_coverage:?}");
    }

    // The viewer's own tooling (rerun-sdk 0.36.3, the crate's version) accepts it.
    rerun_verify(&rrd);

    // The recording, read back from the file.
    let contents = destine_sim::rrd_read::read_recording(&rrd).unwrap();
    assert!(!contents.truncated);
    for e in [
        "map/lanes",
        "map/drivable",
        "agents",
        "predictions/modes",
        "predictions/goals",
        "metrics/k6/min_fde_m",
        "scores",
        "events",
    ] {
        assert!(contents.entities.contains_key(e), "no {e} entity");
    }
    assert_eq!(
        contents.agents.len() as u64,
        s["agents_seen"].as_u64().unwrap()
    );
    // No entity per agent: the per-step entities hold every agent.
    assert!(
        !contents.entities.keys().any(|e| e.starts_with("agents/")),
        "{:?}",
        contents.entities.keys()
    );
    assert_eq!(contents.scores.len() as u64, scored);
    assert!(contents.unreadable_scores.is_empty());

    // inspect recomputes the metrics from the recording alone.
    let out = destine(&["inspect", rrd.to_str().unwrap(), "--json"]);
    ok(&out);
    let report: Value = serde_json::from_slice(&out.stdout).expect("inspect --json");
    assert_eq!(report["scored"].as_u64(), Some(scored));
    for k in ["k1", "k6"] {
        for m in METRIC_KEYS {
            let (a, b) = (&report["metrics"][k][m], &s["metrics"][k][m]);
            match (a.as_f64(), b.as_f64()) {
                (Some(x), Some(y)) => assert!(
                    (x - y).abs() <= 1e-9 * y.abs().max(1.0),
                    "{k}.{m}: {x} vs {y}"
                ),
                _ => assert_eq!(a, b, "{k}.{m}"),
            }
        }
    }
    assert_eq!(
        report["metrics"]["diversity_m"],
        s["metrics"]["diversity_m"]
    );
    assert_eq!(
        report["summary_check"]["matches"], true,
        "{}",
        report["summary_check"]
    );
    assert_eq!(report["complete"], true);
    assert!(!report["worst"].as_array().unwrap().is_empty());
    // The text report shows the run's breakdown by trajectory type.
    let out = destine(&["inspect", rrd.to_str().unwrap()]);
    ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("by trajectory type") && text.contains("right_turn K=6"),
        "{text}"
    );
}

#[test]
fn killed_sumo_leaves_a_valid_recording_and_an_incomplete_summary() {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("killed.rrd");
    let summary = dir.path().join("killed.json");
    let child = Command::new(env!("CARGO_BIN_EXE_destine"))
        .args([
            "run",
            &grid4(),
            // DESTINE, slow enough (~6x real time) to be running at the kill.
            "--predictor",
            "destine",
            "--duration-s",
            "300",
            "--warmup-s",
            "5",
            "--record",
            rrd.to_str().unwrap(),
            "--summary",
            summary.to_str().unwrap(),
            // A sumo child to kill.
            "--backend",
            "traci",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Let it run a while, then kill its sumo.
    let start = Instant::now();
    let sumo_pid = loop {
        if let Some(p) = children_named(child.id(), "sumo").first() {
            break *p;
        }
        assert!(start.elapsed() < Duration::from_secs(30), "no sumo child");
        std::thread::sleep(Duration::from_millis(50));
    };
    std::thread::sleep(Duration::from_secs(3));
    assert!(Command::new("kill")
        .args(["-9", &sumo_pid.to_string()])
        .status()
        .unwrap()
        .success());
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success(), "a killed run must fail");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("signal 9"),
        "the error names the cause: {stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");

    let s = read_json(&summary);
    check_summary_shape(&s);
    assert_eq!(s["complete"], false);
    let steps = s["steps"].as_u64().unwrap();
    assert!(steps > 50 && steps < 3000, "steps {steps}");
    let scored = s["scored"].as_u64().unwrap();
    assert!(scored > 0, "what was scored before the kill is kept");

    let contents = destine_sim::rrd_read::read_recording(&rrd).unwrap();
    assert!(contents.entities.contains_key("map/lanes"));
    assert_eq!(contents.scores.len() as u64, scored);
    assert!(
        contents.events.iter().any(|e| e.text.contains("cut short")),
        "the fault is in the events"
    );
    let report = destine_sim::rrd_read::inspect(&rrd).unwrap();
    assert!(!report.complete);
}

fn without_wall(mut v: Value) -> Value {
    v.as_object_mut().unwrap().remove("wall_s");
    v
}

#[test]
fn same_scenario_seed_and_predictor_give_the_same_summary() {
    let dir = tempfile::tempdir().unwrap();
    let mut summaries = Vec::new();
    for i in 0..2 {
        let p = dir.path().join(format!("s{i}.json"));
        ok(&destine(&[
            "run",
            &grid4(),
            "--predictor",
            "physics6",
            "--duration-s",
            "30",
            "--warmup-s",
            "10",
            "--seed",
            "7",
            "--summary",
            p.to_str().unwrap(),
        ]));
        summaries.push(without_wall(read_json(&p)));
    }
    assert_eq!(summaries[0], summaries[1]);
    assert!(summaries[0]["scored"].as_u64().unwrap() > 0);
}

#[test]
fn suite_shards_merge_to_the_whole_suite() {
    let dir = tempfile::tempdir().unwrap();
    let suite = dir.path().join("mini.toml");
    std::fs::write(
        &suite,
        format!(
            "name = \"mini\"\nduration_s = 25\nwarmup_s = 10\n[[run]]\nscenario = \"{}\"\nseeds = [1, 2, 3]\n",
            grid4()
        ),
    )
    .unwrap();
    let whole = dir.path().join("whole");
    let shards = dir.path().join("shards");
    let s = suite.to_str().unwrap();
    ok(&destine(&[
        "suite",
        s,
        "--out",
        whole.to_str().unwrap(),
        "--predictor",
        "cv",
        "--jobs",
        "2",
        "--no-record",
    ]));
    for i in 0..2 {
        ok(&destine(&[
            "suite",
            s,
            "--out",
            shards.to_str().unwrap(),
            "--predictor",
            "cv",
            "--shard",
            &format!("{i}/2"),
            "--no-record",
        ]));
    }
    let merged = dir.path().join("merged.json");
    ok(&destine(&[
        "merge",
        shards
            .join("suite_mini_shard_0_of_2.json")
            .to_str()
            .unwrap(),
        shards
            .join("suite_mini_shard_1_of_2.json")
            .to_str()
            .unwrap(),
        "--out",
        merged.to_str().unwrap(),
    ]));
    let a = read_json(&whole.join("suite_mini.json"));
    let b = read_json(&merged);
    assert_eq!(a["runs"].as_array().unwrap().len(), 3);
    assert_eq!(a["by_predictor"], b["by_predictor"]);
    assert_eq!(
        (&a["complete"], &b["complete"]),
        (&Value::Bool(true), &Value::Bool(true))
    );
    // And a shard alone holds only its runs.
    let s0 = read_json(&shards.join("suite_mini_shard_0_of_2.json"));
    assert_eq!(s0["runs"].as_array().unwrap().len(), 2);
}

#[test]
fn suite_sets_destine_variants_side_by_side_with_a_baseline() {
    use destine_predictor::config::PredictorConfig;
    use destine_predictor::model::Destine;
    let dir = tempfile::tempdir().unwrap();
    // Two variants of the paper's goal ablation, as weights files with their
    // configs beside them (random weights: this checks the wiring).
    let base = PredictorConfig::cpu();
    let variants = base.ablation_variants();
    let learned = variants
        .iter()
        .find(|(name, _)| name.starts_with("goal=learned"))
        .expect("a learned-goal variant")
        .1
        .clone();
    let dynamic = dir.path().join("dynamic_goal.safetensors");
    let learned_path = dir.path().join("learned_goal.safetensors");
    Destine::new(&base, 1, &candle_core::Device::Cpu)
        .unwrap()
        .save(&dynamic)
        .unwrap();
    Destine::new(&learned, 1, &candle_core::Device::Cpu)
        .unwrap()
        .save(&learned_path)
        .unwrap();
    let suite = dir.path().join("mini.toml");
    std::fs::write(
        &suite,
        format!(
            "name = \"mini\"\nduration_s = 16\nwarmup_s = 10\n[[run]]\nscenario = \"{}\"\nseeds = [5]\n",
            grid4()
        ),
    )
    .unwrap();
    let out = dir.path().join("out");
    let predictors = format!(
        "cv,destine:{},destine:{}",
        dynamic.display(),
        learned_path.display()
    );
    ok(&destine(&[
        "suite",
        suite.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--predictor",
        &predictors,
        "--no-record",
    ]));
    let r = read_json(&out.join("suite_mini.json"));
    let names: BTreeSet<&str> = r["by_predictor"]
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    assert_eq!(
        names,
        BTreeSet::from(["cv", "destine:dynamic_goal", "destine:learned_goal"])
    );
    for n in &names {
        assert!(r["by_predictor"][n]["scored"].as_u64().unwrap() > 0, "{n}");
    }
    assert!(out.join("grid4_s5_destine-learned_goal.json").is_file());
}
