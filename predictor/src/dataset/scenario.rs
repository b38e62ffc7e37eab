//! `scenario_<id>.parquet`: the tracks of one Argoverse 2 scenario.
//!
//! # Schema (as the real AV2 files have it, in this order)
//!
//! | column | arrow type | meaning |
//! | --- | --- | --- |
//! | `observed` | bool | the state lies in the observed window |
//! | `track_id` | utf8 | |
//! | `object_type` | utf8 | `vehicle`, `pedestrian`, ... ([`Av2ObjectType`]) |
//! | `object_category` | int64 | 0 fragment, 1 unscored, 2 scored, 3 focal |
//! | `timestep` | int64 | 0-based step at 10 Hz |
//! | `position_x`, `position_y` | float64 | metres, city frame |
//! | `heading` | float64 | radians, counter-clockwise from +x |
//! | `velocity_x`, `velocity_y` | float64 | m/s |
//! | `scenario_id` | utf8 | the same in every row |
//! | `start_timestamp`, `end_timestamp` | float64 | ns, first and last step |
//! | `num_timestamps` | int64 | steps in the scenario |
//! | `focal_track_id` | utf8 | |
//! | `city` | utf8 | |
//! | `map_id` | uint64 | optional (present in real AV2 files) |
//! | `slice_id` | utf8 | optional (present in real AV2 files) |
//!
//! Every field is nullable (pandas wrote the originals) but no null is
//! accepted on reading. No column is dictionary-encoded in the real files; on
//! reading, dictionary, large and view strings and any integer or float width
//! are accepted as well. Written files use SNAPPY compression like the
//! originals. Rows are written track by track, each track by timestep, as the
//! `av2` package's serializer does.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, BooleanArray, Float64Array, Int64Array, RecordBatch, StringArray, UInt64Array,
};
use arrow::datatypes::{DataType, Field, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde::{Deserialize, Serialize};

use super::{write_parquet, DatasetError};
use crate::scene::AgentState;

/// AV2's object types (the `object_type` column).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Av2ObjectType {
    Vehicle,
    Pedestrian,
    Motorcyclist,
    Cyclist,
    Bus,
    Static,
    Background,
    Construction,
    RiderlessBicycle,
    Unknown,
}

impl Av2ObjectType {
    pub const ALL: [Av2ObjectType; 10] = [
        Av2ObjectType::Vehicle,
        Av2ObjectType::Pedestrian,
        Av2ObjectType::Motorcyclist,
        Av2ObjectType::Cyclist,
        Av2ObjectType::Bus,
        Av2ObjectType::Static,
        Av2ObjectType::Background,
        Av2ObjectType::Construction,
        Av2ObjectType::RiderlessBicycle,
        Av2ObjectType::Unknown,
    ];

    /// The string stored in the file.
    pub fn as_str(self) -> &'static str {
        match self {
            Av2ObjectType::Vehicle => "vehicle",
            Av2ObjectType::Pedestrian => "pedestrian",
            Av2ObjectType::Motorcyclist => "motorcyclist",
            Av2ObjectType::Cyclist => "cyclist",
            Av2ObjectType::Bus => "bus",
            Av2ObjectType::Static => "static",
            Av2ObjectType::Background => "background",
            Av2ObjectType::Construction => "construction",
            Av2ObjectType::RiderlessBicycle => "riderless_bicycle",
            Av2ObjectType::Unknown => "unknown",
        }
    }

    /// Parses the file's string.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.as_str() == s)
    }
}

/// AV2's track categories (the `object_category` column).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Av2TrackCategory {
    /// 0: a low-quality track with few observations.
    TrackFragment,
    /// 1: a reasonable track, context only.
    UnscoredTrack,
    /// 2: scored in the multi-agent challenge.
    ScoredTrack,
    /// 3: the track the scenario was made for; scored.
    FocalTrack,
}

impl Av2TrackCategory {
    /// The integer stored in the file.
    pub fn code(self) -> i64 {
        match self {
            Av2TrackCategory::TrackFragment => 0,
            Av2TrackCategory::UnscoredTrack => 1,
            Av2TrackCategory::ScoredTrack => 2,
            Av2TrackCategory::FocalTrack => 3,
        }
    }

