//! [`TrainSample`]: one scene with the motion that followed it, the unit the
//! training loop consumes. Data loaders (AV2 files, SUMO harvests) fill it.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::{AgentState, Scene, T_PRED};

/// A scene, what its agents then did, and which agents are scored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSample {
    /// What the predictor sees.
    pub scene: Scene,
    /// `[N][T_PRED]` realized states at 10 Hz starting 0.1 s after t = 0, one
    /// row per scene agent in scene order; `valid = false` where the agent was
    /// not observed (masked out of every loss and metric).
    pub future: Vec<Vec<AgentState>>,
    /// `[N]` whether the agent contributes to the loss and the metrics.
    pub scored: Vec<bool>,
}

/// A sample whose parts disagree in size.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SampleError {
    #[error("sample has {agents} agents but {rows} future rows")]
    FutureRows { agents: usize, rows: usize },
    #[error("sample has {agents} agents but {flags} scored flags")]
    ScoredFlags { agents: usize, flags: usize },
    #[error("agent {agent}: future has {steps} steps, expected {T_PRED}")]
    FutureSteps { agent: usize, steps: usize },
}

impl TrainSample {
    /// Checks that `future` and `scored` match the scene's agents.
    pub fn validate(&self) -> Result<(), SampleError> {
        let agents = self.scene.agents.len();
        if self.future.len() != agents {
            return Err(SampleError::FutureRows {
                agents,
                rows: self.future.len(),
            });
        }
        if self.scored.len() != agents {
            return Err(SampleError::ScoredFlags {
                agents,
                flags: self.scored.len(),
            });
        }
        for (agent, row) in self.future.iter().enumerate() {
            if row.len() != T_PRED {
                return Err(SampleError::FutureSteps {
                    agent,
                    steps: row.len(),
                });
            }
        }
        Ok(())
    }
}

/// A state reflected about the world x axis: `y -> -y`, heading `-> -heading`.
fn mirror_state(s: &AgentState) -> AgentState {
    if !s.valid {
        return *s;
    }
    AgentState {
        y_m: -s.y_m,
        heading_rad: -s.heading_rad,
        ..*s
    }
}

/// The scene reflected about the world x axis (`y -> -y`, headings negated,
/// lanes keep their driving direction and swap left and right neighbours).
/// Every feature is computed in the agents' own frames, invariant to
/// rigid motions, so this is the reflection of every agent's view about its
/// own heading axis: left turns become right turns, right-hand traffic
/// left-hand traffic.
pub fn mirror_scene(scene: &Scene) -> Scene {
    let mut out = scene.clone();
    for a in &mut out.agents {
        for s in &mut a.history {
            *s = mirror_state(s);
        }
    }
    for l in &mut out.lanes {
        let l = Arc::make_mut(l);
        for p in &mut l.centerline {
            p[1] = -p[1];
        }
        std::mem::swap(&mut l.left_neighbor, &mut l.right_neighbor);
    }
    out
}

impl TrainSample {
    /// The sample reflected about the world x axis: [`mirror_scene`] and
    /// the futures reflected alike (the augmentation of
    /// [`crate::train::TrainConfig::mirror_prob`]).
    pub fn mirrored(&self) -> TrainSample {
        TrainSample {
            scene: mirror_scene(&self.scene),
            future: self
                .future
                .iter()
                .map(|row| row.iter().map(mirror_state).collect())
                .collect(),
            scored: self.scored.clone(),
        }
    }
}

/// How a synthetic agent moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SyntheticMotion {
    /// Constant speed along its heading.
    Straight,
    /// Constant speed and yaw rate (a left or right turn).
    Turning,
    /// Constant deceleration to a stop.
    Braking,
}

