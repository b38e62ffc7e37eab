//! Lanes' traffic-light states (issue #13): the links the network file gives
//! each lane, the state the closed loop reads from a real sumo, and the one
//! a harvest writes into each window's map archive, on `scenarios/crossing`
//! (one signal `c`: `GGrr` for 42 s, then `yyrr`, `rrGG`, `rryy`; links 0-1
//! leave `s_c_0`, 2-3 leave `w_c_0`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::Path;

use destine_predictor::dataset::{lanes_from_map, read_scenario_dir, CenterlineSource};
use destine_predictor::SignalState;
use destine_sim::backend::BackendKind;
use destine_sim::driver::{Driver, DriverOptions};
use destine_sim::harvest::{harvest_suite, HarvestOptions};
use destine_sim::net::RoadMap;
use destine_sim::scenario::Suite;
use destine_sim::sumo::SumoOptions;

fn crossing_map() -> RoadMap {
    RoadMap::from_file(common::scenario("crossing").net_file().unwrap()).unwrap()
}

#[test]
fn lanes_carry_the_links_of_their_traffic_light() {
    let map = crossing_map();
    let south = map.lane("s_c_0").unwrap();
    assert_eq!(south.signals.len(), 2, "{:?}", south.signals);
    let link = south.signal_link().unwrap();
    assert_eq!(
        (link.tls.as_str(), link.link_index, link.straight),
        ("c", 1, true)
    );
    let west = map.lane("w_c_0").unwrap().signal_link().unwrap();
    assert_eq!((west.link_index, west.straight), (2, true));
    // The internal lane of a connection shows that connection's light.
    let via = map.lane(":c_0_0").unwrap().signal_link().unwrap();
    assert_eq!(via.link_index, 0);
    // Lanes leaving the junction have no light.
    assert!(map.lane("c_n_0").unwrap().signal_link().is_none());
    let state = |s: &'static str| move |tls: &str| (tls == "c").then_some(s);
    assert_eq!(south.signal_state(state("GGrr")), Some(SignalState::Green));
    assert_eq!(
        map.lane("w_c_0").unwrap().signal_state(state("GGrr")),
        Some(SignalState::Red)
    );
    assert_eq!(south.signal_state(state("yyrr")), Some(SignalState::Yellow));
    assert_eq!(south.signal_state(|_| None), None);
}

#[test]
fn the_closed_loop_reads_each_lanes_signal_from_sumo() {
    let scenario = common::scenario("crossing");
    let install = common::sumo_install();
    // TCP: the tests of this file run side by side, libsumo holds one
    // simulation per process.
    let sumo = destine_sim::backend::launch(
        BackendKind::Traci,
        &install,
        &SumoOptions::new(&scenario.sumocfg, 42),
    )
    .unwrap();
    let map = crossing_map();
    let mut driver = Driver::new(
        sumo,
        map,
        None,
        None,
        DriverOptions::default(),
        "crossing",
        42,
    )
    .unwrap();
    while driver.time_s() < 5.0 {
        driver.step().unwrap();
    }
    let scene = driver.scene_with_signals().unwrap();
    assert_eq!(scene.agents.len(), 2);
    let signal = |id: &str| scene.lanes.iter().find(|l| l.id == id).map(|l| l.signal);
    assert_eq!(signal("s_c_0"), Some(Some(SignalState::Green)));
    assert_eq!(signal("w_c_0"), Some(Some(SignalState::Red)));
    // The plain scene leaves them unknown.
    assert!(driver.scene().lanes.iter().all(|l| l.signal.is_none()));
    // Yellow from 42 s on.
    while driver.time_s() < 43.0 {
        driver.step().unwrap();
    }
    assert_eq!(driver.sumo().tls_state("c").unwrap(), "yyrr");
    // A later scene sees the new state; the lanes an earlier scene holds
    // keep theirs (the map shares one copy per lane and state).
    let later = driver.scene_with_signals().unwrap();
    let later_signal = |id: &str| later.lanes.iter().find(|l| l.id == id).map(|l| l.signal);
    assert_eq!(later_signal("s_c_0"), Some(Some(SignalState::Yellow)));
    assert_eq!(later_signal("w_c_0"), Some(Some(SignalState::Red)));
    assert_eq!(signal("s_c_0"), Some(Some(SignalState::Green)));
    let again = driver.scene_with_signals().unwrap();
    let shared = |id: &str| {
        let a = later.lanes.iter().find(|l| l.id == id);
        let b = again.lanes.iter().find(|l| l.id == id);
        a.zip(b).is_some_and(|(a, b)| std::sync::Arc::ptr_eq(a, b))
    };
    assert!(shared("s_c_0") && shared("w_c_0"));
    let (_, closed) = driver.finish(None);
    closed.unwrap();
}

#[test]
fn a_harvest_writes_each_lanes_signal_at_t0_into_the_map() {
    let dir = tempfile::tempdir().unwrap();
    let suite_path = dir.path().join("crossing.toml");
    std::fs::write(
        &suite_path,
        format!(
            "name = \"crossing\"\nduration_s = 20\nwarmup_s = 0\n\n[[run]]\nscenario = \"{}\"\nseeds = [1]\n",
            common::repo_root()
                .join("scenarios/crossing/scenario.toml")
                .display()
        ),
    )
    .unwrap();
    let suite = Suite::load(&suite_path).unwrap();
    let out = dir.path().join("data");
    let opts = HarvestOptions {
        backend: BackendKind::Traci,
        ..HarvestOptions::default()
    };
    let summary = harvest_suite(&suite, &out, &opts).unwrap();
    assert!(summary.windows >= 2, "{summary:?}");
    let mut seen = 0;
    for entry in std::fs::read_dir(&out).unwrap().flatten() {
        if !entry.path().is_dir() {
            continue;
        }
        let (_, map) = read_scenario_dir(&entry.path()).unwrap();
        // The lanes as a predictor gets them: the signal is kept.
        let lanes = lanes_from_map(&map, CenterlineSource::ArchiveOrBoundaries);
        let signals: Vec<Option<SignalState>> = lanes.iter().map(|l| l.signal).collect();
        // Within the first 42 s the south approach is green, the west red.
        assert!(
            signals.contains(&Some(SignalState::Green)),
            "{}",
            show(&entry.path())
        );
        assert!(
            signals.contains(&Some(SignalState::Red)),
            "{}",
            show(&entry.path())
        );
        seen += 1;
    }
    assert_eq!(seen, summary.windows);
}

fn show(dir: &Path) -> String {
    dir.display().to_string()
}
