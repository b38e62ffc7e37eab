//! Writing recordings: [`Recorder`], one `log_<entity>` function per kind
//! of thing logged (the entity layout is in [`super`]). Per-step data goes
//! through a [`StepBuffer`] and is written as columns.

use std::path::Path;
use std::sync::{Mutex, MutexGuard};

use destine_predictor::metrics::MetricsSummary;
use destine_predictor::{AgentKind, AgentPrediction, AgentState};
use rerun::{
    AnnotationContext, Color, LineStrips2D, Points2D, RecordingStream, Rgba32, Scalars,
    TextDocument, TextLog,
};

use super::buffer::{
    StepBuffer, StepTime, AGENTS_ENTITY, GOALS_ENTITY, MODES_ENTITY, PEOPLE_ENTITY,
    PEOPLE_HEADING_ENTITY, SCORES_ENTITY,
};
use super::read::{SIM_TIME_TIMELINE, STEP_TIMELINE};
use super::scores::{value_names_batch, ScoreRow};
use crate::ego::controller::EgoStepOutput;

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("recording {path}: {message}")]
    Create { path: String, message: String },
    #[error("recording: {0}")]
    Log(String),
    #[error("recording: per-step data logged before the first step (call set_step first)")]
    NoStep,
}

pub(super) fn log_err(e: impl std::fmt::Display) -> RecordError {
    RecordError::Log(e.to_string())
}

/// Color of an agent class (RGB).
pub fn kind_color(kind: AgentKind) -> [u8; 3] {
    match kind {
        AgentKind::Passenger => [66, 135, 245],
        AgentKind::Truck => [245, 166, 35],
        AgentKind::Bus => [230, 70, 70],
        AgentKind::Motorcycle => [170, 90, 230],
        AgentKind::Bicycle => [60, 190, 90],
        AgentKind::Pedestrian => [240, 220, 60],
        AgentKind::Other => [160, 160, 160],
    }
}

/// The class id of an agent kind in the `agents` annotation context: its
/// index in [`AgentKind::ALL`].
pub fn kind_class_id(kind: AgentKind) -> u16 {
    AgentKind::ALL
        .iter()
        .position(|k| *k == kind)
        .and_then(|i| u16::try_from(i).ok())
        .unwrap_or(u16::MAX)
}

fn f32x2(p: [f64; 2]) -> [f32; 2] {
    [p[0] as f32, p[1] as f32]
}

/// The footprint of an agent as a closed strip of 5 corner points.
pub fn box_corners(state: &AgentState, length_m: f64, width_m: f64) -> Vec<[f32; 2]> {
    let (s, c) = state.heading_rad.sin_cos();
    let (hl, hw) = (length_m / 2.0, width_m / 2.0);
    let corner = |l: f64, w: f64| f32x2([state.x_m + l * c - w * s, state.y_m + l * s + w * c]);
    vec![
        corner(hl, hw),
        corner(hl, -hw),
        corner(-hl, -hw),
        corner(-hl, hw),
        corner(hl, hw),
    ]
}

/// The length of a person's heading tick, m.
pub const PERSON_TICK_M: f64 = 0.6;

/// A person's disc and heading tick: `(centre, radius_m, tick end)`. The
/// radius is half the person's width (SUMO's default pedestrian: 0.478 m
/// wide), at least 0.2 m so that a person stays visible.
pub fn person_disc(state: &AgentState, width_m: f64) -> ([f32; 2], f32, [f32; 2]) {
    let (s, c) = state.heading_rad.sin_cos();
    let centre = [state.x_m, state.y_m];
    let front = [state.x_m + PERSON_TICK_M * c, state.y_m + PERSON_TICK_M * s];
    (f32x2(centre), (0.5 * width_m).max(0.2) as f32, f32x2(front))
}

/// The centre of a box logged by [`box_corners`] (the mean of its 4 corners).
pub fn box_centre(corners: &[[f32; 2]]) -> Option<[f32; 2]> {
    let c = corners.get(..4)?;
    let (x, y) = c.iter().fold((0.0f64, 0.0f64), |(x, y), p| {
        (x + f64::from(p[0]), y + f64::from(p[1]))
    });
    Some([(x / 4.0) as f32, (y / 4.0) as f32])
}

