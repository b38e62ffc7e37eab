//! The recording's layout keeps up with a busy scene: whole steps written as
//! columns (one row a step, a handful of chunks per entity), scores as
//! numbers, and a size per simulated second that stays small at 140 agents
//! (measured in bytes, not timed).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::Path;

use destine_predictor::metrics::{MetricsAccumulator, MetricsSummary};
use destine_predictor::{AgentKind, AgentPrediction, AgentState, T_PRED};
use destine_sim::record::{Recorder, ScoreRow, FLUSH_EVERY_STEPS};
use destine_sim::rrd_read;

const AGENTS: usize = 140;
const STEPS: u64 = 200;
const DT: f64 = 0.1;

/// A city-like agent: on a 2 km grid, a third of them queued at signals
/// (standing), the others at 5..15 m/s, gently turning. (In cologne8's
/// recording, cv, the modes compress as if about a third stood.)
fn state(a: usize, step: u64) -> AgentState {
    let t = step as f64 * DT;
    let (x0, y0) = ((a * 137 % 2000) as f64, (a * 71 % 2000) as f64);
    let v = if a.is_multiple_of(3) {
        0.0
    } else {
        5.0 + (a % 11) as f64
    };
    let h = (a as f64 * 0.7) + 0.02 * t;
    AgentState {
        x_m: x0 + v * t * h.cos(),
        y_m: y0 + v * t * h.sin(),
        heading_rad: h,
        speed_mps: v,
        valid: true,
    }
}

/// Constant velocity from the state at `made`: one mode, its end the goal.
fn prediction(a: usize, made: u64) -> AgentPrediction {
    let s = state(a, made);
    let mode: Vec<[f64; 2]> = (1..=T_PRED)
        .map(|k| {
            let d = s.speed_mps * k as f64 * DT;
            [
                s.x_m + d * s.heading_rad.cos(),
                s.y_m + d * s.heading_rad.sin(),
            ]
        })
        .collect();
    AgentPrediction {
        id: format!("veh_{a}_{}", a * 7919 % 1000),
        goals: vec![mode[T_PRED - 1]],
        modes: vec![mode],
        scales_m: Vec::new(),
        probabilities: vec![1.0],
        waypoints: Vec::new(),
    }
}

struct Written {
    scores: Vec<ScoreRow>,
    overall: MetricsSummary,
}

