//! `destine suite`: every scenario x seed x predictor of a suite, `--jobs N`
//! in parallel (one sumo each), `--shard I/N` for external schedulers, and
//! `destine merge` to combine shard results.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use anyhow::{bail, Context};
use destine_predictor::metrics::MetricsSummary;
use destine_predictor::Predictor;
use destine_sim::backend::BackendKind;
use destine_sim::driver::{Accumulators, RunSummary};
use destine_sim::ego::controller::{EgoReport, PlannerKind};
use destine_sim::scenario::{Suite, SuiteRun};
use serde::{Deserialize, Serialize};

use crate::run::{print_summary_table, run_plan, write_json, RunPlan};

/// One run of the suite in the aggregate file: its summary plus the exact
/// accumulators, so shards merge exactly. A run that failed before it
/// started has no summary: only its id, scenario, seed, predictor and error.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SuiteRunResult {
    pub id: String,
    pub scenario: String,
    pub seed: u64,
    pub predictor: String,
    /// The ego's planner, for runs with an ego.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub planner: Option<String>,
    /// False when the run failed at start or was cut short.
    pub complete: bool,
    /// Why it failed or was cut short.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub summary: Option<RunSummary>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accumulators: Option<Accumulators>,
    pub recording: Option<PathBuf>,
}

/// Per predictor: the metrics over all its runs.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PredictorAggregate {
    pub runs: usize,
    /// Every run of it completed, and none of the file's is missing.
    pub complete: bool,
    pub scored: usize,
    pub metrics: MetricsSummary,
    pub by_behaviour: BTreeMap<String, MetricsSummary>,
    /// The same per class of the scored agents.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub by_class: BTreeMap<String, MetricsSummary>,
    /// The same per trajectory type of what the agents then did.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub by_trajectory_type: BTreeMap<String, MetricsSummary>,
    /// The same per coverage of the agents (`full`, `short_history`,
    /// `leaves_early`; [`destine_sim::driver::coverage_key`]).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub by_coverage: BTreeMap<String, MetricsSummary>,
    /// The ego metrics over the runs (those with an ego).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ego: Option<EgoReport>,
}

/// The key of a run in `by_predictor`: the predictor's label, and
/// `<label>@<planner>` for runs with an ego.
fn aggregate_key(label: &str, planner: Option<&str>) -> String {
    match planner {
        Some(p) => format!("{label}@{p}"),
        None => label.to_owned(),
    }
}

/// The aggregate JSON of a suite, of one shard, or of a merge.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SuiteResult {
    pub suite: String,
    /// `[index, count]` of the shard, or `null` for a whole suite/merge.
    pub shard: Option<[usize; 2]>,
    /// Every planned run has an entry and completed, and (for a merge) no
    /// shard is missing.
    pub complete: bool,
    /// The ids of the runs this file was meant to hold (the shard's share
    /// of the suite, or all of it), sorted.
    pub planned: Vec<String>,
    /// The ids of every run of the whole suite, over all shards, sorted.
    pub suite_planned: Vec<String>,
    /// Shards a partial merge (`--allow-partial`) lacks, `[index, count]`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub missing_shards: Vec<[usize; 2]>,
    /// Planned runs without an entry (those of the missing shards).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub missing_runs: Vec<String>,
    pub runs: Vec<SuiteRunResult>,
    pub by_predictor: BTreeMap<String, PredictorAggregate>,
}