    pub fn from_code(code: i64) -> Option<Self> {
        match code {
            0 => Some(Av2TrackCategory::TrackFragment),
            1 => Some(Av2TrackCategory::UnscoredTrack),
            2 => Some(Av2TrackCategory::ScoredTrack),
            3 => Some(Av2TrackCategory::FocalTrack),
            _ => None,
        }
    }

    /// Scored and focal tracks are scored (by the metrics and the loss).
    pub fn is_scored(self) -> bool {
        matches!(
            self,
            Av2TrackCategory::ScoredTrack | Av2TrackCategory::FocalTrack
        )
    }
}

/// One row: a track's state at one timestep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Av2ObjectState {
    /// In the observed window (AV2: the first 5 s).
    pub observed: bool,
    /// 0-based step at 10 Hz.
    pub timestep: usize,
    pub position_x_m: f64,
    pub position_y_m: f64,
    /// Radians, counter-clockwise from +x.
    pub heading_rad: f64,
    pub velocity_x_mps: f64,
    pub velocity_y_mps: f64,
}

impl Av2ObjectState {
    /// Our state: speed is the norm of the velocity.
    pub fn to_agent_state(&self) -> AgentState {
        AgentState {
            x_m: self.position_x_m,
            y_m: self.position_y_m,
            heading_rad: self.heading_rad,
            speed_mps: self.velocity_x_mps.hypot(self.velocity_y_mps),
            valid: true,
        }
    }

    /// The row for one of our states (velocity along the heading).
    pub fn from_agent_state(timestep: usize, observed: bool, s: &AgentState) -> Self {
        Av2ObjectState {
            observed,
            timestep,
            position_x_m: s.x_m,
            position_y_m: s.y_m,
            heading_rad: s.heading_rad,
            velocity_x_mps: s.speed_mps * s.heading_rad.cos(),
            velocity_y_mps: s.speed_mps * s.heading_rad.sin(),
        }
    }
}

/// One track: its identity and its states sorted by timestep (only the
/// timesteps at which it was tracked).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Av2Track {
    pub track_id: String,
    pub object_type: Av2ObjectType,
    pub category: Av2TrackCategory,
    pub states: Vec<Av2ObjectState>,
}

impl Av2Track {
    /// A track from our states: `states[i]` is timestep `first_timestep + i`;
    /// invalid states are left out (AV2 tracks only have rows where tracked);
    /// timesteps before `observed_until` (exclusive) are marked observed.
    pub fn from_agent_states(
        track_id: &str,
        object_type: Av2ObjectType,
        category: Av2TrackCategory,
        first_timestep: usize,
        observed_until: usize,
        states: &[AgentState],
    ) -> Self {
        let states = states
            .iter()
            .enumerate()
            .filter(|(_, s)| s.valid)
            .map(|(i, s)| {
                let t = first_timestep + i;
                Av2ObjectState::from_agent_state(t, t < observed_until, s)
            })
            .collect();
        Av2Track {
            track_id: track_id.to_owned(),
            object_type,
            category,
            states,
        }
    }

    /// The state at `timestep`, if the track has one.
    pub fn state_at(&self, timestep: usize) -> Option<&Av2ObjectState> {
        self.states
            .binary_search_by_key(&timestep, |s| s.timestep)
            .ok()
            .map(|i| &self.states[i])
    }
}

/// One scenario: every track plus the metadata columns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Av2Scenario {
    pub scenario_id: String,
    pub city: String,
    pub focal_track_id: String,
    /// Log time of timestep 0, nanoseconds (stored as float64 in the file).
    pub start_timestamp_ns: f64,
    /// Log time of the last timestep, nanoseconds.
    pub end_timestamp_ns: f64,
    /// Timesteps in the scenario (AV2: 110; steps are evenly spaced).
    pub num_timestamps: usize,
    /// Written as the `map_id` column when present.
    pub map_id: Option<u64>,
    /// Written as the `slice_id` column when present.
    pub slice_id: Option<String>,
    pub tracks: Vec<Av2Track>,
}

impl Av2Scenario {
    /// The log time of `timestep`, ns: evenly spaced between the start and end
    /// timestamps (as the `av2` package interpolates them).
    pub fn timestamp_ns(&self, timestep: usize) -> f64 {
        if self.num_timestamps < 2 {
            return self.start_timestamp_ns;
        }
        let f = timestep as f64 / (self.num_timestamps - 1) as f64;
        self.start_timestamp_ns + f * (self.end_timestamp_ns - self.start_timestamp_ns)
    }

