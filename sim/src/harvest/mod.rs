//! SUMO runs -> an Argoverse 2 motion-forecasting dataset.
//!
//! [`harvest_suite`] runs every run of a suite (SUMO with the run's seed, for
//! its `duration_s`), and cuts the simulated traffic after the warm-up into
//! windows of `obs_steps` observed + `pred_steps` future steps at 10 Hz, one
//! window starting every `stride_s` seconds (windows may overlap). Each window
//! becomes one scenario folder of the AV2 layout:
//!
//! ```text
//! out/<scenario_id>/scenario_<scenario_id>.parquet
//! out/<scenario_id>/log_map_archive_<scenario_id>.json
//! ```
//!
//! # What a window holds
//!
//! - **Scenario id**: `<run id>_<first step>`, e.g. `grid4_s42_0000201`: the
//!   suite run's id (scenario name and seed) and the 1-based simulation step of
//!   the window's timestep 0 (zero-padded to 7 digits), so ids are unique per
//!   run and sort in time order.
//! - **Tracks**: every vehicle seen in the window, with a row for each timestep
//!   it was on the network (its footprint centre, heading, velocity along the
//!   heading). `observed` is `timestep < obs_steps`.
//! - **Categories** (AV2's codes): *scored* (2): present at every timestep of
//!   the window and moved more than `min_scored_displacement_m` between the
//!   first and last; *focal* (3): of the scored tracks the one with the longest
//!   path over the window (ties: the smaller track id); *unscored* (1): any
//!   other track present at the last observed timestep; *fragment* (0): the
//!   rest (tracks that appear only later or leave before t = 0). A window
//!   without a scored track is skipped (and counted).
//! - **Metadata**: `city` is the scenario name, `map_id` a hash of it,
//!   `slice_id` the run id; timestamps are the simulation time in ns.
//! - **Map archive**: the lane segments whose centre line comes within
//!   `map_radius_m` of any agent position of the window (sampled every
//!   0.5 s), with id = the lane's index in the network file
//!   ([`av2_lane_id`]). Boundaries are the centre line offset by half the
//!   lane width ([`Av2LaneSegment::from_centerline`], stored to the
//!   millimetre; the centre line is the network's, as it is); successors and
//!   predecessors come from the network's connections; left / right
//!   neighbours are the lanes of the same edge with index + 1 / - 1 (SUMO
//!   numbers lanes from the right); `is_intersection` marks junction-internal
//!   lanes; the lane type is `BUS` / `BIKE` for lanes only buses / bicycles
//!   may use, else `VEHICLE`. Neighbour and successor ids may name lanes
//!   outside the archive (as in real AV2 archives). Drivable areas are the
//!   selected lanes' outlines and the outlines of the junctions near the
//!   agents; pedestrian crossings are the network's `crossing` lanes near the
//!   agents (edges = the lane's two boundaries). Lanes only pedestrians use
//!   are not lane segments.
//!
//! Everything is deterministic for a seed: the same suite harvests to the
//! same bytes.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use destine_predictor::dataset::{
    object_type_from_agent_kind, write_scenario, Av2Map, Av2Scenario, Av2Track, Av2TrackCategory,
    DatasetError,
};
use destine_predictor::{AgentKind, AgentState, DT_S};
use serde::Serialize;

use crate::net::{NetError, RoadMap};
use crate::observe::{observe, observe_person};

mod map_catalog;
use crate::scenario::{Suite, SuiteRun};
use crate::sumo::{find_sumo, SumoError, SumoInstall, SumoOptions};
use map_catalog::MapCatalog;

