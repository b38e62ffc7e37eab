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

/// Whether two footprints (oriented boxes) overlap.
pub fn footprints_overlap(a: &Footprint, b: &Footprint) -> bool {
    use parry2d_f64::math::{Isometry, Vector};
    use parry2d_f64::shape::Cuboid;
    let reach = 0.5 * (a.length_m.hypot(a.width_m) + b.length_m.hypot(b.width_m));
    if (a.x_m - b.x_m).hypot(a.y_m - b.y_m) > reach {
        return false;
    }
    let shape = |f: &Footprint| Cuboid::new(Vector::new(0.5 * f.length_m, 0.5 * f.width_m));
    let pose = |f: &Footprint| Isometry::new(Vector::new(f.x_m, f.y_m), f.heading_rad);
    parry2d_f64::query::intersection_test(&pose(a), &shape(a), &pose(b), &shape(b)).unwrap_or(false)
}

/// One collision of the ego.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EgoCollision {
    /// Simulation time, seconds.
    pub time_s: f64,
    /// The simulation step (the driver counts from 1).
    pub step: u64,
    pub ego: String,
    pub other: String,
    /// A guess at who is at fault: `ego` when the other vehicle was ahead
    /// of the ego in its corridor (the ego ran into it), `other` otherwise.
    pub at_fault: String,
    /// Whether our own footprint test (oriented boxes) saw the two overlap
    /// at that step: the cross-check of SUMO's collision report.
    pub footprints_overlap: bool,
}

/// One of the closest calls: the smallest time to collision with one other
/// vehicle during one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CloseCall {
    pub time_s: f64,
    pub step: u64,
    pub ego: String,
    pub other: String,
    pub ttc_s: f64,
}

/// Closest calls kept in a summary.
pub const CLOSE_CALLS_KEPT: usize = 5;

/// The ego summary of a run (`ego` in the summary JSON), overall or for one
/// behaviour.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct EgoSummary {
    pub episodes: usize,
    pub collisions: Vec<EgoCollision>,
    pub collisions_per_km: f64,
    /// Steps at which the ego's footprint overlapped another's without SUMO
    /// reporting a collision (the other side of the cross-check).
    pub unreported_overlaps: usize,
    /// Smallest time to collision seen, seconds (`None`: never closing in).
    pub min_ttc_s: Option<f64>,
    /// Seconds spent with a time to collision under 1.5 s.
    pub ttc_below_1_5s_s: f64,
    /// Times the deceleration went below -4 m/s².
    pub hard_brakes: usize,
    pub max_jerk_mps3: f64,
    pub progress_m: f64,
    /// Seconds the ego was driven (summed over episodes).
    pub driven_s: f64,
    pub routes_completed: usize,
    pub red_light_violations: usize,
    /// The smallest times to collision, smallest first (at most
    /// [`CLOSE_CALLS_KEPT`], one per other vehicle and episode).
    pub closest_calls: Vec<CloseCall>,
}

impl EgoSummary {
    /// Adds `other` (another run, seed or shard) to this one.
    pub fn merge(&mut self, other: &EgoSummary) {
        self.episodes += other.episodes;
        self.collisions.extend(other.collisions.iter().cloned());
        self.unreported_overlaps += other.unreported_overlaps;
        self.min_ttc_s = match (self.min_ttc_s, other.min_ttc_s) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        self.ttc_below_1_5s_s += other.ttc_below_1_5s_s;
        self.hard_brakes += other.hard_brakes;
        self.max_jerk_mps3 = self.max_jerk_mps3.max(other.max_jerk_mps3);
        self.progress_m += other.progress_m;
        self.driven_s += other.driven_s;
        self.routes_completed += other.routes_completed;
        self.red_light_violations += other.red_light_violations;
        self.closest_calls
            .extend(other.closest_calls.iter().cloned());
        self.finish();
    }

    /// Recomputes the derived fields: collisions per km, the closest calls
    /// kept.
    fn finish(&mut self) {
        self.collisions_per_km = if self.progress_m > 0.0 {
            self.collisions.len() as f64 / (self.progress_m / 1000.0)
        } else {
            0.0
        };
        self.closest_calls
            .sort_by(|a, b| a.ttc_s.total_cmp(&b.ttc_s).then(a.step.cmp(&b.step)));
        self.closest_calls.truncate(CLOSE_CALLS_KEPT);
    }
}

