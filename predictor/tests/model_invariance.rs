//! Invariances: moving and rotating a whole scene moves every prediction by
//! the same transform; permuting the agents permutes the predictions.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use candle_core::Device;
use destine_predictor::config::PredictorConfig;
use destine_predictor::model::Destine;
use destine_predictor::sample::synthetic_sample;
use destine_predictor::{Predictor, Scene};

fn transform(scene: &Scene, theta: f64, t: [f64; 2]) -> Scene {
    let (s, c) = theta.sin_cos();
    let f = |p: [f64; 2]| [c * p[0] - s * p[1] + t[0], s * p[0] + c * p[1] + t[1]];
    let mut out = scene.clone();
    for a in &mut out.agents {
        for st in &mut a.history {
            let p = f([st.x_m, st.y_m]);
            st.x_m = p[0];
            st.y_m = p[1];
            st.heading_rad += theta;
        }
    }
    for l in &mut out.lanes {
        for p in &mut std::sync::Arc::make_mut(l).centerline {
            *p = f(*p);
        }
    }
    out
}

fn max_err(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).abs().max((a[1] - b[1]).abs())
}

#[test]
fn rigid_transform_of_scene_transforms_predictions() {
    for preset in ["cpu", "cpu2", "paper"] {
        let cfg = PredictorConfig::preset(preset).unwrap();
        let model = Destine::new(&cfg, 9, &Device::Cpu).unwrap();
        let mut sample = synthetic_sample(21, 12);
        // Make some history steps invalid to exercise the masks.
        sample.scene.agents[3].history[0].valid = false;
        sample.scene.agents[5].history[4].valid = false;
        let theta = 1.234_f64;
        let shift = [4321.5, -2718.25];
        let (s, c) = theta.sin_cos();
        let f = |p: [f64; 2]| {
            [
                c * p[0] - s * p[1] + shift[0],
                s * p[0] + c * p[1] + shift[1],
            ]
        };
        let p0 = model.predict(&sample.scene).unwrap();
        let p1 = model
            .predict(&transform(&sample.scene, theta, shift))
            .unwrap();
        let mut worst = 0.0f64;
        for (a, b) in p0.agents.iter().zip(&p1.agents) {
            for (ma, mb) in a.modes.iter().zip(&b.modes) {
                for (pa, pb) in ma.iter().zip(mb) {
                    worst = worst.max(max_err(f(*pa), *pb));
                }
            }
            for (ga, gb) in a.goals.iter().zip(&b.goals) {
                worst = worst.max(max_err(f(*ga), *gb));
            }
            for (wa, wb) in a.waypoints.iter().zip(&b.waypoints) {
                for (pa, pb) in wa.iter().zip(wb) {
                    worst = worst.max(max_err(f(*pa), *pb));
                }
            }
            for (qa, qb) in a.probabilities.iter().zip(&b.probabilities) {
                assert!((qa - qb).abs() < 1e-5, "{preset}: probability {qa} vs {qb}");
            }
        }
        assert!(worst < 1e-4, "{preset}: worst deviation {worst} m");
    }
}

#[test]
fn permuting_agents_permutes_predictions() {
    let cfg = PredictorConfig::cpu();
    let model = Destine::new(&cfg, 4, &Device::Cpu).unwrap();
    let sample = synthetic_sample(8, 16);
    let n = sample.scene.agents.len();
    // A fixed permutation: reverse, then rotate by 5.
    let perm: Vec<usize> = (0..n).map(|i| (n - 1 - i + 5) % n).collect();
    let mut permuted = sample.scene.clone();
    permuted.agents = perm
        .iter()
        .map(|&i| sample.scene.agents[i].clone())
        .collect();
    let p0 = model.predict(&sample.scene).unwrap();
    let p1 = model.predict(&permuted).unwrap();
    for (j, &i) in perm.iter().enumerate() {
        let (a, b) = (&p0.agents[i], &p1.agents[j]);
        assert_eq!(a.id, b.id);
        for (ma, mb) in a.modes.iter().zip(&b.modes) {
            for (pa, pb) in ma.iter().zip(mb) {
                assert!(max_err(*pa, *pb) < 1e-4, "agent {}: {pa:?} vs {pb:?}", a.id);
            }
        }
        for (qa, qb) in a.probabilities.iter().zip(&b.probabilities) {
            assert!((qa - qb).abs() < 1e-6);
        }
    }
}

