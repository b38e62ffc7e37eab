//! The ego in the loop: which vehicle is the ego (`--ego auto|ID`), its
//! episodes, the predictive planner's speed command every step (`--planner
//! predictive`; `sumo` leaves it to SUMO's driver model), and its metrics
//! read from the observed states and SUMO's collision report.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::str::FromStr;

use destine_predictor::{AgentPrediction, T_PRED};

use crate::backend::Backend;
use crate::net::RoadMap;
use crate::observe::heading_from_sumo_angle;
use crate::traci::trafficlight::NextTls;
use crate::traci::{StepObservation, TraciError, VehicleSample};

use super::metrics::{footprints_overlap, EgoMetrics, EgoStep, EgoSummary, Footprint};
use super::planner::{
    plan, EgoInput, Obstacle, PathAhead, Plan, PlannerConfig, Pose, PredictedMode,
};
use super::route_path::route_path;

/// The behaviour tag of ego steps with no injected behaviour nearby.
pub const NO_BEHAVIOUR: &str = "none";

/// SUMO's speed mode with every check off: the planner's speed is what the
/// ego drives (no safe speed, no acceleration limits, no right of way, no
/// red lights), so its collisions are real.
pub const SPEED_MODE_UNCHECKED: i32 = 0;

/// Which vehicle is the ego.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum EgoSelect {
    /// A sequence of episodes: whenever no ego is active, the next vehicle
    /// to depart after the warm-up with a long enough route.
    Auto,
    /// This vehicle, once it is in the network.
    Id(String),
}

impl FromStr for EgoSelect {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "" => Err("--ego needs `auto` or a vehicle id".to_owned()),
            "auto" => Ok(EgoSelect::Auto),
            id => Ok(EgoSelect::Id(id.to_owned())),
        }
    }
}

impl std::fmt::Display for EgoSelect {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            EgoSelect::Auto => f.write_str("auto"),
            EgoSelect::Id(id) => f.write_str(id),
        }
    }
}

/// Who drives the ego.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlannerKind {
    /// SUMO's own driver model (the reference).
    Sumo,
    /// The predictive speed planner ([`super::planner`]).
    #[default]
    Predictive,
}

impl PlannerKind {
    pub fn name(self) -> &'static str {
        match self {
            PlannerKind::Sumo => "sumo",
            PlannerKind::Predictive => "predictive",
        }
    }
}

impl FromStr for PlannerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "sumo" => Ok(PlannerKind::Sumo),
            "predictive" => Ok(PlannerKind::Predictive),
            other => Err(format!(
                "unknown planner '{other}' (expected sumo or predictive)"
            )),
        }
    }
}

/// How the ego is chosen and driven.
#[derive(Debug, Clone, PartialEq)]
pub struct EgoConfig {
    pub select: EgoSelect,
    pub planner: PlannerKind,
    /// `auto`: the shortest route an ego may have, metres.
    pub min_route_m: f64,
    /// Agents within this distance of the ego are the planner's obstacles
    /// and the metrics' others, metres.
    pub radius_m: f64,
    /// An ego step counts for the behaviour acting on the nearest vehicle
    /// within this distance, metres.
    pub behaviour_radius_m: f64,
    pub planner_cfg: PlannerConfig,
}

impl EgoConfig {
    pub fn new(select: EgoSelect, planner: PlannerKind) -> Self {
        EgoConfig {
            select,
            planner,
            min_route_m: 300.0,
            radius_m: 60.0,
            behaviour_radius_m: 50.0,
            planner_cfg: PlannerConfig::default(),
        }
    }
}

/// The ego report of a run (`ego` in the summary JSON).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct EgoReport {
    /// `auto` or the vehicle id.
    pub select: String,
    pub planner: String,
    #[serde(flatten)]
    pub overall: EgoSummary,
    /// The same per behaviour acting near the ego (`none`: none).
    pub by_behaviour: BTreeMap<String, EgoSummary>,
}

impl EgoReport {
    /// Adds another run's report to this one.
    pub fn merge(&mut self, other: &EgoReport) {
        self.overall.merge(&other.overall);
        for (k, v) in &other.by_behaviour {
            self.by_behaviour.entry(k.clone()).or_default().merge(v);
        }
    }
}

