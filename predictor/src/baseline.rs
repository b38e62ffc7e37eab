//! Physics baselines behind the [`Predictor`] trait: constant velocity (`cv`),
//! constant turn rate and velocity (`ctrv`), each with one mode, and a
//! multimodal `physics6` with K = 6 (a fixed spread of accelerations and yaw
//! rates with fixed probabilities) so that K = 6 comparisons are fair.
//!
//! Every baseline predicts [`T_PRED`] points at 10 Hz starting 0.1 s after
//! t = 0, in the world frame, from the agent's last valid state (normally the
//! state at t = 0; if that is invalid, from the latest valid one, with the
//! prediction times counted from that state, so the output still starts 0.1 s
//! after t = 0). Speed and heading come from the state's `speed_mps` and
//! `heading_rad`. The baselines have no uncertainty estimate (`scales_m` is
//! empty); each mode's goal is its last point.

use crate::scene::{
    AgentKind, AgentPrediction, AgentState, PredictError, Prediction, Predictor, Scene, SceneAgent,
};
use crate::{DT_S, T_PRED};

/// Yaw-rate estimates are clamped to this magnitude, rad/s (heading noise of
/// slow or stationary agents would otherwise spin them).
pub const MAX_YAW_RATE_RADPS: f64 = 1.5;
/// The yaw rate is estimated from the valid states among the last this many
/// history steps (0.4 s of heading change at 10 Hz).
pub const YAW_RATE_WINDOW_STEPS: usize = 5;
/// Integration sub-steps per 0.1 s step (for modes with acceleration).
const SUBSTEPS: usize = 10;

/// Wraps an angle to `(-pi, pi]`.
pub fn wrap_angle_rad(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut w = a.rem_euclid(two_pi);
    if w > std::f64::consts::PI {
        w -= two_pi;
    }
    w
}

/// The last valid state of a history and how many steps before t = 0 it is.
fn last_valid(history: &[AgentState]) -> Option<(usize, &AgentState)> {
    history.iter().rev().enumerate().find(|(_, s)| s.valid)
}

/// Estimates the yaw rate, rad/s, from the headings of the valid states among
/// the last [`YAW_RATE_WINDOW_STEPS`] steps of `history` (`[T_obs]`, oldest
/// first): the sum of the wrapped heading changes between consecutive valid
/// states divided by the time they span, so gaps (invalid steps) and the
/// +-pi wrap-around are handled. 0 with fewer than two valid states. Clamped to
/// [`MAX_YAW_RATE_RADPS`].
pub fn estimate_yaw_rate_radps(history: &[AgentState]) -> f64 {
    let start = history.len().saturating_sub(YAW_RATE_WINDOW_STEPS);
    let mut prev: Option<(usize, f64)> = None;
    let mut dheading_rad = 0.0;
    let mut dsteps = 0usize;
    for (t, s) in history.iter().enumerate().skip(start) {
        if !s.valid || !s.heading_rad.is_finite() {
            continue;
        }
        if let Some((tp, hp)) = prev {
            dheading_rad += wrap_angle_rad(s.heading_rad - hp);
            dsteps += t - tp;
        }
        prev = Some((t, s.heading_rad));
    }
    if dsteps == 0 {
        return 0.0;
    }
    let rate = dheading_rad / (dsteps as f64 * DT_S);
    rate.clamp(-MAX_YAW_RATE_RADPS, MAX_YAW_RATE_RADPS)
}

/// One motion hypothesis: constant acceleration and constant yaw rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionMode {
    pub accel_mps2: f64,
    pub yaw_rate_radps: f64,
}

/// Rolls a state forward under constant acceleration (speed floored at 0, no
/// reversing) and constant yaw rate. `delay_steps` steps pass before the first
/// output point (the age of `state`). Returns `[T_PRED, 2]` positions at
/// `(delay_steps + 1..=delay_steps + T_PRED) * 0.1 s` after `state`.
///
/// With zero acceleration each step is an exact circular arc (or a straight
/// line at zero yaw rate), so constant-turn-rate motion is reproduced exactly.
pub fn rollout(state: &AgentState, mode: MotionMode, delay_steps: usize) -> Vec<[f64; 2]> {
    let mut x_m = state.x_m;
    let mut y_m = state.y_m;
    let mut heading_rad = state.heading_rad;
    let mut speed_mps = state.speed_mps.max(0.0);
    let substeps = if mode.accel_mps2 == 0.0 { 1 } else { SUBSTEPS };
    let ds_s = DT_S / substeps as f64;
    let mut out = Vec::with_capacity(T_PRED);
    for step in 0..(delay_steps + T_PRED) {
        for _ in 0..substeps {
            let v0 = speed_mps;
            let v1 = (v0 + mode.accel_mps2 * ds_s).max(0.0);
            // Distance covered this sub-step; exact when the speed reaches 0
            // part-way (braking).
            let dist_m = if v1 == 0.0 && mode.accel_mps2 < 0.0 {
                v0 * v0 / (2.0 * -mode.accel_mps2)
            } else {
                0.5 * (v0 + v1) * ds_s
            };
            let dtheta_rad = mode.yaw_rate_radps * ds_s;
            // Chord of an arc of length dist_m turning by dtheta_rad.
            let half = 0.5 * dtheta_rad;
            let chord_m = if half.abs() < 1e-9 {
                dist_m
            } else {
                dist_m * half.sin() / half
            };
            x_m += chord_m * (heading_rad + half).cos();
            y_m += chord_m * (heading_rad + half).sin();
            heading_rad += dtheta_rad;
            speed_mps = v1;
        }
        if step >= delay_steps {
            out.push([x_m, y_m]);
        }
    }
    out
}

