//! Pedestrians against a real sumo on `scenarios/walkers` (sidewalks,
//! crossings, walking areas, walking people): persons observed alike on both
//! backends, the walkable area of the map, and the two pedestrian
//! behaviours (`jaywalking`, `crossing_on_red`) verified from the observed
//! states against the map and SUMO's lights.
//!
//! libsumo is one simulation per process: every test that opens one holds
//! `LIBSUMO`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Mutex, MutexGuard};

use common::{repo_root, scenario, sumo_install};
use destine_predictor::SignalState;
use destine_sim::backend::Backend;
use destine_sim::behaviour::{BehaviourEngine, BehaviourKind, BehaviourSpec, Targets};
use destine_sim::libsumo::LibsumoSim;
use destine_sim::net::{EdgeFunction, RoadMap};
use destine_sim::sumo::{SumoOptions, SumoProcess};
use destine_sim::traci::{StepObservation, VehicleSample};

static LIBSUMO: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> MutexGuard<'static, ()> {
    LIBSUMO.lock().unwrap_or_else(|e| e.into_inner())
}

fn walkers_map() -> RoadMap {
    RoadMap::from_file(repo_root().join("scenarios/walkers/walkers.net.xml")).unwrap()
}

fn tcp() -> SumoProcess {
    let s = scenario("walkers");
    SumoProcess::launch(&sumo_install(), &SumoOptions::new(&s.sumocfg, 42)).unwrap()
}

/// A person's state with floats as bits.
type PersonBits = (String, [u64; 6], [String; 4]);

fn person_bits(o: &StepObservation) -> Vec<PersonBits> {
    o.persons
        .iter()
        .map(|p| {
            (
                p.id.clone(),
                [
                    p.front_x_m.to_bits(),
                    p.front_y_m.to_bits(),
                    p.angle_deg.to_bits(),
                    p.speed_mps.to_bits(),
                    p.length_m.to_bits(),
                    p.width_m.to_bits(),
                ],
                [
                    p.lane_id.clone(),
                    p.road_id.clone(),
                    p.vehicle_class.clone(),
                    p.type_id.clone(),
                ],
            )
        })
        .collect()
}

fn person_trace(b: &mut dyn Backend, steps: usize) -> Vec<(Vec<PersonBits>, Vec<String>)> {
    (0..steps)
        .map(|_| {
            let o = b.step().unwrap();
            (person_bits(&o), o.persons_arrived.clone())
        })
        .collect()
}

#[test]
fn persons_are_observed_alike_on_both_backends() {
    let mut sumo = tcp();
    let theirs = person_trace(&mut sumo, 900);
    Box::new(sumo).close().unwrap();
    let _guard = one_at_a_time();
    let s = scenario("walkers");
    let mut ls = LibsumoSim::launch(&SumoOptions::new(&s.sumocfg, 42)).unwrap();
    let ours = person_trace(&mut ls, 900);
    ls.close().unwrap();

    let person_steps: usize = ours.iter().map(|(p, _)| p.len()).sum();
    assert!(
        person_steps > 5000,
        "only {person_steps} person-steps in 90 s: the test proves little"
    );
    if let Some(i) = (0..ours.len()).find(|&i| theirs[i] != ours[i]) {
        panic!("step {}: tcp {:?}\nlibsumo {:?}", i + 1, theirs[i], ours[i]);
    }
    // They walk on sidewalks, walking areas and crossings, as pedestrians.
    let map = walkers_map();
    let mut functions = BTreeSet::new();
    for (persons, _) in &ours {
        for (id, _, [lane, _, class, _]) in persons {
            assert_eq!(class, "pedestrian", "{id}");
            let l = map.lane(lane).unwrap_or_else(|| panic!("{id} on {lane}"));
            functions.insert(format!("{:?}", l.function));
        }
    }
    for f in ["Normal", "WalkingArea", "Crossing"] {
        assert!(
            functions.contains(f),
            "nobody walked on a {f} lane: {functions:?}"
        );
    }
}

