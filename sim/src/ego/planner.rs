//! The predictive speed planner of the ego (issue #15): longitudinal control
//! only, along the path the ego's route gives. Every 100 ms it rolls out a
//! fixed set of constant-acceleration speed profiles over the predictions'
//! horizon, checks the ego's footprint along each against every predicted
//! mode of every nearby agent (parry2d oriented boxes), and takes the
//! fastest profile whose probability-weighted collision risk stays under a
//! bound; red lights are a wall at the stop line.

use parry2d_f64::math::{Isometry, Vector};
use parry2d_f64::query::intersection_test;
use parry2d_f64::shape::Cuboid;

/// One pose: position (metres, world frame) and heading (radians, counter-
/// clockwise from +x).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
}

/// A polyline the ego follows, with the distance along it of each point.
#[derive(Debug, Clone, PartialEq)]
pub struct PathAhead {
    /// `[P, 2]` points, metres, world frame, starting at the ego's centre.
    points: Vec<[f64; 2]>,
    /// `[P]` distance along the path of each point, metres (0 first).
    along_m: Vec<f64>,
    /// `[P]` the speed limit from each point to the next, m/s (infinite:
    /// none; the ego's own maximum applies).
    limits_mps: Vec<f64>,
}

impl PathAhead {
    /// The path through `points` (`[P, 2]`, `P >= 2`; repeated points are
    /// dropped). `None` when fewer than two distinct points remain.
    pub fn new(points: &[[f64; 2]]) -> Option<Self> {
        Self::with_limits(points, &vec![f64::INFINITY; points.len()])
    }

    /// The path through `points` (`[P, 2]`) with `limits_mps[i]` (`[P]`) the
    /// speed limit from point `i` to the next (a repeated point keeps the
    /// later limit). `None` as for [`PathAhead::new`], or when the lengths
    /// differ.
    pub fn with_limits(points: &[[f64; 2]], limits_mps: &[f64]) -> Option<Self> {
        if points.len() != limits_mps.len() {
            return None;
        }
        let mut kept: Vec<[f64; 2]> = Vec::with_capacity(points.len());
        let mut along_m = Vec::with_capacity(points.len());
        let mut limits = Vec::with_capacity(points.len());
        for (&p, &lim) in points.iter().zip(limits_mps) {
            if !(p[0].is_finite() && p[1].is_finite()) {
                return None;
            }
            let lim = if lim.is_nan() {
                f64::INFINITY
            } else {
                lim.max(0.0)
            };
            match kept.last() {
                None => {
                    kept.push(p);
                    along_m.push(0.0);
                    limits.push(lim);
                }
                Some(&q) => {
                    let d = (p[0] - q[0]).hypot(p[1] - q[1]);
                    if d > 1e-6 {
                        kept.push(p);
                        along_m.push(along_m.last().copied().unwrap_or(0.0) + d);
                        limits.push(lim);
                    } else if let Some(l) = limits.last_mut() {
                        *l = lim;
                    }
                }
            }
        }
        (kept.len() >= 2).then_some(PathAhead {
            points: kept,
            along_m,
            limits_mps: limits,
        })
    }

    /// The highest speed at `s_m` along the path from which every lower
    /// limit ahead can still be met braking at `decel_mps2` (> 0).
    pub fn allowed_speed_mps(&self, s_m: f64, decel_mps2: f64) -> f64 {
        let n = self.points.len();
        let mut v = f64::INFINITY;
        for i in 0..n {
            let end = if i + 1 < n {
                self.along_m[i + 1]
            } else {
                f64::INFINITY
            };
            if end <= s_m {
                continue; // behind the ego
            }
            let lim = self.limits_mps[i];
            if lim.is_finite() {
                let d = (self.along_m[i] - s_m).max(0.0);
                v = v.min((lim * lim + 2.0 * decel_mps2 * d).sqrt());
            }
        }
        v
    }

    /// Length of the path, metres.
    pub fn length_m(&self) -> f64 {
        self.along_m.last().copied().unwrap_or(0.0)
    }

    /// The pose `s_m` metres along the path (clamped to its ends; beyond the
    /// end the last segment is extended).
    pub fn pose_at(&self, s_m: f64) -> Pose {
        let s = s_m.max(0.0);
        let last = self.points.len() - 1;
        let i = match self.along_m.iter().position(|&a| a > s) {
            Some(0) => 0,
            Some(i) => i - 1,
            None => last - 1,
        }
        .min(last - 1);
        let (a, b) = (self.points[i], self.points[i + 1]);
        let seg = self.along_m[i + 1] - self.along_m[i];
        let f = (s - self.along_m[i]) / seg;
        Pose {
            x_m: a[0] + f * (b[0] - a[0]),
            y_m: a[1] + f * (b[1] - a[1]),
            heading_rad: (b[1] - a[1]).atan2(b[0] - a[0]),
        }
    }
}

