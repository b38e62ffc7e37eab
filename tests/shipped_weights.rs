//! The shipped DESTINE weights. `destine_cpu2pw.safetensors` (the default of
//! `--predictor destine`: `destine_cpu2.safetensors` of issue #13, trained on
//! the procedural and RESCO networks, fine-tuned with people, shown the
//! crossings, fine-tuned where cars meet people, then with vehicles seeing
//! only the pedestrians within 10 m, for issue #16 (`destine_cpu2pn`),
//! trained on over the whole harvest toward convergence (`destine_cpu2pf`),
//! given the lanes' light states and weighing the manoeuvring agents
//! more (`destine_cpu2pfm`), then with vehicles seeing only the pedestrians
//! on the roadway (`destine_cpu2pfr`), then trained with more networks,
//! `destine_cpu2pfx`, more again, `destine_cpu2pfz`, more again,
//! `destine_cpu2pg`, then with more real demand and other car-following
//! models, `destine_cpu2pi`, seven more epochs on that data,
//! `destine_cpu2pj`, `destine_cpu2pl`, `destine_cpu2pmb`, `destine_cpu2po`
//! and `destine_cpu2pt`, and one with more fast networks, `destine_cpu2pw`):
//! it loads under the cpu2 preset with crossings, that
//! radius, the lights and the roadway switch, it is not the random
//! initialization, and
//! on freshly harvested windows of the held-out `test` suite it beats
//! physics6 at K = 6 and constant velocity at K = 1. `destine_cpu2` loads
//! as trained too. The older `destine_cpu.safetensors` (cpu preset, six
//! small networks) loads and on the same windows beats constant velocity.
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

/// The weights before issue #13.
fn cpu_weights() -> PathBuf {
    shipped("destine_cpu.safetensors")
}

fn shipped(file: &str) -> PathBuf {
    let p = repo_root().join("predictor/weights").join(file);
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
    trained(&cpu_weights(), &PredictorConfig::cpu());
    for file in ["destine_cpu2.safetensors", "destine_cpu2p.safetensors"] {
        trained(&shipped(file), &PredictorConfig::cpu2());
    }
    // cpu2p with the lanes' traffic-light states (`train --lane-signals`).
    let mut signals = PredictorConfig::cpu2();
    signals.lane_features.signals = true;
    trained(&shipped("destine_cpu2ps.safetensors"), &signals);
    // cpu2p shown the pedestrian crossings (`train --lane-crossings`).
    let mut crossings = PredictorConfig::cpu2();
    crossings.lanes_keep_crossings = true;
    trained(&shipped("destine_cpu2pc.safetensors"), &crossings);
    // cpu2pc fine-tuned where cars meet people.
    trained(&shipped("destine_cpu2pp.safetensors"), &crossings);
    // cpu2pp fine-tuned with vehicles seeing the pedestrians within 10 m
    // only, and the default: that trained on over the whole harvest.
    let radius = PredictorConfig {
        pedestrian_neighbor_radius_m: Some(10.0),
        ..crossings
    };
    for file in ["destine_cpu2pn.safetensors", "destine_cpu2pf.safetensors"] {
        trained(&shipped(file), &radius);
    }
    // cpu2pf given the lanes' traffic-light states, fine-tuned with the
    // manoeuvring agents weighing twice.
    let mut lights = radius;
    lights.lane_features.signals = true;
    trained(&shipped("destine_cpu2pfm.safetensors"), &lights);
    // That fine-tuned on with vehicles shown only the pedestrians on the
    // roadway, that trained with more networks (session 21), that trained
    // with more again (session 22), and the default: more again (session 23).
    let roadway = PredictorConfig {
        pedestrian_neighbors_on_roadway: true,
        ..lights
    };
    trained(&shipped("destine_cpu2pfr.safetensors"), &roadway);
    trained(&shipped("destine_cpu2pfx.safetensors"), &roadway);
    trained(&shipped("destine_cpu2pfz.safetensors"), &roadway);
    trained(&shipped("destine_cpu2pg.safetensors"), &roadway);
    trained(&shipped("destine_cpu2pl.safetensors"), &roadway);
    trained(&shipped("destine_cpu2pmb.safetensors"), &roadway);
    trained(&shipped("destine_cpu2po.safetensors"), &roadway);
    trained(&shipped("destine_cpu2pt.safetensors"), &roadway);
    trained(&shipped("destine_cpu2pw.safetensors"), &roadway);
}