    pub fn track(&self, track_id: &str) -> Option<&Av2Track> {
        self.tracks.iter().find(|t| t.track_id == track_id)
    }

    pub fn focal_track(&self) -> Option<&Av2Track> {
        self.track(&self.focal_track_id)
    }

    /// Rows in the parquet file.
    pub fn num_rows(&self) -> usize {
        self.tracks.iter().map(|t| t.states.len()).sum()
    }
}

/// What a column holds, loosely (the accepted arrow types on reading).
#[derive(Debug, Clone, Copy, PartialEq)]
enum ColumnKind {
    Bool,
    Str,
    Int,
    UInt,
    Float,
}

impl ColumnKind {
    /// The arrow type we write.
    fn written(self) -> DataType {
        match self {
            ColumnKind::Bool => DataType::Boolean,
            ColumnKind::Str => DataType::Utf8,
            ColumnKind::Int => DataType::Int64,
            ColumnKind::UInt => DataType::UInt64,
            ColumnKind::Float => DataType::Float64,
        }
    }

    fn accepts(self, dt: &DataType) -> bool {
        let is_string = |dt: &DataType| {
            matches!(
                dt,
                DataType::Utf8 | DataType::LargeUtf8 | DataType::Utf8View
            )
        };
        match self {
            ColumnKind::Bool => matches!(dt, DataType::Boolean),
            ColumnKind::Str => match dt {
                DataType::Dictionary(_, v) => is_string(v),
                other => is_string(other),
            },
            ColumnKind::Int | ColumnKind::UInt => dt.is_integer(),
            ColumnKind::Float => dt.is_floating(),
        }
    }

    fn describe(self) -> &'static str {
        match self {
            ColumnKind::Bool => "bool",
            ColumnKind::Str => "string (utf8)",
            ColumnKind::Int => "integer (int64)",
            ColumnKind::UInt => "unsigned integer (uint64)",
            ColumnKind::Float => "float (float64)",
        }
    }
}

/// The required columns, in the file's order.
const COLUMNS: [(&str, ColumnKind); 16] = [
    ("observed", ColumnKind::Bool),
    ("track_id", ColumnKind::Str),
    ("object_type", ColumnKind::Str),
    ("object_category", ColumnKind::Int),
    ("timestep", ColumnKind::Int),
    ("position_x", ColumnKind::Float),
    ("position_y", ColumnKind::Float),
    ("heading", ColumnKind::Float),
    ("velocity_x", ColumnKind::Float),
    ("velocity_y", ColumnKind::Float),
    ("scenario_id", ColumnKind::Str),
    ("start_timestamp", ColumnKind::Float),
    ("end_timestamp", ColumnKind::Float),
    ("num_timestamps", ColumnKind::Int),
    ("focal_track_id", ColumnKind::Str),
    ("city", ColumnKind::Str),
];
/// The optional trailing columns.
const MAP_ID: (&str, ColumnKind) = ("map_id", ColumnKind::UInt);
const SLICE_ID: (&str, ColumnKind) = ("slice_id", ColumnKind::Str);

/// The arrow schema of a written scenario file (the real files' schema).
pub fn scenario_schema(with_map_id: bool, with_slice_id: bool) -> Schema {
    let mut fields: Vec<Field> = COLUMNS
        .iter()
        .map(|(name, kind)| Field::new(*name, kind.written(), true))
        .collect();
    if with_map_id {
        fields.push(Field::new(MAP_ID.0, MAP_ID.1.written(), true));
    }
    if with_slice_id {
        fields.push(Field::new(SLICE_ID.0, SLICE_ID.1.written(), true));
    }
    Schema::new(fields)
}

/// The columns of one record batch, read into plain vectors.
#[derive(Default)]
struct Columns {
    observed: Vec<bool>,
    track_id: Vec<String>,
    object_type: Vec<String>,
    object_category: Vec<i64>,
    timestep: Vec<i64>,
    position_x: Vec<f64>,
    position_y: Vec<f64>,
    heading: Vec<f64>,
    velocity_x: Vec<f64>,
    velocity_y: Vec<f64>,
    scenario_id: Vec<String>,
    start_timestamp: Vec<f64>,
    end_timestamp: Vec<f64>,
    num_timestamps: Vec<i64>,
    focal_track_id: Vec<String>,
    city: Vec<String>,
    map_id: Vec<u64>,
    slice_id: Vec<String>,
}

