//! Rerun recordings: writing them ([`write`](mod@write), the [`Recorder`]),
//! reading them back ([`read`]), the headless review of one ([`inspect`])
//! and PNG renderings of its worst predictions ([`render`]).
//!
//! Entity layout (see DESIGN.md): static `run` (run info, JSON text) and
//! `map/lanes`, `map/drivable`; per step on the `step` and `sim_time`
//! timelines: `agents/<id>` (oriented box as a closed line strip),
//! `agents/<id>/history`, `agents/<id>/modes` (all K modes in one entity,
//! opacity by probability), `agents/<id>/goals`; when a prediction matures
//! `agents/<id>/realized` and one `scores` text-log row (JSON: agent, time,
//! behaviour, K = 1 and K = 6 scores); `metrics/k1/*`, `metrics/k6/*`
//! running scalars; `events`; and at the end a static `summary` (JSON).

pub mod inspect;
pub mod read;
pub mod render;
pub mod write;

pub use write::*;