/// What went wrong harvesting. Every variant names the run or the file.
#[derive(Debug, thiserror::Error)]
pub enum HarvestError {
    #[error("invalid harvest options: {0}")]
    Config(String),
    #[error("{0}")]
    FindSumo(Box<SumoError>),
    #[error("run {run}: {source}")]
    Sumo { run: String, source: Box<SumoError> },
    #[error("run {run}: {source}")]
    Scenario {
        run: String,
        source: Box<crate::scenario::ScenarioError>,
    },
    #[error("run {run}: {source}")]
    Net { run: String, source: Box<NetError> },
    #[error("run {run}: {source}")]
    Dataset {
        run: String,
        source: Box<DatasetError>,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("a harvest worker panicked")]
    WorkerPanicked,
    #[error("run {run}: {message}")]
    Child { run: String, message: String },
    /// Some runs did not finish; the summary (marked incomplete) says what
    /// was harvested, and the windows written stay.
    #[error("{} of {} runs of the harvest did not finish:\n  {}", .0.runs.iter().filter(|r| !r.complete).count(), .0.runs.len(), .0.failures())]
    Incomplete(Box<HarvestSummary>),
}

impl HarvestError {
    /// The message of a run's own error without its `run X:` prefix (a
    /// run's record names the run already).
    fn run_message(&self) -> String {
        match self {
            HarvestError::Sumo { source, .. } => source.to_string(),
            HarvestError::Scenario { source, .. } => source.to_string(),
            HarvestError::Net { source, .. } => source.to_string(),
            HarvestError::Dataset { source, .. } => source.to_string(),
            HarvestError::Child { message, .. } => message.clone(),
            other => other.to_string(),
        }
    }
}

/// How windows are cut from a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WindowConfig {
    /// Observed steps per window (AV2: 50).
    pub obs_steps: usize,
    /// Future steps per window (AV2: 60).
    pub pred_steps: usize,
    /// Seconds between the starts of consecutive windows.
    pub stride_s: f64,
    /// Lanes, junctions and crossings within this distance of an agent
    /// position go into the map archive.
    pub map_radius_m: f64,
    /// A fully observed track must move more than this (first to last
    /// position) to be scored.
    pub min_scored_displacement_m: f64,
}

impl Default for WindowConfig {
    /// 2 s observed + 3 s future (the predictor's T_obs + T_pred), a window
    /// every 5 s, lanes within 50 m, scored tracks moved > 1 m.
    fn default() -> Self {
        WindowConfig {
            obs_steps: destine_predictor::T_OBS,
            pred_steps: destine_predictor::T_PRED,
            stride_s: 5.0,
            map_radius_m: 50.0,
            min_scored_displacement_m: 1.0,
        }
    }
}

impl WindowConfig {
    /// Argoverse 2's 5 s observed + 6 s future.
    pub fn av2() -> Self {
        WindowConfig {
            obs_steps: 50,
            pred_steps: 60,
            ..WindowConfig::default()
        }
    }

    /// Steps per window.
    pub fn window_steps(&self) -> usize {
        self.obs_steps + self.pred_steps
    }

    /// Steps between window starts (at least 1).
    pub fn stride_steps(&self) -> usize {
        ((self.stride_s / DT_S).round() as usize).max(1)
    }

    pub fn validate(&self) -> Result<(), HarvestError> {
        let bad = |m: String| Err(HarvestError::Config(m));
        if self.obs_steps == 0 || self.pred_steps == 0 {
            return bad(format!(
                "obs_steps ({}) and pred_steps ({}) must be positive",
                self.obs_steps, self.pred_steps
            ));
        }
        if !(self.stride_s.is_finite() && self.stride_s >= DT_S * 0.5) {
            return bad(format!(
                "stride_s ({}) must be at least one step ({DT_S} s)",
                self.stride_s
            ));
        }
        if !(self.map_radius_m.is_finite() && self.map_radius_m > 0.0) {
            return bad(format!(
                "map_radius_m ({}) must be positive",
                self.map_radius_m
            ));
        }
        if !(self.min_scored_displacement_m.is_finite() && self.min_scored_displacement_m >= 0.0) {
            return bad(format!(
                "min_scored_displacement_m ({}) must be >= 0",
                self.min_scored_displacement_m
            ));
        }
        Ok(())
    }
}

/// Harvests run `i` (its index in the runs given to [`harvest_runs`]) somewhere
/// else, e.g. in a child process holding its own libsumo simulation, and
/// reports what it wrote.
pub type RunElsewhere = dyn Fn(usize, &SuiteRun) -> Result<RunHarvest, HarvestError> + Send + Sync;

