//! What the `cpu2` preset costs against `cpu` (issue #13: lanes ahead out to
//! the horizon's reach, within about twice `cpu`'s FLOPs at 64 agents), and
//! how much road each shows the model. One test in this binary: the FLOP
//! counter is global to the process.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use candle_core::Device;
use destine_predictor::config::PredictorConfig;
use destine_predictor::dataset::load_sample;
use destine_predictor::features::lane_vectors_per_agent;
use destine_predictor::model::Destine;
use destine_predictor::nn::matmul_flops;
use destine_predictor::sample::synthetic_sample;
use destine_predictor::{LaneType, Predictor, Scene, SceneLane};

/// The bench scene (`destine bench predictor`: 64 agents on parallel
/// four-lane roads) with cross streets every 30 m, so that every agent has
/// more than 128 lane vectors within 50 m, as on grid4, random and arterial.
fn dense_scene() -> Scene {
    let mut scene = synthetic_sample(7, 64).scene;
    for i in 0..14 {
        let x = -45.0 + 30.0 * i as f64;
        for (j, dx) in [-1.75, 1.75].into_iter().enumerate() {
            let (y0, y1) = if j == 0 {
                (-60.0, 180.0)
            } else {
                (180.0, -60.0)
            };
            scene.lanes.push(std::sync::Arc::new(SceneLane {
                id: format!("cross{i}_{j}"),
                centerline: vec![[x + dx, y0], [x + dx, y1]],
                width_m: 3.5,
                lane_type: Some(LaneType::Vehicle),
                ..SceneLane::default()
            }));
        }
    }
    scene
}

/// Matrix-product FLOPs of one prediction, and the median milliseconds of
/// five (printed, never asserted: the machine is shared).
fn cost(cfg: &PredictorConfig, scene: &Scene) -> (u64, f64) {
    let model = Destine::new(cfg, 0, &Device::Cpu).unwrap();
    let before = matmul_flops();
    model.predict(scene).unwrap();
    let flops = matmul_flops() - before;
    let mut ms: Vec<f64> = (0..5)
        .map(|_| {
            let t0 = std::time::Instant::now();
            model.predict(scene).unwrap();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    (flops, ms[2])
}

fn mean(v: &[usize]) -> f64 {
    v.iter().sum::<usize>() as f64 / v.len().max(1) as f64
}

#[test]
fn cpu2_costs_at_most_twice_cpu_and_sees_the_road() {
    let (cpu, cpu2) = (PredictorConfig::cpu(), PredictorConfig::cpu2());
    let all = PredictorConfig {
        max_lane_segments: usize::MAX,
        ..PredictorConfig::cpu()
    };
    let bench = synthetic_sample(7, 64).scene;
    let dense = dense_scene();
    let av2 = load_sample(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/av2-sample"))
        .unwrap()
        .scene;
    for (name, scene) in [("bench", &bench), ("dense", &dense), ("av2 sample", &av2)] {
        let within = lane_vectors_per_agent(&all, scene);
        let ((f1, ms1), (f2, ms2)) = (cost(&cpu, scene), cost(&cpu2, scene));
        eprintln!(
            "{name}: {} agents, lane vectors within 50 m {:.1} per agent (max {}); kept cpu {:.1}, cpu2 {:.1}; MFLOP cpu {:.1}, cpu2 {:.1} ({:.2}x); {ms1:.1} ms vs {ms2:.1} ms",
            scene.agents.len(),
            mean(&within),
            within.iter().max().unwrap_or(&0),
            mean(&lane_vectors_per_agent(&cpu, scene)),
            mean(&lane_vectors_per_agent(&cpu2, scene)),
            f1 as f64 / 1e6,
            f2 as f64 / 1e6,
            f2 as f64 / f1 as f64
        );
        assert!(f2 <= 2 * f1, "{name}: cpu2 {f2} FLOPs vs cpu {f1}");
    }
    let within = lane_vectors_per_agent(&all, &dense);
    assert!(within.iter().all(|n| *n > 128), "{within:?}");
    assert!(lane_vectors_per_agent(&cpu2, &dense)
        .iter()
        .all(|n| *n == 128));
}
