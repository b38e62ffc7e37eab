//! The per-prediction scores of a recording: [`ScoreRow`], the one type the
//! driver scores into, the recorder writes and `inspect` reads back, and its
//! columnar form on the `scores` entity (numbers, not text).
//!
//! Each row of the `scores` entity is one step (the step the predictions
//! matured at, on the `step` and `sim_time` timelines) holding a batch of `M`
//! scored predictions; every component has `M` instances:
//!
//! | component | arrow type | meaning |
//! |---|---|---|
//! | `destine.Score:agent` | Utf8 | agent id |
//! | `destine.Score:behaviour` | Utf8 | behaviour acting when it was made (`none`) |
//! | `destine.Score:made_step` | UInt64 | step the prediction was made at |
//! | `destine.Score:made_time_s` | Float64 | simulation time it was made at, s |
//! | `destine.Score:values` | FixedSizeList<Float64, 29> | the K = 1 then the K = 6 score, then the modes' diversity, [`VALUE_NAMES`] |
//!
//! `values` holds, for K = 1 and then K = 6, `best_mode`, `p_best` (the best
//! mode's renormalized probability, NaN when none), `min_ade_m`,
//! `min_fde_m`, `miss` (0 or 1), `brier_min_fde_m`, `min_de_{1..6}s_m` (m),
//! `offroad_checked`, `offroad_outside` (the top-1 mode's off-road point
//! counts); null where undefined (no best mode, an undefined metric, no
//! drivable area). The last number is the prediction's mode diversity
//! (mean pairwise endpoint distance, m). Recordings written before it was
//! added (28 numbers a score) still read, without diversity. One score's numbers lie side by side, so the rrd's LZ4
//! finds what repeats within it (a K = 6 score equal to the K = 1 one of a
//! single-mode prediction costs a few bytes). The names are also logged,
//! static, as `destine.Score:value_names`. The values are the exact `f64`s
//! the driver scored (counts and mode indices are exact in `f64`), so
//! summaries recomputed from them equal the run's.

use std::sync::Arc;

use destine_predictor::metrics::{AgentScore, MetricResult, OffroadCounts, DE_SECONDS};
use rerun::external::arrow::array::{
    Array, ArrayRef, AsArray, FixedSizeListArray, Float64Array, StringArray, UInt64Array,
};
use rerun::external::arrow::datatypes::{DataType, Field, Float64Type, UInt64Type};
use rerun::{ComponentDescriptor, ComponentIdentifier, SerializedComponentBatch};
use serde::{Deserialize, Serialize};

/// The archetype name of the `scores` components.
pub const SCORE_ARCHETYPE: &str = "destine.Score";

/// Numbers per K in `values`.
const PER_K: usize = 6 + DE_SECONDS + 2;

/// Numbers per scored prediction in `values` (K = 1, then K = 6, then the
/// diversity).
pub const VALUES_PER_SCORE: usize = 2 * PER_K + 1;

/// Numbers per score in recordings without the diversity.
const VALUES_WITHOUT_DIVERSITY: usize = 2 * PER_K;

/// The names of the `values` of one score, in order.
pub const VALUE_NAMES: [&str; VALUES_PER_SCORE] = [
    "k1_best_mode",
    "k1_p_best",
    "k1_min_ade_m",
    "k1_min_fde_m",
    "k1_miss",
    "k1_brier_min_fde_m",
    "k1_min_de_1s_m",
    "k1_min_de_2s_m",
    "k1_min_de_3s_m",
    "k1_min_de_4s_m",
    "k1_min_de_5s_m",
    "k1_min_de_6s_m",
    "k1_offroad_checked",
    "k1_offroad_outside",
    "k6_best_mode",
    "k6_p_best",
    "k6_min_ade_m",
    "k6_min_fde_m",
    "k6_miss",
    "k6_brier_min_fde_m",
    "k6_min_de_1s_m",
    "k6_min_de_2s_m",
    "k6_min_de_3s_m",
    "k6_min_de_4s_m",
    "k6_min_de_5s_m",
    "k6_min_de_6s_m",
    "k6_offroad_checked",
    "k6_offroad_outside",
    "diversity_m",
];

/// One scored prediction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreRow {
    pub agent: String,
    /// The step and simulation time (s) the prediction was made at.
    pub made_step: u64,
    pub made_time_s: f64,
    /// The step and simulation time (s) it matured (was scored) at: the
    /// `scores` row it is logged in (read back from the `sim_time`
    /// timeline, to the nanosecond).
    pub matured_step: u64,
    pub matured_time_s: f64,
    /// The behaviour acting on the agent when it was made, or `none`.
    pub behaviour: String,
    pub k1: AgentScore,
    pub k6: AgentScore,
    /// The prediction's mode diversity (mean pairwise endpoint distance, m).
    #[serde(default = "undefined")]
    pub diversity_m: MetricResult,
}

fn undefined() -> MetricResult {
    MetricResult::UNDEFINED
}

/// The component identifier of a `scores` field (`destine.Score:<field>`).
pub fn score_component(field: &str) -> ComponentIdentifier {
    ComponentIdentifier::from_archetype_field(SCORE_ARCHETYPE.into(), field)
}