#[test]
fn the_walkable_area_is_sidewalks_crossings_and_walking_areas() {
    let map = walkers_map();
    let mut checked = BTreeMap::new();
    for lane in map.lanes() {
        // The middle of the first segment (a lane's ends touch junctions).
        let [a, b] = match lane.centerline.as_slice() {
            [a, b, ..] => [*a, *b],
            _ => continue,
        };
        let mid = [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])];
        let kind = if lane.function == EdgeFunction::WalkingArea {
            "walkingarea"
        } else if lane.function == EdgeFunction::Crossing {
            "crossing"
        } else if lane.is_drivable() {
            if lane.is_internal() {
                continue; // inside a junction, crossed by crossings
            }
            "road"
        } else {
            "sidewalk"
        };
        *checked.entry(kind).or_insert(0) += 1;
        match kind {
            "road" => {
                assert!(map.is_drivable(mid), "{}", lane.id);
                assert!(!map.is_walkable(mid), "road lane {} is walkable", lane.id);
            }
            "sidewalk" => {
                assert!(map.is_walkable(mid), "{}", lane.id);
                assert!(!map.is_drivable(mid), "sidewalk {} is drivable", lane.id);
            }
            "crossing" => assert!(map.is_walkable(mid), "{}", lane.id),
            _ => {
                // A walking area's shape is its polygon: its centroid.
                let n = lane.centerline.len() as f64;
                let c = lane
                    .centerline
                    .iter()
                    .fold([0.0, 0.0], |a, p| [a[0] + p[0] / n, a[1] + p[1] / n]);
                assert!(map.is_walkable(c), "{}", lane.id);
            }
        }
    }
    for k in ["road", "sidewalk", "crossing", "walkingarea"] {
        assert!(checked.get(k).copied().unwrap_or(0) >= 4, "{checked:?}");
    }
    // Crossings at signalized junctions carry their light.
    let signalled = map
        .lanes()
        .iter()
        .filter(|l| l.function == EdgeFunction::Crossing && l.signal_link().is_some())
        .count();
    assert!(signalled >= 8, "{signalled} crossings with a light");
}

/// Persons on crossings at one step, with their crossing's light now.
fn on_crossings(
    map: &RoadMap,
    obs: &StepObservation,
    sim: &mut dyn Backend,
) -> Vec<(String, Option<SignalState>)> {
    let mut out = Vec::new();
    for p in &obs.persons {
        let Some(lane) = map.lane(&p.lane_id) else {
            continue;
        };
        if lane.function != EdgeFunction::Crossing {
            continue;
        }
        let state = lane.signal_link().map(|l| sim.tls_state(&l.tls).unwrap());
        let signal = lane.signal_state(|_| state.as_deref());
        out.push((p.id.clone(), signal));
    }
    out
}

fn spec(kind: BehaviourKind, start_s: f64, max: usize) -> BehaviourSpec {
    BehaviourSpec {
        kind,
        start_s,
        targets: Targets {
            share: Some(1.0),
            max: Some(max),
            ..Targets::default()
        },
        every_s: None,
    }
}

/// Steps a run with `schedule` to `end_s`; per step the observation's
/// persons and who stood on a crossing at red.
fn run_people(
    sim: &mut dyn Backend,
    map: &RoadMap,
    schedule: Vec<BehaviourSpec>,
    end_s: f64,
) -> (
    Vec<Vec<VehicleSample>>,
    BTreeSet<String>,
    Vec<String>,
    BTreeSet<String>,
) {
    let mut engine = BehaviourEngine::new(schedule);
    let mut steps = Vec::new();
    let mut on_red = BTreeSet::new();
    let mut texts = Vec::new();
    loop {
        let obs = sim.step().unwrap();
        for (id, signal) in on_crossings(map, &obs, sim) {
            if signal == Some(SignalState::Red) {
                on_red.insert(id);
            }
        }
        let events = engine
            .update(obs.time_s, &obs.vehicles, &obs.persons, sim, None)
            .unwrap();
        texts.extend(events.iter().map(|e| format!("{} {}", e.vehicle, e.text)));
        steps.push(obs.persons.clone());
        if obs.time_s >= end_s - 1e-9 {
            break;
        }
    }
    let injected = engine
        .injections()
        .iter()
        .map(|i| i.vehicle.clone())
        .collect();
    (steps, on_red, texts, injected)
}

