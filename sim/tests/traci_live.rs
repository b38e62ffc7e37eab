//! The TraCI client against a real sumo: handshake, stepping with
//! subscriptions, set-commands that act, recoverable and fatal errors.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use common::{first_vehicle, launch};
use destine_sim::sumo::SumoError;
use destine_sim::traci::TraciError;

#[test]
fn handshake_reports_sumo_1_28() {
    let sumo = launch("grid4", 42);
    assert!(
        sumo.version.contains("1.28"),
        "unexpected SUMO version {}",
        sumo.version
    );
    sumo.close().unwrap();
}

#[test]
fn six_hundred_steps_observe_every_vehicle() {
    let mut sumo = launch("grid4", 42);
    let mut in_network: BTreeSet<String> = BTreeSet::new();
    let mut max_seen = 0usize;
    for step in 1..=600u64 {
        let obs = sumo.step().unwrap();
        assert!(
            (obs.time_s - step as f64 * 0.1).abs() < 1e-9,
            "time {}",
            obs.time_s
        );
        for id in &obs.departed {
            in_network.insert(id.clone());
        }
        for id in &obs.arrived {
            in_network.remove(id);
        }
        let seen: BTreeSet<String> = obs.vehicles.iter().map(|v| v.id.clone()).collect();
        // Every vehicle in the network is observed, every step.
        assert_eq!(seen, in_network, "step {step}");
        assert!(obs.unreadable.is_empty(), "{:?}", obs.unreadable);
        for v in &obs.vehicles {
            assert!(v.front_x_m.is_finite() && v.speed_mps >= 0.0);
            assert!(v.length_m > 0.0 && !v.lane_id.is_empty());
        }
        // Cross-check one vehicle against a plain get.
        if let Some(v) = obs.vehicles.first() {
            let speed = sumo.conn.vehicle().speed_mps(&v.id).unwrap();
            assert_eq!(speed.to_bits(), v.speed_mps.to_bits());
        }
        max_seen = max_seen.max(seen.len());
    }
    assert!(max_seen >= 20, "only {max_seen} vehicles at once");
    sumo.close().unwrap();
}

#[test]
fn slow_down_reaches_its_target_speed() {
    let mut sumo = launch("grid4", 7);
    let id = first_vehicle(&mut sumo);
    let v0 = sumo.conn.vehicle().speed_mps(&id).unwrap();
    assert!(v0 > 5.0, "{id} starts at {v0} m/s; need a moving vehicle");
    // Brake linearly to 2 m/s at 3 m/s2 (inside the car's 4.5 m/s2 limit):
    // after that time it is there.
    let duration_s = (v0 - 2.0) / 3.0;
    let steps = (duration_s / 0.1).ceil() as usize;
    sumo.conn.vehicle().slow_down(&id, 2.0, duration_s).unwrap();
    let mut speeds = Vec::new();
    for _ in 0..steps {
        sumo.step().unwrap();
        speeds.push(sumo.conn.vehicle().speed_mps(&id).unwrap());
    }
    let v = *speeds.last().unwrap();
    assert!(
        (v - 2.0).abs() < 0.35,
        "speed after {duration_s:.1} s: {v} ({speeds:?})"
    );
    assert!(
        speeds.windows(2).all(|w| w[1] <= w[0] + 1e-9),
        "not braking: {speeds:?}"
    );
    sumo.close().unwrap();
}

#[test]
fn change_target_changes_the_route() {
    let mut sumo = launch("grid4", 42);
    let id = first_vehicle(&mut sumo);
    let before = sumo.conn.vehicle().route(&id).unwrap();
    let road = sumo.conn.vehicle().road_id(&id).unwrap();
    // Pick a destination edge not on the current route, reachable from here.
    let edges = common::net_edges("grid4");
    let mut changed = false;
    for target in edges.iter().filter(|e| !before.contains(e) && **e != road) {
        if sumo.conn.vehicle().change_target(&id, target).is_ok() {
            let after = sumo.conn.vehicle().route(&id).unwrap();
            assert_eq!(after.last(), Some(target));
            assert_ne!(after, before);
            changed = true;
            break;
        }
    }
    assert!(changed, "no reachable target edge for {id}");
    sumo.close().unwrap();
}

#[test]
fn change_lane_changes_lanes() {
    let mut sumo = launch("grid4", 42);
    let id = first_vehicle(&mut sumo);
    let start = sumo.conn.vehicle().lane_index(&id).unwrap();
    let target = if start == 0 { 1 } else { 0 };
    sumo.conn.vehicle().set_lane_change_mode(&id, 0).unwrap();
    let mut reached = false;
    for _ in 0..50 {
        sumo.conn.vehicle().change_lane(&id, target, 5.0).unwrap();
        sumo.step().unwrap();
        if sumo.conn.vehicle().lane_index(&id).unwrap() == i32::from(target) {
            reached = true;
            break;
        }
    }
    assert!(reached, "{id} stayed on lane {start}");
    sumo.close().unwrap();
}

#[test]
fn unknown_vehicle_is_recoverable() {
    let mut sumo = launch("grid4", 42);
    sumo.step().unwrap();
    let err = sumo
        .conn
        .vehicle()
        .speed_mps("no_such_vehicle")
        .unwrap_err();
    match &err {
        TraciError::Command { object, .. } => assert_eq!(object, "no_such_vehicle"),
        other => panic!("expected a command error, got {other}"),
    }
    assert!(!err.is_fatal());
    assert!(err.to_string().contains("no_such_vehicle"));
    let err = sumo
        .conn
        .vehicle()
        .slow_down("no_such_vehicle", 1.0, 1.0)
        .unwrap_err();
    assert!(!err.is_fatal());
    // The connection is still usable.
    let t = sumo.conn.simulation().time_s().unwrap();
    sumo.step().unwrap();
    assert!(sumo.conn.simulation().time_s().unwrap() > t);
    sumo.close().unwrap();
}

#[test]
fn killed_sumo_is_a_fatal_error_naming_the_cause() {
    let mut sumo = launch("grid4", 42);
    for _ in 0..10 {
        sumo.step().unwrap();
    }
    let pid = sumo.pid();
    let status = std::process::Command::new("kill")
        .args(["-9", &pid.to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let start = Instant::now();
    let err = loop {
        match sumo.step() {
            Ok(_) => assert!(start.elapsed() < Duration::from_secs(10), "no error"),
            Err(e) => break e,
        }
    };
    assert!(start.elapsed() < Duration::from_secs(10), "took too long");
    match &err {
        SumoError::Exited { status, .. } => assert!(status.contains("signal 9"), "{status}"),
        other => panic!("expected an exit error, got {other}"),
    }
    // Further use fails fast, no panic.
    assert!(sumo.step().is_err());
}
