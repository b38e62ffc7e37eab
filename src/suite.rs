//! `destine suite`: every scenario x seed x predictor of a suite, `--jobs N`
//! in parallel (one sumo each), `--shard I/N` for external schedulers, and
//! `destine merge` to combine shard results.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use anyhow::{bail, Context};
use destine_predictor::metrics::MetricsSummary;
use destine_predictor::Predictor;
use destine_sim::driver::{Accumulators, RunSummary};
use destine_sim::scenario::Suite;
use serde::{Deserialize, Serialize};

use crate::run::{print_summary_table, run_plan, write_json, RunPlan};

/// One run of the suite in the aggregate file: its summary plus the exact
/// accumulators, so shards merge exactly.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SuiteRunResult {
    pub id: String,
    pub summary: RunSummary,
    pub accumulators: Accumulators,
    pub recording: Option<PathBuf>,
}

/// Per predictor: the metrics over all its runs.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PredictorAggregate {
    pub runs: usize,
    pub complete: bool,
    pub scored: usize,
    pub metrics: MetricsSummary,
    pub by_behaviour: BTreeMap<String, MetricsSummary>,
}

/// The aggregate JSON of a suite (or of one shard).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SuiteResult {
    pub suite: String,
    /// `[index, count]` of the shard, or `null` for a whole suite/merge.
    pub shard: Option<[usize; 2]>,
    pub runs: Vec<SuiteRunResult>,
    pub by_predictor: BTreeMap<String, PredictorAggregate>,
}

impl SuiteResult {
    fn new(suite: &str, shard: Option<[usize; 2]>, mut runs: Vec<SuiteRunResult>) -> Self {
        runs.sort_by(|a, b| a.id.cmp(&b.id));
        let mut by: BTreeMap<String, (usize, bool, usize, Accumulators)> = BTreeMap::new();
        for r in &runs {
            let e = by
                .entry(r.summary.predictor.clone())
                .or_insert_with(|| (0, true, 0, Accumulators::default()));
            e.0 += 1;
            e.1 &= r.summary.complete;
            e.2 += r.summary.scored;
            e.3.merge(&r.accumulators);
        }
        let by_predictor = by
            .into_iter()
            .map(|(name, (runs, complete, scored, acc))| {
                (
                    name,
                    PredictorAggregate {
                        runs,
                        complete,
                        scored,
                        metrics: acc.overall.summary(),
                        by_behaviour: acc.by_behaviour_summary(),
                    },
                )
            })
            .collect();
        SuiteResult {
            suite: suite.to_string(),
            shard,
            runs,
            by_predictor,
        }
    }

    pub fn print(&self) {
        let rows: Vec<&RunSummary> = self.runs.iter().map(|r| &r.summary).collect();
        print_summary_table(&rows);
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
    }
}

/// `label` with every character but letters, digits, `.`, `_` and `-`
/// replaced by `-`, for file names (`destine:ablation_a` -> `destine-ablation_a`).
fn file_safe(label: &str) -> String {
    label
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                c
            } else {
                '-'
            }
        })
        .collect()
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
    pub record: bool,
}

