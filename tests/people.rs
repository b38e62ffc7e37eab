//! People in the loop end to end (issue #16): the `destine` binary on
//! `scenarios/walkers` (sidewalks, crossings, people walking) against a real
//! sumo. Per-class metrics in the summary, people as discs in the recording,
//! `inspect` recomputing the per-class metrics from the file, and harvests
//! writing pedestrians as AV2 `pedestrian` tracks.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;

use destine_predictor::dataset::{read_scenario_dir, Av2ObjectType};
use destine_predictor::AgentKind;
use serde_json::Value;

mod common;
use common::{destine, ok, read_json, rerun_verify, scenario};

#[test]
fn people_are_scored_recorded_as_discs_and_inspected_by_class() {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("walkers.rrd");
    let summary = dir.path().join("walkers.json");
    let out = destine(&[
        "run",
        &scenario("walkers"),
        "--predictor",
        "physics6",
        "--duration-s",
        "70",
        "--warmup-s",
        "40",
        "--record",
        rrd.to_str().unwrap(),
        "--summary",
        summary.to_str().unwrap(),
    ]);
    ok(&out);
    let s = read_json(&summary);
    assert_eq!(s["complete"], true);
    let count = |class: &str| s["by_class"][class]["k6"]["count"].as_u64().unwrap_or(0);
    assert!(count("pedestrian") > 200, "{}", s["by_class"]);
    assert!(count("vehicle") > 100, "{}", s["by_class"]);
    let classes: u64 = s["by_class"]
        .as_object()
        .unwrap()
        .values()
        .map(|m| m["k6"]["count"].as_u64().unwrap())
        .sum();
    assert_eq!(classes, s["scored"].as_u64().unwrap());
    // Walkers are slow: physics6's pedestrian spread ends near the truth.
    let fde = s["by_class"]["pedestrian"]["k6"]["min_fde_m"]
        .as_f64()
        .unwrap();
    assert!(fde.is_finite() && fde < 2.0, "pedestrian K=6 minFDE {fde}");

    rerun_verify(&rrd);
    let contents = destine_sim::rrd_read::read_recording(&rrd).unwrap();
    for e in ["agents", "people", "people/heading"] {
        assert!(contents.entities.contains_key(e), "no {e} entity");
    }
    let people = &contents.entities["people"];
    assert!(
        people.components.contains("Points2D:radii"),
        "{:?}",
        people.components
    );
    // Every person's agent id is `person:<sumo id>`, classed pedestrian.
    let pedestrian = AgentKind::ALL
        .iter()
        .position(|k| *k == AgentKind::Pedestrian)
        .unwrap() as u16;
    let mut by_kind: BTreeMap<bool, usize> = BTreeMap::new();
    for (id, class) in &contents.agent_classes {
        let is_person = id.starts_with("person:");
        assert_eq!(is_person, *class == pedestrian, "{id}: class {class}");
        *by_kind.entry(is_person).or_default() += 1;
    }
    assert!(by_kind.get(&true).copied().unwrap_or(0) > 10, "{by_kind:?}");
    assert_eq!(
        contents.agents.len() as u64,
        s["agents_seen"].as_u64().unwrap()
    );

    let out = destine(&["inspect", rrd.to_str().unwrap(), "--json"]);
    ok(&out);
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        report["summary_check"]["matches"], true,
        "{}",
        report["summary_check"]
    );
    assert_eq!(report["by_class"], s["by_class"]);
    let out = destine(&["inspect", rrd.to_str().unwrap()]);
    ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("pedestrian K=6"), "{text}");
}

/// The summary (written to `dir/name`) of 60 s of `walkers` after a 40 s
/// warm-up, with `extra` arguments.
fn walkers_summary(dir: &std::path::Path, name: &str, extra: &[&str]) -> Value {
    let summary = dir.join(name);
    let walkers = scenario("walkers");
    let mut args = vec![
        "run",
        &walkers,
        "--duration-s",
        "60",
        "--warmup-s",
        "40",
        "--summary",
        summary.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    ok(&destine(&args));
    read_json(&summary)
}

/// `--hide pedestrian`: SUMO still walks the people (the vehicles' motion is
/// the same), but nobody predicts or scores them, and a predictor that needs
/// no neighbours (physics6) scores the vehicles exactly as with them.
#[test]
fn hidden_people_are_simulated_but_neither_predicted_nor_scored() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, extra: &[&str]| {
        let mut args = vec!["--predictor", "physics6"];
        args.extend_from_slice(extra);
        walkers_summary(dir.path(), name, &args)
    };
    let seen = run("seen.json", &[]);
    let hidden = run("hidden.json", &["--hide", "pedestrian"]);
    assert!(seen.get("hidden").is_none(), "{}", seen["hidden"]);
    assert_eq!(hidden["hidden"], serde_json::json!(["pedestrian"]));
    assert!(
        seen["by_class"]["pedestrian"]["k6"]["count"]
            .as_u64()
            .unwrap()
            > 100
    );
    assert!(
        hidden["by_class"].get("pedestrian").is_none(),
        "{}",
        hidden["by_class"]
    );
    assert!(
        hidden["by_class"]["vehicle"]["k6"]["count"]
            .as_u64()
            .unwrap()
            > 50
    );
    assert_eq!(hidden["by_class"]["vehicle"], seen["by_class"]["vehicle"]);
    assert!(hidden["scored"].as_u64() < seen["scored"].as_u64());

    let out = destine(&["run", &scenario("walkers"), "--hide", "walker"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("walker is not an agent kind"), "{err}");
}

/// `a` and `b` have the same shape and keys, the same strings, and numbers
/// equal within 1e-6 relative (or 1e-9 absolute); `path` names the field.
fn assert_json_close(a: &Value, b: &Value, path: &str) {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(
                x.keys().collect::<Vec<_>>(),
                y.keys().collect::<Vec<_>>(),
                "{path}"
            );
            for (k, v) in x {
                assert_json_close(v, &y[k], &format!("{path}.{k}"));
            }
        }
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!(
                (x - y).abs() <= 1e-9_f64.max(1e-6 * x.abs().max(y.abs())),
                "{path}: {x} against {y}"
            );
        }
        _ => assert_eq!(a, b, "{path}"),
    }
}