/// [`HarvestOptions::elsewhere`]: where each run is harvested, when not in
/// this process.
#[derive(Clone)]
pub struct ElsewhereRunner(pub std::sync::Arc<RunElsewhere>);

impl std::fmt::Debug for ElsewhereRunner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ElsewhereRunner")
    }
}

/// Asked between steps and before each run: `Some(why)` (e.g. "interrupted
/// by SIGTERM") stops the runs in flight there and starts no new one.
pub type StopCheck = dyn Fn() -> Option<String> + Send + Sync;

/// A [`StopCheck`] for [`HarvestOptions::stop`].
#[derive(Clone)]
pub struct StopWhen(pub std::sync::Arc<StopCheck>);

impl std::fmt::Debug for StopWhen {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("StopWhen")
    }
}

/// Everything [`harvest_suite`] needs besides the suite and the output folder.
#[derive(Debug, Clone, Default)]
pub struct HarvestOptions {
    pub window: WindowConfig,
    /// The `sumo` binary; default: [`find_sumo`]'s lookup.
    pub sumo: Option<PathBuf>,
    /// Runs harvested in parallel (each its own SUMO); 0 or 1: one at a time.
    pub jobs: usize,
    /// Draw a progress bar on stderr.
    pub progress: bool,
    /// libsumo or traci. libsumo holds one simulation per process: with
    /// `jobs > 1` it needs [`HarvestOptions::elsewhere`].
    pub backend: crate::backend::BackendKind,
    /// Harvest each run through this (one child process a run) instead of
    /// in this process; the windows written are the same.
    pub elsewhere: Option<ElsewhereRunner>,
    /// When to stop early (a signal): the windows written so far stay, and
    /// the summary is marked incomplete.
    pub stop: Option<StopWhen>,
}

impl HarvestOptions {
    /// Why to stop now, if [`HarvestOptions::stop`] says so.
    fn stop_reason(&self) -> Option<String> {
        self.stop.as_ref().and_then(|StopWhen(f)| f())
    }
}

/// What one run produced.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct RunHarvest {
    pub run_id: String,
    pub scenario: String,
    pub seed: u64,
    pub steps: u64,
    pub sim_time_s: f64,
    /// Vehicle observations over the whole run (warm-up included).
    pub vehicle_steps: u64,
    pub windows: usize,
    /// Windows without a scored track (or without lanes nearby), not written.
    pub windows_skipped: usize,
    /// Track rows written over all windows.
    pub rows: usize,
    /// Bytes of the files written.
    pub bytes: u64,
    pub wall_s: f64,
    /// Every step of the run was harvested.
    pub complete: bool,
    /// Why not, when not (its windows written until then are kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl RunHarvest {
    /// A run with nothing harvested yet (or never started, with `error`).
    fn empty(run: &SuiteRun, error: Option<String>) -> Self {
        RunHarvest {
            run_id: run.id(),
            scenario: run.scenario.name.clone(),
            seed: run.seed,
            steps: 0,
            sim_time_s: 0.0,
            vehicle_steps: 0,
            windows: 0,
            windows_skipped: 0,
            rows: 0,
            bytes: 0,
            wall_s: 0.0,
            complete: false,
            error,
        }
    }
}

/// What a harvest produced, with its speed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HarvestSummary {
    /// The suite's name: the split (`train`, `val`, `test`, `smoke`).
    pub split: String,
    pub out_dir: PathBuf,
    pub window: WindowConfig,
    /// Every run harvested to its end (else see the runs' `error`s).
    pub complete: bool,
    pub runs: Vec<RunHarvest>,
    /// Windows written per split (one entry: this suite).
    pub windows_by_split: BTreeMap<String, usize>,
    /// Windows written per scenario (over its seeds).
    pub windows_by_scenario: BTreeMap<String, usize>,
    pub windows: usize,
    pub windows_skipped: usize,
    pub steps: u64,
    pub vehicle_steps: u64,
    pub rows: usize,
    pub bytes: u64,
    pub wall_s: f64,
    /// Simulation steps per wall second (all runs together).
    pub steps_per_s: f64,
    pub vehicle_steps_per_s: f64,
    pub windows_per_s: f64,
}