/// One mode of an agent's prediction as the planner reads it.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictedMode {
    /// Probability of the mode (the modes of an agent sum to 1).
    pub probability: f64,
    /// `[T]` poses at 0.1 s, 0.2 s, ... after now.
    pub poses: Vec<Pose>,
}

/// A nearby agent: its footprint and its predicted modes.
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    pub id: String,
    pub length_m: f64,
    pub width_m: f64,
    pub modes: Vec<PredictedMode>,
}

impl Obstacle {
    /// An agent predicted to stand still at `pose` for `steps` steps (what the
    /// planner sees with `--predictor none`: current positions only).
    pub fn standing(id: &str, length_m: f64, width_m: f64, pose: Pose, steps: usize) -> Self {
        Obstacle {
            id: id.to_owned(),
            length_m,
            width_m,
            modes: vec![PredictedMode {
                probability: 1.0,
                poses: vec![pose; steps],
            }],
        }
    }
}

/// The planner's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannerConfig {
    /// Step of the rollouts, seconds (the predictions' step).
    pub dt_s: f64,
    /// Steps rolled out (30: the predictions' 3 s).
    pub horizon_steps: usize,
    /// The constant accelerations tried, m/s², fastest first.
    pub accels_mps2: Vec<f64>,
    /// The largest collision risk (probability-weighted, summed over agents)
    /// a profile may carry.
    pub max_risk: f64,
    /// Added to the ego's half length and half width in the overlap tests,
    /// metres.
    pub margin_m: f64,
    /// Gap kept to a stop line, metres (front bumper to line).
    pub stop_gap_m: f64,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        PlannerConfig {
            dt_s: 0.1,
            horizon_steps: 30,
            accels_mps2: vec![2.0, 1.0, 0.5, 0.0, -0.5, -1.0, -2.0, -3.0, -4.5, -6.0, -8.0],
            max_risk: 0.05,
            margin_m: 0.3,
            stop_gap_m: 1.0,
        }
    }
}

/// The ego as the planner sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct EgoInput<'a> {
    pub speed_mps: f64,
    /// The speed not to exceed (lane limit times the driver's factor), m/s.
    pub max_speed_mps: f64,
    pub length_m: f64,
    pub width_m: f64,
    /// From the ego's centre along its route.
    pub path: &'a PathAhead,
    /// Distance along the path to a red (or yellow) stop line ahead, metres.
    pub stop_line_m: Option<f64>,
}

/// A predicted mode that a chosen (or rejected) profile would hit.
#[derive(Debug, Clone, PartialEq)]
pub struct Conflict {
    pub agent: String,
    pub mode: usize,
    pub probability: f64,
    /// When the footprints first overlap, seconds from now.
    pub time_s: f64,
    /// Where the ego would be then.
    pub at: Pose,
}

/// What the planner chose.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The chosen constant acceleration, m/s².
    pub accel_mps2: f64,
    /// The speed to command for the next step, m/s.
    pub speed_mps: f64,
    /// Collision risk of the chosen profile.
    pub risk: f64,
    /// Whether the chosen profile stays under `max_risk` and behind the stop
    /// line; false: the least risky profile, nothing was safe.
    pub safe: bool,
    /// `[T]` the ego's planned poses.
    pub poses: Vec<Pose>,
    /// The conflicts of the fastest profile that was rejected (what held the
    /// ego back), empty when the fastest one was taken.
    pub constraints: Vec<Conflict>,
}

/// Slowing for a lower speed limit ahead (a curve's internal lane), m/s².
pub const LIMIT_DECEL_MPS2: f64 = 2.5;

/// Speeds `[T]` of a constant-acceleration profile from `v0` and the
/// distance travelled at each step. The speed stays in `[0, v_max]` and
/// under the path's limits ahead, which it slows for at
/// [`LIMIT_DECEL_MPS2`] (never with a jump).
fn rollout(
    path: &PathAhead,
    v0: f64,
    accel: f64,
    v_max: f64,
    dt: f64,
    steps: usize,
) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(steps);
    let (mut v, mut s) = (v0.max(0.0), 0.0);
    for _ in 0..steps {
        let cap = v_max
            .max(0.0)
            .min(path.allowed_speed_mps(s, LIMIT_DECEL_MPS2));
        let floor = (v - LIMIT_DECEL_MPS2 * dt).max(0.0);
        let v_next = (v + accel * dt).max(0.0).min(cap.max(floor));
        s += 0.5 * (v + v_next) * dt;
        v = v_next;
        out.push((v, s));
    }
    out
}

