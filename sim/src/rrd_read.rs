//! Reading `.rrd` recordings back: what [`crate::record::Recorder`] wrote,
//! decoded with rerun's own decoder (`re_log_encoding`), chunk by chunk, into
//! plain Rust values; and `inspect`, the headless review of a recording built
//! on it (summary metrics recomputed from the `scores` rows, the worst
//! predictions, the events, PNG renderings of the worst cases).
//!
//! A recording that was cut short (a run killed mid-way, a file truncated at
//! any byte) reads as far as it is whole: [`RecordingContents::truncated`]
//! says so, and nothing panics.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::BufReader;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use destine_predictor::metrics::{
    AgentScore, MetricResult, MetricsAccumulator, MetricsSummary, OffroadCounts, DE_SECONDS,
};
use rerun::external::arrow::array::{Array, ArrayRef, AsArray, ListArray};
use rerun::external::arrow::datatypes::{Float32Type, Float64Type, UInt32Type};
use rerun::external::re_log_encoding::DecoderApp;
use rerun::log::{Chunk, LogMsg, RowId};
use rerun::{ComponentIdentifier, EntityPath, StoreKind, TimelineName};
use serde::{Deserialize, Serialize};

/// The `step` timeline (sequence).
pub const STEP_TIMELINE: &str = "step";
/// The `sim_time` timeline (duration).
pub const SIM_TIME_TIMELINE: &str = "sim_time";
/// How many worst predictions [`inspect`] lists.
pub const WORST_COUNT: usize = 10;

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

