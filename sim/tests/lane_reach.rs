//! How much of the road ahead the predictor's lane inputs reach on our SUMO
//! networks (issue #13): an agent at the middle of every normal lane that
//! cars use, heading along it at 14 m/s, with the lanes within 50 m as the
//! driver gathers them. `cpu` keeps the 16 nearest 5 m vectors, half of
//! them behind the agent; `cpu2` keeps up to 128 ranked from a point ahead,
//! reaching out to where the car can be in 3 s.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use destine_predictor::config::PredictorConfig;
use destine_predictor::features::kept_lane_midpoints;
use destine_predictor::sample::{synthetic_track, SyntheticMotion};
use destine_predictor::{AgentKind, Scene, SceneAgent};
use destine_sim::net::{EdgeFunction, RoadMap, VehicleClass};

fn net(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("../scenarios/{name}/{name}.net.xml"))
}

/// (kept lane vectors, farthest kept midpoint ahead in metres, kept vectors
/// behind the agent) of a scene's one agent.
type Reach = (usize, f64, usize);

/// The [`Reach`] of the scene's one agent under `cfg`.
fn reach(cfg: &PredictorConfig, scene: &Scene) -> Reach {
    let kept = &kept_lane_midpoints(cfg, scene)[0];
    let ahead = kept.iter().map(|p| p[0]).fold(0.0, f64::max);
    (
        kept.len(),
        ahead,
        kept.iter().filter(|p| p[0] < 0.0).count(),
    )
}

#[test]
fn cpu2_lane_inputs_reach_the_road_ahead() {
    let (cpu, cpu2) = (PredictorConfig::cpu(), PredictorConfig::cpu2());
    for name in ["grid4", "random", "arterial"] {
        let map = RoadMap::from_file(net(name)).unwrap();
        let mut within = Vec::new();
        let mut rows = Vec::new();
        let mut crowded = Vec::new();
        for lane in map.lanes().iter().filter(|l| {
            l.function == EdgeFunction::Normal
                && l.allows(VehicleClass::Passenger)
                && l.centerline.len() >= 2
        }) {
            // The middle of the lane's middle segment, heading along it.
            let i = (lane.centerline.len() - 1) / 2;
            let (p, q) = (lane.centerline[i], lane.centerline[i + 1]);
            let mid = [(p[0] + q[0]) / 2.0, (p[1] + q[1]) / 2.0];
            let heading = (q[1] - p[1]).atan2(q[0] - p[0]);
            let (history, _) = synthetic_track(
                [mid[0], mid[1], heading],
                14.0,
                SyntheticMotion::Straight,
                1.0,
            );
            let scene = Scene {
                time_s: 0.0,
                agents: vec![SceneAgent {
                    id: "a".into(),
                    kind: AgentKind::Passenger,
                    length_m: 4.5,
                    width_m: 1.8,
                    history,
                }],
                lanes: map
                    .lanes_within_with_distance(mid, 50.0)
                    .into_iter()
                    .map(|(l, _)| std::sync::Arc::new(l.to_scene_lane()))
                    .collect(),
            };
            let all = PredictorConfig {
                max_lane_segments: usize::MAX,
                ..cpu.clone()
            };
            within.push(reach(&all, &scene).0);
            let drivable = reach(
                &PredictorConfig {
                    lanes_drivable_only: true,
                    ..all
                },
                &scene,
            )
            .0;
            let (r1, r2) = (reach(&cpu, &scene), reach(&cpu2, &scene));
            // cpu2 keeps every drivable vector within r up to its cap; past
            // the cap, those it drops are mostly behind the agent.
            assert_eq!(r2.0, drivable.min(cpu2.max_lane_segments), "{name}");
            if drivable > cpu2.max_lane_segments {
                crowded.push(r2.2 as f64 / r2.0 as f64);
            }
            rows.push((r1, r2));
        }
        let n = rows.len() as f64;
        let mean = |f: &dyn Fn(&(Reach, Reach)) -> f64| rows.iter().map(f).sum::<f64>() / n;
        let (cpu_kept, cpu_ahead, cpu_behind) = (
            mean(&|r| r.0 .0 as f64),
            mean(&|r| r.0 .1),
            mean(&|r| r.0 .2 as f64),
        );
        let (cpu2_kept, cpu2_ahead, cpu2_behind) = (
            mean(&|r| r.1 .0 as f64),
            mean(&|r| r.1 .1),
            mean(&|r| r.1 .2 as f64),
        );
        let behind_share = crowded.iter().sum::<f64>() / crowded.len().max(1) as f64;
        eprintln!(
            "{name}: {} agents; lane vectors within 50 m {:.0} per agent (min {}, max {}); \
             cpu keeps {cpu_kept:.1}, reaching {cpu_ahead:.1} m ahead, {cpu_behind:.1} behind; \
             cpu2 keeps {cpu2_kept:.1}, reaching {cpu2_ahead:.1} m ahead, {cpu2_behind:.1} behind; \
             {} agents with more than 128 drivable vectors, of whose kept vectors {} are behind",
            rows.len(),
            within.iter().sum::<usize>() as f64 / n,
            within.iter().min().unwrap(),
            within.iter().max().unwrap(),
            crowded.len(),
            if crowded.is_empty() {
                "-".to_string()
            } else {
                format!("{:.0} %", 100.0 * behind_share)
            }
        );
        assert!(cpu_ahead < 15.0, "{name}: cpu reaches {cpu_ahead} m");
        assert!(cpu2_ahead > 35.0, "{name}: cpu2 reaches {cpu2_ahead} m");
        assert!(
            behind_share < 0.4,
            "{name}: cpu2 keeps {behind_share} behind"
        );
    }
}

/// What the closed loop's lanes carry for the topology features: lane
/// types, successors and predecessors from the connections, and left /
/// right neighbours that name real lanes of the same edge.
#[test]
fn scene_lanes_carry_topology() {
    use destine_predictor::LaneType;
    let map = RoadMap::from_file(net("grid4")).unwrap();
    let (mut left, mut right, mut sidewalks) = (0, 0, 0);
    for lane in map.lanes() {
        let s = lane.to_scene_lane();
        assert_eq!(s.lane_type, Some(lane.lane_type()));
        assert_eq!(s.successors.len(), lane.successors.len());
        assert_eq!(s.predecessors.len(), lane.predecessors.len());
        if s.lane_type == Some(LaneType::Pedestrian) {
            sidewalks += 1;
            assert!(!lane.is_drivable());
        }
        for (n, count) in [
            (&s.left_neighbor, &mut left),
            (&s.right_neighbor, &mut right),
        ] {
            if let Some(id) = n {
                if let Some(other) = map.lane(id) {
                    assert_eq!(other.edge, lane.edge, "{id}");
                    *count += 1;
                }
            }
        }
    }
    assert!(left > 0 && right > 0, "{left} {right}");
    eprintln!("grid4: {left} left and {right} right neighbours, {sidewalks} pedestrian lanes");
}
