//! `destine eval --agents-csv F`: one CSV row per scored agent, to find out
//! which agents a predictor misses and how: the K = 1 and K = 6 errors, the
//! best mode, its endpoint error split along and across the agent's heading
//! at t = 0 (too far / too short against off to the side) and against the
//! path the truth drove (timing against route), and the truth's own
//! displacement. The rows are written as the agents are scored, so a run
//! stopped by a bad scenario keeps the rows before it.

use std::fs::File;
use std::path::{Path, PathBuf};

use anyhow::Context;
use destine_predictor::metrics::{
    final_error_along_across, final_error_along_path, prediction_diversity, top_k_modes,
    truth_from_states, AgentScore,
};
use destine_predictor::{AgentPrediction, AgentState};
use serde::Serialize;

/// One scored agent. Metres and seconds; empty cells where a value is
/// undefined (no valid truth step to compare, a single mode).
#[derive(Debug, Clone, Serialize)]
pub struct AgentRow<'a> {
    pub scenario_id: &'a str,
    pub track_id: &'a str,
    /// The AV2 object type (`vehicle`, `bus`, `pedestrian`, ...).
    pub object_type: &'a str,
    /// WOMD's trajectory type of the truth ([`destine_predictor::trajectory_type`]).
    pub trajectory_type: Option<&'static str>,
    /// Speed at t = 0.
    pub speed_mps: f64,
    /// How far the truth ends from the agent's position at t = 0.
    pub truth_displacement_m: Option<f64>,
    /// The most probable mode's FDE.
    pub k1_fde_m: Option<f64>,
    /// The best of six modes' FDE, and whether it misses (> 2 m).
    pub k6_min_fde_m: Option<f64>,
    pub k6_miss: Option<bool>,
    /// The best mode (of six) and its probability among the six.
    pub k6_best_mode: Option<usize>,
    pub k6_best_probability: f64,
    /// The best mode's endpoint minus the truth's, along the heading at
    /// t = 0 (positive: ahead of the truth) and across it (positive: left).
    pub k6_along_m: Option<f64>,
    pub k6_across_m: Option<f64>,
    /// The best mode's endpoint against the path the truth drove
    /// ([`final_error_along_path`]): along it (negative: short, the timing is
    /// off) and off it (positive: left, the route is off).
    pub k6_path_along_m: Option<f64>,
    pub k6_path_off_m: Option<f64>,
    /// The least distance off the truth's path of any of the six modes'
    /// endpoints: small where some mode took the right route, however timed.
    pub k6_route_off_m: Option<f64>,
    /// Mean pairwise distance of the modes' endpoints.
    pub diversity_m: Option<f64>,
}

/// The CSV file of `--agents-csv`, written row by row.
pub struct AgentCsv {
    path: PathBuf,
    writer: csv::Writer<File>,
}

impl AgentCsv {
    pub fn create(path: &Path) -> anyhow::Result<AgentCsv> {
        let writer = csv::Writer::from_path(path)
            .with_context(|| format!("--agents-csv: cannot create {}", path.display()))?;
        Ok(AgentCsv {
            path: path.to_owned(),
            writer,
        })
    }

    /// Writes the row of one agent: `pred` cut to the scored horizon, `truth`
    /// its `[horizon]` future states, `start` its state at t = 0.
    #[allow(clippy::too_many_arguments)]
    pub fn write(
        &mut self,
        (scenario_id, track_id, object_type): (&str, &str, &str),
        trajectory_type: Option<&'static str>,
        start: &AgentState,
        truth: &[AgentState],
        pred: &AgentPrediction,
        k1: &AgentScore,
        k6: &AgentScore,
    ) -> anyhow::Result<()> {
        let (truth_xy, truth_valid) = truth_from_states(truth);
        let truth_end = truth_xy
            .iter()
            .zip(&truth_valid)
            .rev()
            .find(|(_, v)| **v)
            .map(|(p, _)| *p);
        let split = k6.best_mode.and_then(|b| {
            let mode = pred.modes.get(b)?;
            final_error_along_across(mode, &truth_xy, &truth_valid, start.heading_rad)
        });
        // The path starts where the agent stands at t = 0.
        let start_xy = start.valid.then_some([start.x_m, start.y_m]);
        let on_path =
            |mode: &[[f64; 2]]| final_error_along_path(mode, &truth_xy, &truth_valid, start_xy?);
        let path = k6.best_mode.and_then(|b| on_path(pred.modes.get(b)?));
        let route_off_m = top_k_modes(&pred.probabilities, 6)
            .into_iter()
            .filter_map(|k| on_path(pred.modes.get(k)?).map(|e| e[1].abs()))
            .min_by(f64::total_cmp);
        let row = AgentRow {
            scenario_id,
            track_id,
            object_type,
            trajectory_type,
            speed_mps: start.speed_mps,
            truth_displacement_m: truth_end
                .filter(|_| start.valid)
                .map(|e| (e[0] - start.x_m).hypot(e[1] - start.y_m)),
            k1_fde_m: k1.min_fde_m.get(),
            k6_min_fde_m: k6.min_fde_m.get(),
            k6_miss: k6.miss.get().map(|m| m > 0.5),
            k6_best_mode: k6.best_mode,
            k6_best_probability: k6.p_best,
            k6_along_m: split.map(|s| s[0]),
            k6_across_m: split.map(|s| s[1]),
            k6_path_along_m: path.map(|e| e[0]),
            k6_path_off_m: path.map(|e| e[1]),
            k6_route_off_m: route_off_m,
            diversity_m: prediction_diversity(pred).get(),
        };
        self.writer
            .serialize(row)
            .with_context(|| format!("--agents-csv: writing {}", self.path.display()))
    }

    pub fn finish(mut self) -> anyhow::Result<()> {
        self.writer
            .flush()
            .with_context(|| format!("--agents-csv: writing {}", self.path.display()))
    }
}