/// What one step of the ego observed, for [`EgoMetrics::step`].
#[derive(Debug, Clone, Copy)]
pub struct EgoStep<'a> {
    pub time_s: f64,
    pub step: u64,
    pub dt_s: f64,
    pub ego_id: &'a str,
    pub ego: &'a Footprint,
    /// Distance the ego moved since the last step, metres.
    pub moved_m: f64,
    /// The vehicles around the ego, with their ids.
    pub others: &'a [(&'a str, Footprint)],
    /// The behaviour this step counts for (`none` when none acts near the
    /// ego).
    pub behaviour: &'a str,
}

/// Accumulates [`EgoSummary`] over the steps of one or more ego episodes,
/// overall and per behaviour.
#[derive(Debug, Clone, Default)]
pub struct EgoMetrics {
    overall: EgoSummary,
    by_behaviour: std::collections::BTreeMap<String, EgoSummary>,
    /// The behaviours that counted this episode already.
    episode_behaviours: std::collections::BTreeSet<String>,
    /// Per other vehicle, the closest call of this episode so far.
    episode_calls: std::collections::BTreeMap<String, (CloseCall, String)>,
    /// The ego's previous speed and acceleration in this episode.
    last_speed_mps: Option<f64>,
    last_accel_mps2: Option<f64>,
    braking_hard: bool,
}

impl EgoMetrics {
    pub fn new() -> Self {
        Self::default()
    }

    /// Both summaries `behaviour` counts into.
    fn both(&mut self, behaviour: &str) -> [&mut EgoSummary; 2] {
        let tagged = self.by_behaviour.entry(behaviour.to_owned()).or_default();
        [&mut self.overall, tagged]
    }

    /// A new ego episode starts (its first step follows).
    pub fn start_episode(&mut self) {
        self.end_episode();
        self.overall.episodes += 1;
        self.last_speed_mps = None;
        self.last_accel_mps2 = None;
        self.braking_hard = false;
    }

    /// The episode ends: its closest calls are kept.
    pub fn end_episode(&mut self) {
        for (_, (call, behaviour)) in std::mem::take(&mut self.episode_calls) {
            for s in self.both(&behaviour) {
                s.closest_calls.push(call.clone());
                s.finish();
            }
        }
        self.episode_behaviours.clear();
    }

    /// The episode's ego reached the end of its route.
    pub fn route_completed(&mut self, behaviour: &str) {
        for s in self.both(behaviour) {
            s.routes_completed += 1;
        }
    }

    /// The ego drove over a red stop line.
    pub fn red_light_violation(&mut self, behaviour: &str) {
        for s in self.both(behaviour) {
            s.red_light_violations += 1;
        }
    }

    /// The ego's footprint overlapped another's without SUMO reporting it.
    pub fn unreported_overlap(&mut self, behaviour: &str) {
        for s in self.both(behaviour) {
            s.unreported_overlaps += 1;
        }
    }