#[test]
fn crossing_on_red_walks_onto_crossings_at_red_and_nobody_else_does() {
    let map = walkers_map();
    // Without the behaviour SUMO's walkers wait for green.
    let mut sumo = tcp();
    let (_, on_red, _, _) = run_people(&mut sumo, &map, Vec::new(), 120.0);
    Box::new(sumo).close().unwrap();
    // A walker who enters as the light turns may still be on it at red.
    let baseline = on_red.len();

    // Every 5 s, to the persons that arrived since.
    let mut red = spec(BehaviourKind::CrossingOnRed { duration_s: 60.0 }, 10.0, 40);
    red.every_s = Some(5.0);
    let schedule = vec![red];
    let _guard = one_at_a_time();
    let s = scenario("walkers");
    let mut ls = LibsumoSim::launch(&SumoOptions::new(&s.sumocfg, 42)).unwrap();
    let (_, on_red, texts, injected) = run_people(&mut ls, &map, schedule, 120.0);
    ls.close().unwrap();
    let started: Vec<&String> = texts
        .iter()
        .filter(|t| t.contains("walking onto"))
        .collect();
    assert!(started.len() >= 3, "{texts:#?}");
    let red_runners: Vec<&String> = on_red.iter().filter(|p| injected.contains(*p)).collect();
    assert!(
        red_runners.len() >= 3,
        "only {red_runners:?} of {injected:?} were seen on a crossing at red\n{texts:#?}"
    );
    let others = on_red.len() - red_runners.len();
    assert!(
        others <= baseline,
        "{others} persons without the behaviour on red crossings (baseline {baseline})"
    );
    assert!(
        texts.iter().any(|t| t.contains("crossing_on_red: across")),
        "{texts:#?}"
    );
}

#[test]
fn jaywalkers_cross_the_carriageway_away_from_crossings() {
    let map = walkers_map();
    let crossings: Vec<&destine_sim::net::Lane> = map
        .lanes()
        .iter()
        .filter(|l| l.function == EdgeFunction::Crossing)
        .collect();
    let near_crossing = |xy: [f64; 2]| {
        crossings.iter().any(|l| {
            l.centerline
                .iter()
                .any(|p| (p[0] - xy[0]).hypot(p[1] - xy[1]) < 8.0)
        })
    };
    let on_carriageway = |steps: &[Vec<VehicleSample>], who: &BTreeSet<String>| {
        let mut seen: BTreeMap<String, usize> = BTreeMap::new();
        for persons in steps {
            for p in persons.iter().filter(|p| who.contains(&p.id)) {
                let xy = [p.front_x_m, p.front_y_m];
                if map.is_drivable(xy) && !map.is_walkable(xy) && !near_crossing(xy) {
                    *seen.entry(p.id.clone()).or_default() += 1;
                }
            }
        }
        seen
    };
    let schedule = vec![spec(BehaviourKind::Jaywalking { speed_mps: 1.6 }, 20.0, 5)];
    let mut sumo = tcp();
    let (steps, _, texts, injected) = run_people(&mut sumo, &map, schedule, 80.0);
    Box::new(sumo).close().unwrap();
    let all: BTreeSet<String> = steps.iter().flatten().map(|p| p.id.clone()).collect();
    let crossed = on_carriageway(&steps, &injected);
    // A jaywalker is seen on the road mid-block for seconds (6 m of road at
    // 1.6 m/s); nobody else ever is.
    let long: Vec<_> = crossed.iter().filter(|(_, &n)| n >= 20).collect();
    assert!(long.len() >= 3, "{crossed:?}\n{texts:#?}");
    let others: BTreeSet<String> = all.difference(&injected).cloned().collect();
    assert!(on_carriageway(&steps, &others).is_empty());
    // ... and walks on along the far sidewalk.
    let reached = texts
        .iter()
        .filter(|t| t.contains("jaywalking: reached"))
        .count();
    assert!(reached >= 3, "{texts:#?}");
}
