//! Predictions made by other tools, in the Argoverse 2 submission layout, so
//! `destine eval --predictions F` scores them with our metrics.
//!
//! # What is read
//!
//! One parquet file, one row per (scenario, track, mode):
//!
//! | column | arrow type | meaning |
//! | --- | --- | --- |
//! | `scenario_id` | utf8 | the scenario folder's id |
//! | `track_id` | utf8 | the track (our scene agent id) |
//! | `probability` | float64 | the mode's probability |
//! | `predicted_trajectory_x` | list of float64 | `[T]` x, metres, city/world frame |
//! | `predicted_trajectory_y` | list of float64 | `[T]` y, same length |
//!
//! This is what the `av2` package's `ChallengeSubmission.to_parquet` writes.
//! The points are at 10 Hz starting 0.1 s after the current timestep; AV2
//! submissions carry 60 points (6 s), ours 30 (3 s). `destine eval` scores a
//! fixed horizon and refuses a trajectory shorter than it
//! ([`check_trajectory_horizon`]). A track's modes are ordered by descending
//! probability (ties: file order), as the `av2` reader sorts them;
//! probabilities are kept as given (the metrics renormalize over the modes
//! they evaluate). Other columns are ignored; string columns may be
//! dictionary-encoded; any float or integer width and list flavour is accepted
//! for the numbers, but not text.
//!
//! # What is refused
//!
//! Every error names the file, the column and the row (or the scenario and
//! track): a missing column; a column of the wrong type (a probability or a
//! coordinate given as text); a null; a non-finite number; a probability
//! outside `[0, 1]`; a track whose probabilities do not sum to 1 (within
//! `1e-5`, as `numpy.isclose` in the `av2` package's check); an empty
//! trajectory; x and y of different lengths.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, Float64Array, ListArray, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use super::{write_parquet, DatasetError};
use crate::scene::{AgentPrediction, Prediction};

/// `scenario_id -> track_id -> prediction`, sorted.
pub type Submission = BTreeMap<String, BTreeMap<String, AgentPrediction>>;

fn list_of_f64() -> DataType {
    DataType::List(Arc::new(Field::new_list_field(DataType::Float64, true)))
}

/// The arrow schema of a written submission.
pub fn submission_schema() -> Schema {
    Schema::new(vec![
        Field::new("scenario_id", DataType::Utf8, true),
        Field::new("track_id", DataType::Utf8, true),
        Field::new("probability", DataType::Float64, true),
        Field::new("predicted_trajectory_x", list_of_f64(), true),
        Field::new("predicted_trajectory_y", list_of_f64(), true),
    ])
}

/// How far two probabilities of one track may sum from 1 (`numpy.isclose`'s
/// default tolerances at 1, which the `av2` package's submission check uses).
pub const PROBABILITY_SUM_TOLERANCE: f64 = 1e-5 + 1e-8;

/// What a column's values must be before they are converted.
#[derive(Clone, Copy, PartialEq, Eq)]
enum ColumnKind {
    /// Anything that converts to text (ids).
    Text,
    /// Numbers: integers, floats, decimals; never text.
    Number,
    /// Lists of numbers.
    NumberList,
}

impl ColumnKind {
    fn accepts(self, t: &DataType) -> bool {
        match self {
            ColumnKind::Text => true,
            ColumnKind::Number => t.is_numeric(),
            ColumnKind::NumberList => match t {
                DataType::List(f)
                | DataType::LargeList(f)
                | DataType::ListView(f)
                | DataType::LargeListView(f)
                | DataType::FixedSizeList(f, _) => f.data_type().is_numeric(),
                _ => false,
            },
        }
    }
}

fn get_column(
    path: &Path,
    batch: &RecordBatch,
    name: &str,
    kind: ColumnKind,
    to: &DataType,
    row_offset: usize,
) -> Result<ArrayRef, DatasetError> {
    let array = batch
        .column_by_name(name)
        .ok_or_else(|| DatasetError::MissingColumn {
            path: path.to_owned(),
            column: name.to_owned(),
        })?;
    let bad = |row: usize, problem: String| DatasetError::BadValue {
        path: path.to_owned(),
        column: name.to_owned(),
        row: row_offset + row,
        problem,
    };
    if let Some(row) = (0..array.len()).find(|&i| array.is_null(i)) {
        return Err(bad(row, "null value".to_owned()));
    }
    if !kind.accepts(array.data_type()) || !arrow::compute::can_cast_types(array.data_type(), to) {
        return Err(DatasetError::WrongType {
            path: path.to_owned(),
            column: name.to_owned(),
            expected: to.to_string(),
            found: array.data_type().to_string(),
        });
    }
    let cast = arrow::compute::cast(array, to)
        .map_err(|e| bad(0, format!("cannot convert to {to}: {e}")))?;
    // A value the conversion could not represent comes out null: never read
    // it as 0.
    if let Some(row) = (0..cast.len()).find(|&i| cast.is_null(i)) {
        let value = arrow::util::display::array_value_to_string(array, row)
            .unwrap_or_else(|_| "?".to_owned());
        return Err(bad(row, format!("`{value}` cannot be read as {to}")));
    }
    Ok(cast)
}

