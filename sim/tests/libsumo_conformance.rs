//! The in-process libsumo backend against the TCP client, on a real sumo:
//! the same trace bit for bit (every field of every vehicle, every step,
//! with and without set-commands), the same refusals with SUMO's own
//! messages, sumo's message for a scenario it rejects, and one simulation
//! per process.
//!
//! libsumo is one simulation per process and cargo runs a binary's tests on
//! threads: every test here that opens one holds `LIBSUMO` and closes it
//! before returning (libsumo loads again after a close).
//!
//! Not here yet: the same on a real network (RESCO `cologne8`), which needs
//! a fetch script for the network.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::sync::{Mutex, MutexGuard};

use common::{launch, scenario};
use destine_sim::backend::{Backend, BackendKind};
use destine_sim::libsumo::{LibsumoError, LibsumoSim};
use destine_sim::sumo::{SumoError, SumoOptions};
use destine_sim::traci::{StepObservation, TraciError};

static LIBSUMO: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> MutexGuard<'static, ()> {
    LIBSUMO.lock().unwrap_or_else(|e| e.into_inner())
}

fn libsumo(name: &str, seed: u64) -> LibsumoSim {
    let s = scenario(name);
    LibsumoSim::launch(&SumoOptions::new(&s.sumocfg, seed))
        .unwrap_or_else(|e| panic!("launching libsumo on {name}: {e}"))
}

/// Every field of a step, floats as bits, so that `==` is bit equality
/// (and NaN equals NaN).
type Bits = (
    u64,
    i32,
    Vec<String>,
    Vec<String>,
    Vec<String>,
    Vec<(String, [u64; 6], [String; 4])>,
    Vec<String>,
);

fn bits(o: &StepObservation) -> Bits {
    (
        o.time_s.to_bits(),
        o.min_expected_vehicles,
        o.departed.clone(),
        o.arrived.clone(),
        o.teleporting.clone(),
        o.vehicles
            .iter()
            .map(|v| {
                (
                    v.id.clone(),
                    [
                        v.front_x_m.to_bits(),
                        v.front_y_m.to_bits(),
                        v.angle_deg.to_bits(),
                        v.speed_mps.to_bits(),
                        v.length_m.to_bits(),
                        v.width_m.to_bits(),
                    ],
                    [
                        v.lane_id.clone(),
                        v.road_id.clone(),
                        v.vehicle_class.clone(),
                        v.type_id.clone(),
                    ],
                )
            })
            .collect(),
        o.unreadable.iter().map(|(id, _)| id.clone()).collect(),
    )
}

/// What a scripted run did at one step: the commands' outcomes.
type Script = dyn FnMut(u64, &StepObservation, &mut dyn Backend) -> Vec<String>;

/// Step `steps` times; after each step run `script` (set-commands).
fn trace(b: &mut dyn Backend, steps: u64, script: &mut Script) -> (Vec<Bits>, Vec<String>) {
    let mut out = Vec::new();
    let mut log = Vec::new();
    for step in 1..=steps {
        let obs = b
            .step()
            .unwrap_or_else(|e| panic!("{} step {step}: {e}", b.kind()));
        log.extend(script(step, &obs, b));
        out.push(bits(&obs));
    }
    (out, log)
}

/// The first step at which two traces differ, described.
fn first_difference(a: &[Bits], b: &[Bits]) -> Option<String> {
    if a.len() != b.len() {
        return Some(format!("{} steps against {}", a.len(), b.len()));
    }
    a.iter()
        .zip(b)
        .enumerate()
        .find(|(_, (x, y))| x != y)
        .map(|(i, (x, y))| format!("step {}:\n tcp     {x:?}\n libsumo {y:?}", i + 1))
}

fn compare(name: &str, steps: u64, script: fn() -> Box<Script>) -> Vec<Bits> {
    compare_with(name, &[], steps, script)
}

