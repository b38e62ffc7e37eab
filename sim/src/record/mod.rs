//! Rerun recordings: writing them ([`write`](mod@write), the [`Recorder`],
//! through a [`buffer`] of steps written as columns), the per-prediction
//! [`scores`], reading them back ([`read`]), the headless review of one
//! ([`inspect`]) and PNG renderings of its worst predictions ([`render`]).
//!
//! Entity layout (see README "Recordings"), timelines `step` and `sim_time`:
//!
//! - static: `run` (run info, JSON text), `map/lanes`, `map/drivable`, the
//!   styling of the per-step entities (the `agents` annotation context: one
//!   class id per [`AgentKind`](destine_predictor::AgentKind) with its color
//!   and name; radii, draw orders, the goals' color, hidden mode labels), and
//!   at the end `summary` (JSON text);
//! - per step, one row each holding every agent:
//!   - `agents`: `LineStrips2D`, one closed 5-point strip (the oriented box,
//!     world frame, m) per agent present, labelled with its id, class id by
//!     kind. The history and the realized path of an agent are its box
//!     centres at the steps before and after: they are not logged again;
//!   - `people`: `Points2D`, one disc (centre, radius half the width) per
//!     walking person, labelled and classed as `agents` (the same annotation
//!     context), and `people/heading`: `LineStrips2D`, its heading tick;
//!   - `predictions/modes`: `LineStrips2D`, every mode (`[T]` points) of
//!     every prediction made at this step, colored with opacity by
//!     probability, labelled with the agent id (K consecutive strips per
//!     agent);
//!   - `predictions/goals`: `Points2D`, every goal, labelled likewise;
//!   - `scores`: the predictions that matured at this step, as numbers (the
//!     components of [`scores`]);
//!   - `metrics/k1/*`, `metrics/k6/*`: running `Scalars`;
//! - `events`: `TextLog`, injected behaviours, skipped agents, faults.
//!
//! Per-step data is buffered for [`buffer::FLUSH_EVERY_STEPS`] steps and
//! written with `send_columns`, one chunk per entity.

mod arrow;
mod buffer;
pub mod inspect;
pub mod read;
pub mod render;
pub mod scores;
pub mod write;

pub use buffer::{
    AGENTS_ENTITY, FLUSH_EVERY_STEPS, GOALS_ENTITY, MODES_ENTITY, PEOPLE_ENTITY,
    PEOPLE_HEADING_ENTITY, SCORES_ENTITY,
};
pub use scores::ScoreRow;
pub use write::*;