/// What one ego step did, for the event log and the recording.
#[derive(Debug, Clone, Default)]
pub struct EgoStepOutput {
    /// `(text, level)` lines for the event log.
    pub events: Vec<(String, &'static str)>,
    /// The ego driven this step.
    pub ego: Option<String>,
    pub speed_mps: Option<f64>,
    /// Time to collision with the closest vehicle ahead, seconds.
    pub ttc_s: Option<f64>,
    /// The predictive planner's choice.
    pub plan: Option<Plan>,
    /// Collisions of the ego so far in the run.
    pub collisions: usize,
    /// Metres driven by egos so far in the run.
    pub progress_m: f64,
    /// Hard brakes so far in the run.
    pub hard_brakes: usize,
    /// Seconds under 1.5 s of time to collision so far in the run.
    pub ttc_below_1_5s_s: f64,
}

/// Everything an ego step reads.
pub struct EgoContext<'a> {
    pub step: u64,
    pub time_s: f64,
    pub dt_s: f64,
    pub warmup_s: f64,
    pub obs: &'a StepObservation,
    pub map: &'a RoadMap,
    pub sim: &'a mut dyn Backend,
    /// The behaviour acting on each vehicle now.
    pub behaviours: &'a BTreeMap<String, String>,
}

/// The episode running now.
#[derive(Debug, Clone)]
struct Active {
    id: String,
    route: Vec<String>,
    last_centre: Option<[f64; 2]>,
    last_tls: Option<NextTls>,
    last_behaviour: String,
}

/// The ego across a run: its episodes, commands and metrics.
#[derive(Debug)]
pub struct EgoController {
    cfg: EgoConfig,
    edge_length_m: HashMap<String, f64>,
    active: Option<Active>,
    metrics: EgoMetrics,
    /// Vehicles that were the ego once (never again).
    been_ego: BTreeSet<String>,
    /// The latest prediction of each agent near the ego, with its step.
    predictions: BTreeMap<String, (u64, AgentPrediction)>,
    /// Others in collision with the ego at the last step.
    colliding: BTreeSet<String>,
}

/// The footprint of a sample (centre from the front bumper).
fn footprint(v: &VehicleSample) -> Footprint {
    let heading_rad = heading_from_sumo_angle(v.angle_deg);
    let half = 0.5 * v.length_m;
    Footprint {
        x_m: v.front_x_m - half * heading_rad.cos(),
        y_m: v.front_y_m - half * heading_rad.sin(),
        heading_rad,
        speed_mps: v.speed_mps,
        length_m: v.length_m,
        width_m: v.width_m,
    }
}

fn finite(v: &VehicleSample) -> bool {
    [
        v.front_x_m,
        v.front_y_m,
        v.angle_deg,
        v.speed_mps,
        v.length_m,
        v.width_m,
    ]
    .iter()
    .all(|x| x.is_finite())
}

/// Vehicle classes that are never the ego.
fn may_be_ego(class: &str) -> bool {
    !matches!(
        class,
        "pedestrian"
            | "bicycle"
            | "tram"
            | "rail_urban"
            | "rail"
            | "rail_electric"
            | "rail_fast"
            | "ship"
    )
}

/// A signal the ego stops for: red, yellow or red-yellow.
fn must_stop(state: char) -> bool {
    matches!(state, 'r' | 'R' | 'y' | 'Y' | 'u')
}

/// The modes of `pred`, `age` steps after it was made: its first `age`
/// poses dropped, the last one held to fill the horizon; headings along the
/// path (the agent's own where it does not move).
fn modes_of(pred: &AgentPrediction, age: usize, start: &Footprint) -> Vec<PredictedMode> {
    pred.modes
        .iter()
        .enumerate()
        .map(|(k, pts)| {
            let mut heading = start.heading_rad;
            let mut prev = [start.x_m, start.y_m];
            let mut poses: Vec<Pose> = pts
                .iter()
                .map(|p| {
                    let (dx, dy) = (p[0] - prev[0], p[1] - prev[1]);
                    if dx.hypot(dy) > 0.05 {
                        heading = dy.atan2(dx);
                    }
                    prev = *p;
                    Pose {
                        x_m: p[0],
                        y_m: p[1],
                        heading_rad: heading,
                    }
                })
                .skip(age)
                .collect();
            if let Some(&last) = poses.last() {
                poses.resize(T_PRED, last);
            }
            PredictedMode {
                probability: pred.probabilities.get(k).copied().unwrap_or(0.0),
                poses,
            }
        })
        .filter(|m| !m.poses.is_empty())
        .collect()
}

impl EgoController {
    pub fn new(cfg: EgoConfig, map: &RoadMap) -> Self {
        let mut edge_length_m = HashMap::new();
        for l in map.lanes().iter().filter(|l| !l.is_internal()) {
            edge_length_m
                .entry(l.edge.to_string())
                .or_insert(l.length_m);
        }
        EgoController {
            cfg,
            edge_length_m,
            active: None,
            metrics: EgoMetrics::new(),
            been_ego: BTreeSet::new(),
            predictions: BTreeMap::new(),
            colliding: BTreeSet::new(),
        }
    }