/// Predicting scenes together (one batch) equals predicting them one by one,
/// also when the batch has more neighbour slots than a scene alone (the
/// sparse scene's agents have at most 6 neighbours, the dense one's 8).
#[test]
fn batched_scenes_match_single_scenes() {
    let cfg = PredictorConfig::cpu();
    let model = Destine::new(&cfg, 2, &Device::Cpu).unwrap();
    let a = synthetic_sample(1, 7).scene;
    let b = synthetic_sample(2, 40).scene;
    let slots = |s: &[&Scene]| {
        destine_predictor::features::build_features(&cfg, s, &Device::Cpu)
            .unwrap()
            .glob_bias
            .dim(3)
            .unwrap()
    };
    assert!(slots(&[&a]) < slots(&[&a, &b]));
    let both = model.predict_batch(&[&a, &b]).unwrap();
    let pa = model.predict(&a).unwrap();
    let pb = model.predict(&b).unwrap();
    for (x, y) in both[0]
        .agents
        .iter()
        .chain(&both[1].agents)
        .zip(pa.agents.iter().chain(&pb.agents))
    {
        for (mx, my) in x.modes.iter().zip(&y.modes) {
            for (px, py) in mx.iter().zip(my) {
                assert!(max_err(*px, *py) < 1e-4);
            }
        }
    }
}

/// An inference pass split into halves for two threads (see
/// `model::split_for_threads`) predicts what the whole pass on one thread
/// predicts.
#[test]
fn predictions_do_not_depend_on_thread_count() {
    let cfg = PredictorConfig::cpu();
    let model = Destine::new(&cfg, 4, &Device::Cpu).unwrap();
    let scene = synthetic_sample(5, 37).scene;
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| model.predict(&scene).unwrap())
    };
    let (one, two) = (on(1), on(2));
    assert_eq!(one.agents.len(), 37);
    for (x, y) in one.agents.iter().zip(&two.agents) {
        assert_eq!(x.id, y.id);
        for (px, py) in x.probabilities.iter().zip(&y.probabilities) {
            assert!((px - py).abs() < 1e-5);
        }
        for (mx, my) in x.modes.iter().zip(&y.modes) {
            for (px, py) in mx.iter().zip(my) {
                assert!(max_err(*px, *py) < 1e-4);
            }
        }
    }
}

/// `scene` with six people walking along y = -9 m, 12 m apart.
fn with_people_beside(scene: &Scene) -> Scene {
    use destine_predictor::sample::{synthetic_track, SyntheticMotion};
    use destine_predictor::{AgentKind, SceneAgent};
    let mut with_people = scene.clone();
    for i in 0..6 {
        let (history, _) = synthetic_track(
            [10.0 + 12.0 * i as f64, -9.0, 0.0],
            1.3,
            SyntheticMotion::Straight,
            1.0,
        );
        with_people.agents.push(SceneAgent {
            id: format!("person:{i}"),
            kind: AgentKind::Pedestrian,
            length_m: 0.5,
            width_m: 0.5,
            history,
        });
    }
    with_people
}

/// The modes `[n][K][T]` of the first `n` agents of `scene` under `cfg`.
fn first_modes(cfg: &PredictorConfig, scene: &Scene, n: usize) -> Vec<Vec<Vec<[f64; 2]>>> {
    let model = Destine::new(cfg, 6, &Device::Cpu).unwrap();
    let p = model.predict(scene).unwrap();
    p.agents[..n].iter().map(|a| a.modes.clone()).collect()
}

/// The largest pointwise gap between two sets of modes, metres.
fn largest_gap(a: &[Vec<Vec<[f64; 2]>>], b: &[Vec<Vec<[f64; 2]>>]) -> f64 {
    let mut worst = 0f64;
    for (x, y) in a
        .iter()
        .flatten()
        .flatten()
        .zip(b.iter().flatten().flatten())
    {
        worst = worst.max(max_err(*x, *y));
    }
    worst
}

