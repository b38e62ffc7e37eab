//! `destine harvest`: a suite's SUMO runs -> an Argoverse 2 dataset.

use std::path::PathBuf;

use anyhow::Context;
use destine_sim::harvest::{harvest_runs, HarvestOptions, WindowConfig};
use destine_sim::scenario::Suite;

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
    /// libsumo or traci (default: libsumo with --jobs 1, traci with more:
    /// libsumo holds one simulation per process).
    #[arg(long)]
    pub backend: Option<destine_sim::backend::BackendKind>,
}

/// `destine harvest`.
pub fn run(args: &HarvestArgs) -> anyhow::Result<()> {
    let suite = Suite::load(&args.suite)?;
    let runs = match &args.shard {
        Some(s) => {
            let [i, n] = crate::suite::parse_shard(s)?;
            suite.shard(i, n)
        }
        None => suite.runs.clone(),
    };
    let opts = HarvestOptions {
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
        backend: args.backend.unwrap_or(if args.jobs > 1 {
            destine_sim::backend::BackendKind::Traci
        } else {
            destine_sim::backend::BackendKind::Libsumo
        }),
    };
    let summary = harvest_runs(&suite.name, &runs, &args.out, &opts)?;
    eprintln!("{}", summary.report());
    if let Some(path) = &args.summary {
        let text = serde_json::to_string_pretty(&summary)?;
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}