/// Simulates `T_OBS + T_PRED` states of a kinematic agent whose state at
/// t = 0 is `(x, y, heading, speed)`. Returns (history, future).
pub fn synthetic_track(
    start: [f64; 3],
    speed_mps: f64,
    motion: SyntheticMotion,
    turn_sign: f64,
) -> (Vec<AgentState>, Vec<AgentState>) {
    use crate::{DT_S, T_OBS};
    let yaw_rate = match motion {
        SyntheticMotion::Turning => turn_sign * 0.25,
        _ => 0.0,
    };
    let decel = match motion {
        SyntheticMotion::Braking => speed_mps / 2.5,
        _ => 0.0,
    };
    // Rolled out from t = 0 both ways; braking starts at t = 0.
    let state_at = |step: i64| -> AgentState {
        let t = step as f64 * DT_S;
        let (x0, y0, h0) = (start[0], start[1], start[2]);
        if t <= 0.0 || motion == SyntheticMotion::Straight {
            // Constant speed (turning agents turn before t = 0 too).
            let h = h0 + yaw_rate * t;
            let (x, y) = if yaw_rate.abs() > 1e-9 {
                let r = speed_mps / yaw_rate;
                (x0 + r * (h.sin() - h0.sin()), y0 - r * (h.cos() - h0.cos()))
            } else {
                (x0 + speed_mps * t * h0.cos(), y0 + speed_mps * t * h0.sin())
            };
            return AgentState {
                x_m: x,
                y_m: y,
                heading_rad: h,
                speed_mps,
                valid: true,
            };
        }
        match motion {
            SyntheticMotion::Turning => {
                let h = h0 + yaw_rate * t;
                let r = speed_mps / yaw_rate;
                AgentState {
                    x_m: x0 + r * (h.sin() - h0.sin()),
                    y_m: y0 - r * (h.cos() - h0.cos()),
                    heading_rad: h,
                    speed_mps,
                    valid: true,
                }
            }
            _ => {
                let t_stop = if decel > 0.0 { speed_mps / decel } else { t };
                let te = t.min(t_stop);
                let d = speed_mps * te - 0.5 * decel * te * te;
                AgentState {
                    x_m: x0 + d * h0.cos(),
                    y_m: y0 + d * h0.sin(),
                    heading_rad: h0,
                    speed_mps: (speed_mps - decel * te).max(0.0),
                    valid: true,
                }
            }
        }
    };
    let history = (0..T_OBS)
        .map(|i| state_at(i as i64 - (T_OBS as i64 - 1)))
        .collect();
    let future = (1..=T_PRED).map(|i| state_at(i as i64)).collect();
    (history, future)
}

/// A synthetic scene of `n_agents` vehicles at urban density: parallel
/// four-lane roads 300 m long, 120 m apart, vehicles every 20 m per lane,
/// moving straight, turning or braking. The same `seed` gives the same scene.
pub fn synthetic_sample(seed: u64, n_agents: usize) -> TrainSample {
    use crate::{AgentKind, SceneAgent, SceneLane};
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let per_lane = 15usize;
    let lanes_per_road = 4usize;
    let per_road = per_lane * lanes_per_road;
    let roads = n_agents.div_ceil(per_road).max(1);
    let mut agents = Vec::with_capacity(n_agents);
    let mut future = Vec::with_capacity(n_agents);
    let mut lanes = Vec::new();
    for road in 0..roads {
        let y_road = road as f64 * 120.0;
        for lane in 0..lanes_per_road {
            let dir = if lane < 2 { 1.0 } else { -1.0 };
            let y = y_road + lane as f64 * 3.5;
            let (x0, x1) = if dir > 0.0 {
                (-50.0, 350.0)
            } else {
                (350.0, -50.0)
            };
            // Left is +y for the lanes towards +x (0, 1) and -y for the
            // others (2, 3): 1 is left of 0, 2 is left of 3.
            let id = |l: usize| format!("r{road}_l{l}");
            let (left, right) = match lane {
                0 => (Some(id(1)), None),
                1 => (None, Some(id(0))),
                2 => (None, Some(id(3))),
                _ => (Some(id(2)), None),
            };
            lanes.push(SceneLane {
                id: id(lane),
                centerline: vec![[x0, y], [x1, y]],
                width_m: 3.5,
                is_intersection: false,
                lane_type: Some(crate::LaneType::Vehicle),
                left_neighbor: left,
                right_neighbor: right,
                ..SceneLane::default()
            });
        }
    }
    for i in 0..n_agents {
        let road = i / per_road;
        let lane = (i % per_road) / per_lane;
        let slot = i % per_lane;
        let dir = if lane < 2 { 1.0 } else { -1.0 };
        let x = slot as f64 * 20.0 + rng.random::<f64>() * 4.0;
        let y = road as f64 * 120.0 + lane as f64 * 3.5 + (rng.random::<f64>() - 0.5) * 0.4;
        let heading = if dir > 0.0 { 0.0 } else { std::f64::consts::PI };
        let speed = 5.0 + rng.random::<f64>() * 10.0;
        let motion = match rng.random_range(0..3) {
            0 => SyntheticMotion::Straight,
            1 => SyntheticMotion::Turning,
            _ => SyntheticMotion::Braking,
        };
        let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
        let (history, fut) = synthetic_track([x, y, heading], speed, motion, sign);
        agents.push(SceneAgent {
            id: format!("veh{i}"),
            kind: AgentKind::Passenger,
            length_m: 4.5,
            width_m: 1.8,
            history,
        });
        future.push(fut);
    }
    TrainSample {
        scene: Scene {
            time_s: 0.0,
            agents,
            lanes: lanes.into_iter().map(Arc::new).collect(),
        },
        future,
        scored: vec![true; n_agents],
    }
}

