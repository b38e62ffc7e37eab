//! `destine eval` on the real Argoverse 2 sample (tests/data/av2-sample)
//! and on a freshly harvested dataset, and `destine train` on the sample,
//! through the binary.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use destine_predictor::baseline::baseline_by_name;
use destine_predictor::dataset::{find_scenario_dirs, load_sample, write_submission};
use destine_predictor::{AgentPrediction, Prediction, DT_S};
use serde_json::Value;

const AV2_ID: &str = "0a1e6f0a-1817-4a98-b02e-db8c9327d151";

fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The real AV2 sample copied into `root/<id>/` (the AV2 layout).
fn av2_dataset(root: &Path) -> PathBuf {
    let src = repo_root().join("tests/data/av2-sample");
    let dir = root.join(AV2_ID);
    std::fs::create_dir_all(&dir).unwrap();
    for name in [
        format!("scenario_{AV2_ID}.parquet"),
        format!("log_map_archive_{AV2_ID}.json"),
    ] {
        std::fs::copy(src.join(&name), dir.join(&name))
            .unwrap_or_else(|e| panic!("{}: {e}", src.join(&name).display()));
    }
    dir
}

/// The steps AV2 scenarios have after their current timestep 49 (110 in all).
const AV2_FUTURE_STEPS: usize = 60;

fn destine(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_destine"))
        .args(args)
        .output()
        .unwrap()
}

