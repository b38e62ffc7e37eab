//! Observation: SUMO's raw vehicle samples turned into agent states in SI
//! units and the math convention, and per-agent histories.
//!
//! SUMO reports the front bumper and an angle in degrees clockwise from
//! north; an [`AgentState`] holds the footprint centre (half the length back
//! along the heading) and a heading in radians counter-clockwise from +x.

use std::collections::VecDeque;

use destine_predictor::{AgentKind, AgentState};

use crate::traci::subscription::INVALID_DOUBLE;
use crate::traci::VehicleSample;

/// Convert SUMO's angle (degrees clockwise from north) to a heading in
/// radians counter-clockwise from +x, in (-pi, pi].
pub fn heading_from_sumo_angle(angle_deg: f64) -> f64 {
    let h = (90.0 - angle_deg).to_radians();
    wrap_angle(h)
}

/// Wrap an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut w = a.rem_euclid(two_pi);
    if w > std::f64::consts::PI {
        w -= two_pi;
    }
    w
}

/// Why a sample could not become a state.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("vehicle '{vehicle}': {reason}")]
pub struct BadSample {
    pub vehicle: String,
    pub reason: String,
}

/// One observed vehicle in SI units and the math convention.
#[derive(Debug, Clone, PartialEq)]
pub struct Observed {
    pub id: String,
    pub kind: AgentKind,
    pub length_m: f64,
    pub width_m: f64,
    pub lane_id: String,
    pub state: AgentState,
}

/// What a person's agent id starts with: SUMO's persons and vehicles have
/// ids of their own (both may be `"0"`), agents one namespace.
pub const PERSON_ID_PREFIX: &str = "person:";

/// The agent id of SUMO person `person_id`.
pub fn person_agent_id(person_id: &str) -> String {
    format!("{PERSON_ID_PREFIX}{person_id}")
}

/// The SUMO person id of an agent, when the agent is a person.
pub fn person_of_agent(agent_id: &str) -> Option<&str> {
    agent_id.strip_prefix(PERSON_ID_PREFIX)
}

/// A walking person's sample as an agent: a pedestrian with a
/// [`person_agent_id`].
pub fn observe_person(sample: &VehicleSample) -> Result<Observed, BadSample> {
    let mut o = observe(sample)?;
    o.id = person_agent_id(&sample.id);
    o.kind = AgentKind::Pedestrian;
    Ok(o)
}

/// Whether `v` is SUMO's "no value" (`INVALID_DOUBLE_VALUE`, -2^30) or
/// beyond it: what SUMO reports as the position of a vehicle that is off
/// the road, e.g. for every step of a teleport.
fn is_sumo_invalid(v: f64) -> bool {
    v.abs() >= INVALID_DOUBLE.abs()
}

/// Turn a raw sample into an observed state. NaN or infinite values (a
/// corrupt answer) and SUMO's invalid value (a vehicle mid-teleport, whose
/// position SUMO gives as -2^30) are an error naming the vehicle, never a
/// silently wrong number.
pub fn observe(sample: &VehicleSample) -> Result<Observed, BadSample> {
    let fields = [
        ("x", sample.front_x_m),
        ("y", sample.front_y_m),
        ("angle", sample.angle_deg),
        ("speed", sample.speed_mps),
        ("length", sample.length_m),
        ("width", sample.width_m),
    ];
    if let Some((name, v)) = fields.iter().find(|(_, v)| !v.is_finite()) {
        return Err(BadSample {
            vehicle: sample.id.clone(),
            reason: format!("{name} is {v}"),
        });
    }
    if let Some((name, v)) = fields.iter().find(|(_, v)| is_sumo_invalid(*v)) {
        return Err(BadSample {
            vehicle: sample.id.clone(),
            reason: format!(
                "{name} is {v}, SUMO's invalid value (off the road, e.g. mid-teleport)"
            ),
        });
    }
    let heading_rad = heading_from_sumo_angle(sample.angle_deg);
    let half = sample.length_m / 2.0;
    Ok(Observed {
        id: sample.id.clone(),
        kind: AgentKind::from_sumo_class(&sample.vehicle_class),
        length_m: sample.length_m,
        width_m: sample.width_m,
        lane_id: sample.lane_id.clone(),
        state: AgentState {
            x_m: sample.front_x_m - half * heading_rad.cos(),
            y_m: sample.front_y_m - half * heading_rad.sin(),
            heading_rad,
            speed_mps: sample.speed_mps,
            valid: true,
        },
    })
}

/// One agent's recent states at 10 Hz, newest last, at most `capacity` long.
#[derive(Debug, Clone, PartialEq)]
pub struct AgentTrack {
    pub id: String,
    pub kind: AgentKind,
    pub length_m: f64,
    pub width_m: f64,
    /// The step index of the newest state.
    pub last_step: u64,
    states: VecDeque<AgentState>,
    capacity: usize,
}

impl AgentTrack {
    pub fn new(obs: &Observed, step: u64, capacity: usize) -> Self {
        let capacity = capacity.max(1);
        let mut states = VecDeque::with_capacity(capacity);
        states.push_back(obs.state);
        AgentTrack {
            id: obs.id.clone(),
            kind: obs.kind,
            length_m: obs.length_m,
            width_m: obs.width_m,
            last_step: step,
            states,
            capacity,
        }
    }

