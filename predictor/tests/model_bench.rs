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

#[test]
#[ignore = "timing, not a check; for profiling the cpu preset"]
fn print_cpu_64_repeated() {
    let ms = bench_predict("cpu", 64, 50).unwrap();
    println!("preset=cpu agents=64 ms_per_scene={ms:.2}");
}

/// Nanoseconds all threads of this process have run on a CPU (Linux), to
/// separate compute from waiting on a machine shared with other jobs.
fn process_cpu_ns() -> Option<u64> {
    let mut total = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let path = task.ok()?.path().join("schedstat");
        let s = std::fs::read_to_string(path).ok()?;
        total += s.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(total)
}

#[test]
#[ignore = "timing, not a check; run explicitly with --release"]
fn print_predict_cpu_time() {
    use destine_predictor::config::PredictorConfig;
    use destine_predictor::model::Destine;
    use destine_predictor::sample::synthetic_sample;
    use destine_predictor::Predictor;
    for preset in ["cpu", "paper"] {
        let cfg = PredictorConfig::preset(preset).unwrap();
        let model = Destine::new(&cfg, 0, &candle_core::Device::Cpu).unwrap();
        for n in [8, 32, 64, 128, 256] {
            let s = synthetic_sample(7, n);
            model.predict(&s.scene).unwrap();
            let runs = if preset == "cpu" { 20 } else { 5 };
            let c0 = process_cpu_ns().unwrap_or(0);
            let t0 = std::time::Instant::now();
            for _ in 0..runs {
                model.predict(&s.scene).unwrap();
            }
            let wall = t0.elapsed().as_secs_f64() * 1e3 / runs as f64;
            let cpu = (process_cpu_ns().unwrap_or(0) - c0) as f64 / 1e6 / runs as f64;
            println!("preset={preset} agents={n} wall_ms={wall:.2} process_cpu_ms={cpu:.2}");
        }
    }
}
