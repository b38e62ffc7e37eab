//! Reading `.rrd` recordings back: what [`super::Recorder`] wrote, decoded
//! with rerun's own decoder (`re_log_encoding`), chunk by chunk, into plain
//! Rust values ([`RecordingContents`]).
//!
//! A recording that was cut short (a run killed mid-way, a file truncated at
//! any byte) reads as far as it is whole: [`RecordingContents::truncated`]
//! says so, and nothing panics.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::BufReader;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use rerun::external::arrow::array::{Array, ArrayRef, AsArray, ListArray};
use rerun::external::arrow::datatypes::{Float32Type, Float64Type, UInt16Type, UInt32Type};
use rerun::external::re_log_encoding::DecoderApp;
use rerun::log::{Chunk, LogMsg, RowId};
use rerun::{ComponentIdentifier, EntityPath, StoreKind, TimelineName};

use super::buffer::{AGENTS_ENTITY, PEOPLE_ENTITY, SCORES_ENTITY};
use super::scores::{rows_from_batches, score_component, ScoreRow};
use serde::{Deserialize, Serialize};

/// The `step` timeline (sequence).
pub const STEP_TIMELINE: &str = "step";
/// The `sim_time` timeline (duration).
pub const SIM_TIME_TIMELINE: &str = "sim_time";

/// Why a recording could not be read. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum RrdReadError {
    #[error("{path}: {error}")]
    Io { path: String, error: std::io::Error },
    #[error("{path}: not a rerun recording: {message}")]
    NotRrd { path: String, message: String },
    #[error("{path}: {message}")]
    Render { path: String, message: String },
    #[error("{path}: the file is empty (0 bytes), not a recording")]
    Empty { path: String },
    #[error("{path}: the recording has no steps ({message})")]
    NoSteps { path: String, message: String },
}

pub(super) fn io_err(path: &Path, error: std::io::Error) -> RrdReadError {
    RrdReadError::Io {
        path: path.display().to_string(),
        error,
    }
}

// ---------------------------------------------------------------------------
// The decoding pass.

/// How far the byte stream of a file could be decoded.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StreamStatus {
    /// Size of the file, bytes.
    pub file_bytes: u64,
    /// Bytes the decoder consumed (less than the file when it ends mid-message).
    pub bytes_decoded: u64,
    /// Messages decoded.
    pub messages: usize,
    /// Data chunks of the recording store read.
    pub chunks: usize,
    /// Whether the stream's end-of-stream footer was found (a recording that
    /// was closed properly has one).
    pub footer: bool,
    /// The file ends early: no footer, undecoded trailing bytes, or a decode
    /// error part-way.
    pub truncated: bool,
    /// What went wrong part-way, if anything.
    pub problem: Option<String>,
}

/// Decodes `path` and calls `f` on every data chunk of the recording (not
/// blueprint) store, in file order. Stops quietly at the first undecodable
/// message; an error only when the file cannot be opened or does not start
/// like an `.rrd`.
pub(super) fn for_each_chunk(
    path: &Path,
    mut f: impl FnMut(&Chunk),
) -> Result<StreamStatus, RrdReadError> {
    let file = File::open(path).map_err(|e| io_err(path, e))?;
    let file_bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
    let mut it = DecoderApp::decode_lazy(BufReader::new(file));
    let mut status = StreamStatus {
        file_bytes,
        ..StreamStatus::default()
    };
    loop {
        let next = match catch_unwind(AssertUnwindSafe(|| it.next())) {
            Ok(next) => next,
            Err(_) => {
                status.problem = Some("the rrd decoder panicked".to_owned());
                break;
            }
        };
        let msg = match next {
            None => break,
            Some(Ok(msg)) => msg,
            Some(Err(e)) => {
                if status.messages == 0 {
                    return Err(RrdReadError::NotRrd {
                        path: path.display().to_string(),
                        message: e.to_string(),
                    });
                }
                // The decoder may not advance past a bad header: stop here.
                status.problem = Some(format!("decoding stopped: {e}"));
                break;
            }
        };
        status.messages += 1;
        let LogMsg::ArrowMsg(store_id, arrow_msg) = msg else {
            continue;
        };
        if store_id.kind() != StoreKind::Recording {
            continue;
        }
        match Chunk::from_arrow_msg(&arrow_msg) {
            Ok(chunk) => {
                status.chunks += 1;
                if catch_unwind(AssertUnwindSafe(|| f(&chunk))).is_err() {
                    status.problem = Some(format!(
                        "reading a chunk of {} panicked",
                        chunk.entity_path()
                    ));
                    break;
                }
            }
            Err(e) => {
                status.problem = Some(format!("a chunk could not be read: {e}"));
            }
        }
    }
    status.bytes_decoded = it.num_bytes_processed();
    status.footer = it.rrd_manifests().is_ok_and(|m| !m.is_empty());
    status.truncated =
        status.problem.is_some() || !status.footer || status.bytes_decoded < status.file_bytes;
    Ok(status)
}

