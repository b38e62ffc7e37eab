//! `destine eval`: open-loop scoring of Argoverse 2 scenario folders (real AV2
//! data or a `destine harvest` dataset), either with one of our predictors or
//! with another tool's predictions in the AV2 submission layout.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use destine_predictor::dataset::{
    find_scenario_dirs, observed_current_timestep, read_scenario_dir, read_submission,
    sample_from_scenario, CenterlineSource, DrivablePolygons,
};
use destine_predictor::metrics::{KMetrics, MetricsAccumulator, MetricsSummary};
use destine_predictor::Predictor;
use serde::Serialize;

/// The arguments of `destine eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// A folder of AV2 scenario folders (searched recursively).
    #[arg(long)]
    pub data: PathBuf,
    /// The predictor to score: cv, ctrv, physics6 or destine.
    #[arg(long, default_value = "cv")]
    pub predictor: String,
    /// DESTINE weights (safetensors) for `--predictor destine`.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Score these predictions (an AV2 submission parquet) instead of running
    /// a predictor.
    #[arg(long, conflicts_with_all = ["predictor", "weights"])]
    pub predictions: Option<PathBuf>,
    /// Write the result as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// The JSON `destine eval --json F` writes.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub data: PathBuf,
    /// The predictor's name, or `predictions` for an external file.
    pub predictor: String,
    /// The submission file scored, if any.
    pub predictions: Option<PathBuf>,
    /// Scenario folders scored.
    pub scenarios: usize,
    /// Scored agents (scored + focal tracks present at t = 0) evaluated.
    pub agents: usize,
    /// Scored agents the predictions had no entry for (not counted in the metrics).
    pub agents_missing: usize,
    pub metrics: MetricsSummary,
    pub wall_s: f64,
}

enum Source {
    Model(Box<dyn Predictor>),
    Submission(destine_predictor::dataset::Submission),
}

/// `--predictor NAME [--weights F]` -> a predictor (through the CLI's shared
/// predictor factory: `destine` loads the weights, else the shipped ones).
fn make_predictor(name: &str, weights: Option<&Path>) -> anyhow::Result<Box<dyn Predictor>> {
    match crate::predictors::make(name, weights)? {
        Some(p) => Ok(p),
        None => bail!(
            "`destine eval` needs a predictor; choose one of {}",
            crate::predictors::names()
                .into_iter()
                .filter(|n| *n != "none")
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// Scores every scored agent of every scenario under `args.data`.
pub fn evaluate(args: &EvalArgs) -> anyhow::Result<EvalReport> {
    let started = Instant::now();
    let source = match &args.predictions {
        Some(p) => Source::Submission(read_submission(p)?),
        None => Source::Model(make_predictor(&args.predictor, args.weights.as_deref())?),
    };
    let dirs = find_scenario_dirs(&args.data)
        .with_context(|| format!("searching {} for scenarios", args.data.display()))?;
    if dirs.is_empty() {
        bail!(
            "{}: no scenario folders (scenario_<id>.parquet + log_map_archive_<id>.json)",
            args.data.display()
        );
    }
    let mut acc = MetricsAccumulator::new();
    let mut agents = 0usize;
    let mut missing = 0usize;
    for dir in &dirs {
        let (scenario, map) = read_scenario_dir(dir)?;
        let current = observed_current_timestep(&scenario)
            .with_context(|| format!("{}: focal track has no observed state", dir.display()))?;
        let sample = sample_from_scenario(&scenario, &map, current, CenterlineSource::default())?;
        let drivable = DrivablePolygons::from_av2_map(&map);
        let scored: Vec<usize> = (0..sample.scene.agents.len())
            .filter(|&i| sample.scored[i])
            .collect();
        match &source {
            Source::Model(p) => {
                let prediction = p.predict(&sample.scene).with_context(|| {
                    format!("{}: predicting scenario {}", p.name(), scenario.scenario_id)
                })?;
                for &i in &scored {
                    let Some(pred) = prediction.agents.get(i) else {
                        missing += 1;
                        continue;
                    };
                    acc.add_agent_states(pred, &sample.future[i], Some(&drivable));
                    acc.add_diversity(pred);
                    agents += 1;
                }
            }
            Source::Submission(sub) => {
                let by_track = sub.get(&scenario.scenario_id);
                for &i in &scored {
                    let id = &sample.scene.agents[i].id;
                    let Some(pred) = by_track.and_then(|m| m.get(id)) else {
                        missing += 1;
                        continue;
                    };
                    acc.add_agent_states(pred, &sample.future[i], Some(&drivable));
                    acc.add_diversity(pred);
                    agents += 1;
                }
            }
        }
    }
    if missing > 0 {
        eprintln!("warning: {missing} scored agents have no prediction and are not counted");
    }
    let predictor = match &source {
        Source::Model(p) => p.name().to_owned(),
        Source::Submission(_) => "predictions".to_owned(),
    };
    Ok(EvalReport {
        data: args.data.clone(),
        predictor,
        predictions: args.predictions.clone(),
        scenarios: dirs.len(),
        agents,
        agents_missing: missing,
        metrics: acc.summary(),
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// Reads one metric of a K's summary.
type MetricGetter = fn(&KMetrics) -> Option<f64>;

fn cell(v: Option<f64>) -> String {
    match v {
        Some(v) => format!("{v:>10.3}"),
        None => format!("{:>10}", "-"),
    }
}

/// The metrics as a two-column table (K = 1, K = 6).
pub fn table(r: &EvalReport) -> String {
    let rows: [(&str, MetricGetter); 9] = [
        ("minADE (m)", |m| m.min_ade_m),
        ("minFDE (m)", |m| m.min_fde_m),
        ("miss rate", |m| m.miss_rate),
        ("brier-minFDE (m)", |m| m.brier_min_fde_m),
        ("minDE@1s (m)", |m| m.min_de_1s_m),
        ("minDE@2s (m)", |m| m.min_de_2s_m),
        ("minDE@3s (m)", |m| m.min_de_3s_m),
        ("HOR (%)", |m| m.hor_pct),
        ("SOR (%)", |m| m.sor_pct),
    ];
    let mut s = format!(
        "{}: {} scenarios, {} scored agents ({} without prediction), predictor {}\n",
        r.data.display(),
        r.scenarios,
        r.agents,
        r.agents_missing,
        r.predictor
    );
    s.push_str(&format!("{:<18}{:>10}{:>10}\n", "metric", "K=1", "K=6"));
    for (name, f) in rows {
        s.push_str(&format!(
            "{name:<18}{}{}\n",
            cell(f(&r.metrics.k1)),
            cell(f(&r.metrics.k6))
        ));
    }
    // Mean pairwise endpoint distance over all K modes (absent for one mode).
    if let Some(d) = r.metrics.diversity_m {
        s.push_str(&format!(
            "{:<18}{:>10}{}\n",
            "diversity (m)",
            "-",
            cell(Some(d))
        ));
    }
    s
}

/// `destine eval`.
pub fn run(args: &EvalArgs) -> anyhow::Result<()> {
    let report = evaluate(args)?;
    print!("{}", table(&report));
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report)?;
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}
