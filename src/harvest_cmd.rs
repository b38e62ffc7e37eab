//! `destine harvest`: a suite's SUMO runs -> an Argoverse 2 dataset.

use std::path::PathBuf;

use anyhow::Context;
use std::sync::Arc;

use destine_sim::backend::BackendKind;
use destine_sim::harvest::{
    harvest_one, harvest_runs, ElsewhereRunner, HarvestError, HarvestOptions, RunHarvest, StopWhen,
    WindowConfig,
};
use destine_sim::scenario::{Suite, SuiteRun};

/// The arguments of `destine harvest`.
#[derive(Debug, Clone, clap::Args)]
pub struct HarvestArgs {
    /// The suite TOML.
    pub suite: PathBuf,
    /// The dataset folder (one folder per window is written under it).
    #[arg(long)]
    pub out: PathBuf,
    /// Observed steps per window (10 Hz; AV2: 50).
    #[arg(long, default_value_t = destine_predictor::T_OBS)]
    pub obs_steps: usize,
    /// Future steps per window (10 Hz; AV2: 60).
    #[arg(long, default_value_t = destine_predictor::T_PRED)]
    pub pred_steps: usize,
    /// Seconds between window starts.
    #[arg(long, default_value_t = 5.0)]
    pub stride_s: f64,
    /// Map elements within this distance of an agent go into the archive.
    #[arg(long, default_value_t = 50.0)]
    pub map_radius_m: f64,
    /// Runs in parallel (one SUMO each).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Only shard I of N (0-based), e.g. `--shard 0/4`.
    #[arg(long)]
    pub shard: Option<String>,
    /// Write the harvest summary as JSON here.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// The `sumo` binary (default: $SUMO_HOME, then the project .venv, then PATH).
    #[arg(long)]
    pub sumo: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// libsumo (the default; with --jobs N each run is a child process, as
    /// libsumo holds one simulation per process) or traci (TCP, all runs in
    /// this process).
    #[arg(long)]
    pub backend: Option<destine_sim::backend::BackendKind>,
}

/// The arguments of the hidden `destine harvest-job`: one run of a harvest
/// in this process, the child side of `harvest --jobs N` with libsumo.
#[derive(Debug, Clone, clap::Args)]
pub struct HarvestJobArgs {
    #[command(flatten)]
    pub harvest: HarvestArgs,
    /// Index of the run among the (sharded) runs of the suite.
    #[arg(long)]
    pub run_index: usize,
    /// Where the run's record (JSON) goes.
    #[arg(long)]
    pub result: PathBuf,
}

/// The runs of the suite this harvest takes (its shard).
fn runs_of(args: &HarvestArgs) -> anyhow::Result<(Suite, Vec<SuiteRun>)> {
    let suite = Suite::load(&args.suite)?;
    let runs = match &args.shard {
        Some(s) => {
            let [i, n] = crate::suite::parse_shard(s)?;
            suite.shard(i, n)
        }
        None => suite.runs.clone(),
    };
    Ok((suite, runs))
}

/// Harvests run `i` of `args`' runs in a child `destine harvest-job`.
fn harvest_in_child(
    args: &HarvestArgs,
    i: usize,
    run: &SuiteRun,
) -> Result<RunHarvest, HarvestError> {
    let child_err = |message: String| HarvestError::Child {
        run: run.id(),
        message,
    };
    let result = args.out.join(format!(".harvest-job-{i}.json"));
    let mut cmd = crate::child::destine_command().map_err(child_err)?;
    cmd.arg("harvest-job")
        .arg(&args.suite)
        .arg("--out")
        .arg(&args.out)
        .arg("--obs-steps")
        .arg(args.obs_steps.to_string())
        .arg("--pred-steps")
        .arg(args.pred_steps.to_string())
        .arg("--stride-s")
        .arg(args.stride_s.to_string())
        .arg("--map-radius-m")
        .arg(args.map_radius_m.to_string())
        .arg("--backend")
        .arg("libsumo")
        .arg("--quiet")
        .arg("--run-index")
        .arg(i.to_string())
        .arg("--result")
        .arg(&result);
    if let Some(s) = &args.shard {
        cmd.arg("--shard").arg(s);
    }
    if let Some(s) = &args.sumo {
        cmd.arg("--sumo").arg(s);
    }
    crate::child::run_for_json::<RunHarvest>(cmd, &result).map_err(child_err)
}

/// `destine harvest-job`.
pub fn run_job(args: &HarvestJobArgs) -> anyhow::Result<()> {
    let (_, runs) = runs_of(&args.harvest)?;
    let run = runs.get(args.run_index).with_context(|| {
        format!(
            "{}: no run {} (this shard has {})",
            args.harvest.suite.display(),
            args.run_index,
            runs.len()
        )
    })?;
    let mut opts = options(&args.harvest);
    opts.backend = BackendKind::Libsumo;
    let record = harvest_one(run, &args.harvest.out, &opts)?;
    let text = serde_json::to_string(&record)?;
    std::fs::write(&args.result, text)
        .with_context(|| format!("cannot write {}", args.result.display()))?;
    match &record.error {
        Some(why) => anyhow::bail!("run {}: {why}", record.run_id),
        None => Ok(()),
    }
}

fn options(args: &HarvestArgs) -> HarvestOptions {
    HarvestOptions {
        window: WindowConfig {
            obs_steps: args.obs_steps,
            pred_steps: args.pred_steps,
            stride_s: args.stride_s,
            map_radius_m: args.map_radius_m,
            ..WindowConfig::default()
        },
        sumo: args.sumo.clone(),
        jobs: args.jobs,
        progress: !args.quiet,
        backend: args.backend.unwrap_or_default(),
        elsewhere: None,
        // SIGINT / SIGTERM: stop between steps, keep the windows written.
        stop: Some(StopWhen(Arc::new(|| {
            crate::signals::received().map(crate::signals::interrupted_text)
        }))),
    }
}

/// `destine harvest`.
pub fn run(args: &HarvestArgs) -> anyhow::Result<()> {
    let (suite, runs) = runs_of(args)?;
    let mut opts = options(args);
    if opts.backend == BackendKind::Libsumo && args.jobs > 1 {
        let child_args = args.clone();
        opts.elsewhere = Some(ElsewhereRunner(Arc::new(move |i, run| {
            harvest_in_child(&child_args, i, run)
        })));
    }
    let (summary, failure) = match harvest_runs(&suite.name, &runs, &args.out, &opts) {
        Ok(summary) => (summary, None),
        // Written, marked incomplete, before the error is reported.
        Err(HarvestError::Incomplete(summary)) => {
            let failure = anyhow::anyhow!(HarvestError::Incomplete(summary.clone()));
            (*summary, Some(failure))
        }
        Err(e) => return Err(e.into()),
    };
    eprintln!("{}", summary.report());
    if let Some(path) = &args.summary {
        let text = serde_json::to_string_pretty(&summary)?;
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    failure.map_or(Ok(()), Err)
}
