//! `destine train`: fit DESTINE on harvested (or real) Argoverse 2 folders.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use destine_predictor::config::PredictorConfig;
use destine_predictor::dataset::cache::{load_samples_cached, open_samples_cached, CacheOutcome};
use destine_predictor::dataset::find_scenario_dirs;
use destine_predictor::sample::TrainSample;
use destine_predictor::train::{train, write_curves, ChainedSamples, SampleSet, TrainConfig};
use destine_sim::record::Recorder;

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Training data: a folder of AV2-layout scenario folders, or several
    /// (`--train A B`), trained on as one set, each with its own cache.
    #[arg(long, required = true, num_args = 1..)]
    pub train: Vec<PathBuf>,
    /// Validation data, same layout.
    #[arg(long)]
    pub val: PathBuf,
    /// Model preset: cpu, cpu2 (cpu with the input and training fixes of
    /// issue #13: lanes ahead, topology, dropout; scheduled teacher forcing,
    /// goal winner-take-all by goal distance, mirroring, ...), mid (cpu2's
    /// inputs and recipe, 1.5x as wide, two temporal layers) or paper.
    #[arg(long, default_value = "cpu")]
    pub preset: String,
    #[arg(long, default_value_t = 20)]
    pub epochs: usize,
    #[arg(long, default_value_t = 32)]
    pub batch_size: usize,
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Where checkpoints, the best weights and the curves go.
    #[arg(long, default_value = "runs/train")]
    pub out: PathBuf,
    /// Start from these weights instead of a fresh initialization: a
    /// fine-tune, with their own config and --preset's recipe without
    /// teacher forcing at a quarter of its learning rate. --resume wins when
    /// --out holds a checkpoint.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Give the model each lane's traffic-light state at t = 0
    /// (`lane_features.signals`). With --init, the init weights' lane
    /// embedding grows by zero weights for them, so the fine-tune starts
    /// from their exact predictions.
    #[arg(long)]
    pub lane_signals: bool,
    /// Give the model each lane's speed limit (`lane_features.speed_limits`;
    /// harvests of SUMO networks hold it, Argoverse 2 maps do not). With
    /// --init the weights grow as with --lane-signals.
    #[arg(long)]
    pub lane_speed_limits: bool,
    /// Give the model the pedestrian crossings among its lane vectors
    /// (`lanes_keep_crossings`). The input width is unchanged, so --init
    /// weights load as they are.
    #[arg(long)]
    pub lane_crossings: bool,
    /// Show vehicles only the pedestrians within this many metres as
    /// neighbours (`pedestrian_neighbor_radius_m`; the network is
    /// unchanged, so --init weights load as they are).
    #[arg(long, value_name = "M")]
    pub pedestrian_neighbor_radius_m: Option<f64>,
    /// Show vehicles only the pedestrians on the roadway (on a crossing or
    /// a vehicle lane, not on sidewalks or walking areas) as neighbours
    /// (`pedestrian_neighbors_on_roadway`; the network is unchanged, so
    /// --init weights load as they are).
    #[arg(long)]
    pub pedestrians_on_roadway: bool,
    /// Weigh the agents whose truth turns, U-turns or ends more than 5 m
    /// sideways by this much in the loss (`manoeuvre_loss_weight`; 1: all
    /// alike). A weight below 0 or not finite is an error.
    #[arg(long, value_name = "W", default_value_t = 1.0)]
    pub manoeuvre_loss_weight: f64,
    /// The peak learning rate as a multiple of the recipe's (default 1,
    /// and a quarter with --init). Must be finite and > 0.
    #[arg(long, value_name = "F")]
    pub learning_rate_factor: Option<f64>,
    /// Continue from the checkpoint in --out.
    #[arg(long)]
    pub resume: bool,
    /// A module variant of the preset: traj, goal, goal+wp, full (paper
    /// Table III), learned-goal (Table IV), or an ablation name such as
    /// goal=learned4, wp=2hz, tta=nomask1.
    #[arg(long, default_value = "full")]
    pub variant: String,
    /// Train on at most this many samples of each --train folder, evenly
    /// spaced over its sorted order (for ablations at a size that fits the
    /// machine).
    #[arg(long)]
    pub limit: Option<usize>,
    /// Hold every training sample in memory instead of reading each from
    /// the sample cache when its batch comes (the same samples and order,
    /// so the same run; only memory and time differ).
    #[arg(long)]
    pub in_memory: bool,
}

/// At most `limit` items, evenly spaced: item i is kept when
/// `i * limit mod len < limit`, which holds for exactly `limit` of them.
fn evenly_spaced<T>(items: Vec<T>, limit: Option<usize>) -> Vec<T> {
    let len = items.len();
    match limit {
        Some(n) if n < len => items
            .into_iter()
            .enumerate()
            .filter(|(i, _)| i * n % len < n)
            .map(|(_, t)| t)
            .collect(),
        _ => items,
    }
}

