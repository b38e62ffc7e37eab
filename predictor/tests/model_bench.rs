//! Prints predictor timings; run with
//! `cargo test -p destine-predictor --release --test model_bench -- --ignored --nocapture`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use destine_predictor::model::bench_predict;
use destine_predictor::train::bench_train;

#[test]
#[ignore = "timing, not a check; run explicitly with --release"]
fn print_predict_timings() {
    for preset in ["cpu", "paper"] {
        for n in [8, 32, 64, 128, 256] {
            let ms = bench_predict(preset, n, 5).unwrap();
            println!("preset={preset} agents={n} ms_per_scene={ms:.2}");
        }
    }
}

#[test]
#[ignore = "timing, not a check; run explicitly with --release"]
fn print_train_throughput() {
    for preset in ["cpu", "paper"] {
        let sps = bench_train(preset, 8, 16, 3).unwrap();
        println!("preset={preset} batch=8 agents=16 train_samples_per_s={sps:.2}");
    }
}

#[test]
fn bench_runs() {
    let ms = bench_predict("cpu", 8, 1).unwrap();
    assert!(ms.is_finite() && ms > 0.0);
}