fn check_state(agent: &SceneAgent) -> Result<(usize, AgentState), PredictError> {
    let (age, s) = last_valid(&agent.history).ok_or_else(|| PredictError::BadAgent {
        agent: agent.id.clone(),
        reason: "no valid state in the history".to_owned(),
    })?;
    if !(s.x_m.is_finite()
        && s.y_m.is_finite()
        && s.heading_rad.is_finite()
        && s.speed_mps.is_finite())
    {
        return Err(PredictError::BadAgent {
            agent: agent.id.clone(),
            reason: format!(
                "non-finite state (x {}, y {}, heading {}, speed {})",
                s.x_m, s.y_m, s.heading_rad, s.speed_mps
            ),
        });
    }
    Ok((age, *s))
}

fn prediction_from_modes(
    id: &str,
    modes: Vec<Vec<[f64; 2]>>,
    probabilities: Vec<f64>,
) -> AgentPrediction {
    let goals = modes
        .iter()
        .map(|m| m.last().copied().unwrap_or([f64::NAN, f64::NAN]))
        .collect();
    AgentPrediction {
        id: id.to_owned(),
        modes,
        scales_m: Vec::new(),
        probabilities,
        goals,
        waypoints: Vec::new(),
    }
}

/// Predicts every agent of `scene` with `per_agent`.
fn predict_each(
    scene: &Scene,
    per_agent: impl Fn(&SceneAgent) -> Result<AgentPrediction, PredictError>,
) -> Result<Prediction, PredictError> {
    let agents = scene
        .agents
        .iter()
        .map(per_agent)
        .collect::<Result<_, _>>()?;
    Ok(Prediction { agents })
}

/// Constant velocity: one mode, straight along the heading at the current speed.
#[derive(Debug, Clone, Copy, Default)]
pub struct ConstantVelocity;

impl Predictor for ConstantVelocity {
    fn name(&self) -> &str {
        "cv"
    }

    fn uses_lanes(&self) -> bool {
        false
    }

    fn predict(&self, scene: &Scene) -> Result<Prediction, PredictError> {
        predict_each(scene, |agent| {
            let (age, s) = check_state(agent)?;
            let mode = MotionMode {
                accel_mps2: 0.0,
                yaw_rate_radps: 0.0,
            };
            Ok(prediction_from_modes(
                &agent.id,
                vec![rollout(&s, mode, age)],
                vec![1.0],
            ))
        })
    }
}

/// Constant turn rate and velocity: one mode, the current speed and the yaw
/// rate of [`estimate_yaw_rate_radps`].
#[derive(Debug, Clone, Copy, Default)]
pub struct ConstantTurnRate;

impl Predictor for ConstantTurnRate {
    fn name(&self) -> &str {
        "ctrv"
    }

    fn uses_lanes(&self) -> bool {
        false
    }

    fn predict(&self, scene: &Scene) -> Result<Prediction, PredictError> {
        predict_each(scene, |agent| {
            let (age, s) = check_state(agent)?;
            let mode = MotionMode {
                accel_mps2: 0.0,
                yaw_rate_radps: estimate_yaw_rate_radps(&agent.history),
            };
            Ok(prediction_from_modes(
                &agent.id,
                vec![rollout(&s, mode, age)],
                vec![1.0],
            ))
        })
    }
}

/// One mode of [`Physics6`]: an acceleration, a yaw rate added to the
/// estimated one (or replacing it), and a fixed probability.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsMode {
    pub accel_mps2: f64,
    /// Added to the estimated yaw rate, rad/s.
    pub yaw_rate_offset_radps: f64,
    /// Ignore the estimated yaw rate (drive straight, plus the offset).
    pub straight: bool,
    pub probability: f64,
}