/// With `pedestrian_neighbor_radius_m`, pedestrians farther from every
/// vehicle than the radius change no vehicle's prediction (they are nobody's
/// neighbours but the other pedestrians'), while the same people without the
/// radius do.
#[test]
fn pedestrians_outside_the_radius_leave_vehicles_unchanged() {
    use destine_predictor::SceneAgent;
    let vehicles = synthetic_sample(5, 24).scene;
    let with_people = with_people_beside(&vehicles);
    let radius_m = 4.0;
    // Every person is outside the radius of every vehicle, inside r of some.
    let now = |a: &SceneAgent| {
        let s = a.current().unwrap();
        [s.x_m, s.y_m]
    };
    let gaps: Vec<f64> = with_people.agents[vehicles.agents.len()..]
        .iter()
        .map(|p| {
            vehicles
                .agents
                .iter()
                .map(|v| {
                    let (a, b) = (now(p), now(v));
                    (a[0] - b[0]).hypot(a[1] - b[1])
                })
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    assert!(gaps.iter().all(|g| *g > radius_m && *g < 30.0), "{gaps:?}");
    let n = vehicles.agents.len();
    let plain = PredictorConfig::cpu2();
    let radius = PredictorConfig {
        pedestrian_neighbor_radius_m: Some(radius_m),
        ..PredictorConfig::cpu2()
    };
    let alone = first_modes(&radius, &vehicles, n);
    let unchanged = largest_gap(&alone, &first_modes(&radius, &with_people, n));
    assert!(unchanged < 1e-4, "{unchanged}");
    let changed = largest_gap(
        &first_modes(&plain, &vehicles, n),
        &first_modes(&plain, &with_people, n),
    );
    assert!(changed > 1e-3, "{changed}");
}

/// With `pedestrian_neighbors_on_roadway`, people on a sidewalk change no
/// vehicle's prediction, while the same people stepping onto a crossing
/// laid under them do, as they do on the sidewalk without the switch.
#[test]
fn pedestrians_off_the_roadway_leave_vehicles_unchanged() {
    use destine_predictor::{LaneType, SceneLane};
    use std::sync::Arc;
    let mut vehicles = synthetic_sample(5, 24).scene;
    let lane = |id: &str, lane_type: LaneType, centerline: Vec<[f64; 2]>| {
        Arc::new(SceneLane {
            id: id.into(),
            centerline,
            width_m: 2.0,
            lane_type: Some(lane_type),
            ..SceneLane::default()
        })
    };
    vehicles.lanes.push(lane(
        "sidewalk",
        LaneType::Pedestrian,
        vec![[-20.0, -9.0], [120.0, -9.0]],
    ));
    let n = vehicles.agents.len();
    let with_people = with_people_beside(&vehicles);
    let on_roadway = PredictorConfig {
        pedestrian_neighbors_on_roadway: true,
        ..PredictorConfig::cpu2()
    };
    let alone = first_modes(&on_roadway, &vehicles, n);
    let unchanged = largest_gap(&alone, &first_modes(&on_roadway, &with_people, n));
    assert!(unchanged < 1e-4, "{unchanged}");
    let plain = PredictorConfig::cpu2();
    let changed = largest_gap(
        &first_modes(&plain, &vehicles, n),
        &first_modes(&plain, &with_people, n),
    );
    assert!(changed > 1e-3, "{changed}");
    // A crossing under the people puts them on the roadway (both scenes
    // get it, so only the people differ).
    let mut crossing = with_people.clone();
    crossing.lanes.push(lane(
        "crossing",
        LaneType::Crossing,
        vec![[5.0, -9.0], [75.0, -9.0]],
    ));
    let mut crossing_only = vehicles.clone();
    crossing_only.lanes = crossing.lanes.clone();
    let seen = largest_gap(
        &first_modes(&on_roadway, &crossing_only, n),
        &first_modes(&on_roadway, &crossing, n),
    );
    assert!(seen > 1e-3, "{seen}");
}