/// A handful of small scenes (straight, turning, braking and mixed agents on
/// a straight four-lane road) for overfitting checks and examples.
pub fn motion_zoo() -> Vec<TrainSample> {
    use crate::{AgentKind, SceneAgent, SceneLane};
    let lanes: Vec<Arc<SceneLane>> = (0..4usize)
        .map(|l| SceneLane {
            id: format!("lane{l}"),
            centerline: vec![[-60.0, 3.5 * l as f64], [120.0, 3.5 * l as f64]],
            width_m: 3.5,
            is_intersection: false,
            lane_type: Some(crate::LaneType::Vehicle),
            // Towards +x, lane l + 1 (further +y) is to the left.
            left_neighbor: (l < 3).then(|| format!("lane{}", l + 1)),
            right_neighbor: l.checked_sub(1).map(|r| format!("lane{r}")),
            ..SceneLane::default()
        })
        .map(Arc::new)
        .collect();
    type Spec = (f64, f64, f64, SyntheticMotion, f64);
    let specs: [&[Spec]; 4] = [
        &[
            (0.0, 0.0, 0.0, SyntheticMotion::Straight, 10.0),
            (-20.0, 3.5, 0.0, SyntheticMotion::Straight, 14.0),
            (25.0, 7.0, 0.0, SyntheticMotion::Straight, 6.0),
        ],
        &[
            (0.0, 0.0, 0.0, SyntheticMotion::Turning, 8.0),
            (10.0, 10.5, 0.0, SyntheticMotion::Turning, -7.0),
            (-15.0, 3.5, 0.0, SyntheticMotion::Straight, 9.0),
        ],
        &[
            (0.0, 3.5, 0.0, SyntheticMotion::Braking, 12.0),
            (-18.0, 3.5, 0.0, SyntheticMotion::Braking, 9.0),
            (5.0, 7.0, 0.0, SyntheticMotion::Straight, 11.0),
        ],
        &[
            (0.0, 0.0, 0.0, SyntheticMotion::Turning, 6.0),
            (20.0, 7.0, 0.0, SyntheticMotion::Braking, 10.0),
            (-10.0, 10.5, 0.0, SyntheticMotion::Straight, 13.0),
            (40.0, 3.5, 0.0, SyntheticMotion::Straight, 4.0),
        ],
    ];
    specs
        .iter()
        .enumerate()
        .map(|(si, spec)| {
            let mut agents = Vec::new();
            let mut future = Vec::new();
            for (i, &(x, y, h, motion, v)) in spec.iter().enumerate() {
                // Negative speed in the table means a right turn.
                let sign = if v < 0.0 { -1.0 } else { 1.0 };
                let (history, fut) = synthetic_track([x, y, h], v.abs(), motion, sign);
                agents.push(SceneAgent {
                    id: format!("s{si}a{i}"),
                    kind: AgentKind::Passenger,
                    length_m: 4.5,
                    width_m: 1.8,
                    history,
                });
                future.push(fut);
            }
            let n = agents.len();
            TrainSample {
                scene: Scene {
                    time_s: si as f64,
                    agents,
                    lanes: lanes.clone(),
                },
                future,
                scored: vec![true; n],
            }
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn mirroring_twice_is_the_identity() {
        let s = synthetic_sample(4, 10);
        let m = s.mirrored();
        assert_ne!(m, s);
        assert_eq!(m.mirrored(), s);
        // y and heading flip, x and speed stay; neighbours swap sides.
        let (a, b) = (&s.scene.agents[3].history[7], &m.scene.agents[3].history[7]);
        assert_eq!(
            (b.x_m, b.y_m, b.heading_rad, b.speed_mps),
            (a.x_m, -a.y_m, -a.heading_rad, a.speed_mps)
        );
        let (fa, fb) = (&s.future[3][29], &m.future[3][29]);
        assert_eq!((fb.x_m, fb.y_m), (fa.x_m, -fa.y_m));
        assert_eq!(
            m.scene.lanes[0].right_neighbor,
            s.scene.lanes[0].left_neighbor
        );
        assert_eq!(
            m.scene.lanes[0].centerline[1][1],
            -s.scene.lanes[0].centerline[1][1]
        );
        assert_eq!(m.scored, s.scored);
    }
}