/// `destine train --train TRAIN.. --val VAL --out OUT EXTRA..`.
fn train(train: &[&Path], val: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["train".to_owned(), "--train".to_owned()];
    args.extend(train.iter().map(|p| p.display().to_string()));
    for (flag, path) in [("--val", val), ("--out", out)] {
        args.push(flag.to_owned());
        args.push(path.display().to_string());
    }
    args.extend(extra.iter().map(|s| (*s).to_owned()));
    destine(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

fn eval_json(args: &[&str], json: &Path) -> Value {
    let mut all = vec!["eval"];
    all.extend_from_slice(args);
    let json_s = json.to_str().unwrap();
    all.extend_from_slice(&["--json", json_s]);
    let out = destine(&all);
    assert!(
        out.status.success(),
        "destine {all:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("minFDE") && stdout.contains("K=6"),
        "{stdout}"
    );
    serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
}

const METRICS: [&str; 9] = [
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

/// `by_trajectory_type` holds WOMD's types only, and their agents add up to
/// all of them; returns it.
fn assert_types_add_up(v: &Value) -> &serde_json::Map<String, Value> {
    let by_type = v["by_trajectory_type"].as_object().unwrap();
    let known = [
        "stationary",
        "straight",
        "straight_left",
        "straight_right",
        "left_turn",
        "left_u_turn",
        "right_turn",
        "right_u_turn",
    ];
    assert!(by_type.keys().all(|k| known.contains(&k.as_str())), "{v}");
    let per_type: u64 = by_type
        .values()
        .map(|m| m["k1"]["count"].as_u64().unwrap())
        .sum();
    assert_eq!(Some(per_type), v["agents"].as_u64(), "{v}");
    by_type
}

fn assert_finite_metrics(v: &Value) {
    for k in ["k1", "k6"] {
        for m in METRICS {
            let x = v["metrics"][k][m]
                .as_f64()
                .unwrap_or_else(|| panic!("metrics.{k}.{m} missing or null: {v}"));
            assert!(x.is_finite() && x >= 0.0, "metrics.{k}.{m} = {x}");
        }
    }
}

#[test]
fn eval_cv_on_the_real_av2_sample_gives_finite_metrics() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    av2_dataset(&data);
    let v = eval_json(
        &["--data", data.to_str().unwrap(), "--predictor", "cv"],
        &tmp.path().join("cv.json"),
    );
    assert_eq!(v["scenarios"], 1);
    assert_eq!(v["predictor"], "cv");
    let agents = v["agents"].as_u64().unwrap();
    assert!(agents >= 1, "{v}");
    assert_eq!(v["agents_missing"], 0);
    assert_eq!(v["metrics"]["k1"]["count"].as_u64(), Some(agents));
    // A predictor is scored over its own 3 s unless asked otherwise.
    assert_eq!(v["horizon_steps"], 30);
    assert_eq!(v["horizon_s"], 3.0);
    assert_eq!(v["horizon_from"], "predictor");
    assert!(v["metrics"]["k1"].get("min_de_4s_m").is_none(), "{v}");
    assert_finite_metrics(&v);
    // A constant-velocity guess 3 s ahead in city traffic: metres, not km.
    let fde = v["metrics"]["k1"]["min_fde_m"].as_f64().unwrap();
    assert!(fde < 50.0, "{fde}");
    // HOR is in percent of agents, so a multiple of 100 / agents.
    let hor = v["metrics"]["k1"]["hor_pct"].as_f64().unwrap();
    let share = hor * agents as f64 / 100.0;
    assert!((share - share.round()).abs() < 1e-9, "{hor}");
    // Per AV2 object type: the classes' agents add up to all of them.
    let by_class = v["by_class"].as_object().unwrap();
    assert!(by_class.contains_key("vehicle"), "{v}");
    let per_class: u64 = by_class
        .values()
        .map(|m| m["k1"]["count"].as_u64().unwrap())
        .sum();
    assert_eq!(per_class, agents, "{v}");
    // Per trajectory type of the truth: every scored AV2 track has a future.
    assert_types_add_up(&v);
}

/// `destine train` on two folders at once: the samples of both, the same
/// run whether they are read from the cache per batch or held in memory;
/// a folder without scenarios is an error naming it.
#[test]
fn train_cli_on_two_folders_streamed_or_in_memory_alike() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    av2_dataset(&a);
    av2_dataset(&b);
    let run = |out: &str, extra: &[&str]| {
        let out = tmp.path().join(out);
        let mut args = vec!["--preset", "cpu2", "--epochs", "1", "--batch-size", "1"];
        args.extend_from_slice(extra);
        let o = train(&[&a, &b], &a, &out, &args);
        let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(o.status.success(), "{stderr}");
        assert!(stderr.contains("on 2 samples, validating on 1"), "{stderr}");
        assert!(out.join("best.safetensors").exists());
        let curves = std::fs::read_to_string(out.join("curves.csv")).unwrap();
        let row = curves.lines().nth(1).unwrap().to_owned();
        // Every column but the wall time.
        let cols: Vec<&str> = row.split(',').collect();
        (stderr, [&cols[..7], &cols[8..]].concat().join(","))
    };
    let (log, streamed) = run("streamed", &[]);
    assert!(log.contains("indexed (read per batch)"), "{log}");
    let (log, in_memory) = run("in_memory", &["--in-memory"]);
    assert!(!log.contains("indexed"), "{log}");
    assert_eq!(streamed, in_memory);
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = train(&[&a, &empty], &a, &tmp.path().join("x"), &[]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        stderr.contains(&format!("{}: no scenario folders", empty.display())),
        "{stderr}"
    );
}

/// `--learning-rate-factor` scales the whole schedule: the rate the first of
/// two epochs ends at is half as large at 0.5; 0 is an error.
#[test]
fn train_learning_rate_factor_scales_the_schedule() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    av2_dataset(&data);
    let first_rate = |name: &str, factor: &str| {
        let out = tmp.path().join(name);
        let o = train(
            &[&data],
            &data,
            &out,
            &[
                "--preset",
                "cpu2",
                "--epochs",
                "2",
                "--batch-size",
                "1",
                "--learning-rate-factor",
                factor,
            ],
        );
        let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
        if !o.status.success() {
            return Err(stderr);
        }
        let curves = std::fs::read_to_string(out.join("curves.csv")).unwrap();
        let header: Vec<&str> = curves.lines().next().unwrap().split(',').collect();
        let col = header.iter().position(|c| *c == "learning_rate").unwrap();
        let row: Vec<&str> = curves.lines().nth(1).unwrap().split(',').collect();
        Ok(row[col].parse::<f64>().unwrap())
    };
    let full = first_rate("full", "1").unwrap();
    let half = first_rate("half", "0.5").unwrap();
    assert!(full > 0.0, "{full}");
    assert!((half / full - 0.5).abs() < 1e-3, "{half} vs {full}");
    let err = first_rate("zero", "0").unwrap_err();
    assert!(err.contains("--learning-rate-factor 0"), "{err}");
}

