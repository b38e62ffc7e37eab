//! Safety and progress metrics of the ego (issue #15), in the style of
//! nuPlan and Waymax: collisions, time to collision, hard brakes, jerk,
//! progress, completed routes and red-light violations, accumulated step by
//! step from observed states.

use serde::{Deserialize, Serialize};

/// Decelerations below this count as hard brakes, m/s².
pub const HARD_BRAKE_MPS2: f64 = -4.0;
/// Time to collision below this counts as a close call, seconds.
pub const TTC_CLOSE_S: f64 = 1.5;

/// A vehicle's footprint and motion at one step (centre, metres; heading,
/// radians counter-clockwise from +x).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
    pub speed_mps: f64,
    pub length_m: f64,
    pub width_m: f64,
}

/// Constant-velocity time to collision of `ego` with `other`, seconds, when
/// `other` is ahead of the ego inside its corridor (lateral offset under the
/// two half widths) and the ego closes in on it; 0 when the footprints
/// already overlap along the corridor; `None` otherwise.
pub fn time_to_collision_s(ego: &Footprint, other: &Footprint) -> Option<f64> {
    let (s, c) = ego.heading_rad.sin_cos();
    let (dx, dy) = (other.x_m - ego.x_m, other.y_m - ego.y_m);
    let ahead_m = dx * c + dy * s;
    let lateral_m = -dx * s + dy * c;
    if ahead_m <= 0.0 || lateral_m.abs() >= 0.5 * (ego.width_m + other.width_m) {
        return None;
    }
    let gap_m = ahead_m - 0.5 * (ego.length_m + other.length_m);
    if gap_m <= 0.0 {
        return Some(0.0);
    }
    let other_along_mps = other.speed_mps * (other.heading_rad - ego.heading_rad).cos();
    let closing_mps = ego.speed_mps - other_along_mps;
    (closing_mps > 1e-6).then(|| gap_m / closing_mps)
}

/// One collision of the ego.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EgoCollision {
    /// Simulation time, seconds.
    pub time_s: f64,
    pub other: String,
    /// A guess at who is at fault: `ego` when the other vehicle was ahead
    /// of the ego in its corridor (the ego ran into it), `other` otherwise.
    pub at_fault: String,
}

/// The ego summary of a run (`ego` in the summary JSON).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct EgoSummary {
    pub episodes: usize,
    pub collisions: Vec<EgoCollision>,
    pub collisions_per_km: f64,
    /// Smallest time to collision seen, seconds (`None`: never closing in).
    pub min_ttc_s: Option<f64>,
    /// Seconds spent with a time to collision under 1.5 s.
    pub ttc_below_1_5s_s: f64,
    /// Times the deceleration went below -4 m/s².
    pub hard_brakes: usize,
    pub max_jerk_mps3: f64,
    pub progress_m: f64,
    pub routes_completed: usize,
    pub red_light_violations: usize,
}

/// Accumulates [`EgoSummary`] over the steps of one or more ego episodes.
#[derive(Debug, Clone, Default)]
pub struct EgoMetrics {
    summary: EgoSummary,
    /// The ego's previous speed and acceleration in this episode.
    last_speed_mps: Option<f64>,
    last_accel_mps2: Option<f64>,
    braking_hard: bool,
}

impl EgoMetrics {
    pub fn new() -> Self {
        Self::default()
    }

    /// A new ego episode starts (its first step follows).
    pub fn start_episode(&mut self) {
        self.summary.episodes += 1;
        self.last_speed_mps = None;
        self.last_accel_mps2 = None;
        self.braking_hard = false;
    }

    /// The episode's ego reached the end of its route.
    pub fn route_completed(&mut self) {
        self.summary.routes_completed += 1;
    }

    /// The ego drove over a red stop line.
    pub fn red_light_violation(&mut self) {
        self.summary.red_light_violations += 1;
    }

    /// One step of `dt_s`: the ego moved `moved_m`, and `others` are the
    /// vehicles around it.
    pub fn step(&mut self, dt_s: f64, ego: &Footprint, moved_m: f64, others: &[Footprint]) {
        if moved_m.is_finite() && moved_m > 0.0 {
            self.summary.progress_m += moved_m;
        }
        if let Some(v0) = self.last_speed_mps {
            let accel = (ego.speed_mps - v0) / dt_s;
            if let Some(a0) = self.last_accel_mps2 {
                let jerk = ((accel - a0) / dt_s).abs();
                if jerk.is_finite() {
                    self.summary.max_jerk_mps3 = self.summary.max_jerk_mps3.max(jerk);
                }
            }
            let hard = accel < HARD_BRAKE_MPS2;
            if hard && !self.braking_hard {
                self.summary.hard_brakes += 1;
            }
            self.braking_hard = hard;
            self.last_accel_mps2 = Some(accel);
        }
        self.last_speed_mps = Some(ego.speed_mps);
        let ttc = others
            .iter()
            .filter_map(|o| time_to_collision_s(ego, o))
            .fold(None, |m: Option<f64>, t| Some(m.map_or(t, |m| m.min(t))));
        if let Some(t) = ttc {
            self.summary.min_ttc_s = Some(self.summary.min_ttc_s.map_or(t, |m| m.min(t)));
            if t < TTC_CLOSE_S {
                self.summary.ttc_below_1_5s_s += dt_s;
            }
        }
    }

