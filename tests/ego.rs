//! The ego of issue #15 against a real sumo: the scripted conflict (a red-light
//! runner crosses the ego's path at `scenarios/crossing`), `--ego auto`
//! episodes, and what the summary and the recording hold of them.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::Path;

use common::{destine, read_json, rerun_verify, scenario};
use serde_json::Value;

/// `destine run` of the crossing with the runner, the predictive planner
/// reading `predictor`; returns the summary's `ego` object.
fn crossing_ego(dir: &Path, predictor: &str, record: bool) -> Value {
    let summary = dir.join(format!("{predictor}.json"));
    let rrd = dir.join(format!("{predictor}.rrd"));
    let mut args: Vec<String> = vec![
        "run".into(),
        scenario("crossing"),
        "--predictor".into(),
        predictor.into(),
        "--planner".into(),
        "predictive".into(),
        "--behaviours".into(),
        "scenarios/crossing/red_light_runner.toml".into(),
        "--duration-s".into(),
        "45".into(),
        "--summary".into(),
        summary.display().to_string(),
    ];
    if record {
        args.extend(["--record".into(), rrd.display().to_string()]);
    }
    let out = destine(&args);
    assert!(
        out.status.success(),
        "destine run --predictor {predictor} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = read_json(&summary);
    assert_eq!(s["complete"], true);
    s["ego"].clone()
}

fn count(v: &Value, key: &str) -> u64 {
    v[key]
        .as_u64()
        .or_else(|| v[key].as_array().map(|a| a.len() as u64))
        .unwrap_or_else(|| panic!("ego.{key} missing: {v}"))
}

#[test]
fn a_red_light_runner_is_avoided_only_with_predictions() {
    let dir = tempfile::tempdir().unwrap();
    // Current positions only: the runner is seen when it is already in the
    // ego's path, too late for a comfortable stop.
    let none = crossing_ego(dir.path(), "none", false);
    assert_eq!(count(&none, "episodes"), 1, "{none}");
    assert!(
        count(&none, "collisions") >= 1 || count(&none, "hard_brakes") >= 1,
        "without predictions the ego should brake late or collide: {none}"
    );
    // With predictions it slows in time: no collision, no hard brake, and
    // the route still completed.
    for predictor in ["cv", "destine"] {
        let ego = crossing_ego(dir.path(), predictor, predictor == "cv");
        assert_eq!(count(&ego, "collisions"), 0, "{predictor}: {ego}");
        assert_eq!(count(&ego, "hard_brakes"), 0, "{predictor}: {ego}");
        assert_eq!(count(&ego, "routes_completed"), 1, "{predictor}: {ego}");
        assert!(
            ego["progress_m"].as_f64().unwrap() > 550.0,
            "{predictor}: {ego}"
        );
        // The runner is the closest call, and it came close.
        let calls = ego["closest_calls"].as_array().unwrap();
        assert_eq!(calls[0]["other"], "runner", "{predictor}: {ego}");
        assert!(
            calls[0]["ttc_s"].as_f64().unwrap() < 3.0,
            "{predictor}: {ego}"
        );
    }
    // The recording holds the plan, the speed scalars and the summary's ego.
    let rrd = dir.path().join("cv.rrd");
    rerun_verify(&rrd);
    let contents = destine_sim::rrd_read::read_recording(&rrd).unwrap();
    for entity in [
        "ego/plan",
        "ego/speed_mps",
        "ego/plan_speed_mps",
        "ego/ttc_s",
    ] {
        assert!(
            contents.components_of(entity).is_some(),
            "{entity} is not in the recording"
        );
    }
    assert!(contents
        .events
        .iter()
        .any(|e| e.text.contains("ego episode 1: ego")));
    // The last progress scalar is the summary's progress.
    let cv = &read_json(&dir.path().join("cv.json"))["ego"];
    let last = contents.metrics_last["ego/progress_m"].value;
    assert!(
        (last - cv["progress_m"].as_f64().unwrap()).abs() < 1.0,
        "{last} vs {cv}"
    );
    // inspect lists the closest call and draws it.
    let png = dir.path().join("png");
    let out = destine(&[
        "inspect",
        &rrd.display().to_string(),
        "--png",
        &png.display().to_string(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("ego (ego, planner predictive)  1 episodes"),
        "{text}"
    );
    assert!(text.contains("ego and runner  TTC"), "{text}");
    let drawn: Vec<String> = std::fs::read_dir(&png)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("ego_close_call_01_step"))
        .collect();
    assert_eq!(drawn.len(), 1, "{drawn:?}");
}

#[test]
fn auto_ego_episodes_are_deterministic_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str| -> Value {
        let summary = dir.path().join(format!("{name}.json"));
        let out = destine(&[
            "run",
            &common::grid4(),
            "--predictor",
            "cv",
            "--ego",
            "auto",
            "--duration-s",
            "90",
            "--warmup-s",
            "20",
            "--summary",
            &summary.display().to_string(),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        read_json(&summary)["ego"].clone()
    };
    let a = run("a");
    let b = run("b");
    assert!(count(&a, "episodes") >= 1, "{a}");
    assert!(a["progress_m"].as_f64().unwrap() > 100.0, "{a}");
    assert_eq!(a["select"], "auto");
    assert_eq!(a["planner"], "predictive");
    // The same scenario and seed: the same episodes, to the metre.
    assert_eq!(a, b);
    // Per behaviour: with nothing injected, every step counts for `none`.
    assert_eq!(
        a["by_behaviour"]["none"]["progress_m"], a["progress_m"],
        "{a}"
    );
}

#[test]
fn the_ego_suite_runs_each_planner_and_repeats_behaviours_near_the_ego() {
    let dir = tempfile::tempdir().unwrap();
    let out = destine(&[
        "suite",
        "scenarios/suites/ego_ood.toml",
        "--shard",
        "0/3",
        "--predictor",
        "cv",
        "--no-record",
        "--jobs",
        "2",
        "--out",
        &dir.path().display().to_string(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The suite's planners: one run per planner, keyed predictor@planner.
    let suite = read_json(&dir.path().join("suite_ego_ood_shard_0_of_3.json"));
    let by = &suite["by_predictor"];
    for key in ["cv@sumo", "cv@predictive"] {
        let ego = &by[key]["ego"];
        assert!(count(ego, "episodes") >= 2, "{key}: {ego}");
        assert!(ego["progress_m"].as_f64().unwrap() > 500.0, "{key}: {ego}");
        // Behaviours acted near the ego (within 50 m): their own rows.
        let behaviours = ego["by_behaviour"].as_object().unwrap();
        assert!(
            behaviours.keys().any(|b| b != "none"),
            "{key}: no behaviour near the ego: {ego}"
        );
    }
    assert_eq!(by["cv@sumo"]["ego"]["planner"], "sumo");
    assert!(
        stdout.contains("ego: predictor@planner x behaviour"),
        "{stdout}"
    );
    // every_s repeats an injection: many red-light runners in one run.
    let run = read_json(&dir.path().join("random_s301_cv_predictive.json"));
    let injections = run["recovery"]["red_light_running"]["injections"]
        .as_u64()
        .unwrap();
    assert!(injections >= 5, "{}", run["recovery"]);
}
