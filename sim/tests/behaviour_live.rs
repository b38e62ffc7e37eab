//! Every behaviour of `destine_sim::behaviour` against a real sumo: the
//! engine is driven directly (no driver), and what the vehicle did is read
//! back from the observed states. Vehicles are chosen by the engine among
//! candidates that suit the behaviour (fixed SUMO seeds, fixed choice seeds),
//! so every run is the same.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::launch;
use destine_sim::behaviour::{
    BehaviourEngine, BehaviourEvent, BehaviourKind, BehaviourSpec, Targets,
};
use destine_sim::sumo::SumoProcess;
use destine_sim::traci::constants as tc;
use destine_sim::traci::{Connection, StepObservation, VehicleSample};

const VAR_LANEPOSITION: u8 = 0x56;
const VAR_SPEED_FACTOR: u8 = 0x5e;
/// Below this speed (m/s) a vehicle stands still.
const STOPPED_MPS: f64 = 0.1;

/// Step until the simulation time reaches `t_s`; the last observation.
fn run_until(sumo: &mut SumoProcess, t_s: f64) -> StepObservation {
    let mut obs = sumo.step().expect("step");
    while obs.time_s < t_s - 1e-9 {
        obs = sumo.step().expect("step");
    }
    obs
}

/// One observed state of the injected vehicle.
#[derive(Debug, Clone)]
struct Sample {
    t: f64,
    v: VehicleSample,
}

/// What happened after one injection.
#[derive(Debug)]
struct Injected {
    vehicle: String,
    start_s: f64,
    /// The vehicle's state at the injection and after every later step
    /// (until it left or the time was up).
    trace: Vec<Sample>,
    events: Vec<BehaviourEvent>,
}

impl Injected {
    fn event_texts(&self) -> Vec<String> {
        self.events.iter().map(|e| e.text.clone()).collect()
    }

    fn speeds(&self) -> Vec<f64> {
        self.trace.iter().map(|s| s.v.speed_mps).collect()
    }
}

/// Inject `kind` now (at `obs.time_s`) into one vehicle that the engine
/// chooses among `candidates` (seeded share, at most one), then step for
/// `seconds`, calling `probe` after every step while the vehicle is present.
fn inject(
    sumo: &mut SumoProcess,
    obs: &StepObservation,
    kind: BehaviourKind,
    candidates: &[String],
    seed: u64,
    seconds: f64,
    mut probe: impl FnMut(&mut Connection, f64, &VehicleSample),
) -> Injected {
    assert!(!candidates.is_empty(), "no candidate vehicle for {kind:?}");
    let spec = BehaviourSpec {
        kind,
        start_s: obs.time_s,
        targets: Targets {
            ids: candidates.to_vec(),
            share: Some(0.5),
            max: Some(1),
            seed,
            ..Targets::default()
        },
        every_s: None,
    };
    let mut engine = BehaviourEngine::new(vec![spec]);
    let mut events = engine
        .update(obs.time_s, &obs.vehicles, &obs.persons, sumo, None)
        .expect("engine update");
    let vehicle = engine
        .injections()
        .first()
        .map(|i| i.vehicle.clone())
        .expect("the engine chose a vehicle");
    assert!(candidates.contains(&vehicle));
    let mut trace = Vec::new();
    if let Some(v) = obs.vehicles.iter().find(|v| v.id == vehicle) {
        trace.push(Sample {
            t: obs.time_s,
            v: v.clone(),
        });
    }
    let end = obs.time_s + seconds;
    loop {
        let o = sumo.step().expect("step");
        events.extend(
            engine
                .update(o.time_s, &o.vehicles, &o.persons, &mut *sumo, None)
                .expect("engine update"),
        );
        let Some(v) = o.vehicles.iter().find(|v| v.id == vehicle) else {
            break;
        };
        probe(&mut sumo.conn, o.time_s, v);
        trace.push(Sample {
            t: o.time_s,
            v: v.clone(),
        });
        if o.time_s >= end - 1e-9 {
            break;
        }
    }
    for e in &events {
        eprintln!(
            "[{:.1}] {} {}: {}",
            e.time_s, e.vehicle, e.behaviour, e.text
        );
    }
    Injected {
        vehicle,
        start_s: obs.time_s,
        trace,
        events,
    }
}

