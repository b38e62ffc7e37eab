//! The closed loop: step SUMO, observe, predict, score matured predictions,
//! record. [`Driver::step`] is the whole loop body, top to bottom.
//!
//! A prediction made at step `s` matures at step `s + T_PRED`, when the
//! motion it forecast has been realized; it is then scored against the
//! agent's observed states `s + 1 ..= s + T_PRED`. Steps after an agent left
//! the simulation are masked (never scored as zero error); predictions still
//! pending when the run ends are not scored.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::sync::Arc;
use std::time::Instant;

use destine_predictor::metrics::{MetricsAccumulator, MetricsSummary};
use destine_predictor::trajectory_type::{classify_ends, TrajectoryType};
use destine_predictor::{
    AgentKind, AgentPrediction, Predictor, PredictorInfo, Scene, SceneAgent, SceneLane, T_OBS,
    T_PRED,
};
use serde::{Deserialize, Serialize};

use crate::backend::Backend;
use crate::behaviour::{BehaviourEngine, BehaviourError, BehaviourSpec, EgoAt};
use crate::ego::controller::{EgoConfig, EgoContext, EgoController, EgoReport, EgoStepOutput};
use crate::net::RoadMap;
use crate::observe::{observe, observe_person, person_agent_id, AgentTrack};
use crate::record::{RecordError, Recorder};
use crate::sumo::SumoError;
use crate::traci::StepObservation;

/// The behaviour tag of predictions made while no injected behaviour acts.
pub const NO_BEHAVIOUR: &str = "none";

/// Steps of history kept per agent: the observation window plus a whole
/// prediction horizon, so a prediction's truth is still there when it matures.
const TRACK_CAPACITY: usize = T_OBS + T_PRED + 4;
/// A step's matured predictions are scored on the compute threads from this
/// many predicted paths (modes) on; fewer are scored on the driver's thread,
/// where handing them over costs more than it saves (session 18,
/// `ingolstadt21`: 170 one-mode predictions 0.36-0.39 ms a step on the
/// driver's thread against 0.45-0.58 ms side by side; 156 six-mode ones
/// 0.55-0.57 ms side by side against 0.76-0.78 ms).
const PARALLEL_SCORING_MIN_PATHS: usize = 512;
/// A matured prediction with its realized path (`[T, 2]` positions, `[T]`
/// validity), the agent's kind and the trajectory type of what it did.
type Due = (
    Pending,
    (Vec<[f64; 2]>, Vec<bool>),
    AgentKind,
    Option<TrajectoryType>,
);

#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error(transparent)]
    Sumo(#[from] SumoError),
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error(transparent)]
    Behaviour(#[from] BehaviourError),
}

/// How the loop runs.
#[derive(Debug, Clone)]
pub struct DriverOptions {
    /// Predict every N steps (1 = every 100 ms).
    pub predict_every: u64,
    /// An agent is predicted once it has this many valid states in its
    /// observation window (the current one included).
    pub min_history_steps: usize,
    /// Lanes within this radius of any predicted agent go into the scene.
    pub lane_radius_m: f64,
    /// No predictions before this simulation time (the network fills up).
    pub warmup_s: f64,
    /// Agents of these kinds are simulated but left out of the predictor's
    /// scene, so they are neither predicted nor scored, and nothing else is
    /// predicted from them: an input ablation (issue #16).
    pub hidden_kinds: Vec<AgentKind>,
}

impl Default for DriverOptions {
    fn default() -> Self {
        DriverOptions {
            predict_every: 1,
            min_history_steps: 10,
            lane_radius_m: 50.0,
            warmup_s: 0.0,
            hidden_kinds: Vec::new(),
        }
    }
}

/// A prediction waiting for its horizon to be realized.
#[derive(Debug, Clone)]
struct Pending {
    made_step: u64,
    made_time_s: f64,
    behaviour: String,
    /// Valid steps of the history the prediction saw (of [`T_OBS`]).
    observed_steps: usize,
    prediction: AgentPrediction,
}

/// How much of an agent a closed-loop prediction saw and was scored on, the
/// key of the summaries' `by_coverage`: `short_history` (fewer than
/// [`T_OBS`] observed steps: the agent entered less than 2 s before),
/// `leaves_early` (a whole history, but the agent left before the horizon
/// ended: scored at its last step) or `full`. An open-loop dataset scores
/// only `full` agents (tracks present over the whole window).
pub fn coverage_key(observed_steps: usize, truth_valid: &[bool]) -> &'static str {
    if observed_steps < T_OBS {
        "short_history"
    } else if truth_valid.last() != Some(&true) {
        "leaves_early"
    } else {
        "full"
    }
}

/// One scored prediction, as logged to the recording's `scores` entity.
pub use crate::record::ScoreRow;

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    pub step: u64,
    pub time_s: f64,
    pub agents: usize,
    pub predicted: usize,
    pub matured: usize,
    /// SUMO has no vehicles left and none to come.
    pub finished: bool,
}