    /// Append the state of `step`; steps skipped since the last one (a
    /// teleport, an unreadable sample) are filled with invalid states.
    pub fn push(&mut self, step: u64, state: AgentState) {
        let gap = step.saturating_sub(self.last_step).saturating_sub(1);
        let gap = usize::try_from(gap)
            .unwrap_or(usize::MAX)
            .min(self.capacity);
        for _ in 0..gap {
            self.push_raw(AgentState::INVALID);
        }
        self.push_raw(state);
        self.last_step = step;
    }

    fn push_raw(&mut self, state: AgentState) {
        if self.states.len() == self.capacity {
            self.states.pop_front();
        }
        self.states.push_back(state);
    }

    /// Number of states held.
    pub fn len(&self) -> usize {
        self.states.len()
    }

    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// The newest state.
    pub fn current(&self) -> Option<&AgentState> {
        self.states.back()
    }

    /// The state at `step`, if the track still holds it (invalid states
    /// included); `None` for steps after the newest or before the oldest.
    pub fn state_at(&self, step: u64) -> Option<AgentState> {
        if step > self.last_step {
            return None;
        }
        let back = usize::try_from(self.last_step - step).ok()?;
        let idx = self.states.len().checked_sub(1)?.checked_sub(back)?;
        self.states.get(idx).copied()
    }

    /// The last `n` states, oldest first, padded at the front with invalid
    /// states when the track is shorter.
    pub fn history(&self, n: usize) -> Vec<AgentState> {
        let have = self.states.len().min(n);
        let mut out = vec![AgentState::INVALID; n - have];
        out.extend(self.states.iter().skip(self.states.len() - have).copied());
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(angle_deg: f64) -> VehicleSample {
        VehicleSample {
            id: "v".into(),
            front_x_m: 10.0,
            front_y_m: 20.0,
            angle_deg,
            speed_mps: 5.0,
            length_m: 4.0,
            width_m: 1.8,
            lane_id: "e_0".into(),
            road_id: "e".into(),
            vehicle_class: "passenger".into(),
            type_id: "DEFAULT_VEHTYPE".into(),
        }
    }

    #[test]
    fn sumo_angle_conversion() {
        use std::f64::consts::{FRAC_PI_2, PI};
        assert!((heading_from_sumo_angle(0.0) - FRAC_PI_2).abs() < 1e-12); // north
        assert!(heading_from_sumo_angle(90.0).abs() < 1e-12); // east
        assert!((heading_from_sumo_angle(180.0) + FRAC_PI_2).abs() < 1e-12); // south
        assert!((heading_from_sumo_angle(270.0).abs() - PI).abs() < 1e-12); // west
    }

    #[test]
    fn centre_is_half_a_length_behind_the_front() {
        let o = observe(&sample(90.0)).unwrap(); // heading east
        assert!((o.state.x_m - 8.0).abs() < 1e-12);
        assert!((o.state.y_m - 20.0).abs() < 1e-12);
        let o = observe(&sample(0.0)).unwrap(); // heading north
        assert!((o.state.x_m - 10.0).abs() < 1e-12);
        assert!((o.state.y_m - 18.0).abs() < 1e-12);
    }

    #[test]
    fn nan_sample_is_an_error_naming_the_vehicle() {
        let mut s = sample(0.0);
        s.speed_mps = f64::NAN;
        let e = observe(&s).unwrap_err();
        assert_eq!(e.vehicle, "v");
        assert!(e.reason.contains("speed"));
    }

    #[test]
    fn a_vehicle_mid_teleport_is_an_error_naming_the_vehicle() {
        // What libsumo gave for a vehicle mid-teleport on p57_rbt_5arm
        // (seed 1): the front at SUMO's invalid value, a valid angle.
        let mut s = sample(205.0);
        s.front_x_m = INVALID_DOUBLE;
        s.front_y_m = INVALID_DOUBLE;
        let e = observe(&s).unwrap_err();
        assert_eq!(e.vehicle, "v");
        assert!(e.reason.contains("x is -1073741824"), "{}", e.reason);
        assert!(e.reason.contains("teleport"), "{}", e.reason);
        // Far, but a real coordinate, stays.
        s.front_x_m = 1.0e8;
        s.front_y_m = -1.0e8;
        assert!(observe(&s).is_ok());
    }

    #[test]
    fn persons_are_pedestrians_with_ids_of_their_own() {
        let mut s = sample(90.0);
        s.id = "0".into();
        s.vehicle_class = "pedestrian".into();
        s.length_m = 0.215;
        let o = observe_person(&s).unwrap();
        assert_eq!(o.id, "person:0");
        assert_eq!(person_of_agent(&o.id), Some("0"));
        assert_eq!(person_of_agent("0"), None);
        assert_eq!(o.kind, AgentKind::Pedestrian);
        assert!((o.state.x_m - (10.0 - 0.1075)).abs() < 1e-12);
    }

    #[test]
    fn track_pads_gaps_and_history() {
        let o = observe(&sample(90.0)).unwrap();
        let mut t = AgentTrack::new(&o, 5, 4);
        t.push(6, o.state);
        t.push(8, o.state); // step 7 missing
        let h = t.history(6);
        assert_eq!(h.len(), 6);
        let valid: Vec<bool> = h.iter().map(|s| s.valid).collect();
        assert_eq!(valid, vec![false, false, true, true, false, true]);
        t.push(9, o.state);
        assert_eq!(t.len(), 4);
    }
}