// ---------------------------------------------------------------------------
// Arrow access.

/// The column of component `name` (`LineStrips2D:strips`) of a chunk.
pub(super) fn component<'a>(chunk: &'a Chunk, name: &str) -> Option<&'a ListArray> {
    let id = ComponentIdentifier::try_new(name).ok()?;
    chunk.components().get_array(id)
}

/// The component batch of one row; `None` when the row has none.
pub(super) fn row_batch(list: &ListArray, row: usize) -> Option<ArrayRef> {
    (row < list.len() && list.is_valid(row)).then(|| list.value(row))
}

fn strings(arr: &dyn Array) -> Vec<String> {
    if let Some(s) = arr.as_string_opt::<i32>() {
        s.iter().flatten().map(str::to_owned).collect()
    } else if let Some(s) = arr.as_string_opt::<i64>() {
        s.iter().flatten().map(str::to_owned).collect()
    } else {
        Vec::new()
    }
}

fn f64s(arr: &dyn Array) -> Vec<f64> {
    arr.as_primitive_opt::<Float64Type>()
        .map(|a| a.iter().flatten().collect())
        .unwrap_or_default()
}

pub(super) fn f32s(arr: &dyn Array) -> Vec<f32> {
    arr.as_primitive_opt::<Float32Type>()
        .map(|a| a.iter().flatten().collect())
        .unwrap_or_default()
}

fn u16s(arr: &dyn Array) -> Vec<u16> {
    arr.as_primitive_opt::<UInt16Type>()
        .map(|a| a.iter().flatten().collect())
        .unwrap_or_default()
}

pub(super) fn u32s(arr: &dyn Array) -> Vec<u32> {
    arr.as_primitive_opt::<UInt32Type>()
        .map(|a| a.iter().flatten().collect())
        .unwrap_or_default()
}

/// `[N]` 2D points of a `FixedSizeList<2, f32>` array.
pub(super) fn points2(arr: &dyn Array) -> Vec<[f32; 2]> {
    let Some(fsl) = arr.as_fixed_size_list_opt() else {
        return Vec::new();
    };
    let Some(values) = fsl.values().as_primitive_opt::<Float32Type>() else {
        return Vec::new();
    };
    if fsl.value_length() != 2 {
        return Vec::new();
    }
    (0..fsl.len())
        .filter(|&j| fsl.is_valid(j))
        .filter_map(|j| {
            let o = usize::try_from(fsl.value_offset(j)).ok()?;
            (o + 1 < values.len()).then(|| [values.value(o), values.value(o + 1)])
        })
        .collect()
}

/// `[S][P]` 2D line strips of a `List<FixedSizeList<2, f32>>` array.
pub(super) fn strips2(arr: &dyn Array) -> Vec<Vec<[f32; 2]>> {
    let Some(list) = arr.as_list_opt::<i32>() else {
        return Vec::new();
    };
    (0..list.len())
        .filter(|&j| list.is_valid(j))
        .map(|j| points2(list.value(j).as_ref()))
        .collect()
}

/// Time of one row on the two destine timelines.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct RowTime {
    pub(super) step: Option<i64>,
    pub(super) sim_time_s: Option<f64>,
    pub(super) row_id: RowId,
}