impl SuiteResult {
    fn new(
        suite: &str,
        shard: Option<[usize; 2]>,
        mut planned: Vec<String>,
        mut suite_planned: Vec<String>,
        missing_shards: Vec<[usize; 2]>,
        mut runs: Vec<SuiteRunResult>,
    ) -> Self {
        runs.sort_by(|a, b| a.id.cmp(&b.id));
        planned.sort();
        suite_planned.sort();
        let have: BTreeSet<&str> = runs.iter().map(|r| r.id.as_str()).collect();
        let missing_runs: Vec<String> = planned
            .iter()
            .filter(|id| !have.contains(id.as_str()))
            .cloned()
            .collect();
        let nothing_missing = missing_runs.is_empty() && missing_shards.is_empty();
        let mut by: BTreeMap<String, (usize, bool, usize, Accumulators)> = BTreeMap::new();
        let mut egos: BTreeMap<String, EgoReport> = BTreeMap::new();
        for r in &runs {
            let key = aggregate_key(&r.predictor, r.planner.as_deref());
            let e = by
                .entry(key.clone())
                .or_insert_with(|| (0, true, 0, Accumulators::default()));
            e.0 += 1;
            e.1 &= r.complete;
            e.2 += r.summary.as_ref().map_or(0, |s| s.scored);
            if let Some(acc) = &r.accumulators {
                e.3.merge(acc);
            }
            if let Some(ego) = r.summary.as_ref().and_then(|s| s.ego.as_ref()) {
                egos.entry(key)
                    .or_insert_with(|| EgoReport {
                        select: ego.select.clone(),
                        planner: ego.planner.clone(),
                        ..EgoReport::default()
                    })
                    .merge(ego);
            }
        }
        let by_predictor = by
            .into_iter()
            .map(|(name, (runs, complete, scored, acc))| {
                let ego = egos.remove(&name);
                (
                    name,
                    PredictorAggregate {
                        runs,
                        complete: complete && nothing_missing,
                        scored,
                        metrics: acc.overall.summary(),
                        by_behaviour: acc.by_behaviour_summary(),
                        by_class: acc.by_class_summary(),
                        by_trajectory_type: acc.by_trajectory_type_summary(),
                        by_coverage: acc.by_coverage_summary(),
                        ego,
                    },
                )
            })
            .collect();
        SuiteResult {
            suite: suite.to_string(),
            shard,
            complete: nothing_missing && runs.iter().all(|r| r.complete),
            planned,
            suite_planned,
            missing_shards,
            missing_runs,
            runs,
            by_predictor,
        }
    }

    /// The runs that failed or were cut short: `id: error`.
    fn failed(&self) -> Vec<String> {
        self.runs
            .iter()
            .filter(|r| !r.complete)
            .map(|r| {
                let e = r.error.as_deref().unwrap_or("incomplete");
                format!("{}: {}", r.id, e.lines().next().unwrap_or(e))
            })
            .collect()
    }

    pub fn print(&self) {
        let rows: Vec<&RunSummary> = self
            .runs
            .iter()
            .filter_map(|r| r.summary.as_ref())
            .collect();
        print_summary_table(&rows);
        for r in self.runs.iter().filter(|r| r.summary.is_none()) {
            println!(
                "{}: failed at start: {}",
                r.id,
                r.error.as_deref().unwrap_or("no summary")
            );
        }
        println!();
        println!("behaviour x predictor (K = 6 minFDE m / miss rate; K = 1 minFDE m):");
        for (p, agg) in &self.by_predictor {
            for (b, m) in &agg.by_behaviour {
                let f = |v: Option<f64>| v.map_or_else(|| "-".into(), |v| format!("{v:.3}"));
                println!(
                    "  {p:<10} {b:<18} n={:<7} minFDE@6 {} MR@6 {} minFDE@1 {}",
                    m.k6.count,
                    f(m.k6.min_fde_m),
                    f(m.k6.miss_rate),
                    f(m.k1.min_fde_m)
                );
            }
        }
        let with_ego: Vec<(&String, &EgoReport)> = self
            .by_predictor
            .iter()
            .filter_map(|(k, a)| a.ego.as_ref().map(|e| (k, e)))
            .collect();
        if !with_ego.is_empty() {
            println!();
            println!("ego: predictor@planner x behaviour:");
            println!(
                "  {:<24} {:<18} {:>4} {:>5} {:>7} {:>7} {:>8} {:>5} {:>8} {:>6} {:>4}",
                "predictor@planner",
                "behaviour",
                "eps",
                "coll",
                "coll/km",
                "minTTC",
                "TTC<1.5s",
                "hardB",
                "progress",
                "routes",
                "red"
            );
            for (k, e) in with_ego {
                let rows = std::iter::once(("all", &e.overall))
                    .chain(e.by_behaviour.iter().map(|(b, s)| (b.as_str(), s)));
                for (b, s) in rows {
                    println!(
                        "  {k:<24} {b:<18} {:>4} {:>5} {:>7.2} {:>7} {:>8.1} {:>5} {:>8.0} {:>6} {:>4}",
                        s.episodes,
                        s.collisions.len(),
                        s.collisions_per_km,
                        s.min_ttc_s
                            .map_or_else(|| "-".to_owned(), |t| format!("{t:.2}")),
                        s.ttc_below_1_5s_s,
                        s.hard_brakes,
                        s.progress_m,
                        s.routes_completed,
                        s.red_light_violations
                    );
                }
            }
        }
        if !self.complete {
            println!();
            println!("INCOMPLETE (complete: false):");
            for [i, n] in &self.missing_shards {
                println!("  shard {i} of {n} missing");
            }
            if !self.missing_runs.is_empty() {
                println!("  runs missing: {}", self.missing_runs.join(", "));
            }
            for f in self.failed() {
                println!("  {f}");
            }
        }
    }
}