struct BatchReader<'a> {
    path: &'a Path,
    batch: &'a RecordBatch,
    /// Rows before this batch (for error messages).
    row_offset: usize,
}

impl BatchReader<'_> {
    fn column(&self, name: &str, to: &DataType) -> Result<ArrayRef, DatasetError> {
        let array = self
            .batch
            .column_by_name(name)
            .ok_or_else(|| DatasetError::MissingColumn {
                path: self.path.to_owned(),
                column: name.to_owned(),
            })?;
        if let Some(row) = (0..array.len()).find(|&i| array.is_null(i)) {
            return Err(DatasetError::BadValue {
                path: self.path.to_owned(),
                column: name.to_owned(),
                row: self.row_offset + row,
                problem: "null value".to_owned(),
            });
        }
        arrow::compute::cast(array, to).map_err(|e| DatasetError::BadValue {
            path: self.path.to_owned(),
            column: name.to_owned(),
            row: self.row_offset,
            problem: format!("cannot convert to {to}: {e}"),
        })
    }

    fn wrong(&self, name: &str) -> DatasetError {
        DatasetError::invalid(self.path, format!("column `{name}`: unexpected array type"))
    }

    fn strings(&self, name: &str, out: &mut Vec<String>) -> Result<(), DatasetError> {
        let a = self.column(name, &DataType::Utf8)?;
        let a = a
            .as_any()
            .downcast_ref::<StringArray>()
            .ok_or_else(|| self.wrong(name))?;
        out.extend(a.iter().map(|v| v.unwrap_or_default().to_owned()));
        Ok(())
    }

    fn bools(&self, name: &str, out: &mut Vec<bool>) -> Result<(), DatasetError> {
        let a = self.column(name, &DataType::Boolean)?;
        let a = a
            .as_any()
            .downcast_ref::<BooleanArray>()
            .ok_or_else(|| self.wrong(name))?;
        out.extend(a.iter().map(|v| v.unwrap_or_default()));
        Ok(())
    }

    fn ints(&self, name: &str, out: &mut Vec<i64>) -> Result<(), DatasetError> {
        let a = self.column(name, &DataType::Int64)?;
        let a = a
            .as_any()
            .downcast_ref::<Int64Array>()
            .ok_or_else(|| self.wrong(name))?;
        out.extend(a.values().iter().copied());
        Ok(())
    }

    fn uints(&self, name: &str, out: &mut Vec<u64>) -> Result<(), DatasetError> {
        let a = self.column(name, &DataType::UInt64)?;
        let a = a
            .as_any()
            .downcast_ref::<UInt64Array>()
            .ok_or_else(|| self.wrong(name))?;
        out.extend(a.values().iter().copied());
        Ok(())
    }

    fn floats(&self, name: &str, out: &mut Vec<f64>) -> Result<(), DatasetError> {
        let a = self.column(name, &DataType::Float64)?;
        let a = a
            .as_any()
            .downcast_ref::<Float64Array>()
            .ok_or_else(|| self.wrong(name))?;
        out.extend(a.values().iter().copied());
        Ok(())
    }
}

fn check_schema(path: &Path, schema: &Schema) -> Result<(bool, bool), DatasetError> {
    let check =
        |(name, kind): (&str, ColumnKind), required: bool| match schema.field_with_name(name) {
            Ok(field) if kind.accepts(field.data_type()) => Ok(true),
            Ok(field) => Err(DatasetError::WrongType {
                path: path.to_owned(),
                column: name.to_owned(),
                expected: kind.describe().to_owned(),
                found: field.data_type().to_string(),
            }),
            Err(_) if required => Err(DatasetError::MissingColumn {
                path: path.to_owned(),
                column: name.to_owned(),
            }),
            Err(_) => Ok(false),
        };
    for col in COLUMNS {
        check(col, true)?;
    }
    Ok((check(MAP_ID, false)?, check(SLICE_ID, false)?))
}