pub(super) fn row_times(chunk: &Chunk) -> Vec<RowTime> {
    let step = chunk.timelines().get(&TimelineName::from(STEP_TIMELINE));
    let sim = chunk
        .timelines()
        .get(&TimelineName::from(SIM_TIME_TIMELINE));
    let row_ids = chunk.row_ids_slice();
    (0..chunk.num_rows())
        .map(|i| RowTime {
            step: step.and_then(|c| c.times_raw().get(i).copied()),
            sim_time_s: sim.and_then(|c| c.times_raw().get(i).map(|&ns| ns as f64 / 1e9)),
            row_id: row_ids.get(i).copied().unwrap_or(RowId::ZERO),
        })
        .collect()
}

fn entity_string(path: &EntityPath) -> String {
    let s = path.to_string();
    s.strip_prefix('/').map(str::to_owned).unwrap_or(s)
}

/// `[N]` the labels of one row of a chunk's `labels` component.
pub(super) fn labels_of_row(labels: Option<&ListArray>, row: usize) -> Vec<String> {
    labels
        .and_then(|l| row_batch(l, row))
        .map(|b| strings(&b))
        .unwrap_or_default()
}

// ---------------------------------------------------------------------------
// What a recording holds.

/// What was logged to one entity.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EntityInfo {
    /// Archetypes, short names (`LineStrips2D`, `TextLog`, ...).
    pub archetypes: BTreeSet<String>,
    /// Components (`LineStrips2D:strips`, `Scalars:scalars`, ...).
    pub components: BTreeSet<String>,
    /// Whether anything was logged statically.
    pub is_static: bool,
    /// Rows logged (all components together).
    pub rows: usize,
}

/// The range of one timeline over everything logged on it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Range<T> {
    pub min: T,
    pub max: T,
}

impl<T: PartialOrd + Copy> Range<T> {
    fn extend(range: &mut Option<Range<T>>, v: T) {
        match range {
            Some(r) => {
                if v < r.min {
                    r.min = v;
                }
                if v > r.max {
                    r.max = v;
                }
            }
            None => *range = Some(Range { min: v, max: v }),
        }
    }
}

/// One row of a text log (`events`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TextRow {
    pub text: String,
    pub level: Option<String>,
    /// The `step` it was logged at.
    pub step: Option<i64>,
    /// The `sim_time` it was logged at, seconds.
    pub sim_time_s: Option<f64>,
    #[serde(skip)]
    row_id: Option<RowId>,
}

/// The last value of a scalar entity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LastScalar {
    pub value: f64,
    pub step: Option<i64>,
    pub sim_time_s: Option<f64>,
    #[serde(skip)]
    row_id: Option<RowId>,
}

/// Everything [`read_recording`] gets out of an `.rrd`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RecordingContents {
    pub path: PathBuf,
    /// The file ends early (see [`StreamStatus::truncated`]).
    pub truncated: bool,
    pub stream: StreamStatus,
    /// Every entity path (without the leading `/`) and what was logged to it.
    pub entities: BTreeMap<String, EntityInfo>,
    /// The `step` timeline's range.
    pub step_range: Option<Range<i64>>,
    /// The `sim_time` timeline's range, seconds.
    pub sim_time_range_s: Option<Range<f64>>,
    /// The static `run` JSON text (the last one logged).
    pub run_json: Option<String>,
    /// The static `summary` JSON text (the last one logged).
    pub summary_json: Option<String>,
    /// The scored predictions (`scores`), in time order (by matured step,
    /// then as logged).
    pub scores: Vec<ScoreRow>,
    /// `scores` rows that could not be read (missing or misaligned
    /// components), with why.
    pub unreadable_scores: Vec<String>,
    /// The `events` rows, in time order.
    pub events: Vec<TextRow>,
    /// The last value of each `metrics/...` and `ego/...` scalar, by entity path.
    pub metrics_last: BTreeMap<String, LastScalar>,
    /// The distinct agent ids (labels) of the `agents` boxes and `people`
    /// discs.
    pub agents: BTreeSet<String>,
    /// Each agent's class id (the annotation context's: an index into
    /// [`AgentKind::ALL`](destine_predictor::AgentKind::ALL)), as first logged.
    pub agent_classes: BTreeMap<String, u16>,
    /// The static map: lane centre lines (`map/lanes`).
    #[serde(skip)]
    pub map_lanes: Vec<Vec<[f32; 2]>>,
    /// The static map: drivable-area outlines (`map/drivable`).
    #[serde(skip)]
    pub map_drivable: Vec<Vec<[f32; 2]>>,
}