/// Wall time spent in each stage of the loop since the driver started (or
/// since [`Driver::reset_stage_times`]), seconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StageTimes {
    /// Advancing SUMO and reading the step's vehicles.
    pub sumo_s: f64,
    /// Tracks from the observation, and the behaviours' injections.
    pub observe_s: f64,
    /// The scene: agents' histories and the lanes near them.
    pub features_s: f64,
    /// The predictor (its own feature encoding included).
    pub predict_s: f64,
    /// Scoring matured predictions.
    pub score_s: f64,
    /// The ego's metrics and planner.
    pub ego_s: f64,
    /// Writing the recording.
    pub record_s: f64,
    pub steps: u64,
}

/// The time since `t` was spent recording inside a stage that its caller
/// times as a whole (`stage_s`): it counts as recording, not as that stage.
fn recorded(stage_s: &mut f64, record_s: &mut f64, t: Instant) {
    let dt = t.elapsed().as_secs_f64();
    *record_s += dt;
    *stage_s -= dt;
}

/// The accumulator under `key`, made when missing (without allocating a key
/// for the ones that exist); always `Some`.
fn entry<'a>(
    map: &'a mut BTreeMap<String, MetricsAccumulator>,
    key: &str,
) -> Option<&'a mut MetricsAccumulator> {
    if !map.contains_key(key) {
        map.insert(key.to_owned(), MetricsAccumulator::default());
    }
    map.get_mut(key)
}

/// Adds the time since `t` to `acc` and restarts `t`.
fn lap(acc: &mut f64, t: &mut Instant) {
    let now = Instant::now();
    *acc += (now - *t).as_secs_f64();
    *t = now;
}

/// The run summary (DESIGN.md's keys).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub scenario: String,
    pub seed: u64,
    pub predictor: String,
    /// What predicted: name, weights file and SHA-256, preset, parameters,
    /// trained or not (absent for `--predictor none`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub predictor_info: Option<PredictorInfo>,
    /// False when the run was cut short.
    pub complete: bool,
    pub steps: u64,
    pub sim_time_s: f64,
    pub wall_s: f64,
    pub agents_seen: usize,
    pub scored: usize,
    pub metrics: MetricsSummary,
    pub by_behaviour: BTreeMap<String, MetricsSummary>,
    /// The same per class of the scored agents, as AV2 names them
    /// (`vehicle`, `bus`, `motorcyclist`, `cyclist`, `pedestrian`).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub by_class: BTreeMap<String, MetricsSummary>,
    /// The same per trajectory type of what the agents then did (WOMD's:
    /// `stationary`, `straight`, `left_turn`, ...;
    /// [`destine_predictor::trajectory_type`]).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub by_trajectory_type: BTreeMap<String, MetricsSummary>,
    /// The same per [`coverage_key`]: `full`, `short_history`, `leaves_early`.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub by_coverage: BTreeMap<String, MetricsSummary>,
    /// Why the run was cut short.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Per injected behaviour: seconds until the agent's predictions again
    /// had K = 6 minFDE under 2 m (absent when nothing was injected).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub recovery: BTreeMap<String, RecoveryStats>,
    /// The ego's episodes and metrics (absent when the run has no ego).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ego: Option<EgoReport>,
    /// The agent kinds left out of the predictor's scene
    /// ([`DriverOptions::hidden_kinds`]; absent when none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub hidden: Vec<String>,
    /// Warnings about the behaviour schedule (targets that never appeared,
    /// start times the run never reached), also in the recording's events.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
    /// The exact accumulators behind `metrics` and `by_behaviour`, for
    /// merging runs and shards (not part of the summary JSON).
    #[serde(skip)]
    pub accumulators: Accumulators,
}

/// The recovery latency of one behaviour's injections: from the injection
/// to the first prediction of the agent with K = 6 minFDE under 2 m that
/// follows one at or over 2 m (a behaviour whose manoeuvre comes later, such
/// as a U-turn at the next junction, is timed through the manoeuvre).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RecoveryStats {
    pub injections: usize,
    /// Injections after which some prediction of the agent missed (>= 2 m).
    pub perturbed: usize,
    /// Perturbed injections whose agent's predictions came back under 2 m.
    pub recovered: usize,
    pub mean_s: Option<f64>,
    pub p50_s: Option<f64>,
    pub p90_s: Option<f64>,
    pub max_s: Option<f64>,
    /// Every latency, seconds, sorted.
    pub latencies_s: Vec<f64>,
}

impl RecoveryStats {
    fn from_latencies(injections: usize, perturbed: usize, mut l: Vec<f64>) -> Self {
        l.sort_by(f64::total_cmp);
        let q = |p: f64| -> Option<f64> {
            if l.is_empty() {
                return None;
            }
            let i = ((l.len() - 1) as f64 * p).round() as usize;
            l.get(i).copied()
        };
        RecoveryStats {
            injections,
            perturbed,
            recovered: l.len(),
            mean_s: (!l.is_empty()).then(|| l.iter().sum::<f64>() / l.len() as f64),
            p50_s: q(0.5),
            p90_s: q(0.9),
            max_s: l.last().copied(),
            latencies_s: l,
        }
    }
}

/// One injection being watched for recovery.
#[derive(Debug, Clone)]
struct Watch {
    agent: String,
    behaviour: String,
    started_s: f64,
    /// A prediction made after the injection missed.
    perturbed: bool,
    latency_s: Option<f64>,
}