fn descriptor(field: &str) -> ComponentDescriptor {
    ComponentDescriptor::partial(score_component(field)).with_archetype(SCORE_ARCHETYPE.into())
}

/// An exact `f64` of a count or index.
fn exact(n: usize) -> f64 {
    u32::try_from(n).map_or(f64::NAN, f64::from)
}

/// `[PER_K]` one K's numbers, in [`VALUE_NAMES`] order.
fn k_values(s: &AgentScore) -> [Option<f64>; PER_K] {
    let mut out = [None; PER_K];
    out[0] = s.best_mode.map(exact);
    out[1] = Some(s.p_best);
    out[2] = s.min_ade_m.get();
    out[3] = s.min_fde_m.get();
    out[4] = s.miss.get();
    out[5] = s.brier_min_fde_m.get();
    for (slot, m) in out[6..6 + DE_SECONDS].iter_mut().zip(&s.min_de_m) {
        *slot = m.get();
    }
    out[6 + DE_SECONDS] = s.offroad.map(|c| exact(c.points_checked));
    out[7 + DE_SECONDS] = s.offroad.map(|c| exact(c.points_outside));
    out
}

/// The inverse of [`k_values`].
fn k_score(v: &[Option<f64>]) -> AgentScore {
    let get = |i: usize| v.get(i).copied().flatten();
    let metric = |i: usize| get(i).map_or(MetricResult::UNDEFINED, MetricResult::defined);
    let count = |i: usize| get(i).map(|c| c as usize);
    let mut min_de_m = [MetricResult::UNDEFINED; DE_SECONDS];
    for (d, slot) in min_de_m.iter_mut().enumerate() {
        *slot = metric(6 + d);
    }
    AgentScore {
        best_mode: count(0),
        p_best: get(1).unwrap_or(f64::NAN),
        min_ade_m: metric(2),
        min_fde_m: metric(3),
        miss: metric(4),
        brier_min_fde_m: metric(5),
        min_de_m,
        offroad: match (count(6 + DE_SECONDS), count(7 + DE_SECONDS)) {
            (Some(points_checked), Some(points_outside)) => Some(OffroadCounts {
                points_checked,
                points_outside,
            }),
            _ => None,
        },
    }
}

fn values_field() -> Arc<Field> {
    Arc::new(Field::new("item", DataType::Float64, true))
}

/// The `scores` component batches of `rows` (`M` instances each), in the
/// layout of the module docs.
pub fn score_batches(
    rows: &[ScoreRow],
) -> Result<Vec<SerializedComponentBatch>, ScoreColumnsError> {
    let mut values: Vec<Option<f64>> = Vec::with_capacity(rows.len() * VALUES_PER_SCORE);
    for r in rows {
        values.extend(k_values(&r.k1));
        values.extend(k_values(&r.k6));
        values.push(r.diversity_m.get());
    }
    let per_score = i32::try_from(VALUES_PER_SCORE).map_err(|_| ScoreColumnsError::Layout)?;
    let values = FixedSizeListArray::try_new(
        values_field(),
        per_score,
        Arc::new(Float64Array::from(values)),
        None,
    )
    .map_err(|e| ScoreColumnsError::Arrow(e.to_string()))?;
    let batch =
        |field: &str, array: ArrayRef| SerializedComponentBatch::new(array, descriptor(field));
    Ok(vec![
        batch(
            "agent",
            Arc::new(StringArray::from_iter_values(
                rows.iter().map(|r| r.agent.as_str()),
            )),
        ),
        batch(
            "behaviour",
            Arc::new(StringArray::from_iter_values(
                rows.iter().map(|r| r.behaviour.as_str()),
            )),
        ),
        batch(
            "made_step",
            Arc::new(UInt64Array::from_iter_values(
                rows.iter().map(|r| r.made_step),
            )),
        ),
        batch(
            "made_time_s",
            Arc::new(Float64Array::from_iter_values(
                rows.iter().map(|r| r.made_time_s),
            )),
        ),
        batch("values", Arc::new(values)),
    ])
}

/// The static `destine.Score:value_names` batch: [`VALUE_NAMES`].
pub fn value_names_batch() -> SerializedComponentBatch {
    SerializedComponentBatch::new(
        Arc::new(StringArray::from_iter_values(VALUE_NAMES)),
        descriptor("value_names"),
    )
}

/// Why `scores` could not be written or read back.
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
    #[error("`scores` values: {0}")]
    Arrow(String),
    #[error("`scores` values: not {VALUES_PER_SCORE} numbers a score")]
    Layout,
}