    pub fn config(&self) -> &EgoConfig {
        &self.cfg
    }

    /// The ego driven now.
    pub fn active_id(&self) -> Option<&str> {
        self.active.as_ref().map(|a| a.id.as_str())
    }

    /// The report so far.
    pub fn report(&self) -> EgoReport {
        EgoReport {
            select: self.cfg.select.to_string(),
            planner: self.cfg.planner.name().to_owned(),
            overall: self.metrics.summary(),
            by_behaviour: self.metrics.by_behaviour(),
        }
    }

    /// Keep the predictions made at `step` of the agents near the ego.
    pub fn keep_predictions<'p>(
        &mut self,
        step: u64,
        preds: impl IntoIterator<Item = &'p AgentPrediction>,
    ) {
        let Some(centre) = self.active.as_ref().and_then(|a| a.last_centre) else {
            return;
        };
        let reach = 2.0 * self.cfg.radius_m;
        for p in preds {
            let near = p
                .modes
                .first()
                .and_then(|m| m.first())
                .is_some_and(|q| (q[0] - centre[0]).hypot(q[1] - centre[1]) <= reach);
            if near {
                self.predictions.insert(p.id.clone(), (step, p.clone()));
            }
        }
        self.predictions
            .retain(|_, (made, _)| step.saturating_sub(*made) < T_PRED as u64);
    }

    fn route_length_m(&self, route: &[String]) -> f64 {
        route.iter().filter_map(|e| self.edge_length_m.get(e)).sum()
    }

    fn end_episode(&mut self, out: &mut EgoStepOutput, text: String, level: &'static str) {
        self.metrics.end_episode();
        self.active = None;
        self.colliding.clear();
        self.predictions.clear();
        out.events.push((text, level));
    }

    /// Chooses the next ego when none is active.
    fn choose(
        &mut self,
        ctx: &mut EgoContext<'_>,
        out: &mut EgoStepOutput,
    ) -> Result<(), TraciError> {
        let candidates: Vec<String> = match &self.cfg.select {
            EgoSelect::Id(id) => ctx
                .obs
                .vehicles
                .iter()
                .filter(|v| &v.id == id && !self.been_ego.contains(id))
                .map(|v| v.id.clone())
                .collect(),
            EgoSelect::Auto => {
                if ctx.time_s < ctx.warmup_s {
                    return Ok(());
                }
                let mut departed = ctx.obs.departed.clone();
                departed.sort();
                departed
                    .into_iter()
                    .filter(|id| {
                        !self.been_ego.contains(id)
                            && ctx
                                .obs
                                .vehicles
                                .binary_search_by(|v| v.id.as_str().cmp(id))
                                .ok()
                                .and_then(|i| ctx.obs.vehicles.get(i))
                                .is_some_and(|v| may_be_ego(&v.vehicle_class) && finite(v))
                    })
                    .collect()
            }
        };
        for id in candidates {
            let route = ctx.sim.vehicle_route(&id)?;
            let route_m = self.route_length_m(&route);
            if self.cfg.select == EgoSelect::Auto && route_m < self.cfg.min_route_m {
                continue;
            }
            if self.cfg.planner == PlannerKind::Predictive {
                ctx.sim.set_speed_mode(&id, SPEED_MODE_UNCHECKED)?;
            }
            self.been_ego.insert(id.clone());
            self.metrics.start_episode();
            out.events.push((
                format!(
                    "ego episode {}: {id} (route of {} edges, {route_m:.0} m, planner {})",
                    self.been_ego.len(),
                    route.len(),
                    self.cfg.planner.name()
                ),
                "INFO",
            ));
            self.active = Some(Active {
                id,
                route,
                last_centre: None,
                last_tls: None,
                last_behaviour: NO_BEHAVIOUR.to_owned(),
            });
            break;
        }
        Ok(())
    }

    /// One step: end or start an episode, measure the ego, command its speed.
    pub fn step(&mut self, ctx: &mut EgoContext<'_>) -> Result<EgoStepOutput, TraciError> {
        let mut out = EgoStepOutput::default();
        if let Some(a) = &self.active {
            let id = a.id.clone();
            let behaviour = a.last_behaviour.clone();
            if ctx.obs.arrived.contains(&id) {
                self.metrics.route_completed(&behaviour);
                self.end_episode(&mut out, format!("ego {id}: route completed"), "INFO");
            } else if ctx.obs.teleporting.contains(&id) {
                self.end_episode(
                    &mut out,
                    format!("ego {id}: teleported; episode ends"),
                    "WARN",
                );
            } else if !ctx.obs.vehicles.iter().any(|v| v.id == id) {
                self.end_episode(
                    &mut out,
                    format!("ego {id}: left the network; episode ends"),
                    "WARN",
                );
            }
        }
        if self.active.is_none() {
            self.choose(ctx, &mut out)?;
        }
        let Some(mut a) = self.active.take() else {
            return Ok(out);
        };
        let Some(sample) = ctx
            .obs
            .vehicles
            .iter()
            .find(|v| v.id == a.id)
            .filter(|v| finite(v))
        else {
            self.active = Some(a);
            return Ok(out);
        };
        let ego = footprint(sample);
        let centre = [ego.x_m, ego.y_m];
        let others: Vec<(&str, Footprint)> = ctx
            .obs
            .vehicles
            .iter()
            .filter(|v| v.id != a.id && finite(v))
            .map(|v| (v.id.as_str(), footprint(v)))
            .filter(|(_, f)| (f.x_m - ego.x_m).hypot(f.y_m - ego.y_m) <= self.cfg.radius_m)
            .collect();
        let behaviour = others
            .iter()
            .map(|(id, f)| (*id, (f.x_m - ego.x_m).hypot(f.y_m - ego.y_m)))
            .chain(std::iter::once((a.id.as_str(), 0.0)))
            .filter(|(id, d)| *d <= self.cfg.behaviour_radius_m && ctx.behaviours.contains_key(*id))
            .min_by(|x, y| x.1.total_cmp(&y.1))
            .and_then(|(id, _)| ctx.behaviours.get(id).cloned())
            .unwrap_or_else(|| NO_BEHAVIOUR.to_owned());
        let moved_m = a
            .last_centre
            .map_or(0.0, |c| (c[0] - centre[0]).hypot(c[1] - centre[1]));
        let st = EgoStep {
            time_s: ctx.time_s,
            step: ctx.step,
            dt_s: ctx.dt_s,
            ego_id: &a.id,
            ego: &ego,
            moved_m,
            others: &others,
            behaviour: &behaviour,
        };
        self.metrics.step(&st);
        out.ttc_s = others
            .iter()
            .filter_map(|(_, o)| super::metrics::time_to_collision_s(&ego, o))
            .min_by(f64::total_cmp);

        // Collisions: SUMO's report, paired and cross-checked by footprints.
        let overlapping: BTreeSet<&str> = others
            .iter()
            .filter(|(_, o)| footprints_overlap(&ego, o))
            .map(|(id, _)| *id)
            .collect();
        let reported: BTreeSet<String> = ctx.sim.colliding_vehicle_ids()?.into_iter().collect();
        let mut now_colliding = BTreeSet::new();
        if reported.contains(&a.id) {
            let partners: Vec<&str> = reported
                .iter()
                .map(String::as_str)
                .filter(|id| *id != a.id && overlapping.contains(id))
                .collect();
            let partners = if partners.is_empty() {
                // Not overlapping by our test: the nearest reported one.
                others
                    .iter()
                    .filter(|(id, _)| reported.contains(*id))
                    .min_by(|x, y| {
                        let d = |f: &Footprint| (f.x_m - ego.x_m).hypot(f.y_m - ego.y_m);
                        d(&x.1).total_cmp(&d(&y.1))
                    })
                    .map(|(id, _)| vec![*id])
                    .unwrap_or_default()
            } else {
                partners
            };
            for other in partners {
                now_colliding.insert(other.to_owned());
                if self.colliding.contains(other) {
                    continue; // the same collision, still in contact
                }
                let other_fp = others.iter().find(|(id, _)| *id == other).map(|(_, f)| f);
                let overlap = overlapping.contains(other);
                self.metrics.collision(
                    ctx.time_s, ctx.step, &a.id, other, &ego, other_fp, overlap, &behaviour,
                );
                out.events.push((
                    format!(
                        "ego {}: collision with {other} at {:.1} s (footprints {})",
                        a.id,
                        ctx.time_s,
                        if overlap { "overlap" } else { "do not overlap" }
                    ),
                    "WARN",
                ));
            }
        }
        if overlapping.iter().any(|id| !reported.contains(*id)) {
            self.metrics.unreported_overlap(&behaviour);
        }
        self.colliding = now_colliding;

        // Red lights: the front crossed a red stop line during this step.
        let tls = ctx.sim.vehicle_next_tls(&a.id)?.into_iter().next();
        if let Some(last) = &a.last_tls {
            if last.is_red() && moved_m >= last.distance_m {
                self.metrics.red_light_violation(&behaviour);
                out.events.push((
                    format!("ego {}: ran the red light {}", a.id, last.tls_id),
                    "WARN",
                ));
            }
        }

        if self.cfg.planner == PlannerKind::Predictive {
            if !sample.road_id.starts_with(':') && !a.route.contains(&sample.road_id) {
                a.route = ctx.sim.vehicle_route(&a.id)?;
            }
            let p = self.plan_for(ctx, &a, sample, &ego, &others, tls.as_ref());
            ctx.sim.set_speed(&a.id, p.speed_mps)?;
            out.plan = Some(p);
        }
        out.ego = Some(a.id.clone());
        out.speed_mps = Some(ego.speed_mps);
        let so_far = self.metrics.running();
        out.collisions = so_far.collisions.len();
        out.progress_m = so_far.progress_m;
        out.hard_brakes = so_far.hard_brakes;
        out.ttc_below_1_5s_s = so_far.ttc_below_1_5s_s;
        a.last_centre = Some(centre);
        a.last_tls = tls;
        a.last_behaviour = behaviour;
        self.active = Some(a);
        Ok(out)
    }

    /// The planner's choice for the ego now.
    fn plan_for(
        &self,
        ctx: &EgoContext<'_>,
        a: &Active,
        sample: &VehicleSample,
        ego: &Footprint,
        others: &[(&str, Footprint)],
        tls: Option<&NextTls>,
    ) -> Plan {
        let cfg = &self.cfg.planner_cfg;
        let horizon_s = cfg.dt_s * cfg.horizon_steps as f64;
        let reach_m = (ego.speed_mps + 8.0) * horizon_s + ego.length_m + 20.0;
        let path = route_path(
            ctx.map,
            &sample.lane_id,
            [ego.x_m, ego.y_m],
            &a.route,
            reach_m,
        )
        .filter(|p| p.length_m() > 1.0)
        .or_else(|| {
            // Off the map's lanes: straight on along the heading.
            let (s, c) = ego.heading_rad.sin_cos();
            PathAhead::new(&[
                [ego.x_m, ego.y_m],
                [ego.x_m + reach_m * c, ego.y_m + reach_m * s],
            ])
        });
        let max_speed_mps = ctx
            .map
            .lane(&sample.lane_id)
            .map_or(ego.speed_mps.max(13.9), |l| l.speed_mps);
        let stop_line_m = tls
            .filter(|t| must_stop(t.state))
            .map(|t| t.distance_m + 0.5 * ego.length_m);
        let (hs, hc) = ego.heading_rad.sin_cos();
        let obstacles: Vec<Obstacle> = others
            .iter()
            .filter(|(_, o)| {
                // Followers behind the ego in its direction are not its to avoid.
                let ahead_m = (o.x_m - ego.x_m) * hc + (o.y_m - ego.y_m) * hs;
                let same_way = (o.heading_rad - ego.heading_rad).cos() > 0.7;
                !(same_way && ahead_m < -0.5 * ego.length_m)
            })
            .map(|(id, o)| {
                let modes = self
                    .predictions
                    .get(*id)
                    .map(|(made, p)| {
                        let age = usize::try_from(ctx.step.saturating_sub(*made)).unwrap_or(T_PRED);
                        modes_of(p, age, o)
                    })
                    .filter(|m| !m.is_empty());
                match modes {
                    Some(modes) => Obstacle {
                        id: (*id).to_owned(),
                        length_m: o.length_m,
                        width_m: o.width_m,
                        modes,
                    },
                    None => Obstacle::standing(
                        id,
                        o.length_m,
                        o.width_m,
                        Pose {
                            x_m: o.x_m,
                            y_m: o.y_m,
                            heading_rad: o.heading_rad,
                        },
                        cfg.horizon_steps,
                    ),
                }
            })
            .collect();
        let Some(path) = path else {
            // No path at all (degenerate geometry): brake as hard as allowed.
            let hardest = cfg.accels_mps2.iter().copied().fold(0.0, f64::min);
            return Plan {
                accel_mps2: hardest,
                speed_mps: (ego.speed_mps + hardest * cfg.dt_s).max(0.0),
                risk: 0.0,
                safe: false,
                poses: Vec::new(),
                constraints: Vec::new(),
            };
        };
        plan(
            cfg,
            &EgoInput {
                speed_mps: ego.speed_mps,
                max_speed_mps,
                length_m: ego.length_m,
                width_m: ego.width_m,
                path: &path,
                stop_line_m,
            },
            &obstacles,
        )
    }
}