/// The color of a mode of probability `p`: orange, opacity 40 + 215 p.
pub fn mode_color(p: f64) -> Color {
    let a = (40.0 + 215.0 * p.clamp(0.0, 1.0)).round() as u8;
    Color::from_unmultiplied_rgba(255, 80, 20, a)
}

/// A recording being written to an `.rrd` file.
pub struct Recorder {
    rec: RecordingStream,
    buffer: Mutex<StepBuffer>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Recorder")
    }
}

impl Drop for Recorder {
    /// Writes what is still buffered (a recorder dropped without
    /// [`Recorder::flush`] keeps its last steps).
    fn drop(&mut self) {
        if let Err(e) = self.write_buffer() {
            eprintln!("warning: {e}");
        }
    }
}

impl Recorder {
    /// Start a recording that streams to `path` as it goes, so a run that
    /// dies half-way still leaves a valid file.
    pub fn create(path: &Path, recording_name: &str) -> Result<Recorder, RecordError> {
        let create_err = |message: String| RecordError::Create {
            path: path.display().to_string(),
            message,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| create_err(e.to_string()))?;
        }
        let rec = rerun::RecordingStreamBuilder::new("destine")
            .recording_name(recording_name)
            .save(path)
            .map_err(|e| create_err(e.to_string()))?;
        Ok(Recorder {
            rec,
            buffer: Mutex::new(StepBuffer::default()),
        })
    }

    /// What does not change from step to step, static, logged before the
    /// first step: the class colors and names of `agents`, radii and draw
    /// orders, the goals' color, and the modes' and goals' labels (agent ids)
    /// hidden.
    fn log_styles(&self) -> Result<(), RecordError> {
        let classes: Vec<(u16, String, Rgba32)> = AgentKind::ALL
            .iter()
            .map(|&k| {
                let [r, g, b] = kind_color(k);
                (
                    kind_class_id(k),
                    format!("{k:?}").to_lowercase(),
                    Rgba32::from_rgb(r, g, b),
                )
            })
            .collect();
        let context = AnnotationContext::new(
            classes
                .iter()
                .map(|(id, name, color)| (*id, name.as_str(), *color)),
        );
        for entity in [AGENTS_ENTITY, PEOPLE_ENTITY] {
            self.rec.log_static(entity, &context).map_err(log_err)?;
        }
        self.rec
            .log_static(
                PEOPLE_ENTITY,
                &Points2D::update_fields().with_draw_order(10.0),
            )
            .map_err(log_err)?;
        self.rec
            .log_static(
                PEOPLE_HEADING_ENTITY,
                &LineStrips2D::update_fields()
                    .with_radii([0.05])
                    .with_draw_order(11.0),
            )
            .map_err(log_err)?;
        self.rec
            .log_static(
                AGENTS_ENTITY,
                &LineStrips2D::update_fields()
                    .with_radii([0.15])
                    .with_draw_order(10.0),
            )
            .map_err(log_err)?;
        self.rec
            .log_static(
                MODES_ENTITY,
                &LineStrips2D::update_fields()
                    .with_radii([0.12])
                    .with_draw_order(20.0)
                    .with_show_labels(false),
            )
            .map_err(log_err)?;
        self.rec
            .log_static(
                GOALS_ENTITY,
                &Points2D::update_fields()
                    .with_colors([Color::from_rgb(255, 200, 0)])
                    .with_radii([0.4])
                    .with_show_labels(false),
            )
            .map_err(log_err)?;
        self.rec
            .log_static(SCORES_ENTITY, &value_names_batch())
            .map_err(log_err)
    }

    fn buffer(&self) -> MutexGuard<'_, StepBuffer> {
        self.buffer.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Writes everything buffered to the stream.
    fn write_buffer(&self) -> Result<(), RecordError> {
        self.buffer().write(&self.rec, true)
    }

    /// Start step `step` at `time_s` (s): the `step` and `sim_time` of
    /// what follows. Writes the buffered steps first when the buffer is full.
    pub fn set_step(&self, step: u64, time_s: f64) -> Result<(), RecordError> {
        let step = i64::try_from(step).unwrap_or(i64::MAX);
        let mut buffer = self.buffer();
        if buffer.now.is_none() {
            self.log_styles()?;
        }
        if buffer.is_full() {
            buffer.write(&self.rec, false)?;
        }
        buffer.start_step(StepTime { step, time_s });
        Ok(())
    }

    /// Static JSON text under `path` (`run`, `summary`).
    pub fn log_json_static(&self, path: &str, json: &str) -> Result<(), RecordError> {
        self.rec
            .log_static(
                path,
                &TextDocument::new(json).with_media_type("text/markdown"),
            )
            .map_err(log_err)
    }

    /// The map, once, static: lane centre lines and the drivable area's
    /// outlines (`[P, 2]` points each).
    pub fn log_map(
        &self,
        lane_centerlines: &[Vec<[f64; 2]>],
        drivable_outlines: &[Vec<[f64; 2]>],
    ) -> Result<(), RecordError> {
        let strips = |v: &[Vec<[f64; 2]>]| -> Vec<Vec<[f32; 2]>> {
            v.iter()
                .map(|s| s.iter().copied().map(f32x2).collect())
                .collect()
        };
        self.rec
            .log_static(
                "map/lanes",
                &LineStrips2D::new(strips(lane_centerlines))
                    .with_colors([Color::from_unmultiplied_rgba(200, 200, 200, 255)])
                    .with_radii([0.08])
                    .with_draw_order(1.0),
            )
            .map_err(log_err)?;
        let closed: Vec<Vec<[f32; 2]>> = strips(drivable_outlines)
            .into_iter()
            .map(|mut s| {
                if let Some(first) = s.first().copied() {
                    s.push(first);
                }
                s
            })
            .collect();
        self.rec
            .log_static(
                "map/drivable",
                &LineStrips2D::new(closed)
                    .with_colors([Color::from_unmultiplied_rgba(90, 90, 90, 255)])
                    .with_radii([0.05])
                    .with_draw_order(0.0),
            )
            .map_err(log_err)
    }

    /// An agent's box at this step (one strip of the step's `agents` batch,
    /// labelled with its id, colored by class).
    pub fn log_agent(
        &self,
        id: &str,
        kind: AgentKind,
        state: &AgentState,
        length_m: f64,
        width_m: f64,
    ) -> Result<(), RecordError> {
        if kind == AgentKind::Pedestrian {
            let (centre, radius_m, front) = person_disc(state, width_m);
            return self
                .buffer()
                .push_person(centre, radius_m, front, id, kind_class_id(kind));
        }
        self.buffer().push_agent(
            box_corners(state, length_m, width_m),
            id,
            kind_class_id(kind),
        )
    }

    /// This step's predictions: every mode (opacity by probability) and goal
    /// of each, labelled with the agent id. The step's batches replace the
    /// last ones, also when `preds` is empty.
    pub fn log_predictions<'p>(
        &self,
        preds: impl IntoIterator<Item = &'p AgentPrediction>,
    ) -> Result<(), RecordError> {
        let mut buffer = self.buffer();
        buffer.open_predictions()?;
        for pred in preds {
            for (k, mode) in pred.modes.iter().enumerate() {
                buffer.push_mode(
                    mode.iter().copied().map(f32x2),
                    mode_color(pred.probabilities.get(k).copied().unwrap_or(0.0)),
                    &pred.id,
                )?;
            }
            for &g in &pred.goals {
                buffer.push_goal(f32x2(g), &pred.id)?;
            }
        }
        Ok(())
    }

    /// A matured prediction's scores, in this step's `scores` batch (the
    /// recorder's step is the row's `matured_step`).
    pub fn log_score(&self, row: ScoreRow) -> Result<(), RecordError> {
        self.buffer().push_score(row)
    }

    /// The running metrics as scalars `metrics/k1/<name>`, `metrics/k6/<name>`.
    pub fn log_metrics(&self, summary: &MetricsSummary) -> Result<(), RecordError> {
        let mut buffer = self.buffer();
        for (k, m) in [("k1", &summary.k1), ("k6", &summary.k6)] {
            let values = [
                ("min_ade_m", m.min_ade_m),
                ("min_fde_m", m.min_fde_m),
                ("miss_rate", m.miss_rate),
                ("brier_min_fde_m", m.brier_min_fde_m),
                ("hor_pct", m.hor_pct),
            ];
            for (name, v) in values {
                if let Some(v) = v {
                    buffer.push_metric(&format!("metrics/{k}/{name}"), v)?;
                }
            }
        }
        Ok(())
    }

    /// The ego at this step: scalars `ego/speed_mps`, `ego/ttc_s`, the
    /// run's totals so far `ego/collisions`, `ego/progress_m`,
    /// `ego/hard_brakes`, `ego/ttc_below_1_5s_s`, the planner's
    /// `ego/plan_speed_mps`, `ego/plan_accel_mps2` and `ego/plan_risk`; its planned path `ego/plan` (a strip) and the
    /// conflicts that held it back, `ego/constraints` (points where the ego
    /// would have hit, labelled with the agent).
    pub fn log_ego(&self, ego: &EgoStepOutput) -> Result<(), RecordError> {
        if ego.ego.is_none() {
            return Ok(());
        }
        {
            let mut buffer = self.buffer();
            let plan = ego.plan.as_ref();
            let values = [
                ("ego/speed_mps", ego.speed_mps),
                ("ego/ttc_s", ego.ttc_s),
                ("ego/collisions", Some(ego.collisions as f64)),
                ("ego/progress_m", Some(ego.progress_m)),
                ("ego/hard_brakes", Some(ego.hard_brakes as f64)),
                ("ego/ttc_below_1_5s_s", Some(ego.ttc_below_1_5s_s)),
                ("ego/plan_speed_mps", plan.map(|p| p.speed_mps)),
                ("ego/plan_accel_mps2", plan.map(|p| p.accel_mps2)),
                ("ego/plan_risk", plan.map(|p| p.risk)),
            ];
            for (path, v) in values {
                if let Some(v) = v.filter(|v| v.is_finite()) {
                    buffer.push_metric(path, v)?;
                }
            }
        }
        let Some(plan) = &ego.plan else {
            return Ok(());
        };
        if let Some(at) = self.buffer().current() {
            self.rec.set_time_sequence(STEP_TIMELINE, at.step);
            self.rec.set_duration_secs(SIM_TIME_TIMELINE, at.time_s);
        }
        let strip: Vec<[f32; 2]> = plan.poses.iter().map(|p| f32x2([p.x_m, p.y_m])).collect();
        let color = if plan.safe {
            Color::from_rgb(0, 160, 255)
        } else {
            Color::from_rgb(255, 40, 40)
        };
        self.rec
            .log(
                "ego/plan",
                &LineStrips2D::new([strip])
                    .with_colors([color])
                    .with_radii([0.3])
                    .with_draw_order(30.0),
            )
            .map_err(log_err)?;
        let points: Vec<[f32; 2]> = plan
            .constraints
            .iter()
            .map(|c| f32x2([c.at.x_m, c.at.y_m]))
            .collect();
        let labels: Vec<String> = plan
            .constraints
            .iter()
            .map(|c| {
                format!(
                    "{} mode {} p={:.2} in {:.1} s",
                    c.agent, c.mode, c.probability, c.time_s
                )
            })
            .collect();
        self.rec
            .log(
                "ego/constraints",
                &Points2D::new(points)
                    .with_labels(labels)
                    .with_colors([Color::from_rgb(255, 120, 0)])
                    .with_radii([0.5]),
            )
            .map_err(log_err)
    }

    /// One line in the `events` log (`level`: INFO, WARN, ERROR), written at
    /// once, at the current step (none before the first).
    pub fn log_event(&self, text: &str, level: &str) -> Result<(), RecordError> {
        if let Some(at) = self.buffer().current() {
            self.rec.set_time_sequence(STEP_TIMELINE, at.step);
            self.rec.set_duration_secs(SIM_TIME_TIMELINE, at.time_s);
        }
        self.rec
            .log("events", &TextLog::new(text).with_level(level))
            .map_err(log_err)
    }

    /// Scalars at index `at` of a sequence timeline `timeline` (training
    /// curves: `epoch`), each `(entity path, value)`.
    pub fn log_scalars_at(
        &self,
        timeline: &'static str,
        at: i64,
        values: &[(&str, f64)],
    ) -> Result<(), RecordError> {
        self.rec.set_time_sequence(timeline, at);
        for (path, v) in values {
            if v.is_finite() {
                self.rec
                    .log(path.to_string(), &Scalars::single(*v))
                    .map_err(log_err)?;
            }
        }
        Ok(())
    }

    /// Write everything buffered to the file.
    pub fn flush(&self) -> Result<(), RecordError> {
        self.write_buffer()?;
        self.rec.flush_blocking().map_err(log_err)
    }
}