impl HarvestSummary {
    fn new(
        split: &str,
        out_dir: &Path,
        window: &WindowConfig,
        runs: Vec<RunHarvest>,
        wall_s: f64,
    ) -> Self {
        let mut windows_by_scenario = BTreeMap::new();
        for r in &runs {
            *windows_by_scenario.entry(r.scenario.clone()).or_insert(0) += r.windows;
        }
        let windows = runs.iter().map(|r| r.windows).sum();
        let steps = runs.iter().map(|r| r.steps).sum();
        let vehicle_steps = runs.iter().map(|r| r.vehicle_steps).sum();
        let per_s = |x: f64| if wall_s > 0.0 { x / wall_s } else { 0.0 };
        HarvestSummary {
            split: split.to_owned(),
            out_dir: out_dir.to_owned(),
            window: window.clone(),
            complete: runs.iter().all(|r| r.complete),
            windows_by_split: BTreeMap::from([(split.to_owned(), windows)]),
            windows_by_scenario,
            windows,
            windows_skipped: runs.iter().map(|r| r.windows_skipped).sum(),
            steps,
            vehicle_steps,
            rows: runs.iter().map(|r| r.rows).sum(),
            bytes: runs.iter().map(|r| r.bytes).sum(),
            wall_s,
            steps_per_s: per_s(steps as f64),
            vehicle_steps_per_s: per_s(vehicle_steps as f64),
            windows_per_s: per_s(windows as f64),
            runs,
        }
    }

    /// A few human-readable lines.
    pub fn report(&self) -> String {
        let mut s = format!(
            "harvested {} windows ({} skipped) from {} runs of split `{}` into {}\n",
            self.windows,
            self.windows_skipped,
            self.runs.len(),
            self.split,
            self.out_dir.display()
        );
        for (scenario, n) in &self.windows_by_scenario {
            s.push_str(&format!("  {scenario:<20} {n:>7} windows\n"));
        }
        s.push_str(&format!(
            "{} steps, {} vehicle-steps, {} rows, {:.1} MB in {:.1} s: {:.0} steps/s, {:.0} vehicle-steps/s, {:.1} windows/s",
            self.steps,
            self.vehicle_steps,
            self.rows,
            self.bytes as f64 / 1e6,
            self.wall_s,
            self.steps_per_s,
            self.vehicle_steps_per_s,
            self.windows_per_s
        ));
        if !self.complete {
            s.push_str("\nINCOMPLETE (complete: false):");
            for r in self.runs.iter().filter(|r| !r.complete) {
                let why = r.error.as_deref().unwrap_or("incomplete");
                s.push_str(&format!(
                    "\n  {}: {why} ({} windows kept)",
                    r.run_id, r.windows
                ));
            }
        }
        s
    }

    /// The runs that did not finish, one `run: why` per line.
    pub fn failures(&self) -> String {
        self.runs
            .iter()
            .filter(|r| !r.complete)
            .map(|r| {
                format!(
                    "{}: {}",
                    r.run_id,
                    r.error.as_deref().unwrap_or("incomplete")
                )
            })
            .collect::<Vec<_>>()
            .join("\n  ")
    }
}

/// The AV2 lane-segment id of the lane at `index` in [`RoadMap::lanes`].
pub fn av2_lane_id(index: usize) -> u64 {
    index as u64
}

/// The scenario id of the window of `run` whose timestep 0 is simulation
/// step `first_step` (1-based).
pub fn scenario_id(run: &SuiteRun, first_step: u64) -> String {
    let run_id: String = run
        .id()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '-'
            }
        })
        .collect();
    format!("{run_id}_{first_step:07}")
}