/// Trace `name` (seed 42, sumo's `extra` options) on both backends and
/// require the same steps bit for bit; the libsumo trace.
fn compare_with(name: &str, extra: &[&str], steps: u64, script: fn() -> Box<Script>) -> Vec<Bits> {
    let mut opts = SumoOptions::new(&scenario(name).sumocfg, 42);
    opts.extra_args = extra.iter().map(|s| s.to_string()).collect();
    let mut tcp = destine_sim::sumo::SumoProcess::launch(&common::sumo_install(), &opts)
        .unwrap_or_else(|e| panic!("launching sumo on {name}: {e}"));
    let (theirs, tcp_log) = trace(&mut tcp, steps, &mut *script());
    tcp.close().expect("close tcp");

    let _guard = one_at_a_time();
    let mut ls =
        LibsumoSim::launch(&opts).unwrap_or_else(|e| panic!("launching libsumo on {name}: {e}"));
    let (ours, ls_log) = trace(&mut ls, steps, &mut *script());
    ls.close().expect("close libsumo");

    let vehicle_steps: usize = ours.iter().map(|s| s.5.len()).sum();
    assert!(
        vehicle_steps > 1000,
        "{name}: only {vehicle_steps} vehicle-steps in {steps} steps; the test would prove little"
    );
    if let Some(d) = first_difference(&theirs, &ours) {
        panic!("{name}: the libsumo trace differs from the TCP trace at {d}");
    }
    assert_eq!(tcp_log, ls_log, "the set-commands answered differently");
    ours
}

fn no_commands() -> Box<Script> {
    Box::new(|_, _, _| Vec::new())
}

#[test]
fn libsumo_trace_equals_tcp_trace_bit_for_bit_on_grid4() {
    compare("grid4", 1000, no_commands);
}

/// Jammed vehicles teleport after 2 s: teleporting vehicles (SUMO's invalid
/// values mid-teleport) come out the same, and SUMO's warnings go to the
/// log, not the terminal.
#[test]
fn teleports_equal_tcp_and_sumos_warnings_go_to_the_log() {
    let ours = compare_with("grid4", &["--time-to-teleport", "2"], 600, no_commands);
    let teleports: usize = ours.iter().map(|s| s.4.len()).sum();
    assert!(
        teleports > 3,
        "only {teleports} teleports: the test proves little"
    );

    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("sumo.log");
    let mut opts = SumoOptions::new(&scenario("grid4").sumocfg, 42);
    opts.extra_args = vec!["--time-to-teleport".into(), "2".into()];
    opts.log = Some(log.clone());
    let _guard = one_at_a_time();
    let mut ls = LibsumoSim::launch(&opts).unwrap();
    for _ in 0..300 {
        ls.step().unwrap();
    }
    ls.close().unwrap();
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(
        text.lines()
            .any(|l| l.starts_with("Warning: Teleporting vehicle")),
        "no teleport warning in the log:\n{text}"
    );
}

/// A vehicle mid-teleport can be reported at SUMO's invalid value (-2^30,
/// its lane empty) for many steps: on the procedural `p57_rbt_5arm` (seed 1)
/// one is from step 1942 on, for 66 steps (session 21 found it in
/// harvested windows as a 1.5e9 m jump). Observing it is an error naming
/// it, so neither a harvest nor the closed loop takes it for a position.
#[test]
fn vehicles_mid_teleport_are_not_observed() {
    use destine_sim::observe::observe;
    use destine_sim::traci::subscription::INVALID_DOUBLE;
    let root = common::repo_root();
    let built = std::process::Command::new(root.join("scenarios/procedural.sh"))
        .arg("p57_rbt_5arm")
        .output()
        .unwrap();
    assert!(
        built.status.success(),
        "scenarios/procedural.sh p57_rbt_5arm: {}",
        String::from_utf8_lossy(&built.stderr)
    );
    let cfg = root.join(".gen/p57_rbt_5arm/p57_rbt_5arm.sumocfg");
    let _guard = one_at_a_time();
    let mut ls = LibsumoSim::launch(&SumoOptions::new(&cfg, 1)).unwrap();
    let (mut invalid, mut observed) = (0, 0);
    for _ in 0..2100 {
        let obs = ls.step().unwrap();
        for v in &obs.vehicles {
            match observe(v) {
                Ok(o) => {
                    observed += 1;
                    assert!(
                        o.state.x_m.abs() < 1e4 && o.state.y_m.abs() < 1e4,
                        "{}: observed at ({}, {})",
                        v.id,
                        o.state.x_m,
                        o.state.y_m
                    );
                }
                Err(e) => {
                    assert_eq!(v.front_x_m, INVALID_DOUBLE, "{e}");
                    assert_eq!(e.vehicle, v.id);
                    invalid += 1;
                }
            }
        }
    }
    ls.close().unwrap();
    assert!(
        invalid >= 10 && observed > 10_000,
        "{invalid} samples mid-teleport, {observed} observed: the test proves little"
    );
}