pub fn run_suite(opts: &SuiteOptions) -> anyhow::Result<SuiteResult> {
    let suite = Suite::load(&opts.suite)?;
    let runs = match opts.shard {
        Some([i, n]) => suite.shard(i, n),
        None => suite.runs.clone(),
    };
    opts.request.check_against(&opts.predictors)?;
    let mut predictors: Vec<(String, Option<Box<dyn Predictor>>)> = Vec::new();
    for name in &opts.predictors {
        predictors.push((
            name.clone(),
            crate::predictors::make_with(name, &opts.request)?,
        ));
    }
    // Every (run, predictor) pair is one job.
    let mut jobs = Vec::new();
    for r in &runs {
        let behaviours = match &r.behaviours {
            Some(v) => destine_sim::behaviour::parse_schedule(v)
                .with_context(|| format!("{}: run {}", opts.suite.display(), r.id()))?,
            None => Vec::new(),
        };
        for (pi, (name, _)) in predictors.iter().enumerate() {
            let label = predictors[pi]
                .1
                .as_deref()
                .map_or_else(|| name.clone(), |p| p.name().to_string());
            let id = format!("{}_{}", r.id(), file_safe(&label));
            let plan = RunPlan {
                scenario: r.scenario.clone(),
                seed: r.seed,
                duration_s: r.duration_s,
                warmup_s: r.warmup_s,
                predict_every: opts.predict_every,
                record: opts.record.then(|| opts.out.join(format!("{id}.rrd"))),
                summary: Some(opts.out.join(format!("{id}.json"))),
                sumo: opts.sumo.clone(),
                sumo_timeout_s: None,
                progress: false,
                behaviours: behaviours.clone(),
            };
            // Every run's time span is checked before the first one starts.
            plan.window()?;
            jobs.push((id, pi, plan));
        }
    }
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<SuiteRunResult>> = Mutex::new(Vec::new());
    let failures: Mutex<Vec<String>> = Mutex::new(Vec::new());
    let bar = indicatif::ProgressBar::new(jobs.len() as u64);
    std::thread::scope(|scope| {
        for _ in 0..opts.jobs.max(1) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::SeqCst);
                let Some((id, pi, plan)) = jobs.get(i) else {
                    break;
                };
                let predictor = predictors[*pi].1.as_deref();
                let outcome = run_plan(plan, predictor);
                bar.inc(1);
                match outcome {
                    Ok((summary, failure)) => {
                        if let Some(e) = failure {
                            bar.println(format!("{id}: cut short: {e:#}"));
                            if let Ok(mut f) = failures.lock() {
                                f.push(format!("{id}: {e:#}"));
                            }
                        }
                        let accumulators = summary.accumulators.clone();
                        if let Ok(mut r) = results.lock() {
                            r.push(SuiteRunResult {
                                id: id.clone(),
                                summary,
                                accumulators,
                                recording: plan.record.clone(),
                            });
                        }
                    }
                    Err(e) => {
                        bar.println(format!("{id}: failed: {e:#}"));
                        if let Ok(mut f) = failures.lock() {
                            f.push(format!("{id}: {e:#}"));
                        }
                    }
                }
            });
        }
    });
    bar.finish_and_clear();
    let runs = results.into_inner().unwrap_or_default();
    let result = SuiteResult::new(&suite.name, opts.shard, runs);
    let name = match opts.shard {
        Some([i, n]) => format!("suite_{}_shard_{i}_of_{n}.json", suite.name),
        None => format!("suite_{}.json", suite.name),
    };
    write_json(&opts.out.join(name), &result)?;
    let failures = failures.into_inner().unwrap_or_default();
    if !failures.is_empty() {
        result.print();
        bail!(
            "{} of {} runs failed:\n{}",
            failures.len(),
            jobs.len(),
            failures.join("\n")
        );
    }
    Ok(result)
}

/// Merge shard results (or any suite results) into one.
pub fn merge(files: &[PathBuf], out: &Path) -> anyhow::Result<SuiteResult> {
    let mut runs = Vec::new();
    let mut name = String::new();
    for f in files {
        let text =
            std::fs::read_to_string(f).with_context(|| format!("reading {}", f.display()))?;
        let r: SuiteResult = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a destine suite result", f.display()))?;
        if name.is_empty() {
            name = r.suite.clone();
        }
        runs.extend(r.runs);
    }
    let before = runs.len();
    runs.sort_by(|a, b| a.id.cmp(&b.id));
    runs.dedup_by(|a, b| a.id == b.id);
    if runs.len() != before {
        bail!(
            "the shards overlap: {} runs appear twice",
            before - runs.len()
        );
    }
    let result = SuiteResult::new(&name, None, runs);
    write_json(out, &result)?;
    Ok(result)
}