fn downcast_err(path: &Path, name: &str) -> DatasetError {
    DatasetError::invalid(path, format!("column `{name}`: unexpected array type"))
}

/// Reads a submission parquet (see the module docs). Errors name the file and
/// the problem: unreadable, missing or mistyped columns, nulls, x and y of
/// different lengths, non-finite values.
pub fn read_submission(path: &Path) -> Result<Submission, DatasetError> {
    let file = std::fs::File::open(path).map_err(|e| DatasetError::io(path, e))?;
    let parquet_err = |source| DatasetError::Parquet {
        path: path.to_owned(),
        source,
    };
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(parquet_err)?
        .build()
        .map_err(parquet_err)?;
    // (scenario, track) -> [(probability, file row, trajectory)]
    type Modes = Vec<(f64, usize, Vec<[f64; 2]>)>;
    let mut rows: BTreeMap<(String, String), Modes> = BTreeMap::new();
    let mut offset = 0usize;
    for batch in reader {
        let batch = batch.map_err(|source| DatasetError::Arrow {
            path: path.to_owned(),
            source,
        })?;
        let col = |name: &str, kind: ColumnKind, to: &DataType| {
            get_column(path, &batch, name, kind, to, offset)
        };
        let scenario = col("scenario_id", ColumnKind::Text, &DataType::Utf8)?;
        let track = col("track_id", ColumnKind::Text, &DataType::Utf8)?;
        let prob = col("probability", ColumnKind::Number, &DataType::Float64)?;
        let xs = col(
            "predicted_trajectory_x",
            ColumnKind::NumberList,
            &list_of_f64(),
        )?;
        let ys = col(
            "predicted_trajectory_y",
            ColumnKind::NumberList,
            &list_of_f64(),
        )?;
        let scenario = scenario
            .as_any()
            .downcast_ref::<StringArray>()
            .ok_or_else(|| downcast_err(path, "scenario_id"))?;
        let track = track
            .as_any()
            .downcast_ref::<StringArray>()
            .ok_or_else(|| downcast_err(path, "track_id"))?;
        let prob = prob
            .as_any()
            .downcast_ref::<Float64Array>()
            .ok_or_else(|| downcast_err(path, "probability"))?;
        let xs = xs
            .as_any()
            .downcast_ref::<ListArray>()
            .ok_or_else(|| downcast_err(path, "predicted_trajectory_x"))?;
        let ys = ys
            .as_any()
            .downcast_ref::<ListArray>()
            .ok_or_else(|| downcast_err(path, "predicted_trajectory_y"))?;
        for i in 0..batch.num_rows() {
            let row = offset + i;
            let bad = |column: &str, problem: String| DatasetError::BadValue {
                path: path.to_owned(),
                column: column.to_owned(),
                row,
                problem,
            };
            let x = xs.value(i);
            let y = ys.value(i);
            let x = x
                .as_any()
                .downcast_ref::<Float64Array>()
                .ok_or_else(|| downcast_err(path, "predicted_trajectory_x"))?;
            let y = y
                .as_any()
                .downcast_ref::<Float64Array>()
                .ok_or_else(|| downcast_err(path, "predicted_trajectory_y"))?;
            for (column, values) in [("predicted_trajectory_x", x), ("predicted_trajectory_y", y)] {
                if values.is_empty() {
                    return Err(bad(column, "empty trajectory (no points)".to_owned()));
                }
                if let Some(t) = (0..values.len()).find(|&t| values.is_null(t)) {
                    return Err(bad(column, format!("null at point {t}")));
                }
                if let Some(t) = values.values().iter().position(|v| !v.is_finite()) {
                    return Err(bad(
                        column,
                        format!("non-finite value {} at point {t}", values.value(t)),
                    ));
                }
            }
            if x.len() != y.len() {
                return Err(bad(
                    "predicted_trajectory_y",
                    format!(
                        "{} points, but predicted_trajectory_x has {}",
                        y.len(),
                        x.len()
                    ),
                ));
            }
            let traj: Vec<[f64; 2]> = x
                .values()
                .iter()
                .zip(y.values())
                .map(|(&a, &b)| [a, b])
                .collect();
            let p = prob.value(i);
            if !(0.0..=1.0).contains(&p) {
                return Err(bad(
                    "probability",
                    format!("{p} is not a probability (0 to 1)"),
                ));
            }
            rows.entry((scenario.value(i).to_owned(), track.value(i).to_owned()))
                .or_default()
                .push((p, row, traj));
        }
        offset += batch.num_rows();
    }
    let mut out = Submission::new();
    for ((scenario_id, track_id), mut modes) in rows {
        let sum: f64 = modes.iter().map(|m| m.0).sum();
        if (sum - 1.0).abs() > PROBABILITY_SUM_TOLERANCE {
            let rows: Vec<String> = modes.iter().map(|m| m.1.to_string()).collect();
            return Err(DatasetError::SubmissionTrack {
                path: path.to_owned(),
                column: "probability".to_owned(),
                scenario_id,
                track_id,
                problem: format!(
                    "the {} modes' probabilities sum to {sum}, not 1 (rows {})",
                    modes.len(),
                    rows.join(", ")
                ),
            });
        }
        modes.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let probabilities = modes.iter().map(|m| m.0).collect();
        let modes: Vec<Vec<[f64; 2]>> = modes.into_iter().map(|m| m.2).collect();
        let goals = modes.iter().filter_map(|m| m.last().copied()).collect();
        out.entry(scenario_id).or_default().insert(
            track_id.clone(),
            AgentPrediction {
                id: track_id,
                modes,
                scales_m: Vec::new(),
                probabilities,
                goals,
                waypoints: Vec::new(),
            },
        );
    }
    Ok(out)
}

