//! `destine eval`: open-loop scoring of Argoverse 2 scenario folders (real AV2
//! data or a `destine harvest` dataset), either with one of our predictors or
//! with another tool's predictions in the AV2 submission layout.
//!
//! # The horizon
//!
//! One horizon is scored for every agent, and the report says which
//! (`horizon_s`, `horizon_steps`, `horizon_from`):
//! - `--horizon-s S`: the first `S` seconds (a multiple of 0.1 s);
//! - else, for `--predictions`: the whole future of the files (AV2: 60 steps,
//!   6 s, as the official evaluation), the same in every scenario;
//! - else, for `--predictor`: the predictor's own 3 s ([`T_PRED`] steps).
//!
//! A scenario with fewer future steps than the horizon, and a predicted
//! trajectory shorter than it, are errors (never scored on what is there).
//!
//! # Off-road
//!
//! Vehicles' off-road rates (HOR, SOR) are against the map's drivable areas
//! and lane outlines; pedestrians' against its `walkable_areas` (harvested
//! maps), as in the closed loop, and not at all where the archive has none
//! (AV2's own: no sidewalks there).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use destine_predictor::dataset::{
    check_trajectory_horizon, find_scenario_dirs, future_steps_in_file, observed_current_timestep,
    read_scenario_dir, read_submission, sample_from_scenario, track_future, Av2ObjectType,
    CenterlineSource, DrivablePolygons,
};
use destine_predictor::metrics::{
    DrivableArea, KMetrics, MetricsAccumulator, MetricsSummary, DE_SECONDS,
};
use destine_predictor::trajectory_type::{classify, TrajectoryType};
use destine_predictor::{AgentPrediction, AgentState, Predictor, DT_S, T_PRED};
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
    /// Score the first S seconds after t = 0 (a multiple of 0.1 s). Default:
    /// the whole future of the files with `--predictions` (AV2: 6 s), the
    /// predictor's own 3 s with `--predictor`.
    #[arg(long, value_name = "S")]
    pub horizon_s: Option<f64>,
    /// Write the result as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write one CSV row per scored agent here: its K = 1 and K = 6 errors,
    /// the best mode and its endpoint error along and across the agent's
    /// heading, the truth's displacement and the modes' diversity.
    #[arg(long, value_name = "CSV")]
    pub agents_csv: Option<PathBuf>,
    /// Snap DESTINE's vehicle modes onto lane centre lines within this many
    /// metres (0: off; default 2.5).
    #[arg(long, value_name = "M", conflicts_with = "predictions")]
    pub lane_snap_m: Option<f64>,
}

/// Where the scored horizon came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum HorizonFrom {
    /// The whole future of the scenario files (`--predictions`).
    Data,
    /// The predictor's own horizon (`--predictor`).
    Predictor,
    /// `--horizon-s`.
    HorizonS,
}

/// `--horizon-s S` as a step count: `S` must be a positive multiple of
/// [`DT_S`].
pub fn horizon_steps_from_s(horizon_s: f64) -> anyhow::Result<usize> {
    let steps = horizon_s / DT_S;
    if !(horizon_s.is_finite() && horizon_s > 0.0) || (steps - steps.round()).abs() > 1e-6 {
        bail!("--horizon-s {horizon_s}: must be a positive multiple of {DT_S} s");
    }
    Ok(steps.round() as usize)
}

/// The JSON `destine eval --json F` writes.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub data: PathBuf,
    /// The predictor's name, or `predictions` for an external file.
    pub predictor: String,
    /// What predicted (weights, hash, lane snapping); absent for a
    /// submission file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub predictor_info: Option<destine_predictor::PredictorInfo>,
    /// The submission file scored, if any.
    pub predictions: Option<PathBuf>,
    /// Scenario folders scored.
    pub scenarios: usize,
    /// Scored agents (scored + focal tracks present at t = 0) evaluated.
    pub agents: usize,
    /// Scored agents the predictions had no entry for (not counted in the metrics).
    pub agents_missing: usize,
    /// The scored horizon, seconds after t = 0 (`horizon_steps` x 0.1 s).
    pub horizon_s: f64,
    /// The scored horizon, steps at 10 Hz (AV2 submissions: 60).
    pub horizon_steps: usize,
    /// What set the horizon: `data` (the files' whole future), `predictor`
    /// (its own 3 s) or `horizon-s` (`--horizon-s`).
    pub horizon_from: HorizonFrom,
    pub metrics: MetricsSummary,
    /// The same per AV2 object type of the scored tracks (`vehicle`, `bus`,
    /// `motorcyclist`, `cyclist`, `pedestrian`, ...).
    pub by_class: std::collections::BTreeMap<String, MetricsSummary>,
    /// The same per trajectory type of the truth (WOMD's: `stationary`,
    /// `straight`, `left_turn`, ...; [`destine_predictor::trajectory_type`]),
    /// over every class.
    pub by_trajectory_type: std::collections::BTreeMap<String, MetricsSummary>,
    pub wall_s: f64,
}

