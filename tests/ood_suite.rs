//! The `ood` suite (scenarios/suites/ood.toml) with the constant-velocity
//! baseline: a `by_behaviour` entry for every scheduled behaviour, and
//! larger errors under injected behaviours than under `none`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every behaviour kind scheduled anywhere in the suite manifest.
fn scheduled(manifest: &str) -> BTreeSet<String> {
    let v: toml::Value = toml::from_str(manifest).unwrap();
    let mut out = BTreeSet::new();
    for run in v["run"].as_array().unwrap() {
        for b in run
            .get("behaviours")
            .and_then(|b| b.as_array())
            .into_iter()
            .flatten()
        {
            out.insert(b["kind"].as_str().unwrap().to_string());
        }
    }
    out
}

#[test]
fn ood_suite_scores_every_behaviour_and_cv_suffers_under_them() {
    let manifest = root().join("scenarios/suites/ood.toml");
    let behaviours = scheduled(&std::fs::read_to_string(&manifest).unwrap());
    assert_eq!(behaviours.len(), 10, "ood.toml schedules {behaviours:?}");
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_destine"))
        .current_dir(root())
        .arg("suite")
        .arg(&manifest)
        .args(["--predictor", "cv", "--jobs", "2", "--out"])
        .arg(dir.path())
        .output()
        .expect("running destine");
    assert!(
        out.status.success(),
        "destine suite failed:\nstdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(dir.path().join("suite_ood.json")).unwrap();
    let s: Value = serde_json::from_str(&text).unwrap();
    let cv = &s["by_predictor"]["cv"];
    assert!(cv["complete"].as_bool().unwrap(), "a run was cut short");
    let by = cv["by_behaviour"].as_object().expect("by_behaviour");
    for b in behaviours
        .iter()
        .chain(std::iter::once(&"none".to_string()))
    {
        assert!(
            by.contains_key(b),
            "by_behaviour lacks {b}: {:?}",
            by.keys()
        );
        assert!(
            by[b]["k1"]["count"].as_u64().unwrap() > 0,
            "{b}: nothing scored"
        );
    }
    let fde1 = |b: &str| by[b]["k1"]["min_fde_m"].as_f64().unwrap();
    let n1 = |b: &str| by[b]["k1"]["count"].as_u64().unwrap() as f64;
    let none = fde1("none");
    // Pooled over every injected behaviour (count-weighted mean).
    let (sum, n) = behaviours
        .iter()
        .fold((0.0, 0.0), |(s, n), b| (s + fde1(b) * n1(b), n + n1(b)));
    let pooled = sum / n;
    let mut not_larger = Vec::new();
    for b in &behaviours {
        eprintln!("cv K=1 minFDE {b:<20} {:.3} m (n = {})", fde1(b), n1(b));
        if fde1(b) <= none {
            not_larger.push(b.clone());
        }
    }
    eprintln!(
        "cv K=1 minFDE {:<20} {none:.3} m (n = {})",
        "none",
        n1("none")
    );
    eprintln!(
        "cv K=1 minFDE {:<20} {pooled:.3} m (n = {n})",
        "(injected, pooled)"
    );
    assert!(
        pooled > none,
        "pooled injected K=1 minFDE {pooled:.3} m is not above none's {none:.3} m"
    );
    assert!(
        not_larger.len() <= 2,
        "K=1 minFDE not above none ({none:.3} m) under {not_larger:?}"
    );
    // Recovery latencies are reported per behaviour in the run summaries.
    let runs = s["runs"].as_array().unwrap();
    let with_recovery: BTreeSet<String> = runs
        .iter()
        .filter_map(|r| r["summary"]["recovery"].as_object())
        .flat_map(|m| m.keys().cloned())
        .collect();
    assert_eq!(with_recovery, behaviours, "recovery entries");
    // Every scheduled behaviour's injection is in the recordings' events.
    let mut in_events = BTreeSet::new();
    for r in runs {
        let rrd = PathBuf::from(r["recording"].as_str().expect("a recording"));
        let contents = destine_sim::rrd_read::read_recording(&rrd).unwrap();
        for e in &contents.events {
            for b in &behaviours {
                if e.text.contains(&format!("{b}:")) {
                    in_events.insert(b.clone());
                }
            }
        }
    }
    assert_eq!(in_events, behaviours, "behaviours found in the events");
}