/// Reads `scenario_<id>.parquet`.
///
/// Errors name the file and the problem: unreadable (truncated, not parquet),
/// a missing column, a column of the wrong type, a null, an unknown object
/// type or category, a negative timestep, no rows, inconsistent metadata, or a
/// focal track that is not among the tracks.
pub fn read_scenario(path: &Path) -> Result<Av2Scenario, DatasetError> {
    let file = std::fs::File::open(path).map_err(|e| DatasetError::io(path, e))?;
    let parquet_err = |source| DatasetError::Parquet {
        path: path.to_owned(),
        source,
    };
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(parquet_err)?;
    let (has_map_id, has_slice_id) = check_schema(path, builder.schema())?;
    let reader = builder.build().map_err(parquet_err)?;

    let mut c = Columns::default();
    let mut rows = 0usize;
    for batch in reader {
        let batch = batch.map_err(|source| DatasetError::Arrow {
            path: path.to_owned(),
            source,
        })?;
        let r = BatchReader {
            path,
            batch: &batch,
            row_offset: rows,
        };
        r.bools("observed", &mut c.observed)?;
        r.strings("track_id", &mut c.track_id)?;
        r.strings("object_type", &mut c.object_type)?;
        r.ints("object_category", &mut c.object_category)?;
        r.ints("timestep", &mut c.timestep)?;
        r.floats("position_x", &mut c.position_x)?;
        r.floats("position_y", &mut c.position_y)?;
        r.floats("heading", &mut c.heading)?;
        r.floats("velocity_x", &mut c.velocity_x)?;
        r.floats("velocity_y", &mut c.velocity_y)?;
        r.strings("scenario_id", &mut c.scenario_id)?;
        r.floats("start_timestamp", &mut c.start_timestamp)?;
        r.floats("end_timestamp", &mut c.end_timestamp)?;
        r.ints("num_timestamps", &mut c.num_timestamps)?;
        r.strings("focal_track_id", &mut c.focal_track_id)?;
        r.strings("city", &mut c.city)?;
        if has_map_id {
            r.uints("map_id", &mut c.map_id)?;
        }
        if has_slice_id {
            r.strings("slice_id", &mut c.slice_id)?;
        }
        rows += batch.num_rows();
    }
    scenario_from_columns(path, c, rows, has_map_id, has_slice_id)
}

fn scenario_from_columns(
    path: &Path,
    c: Columns,
    rows: usize,
    has_map_id: bool,
    has_slice_id: bool,
) -> Result<Av2Scenario, DatasetError> {
    if rows == 0 {
        return Err(DatasetError::invalid(path, "scenario file has no rows"));
    }
    let bad = |column: &str, row: usize, problem: String| DatasetError::BadValue {
        path: path.to_owned(),
        column: column.to_owned(),
        row,
        problem,
    };
    let num_timestamps = usize::try_from(c.num_timestamps[0]).map_err(|_| {
        bad(
            "num_timestamps",
            0,
            format!("negative: {}", c.num_timestamps[0]),
        )
    })?;

    let mut tracks: Vec<Av2Track> = Vec::new();
    let mut index: HashMap<&str, usize> = HashMap::new();
    for row in 0..rows {
        let id = c.track_id[row].as_str();
        let i = match index.get(id) {
            Some(&i) => i,
            None => {
                let object_type = Av2ObjectType::parse(&c.object_type[row]).ok_or_else(|| {
                    bad(
                        "object_type",
                        row,
                        format!("unknown object type `{}`", c.object_type[row]),
                    )
                })?;
                let code = c.object_category[row];
                let category = Av2TrackCategory::from_code(code).ok_or_else(|| {
                    bad(
                        "object_category",
                        row,
                        format!("unknown category {code} (expected 0..=3)"),
                    )
                })?;
                tracks.push(Av2Track {
                    track_id: id.to_owned(),
                    object_type,
                    category,
                    states: Vec::new(),
                });
                index.insert(id, tracks.len() - 1);
                tracks.len() - 1
            }
        };
        let timestep = usize::try_from(c.timestep[row])
            .map_err(|_| bad("timestep", row, format!("negative: {}", c.timestep[row])))?;
        tracks[i].states.push(Av2ObjectState {
            observed: c.observed[row],
            timestep,
            position_x_m: c.position_x[row],
            position_y_m: c.position_y[row],
            heading_rad: c.heading[row],
            velocity_x_mps: c.velocity_x[row],
            velocity_y_mps: c.velocity_y[row],
        });
    }
    for track in &mut tracks {
        track.states.sort_by_key(|s| s.timestep);
        if let Some(w) = track
            .states
            .windows(2)
            .find(|w| w[0].timestep == w[1].timestep)
        {
            return Err(DatasetError::invalid(
                path,
                format!(
                    "track `{}` has two rows for timestep {}",
                    track.track_id, w[0].timestep
                ),
            ));
        }
    }
    let scenario = Av2Scenario {
        scenario_id: c.scenario_id[0].clone(),
        city: c.city[0].clone(),
        focal_track_id: c.focal_track_id[0].clone(),
        start_timestamp_ns: c.start_timestamp[0],
        end_timestamp_ns: c.end_timestamp[0],
        num_timestamps,
        map_id: if has_map_id {
            c.map_id.first().copied()
        } else {
            None
        },
        slice_id: if has_slice_id {
            c.slice_id.first().cloned()
        } else {
            None
        },
        tracks,
    };
    if scenario.focal_track().is_none() {
        return Err(DatasetError::invalid(
            path,
            format!(
                "focal track `{}` is not among the tracks",
                scenario.focal_track_id
            ),
        ));
    }
    Ok(scenario)
}

