//! The shipped DESTINE weights (predictor/weights/destine_cpu.safetensors):
//! they load under the cpu preset, they are not the random initialization,
//! and on freshly harvested windows of the held-out `test` suite they beat
//! constant velocity, through the binary's default `--predictor destine`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::process::Command;

use candle_core::Device;
use destine_predictor::config::PredictorConfig;
use destine_predictor::model::Destine;
use destine_predictor::Predictor;
use serde_json::Value;

fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn weights() -> PathBuf {
    let p = repo_root().join("predictor/weights/destine_cpu.safetensors");
    assert!(
        p.is_file(),
        "{} is missing: the shipped weights are made with `make train` (see predictor/weights/README.md)",
        p.display()
    );
    p
}

fn destine(args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_destine"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "destine {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn shipped_weights_load_and_are_trained() {
    let model = Destine::load(&weights(), &Device::Cpu).unwrap();
    assert_eq!(model.config(), &PredictorConfig::cpu());
    // Every tensor of the random initialization (the training seed, 42, and
    // seed 0 for good measure) differs from the shipped one.
    let shipped = model.named_tensors().unwrap();
    for seed in [0, 42] {
        let init = Destine::new(&PredictorConfig::cpu(), seed, &Device::Cpu).unwrap();
        let init: std::collections::HashMap<_, _> =
            init.named_tensors().unwrap().into_iter().collect();
        let mut moved = 0;
        for (name, t) in &shipped {
            let d = destine_predictor::nn::max_abs_diff(t, &init[name]).unwrap();
            if d > 1e-4 {
                moved += 1;
            }
        }
        assert!(
            moved * 10 >= shipped.len() * 9,
            "only {moved} of {} tensors differ from the seed-{seed} initialization",
            shipped.len()
        );
    }
    // A known scene: finite predictions, probabilities summing to 1.
    let sample = destine_predictor::sample::synthetic_sample(3, 12);
    let p = model.predict(&sample.scene).unwrap();
    assert_eq!(p.agents.len(), 12);
    for a in &p.agents {
        let s: f64 = a.probabilities.iter().sum();
        assert!((s - 1.0).abs() < 1e-4, "{s}");
        for mode in &a.modes {
            assert!(mode.iter().all(|xy| xy[0].is_finite() && xy[1].is_finite()));
        }
    }
}

#[test]
fn shipped_weights_beat_constant_velocity_on_held_out_windows() {
    weights();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    // One run of the test suite (an unseen network): 36 windows.
    let suite = repo_root().join("scenarios/suites/test.toml");
    destine(&[
        "harvest",
        suite.to_str().unwrap(),
        "--out",
        data.to_str().unwrap(),
        "--shard",
        "0/8",
        "--quiet",
    ]);
    let eval = |predictor: &str| -> Value {
        let json = tmp.path().join(format!("{predictor}.json"));
        let out = destine(&[
            "eval",
            "--data",
            data.to_str().unwrap(),
            "--predictor",
            predictor,
            "--json",
            json.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.contains("UNTRAINED"), "{err}");
        serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
    };
    let cv = eval("cv");
    let ours = eval("destine");
    assert!(ours["agents"].as_u64().unwrap() > 100, "{ours}");
    let m = |v: &Value, k: &str, name: &str| v["metrics"][k][name].as_f64().unwrap();
    let (cv1, d1, d6) = (
        m(&cv, "k1", "min_fde_m"),
        m(&ours, "k1", "min_fde_m"),
        m(&ours, "k6", "min_fde_m"),
    );
    assert!(d1 < cv1, "K=1 minFDE: destine {d1:.3} m, cv {cv1:.3} m");
    assert!(
        d6 < 0.6 * cv1,
        "K=6 minFDE: destine {d6:.3} m, cv {cv1:.3} m"
    );
    assert!(
        m(&ours, "k6", "miss_rate") < m(&cv, "k1", "miss_rate"),
        "miss rate"
    );
}