/// The six hypotheses of [`Physics6`]; probabilities sum to 1.
pub const PHYSICS6_MODES: [PhysicsMode; 6] = [
    // Keep doing what it does (CTRV).
    PhysicsMode {
        accel_mps2: 0.0,
        yaw_rate_offset_radps: 0.0,
        straight: false,
        probability: 0.35,
    },
    // Straight on, easing off (distinct from CTRV even when the yaw rate is 0).
    PhysicsMode {
        accel_mps2: -0.5,
        yaw_rate_offset_radps: 0.0,
        straight: true,
        probability: 0.15,
    },
    // Speed up.
    PhysicsMode {
        accel_mps2: 1.0,
        yaw_rate_offset_radps: 0.0,
        straight: false,
        probability: 0.1,
    },
    // Brake.
    PhysicsMode {
        accel_mps2: -2.5,
        yaw_rate_offset_radps: 0.0,
        straight: false,
        probability: 0.15,
    },
    // Slow down and turn left.
    PhysicsMode {
        accel_mps2: -1.0,
        yaw_rate_offset_radps: 0.35,
        straight: false,
        probability: 0.125,
    },
    // Slow down and turn right.
    PhysicsMode {
        accel_mps2: -1.0,
        yaw_rate_offset_radps: -0.35,
        straight: false,
        probability: 0.125,
    },
];

/// The six hypotheses of [`Physics6`] for pedestrians: walking speeds change
/// little (at most 0.6 m/s^2, to a stop in about 2 s) while headings change
/// a lot (0.6 rad/s, a quarter turn in under 3 s); probabilities sum to 1.
pub const PEDESTRIAN_MODES: [PhysicsMode; 6] = [
    // Keep walking as now (CTRV).
    PhysicsMode {
        accel_mps2: 0.0,
        yaw_rate_offset_radps: 0.0,
        straight: false,
        probability: 0.35,
    },
    // Straight on.
    PhysicsMode {
        accel_mps2: 0.0,
        yaw_rate_offset_radps: 0.0,
        straight: true,
        probability: 0.15,
    },
    // Stop (at a kerb, a crossing).
    PhysicsMode {
        accel_mps2: -0.6,
        yaw_rate_offset_radps: 0.0,
        straight: false,
        probability: 0.15,
    },
    // Hurry.
    PhysicsMode {
        accel_mps2: 0.3,
        yaw_rate_offset_radps: 0.0,
        straight: false,
        probability: 0.1,
    },
    // Turn left.
    PhysicsMode {
        accel_mps2: 0.0,
        yaw_rate_offset_radps: 0.6,
        straight: false,
        probability: 0.125,
    },
    // Turn right.
    PhysicsMode {
        accel_mps2: 0.0,
        yaw_rate_offset_radps: -0.6,
        straight: false,
        probability: 0.125,
    },
];

/// The hypotheses of [`Physics6`] for an agent class: [`PEDESTRIAN_MODES`]
/// for pedestrians, [`PHYSICS6_MODES`] for everything on wheels.
pub fn physics6_modes(kind: AgentKind) -> &'static [PhysicsMode; 6] {
    match kind {
        AgentKind::Pedestrian => &PEDESTRIAN_MODES,
        _ => &PHYSICS6_MODES,
    }
}

/// Multimodal physics baseline, K = 6: [`physics6_modes`] of the agent's
/// class around the CTRV estimate, with fixed probabilities.
#[derive(Debug, Clone, Copy, Default)]
pub struct Physics6;

impl Predictor for Physics6 {
    fn name(&self) -> &str {
        "physics6"
    }

    fn uses_lanes(&self) -> bool {
        false
    }

    fn predict(&self, scene: &Scene) -> Result<Prediction, PredictError> {
        predict_each(scene, |agent| {
            let (age, s) = check_state(agent)?;
            let yaw_rate_radps = estimate_yaw_rate_radps(&agent.history);
            let hypotheses = physics6_modes(agent.kind);
            let modes = hypotheses
                .iter()
                .map(|m| {
                    let base = if m.straight { 0.0 } else { yaw_rate_radps };
                    let mode = MotionMode {
                        accel_mps2: m.accel_mps2,
                        yaw_rate_radps: base + m.yaw_rate_offset_radps,
                    };
                    rollout(&s, mode, age)
                })
                .collect();
            let probabilities = hypotheses.iter().map(|m| m.probability).collect();
            Ok(prediction_from_modes(&agent.id, modes, probabilities))
        })
    }
}

/// The baseline for a `--predictor` name (`cv`, `ctrv`, `physics6`), if any.
pub fn baseline_by_name(name: &str) -> Option<Box<dyn Predictor>> {
    match name {
        "cv" => Some(Box::new(ConstantVelocity)),
        "ctrv" => Some(Box::new(ConstantTurnRate)),
        "physics6" => Some(Box::new(Physics6)),
        _ => None,
    }
}

/// The names [`baseline_by_name`] knows.
pub const BASELINE_NAMES: [&str; 3] = ["cv", "ctrv", "physics6"];