    /// The ego collided with `other` at `time_s`; `other_state` is where
    /// `other` was then (for the fault guess), when known.
    pub fn collision(
        &mut self,
        time_s: f64,
        other: &str,
        ego: &Footprint,
        other_state: Option<&Footprint>,
    ) {
        let ego_ran_into_it = other_state.is_some_and(|o| {
            let (s, c) = ego.heading_rad.sin_cos();
            let (dx, dy) = (o.x_m - ego.x_m, o.y_m - ego.y_m);
            let ahead_m = dx * c + dy * s;
            let lateral_m = -dx * s + dy * c;
            ahead_m > 0.0 && lateral_m.abs() < 0.5 * (ego.width_m + o.width_m)
        });
        self.summary.collisions.push(EgoCollision {
            time_s,
            other: other.to_owned(),
            at_fault: if ego_ran_into_it { "ego" } else { "other" }.to_owned(),
        });
    }

    /// The summary so far.
    pub fn summary(&self) -> EgoSummary {
        let mut s = self.summary.clone();
        s.collisions_per_km = if s.progress_m > 0.0 {
            s.collisions.len() as f64 / (s.progress_m / 1000.0)
        } else {
            0.0
        };
        s
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn car(x_m: f64, y_m: f64, heading_rad: f64, speed_mps: f64) -> Footprint {
        Footprint {
            x_m,
            y_m,
            heading_rad,
            speed_mps,
            length_m: 4.0,
            width_m: 2.0,
        }
    }

    #[test]
    fn ttc_is_the_gap_over_the_closing_speed_for_a_car_ahead_only() {
        let ego = car(0.0, 0.0, 0.0, 10.0);
        // 24 m centre to centre, 20 m bumper to bumper, closing at 5 m/s.
        assert!((time_to_collision_s(&ego, &car(24.0, 0.5, 0.0, 5.0)).unwrap() - 4.0).abs() < 1e-9);
        // Behind, beside, or faster than the ego: no time to collision.
        assert!(time_to_collision_s(&ego, &car(-24.0, 0.0, 0.0, 0.0)).is_none());
        assert!(time_to_collision_s(&ego, &car(24.0, 3.5, 0.0, 0.0)).is_none());
        assert!(time_to_collision_s(&ego, &car(24.0, 0.0, 0.0, 12.0)).is_none());
        // Oncoming: the speeds add up.
        let t = time_to_collision_s(&ego, &car(24.0, 0.0, std::f64::consts::PI, 10.0)).unwrap();
        assert!((t - 1.0).abs() < 1e-9);
        // Overlapping: 0.
        assert_eq!(
            time_to_collision_s(&ego, &car(3.0, 0.0, 0.0, 10.0)),
            Some(0.0)
        );
        // The same geometry seen with the ego heading north.
        let north = car(0.0, 0.0, std::f64::consts::FRAC_PI_2, 10.0);
        let ahead = car(0.0, 24.0, std::f64::consts::FRAC_PI_2, 5.0);
        assert!((time_to_collision_s(&north, &ahead).unwrap() - 4.0).abs() < 1e-9);
    }

    #[test]
    fn hard_brakes_jerk_close_calls_and_progress_accumulate() {
        let mut m = EgoMetrics::new();
        m.start_episode();
        let leader = car(30.0, 0.0, 0.0, 0.0);
        // 10 m/s, then braking at 5 m/s² for 3 steps, then coasting.
        let speeds = [10.0, 10.0, 9.5, 9.0, 8.5, 8.5, 8.5];
        let mut x = 0.0;
        for v in speeds {
            x += v * 0.1;
            m.step(0.1, &car(x, 0.0, 0.0, v), v * 0.1, &[leader]);
        }
        let s = m.summary();
        assert_eq!(s.episodes, 1);
        assert_eq!(s.hard_brakes, 1, "one braking event, not three");
        // Acceleration 0 -> -5 -> ... -> 0: jerk 50 m/s³.
        assert!((s.max_jerk_mps3 - 50.0).abs() < 1e-6, "{}", s.max_jerk_mps3);
        assert!((s.progress_m - 6.4).abs() < 1e-9);
        assert!(s.min_ttc_s.unwrap() < 3.0);
        assert_eq!(s.ttc_below_1_5s_s, 0.0);
        m.collision(
            12.0,
            "v1",
            &car(x, 0.0, 0.0, 8.5),
            Some(&car(x + 3.0, 0.0, 0.0, 0.0)),
        );
        m.collision(
            13.0,
            "v2",
            &car(x, 0.0, 0.0, 8.5),
            Some(&car(x - 3.0, 0.0, 0.0, 12.0)),
        );
        let s = m.summary();
        assert_eq!(s.collisions[0].at_fault, "ego");
        assert_eq!(s.collisions[1].at_fault, "other");
        assert!((s.collisions_per_km - 2.0 / 0.0064).abs() < 1e-6);
        // A new episode does not carry the last speed over (no fake jerk).
        m.start_episode();
        m.step(0.1, &car(0.0, 50.0, 0.0, 0.0), 0.0, &[]);
        assert_eq!(m.summary().episodes, 2);
        assert_eq!(m.summary().hard_brakes, 1);
    }

    #[test]
    fn time_under_the_close_call_threshold_is_counted() {
        let mut m = EgoMetrics::new();
        m.start_episode();
        for k in 0..5 {
            // 6 m bumper gap closing at 10 m/s: TTC 0.6 s.
            let ego = car(k as f64, 0.0, 0.0, 10.0);
            m.step(0.1, &ego, 1.0, &[car(k as f64 + 10.0, 0.0, 0.0, 0.0)]);
        }
        let s = m.summary();
        assert!((s.ttc_below_1_5s_s - 0.5).abs() < 1e-9);
        assert!((s.min_ttc_s.unwrap() - 0.6).abs() < 1e-9);
    }
}