/// Predictions made inside the project, written as an AV2 submission and
/// scored with `--predictions --horizon-s 3`, give the same numbers as
/// `--predictor`; without `--horizon-s` the 3 s trajectories are shorter than
/// AV2's 6 s future, an error.
#[test]
fn external_predictions_score_like_the_same_predictor() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let dir = av2_dataset(&data);
    let sample = load_sample(&dir).unwrap();
    for name in ["cv", "physics6"] {
        let predictor = baseline_by_name(name).unwrap();
        let prediction = predictor.predict(&sample.scene).unwrap();
        let sub = tmp.path().join(format!("{name}_submission.parquet"));
        write_submission(&sub, &[(AV2_ID, &prediction, &sample.scored)]).unwrap();
        let inside = eval_json(
            &["--data", data.to_str().unwrap(), "--predictor", name],
            &tmp.path().join(format!("{name}.json")),
        );
        let outside = eval_json(
            &[
                "--data",
                data.to_str().unwrap(),
                "--predictions",
                sub.to_str().unwrap(),
                "--horizon-s",
                "3",
            ],
            &tmp.path().join(format!("{name}_ext.json")),
        );
        assert_eq!(outside["predictor"], "predictions");
        assert_eq!(outside["horizon_steps"], 30);
        assert_eq!(outside["horizon_from"], "horizon-s");
        assert_eq!(inside["horizon_steps"], 30);

        let out = destine(&[
            "eval",
            "--data",
            data.to_str().unwrap(),
            "--predictions",
            sub.to_str().unwrap(),
        ]);
        assert!(!out.status.success(), "a 3 s submission scored on 6 s");
        let err = String::from_utf8_lossy(&out.stderr);
        let focal = &sample.scene.agents[0].id;
        assert!(
            err.contains(&format!("{name}_submission.parquet"))
                && err.contains("predicted_trajectory_x")
                && err.contains(AV2_ID)
                && err.contains(&format!("track {focal}"))
                && err.contains("30 points")
                && err.contains("60 steps"),
            "{err}"
        );
        assert_eq!(inside["agents"], outside["agents"], "{name}");
        assert_eq!(outside["agents_missing"], 0);
        assert_eq!(
            inside["metrics"], outside["metrics"],
            "{name}: --predictor and --predictions disagree"
        );
        assert_finite_metrics(&outside);
    }
}

