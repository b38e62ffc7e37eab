//! The per-prediction scores of a recording: [`ScoreRow`], the one type the
//! driver scores into, the recorder writes and `inspect` reads back, and its
//! columnar form on the `scores` entity (numbers, one component per field).
//!
//! Each row of the `scores` entity is one step (the step the predictions
//! matured at, on the `step` and `sim_time` timelines) holding a batch of `M`
//! scored predictions; every component below has `M` instances:
//!
//! | component | arrow type | meaning |
//! |---|---|---|
//! | `destine.Score:agent` | Utf8 | agent id |
//! | `destine.Score:behaviour` | Utf8 | behaviour acting when it was made (`none`) |
//! | `destine.Score:made_step` | UInt64 | step the prediction was made at |
//! | `destine.Score:made_time_s` | Float64 | simulation time it was made at, s |
//! | `destine.Score:k{1,6}_best_mode` | UInt32, null = none | best mode index |
//! | `destine.Score:k{1,6}_p_best` | Float64 | best mode's renormalized probability (NaN: none) |
//! | `destine.Score:k{1,6}_min_ade_m`, `_min_fde_m`, `_miss`, `_brier_min_fde_m` | Float64, null = undefined | metrics, m (miss: 0 or 1) |
//! | `destine.Score:k{1,6}_min_de_{1..6}s_m` | Float64, null = undefined | minDE at 1 s .. 6 s, m |
//! | `destine.Score:k{1,6}_offroad_checked`, `_offroad_outside` | UInt64, null = no drivable area | off-road point counts of the top-1 mode |
//!
//! The values are the exact `f64`s the driver scored, so summaries
//! recomputed from them equal the run's.

use std::sync::Arc;

use destine_predictor::metrics::{AgentScore, MetricResult, OffroadCounts, DE_SECONDS};
use rerun::external::arrow::array::{
    Array, ArrayRef, AsArray, Float64Array, StringArray, UInt32Array, UInt64Array,
};
use rerun::external::arrow::datatypes::{Float64Type, UInt32Type, UInt64Type};
use rerun::{ComponentDescriptor, ComponentIdentifier, SerializedComponentBatch};
use serde::{Deserialize, Serialize};

/// The archetype name of the `scores` components.
pub const SCORE_ARCHETYPE: &str = "destine.Score";

/// One scored prediction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreRow {
    pub agent: String,
    /// The step and simulation time (s) the prediction was made at.
    pub made_step: u64,
    pub made_time_s: f64,
    /// The step and simulation time (s) it matured (was scored) at: the
    /// `scores` row it is logged in.
    pub matured_step: u64,
    pub matured_time_s: f64,
    /// The behaviour acting on the agent when it was made, or `none`.
    pub behaviour: String,
    pub k1: AgentScore,
    pub k6: AgentScore,
}

/// The component identifier of a `scores` field (`destine.Score:<field>`).
pub fn score_component(field: &str) -> ComponentIdentifier {
    ComponentIdentifier::from_archetype_field(SCORE_ARCHETYPE.into(), field)
}

fn component_name(field: &str) -> String {
    score_component(field).as_str().to_owned()
}

fn descriptor(field: &str) -> ComponentDescriptor {
    ComponentDescriptor::partial(score_component(field)).with_archetype(SCORE_ARCHETYPE.into())
}

/// The metric fields of one K (`destine.Score:k1_<name>`).
const METRIC_NAMES: [&str; 4 + DE_SECONDS] = [
    "min_ade_m",
    "min_fde_m",
    "miss",
    "brier_min_fde_m",
    "min_de_1s_m",
    "min_de_2s_m",
    "min_de_3s_m",
    "min_de_4s_m",
    "min_de_5s_m",
    "min_de_6s_m",
];

/// The metric `METRIC_NAMES[j]` of a score.
fn metric_at(s: &AgentScore, j: usize) -> MetricResult {
    match j {
        0 => s.min_ade_m,
        1 => s.min_fde_m,
        2 => s.miss,
        3 => s.brier_min_fde_m,
        n => s
            .min_de_m
            .get(n - 4)
            .copied()
            .unwrap_or(MetricResult::UNDEFINED),
    }
}