/// The driver's loop, for `AGENTS` agents over `STEPS` steps: boxes every
/// step, a prediction of every agent every step, scores from step `T_PRED`.
/// `finish`: flush; otherwise the recorder is dropped as it is.
fn write(path: &Path, finish: bool) -> Written {
    let rec = Recorder::create(path, "layout test").unwrap();
    rec.log_json_static("run", r#"{"scenario":"layout","seed":1,"predictor":"cv"}"#)
        .unwrap();
    let mut acc = MetricsAccumulator::new();
    let mut pending: BTreeMap<u64, Vec<(usize, AgentPrediction)>> = BTreeMap::new();
    let mut scores = Vec::new();
    for step in 1..=STEPS {
        let t = step as f64 * DT;
        rec.set_step(step, t).unwrap();
        for a in 0..AGENTS {
            let kind = if a.is_multiple_of(9) {
                AgentKind::Bus
            } else {
                AgentKind::Passenger
            };
            rec.log_agent(&prediction(a, 0).id, kind, &state(a, step), 4.5, 1.8)
                .unwrap();
        }
        let preds: Vec<(usize, AgentPrediction)> =
            (0..AGENTS).map(|a| (a, prediction(a, step))).collect();
        rec.log_predictions(preds.iter().map(|(_, p)| p)).unwrap();
        pending.insert(step, preds);
        let made = step.saturating_sub(T_PRED as u64);
        if let Some(preds) = pending.remove(&made) {
            for (a, pred) in preds {
                let truth: Vec<AgentState> = (made + 1..=step)
                    .map(|s| {
                        let mut st = state(a, s);
                        st.y_m += 0.3 * ((s as f64) * 0.1).sin();
                        st
                    })
                    .collect();
                let (k1, k6) = acc.add_agent_states(&pred, &truth, None);
                let diversity_m = destine_predictor::metrics::prediction_diversity(&pred);
                acc.diversity_m.add(diversity_m);
                let row = ScoreRow {
                    agent: pred.id,
                    made_step: made,
                    made_time_s: made as f64 * DT,
                    matured_step: step,
                    matured_time_s: (t * 1e9).round() / 1e9,
                    behaviour: "none".into(),
                    k1,
                    k6,
                    diversity_m,
                };
                rec.log_score(row.clone()).unwrap();
                scores.push(row);
            }
            rec.log_metrics(&acc.summary()).unwrap();
        }
    }
    if finish {
        rec.flush().unwrap();
    }
    drop(rec);
    Written {
        scores,
        overall: acc.summary(),
    }
}

#[test]
fn a_busy_scene_costs_little_per_simulated_second() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("busy.rrd");
    let w = write(&path, true);
    if let Ok(keep) = std::env::var("RRD_LAYOUT_KEEP") {
        std::fs::copy(&path, keep).unwrap();
    }
    let bytes = std::fs::metadata(&path).unwrap().len();
    let sim_s = STEPS as f64 * DT;
    let mb_per_sim_s = bytes as f64 / 1e6 / sim_s;
    eprintln!(
        "{AGENTS} agents, {STEPS} steps: {bytes} bytes, {mb_per_sim_s:.3} MB per simulated s"
    );
    // Issue 14: at most 0.5 MB per simulated second at ~140 vehicles.
    assert!(
        mb_per_sim_s <= 0.5,
        "{mb_per_sim_s:.3} MB per simulated second at {AGENTS} agents"
    );

    // Whole steps as columns: a few chunks per entity, one row a step.
    let chunks = rrd_read::chunk_order(&path).unwrap();
    let max_chunks = STEPS as usize / FLUSH_EVERY_STEPS + 1;
    for entity in ["agents", "predictions/modes", "predictions/goals", "scores"] {
        let temporal: Vec<usize> = chunks
            .iter()
            .filter(|(e, _, is_static)| e == entity && !is_static)
            .map(|(_, rows, _)| *rows)
            .collect();
        assert!(
            !temporal.is_empty() && temporal.len() <= max_chunks,
            "{entity}: {} chunks",
            temporal.len()
        );
        let rows: usize = temporal.iter().sum();
        let want = if entity == "scores" {
            (STEPS - T_PRED as u64) as usize
        } else {
            STEPS as usize
        };
        assert_eq!(rows, want, "{entity}: one row a step");
    }
    assert!(
        !chunks.iter().any(|(e, _, _)| e.starts_with("agents/")),
        "no entity per agent"
    );

    // Scores are numbers, read back exactly.
    let c = rrd_read::read_recording(&path).unwrap();
    let scores = &c.entities["scores"];
    assert!(!scores.archetypes.contains("TextLog"), "{scores:?}");
    for field in ["agent", "made_step", "values", "value_names"] {
        assert!(
            scores
                .components
                .contains(&format!("destine.Score:{field}")),
            "{field}: {scores:?}"
        );
    }
    assert_eq!(c.scores.len(), w.scores.len());
    // Undefined metrics are NaN (never equal): compare as JSON (null).
    let json = |rows: &[ScoreRow]| -> Vec<String> {
        rows.iter()
            .map(|r| serde_json::to_string(r).unwrap())
            .collect()
    };
    assert_eq!(json(&c.scores), json(&w.scores), "every score, exactly");
    assert_eq!(c.agents.len(), AGENTS);
    let r = rrd_read::inspect_contents(&c);
    assert_eq!(r.metrics, w.overall);
}

#[test]
fn a_recorder_dropped_without_flush_keeps_its_buffered_steps() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dropped.rrd");
    let w = write(&path, false);
    let c = rrd_read::read_recording(&path).unwrap();
    assert_eq!(c.step_range.map(|r| r.max), Some(STEPS as i64));
    assert_eq!(c.scores.len(), w.scores.len());
}
