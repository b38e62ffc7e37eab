//! The lanes of the closed loop's scene: those near any agent, and the lanes
//! they name in their topology, so that a lane's topology features (its
//! successors, predecessors and side neighbours) are the map's and do not
//! depend on where the scene happens to end. On `scenarios/grid4` against a
//! real sumo, in the first seconds, when a few cars cover little of the map.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use destine_predictor::config::PredictorConfig;
use destine_predictor::features::{kept_lane_features, LANE_FEATURES};
use destine_sim::backend::BackendKind;
use destine_sim::driver::{Driver, DriverOptions};
use destine_sim::net::RoadMap;
use destine_sim::sumo::SumoOptions;

#[test]
fn scene_lanes_hold_what_their_topology_names() {
    let scenario = common::scenario("grid4");
    let net = scenario.net_file().unwrap();
    let sumo = destine_sim::backend::launch(
        BackendKind::Traci,
        &common::sumo_install(),
        &SumoOptions::new(&scenario.sumocfg, 42),
    )
    .unwrap();
    let map = RoadMap::from_file(&net).unwrap();
    let full = RoadMap::from_file(&net).unwrap();
    let mut driver =
        Driver::new(sumo, map, None, None, DriverOptions::default(), "grid4", 42).unwrap();
    while driver.time_s() < 8.0 {
        driver.step().unwrap();
    }
    let scene = driver.scene();
    assert!(!scene.agents.is_empty());
    // The scene is a part of the map, not all of it.
    assert!(
        scene.lanes.len() < full.lanes().len(),
        "{}",
        scene.lanes.len()
    );
    let ids: std::collections::HashSet<&str> = scene.lanes.iter().map(|l| l.id.as_str()).collect();
    let mut named = 0;
    for lane in &scene.lanes {
        let near = scene.agents.iter().any(|a| {
            let s = a.current().unwrap();
            full.lanes_within([s.x_m, s.y_m], 50.0)
                .iter()
                .any(|id| id.as_str() == lane.id)
        });
        if !near {
            continue;
        }
        for id in lane
            .successors
            .iter()
            .chain(&lane.predecessors)
            .chain(lane.left_neighbor.iter())
            .chain(lane.right_neighbor.iter())
        {
            // A side neighbour is named by index, whether the edge has it.
            if full.lane(id).is_none() {
                continue;
            }
            named += 1;
            assert!(
                ids.contains(id.as_str()),
                "{} names {id}, not in the scene",
                lane.id
            );
        }
    }
    assert!(named > 20, "{named}");
    // So every agent's lane inputs (topology included) are those of a scene
    // holding the whole map.
    let cfg = PredictorConfig::cpu2();
    let whole = destine_predictor::Scene {
        lanes: (0..full.lanes().len())
            .filter_map(|i| full.scene_lane(i).cloned())
            .collect(),
        ..scene.clone()
    };
    let (a, b) = (
        kept_lane_features(&cfg, &scene),
        kept_lane_features(&cfg, &whole),
    );
    assert_eq!(a.len(), b.len());
    let mut rows = 0;
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.len(), y.len());
        for (rx, ry) in x.iter().zip(y) {
            rows += 1;
            assert_eq!(rx.len(), ry.len());
            assert!(rx.len() > LANE_FEATURES);
            for (u, v) in rx.iter().zip(ry) {
                assert!((u - v).abs() < 1e-9, "{rx:?} vs {ry:?}");
            }
        }
    }
    assert!(rows > 100, "{rows}");
}