const KS: [&str; 2] = ["k1", "k6"];

fn score_of(row: &ScoreRow, k: &str) -> AgentScore {
    if k == "k1" {
        row.k1
    } else {
        row.k6
    }
}

/// The `scores` component batches of `rows` (`M` instances each), in the
/// layout of the module docs.
pub fn score_batches(rows: &[ScoreRow]) -> Vec<SerializedComponentBatch> {
    let mut out = Vec::new();
    let mut push = |field: &str, array: ArrayRef| {
        out.push(SerializedComponentBatch::new(array, descriptor(field)));
    };
    push(
        "agent",
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| r.agent.as_str()),
        )),
    );
    push(
        "behaviour",
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| r.behaviour.as_str()),
        )),
    );
    push(
        "made_step",
        Arc::new(UInt64Array::from_iter_values(
            rows.iter().map(|r| r.made_step),
        )),
    );
    push(
        "made_time_s",
        Arc::new(Float64Array::from_iter_values(
            rows.iter().map(|r| r.made_time_s),
        )),
    );
    for k in KS {
        let scores: Vec<AgentScore> = rows.iter().map(|r| score_of(r, k)).collect();
        push(
            &format!("{k}_best_mode"),
            Arc::new(UInt32Array::from_iter(scores.iter().map(|s| {
                s.best_mode.map(|m| u32::try_from(m).unwrap_or(u32::MAX))
            }))),
        );
        push(
            &format!("{k}_p_best"),
            Arc::new(Float64Array::from_iter_values(
                scores.iter().map(|s| s.p_best),
            )),
        );
        for (j, name) in METRIC_NAMES.iter().enumerate() {
            push(
                &format!("{k}_{name}"),
                Arc::new(Float64Array::from_iter(
                    scores.iter().map(|s| metric_at(s, j).get()),
                )),
            );
        }
        let counts = |f: fn(&OffroadCounts) -> usize| -> ArrayRef {
            Arc::new(UInt64Array::from_iter(scores.iter().map(|s| {
                s.offroad
                    .as_ref()
                    .map(|c| u64::try_from(f(c)).unwrap_or(u64::MAX))
            })))
        };
        push(
            &format!("{k}_offroad_checked"),
            counts(|c| c.points_checked),
        );
        push(
            &format!("{k}_offroad_outside"),
            counts(|c| c.points_outside),
        );
    }
    out
}

/// An all-undefined score (the field names of an empty batch).
const NO_SCORE: AgentScore = AgentScore {
    best_mode: None,
    p_best: f64::NAN,
    min_ade_m: MetricResult::UNDEFINED,
    min_fde_m: MetricResult::UNDEFINED,
    miss: MetricResult::UNDEFINED,
    brier_min_fde_m: MetricResult::UNDEFINED,
    min_de_m: [MetricResult::UNDEFINED; DE_SECONDS],
    offroad: None,
};

/// Why a `scores` batch could not be read back.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScoreColumnsError {
    #[error("`scores` has no `{0}` component (or of another type)")]
    Missing(String),
    #[error("`scores` component `{field}` has {got} instances, `agent` {want}")]
    Length {
        field: String,
        got: usize,
        want: usize,
    },
}