/// The scenario folders of `root` (at most `limit`, evenly spaced).
fn scenario_dirs(root: &Path, limit: Option<usize>) -> anyhow::Result<Vec<PathBuf>> {
    let dirs = evenly_spaced(find_scenario_dirs(root)?, limit);
    if dirs.is_empty() {
        bail!(
            "{}: no scenario folders (scenario_<id>.parquet + log_map_archive_<id>.json)",
            root.display()
        );
    }
    Ok(dirs)
}

fn report_load(root: &Path, what: &str, n: usize, t0: std::time::Instant, outcome: CacheOutcome) {
    let how = match outcome {
        CacheOutcome::Hit(dir) => format!("from the cache {}", dir.display()),
        CacheOutcome::Written(dir) => format!("converted, cached in {}", dir.display()),
        CacheOutcome::NotWritten(why) => format!("converted; not cached: {why}"),
    };
    eprintln!(
        "{}: {n} samples {what} in {:.1} s ({how})",
        root.display(),
        t0.elapsed().as_secs_f64()
    );
}

/// Every sample of `root`, in memory.
fn load_all(root: &Path, limit: Option<usize>) -> anyhow::Result<Vec<TrainSample>> {
    let dirs = scenario_dirs(root, limit)?;
    let t0 = std::time::Instant::now();
    let (samples, outcome) = load_samples_cached(root, &dirs)
        .with_context(|| format!("loading the samples of {}", root.display()))?;
    report_load(root, "loaded", samples.len(), t0, outcome);
    Ok(samples)
}

/// The training samples of `roots`, one after the other.
fn training_sets(
    roots: &[PathBuf],
    limit: Option<usize>,
    in_memory: bool,
) -> anyhow::Result<Box<dyn SampleSet>> {
    let sets = roots
        .iter()
        .map(|r| training_set(r, limit, in_memory))
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok(Box::new(ChainedSamples(sets)))
}

/// The training samples of `root`: in memory, or left in its sample cache
/// and read per batch.
fn training_set(
    root: &Path,
    limit: Option<usize>,
    in_memory: bool,
) -> anyhow::Result<Box<dyn SampleSet>> {
    if in_memory {
        return Ok(Box::new(load_all(root, limit)?));
    }
    let dirs = scenario_dirs(root, limit)?;
    let t0 = std::time::Instant::now();
    let (samples, outcome) = open_samples_cached(root, &dirs)
        .with_context(|| format!("indexing the samples of {}", root.display()))?;
    report_load(root, "indexed (read per batch)", samples.len(), t0, outcome);
    Ok(Box::new(samples))
}