/// Metric accumulators of a run: overall and per behaviour.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Accumulators {
    pub overall: MetricsAccumulator,
    pub by_behaviour: BTreeMap<String, MetricsAccumulator>,
    #[serde(default)]
    pub by_class: BTreeMap<String, MetricsAccumulator>,
    #[serde(default)]
    pub by_trajectory_type: BTreeMap<String, MetricsAccumulator>,
    #[serde(default)]
    pub by_coverage: BTreeMap<String, MetricsAccumulator>,
}

impl Accumulators {
    pub fn merge(&mut self, other: &Accumulators) {
        self.overall.merge(&other.overall);
        for (k, v) in &other.by_behaviour {
            self.by_behaviour.entry(k.clone()).or_default().merge(v);
        }
        for (k, v) in &other.by_class {
            self.by_class.entry(k.clone()).or_default().merge(v);
        }
        for (k, v) in &other.by_trajectory_type {
            self.by_trajectory_type
                .entry(k.clone())
                .or_default()
                .merge(v);
        }
        for (k, v) in &other.by_coverage {
            self.by_coverage.entry(k.clone()).or_default().merge(v);
        }
    }

    /// `by_class` as summaries.
    pub fn by_class_summary(&self) -> BTreeMap<String, MetricsSummary> {
        summaries(&self.by_class)
    }

    /// `by_behaviour` as summaries.
    pub fn by_behaviour_summary(&self) -> BTreeMap<String, MetricsSummary> {
        summaries(&self.by_behaviour)
    }

    /// `by_trajectory_type` as summaries.
    pub fn by_trajectory_type_summary(&self) -> BTreeMap<String, MetricsSummary> {
        summaries(&self.by_trajectory_type)
    }

    /// `by_coverage` as summaries.
    pub fn by_coverage_summary(&self) -> BTreeMap<String, MetricsSummary> {
        summaries(&self.by_coverage)
    }
}

/// Each accumulator of `by` as its summary.
fn summaries(by: &BTreeMap<String, MetricsAccumulator>) -> BTreeMap<String, MetricsSummary> {
    by.iter().map(|(k, v)| (k.clone(), v.summary())).collect()
}

/// The closed loop over one SUMO run.
pub struct Driver<'a> {
    sumo: Box<dyn Backend>,
    map: RoadMap,
    predictor: Option<&'a dyn Predictor>,
    predictor_info: Option<PredictorInfo>,
    recorder: Option<Recorder>,
    opts: DriverOptions,
    scenario: String,
    seed: u64,
    started: Instant,
    step: u64,
    time_s: f64,
    tracks: BTreeMap<String, AgentTrack>,
    /// Agents that left, with the step they left at; their tracks stay
    /// until their last prediction matured.
    gone: BTreeMap<String, u64>,
    pending: VecDeque<Pending>,
    /// The behaviour acting on an agent now (absent: none).
    behaviours: BTreeMap<String, String>,
    engine: BehaviourEngine,
    /// The schedule as given (file order: behaviour `i` is `schedule[i - 1]`).
    schedule: Vec<BehaviourSpec>,
    /// The schedule was checked against SUMO's end time.
    schedule_checked: bool,
    /// Warnings so far (stderr, events, and the summary).
    warnings: Vec<String>,
    /// Injections seen so far, for the recovery latency.
    watches: Vec<Watch>,
    overall: MetricsAccumulator,
    by_behaviour: BTreeMap<String, MetricsAccumulator>,
    by_class: BTreeMap<String, MetricsAccumulator>,
    by_trajectory_type: BTreeMap<String, MetricsAccumulator>,
    by_coverage: BTreeMap<String, MetricsAccumulator>,
    agents_seen: BTreeSet<String>,
    warned: BTreeSet<String>,
    scored: usize,
    /// The ego and its planner (absent: no ego).
    ego: Option<EgoController>,
    times: StageTimes,
}

impl std::fmt::Debug for Driver<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Driver")
            .field("scenario", &self.scenario)
            .field("step", &self.step)
            .finish()
    }
}