fn iso(p: &Pose) -> Isometry<f64> {
    Isometry::new(Vector::new(p.x_m, p.y_m), p.heading_rad)
}

/// The conflicts of the ego at `poses` with every mode of `obstacles`.
fn conflicts(
    cfg: &PlannerConfig,
    ego: &EgoInput<'_>,
    poses: &[Pose],
    obstacles: &[Obstacle],
) -> Vec<Conflict> {
    let ego_box = Cuboid::new(Vector::new(
        0.5 * ego.length_m + cfg.margin_m,
        0.5 * ego.width_m + cfg.margin_m,
    ));
    let ego_reach = ego_box.half_extents.norm();
    let mut out = Vec::new();
    for ob in obstacles {
        let ob_box = Cuboid::new(Vector::new(0.5 * ob.length_m, 0.5 * ob.width_m));
        let reach = ego_reach + ob_box.half_extents.norm();
        for (mi, mode) in ob.modes.iter().enumerate() {
            let hit = poses
                .iter()
                .zip(&mode.poses)
                .enumerate()
                .find(|(_, (e, o))| {
                    (e.x_m - o.x_m).hypot(e.y_m - o.y_m) <= reach
                        && intersection_test(&iso(e), &ego_box, &iso(o), &ob_box).unwrap_or(true)
                });
            if let Some((t, (e, _))) = hit {
                out.push(Conflict {
                    agent: ob.id.clone(),
                    mode: mi,
                    probability: mode.probability,
                    time_s: (t + 1) as f64 * cfg.dt_s,
                    at: *e,
                });
            }
        }
    }
    out
}

/// The risk of a set of conflicts: the hit probability summed over agents.
fn risk_of(conflicts: &[Conflict]) -> f64 {
    conflicts.iter().map(|c| c.probability.max(0.0)).sum()
}