fn io_err(path: &Path, error: std::io::Error) -> RrdReadError {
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
fn for_each_chunk(path: &Path, mut f: impl FnMut(&Chunk)) -> Result<StreamStatus, RrdReadError> {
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

fn component<'a>(chunk: &'a Chunk, name: &'static str) -> Option<&'a ListArray> {
    chunk
        .components()
        .get_array(ComponentIdentifier::from(name))
}

/// The component batch of one row; `None` when the row has none.
fn row_batch(list: &ListArray, row: usize) -> Option<ArrayRef> {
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

fn u32s(arr: &dyn Array) -> Vec<u32> {
    arr.as_primitive_opt::<UInt32Type>()
        .map(|a| a.iter().flatten().collect())
        .unwrap_or_default()
}

/// `[N]` 2D points of a `FixedSizeList<2, f32>` array.
fn points2(arr: &dyn Array) -> Vec<[f32; 2]> {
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
fn strips2(arr: &dyn Array) -> Vec<Vec<[f32; 2]>> {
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
struct RowTime {
    step: Option<i64>,
    sim_time_s: Option<f64>,
    row_id: RowId,
}

fn row_times(chunk: &Chunk) -> Vec<RowTime> {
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

/// The agent id of an `agents/<id>` entity (exactly two parts).
fn agent_id(path: &EntityPath) -> Option<String> {
    let parts: Vec<_> = path.iter().collect();
    match parts.as_slice() {
        [first, id] if first.unescaped_str() == "agents" => Some(id.unescaped_str().to_owned()),
        _ => None,
    }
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

/// One row of a text log (`scores`, `events`).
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
    /// The `scores` rows (JSON texts), in time order.
    pub scores: Vec<TextRow>,
    /// The `events` rows, in time order.
    pub events: Vec<TextRow>,
    /// The last value of each `metrics/...` scalar, by entity path.
    pub metrics_last: BTreeMap<String, LastScalar>,
    /// The distinct agent ids of the `agents/<id>` entities.
    pub agents: BTreeSet<String>,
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
        if let Some(id) = agent_id(path) {
            self.agents.insert(id);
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
            "scores" | "events" => {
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
                    if name == "scores" {
                        self.scores.push(row);
                    } else {
                        self.events.push(row);
                    }
                }
            }
            _ if name.starts_with("metrics/") => {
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
        self.scores.sort_by_key(order);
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

// ---------------------------------------------------------------------------
// Score rows.

/// `MetricResult` as JSON writes it: an undefined (NaN) value is `null`.
#[derive(Deserialize)]
struct JsonMetric {
    value: Option<f64>,
    valid: bool,
}

impl From<JsonMetric> for MetricResult {
    fn from(m: JsonMetric) -> Self {
        MetricResult {
            value: m.value.unwrap_or(f64::NAN),
            valid: m.valid,
        }
    }
}

/// `AgentScore` as JSON writes it (NaN and infinities are `null`).
#[derive(Deserialize)]
struct JsonScore {
    best_mode: Option<usize>,
    p_best: Option<f64>,
    min_ade_m: JsonMetric,
    min_fde_m: JsonMetric,
    miss: JsonMetric,
    brier_min_fde_m: JsonMetric,
    /// minDE at 1 s, 2 s, ...: 3 entries for the predictor's 3 s, up to
    /// [`DE_SECONDS`].
    min_de_m: Vec<JsonMetric>,
    offroad: Option<OffroadCounts>,
}

impl From<JsonScore> for AgentScore {
    fn from(s: JsonScore) -> Self {
        let mut min_de_m = [MetricResult::UNDEFINED; DE_SECONDS];
        for (slot, m) in min_de_m.iter_mut().zip(s.min_de_m) {
            *slot = m.into();
        }
        AgentScore {
            best_mode: s.best_mode,
            p_best: s.p_best.unwrap_or(f64::NAN),
            min_ade_m: s.min_ade_m.into(),
            min_fde_m: s.min_fde_m.into(),
            miss: s.miss.into(),
            brier_min_fde_m: s.brier_min_fde_m.into(),
            min_de_m,
            offroad: s.offroad,
        }
    }
}

#[derive(Deserialize)]
struct JsonScoreRow {
    agent: String,
    made_step: u64,
    made_time_s: f64,
    behaviour: String,
    k1: JsonScore,
    k6: JsonScore,
}

/// One `scores` row, parsed.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoreRecord {
    pub agent: String,
    pub made_step: u64,
    pub made_time_s: f64,
    pub behaviour: String,
    pub k1: AgentScore,
    pub k6: AgentScore,
    /// When the row was logged (the prediction matured).
    pub matured_step: Option<i64>,
    pub matured_time_s: Option<f64>,
}

/// Parses one `scores` row's JSON (see [`crate::record`]).
pub fn parse_score_row(row: &TextRow) -> Result<ScoreRecord, serde_json::Error> {
    let r: JsonScoreRow = serde_json::from_str(&row.text)?;
    Ok(ScoreRecord {
        agent: r.agent,
        made_step: r.made_step,
        made_time_s: r.made_time_s,
        behaviour: r.behaviour,
        k1: r.k1.into(),
        k6: r.k6.into(),
        matured_step: row.step,
        matured_time_s: row.sim_time_s,
    })
}

// ---------------------------------------------------------------------------
// inspect.

/// One of the worst predictions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorstCase {
    pub agent: String,
    pub made_step: u64,
    pub made_time_s: f64,
    pub matured_step: Option<i64>,
    pub matured_time_s: Option<f64>,
    pub behaviour: String,
    pub k6_min_fde_m: f64,
    pub k6_min_ade_m: Option<f64>,
    pub k6_best_mode: Option<usize>,
    pub k6_p_best: Option<f64>,
    pub k6_miss: bool,
    pub k1_min_fde_m: Option<f64>,
}

/// A recorded event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    pub sim_time_s: Option<f64>,
    pub step: Option<i64>,
    pub level: String,
    pub text: String,
}

/// How the recomputed metrics compare with the recording's `summary`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SummaryCheck {
    /// Whether the recording has a `summary` (that parses as JSON).
    pub present: bool,
    /// `metrics`, `by_behaviour` and `scored` agree (within 1e-9 relative);
    /// `None` without a summary.
    pub matches: Option<bool>,
    /// Where they differ: `key: recorded vs recomputed`.
    pub mismatches: Vec<String>,
}

/// The headless review of one recording: the run summary's keys (DESIGN.md)
/// recomputed from the recording alone, plus the worst predictions and the
/// events.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InspectReport {
    pub file: String,
    pub scenario: Option<String>,
    pub seed: Option<u64>,
    pub predictor: Option<String>,
    /// False when the recording has no `summary`, the summary says the run
    /// was cut short, or the file is truncated.
    pub complete: bool,
    pub truncated: bool,
    /// The last `step` (the driver counts steps from 1).
    pub steps: u64,
    /// The last `sim_time`, seconds.
    pub sim_time_s: f64,
    /// The `sim_time` range, seconds.
    pub sim_time_range_s: Option<Range<f64>>,
    /// From the recording's `summary`, when there is one.
    pub wall_s: Option<f64>,
    pub agents_seen: usize,
    /// Scored predictions (`scores` rows).
    pub scored: usize,
    pub metrics: MetricsSummary,
    pub by_behaviour: BTreeMap<String, MetricsSummary>,
    /// `scores` rows that did not parse (not counted).
    pub unreadable_scores: usize,
    pub summary_check: SummaryCheck,
    /// The recording's `summary`, as written by `run`.
    pub recorded_summary: Option<serde_json::Value>,
    /// The last value of each `metrics/...` scalar.
    pub metrics_last: BTreeMap<String, f64>,
    /// The worst predictions by K = 6 minFDE, worst first.
    pub worst: Vec<WorstCase>,
    pub events: Vec<Event>,
    /// The recording's entities, grouped by kind: paths with the agent id
    /// replaced by `*` (`agents/*/modes`), each with how many there are and
    /// what was logged to them.
    pub entities: BTreeMap<String, EntityGroup>,
}

/// Entities of one kind (see [`InspectReport::entities`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EntityGroup {
    pub count: usize,
    pub archetypes: BTreeSet<String>,
    pub components: BTreeSet<String>,
}

/// `agents/<id>/rest` -> `agents/*/rest`; other paths unchanged.
pub fn entity_kind(path: &str) -> String {
    match path.strip_prefix("agents/") {
        Some(rest) => match rest.split_once('/') {
            Some((_, tail)) => format!("agents/*/{tail}"),
            None => "agents/*".to_owned(),
        },
        None => path.to_owned(),
    }
}

fn group_entities(entities: &BTreeMap<String, EntityInfo>) -> BTreeMap<String, EntityGroup> {
    let mut out: BTreeMap<String, EntityGroup> = BTreeMap::new();
    for (path, info) in entities {
        let g = out.entry(entity_kind(path)).or_default();
        g.count += 1;
        g.archetypes.extend(info.archetypes.iter().cloned());
        g.components.extend(info.components.iter().cloned());
    }
    out
}

fn json_str(v: Option<&serde_json::Value>, key: &str) -> Option<String> {
    v.and_then(|v| v.get(key))
        .and_then(|x| x.as_str())
        .map(str::to_owned)
}

fn json_u64(v: Option<&serde_json::Value>, key: &str) -> Option<u64> {
    v.and_then(|v| v.get(key)).and_then(|x| x.as_u64())
}

fn close(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1e-12)
}

/// Compares a recorded JSON value with a recomputed one; lists differences.
fn compare_json(
    key: &str,
    recorded: &serde_json::Value,
    recomputed: &serde_json::Value,
    out: &mut Vec<String>,
) {
    use serde_json::Value;
    match (recorded, recomputed) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                let sub = format!("{key}.{k}");
                match (a.get(k), b.get(k)) {
                    (Some(x), Some(y)) => compare_json(&sub, x, y, out),
                    (Some(x), None) => out.push(format!("{sub}: {x} vs (absent)")),
                    (None, Some(y)) => out.push(format!("{sub}: (absent) vs {y}")),
                    (None, None) => {}
                }
            }
        }
        (Value::Number(a), Value::Number(b)) => {
            let same = match (a.as_f64(), b.as_f64()) {
                (Some(x), Some(y)) => close(x, y),
                _ => a == b,
            };
            if !same {
                out.push(format!("{key}: {a} vs {b}"));
            }
        }
        (a, b) => {
            if a != b {
                out.push(format!("{key}: {a} vs {b}"));
            }
        }
    }
}

