//! The physics baselines: straight lines are exact for `cv`, circles for
//! `ctrv` (also across the heading wrap-around and with gaps in the history),
//! `physics6` has six modes whose probabilities sum to 1.

use destine_predictor::baseline::{
    baseline_by_name, estimate_yaw_rate_radps, physics6_modes, wrap_angle_rad, ConstantTurnRate,
    ConstantVelocity, Physics6, BASELINE_NAMES, PEDESTRIAN_MODES, PHYSICS6_MODES,
};
use destine_predictor::{
    AgentKind, AgentState, PredictError, Prediction, Predictor, Scene, SceneAgent, DT_S, T_OBS,
    T_PRED,
};
use std::f64::consts::PI;

/// The state at time `t_s` (t = 0 is "now") of a motion given as a function.
type Motion = dyn Fn(f64) -> AgentState;

fn straight(t_s: f64) -> AgentState {
    let heading_rad: f64 = 2.4;
    let speed_mps = 8.0;
    AgentState {
        x_m: 1000.0 + speed_mps * t_s * heading_rad.cos(),
        y_m: -500.0 + speed_mps * t_s * heading_rad.sin(),
        heading_rad,
        speed_mps,
        valid: true,
    }
}

/// A circle of radius 20 m at 0.4 rad/s (8 m/s), counter-clockwise, whose
/// heading passes +-pi during the history.
fn circle(t_s: f64) -> AgentState {
    circle_with(t_s, 0.4)
}

fn circle_with(t_s: f64, omega_radps: f64) -> AgentState {
    let radius_m = 20.0;
    // Counter-clockwise: heading = phase + pi/2; at t = -0.5 s it is pi.
    let phase = PI / 2.0 + omega_radps * (t_s + 0.5);
    AgentState {
        x_m: 300.0 + radius_m * phase.cos(),
        y_m: 40.0 + radius_m * phase.sin(),
        heading_rad: wrap_angle_rad(phase + PI / 2.0),
        speed_mps: radius_m * omega_radps,
        valid: true,
    }
}

fn agent_from(motion: &Motion, invalid_steps: &[usize]) -> SceneAgent {
    let history = (0..T_OBS)
        .map(|i| {
            let t_s = (i as f64 - (T_OBS - 1) as f64) * DT_S;
            let mut s = motion(t_s);
            if invalid_steps.contains(&i) {
                s = AgentState::INVALID;
            }
            s
        })
        .collect();
    SceneAgent {
        id: "v0".into(),
        kind: AgentKind::Passenger,
        length_m: 4.5,
        width_m: 1.8,
        history,
    }
}

fn future_of(motion: &Motion) -> Vec<[f64; 2]> {
    (1..=T_PRED)
        .map(|t| {
            let s = motion(t as f64 * DT_S);
            [s.x_m, s.y_m]
        })
        .collect()
}

fn scene(agents: Vec<SceneAgent>) -> Scene {
    Scene {
        time_s: 12.3,
        agents,
        lanes: vec![],
    }
}

fn max_err_m(pred: &[[f64; 2]], truth: &[[f64; 2]]) -> f64 {
    assert_eq!(pred.len(), truth.len());
    pred.iter()
        .zip(truth)
        .map(|(p, g)| (p[0] - g[0]).hypot(p[1] - g[1]))
        .fold(0.0, f64::max)
}

fn predict(p: &dyn Predictor, agent: SceneAgent) -> Prediction {
    match p.predict(&scene(vec![agent])) {
        Ok(pred) => pred,
        Err(e) => panic!("{}: {e}", p.name()),
    }
}

#[test]
fn cv_predicts_straight_line_exactly() {
    let pred = predict(&ConstantVelocity, agent_from(&straight, &[]));
    assert_eq!(pred.agents.len(), 1);
    let a = &pred.agents[0];
    assert_eq!(a.id, "v0");
    assert_eq!(a.modes.len(), 1);
    assert_eq!(a.modes[0].len(), T_PRED);
    assert_eq!(a.probabilities, vec![1.0]);
    assert!(max_err_m(&a.modes[0], &future_of(&straight)) < 1e-9);
    // The first point is 0.1 s after t = 0.
    let first = straight(DT_S);
    assert!((a.modes[0][0][0] - first.x_m).abs() < 1e-9);
    // ctrv agrees on a straight line.
    let pred = predict(&ConstantTurnRate, agent_from(&straight, &[]));
    assert!(max_err_m(&pred.agents[0].modes[0], &future_of(&straight)) < 1e-9);
}