/// Chooses the ego's acceleration for the next step (see the module docs).
pub fn plan(cfg: &PlannerConfig, ego: &EgoInput<'_>, obstacles: &[Obstacle]) -> Plan {
    let v_max = if ego.max_speed_mps.is_finite() {
        ego.max_speed_mps.max(0.0)
    } else {
        0.0
    };
    let v0 = if ego.speed_mps.is_finite() {
        ego.speed_mps.max(0.0)
    } else {
        0.0
    };
    // The stop line binds only where the ego can still stop before it.
    let hardest = cfg.accels_mps2.iter().copied().fold(0.0, f64::min);
    let stop_limit_m = ego.stop_line_m.and_then(|line| {
        let front_m = line - 0.5 * ego.length_m - cfg.stop_gap_m;
        let stopping_m = if hardest < 0.0 {
            v0 * v0 / (-2.0 * hardest)
        } else {
            f64::INFINITY
        };
        (stopping_m <= front_m.max(0.0) + 0.5).then_some(front_m.max(0.0))
    });
    let mut best: Option<Plan> = None;
    let mut first_rejected: Option<Vec<Conflict>> = None;
    for &a in &cfg.accels_mps2 {
        let profile = rollout(ego.path, v0, a, v_max, cfg.dt_s, cfg.horizon_steps);
        let poses: Vec<Pose> = profile.iter().map(|&(_, s)| ego.path.pose_at(s)).collect();
        let found = conflicts(cfg, ego, &poses, obstacles);
        let risk = risk_of(&found);
        // Behind the line at the horizon, and able to stop before it from
        // there at a firm 4.5 m/s².
        let behind_line = stop_limit_m.is_none_or(|limit| {
            profile
                .last()
                .is_some_and(|&(v, s)| s + v * v / (2.0 * 4.5) <= limit + 1e-9)
        });
        let safe = risk <= cfg.max_risk && behind_line;
        let candidate = Plan {
            accel_mps2: a,
            speed_mps: profile.first().map_or(v0, |&(v, _)| v),
            risk,
            safe,
            poses,
            constraints: Vec::new(),
        };
        if safe {
            let mut chosen = candidate;
            chosen.constraints = first_rejected.unwrap_or_default();
            return chosen;
        }
        if first_rejected.is_none() {
            first_rejected = Some(found);
        }
        // Nothing safe yet: keep the least risky, the harder brake on ties.
        if best.as_ref().is_none_or(|b| risk <= b.risk) {
            best = Some(candidate);
        }
    }
    let mut fallback = best.unwrap_or(Plan {
        accel_mps2: hardest,
        speed_mps: (v0 + hardest * cfg.dt_s).max(0.0),
        risk: 0.0,
        safe: false,
        poses: Vec::new(),
        constraints: Vec::new(),
    });
    fallback.constraints = first_rejected.unwrap_or_default();
    fallback
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn straight(len_m: f64) -> PathAhead {
        PathAhead::new(&[[0.0, 0.0], [len_m, 0.0]]).unwrap()
    }

    fn ego(path: &PathAhead, speed_mps: f64) -> EgoInput<'_> {
        EgoInput {
            speed_mps,
            max_speed_mps: 14.0,
            length_m: 4.5,
            width_m: 2.0,
            path,
            stop_line_m: None,
        }
    }

    /// An agent crossing the ego's path from the right at `speed_mps`,
    /// reaching the ego's lane (y = 0) at x = `cross_x_m` after `t_cross_s`.
    fn crosser(cross_x_m: f64, t_cross_s: f64, speed_mps: f64, probability: f64) -> PredictedMode {
        PredictedMode {
            probability,
            poses: (1..=30)
                .map(|k| {
                    let t = k as f64 * 0.1;
                    Pose {
                        x_m: cross_x_m,
                        y_m: (t - t_cross_s) * speed_mps,
                        heading_rad: std::f64::consts::FRAC_PI_2,
                    }
                })
                .collect(),
        }
    }

    #[test]
    fn an_empty_road_gets_the_fastest_profile() {
        let path = straight(200.0);
        let p = plan(&PlannerConfig::default(), &ego(&path, 10.0), &[]);
        assert!(p.safe && p.constraints.is_empty());
        assert_eq!(p.accel_mps2, 2.0);
        assert!((p.speed_mps - 10.2).abs() < 1e-9);
        assert_eq!(p.poses.len(), 30);
    }

    #[test]
    fn the_speed_limit_caps_the_profile() {
        let path = straight(200.0);
        let p = plan(&PlannerConfig::default(), &ego(&path, 14.0), &[]);
        assert!((p.speed_mps - 14.0).abs() < 1e-9);
    }

    #[test]
    fn a_slower_lane_ahead_is_slowed_for_in_time_and_without_a_jump() {
        // 14 m/s now; a 6 m/s curve from 40 m on: braking at 2.5 m/s² from
        // 14 to 6 m/s takes 32 m, so the ego slows before it gets there.
        let path = PathAhead::with_limits(
            &[[0.0, 0.0], [40.0, 0.0], [60.0, 0.0], [200.0, 0.0]],
            &[14.0, 6.0, 14.0, 14.0],
        )
        .unwrap();
        assert!((path.allowed_speed_mps(40.0, 2.5) - 6.0).abs() < 1e-9);
        assert!((path.allowed_speed_mps(8.0, 2.5) - 14.0).abs() < 1e-9);
        assert!((path.allowed_speed_mps(70.0, 2.5) - 14.0).abs() < 1e-9);
        // Drive it: each step the path starts at the ego.
        let (breaks, limits) = ([0.0, 40.0, 60.0, 200.0], [14.0, 6.0, 14.0, 14.0]);
        let mut v = 14.0;
        let mut s = 0.0;
        for _ in 0..100 {
            let mut pts = vec![[s, 0.0]];
            let mut lims = vec![limits[breaks.iter().rposition(|&b| b <= s).unwrap()]];
            for (b, l) in breaks.iter().zip(limits).filter(|(b, _)| **b > s) {
                pts.push([*b, 0.0]);
                lims.push(l);
            }
            let ahead = PathAhead::with_limits(&pts, &lims).unwrap();
            let p = plan(&PlannerConfig::default(), &ego(&ahead, v), &[]);
            assert!(
                v - p.speed_mps <= LIMIT_DECEL_MPS2 * 0.1 + 1e-9,
                "a jump at {s} m"
            );
            s += 0.5 * (v + p.speed_mps) * 0.1;
            v = p.speed_mps;
            if (40.0..60.0).contains(&s) {
                assert!(v <= 6.0 + 0.5, "{v} m/s at {s} m");
            }
        }
        assert!(s > 60.0, "{s}");
    }

    #[test]
    fn a_likely_crosser_makes_the_ego_brake_and_names_it() {
        let path = straight(200.0);
        // At 10 m/s the ego's front reaches x = 20 m in ~1.8 s; the crosser is
        // in the lane from about 1.2 s to 2.1 s at x = 20 m.
        let ob = Obstacle {
            id: "runner".into(),
            length_m: 4.5,
            width_m: 2.0,
            modes: vec![crosser(20.0, 1.6, 10.0, 0.9), {
                // The other mode stops well before the ego's lane.
                let mut m = crosser(20.0, 1.6, 10.0, 0.1);
                for p in &mut m.poses {
                    p.y_m = -15.0;
                }
                m
            }],
        };
        let p = plan(
            &PlannerConfig::default(),
            &ego(&path, 10.0),
            std::slice::from_ref(&ob),
        );
        assert!(p.safe, "{p:?}");
        assert!(p.accel_mps2 < 0.0, "it should brake: {}", p.accel_mps2);
        assert_eq!(p.constraints.len(), 1);
        assert_eq!(p.constraints[0].agent, "runner");
        assert_eq!(p.constraints[0].mode, 0);
        // The same crosser at 3 % is below the risk bound: no braking.
        let mut unlikely = ob;
        unlikely.modes[0].probability = 0.03;
        unlikely.modes[1].probability = 0.97;
        let q = plan(&PlannerConfig::default(), &ego(&path, 10.0), &[unlikely]);
        assert_eq!(q.accel_mps2, 2.0);
    }

    #[test]
    fn a_standing_car_ahead_is_kept_clear_of() {
        let path = straight(200.0);
        let pose = Pose {
            x_m: 25.0,
            y_m: 0.0,
            heading_rad: 0.0,
        };
        let ob = Obstacle::standing("parked", 4.5, 2.0, pose, 30);
        let p = plan(&PlannerConfig::default(), &ego(&path, 10.0), &[ob]);
        assert!(p.safe, "{p:?}");
        let last = p.poses.last().unwrap();
        assert!(last.x_m + 2.25 + 0.3 < 25.0 - 2.25, "{last:?}");
        // A car in the next lane does not hold it back.
        let beside = Obstacle::standing(
            "beside",
            4.5,
            2.0,
            Pose {
                x_m: 25.0,
                y_m: 3.5,
                heading_rad: 0.0,
            },
            30,
        );
        assert_eq!(
            plan(&PlannerConfig::default(), &ego(&path, 10.0), &[beside]).accel_mps2,
            2.0
        );
    }

    #[test]
    fn a_red_light_stops_the_ego_before_the_line_unless_it_cannot() {
        let path = straight(200.0);
        let mut e = ego(&path, 10.0);
        e.stop_line_m = Some(30.0);
        let p = plan(&PlannerConfig::default(), &e, &[]);
        assert!(p.safe && p.accel_mps2 < 0.0, "{p:?}");
        let front = p.poses.last().unwrap().x_m + 2.25;
        assert!(front <= 30.0 - 1.0 + 1e-6, "front at {front}");
        // A line 3 m ahead at 14 m/s cannot be stopped for: it is ignored.
        let mut late = ego(&path, 14.0);
        late.stop_line_m = Some(5.0);
        assert_eq!(plan(&PlannerConfig::default(), &late, &[]).accel_mps2, 2.0);
    }

    #[test]
    fn when_nothing_is_safe_the_least_risky_profile_is_taken() {
        let path = straight(200.0);
        // A car coming head-on in the ego's lane: every profile hits it.
        let oncoming = Obstacle {
            id: "wrong_way".into(),
            length_m: 4.5,
            width_m: 2.0,
            modes: vec![PredictedMode {
                probability: 1.0,
                poses: (1..=30)
                    .map(|k| Pose {
                        x_m: 12.0 - 12.0 * k as f64 * 0.1,
                        y_m: 0.0,
                        heading_rad: std::f64::consts::PI,
                    })
                    .collect(),
            }],
        };
        let p = plan(&PlannerConfig::default(), &ego(&path, 8.0), &[oncoming]);
        assert!(!p.safe);
        assert_eq!(p.accel_mps2, -8.0, "ties go to the hardest brake");
        assert_eq!(p.constraints[0].agent, "wrong_way");
    }

    #[test]
    fn path_poses_follow_the_bends() {
        let path = PathAhead::new(&[[0.0, 0.0], [10.0, 0.0], [10.0, 0.0], [10.0, 10.0]]).unwrap();
        assert!((path.length_m() - 20.0).abs() < 1e-12);
        let p = path.pose_at(15.0);
        assert!((p.x_m - 10.0).abs() < 1e-12 && (p.y_m - 5.0).abs() < 1e-12);
        assert!((p.heading_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let beyond = path.pose_at(25.0);
        assert!((beyond.y_m - 15.0).abs() < 1e-12);
        assert!(PathAhead::new(&[[1.0, 1.0], [1.0, 1.0]]).is_none());
        assert!(PathAhead::new(&[[0.0, 0.0], [f64::NAN, 1.0]]).is_none());
    }
}