/// Builds the report of already read contents (see [`inspect`]).
pub fn inspect_contents(contents: &RecordingContents) -> InspectReport {
    let run: Option<serde_json::Value> = contents
        .run_json
        .as_deref()
        .and_then(|t| serde_json::from_str(t).ok());
    let summary: Option<serde_json::Value> = contents
        .summary_json
        .as_deref()
        .and_then(|t| serde_json::from_str(t).ok());

    let mut overall = MetricsAccumulator::new();
    let mut by_behaviour: BTreeMap<String, MetricsAccumulator> = BTreeMap::new();
    let mut records = Vec::new();
    let mut unreadable = 0;
    for row in &contents.scores {
        match parse_score_row(row) {
            Ok(r) => {
                overall.add_scores(&r.k1, &r.k6);
                by_behaviour
                    .entry(r.behaviour.clone())
                    .or_default()
                    .add_scores(&r.k1, &r.k6);
                records.push(r);
            }
            Err(_) => unreadable += 1,
        }
    }
    let metrics = overall.summary();
    let by_behaviour: BTreeMap<String, MetricsSummary> = by_behaviour
        .into_iter()
        .map(|(k, v)| (k, v.summary()))
        .collect();
    let scored = records.len();

    // Worst by K = 6 minFDE; ties keep time order.
    let mut ranked: Vec<(f64, &ScoreRecord)> = records
        .iter()
        .filter_map(|r| {
            r.k6.min_fde_m
                .get()
                .filter(|v| v.is_finite())
                .map(|v| (v, r))
        })
        .collect();
    ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
    let worst = ranked
        .into_iter()
        .take(WORST_COUNT)
        .map(|(fde, r)| WorstCase {
            agent: r.agent.clone(),
            made_step: r.made_step,
            made_time_s: r.made_time_s,
            matured_step: r.matured_step,
            matured_time_s: r.matured_time_s,
            behaviour: r.behaviour.clone(),
            k6_min_fde_m: fde,
            k6_min_ade_m: r.k6.min_ade_m.get(),
            k6_best_mode: r.k6.best_mode,
            k6_p_best: Some(r.k6.p_best).filter(|p| p.is_finite()),
            k6_miss: r.k6.miss.get().is_some_and(|m| m > 0.5),
            k1_min_fde_m: r.k1.min_fde_m.get(),
        })
        .collect();

    let mut check = SummaryCheck {
        present: summary.is_some(),
        ..SummaryCheck::default()
    };
    if let Some(s) = &summary {
        let mut mism = Vec::new();
        let pairs = [
            ("metrics", serde_json::to_value(metrics).ok()),
            ("by_behaviour", serde_json::to_value(&by_behaviour).ok()),
            ("scored", Some(serde_json::Value::from(scored))),
        ];
        for (key, mine) in pairs {
            match (s.get(key), mine) {
                (Some(rec), Some(mine)) => compare_json(key, rec, &mine, &mut mism),
                (None, _) => mism.push(format!("{key}: absent from the summary")),
                (_, None) => mism.push(format!("{key}: could not be recomputed")),
            }
        }
        check.matches = Some(mism.is_empty());
        check.mismatches = mism;
    }

    let summary_complete = summary
        .as_ref()
        .and_then(|s| s.get("complete"))
        .and_then(|c| c.as_bool())
        .unwrap_or(false);
    let events = contents
        .events
        .iter()
        .map(|e| Event {
            sim_time_s: e.sim_time_s,
            step: e.step,
            level: e.level.clone().unwrap_or_else(|| "INFO".to_owned()),
            text: e.text.clone(),
        })
        .collect();
    InspectReport {
        file: contents.path.display().to_string(),
        scenario: json_str(run.as_ref(), "scenario")
            .or_else(|| json_str(summary.as_ref(), "scenario")),
        seed: json_u64(run.as_ref(), "seed").or_else(|| json_u64(summary.as_ref(), "seed")),
        predictor: json_str(run.as_ref(), "predictor")
            .or_else(|| json_str(summary.as_ref(), "predictor")),
        complete: summary_complete && !contents.truncated,
        truncated: contents.truncated,
        steps: contents
            .step_range
            .map_or(0, |r| u64::try_from(r.max).unwrap_or(0)),
        sim_time_s: contents.sim_time_range_s.map_or(0.0, |r| r.max),
        sim_time_range_s: contents.sim_time_range_s,
        wall_s: summary
            .as_ref()
            .and_then(|s| s.get("wall_s"))
            .and_then(|w| w.as_f64()),
        agents_seen: contents.agents.len(),
        scored,
        metrics,
        by_behaviour,
        unreadable_scores: unreadable,
        summary_check: check,
        recorded_summary: summary,
        metrics_last: contents
            .metrics_last
            .iter()
            .map(|(k, v)| (k.clone(), v.value))
            .collect(),
        worst,
        events,
        entities: group_entities(&contents.entities),
    }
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

/// Reads a recording and reviews it (see [`InspectReport`]); a file with no
/// step is an error ([`check_has_steps`]).
pub fn inspect(path: &Path) -> Result<InspectReport, RrdReadError> {
    read_recording_with_steps(path).map(|c| inspect_contents(&c))
}

// ---------------------------------------------------------------------------
// The worst cases' geometry and their PNG renderings.

/// What the recording shows of one prediction: the agent and its history
/// and modes at the step the prediction was made, the realized path at the
/// step it matured. Empty where the recording has nothing.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CaseGeometry {
    /// The agent's box (closed strip) at the made step.
    pub footprint: Vec<[f32; 2]>,
    pub history: Vec<[f32; 2]>,
    /// `[K][T]` the modes as logged.
    pub modes: Vec<Vec<[f32; 2]>>,
    /// `[K]` each mode's logged opacity (probability), 0..=255.
    pub mode_alpha: Vec<u8>,
    pub goals: Vec<[f32; 2]>,
    pub realized: Vec<[f32; 2]>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Part {
    Footprint,
    History,
    Modes,
    Goals,
    Realized,
}

const PARTS: [Part; 5] = [
    Part::Footprint,
    Part::History,
    Part::Modes,
    Part::Goals,
    Part::Realized,
];

/// Reads the geometry of `cases` from the recording (a second pass over the
/// file); one [`CaseGeometry`] per case, in order.
pub fn read_case_geometry(
    path: &Path,
    cases: &[WorstCase],
) -> Result<Vec<CaseGeometry>, RrdReadError> {
    // entity -> (case, part, step)
    let mut wanted: std::collections::HashMap<EntityPath, Vec<(usize, Part, i64)>> =
        std::collections::HashMap::new();
    for (i, c) in cases.iter().enumerate() {
        let base = format!("agents/{}", c.agent);
        let made = i64::try_from(c.made_step).unwrap_or(i64::MAX);
        for part in PARTS {
            let (entity, step) = match part {
                Part::Footprint => (base.clone(), Some(made)),
                Part::History => (format!("{base}/history"), Some(made)),
                Part::Modes => (format!("{base}/modes"), Some(made)),
                Part::Goals => (format!("{base}/goals"), Some(made)),
                Part::Realized => (format!("{base}/realized"), c.matured_step),
            };
            if let Some(step) = step {
                wanted
                    .entry(EntityPath::from(entity))
                    .or_default()
                    .push((i, part, step));
            }
        }
    }
    let mut out = vec![CaseGeometry::default(); cases.len()];
    let mut newest: BTreeMap<(usize, u8), RowId> = BTreeMap::new();
    for_each_chunk(path, |chunk| {
        let Some(wants) = wanted.get(chunk.entity_path()) else {
            return;
        };
        let times = row_times(chunk);
        let strips_col = component(chunk, "LineStrips2D:strips");
        let colors_col = component(chunk, "LineStrips2D:colors");
        let points_col = component(chunk, "Points2D:positions");
        for &(case, part, step) in wants {
            for (row, t) in times.iter().enumerate() {
                if t.step != Some(step) {
                    continue;
                }
                let key = (case, part as u8);
                if newest.get(&key).is_some_and(|&old| old > t.row_id) {
                    continue;
                }
                let g = &mut out[case];
                let found = if part == Part::Goals {
                    let pts = points_col
                        .and_then(|c| row_batch(c, row))
                        .map(|b| points2(&b))
                        .unwrap_or_default();
                    let found = !pts.is_empty();
                    if found {
                        g.goals = pts;
                    }
                    found
                } else {
                    let strips = strips_col
                        .and_then(|c| row_batch(c, row))
                        .map(|b| strips2(&b))
                        .unwrap_or_default();
                    let found = strips.iter().any(|s| !s.is_empty());
                    if found {
                        match part {
                            Part::Footprint => {
                                g.footprint = strips.into_iter().next().unwrap_or_default()
                            }
                            Part::History => {
                                g.history = strips.into_iter().next().unwrap_or_default()
                            }
                            Part::Realized => {
                                g.realized = strips.into_iter().next().unwrap_or_default()
                            }
                            Part::Modes => {
                                let colors = colors_col
                                    .and_then(|c| row_batch(c, row))
                                    .map(|b| u32s(&b))
                                    .unwrap_or_default();
                                g.mode_alpha = (0..strips.len())
                                    .map(|k| {
                                        colors
                                            .get(k)
                                            .or(colors.last())
                                            .map_or(255, |c| (c & 0xff) as u8)
                                    })
                                    .collect();
                                g.modes = strips;
                            }
                            Part::Goals => {}
                        }
                    }
                    found
                };
                if found {
                    newest.insert(key, t.row_id);
                }
            }
        }
    })?;
    Ok(out)
}

/// A file name made of `s` (ASCII letters, digits, `-`, `_`, `.` kept).
fn file_safe(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Renders every worst case of `report` to `dir/worst_<rank>_<agent>_step<made>.png`
/// (see [`render_case_png`]); returns the files written.
pub fn render_worst_pngs(
    contents: &RecordingContents,
    report: &InspectReport,
    dir: &Path,
) -> Result<Vec<PathBuf>, RrdReadError> {
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    let geometry = read_case_geometry(&contents.path, &report.worst)?;
    let mut files = Vec::new();
    for (i, (case, g)) in report.worst.iter().zip(&geometry).enumerate() {
        let file = dir.join(format!(
            "worst_{:02}_{}_step{}.png",
            i + 1,
            file_safe(&case.agent),
            case.made_step
        ));
        render_case_png(contents, i + 1, case, g, &file)?;
        files.push(file);
    }
    Ok(files)
}

const PNG_W: u32 = 800;
const PLOT_H: u32 = 800;
const HEADER_H: u32 = 64;

/// Maps world metres to pixels of the plot area (north up).
#[derive(Debug, Clone, Copy)]
struct View {
    cx: f32,
    cy: f32,
    px_per_m: f32,
    half_m: f32,
}

impl View {
    fn around(g: &CaseGeometry) -> View {
        let pts = g
            .footprint
            .iter()
            .chain(&g.history)
            .chain(g.modes.iter().flatten())
            .chain(&g.goals)
            .chain(&g.realized)
            .filter(|p| p[0].is_finite() && p[1].is_finite());
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for p in pts {
            for d in 0..2 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        if !(lo[0] <= hi[0] && lo[1] <= hi[1]) {
            lo = [0.0; 2];
            hi = [0.0; 2];
        }
        let half_m = ((hi[0] - lo[0]).max(hi[1] - lo[1]) / 2.0 + 8.0).max(20.0);
        View {
            cx: (lo[0] + hi[0]) / 2.0,
            cy: (lo[1] + hi[1]) / 2.0,
            px_per_m: PNG_W as f32 / (2.0 * half_m),
            half_m,
        }
    }

    fn px(&self, p: [f32; 2]) -> (f32, f32) {
        (
            PNG_W as f32 / 2.0 + (p[0] - self.cx) * self.px_per_m,
            HEADER_H as f32 + PLOT_H as f32 / 2.0 - (p[1] - self.cy) * self.px_per_m,
        )
    }

    /// Whether a strip's bounding box meets the view.
    fn sees(&self, strip: &[[f32; 2]]) -> bool {
        let r = self.half_m * 1.2;
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for p in strip {
            for d in 0..2 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        lo[0] <= self.cx + r && hi[0] >= self.cx - r && lo[1] <= self.cy + r && hi[1] >= self.cy - r
    }

    fn path(&self, strip: &[[f32; 2]], close: bool) -> Option<tiny_skia::Path> {
        let mut pb = tiny_skia::PathBuilder::new();
        let mut pts = strip
            .iter()
            .filter(|p| p[0].is_finite() && p[1].is_finite());
        let first = pts.next()?;
        let (x, y) = self.px(*first);
        pb.move_to(x, y);
        for p in pts {
            let (x, y) = self.px(*p);
            pb.line_to(x, y);
        }
        if close {
            pb.close();
        }
        pb.finish()
    }
}

fn paint(rgba: [u8; 4]) -> tiny_skia::Paint<'static> {
    let mut p = tiny_skia::Paint::default();
    p.set_color_rgba8(rgba[0], rgba[1], rgba[2], rgba[3]);
    p.anti_alias = true;
    p
}

fn stroke(width_px: f32) -> tiny_skia::Stroke {
    tiny_skia::Stroke {
        width: width_px,
        line_cap: tiny_skia::LineCap::Round,
        line_join: tiny_skia::LineJoin::Round,
        ..tiny_skia::Stroke::default()
    }
}

fn draw_strip(pm: &mut tiny_skia::Pixmap, v: &View, strip: &[[f32; 2]], rgba: [u8; 4], w: f32) {
    if let Some(path) = v.path(strip, false) {
        pm.stroke_path(
            &path,
            &paint(rgba),
            &stroke(w),
            tiny_skia::Transform::identity(),
            None,
        );
    }
}

fn draw_dot(pm: &mut tiny_skia::Pixmap, x: f32, y: f32, r: f32, fill: [u8; 4], edge: [u8; 4]) {
    if let Some(c) = tiny_skia::PathBuilder::from_circle(x, y, r) {
        let id = tiny_skia::Transform::identity();
        pm.fill_path(&c, &paint(fill), tiny_skia::FillRule::Winding, id, None);
        pm.stroke_path(&c, &paint(edge), &stroke(1.5), id, None);
    }
}

/// 5x7 glyphs (rows top to bottom, bit 4 = leftmost column).
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [28, 18, 17, 17, 17, 18, 28],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 17, 10, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        ' ' => [0; 7],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '=' => [0, 0, 31, 0, 31, 0, 0],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '_' => [0, 0, 0, 0, 0, 0, 31],
        '/' => [1, 2, 2, 4, 8, 8, 16],
        '@' => [14, 17, 23, 21, 23, 16, 14],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '%' => [24, 25, 2, 4, 8, 19, 3],
        ',' => [0, 0, 0, 0, 12, 4, 8],
        '#' => [10, 10, 31, 10, 31, 10, 10],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        _ => [14, 17, 1, 2, 4, 0, 4],
    }
}

/// Draws `text` with its top-left corner at `(x, y)`, `scale` pixels a dot.
fn draw_text(pm: &mut tiny_skia::Pixmap, x: f32, y: f32, scale: f32, text: &str, rgba: [u8; 4]) {
    let p = paint(rgba);
    for (i, c) in text.chars().enumerate() {
        let gx = x + i as f32 * 6.0 * scale;
        for (row, bits) in glyph(c).iter().enumerate() {
            for col in 0..5 {
                if bits & (1 << (4 - col)) != 0 {
                    if let Some(r) = tiny_skia::Rect::from_xywh(
                        gx + col as f32 * scale,
                        y + row as f32 * scale,
                        scale,
                        scale,
                    ) {
                        pm.fill_rect(r, &p, tiny_skia::Transform::identity(), None);
                    }
                }
            }
        }
    }
}

fn fmt_m(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.2}"))
}

