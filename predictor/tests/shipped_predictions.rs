//! The shipped weights predict exactly as they did before the issue-13
//! switches (`predictor/tests/data/shipped_predictions.json` was computed by
//! main's code at commit 98b6906, before any of them existed): the shipped
//! config JSON reads with every new switch at its old-behaviour value, and
//! the predictions of fixed scenes (synthetic ones and the real Argoverse 2
//! sample) and a few training steps under the old training settings match
//! the stored ones.
//!
//! `DESTINE_WRITE_BASELINE=1 cargo test --workspace --test shipped_predictions`
//! rewrites the file (only ever from main's code).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use candle_core::Device;
use destine_predictor::config::PredictorConfig;
use destine_predictor::dataset::load_sample;
use destine_predictor::model::Destine;
use destine_predictor::sample::{motion_zoo, synthetic_sample, TrainSample};
use destine_predictor::train::{TrainConfig, Trainer};
use destine_predictor::Predictor;
use serde_json::{json, Value};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn baseline_path() -> PathBuf {
    root().join("tests/data/shipped_predictions.json")
}

fn scenes() -> Vec<(String, TrainSample)> {
    let mut v = vec![("synthetic_3_12".to_string(), synthetic_sample(3, 12))];
    for (i, s) in motion_zoo().into_iter().enumerate() {
        v.push((format!("zoo{i}"), s));
    }
    let av2 = load_sample(&root().join("../tests/data/av2-sample")).unwrap();
    v.push(("av2_sample".to_string(), av2));
    v
}

/// Per scene, per agent, per mode: `[x, y]` at 1.5 s and 3 s, the
/// probability and the goal, world frame.
fn predictions(model: &Destine) -> Value {
    let mut out = serde_json::Map::new();
    for (name, s) in scenes() {
        let p = model.predict(&s.scene).unwrap();
        let agents: Vec<Value> = p
            .agents
            .iter()
            .map(|a| {
                let modes: Vec<Value> = (0..a.num_modes())
                    .map(|k| {
                        let m = &a.modes[k];
                        let g = a.goals.get(k).copied().unwrap_or([0.0, 0.0]);
                        json!([
                            m[14][0],
                            m[14][1],
                            m[29][0],
                            m[29][1],
                            a.probabilities[k],
                            g[0],
                            g[1]
                        ])
                    })
                    .collect();
                json!({"id": a.id, "modes": modes})
            })
            .collect();
        out.insert(name, Value::Array(agents));
    }
    Value::Object(out)
}

/// Losses of five training steps from the seed-7 initialization under the
/// old (default) training settings, with and without teacher forcing.
fn training_losses() -> Vec<f64> {
    let samples = motion_zoo();
    let batch: Vec<_> = samples.iter().collect();
    let tc = TrainConfig {
        epochs: 10,
        batch_size: samples.len(),
        progress: false,
        seed: 7,
        ..TrainConfig::default()
    };
    let mut trainer = Trainer::new(&PredictorConfig::cpu(), &tc, samples.len()).unwrap();
    (0..5)
        .map(|i| trainer.train_step(&batch, i < 3).unwrap().loss)
        .collect()
}

fn max_diff(a: &Value, b: &Value, path: &str, worst: &mut f64) {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let d = (x.as_f64().unwrap() - y.as_f64().unwrap()).abs();
            *worst = worst.max(d);
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{path}: length");
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                max_diff(p, q, &format!("{path}[{i}]"), worst);
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(
                x.keys().collect::<Vec<_>>(),
                y.keys().collect::<Vec<_>>(),
                "{path}: keys"
            );
            for (k, p) in x {
                max_diff(p, &y[k], &format!("{path}.{k}"), worst);
            }
        }
        _ => assert_eq!(a, b, "{path}"),
    }
}

#[test]
fn shipped_weights_predict_as_before_the_switches() {
    let weights = root().join("weights/destine_cpu.safetensors");
    let model = Destine::load(&weights, &Device::Cpu).unwrap();
    assert_eq!(model.config(), &PredictorConfig::cpu());
    let now = json!({
        "predictions": predictions(&model),
        "training_losses": training_losses(),
    });
    if std::env::var_os("DESTINE_WRITE_BASELINE").is_some() {
        std::fs::write(baseline_path(), serde_json::to_string(&now).unwrap()).unwrap();
        return;
    }
    let stored: Value =
        serde_json::from_str(&std::fs::read_to_string(baseline_path()).unwrap()).unwrap();
    let mut worst_pred = 0.0;
    max_diff(
        &stored["predictions"],
        &now["predictions"],
        "predictions",
        &mut worst_pred,
    );
    let mut worst_loss = 0.0;
    max_diff(
        &stored["training_losses"],
        &now["training_losses"],
        "training_losses",
        &mut worst_loss,
    );
    eprintln!("largest deviation: predictions {worst_pred:e}, training losses {worst_loss:e}");
    // Exact on the machine that wrote the file; other CPUs may pick other
    // matrix kernels (AVX2 / AVX-512) and round differently.
    assert!(worst_pred < 1e-3, "predictions moved by {worst_pred}");
    assert!(worst_loss < 1e-4, "training losses moved by {worst_loss}");
}