#[test]
fn ctrv_predicts_circle_exactly_across_wraparound() {
    // The history's headings cross +-pi (see `circle`).
    let hist = agent_from(&circle, &[]).history;
    let crosses = hist
        .windows(2)
        .any(|w| (w[1].heading_rad - w[0].heading_rad).abs() > PI);
    assert!(crosses, "the test motion must cross the wrap-around");
    assert!((estimate_yaw_rate_radps(&hist) - 0.4).abs() < 1e-9);

    let pred = predict(&ConstantTurnRate, agent_from(&circle, &[]));
    let err = max_err_m(&pred.agents[0].modes[0], &future_of(&circle));
    assert!(err < 1e-6, "ctrv error on a circle: {err} m");
    // cv does not follow the circle.
    let pred = predict(&ConstantVelocity, agent_from(&circle, &[]));
    assert!(max_err_m(&pred.agents[0].modes[0], &future_of(&circle)) > 1.0);
}

#[test]
fn ctrv_clockwise_circle() {
    let cw = |t: f64| {
        // Mirror the ccw circle in x: clockwise motion, yaw rate -0.3 rad/s.
        let s = circle_with(t, 0.3);
        AgentState {
            x_m: -s.x_m,
            heading_rad: wrap_angle_rad(PI - s.heading_rad),
            ..s
        }
    };
    let hist = agent_from(&cw, &[]).history;
    assert!((estimate_yaw_rate_radps(&hist) + 0.3).abs() < 1e-9);
    let pred = predict(&ConstantTurnRate, agent_from(&cw, &[]));
    assert!(max_err_m(&pred.agents[0].modes[0], &future_of(&cw)) < 1e-6);
}

#[test]
fn ctrv_is_robust_to_invalid_steps() {
    // Gaps inside the yaw-rate window, one of them the step just before t = 0.
    let agent = agent_from(&circle, &[0, 5, 16, 18]);
    assert!((estimate_yaw_rate_radps(&agent.history) - 0.4).abs() < 1e-9);
    let pred = predict(&ConstantTurnRate, agent);
    assert!(max_err_m(&pred.agents[0].modes[0], &future_of(&circle)) < 1e-6);
    // A single valid state: yaw rate 0, no panic.
    let lonely: Vec<usize> = (0..T_OBS - 1).collect();
    let agent = agent_from(&circle, &lonely);
    assert_eq!(estimate_yaw_rate_radps(&agent.history), 0.0);
}

#[test]
fn invalid_current_state_extrapolates_from_last_valid() {
    // t = 0 and t = -0.1 s missing: the prediction still starts at t = +0.1 s.
    let agent = agent_from(&straight, &[T_OBS - 1, T_OBS - 2]);
    for p in [
        &ConstantVelocity as &dyn Predictor,
        &ConstantTurnRate,
        &Physics6,
    ] {
        let pred = predict(p, agent.clone());
        assert!(max_err_m(&pred.agents[0].modes[0], &future_of(&straight)) < 1e-9);
    }
    let all_invalid: Vec<usize> = (0..T_OBS).collect();
    let r = ConstantVelocity.predict(&scene(vec![agent_from(&straight, &all_invalid)]));
    assert!(matches!(r, Err(PredictError::BadAgent { ref agent, .. }) if agent == "v0"));
    let mut nan = agent_from(&straight, &[]);
    nan.history[T_OBS - 1].x_m = f64::NAN;
    assert!(ConstantTurnRate.predict(&scene(vec![nan])).is_err());
}