/// Reads the scored predictions of one `scores` row back; `batch(field)`
/// gives the row's batch of component `destine.Score:<field>`. `matured_step` and
/// `matured_time_s` are the row's time.
pub fn rows_from_batches(
    batch: impl Fn(&str) -> Option<ArrayRef>,
    matured_step: u64,
    matured_time_s: f64,
) -> Result<Vec<ScoreRow>, ScoreColumnsError> {
    let missing = |f: &str| ScoreColumnsError::Missing(component_name(f));
    let agent = batch("agent").ok_or_else(|| missing("agent"))?;
    let agent = agent
        .as_string_opt::<i32>()
        .ok_or_else(|| missing("agent"))?;
    let m = agent.len();
    let check = |field: &str, len: usize| {
        if len == m {
            Ok(())
        } else {
            Err(ScoreColumnsError::Length {
                field: component_name(field),
                got: len,
                want: m,
            })
        }
    };
    let strings = |field: &str| -> Result<Vec<String>, ScoreColumnsError> {
        let a = batch(field).ok_or_else(|| missing(field))?;
        let s = a.as_string_opt::<i32>().ok_or_else(|| missing(field))?;
        check(field, s.len())?;
        Ok(s.iter().map(|v| v.unwrap_or_default().to_owned()).collect())
    };
    let f64s = |field: &str| -> Result<Vec<Option<f64>>, ScoreColumnsError> {
        let a = batch(field).ok_or_else(|| missing(field))?;
        let v = a
            .as_primitive_opt::<Float64Type>()
            .ok_or_else(|| missing(field))?;
        check(field, v.len())?;
        Ok(v.iter().collect())
    };
    let u64s = |field: &str| -> Result<Vec<Option<u64>>, ScoreColumnsError> {
        let a = batch(field).ok_or_else(|| missing(field))?;
        let v = a
            .as_primitive_opt::<UInt64Type>()
            .ok_or_else(|| missing(field))?;
        check(field, v.len())?;
        Ok(v.iter().collect())
    };
    let u32s = |field: &str| -> Result<Vec<Option<u32>>, ScoreColumnsError> {
        let a = batch(field).ok_or_else(|| missing(field))?;
        let v = a
            .as_primitive_opt::<UInt32Type>()
            .ok_or_else(|| missing(field))?;
        check(field, v.len())?;
        Ok(v.iter().collect())
    };
    let agents: Vec<String> = agent
        .iter()
        .map(|v| v.unwrap_or_default().to_owned())
        .collect();
    let behaviours = strings("behaviour")?;
    let made_steps = u64s("made_step")?;
    let made_times = f64s("made_time_s")?;
    let mut per_k: Vec<Vec<AgentScore>> = Vec::new();
    for k in KS {
        let best = u32s(&format!("{k}_best_mode"))?;
        let p_best = f64s(&format!("{k}_p_best"))?;
        let metrics: Vec<Vec<Option<f64>>> = METRIC_NAMES
            .iter()
            .map(|n| f64s(&format!("{k}_{n}")))
            .collect::<Result<_, _>>()?;
        let checked = u64s(&format!("{k}_offroad_checked"))?;
        let outside = u64s(&format!("{k}_offroad_outside"))?;
        let metric = |j: usize, i: usize| -> MetricResult {
            metrics[j][i].map_or(MetricResult::UNDEFINED, MetricResult::defined)
        };
        let scores = (0..m)
            .map(|i| {
                let mut min_de_m = [MetricResult::UNDEFINED; DE_SECONDS];
                for (d, slot) in min_de_m.iter_mut().enumerate() {
                    *slot = metric(4 + d, i);
                }
                let count = |v: Option<u64>| usize::try_from(v.unwrap_or(0)).unwrap_or(usize::MAX);
                AgentScore {
                    best_mode: best[i].map(|b| usize::try_from(b).unwrap_or(usize::MAX)),
                    p_best: p_best[i].unwrap_or(f64::NAN),
                    min_ade_m: metric(0, i),
                    min_fde_m: metric(1, i),
                    miss: metric(2, i),
                    brier_min_fde_m: metric(3, i),
                    min_de_m,
                    offroad: match (checked[i], outside[i]) {
                        (None, None) => None,
                        (c, o) => Some(OffroadCounts {
                            points_checked: count(c),
                            points_outside: count(o),
                        }),
                    },
                }
            })
            .collect();
        per_k.push(scores);
    }
    let k6 = per_k.pop().unwrap_or_default();
    let k1 = per_k.pop().unwrap_or_default();
    Ok((0..m)
        .map(|i| ScoreRow {
            agent: agents[i].clone(),
            made_step: made_steps[i].unwrap_or(0),
            made_time_s: made_times[i].unwrap_or(f64::NAN),
            matured_step,
            matured_time_s,
            behaviour: behaviours[i].clone(),
            k1: k1.get(i).copied().unwrap_or(NO_SCORE),
            k6: k6.get(i).copied().unwrap_or(NO_SCORE),
        })
        .collect())
}