impl RecordingContents {
    /// The components logged to `entity`, if it exists.
    pub fn components_of(&self, entity: &str) -> Option<&BTreeSet<String>> {
        self.entities.get(entity).map(|e| &e.components)
    }

    fn ingest(&mut self, chunk: &Chunk, static_rows: &mut BTreeMap<String, RowId>) {
        let path = chunk.entity_path();
        let name = entity_string(path);
        let times = row_times(chunk);
        let info = self.entities.entry(name.clone()).or_default();
        info.rows += chunk.num_rows();
        info.is_static |= chunk.is_static();
        for d in chunk.components().component_descriptors() {
            info.components.insert(d.component.as_str().to_owned());
            if let Some(a) = d.archetype {
                let a = a.as_str();
                let short = a.strip_prefix("rerun.archetypes.").unwrap_or(a);
                info.archetypes.insert(short.to_owned());
            }
        }
        for t in &times {
            if let Some(s) = t.step {
                Range::extend(&mut self.step_range, s);
            }
            if let Some(s) = t.sim_time_s {
                Range::extend(&mut self.sim_time_range_s, s);
            }
        }
        // Static values: the last row (by row id) wins, as in the viewer.
        let mut newest_static = |key: &str, row_id: RowId| -> bool {
            match static_rows.get(key) {
                Some(&old) if old > row_id => false,
                _ => {
                    static_rows.insert(key.to_owned(), row_id);
                    true
                }
            }
        };
        match name.as_str() {
            "run" | "summary" => {
                let Some(col) = component(chunk, "TextDocument:text") else {
                    return;
                };
                for (i, t) in times.iter().enumerate() {
                    let Some(text) = row_batch(col, i).and_then(|b| strings(&b).pop()) else {
                        continue;
                    };
                    if newest_static(&name, t.row_id) {
                        if name == "run" {
                            self.run_json = Some(text);
                        } else {
                            self.summary_json = Some(text);
                        }
                    }
                }
            }
            "map/lanes" | "map/drivable" => {
                let Some(col) = component(chunk, "LineStrips2D:strips") else {
                    return;
                };
                for (i, t) in times.iter().enumerate() {
                    let Some(batch) = row_batch(col, i) else {
                        continue;
                    };
                    if newest_static(&name, t.row_id) {
                        let strips = strips2(&batch);
                        if name == "map/lanes" {
                            self.map_lanes = strips;
                        } else {
                            self.map_drivable = strips;
                        }
                    }
                }
            }
            AGENTS_ENTITY | PEOPLE_ENTITY => {
                let archetype = if name == AGENTS_ENTITY {
                    "LineStrips2D"
                } else {
                    "Points2D"
                };
                let labels = component(chunk, &format!("{archetype}:labels"));
                let classes = component(chunk, &format!("{archetype}:class_ids"));
                for i in 0..times.len() {
                    let class_ids = classes
                        .and_then(|c| row_batch(c, i))
                        .map(|b| u16s(&b))
                        .unwrap_or_default();
                    for (j, id) in labels_of_row(labels, i).into_iter().enumerate() {
                        if let Some(&class) = class_ids.get(j) {
                            self.agent_classes.entry(id.clone()).or_insert(class);
                        }
                        if !self.agents.contains(&id) {
                            self.agents.insert(id);
                        }
                    }
                }
            }
            // The static row holds the value names only.
            SCORES_ENTITY if !chunk.is_static() => {
                for (i, t) in times.iter().enumerate() {
                    let batch = |field: &str| {
                        component(chunk, score_component(field).as_str())
                            .and_then(|c| row_batch(c, i))
                    };
                    let step = t.step.and_then(|s| u64::try_from(s).ok()).unwrap_or(0);
                    match rows_from_batches(batch, step, t.sim_time_s.unwrap_or(f64::NAN)) {
                        Ok(rows) => self.scores.extend(rows),
                        Err(e) => self
                            .unreadable_scores
                            .push(format!("step {}: {e}", t.step.unwrap_or(-1))),
                    }
                }
            }
            "events" => {
                let Some(col) = component(chunk, "TextLog:text") else {
                    return;
                };
                let levels = component(chunk, "TextLog:level");
                for (i, t) in times.iter().enumerate() {
                    let Some(text) = row_batch(col, i).and_then(|b| strings(&b).pop()) else {
                        continue;
                    };
                    let level = levels
                        .and_then(|l| row_batch(l, i))
                        .and_then(|b| strings(&b).pop());
                    let row = TextRow {
                        text,
                        level,
                        step: t.step,
                        sim_time_s: t.sim_time_s,
                        row_id: Some(t.row_id),
                    };
                    self.events.push(row);
                }
            }
            _ if name.starts_with("metrics/") || name.starts_with("ego/") => {
                let Some(col) = component(chunk, "Scalars:scalars") else {
                    return;
                };
                for (i, t) in times.iter().enumerate() {
                    let Some(value) = row_batch(col, i).and_then(|b| f64s(&b).pop()) else {
                        continue;
                    };
                    let key = (t.step, t.row_id);
                    let newer = match self.metrics_last.get(&name) {
                        Some(old) => key >= (old.step, old.row_id.unwrap_or(RowId::ZERO)),
                        None => true,
                    };
                    if newer {
                        self.metrics_last.insert(
                            name.clone(),
                            LastScalar {
                                value,
                                step: t.step,
                                sim_time_s: t.sim_time_s,
                                row_id: Some(t.row_id),
                            },
                        );
                    }
                }
            }
            _ => {}
        }
    }