enum Source {
    Model(Box<dyn Predictor>),
    /// The predictions of a submission file, and the file.
    Submission(destine_predictor::dataset::Submission, PathBuf),
}

/// `--predictor NAME [--weights F]` -> a predictor (through the CLI's shared
/// predictor factory: `destine` loads the weights, else the shipped ones).
fn make_predictor(
    name: &str,
    weights: Option<&Path>,
    lane_snap_m: Option<f64>,
) -> anyhow::Result<Box<dyn Predictor>> {
    match crate::predictors::make(name, weights, lane_snap_m)? {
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

/// `pred` with every mode cut to its first `steps` points (the metrics read
/// only the modes and probabilities).
fn cut_to_horizon(pred: &AgentPrediction, steps: usize) -> AgentPrediction {
    AgentPrediction {
        id: pred.id.clone(),
        modes: pred
            .modes
            .iter()
            .map(|m| m[..steps.min(m.len())].to_vec())
            .collect(),
        scales_m: Vec::new(),
        probabilities: pred.probabilities.clone(),
        goals: Vec::new(),
        waypoints: Vec::new(),
    }
}

/// Scores every scored agent of every scenario under `args.data`.
pub fn evaluate(args: &EvalArgs) -> anyhow::Result<EvalReport> {
    let started = Instant::now();
    let given_steps = args.horizon_s.map(horizon_steps_from_s).transpose()?;
    let source = match &args.predictions {
        Some(p) => Source::Submission(read_submission(p)?, p.clone()),
        None => Source::Model(make_predictor(
            &args.predictor,
            args.weights.as_deref(),
            args.lane_snap_m,
        )?),
    };
    let horizon_from = match (given_steps, &source) {
        (Some(_), _) => HorizonFrom::HorizonS,
        (None, Source::Submission(..)) => HorizonFrom::Data,
        (None, Source::Model(_)) => HorizonFrom::Predictor,
    };
    // (steps, the folder that set them)
    let mut horizon: Option<(usize, PathBuf)> = match (given_steps, &source) {
        (Some(n), _) => Some((n, PathBuf::from("--horizon-s"))),
        (None, Source::Model(_)) => Some((T_PRED, PathBuf::from("the predictor"))),
        (None, Source::Submission(..)) => None,
    };
    let dirs = find_scenario_dirs(&args.data)
        .with_context(|| format!("searching {} for scenarios", args.data.display()))?;
    if dirs.is_empty() {
        bail!(
            "{}: no scenario folders (scenario_<id>.parquet + log_map_archive_<id>.json)",
            args.data.display()
        );
    }
    let mut rows = args
        .agents_csv
        .as_deref()
        .map(crate::eval_agents::AgentCsv::create)
        .transpose()?;
    let mut acc = MetricsAccumulator::new();
    let mut by_class: std::collections::BTreeMap<String, MetricsAccumulator> =
        std::collections::BTreeMap::new();
    let mut by_type: std::collections::BTreeMap<TrajectoryType, MetricsAccumulator> =
        std::collections::BTreeMap::new();
    let mut agents = 0usize;
    let mut missing = 0usize;
    for dir in &dirs {
        let (scenario, map) = read_scenario_dir(dir)?;
        let current = observed_current_timestep(&scenario)
            .with_context(|| format!("{}: focal track has no observed state", dir.display()))?;
        let sample = sample_from_scenario(&scenario, &map, current, CenterlineSource::default())?;
        let in_file = future_steps_in_file(&scenario, current);
        let steps = match &horizon {
            Some((steps, from)) => {
                if in_file < *steps {
                    bail!(
                        "{}: scenario {} has {in_file} steps ({:.1} s) after its current \
                         timestep {current}, fewer than the horizon of {steps} steps ({:.1} s) \
                         set by {}; pass a shorter --horizon-s",
                        dir.display(),
                        scenario.scenario_id,
                        in_file as f64 * DT_S,
                        *steps as f64 * DT_S,
                        from.display()
                    );
                }
                *steps
            }
            None => {
                if in_file == 0 {
                    bail!(
                        "{}: scenario {} has no step after its current timestep {current} to \
                         score",
                        dir.display(),
                        scenario.scenario_id
                    );
                }
                horizon = Some((in_file, dir.clone()));
                in_file
            }
        };
        if horizon_from == HorizonFrom::Data && in_file != steps {
            let first = horizon.as_ref().map(|h| h.1.display().to_string());
            bail!(
                "{}: scenario {} has {in_file} future steps, {} has {steps}: the horizon \
                 follows the data only where every scenario has the same future; pass \
                 --horizon-s to score a common horizon",
                dir.display(),
                scenario.scenario_id,
                first.unwrap_or_default()
            );
        }
        let tracks: HashMap<&str, &destine_predictor::dataset::Av2Track> = scenario
            .tracks
            .iter()
            .map(|t| (t.track_id.as_str(), t))
            .collect();
        let drivable = DrivablePolygons::from_av2_map(&map);
        // People are scored off-road against the walkable area, where the
        // archive has one (harvested maps), else not at all.
        let walkable = DrivablePolygons::walkable_from_av2_map(&map);
        let scored: Vec<usize> = (0..sample.scene.agents.len())
            .filter(|&i| sample.scored[i])
            .collect();
        let model_prediction = match &source {
            Source::Model(p) => Some(p.predict(&sample.scene).with_context(|| {
                format!("{}: predicting scenario {}", p.name(), scenario.scenario_id)
            })?),
            Source::Submission(..) => None,
        };
        for &i in &scored {
            let id = sample.scene.agents[i].id.as_str();
            let pred = match (&source, &model_prediction) {
                (Source::Model(_), Some(prediction)) => prediction.agents.get(i),
                (Source::Submission(sub, _), _) => sub
                    .get(&scenario.scenario_id)
                    .and_then(|tracks| tracks.get(id)),
                (Source::Model(_), None) => None,
            };
            let Some(pred) = pred else {
                missing += 1;
                continue;
            };
            match &source {
                Source::Submission(_, path) => {
                    check_trajectory_horizon(path, &scenario.scenario_id, pred, steps)?;
                }
                Source::Model(p) => {
                    if let Some((k, mode)) =
                        pred.modes.iter().enumerate().find(|(_, m)| m.len() < steps)
                    {
                        bail!(
                            "{}: predictor {} gave agent {id} of scenario {} a mode {k} of {} \
                             points, the scored horizon is {steps} steps ({:.1} s)",
                            dir.display(),
                            p.name(),
                            scenario.scenario_id,
                            mode.len(),
                            steps as f64 * DT_S
                        );
                    }
                }
            }
            let track = tracks.get(id).with_context(|| {
                format!(
                    "{}: scenario {}: no track {id} (a scene agent)",
                    dir.display(),
                    scenario.scenario_id
                )
            })?;
            let truth = track_future(track, current, steps);
            let cut = cut_to_horizon(pred, steps);
            let area: Option<&dyn DrivableArea> = if track.object_type == Av2ObjectType::Pedestrian
            {
                walkable.as_ref().map(|w| w as &dyn DrivableArea)
            } else {
                Some(&drivable)
            };
            let (k1, k6) = acc.add_agent_states(&cut, &truth, area);
            acc.add_diversity(&cut);
            let class = by_class
                .entry(track.object_type.as_str().to_owned())
                .or_default();
            class.add_scores(&k1, &k6);
            class.add_diversity(&cut);
            let start = track
                .state_at(current)
                .map_or(AgentState::INVALID, |s| s.to_agent_state());
            let kind = classify(&start, &truth);
            if let Some(kind) = kind {
                let of_type = by_type.entry(kind).or_default();
                of_type.add_scores(&k1, &k6);
                of_type.add_diversity(&cut);
            }
            if let Some(rows) = rows.as_mut() {
                rows.write(
                    (&scenario.scenario_id, id, track.object_type.as_str()),
                    kind.map(TrajectoryType::as_str),
                    &start,
                    &truth,
                    &cut,
                    &k1,
                    &k6,
                )?;
            }
            agents += 1;
        }
    }
    if let Some(rows) = rows {
        rows.finish()?;
    }
    let horizon_steps = horizon.map_or(0, |h| h.0);
    if missing > 0 {
        eprintln!("warning: {missing} scored agents have no prediction and are not counted");
    }
    let (predictor, predictor_info) = match &source {
        Source::Model(p) => (p.name().to_owned(), Some(p.info())),
        Source::Submission(..) => ("predictions".to_owned(), None),
    };
    Ok(EvalReport {
        data: args.data.clone(),
        predictor,
        predictor_info,
        predictions: args.predictions.clone(),
        scenarios: dirs.len(),
        agents,
        agents_missing: missing,
        horizon_s: (horizon_steps as f64 * DT_S * 1e6).round() / 1e6,
        horizon_steps,
        horizon_from,
        metrics: acc.summary(),
        by_class: by_class
            .iter()
            .map(|(k, v)| (k.clone(), v.summary()))
            .collect(),
        by_trajectory_type: by_type
            .iter()
            .map(|(k, v)| (k.as_str().to_owned(), v.summary()))
            .collect(),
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

/// The metrics as a two-column table (K = 1, K = 6); minDE at every whole
/// second of the horizon.
pub fn table(r: &EvalReport) -> String {
    let de: [(&str, MetricGetter); DE_SECONDS] = [
        ("minDE@1s (m)", |m| m.min_de_1s_m),
        ("minDE@2s (m)", |m| m.min_de_2s_m),
        ("minDE@3s (m)", |m| m.min_de_3s_m),
        ("minDE@4s (m)", |m| m.min_de_4s_m),
        ("minDE@5s (m)", |m| m.min_de_5s_m),
        ("minDE@6s (m)", |m| m.min_de_6s_m),
    ];
    let whole_seconds = (r.horizon_steps / 10).clamp(1, DE_SECONDS);
    let mut rows: Vec<(&str, MetricGetter)> = vec![
        ("minADE (m)", |m| m.min_ade_m),
        ("minFDE (m)", |m| m.min_fde_m),
        ("miss rate", |m| m.miss_rate),
        ("brier-minFDE (m)", |m| m.brier_min_fde_m),
    ];
    rows.extend_from_slice(&de[..whole_seconds]);
    rows.push(("HOR (%)", |m| m.hor_pct));
    rows.push(("SOR (%)", |m| m.sor_pct));
    let mut s = format!(
        "{}: {} scenarios, {} scored agents ({} without prediction), predictor {}, \
         horizon {:.1} s ({} steps, from {})\n",
        r.data.display(),
        r.scenarios,
        r.agents,
        r.agents_missing,
        r.predictor,
        r.horizon_s,
        r.horizon_steps,
        match r.horizon_from {
            HorizonFrom::Data => "the data",
            HorizonFrom::Predictor => "the predictor",
            HorizonFrom::HorizonS => "--horizon-s",
        }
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
    breakdown(&mut s, "class", &r.by_class);
    breakdown(&mut s, "trajectory type", &r.by_trajectory_type);
    s
}

/// Rows of agents, K = 1 and K = 6 minFDE and K = 6 miss rate per key of
/// `by` (nothing when empty).
fn breakdown(s: &mut String, what: &str, by: &std::collections::BTreeMap<String, MetricsSummary>) {
    if by.is_empty() {
        return;
    }
    s.push_str(&format!(
        "{what:<16}{:>8}{:>10}{:>12}{:>10}\n",
        "agents", "minFDE@1", "minFDE@6", "MR@6"
    ));
    for (key, m) in by {
        s.push_str(&format!(
            "{key:<16}{:>8}{}  {}{}\n",
            m.k6.count,
            cell(m.k1.min_fde_m),
            cell(m.k6.min_fde_m),
            cell(m.k6.miss_rate)
        ));
    }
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
