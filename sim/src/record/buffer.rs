//! The per-step data of a recording, buffered for up to
//! [`FLUSH_EVERY_STEPS`] steps and written as columns: one `send_columns`
//! chunk per entity per flush, one row per step, each row a batch of every
//! agent's box, mode, goal or score at that step (the entity layout is in
//! [`super`]).

use std::collections::BTreeMap;
use std::sync::Arc;

use rerun::external::arrow::array::{Float32Array, Float64Array, UInt16Array, UInt32Array};
use rerun::log::TimeColumn;
use rerun::{
    Color, LineStrips2D, Points2D, RecordingStream, Scalars, SerializedComponentBatch,
    SerializedComponentColumn,
};

use super::arrow::{offset, points_array, strips_array, Strings};
use super::read::{SIM_TIME_TIMELINE, STEP_TIMELINE};
use super::scores::{score_batches, ScoreRow};
use super::write::{log_err, RecordError};

/// Steps buffered before they are written (5 s of simulation): a run killed
/// without a chance to finish (SIGKILL) loses at most these; every other end
/// (finish, error, SIGINT / SIGTERM, a dropped recorder) writes them.
pub const FLUSH_EVERY_STEPS: usize = 50;

/// The running `metrics/*` scalars (ten entities of one value a step) are
/// written every this many steps, and at every [`StepBuffer::write`] with
/// `all` (fewer, longer chunks: the file sink's cost is per chunk).
pub const METRICS_FLUSH_EVERY_STEPS: usize = 10 * FLUSH_EVERY_STEPS;

/// The entity of every agent's box.
pub const AGENTS_ENTITY: &str = "agents";
/// The entity of every person: a disc ([`PEOPLE_HEADING_ENTITY`] holds the
/// heading ticks).
pub const PEOPLE_ENTITY: &str = "people";
/// One heading tick per person, centre to front.
pub const PEOPLE_HEADING_ENTITY: &str = "people/heading";
/// The entity of every prediction's K modes.
pub const MODES_ENTITY: &str = "predictions/modes";
/// The entity of every prediction's goals.
pub const GOALS_ENTITY: &str = "predictions/goals";
/// The entity of the per-prediction scores ([`super::scores`]).
pub const SCORES_ENTITY: &str = "scores";

/// A point on both timelines.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct StepTime {
    pub(super) step: i64,
    pub(super) time_s: f64,
}

/// The rows of one entity: the time of each row and how many instances it
/// has (the instances themselves are in flat columns beside it).
#[derive(Debug, Clone, Default)]
struct Rows {
    /// `[R]` the time of each row.
    times: Vec<StepTime>,
    /// `[R]` instances per row.
    lengths: Vec<usize>,
}

impl Rows {
    /// Opens the row of `at` unless the last row is that step already.
    fn open(&mut self, at: StepTime) {
        if self.times.last().map(|t| t.step) != Some(at.step) {
            self.times.push(at);
            self.lengths.push(0);
        }
    }

    /// One more instance in the row of `at`.
    fn add(&mut self, at: StepTime) {
        self.open(at);
        if let Some(n) = self.lengths.last_mut() {
            *n += 1;
        }
    }

    /// The `step` and `sim_time` columns of the rows.
    fn time_columns(&self) -> [TimeColumn; 2] {
        [
            TimeColumn::new_sequence(STEP_TIMELINE, self.times.iter().map(|t| t.step)),
            TimeColumn::new_duration_secs(SIM_TIME_TIMELINE, self.times.iter().map(|t| t.time_s)),
        ]
    }