/// `label` made file-safe, `-` for every other character
/// (`destine:ablation_a` -> `destine-ablation_a`).
pub(crate) fn file_safe(label: &str) -> String {
    destine_sim::record::render::file_safe(label, '-')
}

/// Parse `I/N` (0-based I).
pub fn parse_shard(s: &str) -> anyhow::Result<[usize; 2]> {
    let (i, n) = s
        .split_once('/')
        .with_context(|| format!("--shard {s}: expected I/N, e.g. 0/4"))?;
    let i: usize = i
        .trim()
        .parse()
        .with_context(|| format!("--shard {s}: bad I"))?;
    let n: usize = n
        .trim()
        .parse()
        .with_context(|| format!("--shard {s}: bad N"))?;
    if n == 0 || i >= n {
        bail!("--shard {s}: need 0 <= I < N");
    }
    Ok([i, n])
}

/// Options of `destine suite`.
#[derive(Debug, Clone)]
pub struct SuiteOptions {
    pub suite: PathBuf,
    pub out: PathBuf,
    pub predictors: Vec<String>,
    pub request: crate::predictors::PredictorRequest,
    pub jobs: usize,
    pub shard: Option<[usize; 2]>,
    pub predict_every: u64,
    pub sumo: Option<PathBuf>,
    pub backend: Option<destine_sim::backend::BackendKind>,
    pub record: bool,
    /// The ego of every run, over the suite's.
    pub ego: Option<String>,
    /// The ego's planners, over the suite's (empty: the suite's).
    pub planners: Vec<PlannerKind>,
}

/// The planners a suite's runs with an ego run with: `--planner`, else the
/// suite's `planners`, else `predictive`.
fn planners_of(opts: &SuiteOptions, suite: &Suite) -> anyhow::Result<Vec<PlannerKind>> {
    if !opts.planners.is_empty() {
        return Ok(opts.planners.clone());
    }
    let mut out = Vec::new();
    for p in &suite.planners {
        out.push(
            p.parse::<PlannerKind>()
                .map_err(anyhow::Error::msg)
                .with_context(|| format!("{}: field `planners`", opts.suite.display()))?,
        );
    }
    if out.is_empty() {
        out.push(PlannerKind::default());
    }
    Ok(out)
}

/// The run's ego with `planner`: `--ego`, else the run's.
fn ego_of(
    opts: &SuiteOptions,
    r: &SuiteRun,
    planner: PlannerKind,
) -> anyhow::Result<Option<destine_sim::ego::controller::EgoConfig>> {
    crate::run::ego_config(opts.ego.as_deref().or(r.ego.as_deref()), planner)
}

/// The id of a run: `<scenario>_s<seed>_<predictor>`, and `_<planner>` with an ego.
fn run_id(r: &SuiteRun, label: &str, planner: Option<PlannerKind>) -> String {
    match planner {
        Some(p) => format!("{}_{}_{}", r.id(), file_safe(label), p.name()),
        None => format!("{}_{}", r.id(), file_safe(label)),
    }
}