/// Harvests every run of `suite` into `out_dir` (see the module docs).
pub fn harvest_suite(
    suite: &Suite,
    out_dir: &Path,
    opts: &HarvestOptions,
) -> Result<HarvestSummary, HarvestError> {
    harvest_runs(&suite.name, &suite.runs, out_dir, opts)
}

/// Harvests `runs` (e.g. one shard of a suite) as split `split`.
pub fn harvest_runs(
    split: &str,
    runs: &[SuiteRun],
    out_dir: &Path,
    opts: &HarvestOptions,
) -> Result<HarvestSummary, HarvestError> {
    opts.window.validate()?;
    if opts.backend == crate::backend::BackendKind::Libsumo
        && opts.jobs > 1
        && opts.elsewhere.is_none()
    {
        return Err(HarvestError::Config(format!(
            "--backend libsumo runs one simulation per process: use --jobs 1, child processes, \
             or --backend traci for --jobs {}",
            opts.jobs
        )));
    }
    let install = prepare(out_dir, opts)?;
    let started = Instant::now();
    let total_steps: u64 = runs.iter().map(run_steps).sum();
    let bar = if opts.progress {
        let b = indicatif::ProgressBar::new(total_steps);
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} steps ({per_sec}, eta {eta}) {msg}",
        ) {
            b.set_style(style);
        }
        b
    } else {
        indicatif::ProgressBar::hidden()
    };

    let jobs = opts.jobs.max(1).min(runs.len().max(1));
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<RunHarvest>>> = Mutex::new(vec![None; runs.len()]);
    let windows_done = AtomicUsize::new(0);
    // A failed run does not stop the others; a stop request does (the runs
    // in flight end between two steps, the rest never start).
    let worker = || loop {
        if opts.stop_reason().is_some() {
            break;
        }
        let i = next.fetch_add(1, Ordering::Relaxed);
        let Some(run) = runs.get(i) else { break };
        let r = match &opts.elsewhere {
            Some(ElsewhereRunner(job)) => {
                let r =
                    job(i, run).unwrap_or_else(|e| RunHarvest::empty(run, Some(e.run_message())));
                bar.inc(run_steps(run));
                let done = windows_done.fetch_add(r.windows, Ordering::Relaxed) + r.windows;
                bar.set_message(format!("{done} windows"));
                r
            }
            None => harvest_run(run, &install, opts, out_dir, &bar, &windows_done),
        };
        if let Ok(mut v) = results.lock() {
            v[i] = Some(r);
        }
    };
    let panicked = std::thread::scope(|s| {
        let handles: Vec<_> = (0..jobs).map(|_| s.spawn(worker)).collect();
        handles
            .into_iter()
            .map(|h| h.join().is_err())
            .filter(|panicked| *panicked)
            .count()
            > 0
    });
    bar.finish_and_clear();
    if panicked {
        return Err(HarvestError::WorkerPanicked);
    }
    let results = results
        .into_inner()
        .map_err(|_| HarvestError::WorkerPanicked)?;
    let not_started = || {
        let why = opts.stop_reason().unwrap_or_else(|| "stopped".into());
        format!("not started: {why}")
    };
    let done: Vec<RunHarvest> = results
        .into_iter()
        .zip(runs)
        .map(|(r, run)| r.unwrap_or_else(|| RunHarvest::empty(run, Some(not_started()))))
        .collect();
    let summary = HarvestSummary::new(
        split,
        out_dir,
        &opts.window,
        done,
        started.elapsed().as_secs_f64(),
    );
    if summary.complete {
        Ok(summary)
    } else {
        Err(HarvestError::Incomplete(Box::new(summary)))
    }
}

/// The SUMO install of `opts`, with `out_dir` created.
fn prepare(out_dir: &Path, opts: &HarvestOptions) -> Result<SumoInstall, HarvestError> {
    let install =
        find_sumo(opts.sumo.as_deref()).map_err(|e| HarvestError::FindSumo(Box::new(e)))?;
    std::fs::create_dir_all(out_dir).map_err(|source| HarvestError::Io {
        path: out_dir.to_owned(),
        source,
    })?;
    Ok(install)
}