fn on_normal_edge(v: &VehicleSample) -> bool {
    !v.road_id.starts_with(':')
}

fn lane_index(v: &VehicleSample) -> Option<u32> {
    v.lane_id.rsplit('_').next()?.parse().ok()
}

fn f64_var(conn: &mut Connection, domain: u8, var: u8, id: &str) -> f64 {
    conn.get(domain, var, id)
        .expect("get")
        .as_f64()
        .expect("a double")
}

/// Metres left on the vehicle's lane.
fn lane_left_m(conn: &mut Connection, v: &VehicleSample) -> f64 {
    let pos = f64_var(conn, tc::CMD_GET_VEHICLE_VARIABLE, VAR_LANEPOSITION, &v.id);
    let len = f64_var(conn, tc::CMD_GET_LANE_VARIABLE, tc::VAR_LENGTH, &v.lane_id);
    len - pos
}

/// True when no other vehicle is on the same lane within `gap_m` ahead.
fn free_ahead(conn: &mut Connection, obs: &StepObservation, v: &VehicleSample, gap_m: f64) -> bool {
    let pos = f64_var(conn, tc::CMD_GET_VEHICLE_VARIABLE, VAR_LANEPOSITION, &v.id);
    let others: Vec<String> = obs
        .vehicles
        .iter()
        .filter(|o| o.id != v.id && o.lane_id == v.lane_id)
        .map(|o| o.id.clone())
        .collect();
    others.iter().all(|o| {
        let p = f64_var(conn, tc::CMD_GET_VEHICLE_VARIABLE, VAR_LANEPOSITION, o);
        p < pos || p > pos + gap_m
    })
}

/// Vehicles on a normal edge driving faster than `min_speed_mps`.
fn moving(obs: &StepObservation, min_speed_mps: f64) -> Vec<VehicleSample> {
    obs.vehicles
        .iter()
        .filter(|v| on_normal_edge(v) && v.speed_mps > min_speed_mps)
        .cloned()
        .collect()
}

fn ids(vs: &[VehicleSample]) -> Vec<String> {
    vs.iter().map(|v| v.id.clone()).collect()
}

