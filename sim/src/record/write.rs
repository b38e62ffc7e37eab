//! Writing recordings: [`Recorder`], one `log_<entity>` function per kind
//! of thing logged (the entity layout is in [`super`]).

use std::path::Path;

use destine_predictor::metrics::MetricsSummary;
use destine_predictor::{AgentKind, AgentPrediction, AgentState};
use rerun::{Color, LineStrips2D, Points2D, RecordingStream, Scalars, TextDocument, TextLog};

use super::read::{SIM_TIME_TIMELINE, STEP_TIMELINE};

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("recording {path}: {message}")]
    Create { path: String, message: String },
    #[error("recording: {0}")]
    Log(String),
}

fn log_err(e: impl std::fmt::Display) -> RecordError {
    RecordError::Log(e.to_string())
}

/// The entity of one agent.
pub fn agent_path(id: &str) -> String {
    format!("agents/{id}")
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

/// A recording being written to an `.rrd` file.
pub struct Recorder {
    rec: RecordingStream,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Recorder")
    }
}

impl Recorder {
    /// Start a recording that streams to `path` as it goes, so a run that
    /// dies half-way still leaves a valid file.
    pub fn create(path: &Path, recording_name: &str) -> Result<Recorder, RecordError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| RecordError::Create {
                path: path.display().to_string(),
                message: e.to_string(),
            })?;
        }
        let rec = rerun::RecordingStreamBuilder::new("destine")
            .recording_name(recording_name)
            .save(path)
            .map_err(|e| RecordError::Create {
                path: path.display().to_string(),
                message: e.to_string(),
            })?;
        Ok(Recorder { rec })
    }

    /// Set the `step` and `sim_time` timelines for what follows.
    pub fn set_step(&self, step: u64, time_s: f64) {
        self.rec
            .set_time_sequence(STEP_TIMELINE, i64::try_from(step).unwrap_or(i64::MAX));
        self.rec.set_duration_secs(SIM_TIME_TIMELINE, time_s);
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

    /// An agent's box, colored by class.
    pub fn log_agent(
        &self,
        id: &str,
        kind: AgentKind,
        state: &AgentState,
        length_m: f64,
        width_m: f64,
    ) -> Result<(), RecordError> {
        let [r, g, b] = kind_color(kind);
        self.rec
            .log(
                agent_path(id),
                &LineStrips2D::new([box_corners(state, length_m, width_m)])
                    .with_colors([Color::from_rgb(r, g, b)])
                    .with_radii([0.15])
                    .with_labels([id])
                    .with_draw_order(10.0),
            )
            .map_err(log_err)
    }

    /// The valid states of a track as one line strip under `agents/<id>/<child>`.
    fn log_track(
        &self,
        id: &str,
        child: &str,
        states: &[AgentState],
        rgb: [u8; 3],
        radius_m: f32,
    ) -> Result<(), RecordError> {
        let pts: Vec<[f32; 2]> = states
            .iter()
            .filter(|s| s.valid)
            .map(|s| f32x2([s.x_m, s.y_m]))
            .collect();
        let [r, g, b] = rgb;
        self.rec
            .log(
                format!("{}/{child}", agent_path(id)),
                &LineStrips2D::new([pts])
                    .with_colors([Color::from_rgb(r, g, b)])
                    .with_radii([radius_m]),
            )
            .map_err(log_err)
    }

    /// The valid part of an agent's observed history.
    pub fn log_history(&self, id: &str, history: &[AgentState]) -> Result<(), RecordError> {
        self.log_track(id, "history", history, [120, 120, 120], 0.1)
    }

    /// All K modes of one agent in one entity, opacity by probability, and
    /// the goals as points.
    pub fn log_modes(&self, pred: &AgentPrediction) -> Result<(), RecordError> {
        let strips: Vec<Vec<[f32; 2]>> = pred
            .modes
            .iter()
            .map(|m| m.iter().copied().map(f32x2).collect())
            .collect();
        let colors: Vec<Color> = pred
            .probabilities
            .iter()
            .map(|p| {
                let a = (40.0 + 215.0 * p.clamp(0.0, 1.0)).round() as u8;
                Color::from_unmultiplied_rgba(255, 80, 20, a)
            })
            .collect();
        let path = agent_path(&pred.id);
        self.rec
            .log(
                format!("{path}/modes"),
                &LineStrips2D::new(strips)
                    .with_colors(colors)
                    .with_radii([0.12])
                    .with_draw_order(20.0),
            )
            .map_err(log_err)?;
        if !pred.goals.is_empty() {
            self.rec
                .log(
                    format!("{path}/goals"),
                    &Points2D::new(pred.goals.iter().copied().map(f32x2))
                        .with_colors([Color::from_rgb(255, 200, 0)])
                        .with_radii([0.4]),
                )
                .map_err(log_err)?;
        }
        Ok(())
    }

    /// A matured prediction: the realized path and one `scores` row (JSON).
    pub fn log_matured(
        &self,
        id: &str,
        realized: &[AgentState],
        score_json: &str,
    ) -> Result<(), RecordError> {
        self.log_track(id, "realized", realized, [40, 220, 120], 0.12)?;
        self.rec
            .log("scores", &TextLog::new(score_json).with_level("INFO"))
            .map_err(log_err)
    }

    /// The running metrics as scalars `metrics/k1/<name>`, `metrics/k6/<name>`.
    pub fn log_metrics(&self, summary: &MetricsSummary) -> Result<(), RecordError> {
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
                    self.rec
                        .log(format!("metrics/{k}/{name}"), &Scalars::single(v))
                        .map_err(log_err)?;
                }
            }
        }
        Ok(())
    }

    /// One line in the `events` log (`level`: INFO, WARN, ERROR).
    pub fn log_event(&self, text: &str, level: &str) -> Result<(), RecordError> {
        self.rec
            .log("events", &TextLog::new(text).with_level(level))
            .map_err(log_err)
    }

    /// Remove an agent that left the simulation from the view.
    pub fn clear_agent(&self, id: &str) -> Result<(), RecordError> {
        let path = agent_path(id);
        for p in [
            path.clone(),
            format!("{path}/history"),
            format!("{path}/modes"),
            format!("{path}/realized"),
        ] {
            self.rec
                .log(p, &LineStrips2D::clear_fields())
                .map_err(log_err)?;
        }
        self.rec
            .log(format!("{path}/goals"), &Points2D::clear_fields())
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
        self.rec.flush_blocking().map_err(log_err)
    }
}