    /// One step of the ego.
    pub fn step(&mut self, st: &EgoStep<'_>) {
        if self.episode_behaviours.insert(st.behaviour.to_owned()) {
            self.by_behaviour
                .entry(st.behaviour.to_owned())
                .or_default()
                .episodes += 1;
        }
        let moved_m = if st.moved_m.is_finite() {
            st.moved_m.max(0.0)
        } else {
            0.0
        };
        let mut jerk = None;
        let mut hard_onset = false;
        if let Some(v0) = self.last_speed_mps {
            let accel = (st.ego.speed_mps - v0) / st.dt_s;
            if let Some(a0) = self.last_accel_mps2 {
                jerk = Some(((accel - a0) / st.dt_s).abs()).filter(|j| j.is_finite());
            }
            let hard = accel < HARD_BRAKE_MPS2;
            hard_onset = hard && !self.braking_hard;
            self.braking_hard = hard;
            self.last_accel_mps2 = Some(accel);
        }
        self.last_speed_mps = Some(st.ego.speed_mps);
        let ttc = st
            .others
            .iter()
            .filter_map(|(id, o)| time_to_collision_s(st.ego, o).map(|t| (*id, t)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        for s in self.both(st.behaviour) {
            s.progress_m += moved_m;
            s.driven_s += st.dt_s;
            if let Some(j) = jerk {
                s.max_jerk_mps3 = s.max_jerk_mps3.max(j);
            }
            s.hard_brakes += usize::from(hard_onset);
            if let Some((_, t)) = ttc {
                s.min_ttc_s = Some(s.min_ttc_s.map_or(t, |m| m.min(t)));
                if t < TTC_CLOSE_S {
                    s.ttc_below_1_5s_s += st.dt_s;
                }
            }
        }
        if let Some((other, t)) = ttc {
            let closer = self
                .episode_calls
                .get(other)
                .is_none_or(|(c, _)| t < c.ttc_s);
            if closer {
                self.episode_calls.insert(
                    other.to_owned(),
                    (
                        CloseCall {
                            time_s: st.time_s,
                            step: st.step,
                            ego: st.ego_id.to_owned(),
                            other: other.to_owned(),
                            ttc_s: t,
                        },
                        st.behaviour.to_owned(),
                    ),
                );
            }
        }
    }

    /// The ego collided with `other` at `time_s`; `other_state` is where
    /// `other` was then (for the fault guess), when known.
    #[allow(clippy::too_many_arguments)]
    pub fn collision(
        &mut self,
        time_s: f64,
        step: u64,
        ego_id: &str,
        other: &str,
        ego: &Footprint,
        other_state: Option<&Footprint>,
        footprints_overlap: bool,
        behaviour: &str,
    ) {
        let ego_ran_into_it = other_state.is_some_and(|o| {
            let (s, c) = ego.heading_rad.sin_cos();
            let (dx, dy) = (o.x_m - ego.x_m, o.y_m - ego.y_m);
            let ahead_m = dx * c + dy * s;
            let lateral_m = -dx * s + dy * c;
            ahead_m > 0.0 && lateral_m.abs() < 0.5 * (ego.width_m + o.width_m)
        });
        let c = EgoCollision {
            time_s,
            step,
            ego: ego_id.to_owned(),
            other: other.to_owned(),
            at_fault: if ego_ran_into_it { "ego" } else { "other" }.to_owned(),
            footprints_overlap,
        };
        for s in self.both(behaviour) {
            s.collisions.push(c.clone());
        }
    }

    /// The overall counts so far, as accumulated (cheap; the running
    /// episode's closest calls and `collisions_per_km` are left out).
    pub fn running(&self) -> &EgoSummary {
        &self.overall
    }

    /// The summary so far, overall (with the running episode's closest
    /// calls).
    pub fn summary(&self) -> EgoSummary {
        let mut m = self.clone();
        m.end_episode();
        let mut s = m.overall;
        s.finish();
        s
    }

    /// The summaries per behaviour so far.
    pub fn by_behaviour(&self) -> std::collections::BTreeMap<String, EgoSummary> {
        let mut m = self.clone();
        m.end_episode();
        m.by_behaviour
            .into_iter()
            .map(|(k, mut v)| {
                v.finish();
                (k, v)
            })
            .collect()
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

    fn at<'a>(
        k: usize,
        ego: &'a Footprint,
        moved_m: f64,
        others: &'a [(&'a str, Footprint)],
        behaviour: &'a str,
    ) -> EgoStep<'a> {
        EgoStep {
            time_s: k as f64 * 0.1,
            step: k as u64,
            dt_s: 0.1,
            ego_id: "ego",
            ego,
            moved_m,
            others,
            behaviour,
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
        let leader = [("lead", car(30.0, 0.0, 0.0, 0.0))];
        // 10 m/s, then braking at 5 m/s² for 3 steps, then coasting.
        let speeds = [10.0, 10.0, 9.5, 9.0, 8.5, 8.5, 8.5];
        let mut x = 0.0;
        for (k, v) in speeds.into_iter().enumerate() {
            x += v * 0.1;
            m.step(&at(k, &car(x, 0.0, 0.0, v), v * 0.1, &leader, "none"));
        }
        let s = m.summary();
        assert_eq!(s.episodes, 1);
        assert_eq!(s.hard_brakes, 1, "one braking event, not three");
        // Acceleration 0 -> -5 -> ... -> 0: jerk 50 m/s³.
        assert!((s.max_jerk_mps3 - 50.0).abs() < 1e-6, "{}", s.max_jerk_mps3);
        assert!((s.progress_m - 6.4).abs() < 1e-9);
        assert!(s.min_ttc_s.unwrap() < 3.0);
        assert_eq!(s.ttc_below_1_5s_s, 0.0);
        let ego = car(x, 0.0, 0.0, 8.5);
        let ahead = car(x + 3.0, 0.0, 0.0, 0.0);
        m.collision(12.0, 120, "ego", "v1", &ego, Some(&ahead), true, "none");
        let behind = car(x - 3.0, 0.0, 0.0, 12.0);
        m.collision(
            13.0,
            130,
            "ego",
            "v2",
            &ego,
            Some(&behind),
            true,
            "sudden_stop",
        );
        let s = m.summary();
        assert_eq!(s.collisions[0].at_fault, "ego");
        assert_eq!(s.collisions[1].at_fault, "other");
        assert!((s.collisions_per_km - 2.0 / 0.0064).abs() < 1e-6);
        // Per behaviour: the second collision counts for sudden_stop only.
        let by = m.by_behaviour();
        assert_eq!(by["none"].collisions.len(), 1);
        assert_eq!(by["sudden_stop"].collisions.len(), 1);
        assert_eq!(by["none"].episodes, 1);
        assert!((by["none"].progress_m - 6.4).abs() < 1e-9);
        // A new episode does not carry the last speed over (no fake jerk).
        m.start_episode();
        m.step(&at(0, &car(0.0, 50.0, 0.0, 0.0), 0.0, &[], "none"));
        assert_eq!(m.summary().episodes, 2);
        assert_eq!(m.summary().hard_brakes, 1);
        assert_eq!(m.by_behaviour()["none"].episodes, 2);
        // The closest call is the leader's, once.
        let calls = m.summary().closest_calls;
        assert_eq!(calls.len(), 1);
        assert_eq!(calls[0].other, "lead");
        assert_eq!(Some(calls[0].ttc_s), s.min_ttc_s);
    }