/// Harvests one run in this process (the child side of
/// [`HarvestOptions::elsewhere`]), without a progress bar. A run that did
/// not finish comes back with `complete: false` and its `error`.
pub fn harvest_one(
    run: &SuiteRun,
    out_dir: &Path,
    opts: &HarvestOptions,
) -> Result<RunHarvest, HarvestError> {
    opts.window.validate()?;
    let install = prepare(out_dir, opts)?;
    Ok(harvest_run(
        run,
        &install,
        opts,
        out_dir,
        &indicatif::ProgressBar::hidden(),
        &AtomicUsize::new(0),
    ))
}

fn run_steps(run: &SuiteRun) -> u64 {
    (run.duration_s / DT_S).round().max(0.0) as u64
}

/// One vehicle at one step.
#[derive(Debug, Clone)]
struct FrameAgent {
    id: Arc<str>,
    kind: AgentKind,
    state: AgentState,
}

/// One simulation step.
#[derive(Debug, Clone)]
struct Frame {
    time_s: f64,
    agents: Vec<FrameAgent>,
    /// The state string of every traffic light of the network (`"GGrr"`),
    /// read only where the step is some window's t = 0 (else empty).
    signals: Arc<BTreeMap<String, String>>,
}

/// Harvests `run`: what it wrote, also when it stopped early (a stop
/// request, or an error named in `error`).
fn harvest_run(
    run: &SuiteRun,
    install: &SumoInstall,
    opts: &HarvestOptions,
    out_dir: &Path,
    bar: &indicatif::ProgressBar,
    windows_done: &AtomicUsize,
) -> RunHarvest {
    let started = Instant::now();
    let mut out = RunHarvest::empty(run, None);
    match harvest_steps(run, install, opts, out_dir, bar, windows_done, &mut out) {
        Ok(None) => out.complete = true,
        Ok(Some(why)) => out.error = Some(why),
        Err(e) => out.error = Some(e.run_message()),
    }
    out.wall_s = started.elapsed().as_secs_f64();
    out
}