#[test]
fn physics6_has_six_modes_with_probabilities_summing_to_one() {
    for modes in [&PHYSICS6_MODES, &PEDESTRIAN_MODES] {
        let total: f64 = modes.iter().map(|m| m.probability).sum();
        assert!((total - 1.0).abs() < 1e-12);
    }
    let agents = vec![agent_from(&circle, &[]), agent_from(&straight, &[3])];
    let pred = match Physics6.predict(&scene(agents)) {
        Ok(p) => p,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(pred.agents.len(), 2);
    for a in &pred.agents {
        assert_eq!(a.modes.len(), 6);
        assert_eq!(a.goals.len(), 6);
        assert!(a.modes.iter().all(|m| m.len() == T_PRED));
        assert!(a
            .modes
            .iter()
            .flatten()
            .all(|p| p[0].is_finite() && p[1].is_finite()));
        let sum: f64 = a.probabilities.iter().sum();
        assert!((sum - 1.0).abs() < 1e-12);
        assert_eq!(a.most_probable_mode(), Some(0));
        // Modes are distinct hypotheses.
        for i in 0..6 {
            for j in (i + 1)..6 {
                assert!(
                    max_err_m(&a.modes[i], &a.modes[j]) > 0.5,
                    "modes {i} and {j}"
                );
            }
        }
    }
    // Mode 0 is CTRV.
    let ctrv = predict(&ConstantTurnRate, agent_from(&circle, &[]));
    assert!(max_err_m(&pred.agents[0].modes[0], &ctrv.agents[0].modes[0]) < 1e-9);
}

#[test]
fn braking_mode_stops_and_never_reverses() {
    let slow = |t: f64| AgentState {
        x_m: 2.0 * t,
        y_m: 0.0,
        heading_rad: 0.0,
        speed_mps: 2.0,
        valid: true,
    };
    let pred = predict(&Physics6, agent_from(&slow, &[]));
    let brake = &pred.agents[0].modes[3];
    // v^2 / (2 a) = 4 / 5 = 0.8 m, then standing still.
    assert!((brake[T_PRED - 1][0] - 0.8).abs() < 1e-9);
    assert!(brake.windows(2).all(|w| w[1][0] >= w[0][0] - 1e-12));
}

#[test]
fn wrap_angle() {
    assert!((wrap_angle_rad(3.0 * PI) - PI).abs() < 1e-12);
    assert!((wrap_angle_rad(-PI) - PI).abs() < 1e-12);
    assert!((wrap_angle_rad(0.5 - 4.0 * PI) - 0.5).abs() < 1e-12);
    assert!((wrap_angle_rad(-0.5) + 0.5).abs() < 1e-12);
}

#[test]
fn baselines_by_name() {
    for name in BASELINE_NAMES {
        let p = baseline_by_name(name);
        assert_eq!(p.map(|p| p.name().to_owned()), Some(name.to_owned()));
    }
    assert!(baseline_by_name("destine").is_none());
}

#[test]
fn physics6_spreads_pedestrians_by_turning_not_by_braking() {
    assert_eq!(physics6_modes(AgentKind::Pedestrian), &PEDESTRIAN_MODES);
    assert_eq!(physics6_modes(AgentKind::Bicycle), &PHYSICS6_MODES);
    // A walker at 1.4 m/s heading +x: the vehicle spread would brake it at
    // 2.5 m/s^2; the pedestrian one keeps every mode within walking reach
    // and turns some of them sideways.
    let walk = |t_s: f64| AgentState {
        x_m: 1.4 * t_s,
        y_m: 0.0,
        heading_rad: 0.0,
        speed_mps: 1.4,
        valid: true,
    };
    let mut person = agent_from(&walk, &[]);
    person.kind = AgentKind::Pedestrian;
    let mut car = person.clone();
    car.kind = AgentKind::Passenger;
    let pred = Physics6.predict(&scene(vec![person, car])).unwrap();
    let end_y = |a: usize| -> Vec<f64> {
        pred.agents[a]
            .modes
            .iter()
            .map(|m| m[T_PRED - 1][1].abs())
            .collect()
    };
    let spread = |v: Vec<f64>| v.into_iter().fold(0.0f64, f64::max);
    assert!(
        spread(end_y(0)) > spread(end_y(1)),
        "pedestrian modes should fan out more sideways"
    );
}