/// Behaviour-style commands on a few vehicles, then the trace goes on: both
/// backends must stay identical, and answer every command alike.
fn commands() -> Box<Script> {
    let mut chosen: Vec<String> = Vec::new();
    Box::new(move |step, obs, b| {
        let mut log = Vec::new();
        let mut note = |what: &str, r: Result<(), TraciError>| {
            log.push(format!("{step} {what}: {}", describe(r)));
        };
        if step == 300 {
            chosen = obs.vehicles.iter().take(4).map(|v| v.id.clone()).collect();
            assert!(chosen.len() >= 3, "too few vehicles at step 300");
            let (a, c, d) = (chosen[0].clone(), chosen[1].clone(), chosen[2].clone());
            note("speed mode", b.set_speed_mode(&a, 0));
            note("slow down", b.slow_down(&a, 0.0, 2.0));
            let accel = b.vehicle_accel_mps2(&c).expect("accel");
            note("accel", b.set_accel(&c, accel * 2.0));
            note(
                "lane change mode",
                b.set_lane_change_mode(&c, 0b1_0000_0000),
            );
            note("change lane", b.change_lane(&c, 0, 5.0));
            let route = b.vehicle_route(&d).expect("route");
            let edges = b.edge_ids().expect("edges");
            let target = edges
                .iter()
                .find(|e| !e.starts_with(':') && !route.contains(e))
                .expect("an edge off the route")
                .clone();
            note("change target", b.change_target(&d, &target));
            note("unknown vehicle", b.set_speed("no-such-vehicle", 1.0));
            note("unknown edge", b.change_target(&d, "no-such-edge"));
            let v = obs.vehicles.iter().find(|v| v.id == c).expect("c present");
            let index = b.vehicle_lane_index(&c).expect("lane index");
            let limit = b.lane_max_speed(&v.lane_id).expect("limit").to_bits();
            let lanes = b.edge_lane_count(&v.road_id).expect("lanes");
            let shape = b.lane_shape(&v.lane_id).expect("shape");
            let from = b.edge_junction(&v.road_id, false).expect("from");
            let to = b.edge_junction(&v.road_id, true).expect("to");
            let tls = b.vehicle_next_tls(&c).expect("next tls");
            let states: Vec<String> = tls
                .iter()
                .map(|t| b.tls_state(&t.tls_id).expect("tls state"))
                .collect();
            note(
                &format!(
                    "queries {index} {limit} {lanes} {shape:?} {from} {to} {tls:?} {states:?}"
                ),
                Ok(()),
            );
        }
        if (301..360).contains(&step) {
            if let Some(a) = chosen.first() {
                note("hold", b.set_speed(a, 0.0));
            }
        }
        if step == 360 {
            if let Some(a) = chosen.first() {
                note("release", b.set_speed(a, -1.0));
                note("speed mode back", b.set_speed_mode(a, 31));
            }
        }
        log
    })
}

fn describe(r: Result<(), TraciError>) -> String {
    match r {
        Ok(()) => "ok".into(),
        Err(e) if e.is_fatal() => panic!("a command failed fatally: {e}"),
        Err(e) => format!("refused: {}", same_words(&e.to_string())),
    }
}