/// `weights` load under `config`, differ from the random initialization and
/// predict a known scene sensibly.
fn trained(weights: &std::path::Path, config: &PredictorConfig) {
    let model = Destine::load(weights, &Device::Cpu).unwrap();
    assert_eq!(model.config(), config);
    // Every tensor of the random initialization (the training seed, 42, and
    // seed 0 for good measure) differs from the shipped one.
    let shipped = model.named_tensors().unwrap();
    for seed in [0, 42] {
        let init = Destine::new(config, seed, &Device::Cpu).unwrap();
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

/// Freshly harvested windows of one run of the held-out `test` suite (36
/// windows of the `random` network, never trained on).
fn held_out_windows() -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let suite = repo_root().join("scenarios/suites/test.toml");
    destine(&[
        "harvest",
        suite.to_str().unwrap(),
        "--out",
        data.to_str().unwrap(),
        "--shard",
        "0/10",
        "--quiet",
    ]);
    (tmp, data)
}

/// `destine eval --predictor P [extra]` on `data`, its JSON.
fn eval(dir: &std::path::Path, data: &std::path::Path, predictor: &str, extra: &[&str]) -> Value {
    let json = dir.join(format!("{predictor}-{}.json", extra.len()));
    let mut args = vec![
        "eval",
        "--data",
        data.to_str().unwrap(),
        "--predictor",
        predictor,
        "--json",
        json.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let out = destine(&args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("UNTRAINED"), "{err}");
    serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
}

fn metric(v: &Value, k: &str, name: &str) -> f64 {
    v["metrics"][k][name].as_f64().unwrap()
}

#[test]
fn the_older_cpu_weights_beat_constant_velocity_on_held_out_windows() {
    let w = cpu_weights();
    let (tmp, data) = held_out_windows();
    let cv = eval(tmp.path(), &data, "cv", &[]);
    let ours = eval(
        tmp.path(),
        &data,
        "destine",
        &["--weights", w.to_str().unwrap()],
    );
    assert!(ours["agents"].as_u64().unwrap() > 100, "{ours}");
    let m = metric;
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

/// Issue #13's bar on held-out windows, for the default weights: K = 6
/// minFDE at most 0.75x physics6's, K = 1 at most 0.85x constant
/// velocity's, fewer misses than physics6.
#[test]
fn the_default_cpu2_weights_beat_physics6_on_held_out_windows() {
    shipped("destine_cpu2pw.safetensors");
    let (tmp, data) = held_out_windows();
    let cv = eval(tmp.path(), &data, "cv", &[]);
    let physics = eval(tmp.path(), &data, "physics6", &[]);
    let ours = eval(tmp.path(), &data, "destine", &[]);
    assert!(ours["agents"].as_u64().unwrap() > 100, "{ours}");
    let (p6, d6) = (
        metric(&physics, "k6", "min_fde_m"),
        metric(&ours, "k6", "min_fde_m"),
    );
    assert!(
        d6 <= 0.75 * p6,
        "K=6 minFDE: destine {d6:.3} m, physics6 {p6:.3} m"
    );
    let (c1, d1) = (
        metric(&cv, "k1", "min_fde_m"),
        metric(&ours, "k1", "min_fde_m"),
    );
    assert!(
        d1 <= 0.85 * c1,
        "K=1 minFDE: destine {d1:.3} m, cv {c1:.3} m"
    );
    let (pm, dm) = (
        metric(&physics, "k6", "miss_rate"),
        metric(&ours, "k6", "miss_rate"),
    );
    assert!(dm < pm, "K=6 miss rate: destine {dm:.3}, physics6 {pm:.3}");
}