impl<'a> Driver<'a> {
    /// A loop over a running SUMO. `predictor: None` runs without
    /// predicting (for timing).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        sumo: Box<dyn Backend>,
        map: RoadMap,
        predictor: Option<&'a dyn Predictor>,
        recorder: Option<Recorder>,
        opts: DriverOptions,
        scenario: &str,
        seed: u64,
    ) -> Result<Self, DriverError> {
        if let Some(rec) = &recorder {
            let lanes: Vec<Vec<[f64; 2]>> =
                map.lanes().iter().map(|l| l.centerline.clone()).collect();
            rec.log_map(&lanes, &map.drivable_polygons())?;
        }
        Ok(Driver {
            sumo,
            map,
            predictor,
            predictor_info: predictor.map(|p| p.info()),
            recorder,
            opts,
            scenario: scenario.to_string(),
            seed,
            started: Instant::now(),
            step: 0,
            time_s: 0.0,
            tracks: BTreeMap::new(),
            gone: BTreeMap::new(),
            pending: VecDeque::new(),
            behaviours: BTreeMap::new(),
            engine: BehaviourEngine::default(),
            schedule: Vec::new(),
            schedule_checked: false,
            warnings: Vec::new(),
            watches: Vec::new(),
            overall: MetricsAccumulator::new(),
            by_behaviour: BTreeMap::new(),
            by_class: BTreeMap::new(),
            by_trajectory_type: BTreeMap::new(),
            by_coverage: BTreeMap::new(),
            agents_seen: BTreeSet::new(),
            warned: BTreeSet::new(),
            scored: 0,
            ego: None,
            times: StageTimes::default(),
        })
    }

    /// Drive an ego in this run (see [`crate::ego::controller`]). SUMO must
    /// run with collision detection (see [`crate::sumo::EGO_SUMO_ARGS`]).
    pub fn set_ego(&mut self, cfg: EgoConfig) {
        self.ego = Some(EgoController::new(cfg, &self.map));
    }

    /// The running SUMO (for behaviour injections through TraCI).
    pub fn sumo(&mut self) -> &mut dyn Backend {
        self.sumo.as_mut()
    }

    /// Simulation time after the last step, seconds.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Wall time per stage so far.
    pub fn stage_times(&self) -> StageTimes {
        self.times
    }

    /// Count stage times from now on (after a warm-up).
    pub fn reset_stage_times(&mut self) {
        self.times = StageTimes::default();
    }

    /// Say what predicts, when the caller knows more than the predictor
    /// itself (its weights file and hash).
    pub fn set_predictor_info(&mut self, info: PredictorInfo) {
        self.predictor_info = Some(info);
    }

    /// Inject these behaviours during the run.
    /// At the first step, a behaviour whose `start_s` is after SUMO's end
    /// time is warned about; at the end of the run, one whose `ids` never
    /// appeared or whose `start_s` never came.
    pub fn set_schedule(&mut self, schedule: Vec<BehaviourSpec>) {
        self.engine = BehaviourEngine::new(schedule.clone());
        self.schedule = schedule;
        self.schedule_checked = false;
    }

    /// The warnings so far.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// Warn on stderr (naming the run) and in the recording's events.
    fn warn(&mut self, text: String) -> Result<(), DriverError> {
        eprintln!("warning: {}: {text}", self.run_name());
        self.event(&text, "WARN")?;
        self.warnings.push(text);
        Ok(())
    }

    /// `<scenario> seed <seed>, predictor <name>`, for messages.
    fn run_name(&self) -> String {
        format!(
            "{} seed {}, predictor {}",
            self.scenario,
            self.seed,
            self.predictor.map_or("none", |p| p.name())
        )
    }

    /// Warn about the behaviours that start after SUMO's end time (`--end`;
    /// none when SUMO runs without one).
    fn check_schedule(&mut self) -> Result<(), DriverError> {
        self.schedule_checked = true;
        if self.schedule.is_empty() {
            return Ok(());
        }
        let end_s = match self.sumo.end_time_s() {
            Ok(t) => t,
            Err(e) => return Err(DriverError::Sumo(self.sumo.explain(e))),
        };
        if end_s < 0.0 {
            return Ok(());
        }
        let late: Vec<String> = self
            .schedule
            .iter()
            .enumerate()
            .filter(|(_, b)| b.start_s > end_s)
            .map(|(i, b)| {
                format!(
                    "behaviour {} ({}): start_s {} is after the run's end at {end_s} s; it never acts",
                    i + 1,
                    b.kind.name(),
                    b.start_s
                )
            })
            .collect();
        for text in late {
            self.warn(text)?;
        }
        Ok(())
    }

    /// The warnings due at the end of the run: behaviours whose `ids` never
    /// appeared, or whose `start_s` the run never reached (unless already
    /// warned about at the start).
    fn end_warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        for (i, b) in self.schedule.iter().enumerate() {
            let n = i + 1;
            let name = b.kind.name();
            let missing: Vec<&str> = b
                .targets
                .ids
                .iter()
                .filter(|id| !self.agents_seen.contains(*id))
                .map(String::as_str)
                .collect();
            if !missing.is_empty() {
                out.push(format!(
                    "behaviour {n} ({name}): ids {} never appeared in the run (to {:.1} s)",
                    missing.join(", "),
                    self.time_s
                ));
            }
            let prefix = format!("behaviour {n} ({name}): start_s ");
            let warned = self.warnings.iter().any(|w| w.starts_with(&prefix));
            if b.start_s > self.time_s && !warned {
                out.push(format!(
                    "{prefix}{} never came: the run ended at {:.1} s",
                    b.start_s, self.time_s
                ));
            }
        }
        out
    }

    /// Log the static `run` info (JSON) to the recording.
    pub fn log_run_info(&self, json: &serde_json::Value) -> Result<(), DriverError> {
        if let Some(rec) = &self.recorder {
            rec.log_json_static("run", &json.to_string())?;
        }
        Ok(())
    }

    /// Log a line to the recording's `events` (and nowhere else).
    pub fn event(&self, text: &str, level: &str) -> Result<(), DriverError> {
        if let Some(rec) = &self.recorder {
            rec.log_event(text, level)?;
        }
        Ok(())
    }

    /// One step of the loop: advance SUMO, observe, predict, score, record.
    pub fn step(&mut self) -> Result<StepReport, DriverError> {
        let mut t = Instant::now();
        let obs = self.sumo.step()?;
        lap(&mut self.times.sumo_s, &mut t);
        self.step += 1;
        self.times.steps += 1;
        self.time_s = obs.time_s;
        if let Some(rec) = &self.recorder {
            rec.set_step(self.step, self.time_s)?;
        }
        lap(&mut self.times.record_s, &mut t);
        self.observe(&obs)?;
        if !self.schedule_checked {
            self.check_schedule()?;
        }
        self.inject(&obs)?;
        lap(&mut self.times.observe_s, &mut t);
        let predicted = if self.step.is_multiple_of(self.opts.predict_every.max(1))
            && self.time_s >= self.opts.warmup_s
        {
            self.predict()?
        } else {
            0
        };
        t = Instant::now();
        let matured = self.score_matured()?;
        lap(&mut self.times.score_s, &mut t);
        self.drive_ego(&obs)?;
        lap(&mut self.times.ego_s, &mut t);
        Ok(StepReport {
            step: self.step,
            time_s: self.time_s,
            agents: self.tracks.len() - self.gone.len(),
            predicted,
            matured,
            finished: obs.min_expected_vehicles == 0,
        })
    }

    /// The ego's step: episodes, metrics, and the planner's speed command.
    fn drive_ego(&mut self, obs: &StepObservation) -> Result<(), DriverError> {
        let Some(ego) = self.ego.as_mut() else {
            return Ok(());
        };
        let mut ctx = EgoContext {
            step: self.step,
            time_s: self.time_s,
            dt_s: 0.1,
            warmup_s: self.opts.warmup_s,
            obs,
            map: &self.map,
            sim: self.sumo.as_mut(),
            behaviours: &self.behaviours,
        };
        let out = match ego.step(&mut ctx) {
            Ok(out) => out,
            Err(e) if e.is_fatal() => return Err(DriverError::Sumo(self.sumo.explain(e))),
            Err(e) => {
                let text = format!("ego: {e}");
                if self.warned.insert(text.clone()) {
                    self.event(&text, "WARN")?;
                }
                EgoStepOutput::default()
            }
        };
        for (text, level) in &out.events {
            self.event(text, level)?;
        }
        if let Some(rec) = &self.recorder {
            rec.log_ego(&out)?;
        }
        Ok(())
    }

    /// Update the tracks from one step's observation and draw the agents.
    fn observe(&mut self, obs: &StepObservation) -> Result<(), DriverError> {
        for id in &obs.teleporting {
            // A teleport jumps; what was predicted across it is meaningless.
            self.tracks.remove(id);
            self.pending.retain(|p| p.prediction.id != *id);
            self.event(&format!("{id}: teleported; its track restarts"), "WARN")?;
        }
        for (id, reason) in &obs.unreadable {
            if self.warned.insert(format!("unreadable {id}")) {
                self.event(&format!("{id}: not readable from SUMO: {reason}"), "WARN")?;
            }
        }
        for (id, reason) in &obs.persons_unreadable {
            if self.warned.insert(format!("unreadable person {id}")) {
                self.event(
                    &format!("person {id}: not readable from SUMO: {reason}"),
                    "WARN",
                )?;
            }
        }
        let samples = obs.vehicles.iter().map(|s| (s, observe(s)));
        let persons = obs.persons.iter().map(|s| (s, observe_person(s)));
        for (sample, observed) in samples.chain(persons) {
            let o = match observed {
                Ok(o) => o,
                Err(e) => {
                    if self.warned.insert(format!("bad {}", sample.id)) {
                        self.event(&format!("skipped: {e}"), "WARN")?;
                    }
                    continue;
                }
            };
            self.agents_seen.insert(o.id.clone());
            match self.tracks.get_mut(&o.id) {
                Some(t) => t.push(self.step, o.state),
                None => {
                    self.tracks
                        .insert(o.id.clone(), AgentTrack::new(&o, self.step, TRACK_CAPACITY));
                }
            }
            self.gone.remove(&o.id);
            if let Some(rec) = &self.recorder {
                let t = Instant::now();
                rec.log_agent(&o.id, o.kind, &o.state, o.length_m, o.width_m)?;
                recorded(&mut self.times.observe_s, &mut self.times.record_s, t);
            }
        }
        let arrived = obs.arrived.iter().cloned();
        let persons_arrived = obs.persons_arrived.iter().map(|p| person_agent_id(p));
        for id in arrived.chain(persons_arrived) {
            if self.tracks.contains_key(&id) {
                self.gone.insert(id.clone(), self.step);
            }
            self.behaviours.remove(&id);
        }
        // Forget agents that left once nothing of theirs can mature any more.
        let horizon = T_PRED as u64;
        let done: Vec<String> = self
            .gone
            .iter()
            .filter(|(_, &left)| self.step > left + horizon)
            .map(|(id, _)| id.clone())
            .collect();
        for id in done {
            self.gone.remove(&id);
            self.tracks.remove(&id);
        }
        Ok(())
    }

    /// Advance the behaviour schedule and tag the agents it acts on.
    fn inject(&mut self, obs: &StepObservation) -> Result<(), DriverError> {
        if self.engine.is_idle() {
            return Ok(());
        }
        let ego_id = self.ego.as_ref().and_then(|e| e.active_id());
        let ego = ego_id.and_then(|id| {
            let t = self.tracks.get(id)?.current()?;
            Some(EgoAt {
                id,
                xy: [t.x_m, t.y_m],
            })
        });
        let events = match self.engine.update(
            self.time_s,
            &obs.vehicles,
            &obs.persons,
            self.sumo.as_mut(),
            ego,
        ) {
            Ok(ev) => ev,
            Err(BehaviourError::Traci(e)) if e.is_fatal() => {
                return Err(DriverError::Sumo(self.sumo.explain(e)))
            }
            Err(e) => return Err(e.into()),
        };
        for e in &events {
            let who = if e.vehicle.is_empty() {
                String::new()
            } else {
                format!("{}: ", e.vehicle)
            };
            self.event(&format!("{who}{}", e.text), "INFO")?;
        }
        for inj in &self.engine.injections()[self.watches.len()..] {
            self.watches.push(Watch {
                agent: inj.agent_id(),
                behaviour: inj.name().to_string(),
                started_s: inj.started_s,
                perturbed: false,
                latency_s: None,
            });
        }
        self.behaviours = self
            .engine
            .acting()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect();
        // A prediction whose horizon an injection falls into is tagged too.
        for p in self.pending.iter_mut() {
            if p.behaviour == NO_BEHAVIOUR {
                if let Some(b) = self.behaviours.get(&p.prediction.id) {
                    p.behaviour = b.clone();
                }
            }
        }
        Ok(())
    }

    /// The scene of every agent present now with enough history, with the
    /// lanes near them.
    pub fn scene(&self) -> Scene {
        self.scene_with(true)
    }

    /// [`Driver::scene`] with each lane's signal state now (SUMO asked once
    /// per traffic light).
    pub fn scene_with_signals(&mut self) -> Result<Scene, DriverError> {
        let mut scene = self.scene_with(true);
        self.fill_signals(&mut scene)?;
        Ok(scene)
    }

    /// Sets [`SceneLane::signal`] of every lane of `scene` that a traffic
    /// light controls.
    fn fill_signals(&mut self, scene: &mut Scene) -> Result<(), DriverError> {
        let mut states: BTreeMap<String, Option<String>> = BTreeMap::new();
        for sl in &mut scene.lanes {
            let Some(lane) = self.map.lane(&sl.id) else {
                continue;
            };
            let Some(link) = lane.signal_link() else {
                continue;
            };
            if !states.contains_key(&link.tls) {
                let state = match self.sumo.tls_state(&link.tls) {
                    Ok(s) => Some(s),
                    Err(e) if e.is_fatal() => return Err(DriverError::Sumo(self.sumo.explain(e))),
                    Err(_) => None,
                };
                states.insert(link.tls.clone(), state);
            }
            let signal = lane.signal_state(|tls| states.get(tls).and_then(|s| s.as_deref()));
            if let Some(state) = signal {
                // The map's shared lane stays as it is; this scene gets the
                // map's shared copy of it in this state.
                if let Some(copy) = self.map.signalled_scene_lane(&sl.id, state) {
                    *sl = Arc::clone(copy);
                }
            }
        }
        Ok(())
    }

    /// [`Driver::scene`], without lanes unless `lanes`.
    fn scene_with(&self, lanes: bool) -> Scene {
        let mut agents = Vec::new();
        for (id, t) in &self.tracks {
            if self.gone.contains_key(id)
                || t.last_step != self.step
                || self.opts.hidden_kinds.contains(&t.kind)
            {
                continue;
            }
            let history = t.history(T_OBS);
            if history.iter().filter(|s| s.valid).count() < self.opts.min_history_steps {
                continue;
            }
            agents.push(SceneAgent {
                id: id.clone(),
                kind: t.kind,
                length_m: t.length_m,
                width_m: t.width_m,
                history,
            });
        }
        // Lanes near any agent, each once, in first-seen order (the agents'
        // searches side by side on the compute threads).
        let mut seen = vec![false; if lanes { self.map.lanes().len() } else { 0 }];
        let mut picked: Vec<usize> = Vec::new();
        let near_each: Vec<Vec<usize>> = if lanes {
            use rayon::prelude::*;
            let (map, radius_m) = (&self.map, self.opts.lane_radius_m);
            agents
                .par_iter()
                .map(|a| {
                    a.history.last().map_or_else(Vec::new, |s| {
                        map.lane_indices_within([s.x_m, s.y_m], radius_m)
                    })
                })
                .collect()
        } else {
            Vec::new()
        };
        for i in near_each.into_iter().flatten() {
            if seen.get(i).is_some_and(|&was| !was) {
                seen[i] = true;
                picked.push(i);
            }
        }
        // Then the lanes those name in their topology (successors,
        // predecessors, side neighbours), so that a lane's topology features
        // are the map's and not cut where the scene ends, as in a harvested
        // archive, which covers every agent's whole window. They lie beyond
        // every agent's lane radius, so no agent gets them as lane vectors.
        for n in 0..picked.len() {
            for j in self.map.linked_lane_indices(picked[n]) {
                if seen.get(j).is_some_and(|&was| !was) {
                    seen[j] = true;
                    picked.push(j);
                }
            }
        }
        let scene_lanes: Vec<Arc<SceneLane>> = picked
            .into_iter()
            .filter_map(|i| self.map.scene_lane(i).cloned())
            .collect();
        Scene {
            time_s: self.time_s,
            agents,
            lanes: scene_lanes,
        }
    }

    /// Predict every agent of the scene and keep the predictions.
    fn predict(&mut self) -> Result<usize, DriverError> {
        let Some(predictor) = self.predictor else {
            return Ok(0);
        };
        let mut t = Instant::now();
        let mut scene = self.scene_with(predictor.uses_lanes());
        if predictor.uses_signals() {
            self.fill_signals(&mut scene)?;
        }
        lap(&mut self.times.features_s, &mut t);
        if scene.agents.is_empty() {
            if let Some(rec) = &self.recorder {
                rec.log_predictions(std::iter::empty())?;
            }
            return Ok(0);
        }
        let predicted = predictor.predict(&scene);
        lap(&mut self.times.predict_s, &mut t);
        let prediction = match predicted {
            Ok(p) => p,
            Err(e) => {
                self.event(
                    &format!("{}: prediction failed: {e}", predictor.name()),
                    "ERROR",
                )?;
                return Ok(0);
            }
        };
        let mut n = 0;
        for (agent, pred) in scene.agents.iter().zip(prediction.agents) {
            let finite = pred
                .modes
                .iter()
                .flatten()
                .all(|p| p[0].is_finite() && p[1].is_finite());
            if pred.id != agent.id || pred.modes.is_empty() || !finite {
                if self.warned.insert(format!("pred {}", agent.id)) {
                    self.event(
                        &format!(
                            "{}: unusable prediction (non-finite or misordered); skipped",
                            agent.id
                        ),
                        "WARN",
                    )?;
                }
                continue;
            }
            let behaviour = self
                .behaviours
                .get(&agent.id)
                .cloned()
                .unwrap_or_else(|| NO_BEHAVIOUR.to_string());
            self.pending.push_back(Pending {
                made_step: self.step,
                made_time_s: self.time_s,
                behaviour,
                observed_steps: agent.history.iter().filter(|s| s.valid).count(),
                prediction: pred,
            });
            n += 1;
        }
        let made = self.pending.len() - n;
        if let Some(ego) = self.ego.as_mut() {
            ego.keep_predictions(self.step, self.pending.range(made..).map(|p| &p.prediction));
        }
        lap(&mut self.times.score_s, &mut t);
        if let Some(rec) = &self.recorder {
            rec.log_predictions(self.pending.range(made..).map(|p| &p.prediction))?;
        }
        lap(&mut self.times.record_s, &mut t);
        Ok(n)
    }

    /// Score every prediction whose horizon has been realized.
    fn score_matured(&mut self) -> Result<usize, DriverError> {
        use destine_predictor::metrics::{prediction_diversity, score_k1_k6};
        use rayon::prelude::*;
        let horizon = T_PRED as u64;
        // The matured predictions with their realized states, in order.
        let mut due: Vec<Due> = Vec::new();
        while self
            .pending
            .front()
            .is_some_and(|p| p.made_step + horizon <= self.step)
        {
            let Some(p) = self.pending.pop_front() else {
                break;
            };
            let Some(track) = self.tracks.get(&p.prediction.id) else {
                continue; // teleported: its track restarted
            };
            // `[T, 2]` realized positions and `[T]` their validity.
            let mut end = None;
            let (xy, valid): (Vec<[f64; 2]>, Vec<bool>) = (p.made_step + 1..=p.made_step + horizon)
                .map(|s| match track.state_at(s) {
                    Some(st) if st.valid => {
                        end = Some(st);
                        ([st.x_m, st.y_m], true)
                    }
                    _ => ([0.0, 0.0], false),
                })
                .unzip();
            let start = track.state_at(p.made_step).filter(|s| s.valid);
            let motion = start.zip(end).map(|(a, b)| classify_ends(&a, &b));
            if valid.contains(&true) {
                due.push((p, (xy, valid), track.kind, motion));
            }
        }
        // Scored side by side when there is enough of it (the on-road
        // queries are most of it), then added in order, so the sums are the
        // same as one by one.
        let map = &self.map;
        let score = |(p, (xy, valid), kind, _): &Due| {
            // People are scored off-road against the walkable area.
            let on_road = |xy: [f64; 2]| {
                if *kind == AgentKind::Pedestrian {
                    map.is_walkable(xy)
                } else {
                    map.is_drivable(xy)
                }
            };
            let (k1, k6) = score_k1_k6(&p.prediction, xy, valid, Some(&on_road));
            (k1, k6, prediction_diversity(&p.prediction))
        };
        let paths: usize = due.iter().map(|d| d.0.prediction.modes.len()).sum();
        let scores: Vec<_> = if paths >= PARALLEL_SCORING_MIN_PATHS {
            due.par_iter().map(score).collect()
        } else {
            due.iter().map(score).collect()
        };
        let mut n = 0;
        for ((p, (_, valid), kind, motion), (k1, k6, diversity_m)) in due.into_iter().zip(scores) {
            self.overall.add_scores(&k1, &k6);
            self.overall.diversity_m.add(diversity_m);
            let class = destine_predictor::dataset::object_type_from_agent_kind(kind);
            for acc in [
                entry(&mut self.by_behaviour, &p.behaviour),
                entry(&mut self.by_class, class.as_str()),
                motion.and_then(|m| entry(&mut self.by_trajectory_type, m.as_str())),
                entry(
                    &mut self.by_coverage,
                    coverage_key(p.observed_steps, &valid),
                ),
            ]
            .into_iter()
            .flatten()
            {
                acc.add_scores(&k1, &k6);
                acc.diversity_m.add(diversity_m);
            }
            self.scored += 1;
            n += 1;
            if let Some(fde) = k6.min_fde_m.get() {
                for w in self.watches.iter_mut().filter(|w| {
                    w.latency_s.is_none()
                        && w.agent == p.prediction.id
                        && p.made_time_s >= w.started_s
                }) {
                    if fde >= destine_predictor::metrics::MISS_THRESHOLD_M {
                        w.perturbed = true;
                    } else if w.perturbed {
                        w.latency_s = Some(p.made_time_s - w.started_s);
                    }
                }
            }
            if let Some(rec) = &self.recorder {
                let t = Instant::now();
                rec.log_score(ScoreRow {
                    agent: p.prediction.id,
                    made_step: p.made_step,
                    made_time_s: p.made_time_s,
                    matured_step: self.step,
                    matured_time_s: self.time_s,
                    behaviour: p.behaviour,
                    k1,
                    k6,
                    diversity_m,
                })?;
                recorded(&mut self.times.score_s, &mut self.times.record_s, t);
            }
        }
        if n > 0 {
            if let Some(rec) = &self.recorder {
                let t = Instant::now();
                rec.log_metrics(&self.overall.summary())?;
                recorded(&mut self.times.score_s, &mut self.times.record_s, t);
            }
        }
        Ok(n)
    }

    /// End the run: close SUMO (if still alive), write the summary into the
    /// recording and flush it. `error` marks a run that was cut short.
    pub fn finish(self, error: Option<String>) -> (RunSummary, Result<(), DriverError>) {
        let end_warnings = self.end_warnings();
        let run_name = self.run_name();
        for w in &end_warnings {
            eprintln!("warning: {run_name}: {w}");
        }
        let Driver {
            sumo,
            predictor,
            predictor_info,
            recorder,
            scenario,
            seed,
            started,
            step,
            time_s,
            overall,
            by_behaviour,
            by_class,
            by_trajectory_type,
            by_coverage,
            agents_seen,
            scored,
            watches,
            mut warnings,
            ego,
            opts,
            ..
        } = self;
        let mut by_name: BTreeMap<String, (usize, usize, Vec<f64>)> = BTreeMap::new();
        for w in watches {
            let e = by_name.entry(w.behaviour).or_default();
            e.0 += 1;
            e.1 += usize::from(w.perturbed);
            e.2.extend(w.latency_s);
        }
        let recovery = by_name
            .into_iter()
            .map(|(k, (n, p, l))| (k, RecoveryStats::from_latencies(n, p, l)))
            .collect();
        let close_err = if error.is_none() {
            sumo.close().err()
        } else {
            drop(sumo);
            None
        };
        let error = error.or_else(|| close_err.map(|e| format!("closing sumo: {e}")));
        let summary = RunSummary {
            scenario,
            seed,
            predictor: predictor.map_or_else(|| "none".to_string(), |p| p.name().to_string()),
            predictor_info,
            complete: error.is_none(),
            steps: step,
            sim_time_s: time_s,
            wall_s: started.elapsed().as_secs_f64(),
            agents_seen: agents_seen.len(),
            scored,
            metrics: overall.summary(),
            by_behaviour: summaries(&by_behaviour),
            by_class: summaries(&by_class),
            by_trajectory_type: summaries(&by_trajectory_type),
            by_coverage: summaries(&by_coverage),
            error,
            recovery,
            ego: ego.map(|e| e.report()),
            hidden: opts
                .hidden_kinds
                .iter()
                .map(|k| k.as_str().to_owned())
                .collect(),
            warnings: {
                warnings.extend(end_warnings.iter().cloned());
                warnings
            },
            accumulators: Accumulators {
                overall,
                by_behaviour,
                by_class,
                by_trajectory_type,
                by_coverage,
            },
        };
        let mut result = Ok(());
        if let Some(rec) = recorder {
            let written = (|| -> Result<(), DriverError> {
                for w in &end_warnings {
                    rec.log_event(w, "WARN")?;
                }
                if let Some(e) = &summary.error {
                    rec.log_event(&format!("run cut short: {e}"), "ERROR")?;
                }
                let json = serde_json::to_string_pretty(&summary)
                    .map_err(|e| RecordError::Log(format!("summary: {e}")))?;
                rec.log_json_static("summary", &json)?;
                rec.flush()?;
                Ok(())
            })();
            result = written;
        }
        (summary, result)
    }
}