    /// The batches `batches` (each with one instance per instance of the
    /// rows) cut into the rows.
    fn columns(
        &self,
        batches: Vec<SerializedComponentBatch>,
    ) -> Result<Vec<SerializedComponentColumn>, RecordError> {
        batches
            .into_iter()
            .map(|b| b.partitioned(self.lengths.iter().copied()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(log_err)
    }
}

/// Line strips, flat.
#[derive(Debug, Clone)]
struct Strips {
    /// `[P * 2]` x, y of every point, strip after strip, m.
    xy: Vec<f32>,
    /// `[S + 1]` where each strip starts (in points), from 0.
    offsets: Vec<i32>,
}

impl Default for Strips {
    fn default() -> Self {
        Strips {
            xy: Vec::new(),
            offsets: vec![0],
        }
    }
}

impl Strips {
    fn push(&mut self, points: impl IntoIterator<Item = [f32; 2]>) -> Result<(), RecordError> {
        for [x, y] in points {
            self.xy.push(x);
            self.xy.push(y);
        }
        self.offsets
            .push(offset(self.xy.len() / 2, "strip points").map_err(log_err)?);
        Ok(())
    }
}

/// Boxes of `agents`, flat: one strip, label and class id per box.
#[derive(Debug, Clone, Default)]
struct AgentColumns {
    rows: Rows,
    strips: Strips,
    labels: Strings,
    class_ids: Vec<u16>,
}

/// People of `people` and `people/heading`, flat: one disc (centre, radius),
/// tick, label and class id per person.
#[derive(Debug, Clone, Default)]
struct PeopleColumns {
    rows: Rows,
    /// `[N * 2]` centres, m.
    xy: Vec<f32>,
    radii: Vec<f32>,
    ticks: Strips,
    labels: Strings,
    class_ids: Vec<u16>,
}

/// Modes of `predictions/modes`, flat: one strip, color and label per mode.
#[derive(Debug, Clone, Default)]
struct ModeColumns {
    rows: Rows,
    strips: Strips,
    colors: Vec<u32>,
    labels: Strings,
}

/// Goals of `predictions/goals`, flat.
#[derive(Debug, Clone, Default)]
struct GoalColumns {
    rows: Rows,
    /// `[G * 2]` x, y, m.
    xy: Vec<f32>,
    labels: Strings,
}

/// Scored predictions of `scores`.
#[derive(Debug, Clone, Default)]
struct ScoreColumns {
    rows: Rows,
    items: Vec<ScoreRow>,
}

/// One running metric, one value a row.
#[derive(Debug, Clone, Default)]
struct ScalarColumn {
    rows: Rows,
    values: Vec<f64>,
}

/// Everything logged per step and not yet written.
#[derive(Debug, Default)]
pub(super) struct StepBuffer {
    /// The step now being logged.
    pub(super) now: Option<StepTime>,
    /// Steps opened since the last write, and since the last write of the
    /// metrics.
    steps: usize,
    metric_steps: usize,
    agents: AgentColumns,
    people: PeopleColumns,
    modes: ModeColumns,
    goals: GoalColumns,
    scores: ScoreColumns,
    /// Running metrics by entity path (`metrics/k6/min_fde_m`).
    metrics: BTreeMap<String, ScalarColumn>,
}

impl StepBuffer {
    /// Whether [`FLUSH_EVERY_STEPS`] steps are buffered: write them before
    /// the next step starts.
    pub(super) fn is_full(&self) -> bool {
        self.steps >= FLUSH_EVERY_STEPS
    }

    /// Starts step `at`. The `agents` row is opened at once: a step without
    /// agents is an empty batch (none shown), not the last step's boxes.
    pub(super) fn start_step(&mut self, at: StepTime) {
        self.now = Some(at);
        self.steps += 1;
        self.metric_steps += 1;
        self.agents.rows.open(at);
        self.people.rows.open(at);
    }

    /// The step now being logged, if any.
    pub(super) fn current(&self) -> Option<StepTime> {
        self.now
    }

    fn now(&self) -> Result<StepTime, RecordError> {
        self.now.ok_or(RecordError::NoStep)
    }

    /// An agent's box: `corners` (closed, world frame, m), its id and the
    /// class id of its kind.
    pub(super) fn push_agent(
        &mut self,
        corners: impl IntoIterator<Item = [f32; 2]>,
        id: &str,
        class_id: u16,
    ) -> Result<(), RecordError> {
        let at = self.now()?;
        let a = &mut self.agents;
        a.rows.add(at);
        a.strips.push(corners)?;
        a.labels.push(id).map_err(log_err)?;
        a.class_ids.push(class_id);
        Ok(())
    }

    /// A person's disc (centre and radius, m), heading tick (centre to
    /// front), id and class id.
    pub(super) fn push_person(
        &mut self,
        centre: [f32; 2],
        radius_m: f32,
        front: [f32; 2],
        id: &str,
        class_id: u16,
    ) -> Result<(), RecordError> {
        let at = self.now()?;
        let p = &mut self.people;
        p.rows.add(at);
        p.xy.extend(centre);
        p.radii.push(radius_m);
        p.ticks.push([centre, front])?;
        p.labels.push(id).map_err(log_err)?;
        p.class_ids.push(class_id);
        Ok(())
    }

    /// Opens this step's prediction rows: the step's modes and goals replace
    /// the last ones even when there are none.
    pub(super) fn open_predictions(&mut self) -> Result<(), RecordError> {
        let at = self.now()?;
        self.modes.rows.open(at);
        self.goals.rows.open(at);
        Ok(())
    }

    /// One mode of `agent`'s prediction: its points (world frame, m) and color.
    pub(super) fn push_mode(
        &mut self,
        points: impl IntoIterator<Item = [f32; 2]>,
        color: Color,
        agent: &str,
    ) -> Result<(), RecordError> {
        let at = self.now()?;
        let m = &mut self.modes;
        m.rows.add(at);
        m.strips.push(points)?;
        m.colors.push(color.0 .0);
        m.labels.push(agent).map_err(log_err)?;
        Ok(())
    }

    /// One goal of `agent`'s prediction (world frame, m).
    pub(super) fn push_goal(&mut self, xy: [f32; 2], agent: &str) -> Result<(), RecordError> {
        let at = self.now()?;
        let g = &mut self.goals;
        g.rows.add(at);
        g.xy.extend(xy);
        g.labels.push(agent).map_err(log_err)?;
        Ok(())
    }

    pub(super) fn push_score(&mut self, s: ScoreRow) -> Result<(), RecordError> {
        let at = self.now()?;
        self.scores.rows.add(at);
        self.scores.items.push(s);
        Ok(())
    }

    pub(super) fn push_metric(&mut self, entity: &str, value: f64) -> Result<(), RecordError> {
        let at = self.now()?;
        let column = match self.metrics.get_mut(entity) {
            Some(c) => c,
            None => self.metrics.entry(entity.to_owned()).or_default(),
        };
        column.rows.add(at);
        column.values.push(value);
        Ok(())
    }

    /// Writes what is buffered to `rec` (one chunk per entity) and empties
    /// the buffer: everything with `all`, else the metrics only once
    /// [`METRICS_FLUSH_EVERY_STEPS`] steps are buffered. The step now being
    /// logged stays current.
    pub(super) fn write(&mut self, rec: &RecordingStream, all: bool) -> Result<(), RecordError> {
        self.steps = 0;
        write_agents(rec, std::mem::take(&mut self.agents))?;
        write_people(rec, std::mem::take(&mut self.people))?;
        write_modes(rec, std::mem::take(&mut self.modes))?;
        write_goals(rec, std::mem::take(&mut self.goals))?;
        // The score rows are read, not moved: keep their allocation.
        let scores = &mut self.scores;
        let batches = score_batches(&scores.items).map_err(log_err)?;
        send(rec, SCORES_ENTITY, &scores.rows, batches)?;
        scores.rows = Rows::default();
        scores.items.clear();
        if all || self.metric_steps >= METRICS_FLUSH_EVERY_STEPS {
            self.metric_steps = 0;
            for (entity, column) in std::mem::take(&mut self.metrics) {
                let batch = SerializedComponentBatch::new(
                    Arc::new(Float64Array::from(column.values)),
                    Scalars::descriptor_scalars(),
                );
                send(rec, &entity, &column.rows, vec![batch])?;
            }
        }
        Ok(())
    }
}

/// `send_columns` of `batches` cut into `rows` to `entity`, unless there
/// are no rows.
fn send(
    rec: &RecordingStream,
    entity: &str,
    rows: &Rows,
    batches: Vec<SerializedComponentBatch>,
) -> Result<(), RecordError> {
    if rows.times.is_empty() {
        return Ok(());
    }
    rec.send_columns(entity, rows.time_columns(), rows.columns(batches)?)
        .map_err(log_err)
}

fn write_agents(rec: &RecordingStream, a: AgentColumns) -> Result<(), RecordError> {
    let batches = vec![
        SerializedComponentBatch::new(
            strips_array(a.strips.xy, a.strips.offsets).map_err(log_err)?,
            LineStrips2D::descriptor_strips(),
        ),
        SerializedComponentBatch::new(
            a.labels.into_array().map_err(log_err)?,
            LineStrips2D::descriptor_labels(),
        ),
        SerializedComponentBatch::new(
            Arc::new(UInt16Array::from(a.class_ids)),
            LineStrips2D::descriptor_class_ids(),
        ),
    ];
    send(rec, AGENTS_ENTITY, &a.rows, batches)
}

fn write_people(rec: &RecordingStream, p: PeopleColumns) -> Result<(), RecordError> {
    let class_ids = Arc::new(UInt16Array::from(p.class_ids));
    let discs = vec![
        SerializedComponentBatch::new(
            Arc::new(points_array(p.xy).map_err(log_err)?),
            Points2D::descriptor_positions(),
        ),
        SerializedComponentBatch::new(
            Arc::new(Float32Array::from(p.radii)),
            Points2D::descriptor_radii(),
        ),
        SerializedComponentBatch::new(
            p.labels.into_array().map_err(log_err)?,
            Points2D::descriptor_labels(),
        ),
        SerializedComponentBatch::new(class_ids.clone(), Points2D::descriptor_class_ids()),
    ];
    send(rec, PEOPLE_ENTITY, &p.rows, discs)?;
    let ticks = vec![
        SerializedComponentBatch::new(
            strips_array(p.ticks.xy, p.ticks.offsets).map_err(log_err)?,
            LineStrips2D::descriptor_strips(),
        ),
        SerializedComponentBatch::new(class_ids, LineStrips2D::descriptor_class_ids()),
    ];
    send(rec, PEOPLE_HEADING_ENTITY, &p.rows, ticks)
}

fn write_modes(rec: &RecordingStream, m: ModeColumns) -> Result<(), RecordError> {
    let batches = vec![
        SerializedComponentBatch::new(
            strips_array(m.strips.xy, m.strips.offsets).map_err(log_err)?,
            LineStrips2D::descriptor_strips(),
        ),
        SerializedComponentBatch::new(
            Arc::new(UInt32Array::from(m.colors)),
            LineStrips2D::descriptor_colors(),
        ),
        SerializedComponentBatch::new(
            m.labels.into_array().map_err(log_err)?,
            LineStrips2D::descriptor_labels(),
        ),
    ];
    send(rec, MODES_ENTITY, &m.rows, batches)
}

fn write_goals(rec: &RecordingStream, g: GoalColumns) -> Result<(), RecordError> {
    let batches = vec![
        SerializedComponentBatch::new(
            Arc::new(points_array(g.xy).map_err(log_err)?),
            Points2D::descriptor_positions(),
        ),
        SerializedComponentBatch::new(
            g.labels.into_array().map_err(log_err)?,
            Points2D::descriptor_labels(),
        ),
    ];
    send(rec, GOALS_ENTITY, &g.rows, batches)
}