/// DESTINE with every pedestrian out of the vehicles' reach
/// (`--pedestrian-neighbor-radius-m 0.1`) predicts the vehicles exactly as
/// with the people hidden from its scene: the people change a vehicle's
/// inputs only as its neighbours, not through the lanes the scene holds
/// (whose topology once depended on who stood near them). The summary
/// records the radius; a baseline refuses it.
#[test]
fn vehicles_with_people_out_of_reach_are_predicted_as_without_them() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, extra: &[&str]| walkers_summary(dir.path(), name, extra);
    let seen = run("seen.json", &[]);
    let out_of_reach = run("reach.json", &["--pedestrian-neighbor-radius-m", "0.1"]);
    let hidden = run("hidden.json", &["--hide", "pedestrian"]);
    assert_eq!(
        out_of_reach["predictor_info"]["pedestrian_neighbor_radius_m"],
        0.1
    );
    assert!(
        out_of_reach["by_class"]["pedestrian"]["k6"]["count"]
            .as_u64()
            .unwrap()
            > 100
    );
    let vehicles = |s: &Value| s["by_class"]["vehicle"].clone();
    assert!(vehicles(&hidden)["k6"]["count"].as_u64().unwrap() > 50);
    // Equal to float rounding: the people still fill the batch, and a
    // batch of another size may sum in another order (~1e-7 m).
    assert_json_close(&vehicles(&out_of_reach), &vehicles(&hidden), "");
    // With the people in reach, they do change the vehicles' predictions.
    assert_ne!(vehicles(&seen), vehicles(&hidden));

    let out = destine(&[
        "run",
        &scenario("walkers"),
        "--predictor",
        "cv",
        "--pedestrian-neighbor-radius-m",
        "5",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("is for DESTINE only"), "{err}");
}

#[test]
fn harvest_writes_people_as_pedestrian_tracks() {
    let dir = tempfile::tempdir().unwrap();
    let suite = dir.path().join("walkers.toml");
    std::fs::write(
        &suite,
        format!(
            "name = \"walkers\"\nduration_s = 60\nwarmup_s = 30\n\n[[run]]\nscenario = \"{}\"\nseeds = [5]\n",
            scenario("walkers")
        ),
    )
    .unwrap();
    let data = dir.path().join("data");
    let out = destine(&[
        "harvest",
        suite.to_str().unwrap(),
        "--out",
        data.to_str().unwrap(),
        "--quiet",
    ]);
    ok(&out);
    let mut pedestrians = 0;
    let mut windows = 0;
    for e in std::fs::read_dir(&data).unwrap().flatten() {
        if !e.path().is_dir() {
            continue;
        }
        let (sc, map) = read_scenario_dir(&e.path()).unwrap();
        windows += 1;
        for t in sc
            .tracks
            .iter()
            .filter(|t| t.track_id.starts_with("person:"))
        {
            assert_eq!(t.object_type, Av2ObjectType::Pedestrian, "{}", t.track_id);
            pedestrians += 1;
        }
        assert!(!map.pedestrian_crossings.is_empty(), "{}", sc.scenario_id);
        assert!(!map.walkable_areas.is_empty(), "{}", sc.scenario_id);
    }
    assert!(windows > 0);
    assert!(
        pedestrians > 20,
        "{pedestrians} pedestrian tracks in {windows} windows"
    );
    // Open loop scores people off-road against the walkable area, as the
    // closed loop does: people walk on it, so few constant-velocity
    // predictions leave it (against the drivable area nearly all would).
    let report = dir.path().join("eval.json");
    ok(&destine(&[
        "eval",
        "--data",
        data.to_str().unwrap(),
        "--predictor",
        "cv",
        "--json",
        report.to_str().unwrap(),
    ]));
    let r = read_json(&report);
    let hor = |class: &str| r["by_class"][class]["k1"]["hor_pct"].as_f64().unwrap();
    assert!(hor("pedestrian") < 30.0, "{}", r["by_class"]);
    // Vehicles stay on the drivable area's terms.
    assert!(hor("vehicle") < 50.0, "{}", r["by_class"]);
}