fn arrow_err(path: &Path) -> impl Fn(arrow::error::ArrowError) -> DatasetError + '_ {
    move |source| DatasetError::Arrow {
        path: path.to_owned(),
        source,
    }
}

/// The record batch of a scenario, in the file's schema.
pub fn scenario_record_batch(
    scenario: &Av2Scenario,
) -> Result<RecordBatch, arrow::error::ArrowError> {
    let n = scenario.num_rows();
    let rows = || {
        scenario
            .tracks
            .iter()
            .flat_map(|t| t.states.iter().map(move |s| (t, s)))
    };
    let num_timestamps = i64::try_from(scenario.num_timestamps).unwrap_or(i64::MAX);
    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(BooleanArray::from(
            rows().map(|(_, s)| s.observed).collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(
            rows().map(|(t, _)| t.track_id.as_str()).collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(
            rows()
                .map(|(t, _)| t.object_type.as_str())
                .collect::<Vec<_>>(),
        )),
        Arc::new(Int64Array::from(
            rows().map(|(t, _)| t.category.code()).collect::<Vec<_>>(),
        )),
        Arc::new(Int64Array::from(
            rows()
                .map(|(_, s)| i64::try_from(s.timestep).unwrap_or(i64::MAX))
                .collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from(
            rows().map(|(_, s)| s.position_x_m).collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from(
            rows().map(|(_, s)| s.position_y_m).collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from(
            rows().map(|(_, s)| s.heading_rad).collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from(
            rows().map(|(_, s)| s.velocity_x_mps).collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from(
            rows().map(|(_, s)| s.velocity_y_mps).collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(vec![scenario.scenario_id.as_str(); n])),
        Arc::new(Float64Array::from(vec![scenario.start_timestamp_ns; n])),
        Arc::new(Float64Array::from(vec![scenario.end_timestamp_ns; n])),
        Arc::new(Int64Array::from(vec![num_timestamps; n])),
        Arc::new(StringArray::from(vec![scenario.focal_track_id.as_str(); n])),
        Arc::new(StringArray::from(vec![scenario.city.as_str(); n])),
    ];
    if let Some(map_id) = scenario.map_id {
        columns.push(Arc::new(UInt64Array::from(vec![map_id; n])));
    }
    if let Some(slice_id) = &scenario.slice_id {
        columns.push(Arc::new(StringArray::from(vec![slice_id.as_str(); n])));
    }
    let schema = scenario_schema(scenario.map_id.is_some(), scenario.slice_id.is_some());
    RecordBatch::try_new(Arc::new(schema), columns)
}

/// Writes `scenario_<id>.parquet` (see the module docs for the schema).
pub fn write_scenario_parquet(path: &Path, scenario: &Av2Scenario) -> Result<(), DatasetError> {
    if scenario.focal_track().is_none() {
        return Err(DatasetError::Scenario {
            scenario_id: scenario.scenario_id.clone(),
            problem: format!(
                "focal track `{}` is not among the tracks",
                scenario.focal_track_id
            ),
        });
    }
    if scenario.num_rows() == 0 {
        return Err(DatasetError::Scenario {
            scenario_id: scenario.scenario_id.clone(),
            problem: "no track states to write".to_owned(),
        });
    }
    let batch = scenario_record_batch(scenario).map_err(arrow_err(path))?;
    write_parquet(path, &batch)
}