    fn finish(&mut self) {
        let order = |r: &TextRow| (r.step.unwrap_or(i64::MIN), r.row_id.unwrap_or(RowId::ZERO));
        // Stable: a step's scores keep their order.
        self.scores.sort_by_key(|r| r.matured_step);
        self.events.sort_by_key(order);
    }
}

/// Reads everything [`RecordingContents`] holds from an `.rrd` file.
pub fn read_recording(path: &Path) -> Result<RecordingContents, RrdReadError> {
    let mut contents = RecordingContents {
        path: path.to_path_buf(),
        ..RecordingContents::default()
    };
    let mut static_rows = BTreeMap::new();
    let stream = for_each_chunk(path, |chunk| contents.ingest(chunk, &mut static_rows))?;
    contents.truncated = stream.truncated;
    contents.stream = stream;
    contents.finish();
    Ok(contents)
}

/// Checks that what [`read_recording`] got out of a file can be reviewed:
/// the file is not empty, at least one rerun message decoded, and at least
/// one row sits on the `step` timeline. [`read_recording`] itself reads any
/// prefix of a recording without an error (as far as it is whole); a review
/// of a file with no step is an error.
pub fn check_has_steps(contents: &RecordingContents) -> Result<(), RrdReadError> {
    let path = contents.path.display().to_string();
    let stream = &contents.stream;
    if stream.file_bytes == 0 {
        return Err(RrdReadError::Empty { path });
    }
    if stream.messages == 0 {
        return Err(RrdReadError::NotRrd {
            path,
            message: format!(
                "none of its {} bytes decode as a rerun message (not an .rrd, or cut before \
                 its first message)",
                stream.file_bytes
            ),
        });
    }
    if contents.step_range.is_none() {
        let what = if contents.run_json.is_some() {
            "it holds the run's static data only: the run stopped before its first step"
        } else {
            "nothing is logged on the `step` timeline: not a destine run recording, or cut \
             before its first step"
        };
        return Err(RrdReadError::NoSteps {
            path,
            message: format!(
                "{what}; {} messages, {} of {} bytes decoded{}",
                stream.messages,
                stream.bytes_decoded,
                stream.file_bytes,
                if contents.truncated {
                    ", truncated"
                } else {
                    ""
                }
            ),
        });
    }
    Ok(())
}

/// [`read_recording`] and [`check_has_steps`]: a recording that can be
/// reviewed.
pub fn read_recording_with_steps(path: &Path) -> Result<RecordingContents, RrdReadError> {
    let contents = read_recording(path)?;
    check_has_steps(&contents)?;
    Ok(contents)
}

/// The data chunks of a recording in file order: entity path, rows, static.
pub fn chunk_order(path: &Path) -> Result<Vec<(String, usize, bool)>, RrdReadError> {
    let mut out = Vec::new();
    for_each_chunk(path, |c| {
        out.push((entity_string(c.entity_path()), c.num_rows(), c.is_static()));
    })?;
    Ok(out)
}