/// The steps of [`harvest_run`], adding to `out` as windows are written.
/// `Ok(Some(why))`: stopped early by [`HarvestOptions::stop`].
fn harvest_steps(
    run: &SuiteRun,
    install: &SumoInstall,
    opts: &HarvestOptions,
    out_dir: &Path,
    bar: &indicatif::ProgressBar,
    windows_done: &AtomicUsize,
    out: &mut RunHarvest,
) -> Result<Option<String>, HarvestError> {
    let window = &opts.window;
    let backend = opts.backend;
    let run_id = run.id();
    let scenario_err = |source| HarvestError::Scenario {
        run: run_id.clone(),
        source: Box::new(source),
    };
    let net_path = run.scenario.net_file().map_err(scenario_err)?;
    let span = run
        .scenario
        .run_window(run.duration_s)
        .map_err(scenario_err)?;
    let net = RoadMap::from_file(&net_path).map_err(|source| HarvestError::Net {
        run: run_id.clone(),
        source: Box::new(source),
    })?;
    let catalog = MapCatalog::new(&net);
    // The traffic lights the lanes' signal states come from.
    let lights: BTreeSet<String> = net
        .lanes()
        .iter()
        .flat_map(|l| l.signals.iter().map(|s| s.tls.clone()))
        .collect();
    let sumo_err = |source| HarvestError::Sumo {
        run: run_id.clone(),
        source: Box::new(source),
    };
    let mut sumo_opts = SumoOptions::new(&run.scenario.sumocfg, run.seed);
    sumo_opts.extra_args = vec!["--end".into(), span.end_s.to_string()];
    let mut sumo = crate::backend::launch(backend, install, &sumo_opts).map_err(sumo_err)?;
    let steps = span.steps(DT_S);
    let warmup_steps = (run.warmup_s / DT_S).round().max(0.0) as u64;
    let first_start = warmup_steps + 1;
    let w = window.window_steps();
    let stride = window.stride_steps() as u64;
    let mut frames: VecDeque<Frame> = VecDeque::with_capacity(w + 1);
    bar.set_message(run_id.clone());
    for step in 1..=steps {
        if let Some(why) = opts.stop_reason() {
            // Windows are written whole, between steps: what is on disk stays valid.
            sumo.close().map_err(sumo_err)?;
            return Ok(Some(why));
        }
        let obs = sumo.step().map_err(sumo_err)?;
        out.steps = step;
        out.sim_time_s = obs.time_s;
        out.vehicle_steps += obs.vehicles.len() as u64;
        bar.inc(1);
        if step < first_start {
            continue;
        }
        let teleporting: BTreeSet<&str> = obs.teleporting.iter().map(String::as_str).collect();
        // Walking persons too, as pedestrians with ids of their own.
        let vehicles = obs
            .vehicles
            .iter()
            .filter(|v| !teleporting.contains(v.id.as_str()))
            .filter_map(|v| observe(v).ok());
        let persons = obs.persons.iter().filter_map(|p| observe_person(p).ok());
        let agents = vehicles
            .chain(persons)
            .map(|o| FrameAgent {
                id: Arc::from(o.id.as_str()),
                kind: o.kind,
                state: o.state,
            })
            .collect();
        if frames.len() == w {
            frames.pop_front();
        }
        // The lights are read only at a window's t = 0 (its last observed
        // step), not every step.
        let is_t0 = (step + 1)
            .checked_sub(window.obs_steps as u64)
            .is_some_and(|start| {
                start >= first_start && (start - first_start).is_multiple_of(stride)
            });
        let mut signals = BTreeMap::new();
        for tls in lights.iter().filter(|_| is_t0) {
            signals.insert(
                tls.clone(),
                sumo.tls_state(tls).map_err(|e| sumo_err(sumo.explain(e)))?,
            );
        }
        frames.push_back(Frame {
            time_s: obs.time_s,
            agents,
            signals: Arc::new(signals),
        });
        let Some(start) = (step + 1).checked_sub(w as u64) else {
            continue;
        };
        if frames.len() < w || start < first_start || !(start - first_start).is_multiple_of(stride)
        {
            continue;
        }
        let id = scenario_id(run, start);
        match build_window(&id, run, &frames, window, &net, &catalog) {
            Some((scenario, map)) => {
                let files =
                    write_scenario(&out_dir.join(&id), &scenario, &map).map_err(|source| {
                        HarvestError::Dataset {
                            run: run_id.clone(),
                            source: Box::new(source),
                        }
                    })?;
                for p in [&files.scenario_path, &files.map_path] {
                    out.bytes += std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
                }
                out.rows += scenario.num_rows();
                out.windows += 1;
                let n = windows_done.fetch_add(1, Ordering::Relaxed) + 1;
                bar.set_message(format!("{run_id}: {n} windows"));
            }
            None => out.windows_skipped += 1,
        }
    }
    sumo.close().map_err(sumo_err)?;
    Ok(None)
}

/// A stable 64-bit FNV-1a hash (the `map_id` of a network).
fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

fn distance_m(a: &AgentState, b: &AgentState) -> f64 {
    (a.x_m - b.x_m).hypot(a.y_m - b.y_m)
}