/// The plan of run `r` of a suite under the id `id`.
fn plan_for(
    opts: &SuiteOptions,
    r: &SuiteRun,
    id: &str,
    behaviours: Vec<destine_sim::behaviour::BehaviourSpec>,
    backend: BackendKind,
    ego: Option<destine_sim::ego::controller::EgoConfig>,
) -> RunPlan {
    RunPlan {
        hidden_kinds: Vec::new(),
        scenario: r.scenario.clone(),
        seed: r.seed,
        duration_s: r.duration_s,
        warmup_s: r.warmup_s,
        predict_every: opts.predict_every,
        record: opts.record.then(|| opts.out.join(format!("{id}.rrd"))),
        summary: Some(opts.out.join(format!("{id}.json"))),
        sumo: opts.sumo.clone(),
        backend,
        sumo_timeout_s: None,
        progress: false,
        behaviours,
        ego,
    }
}

/// The suite entry of a run from what [`run_plan`] returned.
fn entry_of(
    id: &str,
    label: &str,
    plan: &RunPlan,
    outcome: anyhow::Result<(RunSummary, Option<anyhow::Error>)>,
) -> SuiteRunResult {
    match outcome {
        Ok((summary, failure)) => {
            let error = failure
                .map(|e| crate::run::error_text(&e))
                .or_else(|| summary.error.clone());
            SuiteRunResult {
                id: id.to_string(),
                scenario: summary.scenario.clone(),
                seed: summary.seed,
                predictor: summary.predictor.clone(),
                planner: plan.ego.as_ref().map(|e| e.planner.name().to_owned()),
                complete: summary.complete && error.is_none(),
                error,
                accumulators: Some(summary.accumulators.clone()),
                summary: Some(summary),
                recording: plan.record.clone(),
            }
        }
        Err(e) => failed_entry(id, label, plan, crate::run::error_text(&e)),
    }
}

/// The entry of a run that produced no summary.
fn failed_entry(id: &str, label: &str, plan: &RunPlan, error: String) -> SuiteRunResult {
    SuiteRunResult {
        id: id.to_string(),
        scenario: plan.scenario.name.clone(),
        seed: plan.seed,
        predictor: label.to_string(),
        planner: plan.ego.as_ref().map(|e| e.planner.name().to_owned()),
        complete: false,
        error: Some(error),
        summary: None,
        accumulators: None,
        recording: None,
    }
}

/// Run job `ri` x `predictor` in a child `destine suite-job` (libsumo: one
/// simulation per process) and read back its entry. A signal this process
/// received is passed on to the child, which then ends its run as `run`
/// does (summary marked incomplete, recording finished).
fn run_in_child(
    opts: &SuiteOptions,
    ri: usize,
    predictor: &str,
    id: &str,
    label: &str,
    plan: &RunPlan,
) -> SuiteRunResult {
    let result = opts.out.join(format!("{id}.job.json"));
    let mut cmd = match crate::child::destine_command() {
        Ok(c) => c,
        Err(e) => return failed_entry(id, label, plan, e),
    };
    cmd.arg("suite-job")
        .arg(&opts.suite)
        .arg("--run-index")
        .arg(ri.to_string())
        .arg("--predictor")
        .arg(predictor)
        .arg("--out")
        .arg(&opts.out)
        .arg("--predict-every")
        .arg(opts.predict_every.to_string())
        .arg("--result")
        .arg(&result);
    if let Some(w) = &opts.request.weights {
        cmd.arg("--weights").arg(w);
    }
    if let Some(m) = opts.request.lane_snap_m {
        cmd.arg("--lane-snap-m").arg(m.to_string());
    }
    if opts.request.allow_untrained {
        cmd.arg("--allow-untrained");
    }
    if !opts.record {
        cmd.arg("--no-record");
    }
    if let Some(s) = &opts.sumo {
        cmd.arg("--sumo").arg(s);
    }
    if let Some(ego) = &plan.ego {
        cmd.arg("--ego")
            .arg(ego.select.to_string())
            .arg("--planner")
            .arg(ego.planner.name());
    }
    crate::child::run_for_json::<SuiteRunResult>(cmd, &result)
        .unwrap_or_else(|e| failed_entry(id, label, plan, e))
}