/// Renders one case to a PNG: the map near the agent (drivable outlines,
/// lane centre lines), its box and history at the made step, its K modes
/// (opacity as logged; the best K = 6 mode thicker), the goals and the
/// realized path, a scale bar, and a header with the case's numbers.
pub fn render_case_png(
    contents: &RecordingContents,
    rank: usize,
    case: &WorstCase,
    g: &CaseGeometry,
    out: &Path,
) -> Result<(), RrdReadError> {
    let render_err = |message: String| RrdReadError::Render {
        path: out.display().to_string(),
        message,
    };
    let mut pm = tiny_skia::Pixmap::new(PNG_W, HEADER_H + PLOT_H)
        .ok_or_else(|| render_err("cannot allocate the image".to_owned()))?;
    pm.fill(tiny_skia::Color::WHITE);
    let v = View::around(g);
    let id = tiny_skia::Transform::identity();

    for outline in contents.map_drivable.iter().filter(|s| v.sees(s)) {
        if let Some(path) = v.path(outline, true) {
            pm.fill_path(
                &path,
                &paint([232, 232, 232, 255]),
                tiny_skia::FillRule::Winding,
                id,
                None,
            );
            pm.stroke_path(&path, &paint([150, 150, 150, 255]), &stroke(1.0), id, None);
        }
    }
    for lane in contents.map_lanes.iter().filter(|s| v.sees(s)) {
        draw_strip(&mut pm, &v, lane, [185, 185, 200, 255], 1.0);
    }
    if let Some(path) = v.path(&g.footprint, true) {
        pm.fill_path(
            &path,
            &paint([66, 135, 245, 200]),
            tiny_skia::FillRule::Winding,
            id,
            None,
        );
        pm.stroke_path(&path, &paint([20, 60, 160, 255]), &stroke(1.5), id, None);
    }
    draw_strip(&mut pm, &v, &g.history, [60, 60, 60, 255], 3.0);
    for (k, mode) in g.modes.iter().enumerate() {
        // The recorder logs alpha = 40 + 215 p; stretch it to stay visible.
        let logged = f32::from(g.mode_alpha.get(k).copied().unwrap_or(255));
        let alpha = (110.0 + (logged - 40.0).max(0.0) * 145.0 / 215.0).min(255.0) as u8;
        let best = case.k6_best_mode == Some(k);
        let (color, width) = if best {
            ([190, 20, 40, 255], 4.5)
        } else {
            ([240, 110, 20, alpha], 2.5)
        };
        draw_strip(&mut pm, &v, mode, color, width);
        if let Some(&end) = mode.last() {
            let (x, y) = v.px(end);
            draw_dot(&mut pm, x, y, 3.0, color, color);
        }
    }
    draw_strip(&mut pm, &v, &g.realized, [30, 160, 80, 255], 3.5);
    if let Some(&end) = g.realized.last() {
        let (x, y) = v.px(end);
        draw_dot(&mut pm, x, y, 5.0, [30, 160, 80, 255], [10, 80, 40, 255]);
    }
    for goal in &g.goals {
        let (x, y) = v.px(*goal);
        draw_dot(&mut pm, x, y, 5.0, [255, 200, 0, 255], [120, 90, 0, 255]);
    }

    // Scale bar: a round length near a fifth of the width.
    let target_m = v.half_m * 2.0 / 5.0;
    let bar_m = [
        1.0f32, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0,
    ]
    .into_iter()
    .rev()
    .find(|&b| b <= target_m)
    .unwrap_or(1.0);
    let (x0, y0) = (20.0, (HEADER_H + PLOT_H) as f32 - 24.0);
    let x1 = x0 + bar_m * v.px_per_m;
    let mut pb = tiny_skia::PathBuilder::new();
    pb.move_to(x0, y0);
    pb.line_to(x1, y0);
    if let Some(path) = pb.finish() {
        pm.stroke_path(&path, &paint([0, 0, 0, 255]), &stroke(3.0), id, None);
    }
    draw_text(
        &mut pm,
        x0,
        y0 - 20.0,
        2.0,
        &format!("{bar_m} M"),
        [0, 0, 0, 255],
    );

    // Header.
    if let Some(r) = tiny_skia::Rect::from_xywh(0.0, 0.0, PNG_W as f32, HEADER_H as f32) {
        pm.fill_rect(r, &paint([245, 245, 250, 255]), id, None);
    }
    let black = [20, 20, 20, 255];
    let line1 = format!(
        "#{rank} {}  T={:.1}S STEP {}  {}",
        case.agent, case.made_time_s, case.made_step, case.behaviour
    );
    let line2 = format!(
        "MINFDE@6 {:.2}M  MINADE@6 {}M  MINFDE@1 {}M  PBEST {}",
        case.k6_min_fde_m,
        fmt_m(case.k6_min_ade_m),
        fmt_m(case.k1_min_fde_m),
        fmt_m(case.k6_p_best)
    );
    draw_text(&mut pm, 8.0, 6.0, 2.0, &line1, black);
    draw_text(&mut pm, 8.0, 24.0, 2.0, &line2, black);
    let legend: [(&str, [u8; 4]); 5] = [
        ("HISTORY", [60, 60, 60, 255]),
        ("MODES", [240, 110, 20, 255]),
        ("BEST MODE", [190, 20, 40, 255]),
        ("REALIZED", [30, 160, 80, 255]),
        ("GOALS", [230, 180, 0, 255]),
    ];
    let mut lx = 8.0;
    for (name, color) in legend {
        if let Some(r) = tiny_skia::Rect::from_xywh(lx, 44.0, 14.0, 12.0) {
            pm.fill_rect(r, &paint(color), id, None);
        }
        draw_text(&mut pm, lx + 20.0, 44.0, 1.7, name, black);
        lx += 20.0 + name.len() as f32 * 6.0 * 1.7 + 24.0;
    }
    if g.modes.is_empty() && g.realized.is_empty() {
        draw_text(
            &mut pm,
            240.0,
            400.0,
            2.0,
            "NO GEOMETRY IN THE RECORDING",
            [200, 0, 0, 255],
        );
    }
    pm.save_png(out).map_err(|e| render_err(e.to_string()))
}

/// The data chunks of a recording in file order: entity path, rows, static.
pub fn chunk_order(path: &Path) -> Result<Vec<(String, usize, bool)>, RrdReadError> {
    let mut out = Vec::new();
    for_each_chunk(path, |c| {
        out.push((entity_string(c.entity_path()), c.num_rows(), c.is_static()));
    })?;
    Ok(out)
}