/// SUMO's words without a final period: TCP's server checks a vehicle id
/// itself and says "Vehicle 'x' is not known", libsumo (and TCP for every
/// other refusal) "... is not known.".
fn same_words(message: &str) -> &str {
    message.strip_suffix('.').unwrap_or(message)
}

#[test]
fn libsumo_with_set_commands_equals_tcp_bit_for_bit() {
    compare("grid4", 700, commands);
}

#[test]
fn refusals_carry_sumos_message_like_tcp() {
    let mut tcp = launch("grid4", 42);
    let tcp_err = tcp.set_speed("no-such-vehicle", 1.0).unwrap_err();
    tcp.close().unwrap();

    let _guard = one_at_a_time();
    let mut ls = libsumo("grid4", 42);
    let err = ls.set_speed("no-such-vehicle", 1.0).unwrap_err();
    assert!(
        !err.is_fatal(),
        "a refused command must be recoverable: {err}"
    );
    assert!(!tcp_err.is_fatal());
    assert_eq!(
        same_words(&err.to_string()),
        same_words(&tcp_err.to_string())
    );
    match &err {
        TraciError::Command { message, .. } => {
            assert_eq!(message, "Vehicle 'no-such-vehicle' is not known.")
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
    // The simulation goes on.
    for _ in 0..10 {
        ls.step().expect("step after a refusal");
    }
    assert!((ls.time_s().unwrap() - 1.0).abs() < 1e-9);
    assert!(ls.vehicle_route("no-such-vehicle").is_err());
    ls.close().unwrap();
}

#[test]
fn a_scenario_sumo_rejects_gives_sumos_message_and_the_process_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("broken.sumocfg");
    std::fs::write(
        &cfg,
        r#"<configuration><input><net-file value="missing.net.xml"/></input></configuration>"#,
    )
    .unwrap();
    let _guard = one_at_a_time();
    let err = LibsumoSim::launch(&SumoOptions::new(&cfg, 1)).unwrap_err();
    let text = err.to_string();
    eprintln!("{text}");
    match &err {
        SumoError::Libsumo(LibsumoError::Rejected { message, .. }) => {
            assert!(
                message.starts_with("Error: File '")
                    && message.contains("missing.net.xml")
                    && message.contains("is not accessible"),
                "not sumo's message: {message}"
            );
        }
        other => panic!("expected a rejection, got {other:?}"),
    }
    assert!(text.contains("broken.sumocfg"), "{text}");

    // An option sumo does not know: its own words too.
    let mut opts = SumoOptions::new(&scenario("grid4").sumocfg, 1);
    opts.extra_args = vec!["--no-such-option".into(), "1".into()];
    let err = LibsumoSim::launch(&opts).unwrap_err().to_string();
    assert!(
        err.contains("No option with the name 'no-such-option' exists"),
        "{err}"
    );

    // The process survives and loads a good scenario afterwards.
    let mut ls = libsumo("grid4", 42);
    for _ in 0..20 {
        ls.step().expect("step after a rejected scenario");
    }
    ls.close().unwrap();
}

#[test]
fn a_second_simulation_in_the_process_is_refused() {
    let _guard = one_at_a_time();
    let mut first = libsumo("grid4", 42);
    first.step().unwrap();
    let s = scenario("grid4");
    match LibsumoSim::launch(&SumoOptions::new(&s.sumocfg, 7)) {
        Err(SumoError::Libsumo(LibsumoError::AlreadyOpen)) => {}
        Err(e) => panic!("expected AlreadyOpen, got {e}"),
        Ok(_) => panic!("a second libsumo simulation was opened"),
    }
    // The first one is untouched.
    let obs = first.step().unwrap();
    assert!((obs.time_s - 0.2).abs() < 1e-9, "{}", obs.time_s);
    first.close().unwrap();
    // After closing, a new one loads and starts from time 0.
    let mut again = libsumo("grid4", 7);
    assert!((again.step().unwrap().time_s - 0.1).abs() < 1e-9);
    drop(again); // closes on drop
    let mut third = libsumo("grid4", 7);
    third.step().unwrap();
    third.close().unwrap();
}

#[test]
fn both_backends_launch_by_kind_and_answer_queries() {
    let _guard = one_at_a_time();
    let s = scenario("grid4");
    let install = common::sumo_install();
    let opts = SumoOptions::new(&s.sumocfg, 42);
    let mut b = destine_sim::backend::launch(BackendKind::Libsumo, &install, &opts).unwrap();
    assert_eq!(b.kind(), BackendKind::Libsumo);
    assert!(b.version().contains("1.28"), "{}", b.version());
    b.step().unwrap();
    assert!((b.time_s().unwrap() - 0.1).abs() < 1e-9);
    assert!((b.delta_t_s().unwrap() - 0.1).abs() < 1e-9);
    assert!(b.min_expected_vehicles().unwrap() > 0);
    assert!(b.edge_ids().unwrap().len() > 10);
    assert!(b.exit_status().is_none());
    b.close().unwrap();

    let mut t = destine_sim::backend::launch(BackendKind::Traci, &install, &opts).unwrap();
    assert_eq!(t.kind(), BackendKind::Traci);
    t.step().unwrap();
    t.close().unwrap();

    assert_eq!(
        "libsumo".parse::<BackendKind>().unwrap(),
        BackendKind::Libsumo
    );
    assert_eq!("traci".parse::<BackendKind>().unwrap(), BackendKind::Traci);
    assert!("tcp2".parse::<BackendKind>().is_err());
    assert_eq!(BackendKind::default(), BackendKind::Libsumo);
}

/// A rear-end collision forced on the highway (the follower's safety checks
/// off, driving at 30 m/s into a stopped leader): both backends report the
/// same colliding vehicles at the same step, and before it nobody collides.
#[test]
fn a_forced_collision_is_reported_alike_by_both_backends() {
    let _one = one_at_a_time();
    let s = scenario("highway");
    let mut opts = SumoOptions::new(&s.sumocfg, 42);
    opts.extra_args = vec![
        "--collision.action".into(),
        "warn".into(),
        "--collision.check-junctions".into(),
        "true".into(),
    ];
    let mut seen = Vec::new();
    for kind in [BackendKind::Libsumo, BackendKind::Traci] {
        let mut b = destine_sim::backend::launch(kind, &common::sumo_install(), &opts).unwrap();
        let mut obs = b.step().unwrap();
        while obs.time_s < 60.0 - 1e-9 {
            obs = b.step().unwrap();
            assert!(
                b.colliding_vehicle_ids().unwrap().is_empty(),
                "{kind}: a collision before any was forced"
            );
        }
        // The closest pair on one lane: the follower is behind the leader.
        let mut pair = None;
        for f in &obs.vehicles {
            for l in &obs.vehicles {
                let gap = (l.front_x_m - f.front_x_m).hypot(l.front_y_m - f.front_y_m);
                let ahead = l.front_x_m > f.front_x_m;
                if f.id != l.id
                    && f.lane_id == l.lane_id
                    && !f.lane_id.starts_with(':')
                    && ahead
                    && gap < 80.0
                    && pair.as_ref().is_none_or(|(_, _, g)| gap < *g)
                {
                    pair = Some((f.id.clone(), l.id.clone(), gap));
                }
            }
        }
        let (follower, leader, _) = pair.expect("two vehicles on one lane");
        b.set_speed(&leader, 0.0).unwrap();
        b.set_speed_mode(&follower, 0).unwrap();
        b.set_speed(&follower, 30.0).unwrap();
        let mut hit = None;
        for _ in 0..200 {
            let o = b.step().unwrap();
            let ids = b.colliding_vehicle_ids().unwrap();
            if !ids.is_empty() {
                hit = Some((o.time_s.to_bits(), ids));
                break;
            }
        }
        let (t, ids) = hit.unwrap_or_else(|| panic!("{kind}: no collision reported"));
        assert!(
            ids.contains(&follower),
            "{kind}: {ids:?} lacks the follower {follower}"
        );
        seen.push((follower, leader, t, ids));
        b.close().unwrap();
    }
    assert_eq!(seen[0], seen[1], "libsumo against TCP");
}