    #[test]
    fn footprints_overlap_only_when_the_boxes_touch() {
        let a = car(0.0, 0.0, 0.0, 0.0);
        assert!(footprints_overlap(&a, &car(3.9, 0.0, 0.0, 0.0)));
        assert!(!footprints_overlap(&a, &car(4.1, 0.0, 0.0, 0.0)));
        // Crossing at right angles: 2.9 m apart along x touches (2 + 1).
        let crossing = car(2.9, 0.0, std::f64::consts::FRAC_PI_2, 0.0);
        assert!(footprints_overlap(&a, &crossing));
        let apart = car(3.1, 0.0, std::f64::consts::FRAC_PI_2, 0.0);
        assert!(!footprints_overlap(&a, &apart));
    }

    #[test]
    fn time_under_the_close_call_threshold_is_counted() {
        let mut m = EgoMetrics::new();
        m.start_episode();
        for k in 0..5 {
            // 6 m bumper gap closing at 10 m/s: TTC 0.6 s.
            let ego = car(k as f64, 0.0, 0.0, 10.0);
            let other = [("v9", car(k as f64 + 10.0, 0.0, 0.0, 0.0))];
            m.step(&at(k, &ego, 1.0, &other, "none"));
        }
        let s = m.summary();
        assert!((s.ttc_below_1_5s_s - 0.5).abs() < 1e-9);
        assert!((s.min_ttc_s.unwrap() - 0.6).abs() < 1e-9);
        // Merging two runs adds the counts and keeps the smaller TTC.
        let mut merged = s.clone();
        merged.merge(&s);
        assert!((merged.ttc_below_1_5s_s - 1.0).abs() < 1e-9);
        assert_eq!(merged.episodes, 2);
        assert_eq!(merged.closest_calls.len(), 2);
        assert_eq!(merged.min_ttc_s, s.min_ttc_s);
    }
}