/// `destine suite-job`: one run of a suite in this process (the child side
/// of [`run_in_child`]); its entry goes to `result` as JSON.
pub fn run_suite_job(
    opts: &SuiteOptions,
    ri: usize,
    predictor: &str,
    result: &Path,
) -> anyhow::Result<()> {
    let suite = Suite::load(&opts.suite)?;
    let r = suite.runs.get(ri).with_context(|| {
        format!(
            "{}: no run {ri} (it has {})",
            opts.suite.display(),
            suite.runs.len()
        )
    })?;
    let behaviours = match &r.behaviours {
        Some(v) => destine_sim::behaviour::parse_schedule(v)
            .with_context(|| format!("{}: run {} ({})", opts.suite.display(), ri + 1, r.id()))?,
        None => Vec::new(),
    };
    let model = crate::predictors::make_with(predictor, &opts.request)?;
    let label = model
        .as_deref()
        .map_or_else(|| predictor.to_string(), |p| p.name().to_string());
    let planner = planners_of(opts, &suite)?
        .first()
        .copied()
        .unwrap_or_default();
    let ego = ego_of(opts, r, planner)?;
    let id = run_id(r, &label, ego.as_ref().map(|e| e.planner));
    let plan = plan_for(opts, r, &id, behaviours, BackendKind::Libsumo, ego);
    let entry = entry_of(&id, &label, &plan, run_plan(&plan, model.as_deref()));
    write_json(result, &entry)
}

pub fn run_suite(opts: &SuiteOptions) -> anyhow::Result<SuiteResult> {
    let suite = Suite::load(&opts.suite)?;
    opts.request.check_against(&opts.predictors)?;
    // libsumo holds one simulation per process: with --jobs N > 1 each run
    // is a child process (`destine suite-job`), over TCP they share this one.
    let backend = opts.backend.unwrap_or_default();
    let in_children = backend == BackendKind::Libsumo && opts.jobs > 1;
    let mut predictors: Vec<(String, Option<Box<dyn Predictor>>)> = Vec::new();
    for name in &opts.predictors {
        predictors.push((
            name.clone(),
            crate::predictors::make_with(name, &opts.request)?,
        ));
    }
    // Every (run, predictor) pair of the whole suite is one job; this shard
    // runs its share. Every run's schedule is checked, also other shards'.
    let planners = planners_of(opts, &suite)?;
    let mut suite_planned = Vec::new();
    let mut jobs = Vec::new();
    for (ri, r) in suite.runs.iter().enumerate() {
        let behaviours = match &r.behaviours {
            Some(v) => destine_sim::behaviour::parse_schedule(v).with_context(|| {
                format!("{}: run {} ({})", opts.suite.display(), ri + 1, r.id())
            })?,
            None => Vec::new(),
        };
        let mine = opts
            .shard
            .is_none_or(|[i, n]| destine_sim::scenario::in_shard(ri, i, n));
        let has_ego = opts.ego.is_some() || r.ego.is_some();
        let run_planners: Vec<Option<PlannerKind>> = if has_ego {
            planners.iter().copied().map(Some).collect()
        } else {
            vec![None]
        };
        for (pi, (name, predictor)) in predictors.iter().enumerate() {
            let label = predictor
                .as_deref()
                .map_or_else(|| name.clone(), |p| p.name().to_string());
            for &planner in &run_planners {
                let id = run_id(r, &label, planner);
                suite_planned.push(id.clone());
                if !mine {
                    continue;
                }
                let ego = match planner {
                    Some(p) => ego_of(opts, r, p)?,
                    None => None,
                };
                let plan = plan_for(opts, r, &id, behaviours.clone(), backend, ego);
                // Every run's time span is checked before the first one starts.
                plan.window()?;
                jobs.push((id, pi, ri, label.clone(), plan));
            }
        }
    }
    let mut seen = BTreeSet::new();
    if let Some(dup) = suite_planned.iter().find(|id| !seen.insert(id.as_str())) {
        bail!(
            "{}: run {dup} is listed twice (the same scenario, seed and predictor): \
             its files would overwrite each other",
            opts.suite.display()
        );
    }
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<SuiteRunResult>> = Mutex::new(Vec::new());
    let bar = indicatif::ProgressBar::new(jobs.len() as u64);
    std::thread::scope(|scope| {
        for _ in 0..opts.jobs.max(1) {
            scope.spawn(|| loop {
                // After SIGINT / SIGTERM no run starts; those in flight stop
                // themselves (run_plan) and are listed as cut short.
                if crate::signals::received().is_some() {
                    break;
                }
                let i = next.fetch_add(1, Ordering::SeqCst);
                let Some((id, pi, ri, label, plan)) = jobs.get(i) else {
                    break;
                };
                let entry = if in_children {
                    run_in_child(opts, *ri, &predictors[*pi].0, id, label, plan)
                } else {
                    entry_of(
                        id,
                        label,
                        plan,
                        run_plan(plan, predictors[*pi].1.as_deref()),
                    )
                };
                bar.inc(1);
                if let Some(e) = &entry.error {
                    bar.println(format!("{id}: {e}"));
                }
                if let Ok(mut r) = results.lock() {
                    r.push(entry);
                }
            });
        }
    });
    bar.finish_and_clear();
    let mut runs = results.into_inner().unwrap_or_default();
    if let Some(sig) = crate::signals::received() {
        // Every run that never started is listed as such.
        let started: BTreeSet<&str> = runs.iter().map(|r| r.id.as_str()).collect();
        let not_started: Vec<SuiteRunResult> = jobs
            .iter()
            .filter(|(id, ..)| !started.contains(id.as_str()))
            .map(|(id, _, _, label, plan)| {
                let why = format!("not started: {}", crate::signals::interrupted_text(sig));
                failed_entry(id, label, plan, why)
            })
            .collect();
        runs.extend(not_started);
    }
    let planned = jobs.iter().map(|(id, ..)| id.clone()).collect();
    let result = SuiteResult::new(
        &suite.name,
        opts.shard,
        planned,
        suite_planned,
        Vec::new(),
        runs,
    );
    let name = match opts.shard {
        Some([i, n]) => format!("suite_{}_shard_{i}_of_{n}.json", suite.name),
        None => format!("suite_{}.json", suite.name),
    };
    let path = opts.out.join(name);
    write_json(&path, &result)?;
    let failures = result.failed();
    if !result.complete {
        result.print();
        bail!(
            "{} of {} runs failed ({} written with complete: false):\n{}",
            failures.len(),
            jobs.len(),
            path.display(),
            failures.join("\n")
        );
    }
    Ok(result)
}