/// Checks that every mode of one submitted track covers `horizon_steps`
/// steps: a shorter trajectory would be scored on the steps it has, which
/// lowers its error. The error names the file, the column, the scenario, the
/// track and the mode (0 = the most probable).
pub fn check_trajectory_horizon(
    path: &Path,
    scenario_id: &str,
    prediction: &AgentPrediction,
    horizon_steps: usize,
) -> Result<(), DatasetError> {
    match prediction
        .modes
        .iter()
        .enumerate()
        .find(|(_, m)| m.len() < horizon_steps)
    {
        None => Ok(()),
        Some((k, mode)) => Err(DatasetError::SubmissionTrack {
            path: path.to_owned(),
            column: "predicted_trajectory_x".to_owned(),
            scenario_id: scenario_id.to_owned(),
            track_id: prediction.id.clone(),
            problem: format!(
                "mode {k} (by probability) has {} points, the scored horizon is {horizon_steps} \
                 steps ({:.1} s)",
                mode.len(),
                horizon_steps as f64 * crate::DT_S
            ),
        }),
    }
}

/// Writes predictions as a submission parquet: for each `(scenario_id,
/// prediction, scored)` entry, one row per mode of every agent whose `scored`
/// flag is set (`scored`: `[N]`, or empty for all agents).
pub fn write_submission(
    path: &Path,
    entries: &[(&str, &Prediction, &[bool])],
) -> Result<(), DatasetError> {
    let mut scenario_ids: Vec<&str> = Vec::new();
    let mut track_ids: Vec<&str> = Vec::new();
    let mut probs: Vec<f64> = Vec::new();
    let mut xs: Vec<Option<Vec<Option<f64>>>> = Vec::new();
    let mut ys: Vec<Option<Vec<Option<f64>>>> = Vec::new();
    for (scenario_id, prediction, scored) in entries {
        for (i, agent) in prediction.agents.iter().enumerate() {
            if !scored.is_empty() && !scored.get(i).copied().unwrap_or(false) {
                continue;
            }
            for (k, mode) in agent.modes.iter().enumerate() {
                scenario_ids.push(scenario_id);
                track_ids.push(&agent.id);
                probs.push(agent.probabilities.get(k).copied().unwrap_or(0.0));
                xs.push(Some(mode.iter().map(|p| Some(p[0])).collect()));
                ys.push(Some(mode.iter().map(|p| Some(p[1])).collect()));
            }
        }
    }
    let list = |v: Vec<Option<Vec<Option<f64>>>>| -> ArrayRef {
        Arc::new(ListArray::from_iter_primitive::<
            arrow::datatypes::Float64Type,
            _,
            _,
        >(v))
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(scenario_ids)),
        Arc::new(StringArray::from(track_ids)),
        Arc::new(Float64Array::from(probs)),
        list(xs),
        list(ys),
    ];
    let batch = RecordBatch::try_new(Arc::new(submission_schema()), columns).map_err(|source| {
        DatasetError::Arrow {
            path: path.to_owned(),
            source,
        }
    })?;
    write_parquet(path, &batch)
}
