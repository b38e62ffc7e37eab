//! destine-predictor: the DESTINE trajectory predictor (paper section III), its
//! baselines and metrics. Knows nothing about SUMO: it sees [`scene::Scene`]s.

pub mod baseline;
pub mod dataset;
pub mod metrics;
pub mod scene;

pub use scene::{
    AgentKind, AgentPrediction, AgentState, LaneType, PredictError, Prediction, Predictor,
    PredictorInfo, Scene, SceneAgent, SceneLane, SignalState,
};

/// Observed steps per scene (2 s at 10 Hz).
pub const T_OBS: usize = 20;
/// Predicted steps per agent (3 s at 10 Hz).
pub const T_PRED: usize = 30;
/// Seconds between steps.
pub const DT_S: f64 = 0.1;

/// Runs `f` on a thread of rayon's pool (the calling thread waits), so that
/// the parallel loops of the ops inside start there: from outside the pool
/// every op would wake a pool thread and wait for it (with one thread,
/// about a quarter of the `cpu` preset's time).
pub fn in_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    rayon::scope(|_| f())
}

/// Whether an inference pass over `a` agents runs as two halves side by
/// side, one per thread, with each op of a half parallel in turn: ops over
/// half the rows leave less of each thread idle at the joins of the ops
/// (and in their serial parts) than ops over all rows. Training passes
/// (`x` tracked) stay whole.
pub(crate) fn split_for_threads(a: usize, x: &candle_core::Tensor) -> bool {
    a >= 16 && !x.track_op() && rayon::current_num_threads() > 1
}

/// `f(0, a / 2)` and `f(a / 2, a - a / 2)` side by side (agents `start, n`).
pub(crate) fn in_halves<T: Send>(
    a: usize,
    f: impl Fn(usize, usize) -> candle_core::Result<T> + Sync,
) -> candle_core::Result<(T, T)> {
    let half = a / 2;
    let (x, y) = rayon::join(|| f(0, half), || f(half, a - half));
    Ok((x?, y?))
}

pub mod block_bench;
pub mod config;
pub mod decoder;
pub mod encoder;
pub mod features;
pub mod fused;
pub mod geometry;
pub mod goal;
pub mod lane_snap;
pub mod loss;
pub mod model;
pub mod nn;
pub mod point_grid;
pub mod sample;
pub mod train;
pub mod trajectory_type;
pub mod tta;