/// Cuts one window out of `frames` (exactly `window_steps` of them). `None`
/// when it has no scored track or no lane nearby.
fn build_window(
    id: &str,
    run: &SuiteRun,
    frames: &VecDeque<Frame>,
    window: &WindowConfig,
    net: &RoadMap,
    catalog: &MapCatalog,
) -> Option<(Av2Scenario, Av2Map)> {
    let w = frames.len();
    let mut tracks: BTreeMap<Arc<str>, (AgentKind, Vec<AgentState>)> = BTreeMap::new();
    for (t, frame) in frames.iter().enumerate() {
        for a in &frame.agents {
            tracks
                .entry(a.id.clone())
                .or_insert_with(|| (a.kind, vec![AgentState::INVALID; w]))
                .1[t] = a.state;
        }
    }
    // Categories: scored = fully observed and moved; focal = longest path.
    let mut categories: BTreeMap<Arc<str>, Av2TrackCategory> = BTreeMap::new();
    let mut focal: Option<(Arc<str>, f64)> = None;
    for (id, (_, states)) in &tracks {
        let full = states.iter().all(|s| s.valid);
        let moved =
            full && distance_m(&states[0], &states[w - 1]) > window.min_scored_displacement_m;
        let category = if moved {
            let path_m: f64 = states.windows(2).map(|p| distance_m(&p[0], &p[1])).sum();
            if focal.as_ref().is_none_or(|(_, best)| path_m > *best) {
                focal = Some((id.clone(), path_m));
            }
            Av2TrackCategory::ScoredTrack
        } else if states[window.obs_steps - 1].valid {
            Av2TrackCategory::UnscoredTrack
        } else {
            Av2TrackCategory::TrackFragment
        };
        categories.insert(id.clone(), category);
    }
    let (focal_id, _) = focal?;
    categories.insert(focal_id.clone(), Av2TrackCategory::FocalTrack);

    let av2_tracks: Vec<Av2Track> = tracks
        .iter()
        .map(|(id, (kind, states))| {
            let category = categories
                .get(id)
                .copied()
                .unwrap_or(Av2TrackCategory::TrackFragment);
            Av2Track::from_agent_states(
                id,
                object_type_from_agent_kind(*kind),
                category,
                0,
                window.obs_steps,
                states,
            )
        })
        .collect();

    // Sample points for the map: every 5th step and the last one of each track.
    let mut points = Vec::new();
    for (_, states) in tracks.values() {
        let valid: Vec<&AgentState> = states.iter().filter(|s| s.valid).collect();
        for (i, s) in valid.iter().enumerate() {
            if i % 5 == 0 || i + 1 == valid.len() {
                points.push([s.x_m, s.y_m]);
            }
        }
    }
    // The walkable area is only for scoring people: a window without any
    // keeps the real archives' keys and size.
    let people = tracks
        .values()
        .any(|(kind, _)| *kind == AgentKind::Pedestrian);
    let mut map = catalog.map_near(net, &points, window.map_radius_m, people);
    if map.lane_segments.is_empty() {
        return None;
    }
    // Each lane's signal at t = 0, the last observed step.
    if let Some(now) = frames.get(window.obs_steps - 1) {
        for seg in map.lane_segments.values_mut() {
            let lane = usize::try_from(seg.id)
                .ok()
                .and_then(|i| net.lanes().get(i));
            seg.signal =
                lane.and_then(|l| l.signal_state(|tls| now.signals.get(tls).map(String::as_str)));
        }
    }

    let first = frames.front()?;
    let last = frames.back()?;
    let scenario = Av2Scenario {
        scenario_id: id.to_owned(),
        city: run.scenario.name.clone(),
        focal_track_id: focal_id.to_string(),
        start_timestamp_ns: (first.time_s * 1e9).round(),
        end_timestamp_ns: (last.time_s * 1e9).round(),
        num_timestamps: w,
        map_id: Some(fnv1a(&run.scenario.name)),
        slice_id: Some(run.id()),
        tracks: av2_tracks,
    };
    Some((scenario, map))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn window_config_defaults_and_validation() {
        let c = WindowConfig::default();
        assert_eq!(c.window_steps(), 50);
        assert_eq!(c.stride_steps(), 50);
        assert_eq!(WindowConfig::av2().window_steps(), 110);
        c.validate().unwrap();
        let bad = WindowConfig {
            obs_steps: 0,
            ..WindowConfig::default()
        };
        assert!(bad.validate().is_err());
        let bad = WindowConfig {
            stride_s: 0.0,
            ..WindowConfig::default()
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn fnv_is_stable() {
        assert_eq!(fnv1a(""), 0xcbf2_9ce4_8422_2325);
        assert_ne!(fnv1a("grid4"), fnv1a("grid5"));
    }
}