/// One input of `merge`.
struct ShardFile {
    path: PathBuf,
    result: SuiteResult,
}

impl ShardFile {
    /// `[index, count]`; a whole suite (or a merge) is shard 0 of 1.
    fn shard(&self) -> [usize; 2] {
        self.result.shard.unwrap_or([0, 1])
    }

    fn describe(&self) -> String {
        let [i, n] = self.shard();
        format!("{} (shard {i} of {n})", self.path.display())
    }
}

/// `a, b and c` of the files' paths.
fn paths(files: &[&ShardFile]) -> String {
    files
        .iter()
        .map(|f| f.path.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Merge the shard results of one suite into one. Refused: no inputs, files
/// of different suites (or of the same suite run with other runs), shard
/// counts that differ, a shard given twice, runs in two files or not planned
/// by their shard; and, unless `allow_partial`, missing shards and shards
/// with failed runs (a partial merge is written with `complete: false` and
/// the missing shards and runs listed).
pub fn merge(files: &[PathBuf], out: &Path, allow_partial: bool) -> anyhow::Result<SuiteResult> {
    if files.is_empty() {
        bail!("merge: no input files; give every suite_<name>_shard_<i>_of_<n>.json of the suite");
    }
    let mut inputs = Vec::new();
    for f in files {
        let text =
            std::fs::read_to_string(f).with_context(|| format!("reading {}", f.display()))?;
        let result: SuiteResult = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a destine suite result", f.display()))?;
        inputs.push(ShardFile {
            path: f.clone(),
            result,
        });
    }
    // One suite.
    let mut by_suite: BTreeMap<&str, Vec<&ShardFile>> = BTreeMap::new();
    for f in &inputs {
        by_suite.entry(f.result.suite.as_str()).or_default().push(f);
    }
    if by_suite.len() > 1 {
        let groups: Vec<String> = by_suite
            .iter()
            .map(|(s, fs)| format!("suite `{s}`: {}", paths(fs)))
            .collect();
        bail!(
            "merge: the files are of different suites; merge one suite at a time:\n  {}",
            groups.join("\n  ")
        );
    }
    let first = &inputs[0];
    let name = first.result.suite.clone();
    // The same runs of it.
    let foreign: Vec<&ShardFile> = inputs
        .iter()
        .filter(|f| f.result.suite_planned != first.result.suite_planned)
        .collect();
    if !foreign.is_empty() {
        bail!(
            "merge: {} plan other runs of suite `{name}` than {} ({} runs): \
             shards of a run of the suite with other scenarios, seeds or predictors",
            paths(&foreign),
            first.path.display(),
            first.result.suite_planned.len()
        );
    }
    // One way of sharding it.
    let count = first.shard()[1];
    if inputs.iter().any(|f| f.shard()[1] != count) {
        let all: Vec<String> = inputs.iter().map(ShardFile::describe).collect();
        bail!(
            "merge: the files split suite `{name}` into different numbers of shards: {}",
            all.join(", ")
        );
    }
    let mut by_index: BTreeMap<usize, Vec<&ShardFile>> = BTreeMap::new();
    for f in &inputs {
        by_index.entry(f.shard()[0]).or_default().push(f);
    }
    if let Some((i, fs)) = by_index.iter().find(|(_, fs)| fs.len() > 1) {
        bail!(
            "merge: shard {i} of {count} of suite `{name}` is given {} times: {}",
            fs.len(),
            paths(fs)
        );
    }
    // Every run where its shard planned it, once.
    let mut owner: BTreeMap<&str, &Path> = BTreeMap::new();
    for f in &inputs {
        let planned: BTreeSet<&str> = f.result.planned.iter().map(String::as_str).collect();
        let unplanned: Vec<&str> = f
            .result
            .runs
            .iter()
            .map(|r| r.id.as_str())
            .filter(|id| !planned.contains(id))
            .collect();
        if !unplanned.is_empty() {
            bail!(
                "merge: {} holds runs its shard did not plan: {}",
                f.describe(),
                unplanned.join(", ")
            );
        }
        for r in &f.result.runs {
            if let Some(other) = owner.insert(r.id.as_str(), &f.path) {
                bail!(
                    "merge: run {} is in both {} and {}",
                    r.id,
                    other.display(),
                    f.path.display()
                );
            }
        }
    }
    // What is missing or incomplete.
    let mut missing_shards: Vec<[usize; 2]> = (0..count)
        .filter(|i| !by_index.contains_key(i))
        .map(|i| [i, count])
        .collect();
    for f in &inputs {
        missing_shards.extend(f.result.missing_shards.iter().copied());
    }
    missing_shards.sort_unstable();
    missing_shards.dedup();
    let runs: Vec<SuiteRunResult> = inputs.iter().flat_map(|f| f.result.runs.clone()).collect();
    let result = SuiteResult::new(
        &name,
        None,
        first.result.suite_planned.clone(),
        first.result.suite_planned.clone(),
        missing_shards,
        runs,
    );
    if !result.complete && !allow_partial {
        let mut why = Vec::new();
        if !result.missing_shards.is_empty() {
            let shards: Vec<String> = result
                .missing_shards
                .iter()
                .map(|[i, n]| format!("{i} of {n}"))
                .collect();
            why.push(format!("shards missing: {}", shards.join(", ")));
        }
        if !result.missing_runs.is_empty() {
            why.push(format!("runs missing: {}", result.missing_runs.join(", ")));
        }
        for f in inputs.iter().filter(|f| !f.result.complete) {
            let failed = f.result.failed();
            if !failed.is_empty() {
                why.push(format!(
                    "{} has runs that failed or were cut short:\n    {}",
                    f.describe(),
                    failed.join("\n    ")
                ));
            }
        }
        bail!(
            "merge: suite `{name}` is incomplete; nothing written to {} \
             (--allow-partial writes it with complete: false):\n  {}",
            out.display(),
            why.join("\n  ")
        );
    }
    write_json(out, &result)?;
    Ok(result)
}