/// Smallest signed difference of two SUMO angles, degrees in [0, 180].
fn angle_diff_deg(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

#[test]
fn sudden_stop_brakes_at_decel_to_standstill_and_holds() {
    let mut sumo = launch("grid4", 42);
    let obs = run_until(&mut sumo, 40.0);
    let mut cands = Vec::new();
    for v in moving(&obs, 9.0) {
        if lane_left_m(&mut sumo.conn, &v) > 40.0 && free_ahead(&mut sumo.conn, &obs, &v, 30.0) {
            cands.push(v);
        }
    }
    let (decel, hold) = (7.0, 5.0);
    let kind = BehaviourKind::SuddenStop {
        decel_mps2: decel,
        hold_s: hold,
    };
    let inj = inject(&mut sumo, &obs, kind, &ids(&cands), 1, 12.0, |_, _, _| {});
    let v0 = inj.trace[0].v.speed_mps;
    let brake_s = v0 / decel;
    let stop = inj
        .trace
        .iter()
        .find(|s| s.v.speed_mps < STOPPED_MPS)
        .unwrap_or_else(|| panic!("{} never stopped: {:?}", inj.vehicle, inj.speeds()));
    let took = stop.t - inj.start_s;
    assert!(
        took <= brake_s + 0.35,
        "stopped after {took:.2} s, expected {brake_s:.2} s from {v0:.1} m/s"
    );
    // It brakes (at about decel), it does not vanish into a standstill.
    assert!(
        took >= brake_s - 0.25,
        "stopped after {took:.2} s: harder than {decel} m/s2 from {v0:.1} m/s"
    );
    let max_decel = inj
        .trace
        .windows(2)
        .map(|w| (w[0].v.speed_mps - w[1].v.speed_mps) / (w[1].t - w[0].t))
        .fold(0.0, f64::max);
    assert!(
        max_decel <= decel * 1.3 + 0.5,
        "braked at {max_decel:.1} m/s2, asked {decel}"
    );
    // Holds the standstill for hold_s.
    let held: Vec<&Sample> = inj
        .trace
        .iter()
        .filter(|s| s.t >= stop.t && s.t <= stop.t + hold - 0.2)
        .collect();
    assert!(
        held.len() >= 45,
        "only {} samples after the stop",
        held.len()
    );
    assert!(
        held.iter().all(|s| s.v.speed_mps < STOPPED_MPS),
        "moved while holding: {:?}",
        held.iter().map(|s| s.v.speed_mps).collect::<Vec<_>>()
    );
    assert!(inj.event_texts()[0].starts_with("sudden_stop: braking from"));
    // Then control goes back to SUMO.
    assert!(
        inj.event_texts()
            .iter()
            .any(|t| t == "sudden_stop: ended, control back to SUMO"),
        "never released: {:?}",
        inj.event_texts()
    );
}

#[test]
fn junction_stall_stops_inside_the_junction() {
    let mut sumo = launch("priority", 42);
    let obs = run_until(&mut sumo, 40.0);
    let mut cands = Vec::new();
    for v in moving(&obs, 5.0) {
        if lane_left_m(&mut sumo.conn, &v) < 60.0 {
            cands.push(v);
        }
    }
    let hold = 5.0;
    let kind = BehaviourKind::JunctionStall { hold_s: hold };
    let inj = inject(&mut sumo, &obs, kind, &ids(&cands), 2, 25.0, |_, _, _| {});
    let stalled: Vec<&Sample> = inj
        .trace
        .iter()
        .filter(|s| s.v.road_id.starts_with(':') && s.v.speed_mps < STOPPED_MPS)
        .collect();
    let (Some(first), Some(last)) = (stalled.first(), stalled.last()) else {
        panic!(
            "{} never stood in a junction: {:?}",
            inj.vehicle,
            inj.trace
                .iter()
                .map(|s| (s.v.road_id.as_str(), s.v.speed_mps))
                .collect::<Vec<_>>()
        );
    };
    assert!(
        last.t - first.t >= hold - 0.3 && stalled.len() as f64 >= (hold - 0.3) / 0.1,
        "stood in the junction only {:.1} s",
        last.t - first.t
    );
    // One lane of one junction, all the time.
    assert!(stalled.iter().all(|s| s.v.lane_id == first.v.lane_id));
    assert!(inj
        .event_texts()
        .iter()
        .any(|t| t.starts_with("junction_stall: stopped on :")));
}

/// The non-internal edges of a network, with their end nodes, over TraCI.
fn edge_nodes(conn: &mut Connection) -> Vec<(String, String, String)> {
    const FROM_JUNCTION: u8 = 0x7b;
    const TO_JUNCTION: u8 = 0x7c;
    let edges = conn.edge_ids().expect("edge ids");
    let mut out = Vec::new();
    for e in edges.into_iter().filter(|e| !e.starts_with(':')) {
        let from = conn
            .get(tc::CMD_GET_EDGE_VARIABLE, FROM_JUNCTION, &e)
            .expect("from junction");
        let to = conn
            .get(tc::CMD_GET_EDGE_VARIABLE, TO_JUNCTION, &e)
            .expect("to junction");
        let (Some(from), Some(to)) = (from.as_str(), to.as_str()) else {
            panic!("junction ids of {e}");
        };
        out.push((e.clone(), from.to_string(), to.to_string()));
    }
    out
}

#[test]
fn u_turn_drives_back_on_the_road_it_came_from() {
    let mut sumo = launch("grid4", 42);
    // The heading of every vehicle on every edge it drove, while warming up.
    let mut heading: std::collections::BTreeMap<(String, String), f64> = Default::default();
    let mut obs = sumo.step().expect("step");
    while obs.time_s < 40.0 - 1e-9 {
        for v in obs.vehicles.iter().filter(|v| on_normal_edge(v)) {
            heading.insert((v.id.clone(), v.road_id.clone()), v.angle_deg);
        }
        obs = sumo.step().expect("step");
    }
    let nodes = edge_nodes(&mut sumo.conn);
    let reverse_of = |edge: &str| -> Option<String> {
        let (_, f, t) = nodes.iter().find(|(e, _, _)| e == edge)?;
        nodes
            .iter()
            .find(|(_, f2, t2)| f2 == t && t2 == f)
            .map(|(e, _, _)| e.clone())
    };
    // Vehicles past their first edge (seen on the previous one), early on
    // their current one.
    let mut cands = Vec::new();
    let mut came_from = std::collections::BTreeMap::new();
    for v in moving(&obs, 5.0) {
        let route = sumo.conn.vehicle().route(&v.id).expect("route");
        let Some(i) = route.iter().position(|e| *e == v.road_id) else {
            continue;
        };
        let Some(prev) = i.checked_sub(1).map(|i| route[i].clone()) else {
            continue;
        };
        if heading.contains_key(&(v.id.clone(), prev.clone()))
            && lane_left_m(&mut sumo.conn, &v) > 80.0
        {
            came_from.insert(v.id.clone(), prev);
            cands.push(v);
        }
    }
    let inj = inject(
        &mut sumo,
        &obs,
        BehaviourKind::UTurn,
        &ids(&cands),
        3,
        45.0,
        |_, _, _| {},
    );
    let prev = &came_from[&inj.vehicle];
    let heading_before = heading[&(inj.vehicle.clone(), prev.clone())];
    let back = reverse_of(prev).expect("the previous edge has a reverse");
    let texts = inj.event_texts();
    assert!(texts[0].starts_with("u_turn: from "), "{texts:?}");
    // Later it drives on the road it came from, the other way.
    let on_back: Vec<&Sample> = inj.trace.iter().filter(|s| s.v.road_id == back).collect();
    assert!(
        !on_back.is_empty(),
        "{} never drove back on {back} (came from {prev}): {:?}",
        inj.vehicle,
        inj.trace
            .iter()
            .step_by(10)
            .map(|s| (s.v.road_id.as_str(), s.v.angle_deg.round()))
            .collect::<Vec<_>>()
    );
    let turned = angle_diff_deg(on_back[on_back.len() / 2].v.angle_deg, heading_before);
    assert!(
        turned > 150.0,
        "heading on {back} differs by only {turned:.0} deg from the one on {prev}"
    );
    assert!(
        texts.iter().any(|t| t.starts_with("u_turn: back on")),
        "{texts:?}"
    );
}

#[test]
fn reroute_changes_the_destination_and_drives_off_the_old_route() {
    let mut sumo = launch("grid4", 42);
    let obs = run_until(&mut sumo, 40.0);
    let mut routes = std::collections::BTreeMap::new();
    let mut cands = Vec::new();
    for v in moving(&obs, 5.0) {
        let route = sumo.conn.vehicle().route(&v.id).expect("route");
        if route.len() >= 3 && route.last() != Some(&v.road_id) {
            routes.insert(v.id.clone(), route);
            cands.push(v);
        }
    }
    let mut new_last = None;
    let inj = inject(
        &mut sumo,
        &obs,
        BehaviourKind::Reroute,
        &ids(&cands),
        4,
        40.0,
        |conn, _, v| {
            if new_last.is_none() {
                new_last = conn.vehicle().route(&v.id).expect("route").last().cloned();
            }
        },
    );
    let old = &routes[&inj.vehicle];
    let new_last = new_last.expect("a route after the injection");
    assert_ne!(Some(&new_last), old.last(), "destination unchanged");
    assert!(
        !old.contains(&new_last),
        "new destination {new_last} was on the old route"
    );
    // Read back from the states: it drives on edges the old route did not have.
    let off: Vec<&str> = inj
        .trace
        .iter()
        .filter(|s| on_normal_edge(&s.v) && !old.contains(&s.v.road_id))
        .map(|s| s.v.road_id.as_str())
        .collect();
    assert!(
        !off.is_empty(),
        "{} stayed on its old route {old:?} (new destination {new_last})",
        inj.vehicle
    );
    assert!(inj
        .event_texts()
        .iter()
        .any(|t| t == &format!("reroute: new destination {new_last}")));
}

/// Lane changes seen in a trace: the lane changed while the edge did not.
fn lane_changes(trace: &[Sample]) -> usize {
    trace
        .windows(2)
        .filter(|w| {
            on_normal_edge(&w[0].v)
                && w[0].v.road_id == w[1].v.road_id
                && w[0].v.lane_id != w[1].v.lane_id
        })
        .count()
}

#[test]
fn lane_weaving_changes_lanes_at_least_n_times() {
    let mut sumo = launch("arterial", 42);
    let obs = run_until(&mut sumo, 40.0);
    let mut cands = Vec::new();
    for v in moving(&obs, 5.0) {
        let lanes = sumo.conn.edge_lane_count(&v.road_id).expect("lanes");
        if lanes >= 2 && lane_left_m(&mut sumo.conn, &v) > 150.0 {
            cands.push(v);
        }
    }
    let (changes, interval) = (4, 3.0);
    let kind = BehaviourKind::LaneWeaving {
        changes,
        interval_s: interval,
    };
    let inj = inject(&mut sumo, &obs, kind, &ids(&cands), 5, 16.0, |_, _, _| {});
    let n = lane_changes(&inj.trace);
    // One change may be lost at the end of a lane.
    assert!(
        n >= (changes - 1) as usize,
        "{} changed lanes {n} times, asked {changes}: {:?}",
        inj.vehicle,
        inj.trace
            .iter()
            .step_by(5)
            .map(|s| s.v.lane_id.as_str())
            .collect::<Vec<_>>()
    );
    let texts = inj.event_texts();
    assert!(
        texts[0].starts_with("lane_weaving: 4 forced lane changes"),
        "{texts:?}"
    );
}

#[test]
fn speeding_exceeds_the_limit_by_more_than_20_percent() {
    let mut sumo = launch("arterial", 42);
    let obs = run_until(&mut sumo, 40.0);
    // Vehicles that by themselves keep to the limit (speed factor <= 1),
    // with a free lane ahead.
    let mut cands = Vec::new();
    for v in moving(&obs, 8.0) {
        let factor = f64_var(
            &mut sumo.conn,
            tc::CMD_GET_VEHICLE_VARIABLE,
            VAR_SPEED_FACTOR,
            &v.id,
        );
        if factor <= 1.0
            && lane_left_m(&mut sumo.conn, &v) > 150.0
            && free_ahead(&mut sumo.conn, &obs, &v, 80.0)
        {
            cands.push(v);
        }
    }
    let mut ratio: f64 = 0.0;
    let kind = BehaviourKind::Speeding {
        factor: 1.6,
        duration_s: 10.0,
    };
    let inj = inject(&mut sumo, &obs, kind, &ids(&cands), 6, 8.0, |conn, _, v| {
        if on_normal_edge(v) {
            let limit = conn.lane_max_speed(&v.lane_id).expect("limit");
            ratio = ratio.max(v.speed_mps / limit);
        }
    });
    assert!(
        ratio > 1.2,
        "{} drove at most {ratio:.2} x the limit: {:?}",
        inj.vehicle,
        inj.speeds()
    );
    // With the car's own acceleration, not a jump.
    let max_accel = inj
        .trace
        .windows(2)
        .map(|w| (w[1].v.speed_mps - w[0].v.speed_mps) / (w[1].t - w[0].t))
        .fold(0.0, f64::max);
    assert!(max_accel < 5.0, "accelerated at {max_accel:.1} m/s2");
}

#[test]
fn red_light_running_enters_the_junction_on_red_without_stopping() {
    let mut sumo = launch("grid4", 42);
    let mut obs = run_until(&mut sumo, 30.0);
    // Moving vehicles with a red ahead that lasts until well after they
    // would reach the stop line (so they would have to stop for it).
    let mut cands = Vec::new();
    for _ in 0..300 {
        for v in moving(&obs, 7.0) {
            let next = sumo.conn.vehicle_next_tls(&v.id).expect("next tls");
            let Some(tls) = next.first() else { continue };
            if !tls.is_red() || !(20.0..60.0).contains(&tls.distance_m) {
                continue;
            }
            let switch = sumo
                .conn
                .tls_next_switch_s(&tls.tls_id)
                .expect("next switch");
            if switch - obs.time_s > tls.distance_m / v.speed_mps + 3.0 {
                cands.push(v);
            }
        }
        if !cands.is_empty() {
            break;
        }
        obs = sumo.step().expect("step");
    }
    let mut last_tls = Vec::new();
    let mut at_entry = None;
    let kind = BehaviourKind::RedLightRunning { duration_s: 20.0 };
    let inj = inject(
        &mut sumo,
        &obs,
        kind,
        &ids(&cands),
        7,
        10.0,
        |conn, t, v| {
            if at_entry.is_some() {
                return;
            }
            if v.road_id.starts_with(':') {
                at_entry = Some((t, last_tls.clone()));
            } else {
                // The signals ahead, and the state string of the nearest.
                let next = conn.vehicle_next_tls(&v.id).expect("next tls");
                let state = match next.first() {
                    Some(n) => conn.tls_state(&n.tls_id).expect("tls state"),
                    None => String::new(),
                };
                last_tls = vec![(next, state)];
            }
        },
    );
    let (t_in, tls) = at_entry.unwrap_or_else(|| {
        panic!(
            "{} never entered the junction: {:?}",
            inj.vehicle,
            inj.speeds()
        )
    });
    let before: Vec<f64> = inj
        .trace
        .iter()
        .filter(|s| s.t < t_in)
        .map(|s| s.v.speed_mps)
        .collect();
    let min = before.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(
        min > 2.0,
        "{} slowed to {min:.1} m/s before the junction",
        inj.vehicle
    );
    // The link it took was red the step before it entered: in the vehicle's
    // view of the signal and in the signal's own state string.
    let (next, state) = tls.first().expect("observed before the junction");
    let link = next.first().expect("a signal ahead before the junction");
    assert!(
        link.is_red() && link.distance_m < 5.0,
        "entered on {link:?}, not on a red stop line"
    );
    let index = usize::try_from(link.link_index).expect("index");
    assert!(
        matches!(state.chars().nth(index), Some('r' | 'R')),
        "link {index} of {} in state {state} was not red",
        link.tls_id
    );
    assert!(inj.event_texts()[0].starts_with("red_light_running: ignoring signals"));
}

#[test]
fn sudden_acceleration_ramps_hard_by_about_delta() {
    let mut sumo = launch("arterial", 42);
    let obs = run_until(&mut sumo, 40.0);
    let mut cands = Vec::new();
    for v in moving(&obs, 6.0) {
        if v.speed_mps < 16.0
            && lane_left_m(&mut sumo.conn, &v) > 150.0
            && free_ahead(&mut sumo.conn, &obs, &v, 100.0)
        {
            cands.push(v);
        }
    }
    let (delta, ramp, hold) = (6.0, 1.5, 3.0);
    let kind = BehaviourKind::SuddenAcceleration {
        delta_mps: delta,
        ramp_s: ramp,
        hold_s: hold,
    };
    let inj = inject(
        &mut sumo,
        &obs,
        kind,
        &ids(&cands),
        8,
        ramp + hold,
        |_, _, _| {},
    );
    let v0 = inj.trace[0].v.speed_mps;
    let ramp_samples: Vec<&Sample> = inj
        .trace
        .iter()
        .filter(|s| s.t <= inj.start_s + ramp + 1e-6)
        .collect();
    let accel = ramp_samples
        .windows(2)
        .map(|w| (w[1].v.speed_mps - w[0].v.speed_mps) / (w[1].t - w[0].t))
        .fold(0.0, f64::max);
    assert!(
        accel > 2.5,
        "{}: at most {accel:.2} m/s2 in the ramp",
        inj.vehicle
    );
    let at_ramp_end = ramp_samples.last().expect("samples").v.speed_mps;
    assert!(
        (at_ramp_end - v0 - delta).abs() < 1.0,
        "{v0:.1} -> {at_ramp_end:.1} m/s, asked +{delta}"
    );
    // Held there (not back to its own speed at once).
    let held = inj
        .trace
        .iter()
        .filter(|s| s.t > inj.start_s + ramp + 0.5 && s.t < inj.start_s + ramp + hold - 0.2)
        .map(|s| s.v.speed_mps)
        .fold(f64::INFINITY, f64::min);
    assert!(
        held > v0 + delta - 1.0,
        "fell back to {held:.1} m/s while holding"
    );
}

#[test]
fn late_exit_cuts_from_lane_2_to_lane_0_within_10_s() {
    let mut sumo = launch("arterial", 42);
    let obs = run_until(&mut sumo, 40.0);
    let mut cands = Vec::new();
    for v in moving(&obs, 5.0) {
        if lane_index(&v) == Some(2) && lane_left_m(&mut sumo.conn, &v) > 150.0 {
            cands.push(v);
        }
    }
    let inj = inject(
        &mut sumo,
        &obs,
        BehaviourKind::LateExit,
        &ids(&cands),
        10,
        10.0,
        |_, _, _| {},
    );
    let start = &inj.trace[0].v;
    assert_eq!(lane_index(start), Some(2));
    let reached = inj
        .trace
        .iter()
        .find(|s| s.v.road_id == start.road_id && lane_index(&s.v) == Some(0));
    let Some(reached) = reached else {
        panic!(
            "{} did not reach lane 0 of {} within 10 s: {:?}",
            inj.vehicle,
            start.road_id,
            inj.trace
                .iter()
                .step_by(5)
                .map(|s| s.v.lane_id.as_str())
                .collect::<Vec<_>>()
        );
    };
    assert!(reached.t - inj.start_s <= 10.0);
    // Across every lane, lane 1 included.
    assert!(inj.trace.iter().any(|s| lane_index(&s.v) == Some(1)));
    assert!(inj.event_texts()[0].starts_with("late_exit: cutting from lane 2 to lane 0"));
}

#[test]
fn hesitation_stops_and_goes_repeatedly() {
    let mut sumo = launch("arterial", 42);
    let obs = run_until(&mut sumo, 40.0);
    let mut cands = Vec::new();
    for v in moving(&obs, 8.0) {
        if lane_left_m(&mut sumo.conn, &v) > 200.0 {
            cands.push(v);
        }
    }
    let kind = BehaviourKind::Hesitation {
        cycles: 3,
        stop_s: 1.5,
        wait_s: 2.0,
        go_s: 3.0,
    };
    let inj = inject(&mut sumo, &obs, kind, &ids(&cands), 9, 20.0, |_, _, _| {});
    // Count stop (< 0.1 m/s) then go (> 2 m/s) cycles.
    let (mut cycles, mut stopped) = (0, false);
    for s in &inj.trace {
        if s.v.speed_mps < STOPPED_MPS {
            stopped = true;
        } else if stopped && s.v.speed_mps > 2.0 {
            cycles += 1;
            stopped = false;
        }
    }
    assert!(
        cycles >= 2,
        "{}: {cycles} stop-and-go cycles: {:?}",
        inj.vehicle,
        inj.trace
            .iter()
            .step_by(5)
            .map(|s| (s.v.speed_mps * 10.0).round() / 10.0)
            .collect::<Vec<_>>()
    );
    assert!(inj.event_texts().iter().any(|t| t == "hesitation: done"));
}

#[test]
fn late_exit_takes_the_off_ramp_of_the_motorway() {
    let mut sumo = launch("highway", 42);
    let mut obs = run_until(&mut sumo, 60.0);
    // Through traffic in the left lane, close to the diverge.
    let mut cands = Vec::new();
    for _ in 0..300 {
        for v in moving(&obs, 10.0) {
            if v.road_id != "main_mid" || lane_index(&v) != Some(2) {
                continue;
            }
            let route = sumo.conn.vehicle().route(&v.id).expect("route");
            let left = lane_left_m(&mut sumo.conn, &v);
            if route.iter().any(|e| e == "main_out") && (250.0..450.0).contains(&left) {
                cands.push(v);
            }
        }
        if !cands.is_empty() {
            break;
        }
        obs = sumo.step().expect("step");
    }
    let inj = inject(
        &mut sumo,
        &obs,
        BehaviourKind::LateExit,
        &ids(&cands),
        11,
        25.0,
        |_, _, _| {},
    );
    assert!(
        inj.trace.iter().any(|s| s.v.road_id == "ramp_off"),
        "{} did not take the ramp: {:?}",
        inj.vehicle,
        inj.trace
            .iter()
            .step_by(10)
            .map(|s| s.v.lane_id.as_str())
            .collect::<Vec<_>>()
    );
    assert!(inj.trace.iter().all(|s| s.v.road_id != "main_out"));
    assert!(
        inj.event_texts()[0].ends_with("to lane 0, exiting onto ramp_off"),
        "{:?}",
        inj.event_texts()
    );
}