pub fn run(args: &TrainArgs) -> anyhow::Result<()> {
    let w = args.manoeuvre_loss_weight;
    if !(w.is_finite() && w >= 0.0) {
        bail!("--manoeuvre-loss-weight {w}: a finite weight >= 0 is needed");
    }
    if let Some(f) = args.learning_rate_factor {
        if !(f.is_finite() && f > 0.0) {
            bail!("--learning-rate-factor {f}: a finite factor > 0 is needed");
        }
    }
    let mut cfg = PredictorConfig::preset(&args.preset)?.module_variant(&args.variant)?;
    cfg.lane_features.signals |= args.lane_signals;
    cfg.lane_features.speed_limits |= args.lane_speed_limits;
    cfg.lanes_keep_crossings |= args.lane_crossings;
    if args.pedestrian_neighbor_radius_m.is_some() {
        cfg.pedestrian_neighbor_radius_m = args.pedestrian_neighbor_radius_m;
    }
    cfg.pedestrian_neighbors_on_roadway |= args.pedestrians_on_roadway;
    let recipe = TrainConfig::for_preset(&args.preset);
    // A fine-tune's weights move less: a quarter of the rate unless told.
    let default_factor = if args.init.is_some() { 0.25 } else { 1.0 };
    let recipe = TrainConfig {
        learning_rate: recipe.learning_rate * args.learning_rate_factor.unwrap_or(default_factor),
        ..recipe
    };
    let tc = if args.init.is_some() {
        // A fine-tune: the goals are already learned (no teacher forcing,
        // no restart).
        TrainConfig {
            teacher_forcing_frac: 0.0,
            lr_restart_after_tf: false,
            ..recipe
        }
    } else {
        recipe
    };
    let tc = TrainConfig {
        epochs: args.epochs,
        batch_size: args.batch_size,
        seed: args.seed,
        manoeuvre_loss_weight: w,
        ..tc
    };
    let train_set = training_sets(&args.train, args.limit, args.in_memory)?;
    let val_set = load_all(&args.val, None)?;
    eprintln!(
        "training {} preset ({} variant) on {} samples, validating on {}; output in {}",
        args.preset,
        args.variant,
        train_set.len(),
        val_set.len(),
        args.out.display()
    );
    let (n_train, n_val) = (train_set.len(), val_set.len());
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    // A fine-tune keeps the architecture of the weights it starts from.
    let (cfg, init) = match &args.init {
        Some(path) => {
            let mut model =
                destine_predictor::model::Destine::load(path, &candle_core::Device::Cpu)
                    .with_context(|| format!("loading --init {}", path.display()))?;
            if args.lane_signals {
                model = model
                    .with_lane_signals()
                    .with_context(|| format!("adding lane signals to {}", path.display()))?;
            }
            if args.lane_speed_limits {
                model = model
                    .with_lane_speed_limits()
                    .with_context(|| format!("adding lane speed limits to {}", path.display()))?;
            }
            if args.lane_crossings {
                model = model.with_lane_crossings();
            }
            if let Some(r) = args.pedestrian_neighbor_radius_m {
                model = model
                    .with_pedestrian_neighbor_radius(r)
                    .with_context(|| format!("--pedestrian-neighbor-radius-m {r}"))?;
            }
            if args.pedestrians_on_roadway {
                model = model.with_pedestrian_neighbors_on_roadway(true);
            }
            eprintln!("starting from {} (its own config)", path.display());
            (model.config().clone(), Some(model))
        }
        None => (cfg, None),
    };
    let rec = Recorder::create(&args.out.join("curves.rrd"), "destine training")?;
    let mut log_err = None;
    let outcome = train(
        &cfg,
        &tc,
        train_set.as_ref(),
        &val_set,
        &args.out,
        args.resume,
        init,
        &mut |e| {
            let values = [
                ("train/loss", e.train_loss),
                ("val/loss", e.val_loss.unwrap_or(f64::NAN)),
                ("val/min_ade_m", e.val_min_ade_m.unwrap_or(f64::NAN)),
                ("val/min_fde_m", e.val_min_fde_m.unwrap_or(f64::NAN)),
                ("train/learning_rate", e.learning_rate),
            ];
            if let Err(err) = rec.log_scalars_at("epoch", e.epoch as i64, &values) {
                log_err.get_or_insert(err);
            }
            eprintln!(
                "epoch {:>3}: train loss {:.4}, val loss {}, val minFDE {} m, diversity {} m ({:.0} s, {:.1} windows/s with validation)",
                e.epoch,
                e.train_loss,
                e.val_loss.map_or("-".into(), |v| format!("{v:.4}")),
                e.val_min_fde_m.map_or("-".into(), |v| format!("{v:.3}")),
                e.val_diversity_m.map_or("-".into(), |v| format!("{v:.2}")),
                e.wall_s,
                (n_train + n_val) as f64 / e.wall_s.max(1e-9)
            );
        },
    )?;
    rec.flush()?;
    if let Some(e) = log_err {
        return Err(e.into());
    }
    write_curves(&args.out.join("curves.csv"), &outcome.history)?;
    println!(
        "best epoch {:?}; weights {} (config beside it); curves in {}",
        outcome.best_epoch,
        outcome.best_path.display(),
        args.out.join("curves.csv").display()
    );
    Ok(())
}

/// `destine average`: the parameter-wise mean of `weights` into `out`.
pub fn average(weights: &[PathBuf], out: &Path) -> anyhow::Result<()> {
    let models = weights
        .iter()
        .map(|p| {
            destine_predictor::model::Destine::load(p, &candle_core::Device::Cpu)
                .with_context(|| format!("loading the weights {}", p.display()))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mean = destine_predictor::model::Destine::mean_of(&models)
        .context("averaging the weights (they must share one config)")?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    mean.save(out)
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "averaged {} weights files into {}",
        weights.len(),
        out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::evenly_spaced;

    #[test]
    fn evenly_spaced_keeps_exactly_the_limit() {
        let v: Vec<usize> = (0..10).collect();
        assert_eq!(evenly_spaced(v.clone(), Some(3)), vec![0, 4, 7]);
        assert_eq!(evenly_spaced(v.clone(), Some(0)), Vec::<usize>::new());
        assert_eq!(evenly_spaced(v.clone(), None), v);
        assert_eq!(evenly_spaced(v.clone(), Some(20)), v);
        for n in 1..10 {
            assert_eq!(evenly_spaced(v.clone(), Some(n)).len(), n);
        }
    }
}