#[test]
fn eval_errors_name_the_bad_file() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let dir = av2_dataset(&data);
    let parquet = dir.join(format!("scenario_{AV2_ID}.parquet"));
    let bytes = std::fs::read(&parquet).unwrap();
    std::fs::write(&parquet, &bytes[..bytes.len() / 2]).unwrap();
    let out = destine(&["eval", "--data", data.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("scenario_{AV2_ID}.parquet")), "{err}");

    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = destine(&["eval", "--data", empty.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no scenario folders"), "{err}");

    let out = destine(&[
        "eval",
        "--data",
        data.to_str().unwrap(),
        "--predictions",
        tmp.path().join("missing.parquet").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("missing.parquet"), "{err}");
}

/// `destine harvest` on a tiny suite, then `destine eval` on what it wrote.
#[test]
fn harvest_cli_then_eval() {
    let tmp = tempfile::tempdir().unwrap();
    let suite = tmp.path().join("tiny.toml");
    std::fs::write(
        &suite,
        format!(
            "name = \"tiny\"\nduration_s = 35\nwarmup_s = 15\n\n[[run]]\nscenario = \"{}\"\nseeds = [3]\n",
            repo_root().join("scenarios/grid4/scenario.toml").display()
        ),
    )
    .unwrap();
    let data = tmp.path().join("data");
    let summary = tmp.path().join("harvest.json");
    let out = destine(&[
        "harvest",
        suite.to_str().unwrap(),
        "--out",
        data.to_str().unwrap(),
        "--summary",
        summary.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(
        out.status.success(),
        "harvest failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let windows = s["windows"].as_u64().unwrap();
    assert!(windows >= 2, "{s}");
    assert_eq!(s["windows_by_split"]["tiny"].as_u64(), Some(windows));
    assert_eq!(find_scenario_dirs(&data).unwrap().len() as u64, windows);
    let rows_csv = tmp.path().join("agents.csv");
    let v = eval_json(
        &[
            "--data",
            data.to_str().unwrap(),
            "--predictor",
            "physics6",
            "--agents-csv",
            rows_csv.to_str().unwrap(),
        ],
        &tmp.path().join("eval.json"),
    );
    assert_eq!(v["scenarios"].as_u64(), Some(windows));
    assert_agent_rows(&rows_csv, &v);
    assert_lane_snapping(&data, tmp.path());
    let v = eval_json(
        &["--data", data.to_str().unwrap(), "--predictor", "ctrv"],
        &tmp.path().join("eval.json"),
    );
    assert_eq!(v["scenarios"].as_u64(), Some(windows));
    assert!(v["agents"].as_u64().unwrap() >= windows);
    let fde = v["metrics"]["k1"]["min_fde_m"].as_f64().unwrap();
    assert!(fde.is_finite());
    // Harvested agents drive on the network's lanes: most CTRV points stay on it.
    let sor = v["metrics"]["k1"]["sor_pct"].as_f64().unwrap();
    assert!(sor < 50.0, "{sor}");
    // Cars wait and drive straight on grid4 and turn at its junctions; CTRV
    // is closer for the waiting ones than for the moving ones.
    let by_type = assert_types_add_up(&v);
    let fde_of = |t: &str| by_type[t]["k1"]["min_fde_m"].as_f64();
    let turned = ["left_turn", "right_turn"]
        .iter()
        .any(|t| by_type.contains_key(*t));
    assert!(turned, "{v}");
    let (Some(waiting), Some(straight)) = (fde_of("stationary"), fde_of("straight")) else {
        panic!("no stationary or no straight agents: {v}");
    };
    assert!(
        waiting < straight,
        "stationary {waiting} m, straight {straight} m"
    );
}

/// DESTINE's modes snapped onto the lanes (the default) against the same
/// weights unsnapped, on harvested SUMO windows: the report says which, and
/// since SUMO's cars drive on their lanes' centre lines, snapping brings the
/// best of six closer to them.
fn assert_lane_snapping(data: &Path, tmp: &Path) {
    let data = data.to_str().unwrap();
    let eval = |extra: &[&str]| {
        let mut args = vec!["--data", data, "--predictor", "destine"];
        args.extend_from_slice(extra);
        eval_json(&args, &tmp.join("snap.json"))
    };
    let snapped = eval(&[]);
    let plain = eval(&["--lane-snap-m", "0"]);
    assert_eq!(
        snapped["predictor_info"]["lane_snap_m"].as_f64(),
        Some(2.5),
        "{snapped}"
    );
    assert!(
        plain["predictor_info"].get("lane_snap_m").is_none(),
        "{plain}"
    );
    assert_eq!(snapped["agents"], plain["agents"]);
    let k6 = |v: &Value| {
        v["by_class"]["vehicle"]["k6"]["min_fde_m"]
            .as_f64()
            .unwrap()
    };
    assert_ne!(k6(&snapped), k6(&plain), "snapping changed nothing");
    assert!(
        k6(&snapped) < k6(&plain),
        "snapped {} m, plain {} m",
        k6(&snapped),
        k6(&plain)
    );
    let out = destine(&[
        "eval",
        "--data",
        data,
        "--predictor",
        "cv",
        "--lane-snap-m",
        "1",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--lane-snap-m 1 is for DESTINE only"), "{err}");
}

/// `--agents-csv`'s rows against the report `v` of the same run: one per
/// scored agent, their means the report's, the best of six never worse than
/// the most probable, the miss its FDE over 2 m, the along / across split
/// the best mode's whole FDE, its distance off the truth's path at most that
/// FDE, and the six modes' least distance off the path at most the best's.
fn assert_agent_rows(path: &Path, v: &Value) {
    let mut reader = csv::Reader::from_path(path).unwrap();
    let header = reader.headers().unwrap().clone();
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let (k1, k6, miss, along, across) = (
        col("k1_fde_m"),
        col("k6_min_fde_m"),
        col("k6_miss"),
        col("k6_along_m"),
        col("k6_across_m"),
    );
    let (path_off, route_off) = (col("k6_path_off_m"), col("k6_route_off_m"));
    let num = |r: &csv::StringRecord, i: usize| r[i].parse::<f64>().unwrap();
    let (mut n, mut sum_k1, mut sum_k6) = (0u64, 0.0, 0.0);
    for r in reader.records() {
        let r = r.unwrap();
        let (f1, f6) = (num(&r, k1), num(&r, k6));
        assert!(f6 <= f1 + 1e-9, "{r:?}");
        assert_eq!(&r[miss], if f6 > 2.0 { "true" } else { "false" }, "{r:?}");
        let split = num(&r, along).hypot(num(&r, across));
        assert!((split - f6).abs() < 1e-6, "{split} vs {f6}: {r:?}");
        let off = num(&r, path_off).abs();
        assert!(off <= f6 + 1e-9, "{r:?}");
        assert!(num(&r, route_off) <= off + 1e-9, "{r:?}");
        n += 1;
        sum_k1 += f1;
        sum_k6 += f6;
    }
    assert_eq!(Some(n), v["agents"].as_u64());
    let mean = |k: &str| v["metrics"][k]["min_fde_m"].as_f64().unwrap();
    assert!((sum_k1 / n as f64 - mean("k1")).abs() < 1e-9, "{v}");
    assert!((sum_k6 / n as f64 - mean("k6")).abs() < 1e-9, "{v}");
}

/// `[7]` modes of 60 steps from the agent's last observed state: constant
/// speed x factor and yaw rate, in a file order that is not the probability
/// order (the probabilities sum to 1 over all seven; K = 6 keeps six).
fn seven_mode_prediction(agent: &destine_predictor::SceneAgent) -> AgentPrediction {
    let last = agent.history.iter().rev().find(|s| s.valid).unwrap();
    let factors = [1.0, 0.7, 1.25, 0.9, 1.1, 0.5, 1.4];
    let yaw_rates = [0.0, 0.02, -0.03, 0.08, -0.08, 0.0, 0.15];
    let probabilities = vec![0.12, 0.28, 0.05, 0.22, 0.16, 0.07, 0.10];
    let modes = factors
        .iter()
        .zip(yaw_rates)
        .map(|(f, w)| {
            let (mut x, mut y, mut h) = (last.x_m, last.y_m, last.heading_rad);
            (0..AV2_FUTURE_STEPS)
                .map(|_| {
                    h += w * DT_S;
                    x += last.speed_mps * f * DT_S * h.cos();
                    y += last.speed_mps * f * DT_S * h.sin();
                    [x, y]
                })
                .collect()
        })
        .collect();
    AgentPrediction {
        id: agent.id.clone(),
        modes,
        scales_m: vec![],
        probabilities,
        goals: vec![],
        waypoints: vec![],
    }
}

/// Runs `tools/av2_score.py` (the independent scorer) and reads its JSON.
fn python_score(data: &Path, sub: &Path, horizon_steps: Option<usize>, json: &Path) -> Value {
    let py = repo_root().join(".venv/bin/python");
    let mut cmd = Command::new(&py);
    cmd.arg(repo_root().join("tools/av2_score.py"))
        .args(["--data", data.to_str().unwrap()])
        .args(["--predictions", sub.to_str().unwrap()])
        .args(["--json", json.to_str().unwrap()]);
    if let Some(n) = horizon_steps {
        cmd.args(["--horizon-steps", &n.to_string()]);
    }
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{}: {e} (run `make setup`)", py.display()));
    assert!(
        out.status.success(),
        "av2_score.py failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
}

/// Every metric the Python scorer reports, against ours, to 1e-6.
fn assert_agrees(ours: &Value, theirs: &Value, what: &str) {
    assert_eq!(ours["horizon_steps"], theirs["horizon_steps"], "{what}");
    assert_eq!(ours["agents"], theirs["agents"], "{what}");
    assert_eq!(ours["agents_missing"], theirs["agents_missing"], "{what}");
    for k in ["k1", "k6"] {
        let entry = theirs[k].as_object().unwrap();
        assert!(entry.len() >= 5, "{what}: {theirs}");
        for (name, value) in entry {
            let (a, b) = (&ours["metrics"][k][name], value);
            match (a.as_f64(), b.as_f64()) {
                (Some(a), Some(b)) => assert!(
                    (a - b).abs() < 1e-6,
                    "{what}: {k}.{name}: destine {a}, av2_score.py {b}"
                ),
                _ => panic!("{what}: {k}.{name}: destine {a}, av2_score.py {b}"),
            }
        }
    }
}

/// A 7-mode, 60-step submission for the real sample scored by `destine eval
/// --predictions` over AV2's whole 6 s future, and by the independent Python
/// scorer written from the av2-api conventions: the same numbers. The same
/// at `--horizon-s 3`, and for `--predictor cv` against its own predictions
/// written out.
#[test]
fn the_independent_av2_scorer_agrees() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let dir = av2_dataset(&data);
    let sample = load_sample(&dir).unwrap();
    let prediction = Prediction {
        agents: sample
            .scene
            .agents
            .iter()
            .map(seven_mode_prediction)
            .collect(),
    };
    let sub = tmp.path().join("seven_modes.parquet");
    write_submission(&sub, &[(AV2_ID, &prediction, &sample.scored)]).unwrap();
    let d = data.to_str().unwrap();
    let s = sub.to_str().unwrap();

    let ours = eval_json(
        &["--data", d, "--predictions", s],
        &tmp.path().join("6s.json"),
    );
    assert_eq!(ours["horizon_steps"], AV2_FUTURE_STEPS);
    assert_eq!(ours["horizon_s"], 6.0);
    assert_eq!(ours["horizon_from"], "data");
    let theirs = python_score(&data, &sub, None, &tmp.path().join("6s_py.json"));
    assert_eq!(theirs["horizon_steps"], AV2_FUTURE_STEPS);
    assert!(theirs["k6"]["min_de_6s_m"].is_f64(), "{theirs}");
    assert_agrees(&ours, &theirs, "6 s");
    // The modes are far enough apart that K = 6 and K = 1 differ, and the
    // 6 s errors are not the 3 s ones.
    assert_ne!(
        ours["metrics"]["k1"]["min_fde_m"],
        ours["metrics"]["k6"]["min_fde_m"]
    );

    let ours3 = eval_json(
        &["--data", d, "--predictions", s, "--horizon-s", "3"],
        &tmp.path().join("3s.json"),
    );
    let theirs3 = python_score(&data, &sub, Some(30), &tmp.path().join("3s_py.json"));
    assert_agrees(&ours3, &theirs3, "3 s");
    assert!(ours3["metrics"]["k6"].get("min_de_4s_m").is_none());
    assert_ne!(
        ours["metrics"]["k6"]["min_fde_m"],
        ours3["metrics"]["k6"]["min_fde_m"]
    );

    // `--predictor cv --horizon-s 2` against cv's predictions written out.
    let cv = baseline_by_name("cv")
        .unwrap()
        .predict(&sample.scene)
        .unwrap();
    let cv_sub = tmp.path().join("cv.parquet");
    write_submission(&cv_sub, &[(AV2_ID, &cv, &sample.scored)]).unwrap();
    let ours_cv = eval_json(
        &["--data", d, "--predictor", "cv", "--horizon-s", "2"],
        &tmp.path().join("cv2.json"),
    );
    assert_eq!(ours_cv["horizon_from"], "horizon-s");
    let theirs_cv = python_score(&data, &cv_sub, Some(20), &tmp.path().join("cv2_py.json"));
    assert_agrees(&ours_cv, &theirs_cv, "cv 2 s");
}

/// A horizon the predictor or the data cannot cover is an error.
#[test]
fn horizons_beyond_the_predictions_or_the_data_are_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    av2_dataset(&data);
    let d = data.to_str().unwrap();
    let out = destine(&["eval", "--data", d, "--predictor", "cv", "--horizon-s", "6"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("predictor cv") && err.contains("30 points") && err.contains("60 steps"),
        "{err}"
    );
    let out = destine(&["eval", "--data", d, "--predictor", "cv", "--horizon-s", "7"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(AV2_ID) && err.contains("has 60 steps"),
        "{err}"
    );
    for bad in ["0", "-1", "0.25", "nan"] {
        let arg = format!("--horizon-s={bad}");
        let out = destine(&["eval", "--data", d, "--predictor", "cv", &arg]);
        assert!(!out.status.success(), "--horizon-s {bad} accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--horizon-s"), "{bad}: {err}");
    }
}

/// `destine average`: the mean of a model with itself scores as the model
/// does, the mean of two rounds is a loadable model of its own, and files
/// under different configs or missing are errors naming them.
#[test]
fn average_cli_writes_weights_that_eval_loads() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    av2_dataset(&data);
    let weights = |name: &str| {
        repo_root()
            .join("predictor/weights")
            .join(format!("destine_{name}.safetensors"))
    };
    let (pj, pl) = (weights("cpu2pj"), weights("cpu2pl"));
    let average = |inputs: &[&Path], out: &Path| {
        let mut args = vec!["average"];
        args.extend(inputs.iter().map(|p| p.to_str().unwrap()));
        args.extend_from_slice(&["--out", out.to_str().unwrap()]);
        destine(&args)
    };
    let score = |w: &Path, json: &str| {
        let predictor = format!("destine:{}", w.display());
        let v = eval_json(
            &["--data", data.to_str().unwrap(), "--predictor", &predictor],
            &tmp.path().join(json),
        );
        v["metrics"]["k6"]["min_fde_m"].as_f64().unwrap()
    };
    let same = tmp.path().join("soups/same.safetensors");
    let o = average(&[&pl, &pl], &same);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(same.with_extension("config.json").exists());
    let plain = score(&pl, "pl.json");
    assert!((score(&same, "same.json") - plain).abs() < 1e-9);
    let mixed = tmp.path().join("mixed.safetensors");
    assert!(average(&[&pj, &pl], &mixed).status.success());
    let m = score(&mixed, "mixed.json");
    assert!(m.is_finite() && m != plain, "{m} vs {plain}");

    let o = average(&[&weights("cpu"), &pl], &tmp.path().join("bad.safetensors"));
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("different config"), "{err}");
    assert!(!tmp.path().join("bad.safetensors").exists());
    let missing = tmp.path().join("none.safetensors");
    let o = average(&[&pl, &missing], &tmp.path().join("bad.safetensors"));
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("none.safetensors"), "{err}");
}