/// Every component identifier of the `scores` entity.
pub fn score_components() -> Vec<String> {
    score_batches(&[])
        .into_iter()
        .map(|b| b.descriptor.component.as_str().to_owned())
        .collect()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use destine_predictor::metrics::{score_agent, MetricInput};
    use destine_predictor::{AgentPrediction, T_PRED};

    fn json(r: &ScoreRow) -> String {
        serde_json::to_string(r).unwrap()
    }

    #[test]
    fn rows_round_trip_through_the_columns_undefined_metrics_included() {
        let pred = AgentPrediction {
            id: "a".into(),
            modes: vec![vec![[0.0, 0.0]; T_PRED], vec![[0.5, 0.1]; T_PRED]],
            scales_m: vec![],
            probabilities: vec![0.7, 0.3],
            goals: vec![],
            waypoints: vec![],
        };
        let truth: Vec<[f64; 2]> = vec![[1.0, 0.0]; T_PRED];
        // Only the first 5 steps realized: minDE@1s..3s are undefined.
        let short: Vec<bool> = (0..T_PRED).map(|i| i < 5).collect();
        let full = vec![true; T_PRED];
        let none = vec![false; T_PRED];
        let drivable = |xy: [f64; 2]| xy[0] > 0.2;
        let d: &dyn destine_predictor::metrics::DrivableArea = &drivable;
        let row = |agent: &str, valid: &[bool], off: bool| ScoreRow {
            agent: agent.into(),
            made_step: 3,
            made_time_s: 0.3,
            matured_step: 33,
            matured_time_s: 3.3,
            behaviour: "swerve".into(),
            k1: score_agent(&MetricInput::new(&pred, &truth, valid, 1, off.then_some(d))),
            k6: score_agent(&MetricInput::new(&pred, &truth, valid, 6, off.then_some(d))),
        };
        let rows = vec![
            row("a", &short, true),
            row("b.7", &full, false),
            row("c", &none, true),
        ];
        assert!(rows[0].k1.min_de_m[2].get().is_none());
        assert!(rows[2].k6.best_mode.is_none() && rows[2].k6.p_best.is_nan());
        let batches = score_batches(&rows);
        let get = |field: &str| {
            batches
                .iter()
                .find(|b| b.descriptor.component.as_str() == component_name(field))
                .map(|b| b.array.clone())
        };
        let back = rows_from_batches(get, 33, 3.3).unwrap();
        assert_eq!(back.len(), rows.len());
        for (a, b) in rows.iter().zip(&back) {
            assert_eq!(json(a), json(b));
            assert_eq!(a.k6.offroad, b.k6.offroad);
            assert_eq!(
                a.k1.min_fde_m.get().map(f64::to_bits),
                b.k1.min_fde_m.get().map(f64::to_bits),
                "bit-exact"
            );
        }
        assert_eq!(back[1].k6.offroad, None);
        assert!(back[0].k6.offroad.is_some());
    }

    #[test]
    fn missing_or_misaligned_components_are_errors() {
        let batches = score_batches(&[]);
        let get = |field: &str| {
            (field != "made_step")
                .then(|| {
                    batches
                        .iter()
                        .find(|b| b.descriptor.component.as_str() == component_name(field))
                        .map(|b| b.array.clone())
                })
                .flatten()
        };
        assert_eq!(
            rows_from_batches(get, 1, 0.1),
            Err(ScoreColumnsError::Missing("destine.Score:made_step".into()))
        );
        assert!(score_components().contains(&"destine.Score:k6_min_de_3s_m".to_owned()));
        assert_eq!(score_components().len(), 4 + 2 * (2 + 4 + DE_SECONDS + 2));
    }
}