/// Reads the scored predictions of one `scores` row back; `batch(field)`
/// gives the row's batch of component `destine.Score:<field>`.
/// `matured_step` and `matured_time_s` are the row's time.
pub fn rows_from_batches(
    batch: impl Fn(&str) -> Option<ArrayRef>,
    matured_step: u64,
    matured_time_s: f64,
) -> Result<Vec<ScoreRow>, ScoreColumnsError> {
    let missing = |f: &str| ScoreColumnsError::Missing(score_component(f).as_str().to_owned());
    let get = |f: &str| batch(f).ok_or_else(|| missing(f));
    let agent = get("agent")?;
    let agent = agent
        .as_string_opt::<i32>()
        .ok_or_else(|| missing("agent"))?;
    let m = agent.len();
    let check = |field: &str, len: usize| {
        if len == m {
            Ok(())
        } else {
            Err(ScoreColumnsError::Length {
                field: score_component(field).as_str().to_owned(),
                got: len,
                want: m,
            })
        }
    };
    let behaviour = get("behaviour")?;
    let behaviour = behaviour
        .as_string_opt::<i32>()
        .ok_or_else(|| missing("behaviour"))?;
    check("behaviour", behaviour.len())?;
    let made_step = get("made_step")?;
    let made_step = made_step
        .as_primitive_opt::<UInt64Type>()
        .ok_or_else(|| missing("made_step"))?;
    check("made_step", made_step.len())?;
    let made_time = get("made_time_s")?;
    let made_time = made_time
        .as_primitive_opt::<Float64Type>()
        .ok_or_else(|| missing("made_time_s"))?;
    check("made_time_s", made_time.len())?;
    let values = get("values")?;
    let values = values
        .as_fixed_size_list_opt()
        .ok_or_else(|| missing("values"))?;
    check("values", values.len())?;
    let per_score = usize::try_from(values.value_length()).unwrap_or(0);
    if per_score != VALUES_PER_SCORE && per_score != VALUES_WITHOUT_DIVERSITY {
        return Err(ScoreColumnsError::Layout);
    }
    let numbers = values
        .values()
        .as_primitive_opt::<Float64Type>()
        .ok_or_else(|| missing("values"))?;
    let text = |a: &StringArray, i: usize| {
        if a.is_valid(i) {
            a.value(i).to_owned()
        } else {
            String::new()
        }
    };
    let mut out = Vec::with_capacity(m);
    for i in 0..m {
        let start =
            usize::try_from(values.value_offset(i)).map_err(|_| ScoreColumnsError::Layout)?;
        let v: Vec<Option<f64>> = (start..start + per_score)
            .map(|j| (j < numbers.len() && numbers.is_valid(j)).then(|| numbers.value(j)))
            .collect();
        out.push(ScoreRow {
            agent: text(agent, i),
            made_step: if made_step.is_valid(i) {
                made_step.value(i)
            } else {
                0
            },
            made_time_s: if made_time.is_valid(i) {
                made_time.value(i)
            } else {
                f64::NAN
            },
            matured_step,
            matured_time_s,
            behaviour: text(behaviour, i),
            k1: k_score(&v[..PER_K]),
            k6: k_score(&v[PER_K..2 * PER_K]),
            diversity_m: v
                .get(2 * PER_K)
                .copied()
                .flatten()
                .map_or(MetricResult::UNDEFINED, MetricResult::defined),
        });
    }
    Ok(out)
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

    fn find(batches: &[SerializedComponentBatch], field: &str) -> Option<ArrayRef> {
        batches
            .iter()
            .find(|b| b.descriptor.component == score_component(field))
            .map(|b| b.array.clone())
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
            diversity_m: if off {
                destine_predictor::metrics::prediction_diversity(&pred)
            } else {
                MetricResult::UNDEFINED
            },
        };
        let rows = vec![
            row("a", &short, true),
            row("b.7", &full, false),
            row("c", &none, true),
        ];
        assert!(rows[0].k1.min_de_m[2].get().is_none());
        assert!(rows[2].k6.best_mode.is_none() && rows[2].k6.p_best.is_nan());
        assert_ne!(rows[1].k1.best_mode, rows[1].k6.best_mode);
        let batches = score_batches(&rows).unwrap();
        let back = rows_from_batches(|f| find(&batches, f), 33, 3.3).unwrap();
        assert_eq!(back.len(), rows.len());
        for (a, b) in rows.iter().zip(&back) {
            assert_eq!(json(a), json(b));
            assert_eq!(a.k6.offroad, b.k6.offroad);
            assert_eq!(a.k6.best_mode, b.k6.best_mode);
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
        let batches = score_batches(&[]).unwrap();
        let batches = &batches;
        let without =
            |skip: &'static str| move |f: &str| (f != skip).then(|| find(batches, f)).flatten();
        assert_eq!(
            rows_from_batches(without("made_step"), 1, 0.1),
            Err(ScoreColumnsError::Missing("destine.Score:made_step".into()))
        );
        assert!(rows_from_batches(without("values"), 1, 0.1).is_err());
        assert_eq!(rows_from_batches(without(""), 1, 0.1), Ok(vec![]));
        let two = score_batches(&[]).unwrap();
        let agents: ArrayRef = Arc::new(StringArray::from_iter_values(["x"]));
        let misaligned = |f: &str| {
            if f == "agent" {
                Some(agents.clone())
            } else {
                find(&two, f)
            }
        };
        assert!(matches!(
            rows_from_batches(misaligned, 1, 0.1),
            Err(ScoreColumnsError::Length { .. })
        ));
    }
}
