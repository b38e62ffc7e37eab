//! `destine eval` on the real Argoverse 2 sample (tests/data/av2-sample)
//! and on a freshly harvested dataset, through the binary.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use destine_predictor::baseline::baseline_by_name;
use destine_predictor::dataset::{find_scenario_dirs, load_sample, write_submission};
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

fn destine(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_destine"))
        .args(args)
        .output()
        .unwrap()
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
    assert_finite_metrics(&v);
    // A constant-velocity guess 3 s ahead in city traffic: metres, not km.
    let fde = v["metrics"]["k1"]["min_fde_m"].as_f64().unwrap();
    assert!(fde < 50.0, "{fde}");
    // HOR is in percent of agents, so a multiple of 100 / agents.
    let hor = v["metrics"]["k1"]["hor_pct"].as_f64().unwrap();
    let share = hor * agents as f64 / 100.0;
    assert!((share - share.round()).abs() < 1e-9, "{hor}");
}

/// Predictions made inside the project, written as an AV2 submission and
/// scored with `--predictions`, give the same numbers as `--predictor`.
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
            ],
            &tmp.path().join(format!("{name}_ext.json")),
        );
        assert_eq!(outside["predictor"], "predictions");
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
}
