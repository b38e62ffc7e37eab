//! Trajectory-forecasting metrics as the Argoverse evaluation code computes
//! them: pure functions over predicted modes, the realized (ground-truth)
//! track and its validity mask, each returning a value together with whether
//! it is defined ([`MetricResult`]).
//!
//! # Conventions
//!
//! - A prediction of one agent is `[K, T, 2]` positions (world frame, metres)
//!   with `[K]` probabilities; the truth is `[T, 2]` positions with a `[T]`
//!   validity mask. Step `t` (0-based) is `(t + 1) * 0.1 s` after t = 0.
//! - Only steps that are valid in the truth *and* present in both arrays are
//!   compared. Masked steps are never counted as zero error.
//! - **FDE** is the error at the *last valid* truth step (the end of the
//!   realized track within the horizon), not at step `T - 1` when that step is
//!   masked. **ADE** is the mean error over the valid steps.
//! - The **best mode** is the selected mode with the lowest FDE (ties: the more
//!   probable mode, then the lower index). minADE, minDE@h and the Brier
//!   probability are the best mode's, so minADE is the ADE *of the lowest-FDE mode*, not the lowest ADE.
//! - With `k` modes evaluated ("K = k"), the `k` most probable modes are kept and
//!   their probabilities renormalized to sum to 1 (as the Argoverse evaluation
//!   does when pruning guesses); with K = 1 that is the most probable mode, with
//!   probability 1, so brier-minFDE@1 equals minFDE@1.
//! - **Miss**: minFDE > [`MISS_THRESHOLD_M`] (2 m).
//! - **brier-minFDE** = minFDE + (1 - p_best)^2.
//! - **minDE@1s..6s**: the best mode's error at steps 10, 20, ..., 60 (1-based,
//!   so indices 9, 19, ..., 59); undefined (not counted) when that step is
//!   masked or past the scored horizon, even if the FDE is defined through an
//!   earlier step.
//! - **The horizon** is the length of the truth arrays: the closed loop scores
//!   the predictor's 3 s (30 steps), `destine eval` the horizon it reports
//!   (AV2's whole 6 s future for submissions). The caller cuts predictions and
//!   truth to it; a prediction shorter than the truth is compared on the
//!   steps it has, so callers that take user input must refuse one
//!   (`dataset::check_trajectory_horizon`).
//! - **Off-road** (HOR, SOR): on the top-1 (most probable) trajectory, over its
//!   points at valid truth steps, whatever `k` is. An agent is off-road when any
//!   such point is outside the drivable area (HOR = share of agents, percent);
//!   SOR is the share of all such points outside (percent, pooled over agents).
//!
//! [`MetricsAccumulator`] sums per-agent results over agents, scenes and shards
//! and yields a [`MetricsSummary`] with the summary keys of the run JSON.

use serde::{Deserialize, Serialize};

use crate::scene::{AgentPrediction, AgentState};

/// A miss is a minFDE above this, metres (Argoverse).
pub const MISS_THRESHOLD_M: f64 = 2.0;
/// How many whole seconds minDE is reported at (1 s .. 6 s, AV2's horizon).
pub const DE_SECONDS: usize = 6;
/// 0-based step indices of minDE@1s .. @6s (steps 10, 20, ..., 60 at 10 Hz).
pub const DE_STEP_INDICES: [usize; DE_SECONDS] = [9, 19, 29, 39, 49, 59];
/// minDE@1s..3s (the predictor's 3 s) are always written; later seconds only
/// where defined, so 3 s recordings, shard files and summaries keep their
/// keys.
const DE_SECONDS_ALWAYS_WRITTEN: usize = 3;

/// `[DE_SECONDS]` values serialized as a list with the undefined ones after
/// [`DE_SECONDS_ALWAYS_WRITTEN`] left off the end (and read back from a list
/// of any length up to [`DE_SECONDS`], missing entries undefined).
mod de_list {
    use serde::de::Error as _;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    use super::{DE_SECONDS, DE_SECONDS_ALWAYS_WRITTEN};

    /// Whether an entry holds something (a defined value, a non-empty mean).
    pub trait Present {
        fn present(&self) -> bool;
        fn absent() -> Self;
    }

    pub fn serialize<T: Serialize + Present, S: Serializer>(
        values: &[T; DE_SECONDS],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        let len = values
            .iter()
            .rposition(Present::present)
            .map_or(0, |i| i + 1)
            .max(DE_SECONDS_ALWAYS_WRITTEN);
        values[..len].serialize(s)
    }

    pub fn deserialize<'de, T, D>(d: D) -> Result<[T; DE_SECONDS], D::Error>
    where
        T: Deserialize<'de> + Present,
        D: Deserializer<'de>,
    {
        let list = Vec::<T>::deserialize(d)?;
        if list.len() > DE_SECONDS {
            return Err(D::Error::invalid_length(
                list.len(),
                &"at most 6 minDE entries (1 s .. 6 s)",
            ));
        }
        let mut out: [T; DE_SECONDS] = std::array::from_fn(|_| T::absent());
        for (slot, v) in out.iter_mut().zip(list) {
            *slot = v;
        }
        Ok(out)
    }
}

/// A metric's value and whether it is defined. An undefined metric (no valid
/// step to compare, a masked horizon, no drivable area) must not be averaged.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MetricResult {
    /// JSON writes a NaN as `null`; reading takes `null` back as NaN, so
    /// undefined results round-trip.
    #[serde(deserialize_with = "nan_from_null")]
    pub value: f64,
    pub valid: bool,
}

fn nan_from_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

impl MetricResult {
    /// A defined value.
    pub fn defined(value: f64) -> Self {
        MetricResult { value, valid: true }
    }

    /// An undefined value (its `value` is NaN and must not be read).
    pub const UNDEFINED: MetricResult = MetricResult {
        value: f64::NAN,
        valid: false,
    };

    /// The value, if defined.
    pub fn get(self) -> Option<f64> {
        self.valid.then_some(self.value)
    }
}

impl de_list::Present for MetricResult {
    fn present(&self) -> bool {
        self.valid
    }
    fn absent() -> Self {
        MetricResult::UNDEFINED
    }
}

/// Where agents may drive: the drivable-area query the off-road metrics need.
///
/// Implemented for any `Fn([f64; 2]) -> bool`, and by
/// [`crate::dataset::DrivablePolygons`] for Argoverse 2 maps.
pub trait DrivableArea {
    /// True when the world-frame point `[x_m, y_m]` is on the drivable area.
    fn contains_point(&self, xy_m: [f64; 2]) -> bool;
}

impl<F: Fn([f64; 2]) -> bool> DrivableArea for F {
    fn contains_point(&self, xy_m: [f64; 2]) -> bool {
        self(xy_m)
    }
}

/// Splits realized states into `([T, 2]` positions, `[T]` validity`)`.
pub fn truth_from_states(states: &[AgentState]) -> (Vec<[f64; 2]>, Vec<bool>) {
    let xy = states.iter().map(|s| [s.x_m, s.y_m]).collect();
    let valid = states.iter().map(|s| s.valid).collect();
    (xy, valid)
}

/// Euclidean distance. A plain square root, not `hypot`: scoring takes
/// several per predicted point, `hypot`'s overflow guard costs several times
/// more, and map coordinates are far from overflowing a square.
fn distance_m(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    (dx * dx + dy * dy).sqrt()
}

/// The steps compared: valid in the truth and present in both arrays.
fn compared_steps<'a>(
    pred_xy: &'a [[f64; 2]],
    truth_xy: &'a [[f64; 2]],
    truth_valid: &'a [bool],
) -> impl Iterator<Item = usize> + 'a {
    let t_max = pred_xy.len().min(truth_xy.len()).min(truth_valid.len());
    (0..t_max).filter(move |&t| truth_valid[t])
}

/// `[T]` per-step L2 errors of one trajectory; masked steps are undefined.
///
/// `pred_xy`: `[T, 2]`, `truth_xy`: `[T, 2]`, `truth_valid`: `[T]`. The output has
/// the length of the longest input; steps missing from any input are undefined.
pub fn displacement_errors(
    pred_xy: &[[f64; 2]],
    truth_xy: &[[f64; 2]],
    truth_valid: &[bool],
) -> Vec<MetricResult> {
    let t_len = pred_xy.len().max(truth_xy.len()).max(truth_valid.len());
    let mut out = vec![MetricResult::UNDEFINED; t_len];
    for t in compared_steps(pred_xy, truth_xy, truth_valid) {
        out[t] = MetricResult::defined(distance_m(pred_xy[t], truth_xy[t]));
    }
    out
}

/// Average displacement error of one trajectory over its valid steps, metres.
pub fn ade(pred_xy: &[[f64; 2]], truth_xy: &[[f64; 2]], truth_valid: &[bool]) -> MetricResult {
    let mut sum_m = 0.0;
    let mut n = 0usize;
    for t in compared_steps(pred_xy, truth_xy, truth_valid) {
        sum_m += distance_m(pred_xy[t], truth_xy[t]);
        n += 1;
    }
    if n == 0 {
        MetricResult::UNDEFINED
    } else {
        MetricResult::defined(sum_m / n as f64)
    }
}

/// Final displacement error of one trajectory: the error at the last valid
/// truth step (see the module docs), metres.
pub fn fde(pred_xy: &[[f64; 2]], truth_xy: &[[f64; 2]], truth_valid: &[bool]) -> MetricResult {
    match compared_steps(pred_xy, truth_xy, truth_valid).last() {
        Some(t) => MetricResult::defined(distance_m(pred_xy[t], truth_xy[t])),
        None => MetricResult::UNDEFINED,
    }
}

/// The final displacement error of one trajectory split along and across a
/// direction: `[along_m, cross_m]` of `pred - truth` at the last compared
/// step, `along_m` positive where the prediction lies ahead of the truth in
/// the direction `heading_rad` (counter-clockwise from +x), `cross_m`
/// positive where it lies to the left. `None` when no step is compared.
pub fn final_error_along_across(
    pred_xy: &[[f64; 2]],
    truth_xy: &[[f64; 2]],
    truth_valid: &[bool],
    heading_rad: f64,
) -> Option<[f64; 2]> {
    let t = compared_steps(pred_xy, truth_xy, truth_valid).last()?;
    let (dx, dy) = (
        pred_xy[t][0] - truth_xy[t][0],
        pred_xy[t][1] - truth_xy[t][1],
    );
    let (sin, cos) = heading_rad.sin_cos();
    Some([dx * cos + dy * sin, -dx * sin + dy * cos])
}

/// The final displacement error of one trajectory measured against the
/// path the truth drove: `[along_m, off_m]`, where the prediction's point at
/// the last compared step is projected onto the polyline from `start_xy`
/// through the valid truth points up to that step. `along_m` is the arc
/// length at the projection minus the path's length (negative: short of the
/// truth, the timing is off), `off_m` the distance off the path (the route is
/// off), positive to its left. Beyond either end the path is extended
/// straight. `None` when no step is compared.
pub fn final_error_along_path(
    pred_xy: &[[f64; 2]],
    truth_xy: &[[f64; 2]],
    truth_valid: &[bool],
    start_xy: [f64; 2],
) -> Option<[f64; 2]> {
    let t = compared_steps(pred_xy, truth_xy, truth_valid).last()?;
    let p = pred_xy[t];
    let mut path = vec![start_xy];
    for s in compared_steps(pred_xy, truth_xy, truth_valid).take_while(|&s| s <= t) {
        if distance_m(truth_xy[s], path[path.len() - 1]) > 1e-6 {
            path.push(truth_xy[s]);
        }
    }
    if path.len() < 2 {
        // The truth did not move: the whole error is off the (point) path.
        return Some([0.0, distance_m(p, start_xy)]);
    }
    let last = path.len() - 2;
    let mut best: Option<(f64, [f64; 2])> = None;
    let mut arc_m = 0.0;
    for (i, w) in path.windows(2).enumerate() {
        let (a, b) = (w[0], w[1]);
        let d = [b[0] - a[0], b[1] - a[1]];
        let len = d[0].hypot(d[1]);
        let u = [d[0] / len, d[1] / len];
        let r = [p[0] - a[0], p[1] - a[1]];
        let mut along = r[0] * u[0] + r[1] * u[1];
        if i > 0 {
            along = along.max(0.0);
        }
        if i < last {
            along = along.min(len);
        }
        let foot = [a[0] + along * u[0], a[1] + along * u[1]];
        let dist = distance_m(p, foot);
        if best.is_none_or(|(bd, _)| dist < bd) {
            let off = u[0] * r[1] - u[1] * r[0];
            best = Some((dist, [arc_m + along, off.signum() * dist]));
        }
        arc_m += len;
    }
    best.map(|(_, [s, off])| [s - arc_m, off])
}

/// Displacement error at the 0-based step `t`; undefined when it is masked.
pub fn de_at(
    pred_xy: &[[f64; 2]],
    truth_xy: &[[f64; 2]],
    truth_valid: &[bool],
    t: usize,
) -> MetricResult {
    match (pred_xy.get(t), truth_xy.get(t), truth_valid.get(t)) {
        (Some(&p), Some(&g), Some(true)) => MetricResult::defined(distance_m(p, g)),
        _ => MetricResult::UNDEFINED,
    }
}

/// Indices of the `k` most probable modes, most probable first (ties: the lower
/// index first). `probabilities`: `[K]`. Returns all `K` when `k >= K`.
pub fn top_k_modes(probabilities: &[f64], k: usize) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..probabilities.len()).collect();
    // NaN probabilities sort last.
    idx.sort_by(|&a, &b| {
        let pa = if probabilities[a].is_nan() {
            f64::NEG_INFINITY
        } else {
            probabilities[a]
        };
        let pb = if probabilities[b].is_nan() {
            f64::NEG_INFINITY
        } else {
            probabilities[b]
        };
        pb.total_cmp(&pa).then(a.cmp(&b))
    });
    idx.truncate(k);
    idx
}

/// Among `candidates` (mode indices into `modes: [K, T, 2]`), the one with the
/// lowest FDE and that FDE; `None` when no candidate has a defined, finite FDE.
/// Ties go to the candidate listed first (with [`top_k_modes`] order: the more
/// probable mode).
pub fn best_mode_by_fde(
    modes: &[Vec<[f64; 2]>],
    candidates: &[usize],
    truth_xy: &[[f64; 2]],
    truth_valid: &[bool],
) -> Option<(usize, f64)> {
    let mut best: Option<(usize, f64)> = None;
    for &k in candidates {
        let Some(mode) = modes.get(k) else { continue };
        let Some(fde_m) = fde(mode, truth_xy, truth_valid).get() else {
            continue;
        };
        if !fde_m.is_finite() {
            continue;
        }
        if best.is_none_or(|(_, b)| fde_m < b) {
            best = Some((k, fde_m));
        }
    }
    best
}

/// Off-road counts of one trajectory: how many of its points at valid truth
/// steps were checked and how many of them lie outside the drivable area.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct OffroadCounts {
    pub points_checked: usize,
    pub points_outside: usize,
}

impl OffroadCounts {
    /// Whether any checked point is outside (undefined with no checked point).
    pub fn any_outside(&self) -> MetricResult {
        if self.points_checked == 0 {
            MetricResult::UNDEFINED
        } else {
            MetricResult::defined(if self.points_outside > 0 { 1.0 } else { 0.0 })
        }
    }

    /// Share of checked points outside, percent.
    pub fn outside_pct(&self) -> MetricResult {
        if self.points_checked == 0 {
            MetricResult::UNDEFINED
        } else {
            MetricResult::defined(100.0 * self.points_outside as f64 / self.points_checked as f64)
        }
    }
}

/// Counts the points of `pred_xy: [T, 2]` at valid truth steps (`truth_valid:
/// [T]`) that are outside `drivable`.
pub fn offroad_counts(
    pred_xy: &[[f64; 2]],
    truth_valid: &[bool],
    drivable: &dyn DrivableArea,
) -> OffroadCounts {
    let t_max = pred_xy.len().min(truth_valid.len());
    let mut counts = OffroadCounts::default();
    // A standing agent's points repeat: the last answer is reused.
    let mut last: Option<([f64; 2], bool)> = None;
    for t in (0..t_max).filter(|&t| truth_valid[t]) {
        counts.points_checked += 1;
        let p = pred_xy[t];
        let inside = match last {
            Some((q, inside)) if q == p => inside,
            _ => drivable.contains_point(p),
        };
        last = Some((p, inside));
        if !inside {
            counts.points_outside += 1;
        }
    }
    counts
}

/// Everything a per-agent metric may look at.
#[derive(Clone, Copy)]
pub struct MetricInput<'a> {
    /// `[K, T, 2]` predicted positions, world frame, metres.
    pub modes: &'a [Vec<[f64; 2]>],
    /// `[K]` mode probabilities.
    pub probabilities: &'a [f64],
    /// `[T, 2]` realized positions.
    pub truth_xy: &'a [[f64; 2]],
    /// `[T]` validity of the realized positions.
    pub truth_valid: &'a [bool],
    /// How many of the most probable modes are evaluated (1 or 6).
    pub k: usize,
    /// The drivable area for the off-road metrics, if known.
    pub drivable: Option<&'a dyn DrivableArea>,
}

impl<'a> MetricInput<'a> {
    /// The input for one agent's prediction.
    pub fn new(
        pred: &'a AgentPrediction,
        truth_xy: &'a [[f64; 2]],
        truth_valid: &'a [bool],
        k: usize,
        drivable: Option<&'a dyn DrivableArea>,
    ) -> Self {
        MetricInput {
            modes: &pred.modes,
            probabilities: &pred.probabilities,
            truth_xy,
            truth_valid,
            k,
            drivable,
        }
    }
}

/// One agent's metrics at one K.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AgentScore {
    /// The best mode (index into the prediction's modes), if any mode could be
    /// compared.
    pub best_mode: Option<usize>,
    /// The best mode's probability, renormalized over the evaluated modes.
    pub p_best: f64,
    pub min_ade_m: MetricResult,
    pub min_fde_m: MetricResult,
    /// 1.0 for a miss, 0.0 otherwise.
    pub miss: MetricResult,
    pub brier_min_fde_m: MetricResult,
    /// `[DE_SECONDS]` minDE at 1 s, 2 s, ..., 6 s (undefined past the horizon).
    #[serde(with = "de_list")]
    pub min_de_m: [MetricResult; DE_SECONDS],
    /// Off-road counts of the top-1 trajectory; `None` without a drivable area.
    pub offroad: Option<OffroadCounts>,
}

/// Scores one agent at one K (see the module docs for every convention).
pub fn score_agent(input: &MetricInput<'_>) -> AgentScore {
    let selected = top_k_modes(input.probabilities, input.k.max(1));
    let p_sum: f64 = selected
        .iter()
        .filter_map(|&k| input.probabilities.get(k))
        .filter(|p| p.is_finite())
        .sum();
    let offroad = match (input.drivable, selected.first()) {
        (Some(drivable), Some(&top)) => input
            .modes
            .get(top)
            .map(|mode| offroad_counts(mode, input.truth_valid, drivable)),
        _ => None,
    };
    let Some((best, fde_m)) =
        best_mode_by_fde(input.modes, &selected, input.truth_xy, input.truth_valid)
    else {
        return AgentScore {
            best_mode: None,
            p_best: f64::NAN,
            min_ade_m: MetricResult::UNDEFINED,
            min_fde_m: MetricResult::UNDEFINED,
            miss: MetricResult::UNDEFINED,
            brier_min_fde_m: MetricResult::UNDEFINED,
            min_de_m: [MetricResult::UNDEFINED; DE_SECONDS],
            offroad,
        };
    };
    let p_raw = input.probabilities.get(best).copied().unwrap_or(0.0);
    let p_best = if p_sum > 0.0 && p_raw.is_finite() {
        p_raw / p_sum
    } else {
        0.0
    };
    let mode = &input.modes[best];
    AgentScore {
        best_mode: Some(best),
        p_best,
        min_ade_m: ade(mode, input.truth_xy, input.truth_valid),
        min_fde_m: MetricResult::defined(fde_m),
        miss: MetricResult::defined(if fde_m > MISS_THRESHOLD_M { 1.0 } else { 0.0 }),
        brier_min_fde_m: MetricResult::defined(fde_m + (1.0 - p_best).powi(2)),
        min_de_m: DE_STEP_INDICES.map(|t| de_at(mode, input.truth_xy, input.truth_valid, t)),
        offroad,
    }
}

/// A per-agent metric: input in, value and validity out.
pub type MetricFn = fn(&MetricInput<'_>) -> MetricResult;

fn metric_min_ade(i: &MetricInput<'_>) -> MetricResult {
    score_agent(i).min_ade_m
}
fn metric_min_fde(i: &MetricInput<'_>) -> MetricResult {
    score_agent(i).min_fde_m
}
fn metric_miss(i: &MetricInput<'_>) -> MetricResult {
    score_agent(i).miss
}
fn metric_brier(i: &MetricInput<'_>) -> MetricResult {
    score_agent(i).brier_min_fde_m
}
fn metric_de_1s(i: &MetricInput<'_>) -> MetricResult {
    score_agent(i).min_de_m[0]
}
fn metric_de_2s(i: &MetricInput<'_>) -> MetricResult {
    score_agent(i).min_de_m[1]
}
fn metric_de_3s(i: &MetricInput<'_>) -> MetricResult {
    score_agent(i).min_de_m[2]
}
fn metric_de_4s(i: &MetricInput<'_>) -> MetricResult {
    score_agent(i).min_de_m[3]
}
fn metric_de_5s(i: &MetricInput<'_>) -> MetricResult {
    score_agent(i).min_de_m[4]
}
fn metric_de_6s(i: &MetricInput<'_>) -> MetricResult {
    score_agent(i).min_de_m[5]
}
/// Per agent: 100 when the top-1 trajectory leaves the drivable area, else 0.
fn metric_hor(i: &MetricInput<'_>) -> MetricResult {
    match score_agent(i).offroad {
        Some(c) => {
            let r = c.any_outside();
            MetricResult {
                value: 100.0 * r.value,
                valid: r.valid,
            }
        }
        None => MetricResult::UNDEFINED,
    }
}
fn metric_sor(i: &MetricInput<'_>) -> MetricResult {
    match score_agent(i).offroad {
        Some(c) => c.outside_pct(),
        None => MetricResult::UNDEFINED,
    }
}

/// The registry: metric names (the summary keys, with "miss_rate" per agent
/// being 1 for a miss) and their per-agent functions.
const REGISTRY: [(&str, MetricFn); 12] = [
    ("min_ade_m", metric_min_ade),
    ("min_fde_m", metric_min_fde),
    ("miss_rate", metric_miss),
    ("brier_min_fde_m", metric_brier),
    ("min_de_1s_m", metric_de_1s),
    ("min_de_2s_m", metric_de_2s),
    ("min_de_3s_m", metric_de_3s),
    ("min_de_4s_m", metric_de_4s),
    ("min_de_5s_m", metric_de_5s),
    ("min_de_6s_m", metric_de_6s),
    ("hor_pct", metric_hor),
    ("sor_pct", metric_sor),
];

/// The names [`metric_by_name`] knows, in summary order.
pub fn metric_names() -> Vec<&'static str> {
    REGISTRY.iter().map(|(n, _)| *n).collect()
}

/// Why a metric could not be looked up.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    #[error("unknown metric `{name}`; known metrics: {}", known.join(", "))]
    UnknownMetric {
        name: String,
        known: Vec<&'static str>,
    },
}

/// The per-agent function of a metric by its name; unknown names are an error.
pub fn metric_by_name(name: &str) -> Result<MetricFn, MetricsError> {
    REGISTRY
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, f)| *f)
        .ok_or_else(|| MetricsError::UnknownMetric {
            name: name.to_owned(),
            known: metric_names(),
        })
}

/// Looks up several metrics at once, failing on the first unknown name.
pub fn metrics_by_name(names: &[&str]) -> Result<Vec<(String, MetricFn)>, MetricsError> {
    names
        .iter()
        .map(|n| metric_by_name(n).map(|f| ((*n).to_owned(), f)))
        .collect()
}

/// A running mean of defined values.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MeanAccumulator {
    pub sum: f64,
    pub count: usize,
}

impl de_list::Present for MeanAccumulator {
    fn present(&self) -> bool {
        self.count > 0
    }
    fn absent() -> Self {
        MeanAccumulator::default()
    }
}

impl MeanAccumulator {
    /// Adds a value when it is defined and finite.
    pub fn add(&mut self, r: MetricResult) {
        if let Some(v) = r.get().filter(|v| v.is_finite()) {
            self.sum += v;
            self.count += 1;
        }
    }

    pub fn merge(&mut self, other: &MeanAccumulator) {
        self.sum += other.sum;
        self.count += other.count;
    }

    /// True with no value added.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// The mean; `None` with no value.
    pub fn mean(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum / self.count as f64)
    }
}

/// Sums of one K's per-agent scores.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct KAccumulator {
    /// Agents with a defined minFDE (the denominator of the displacement metrics).
    pub agents: usize,
    pub min_ade_m: MeanAccumulator,
    pub min_fde_m: MeanAccumulator,
    pub miss: MeanAccumulator,
    pub brier_min_fde_m: MeanAccumulator,
    /// `[DE_SECONDS]` minDE at 1 s .. 6 s.
    #[serde(with = "de_list")]
    pub min_de_m: [MeanAccumulator; DE_SECONDS],
    /// Agents whose top-1 trajectory had a checked point.
    pub offroad_agents_checked: usize,
    /// Of those, agents with a point outside.
    pub offroad_agents_outside: usize,
    pub offroad_points_checked: usize,
    pub offroad_points_outside: usize,
}

impl KAccumulator {
    pub fn add(&mut self, s: &AgentScore) {
        if s.min_fde_m.get().is_some() {
            self.agents += 1;
        }
        self.min_ade_m.add(s.min_ade_m);
        self.min_fde_m.add(s.min_fde_m);
        self.miss.add(s.miss);
        self.brier_min_fde_m.add(s.brier_min_fde_m);
        for (acc, r) in self.min_de_m.iter_mut().zip(s.min_de_m) {
            acc.add(r);
        }
        if let Some(c) = s.offroad.filter(|c| c.points_checked > 0) {
            self.offroad_agents_checked += 1;
            if c.points_outside > 0 {
                self.offroad_agents_outside += 1;
            }
            self.offroad_points_checked += c.points_checked;
            self.offroad_points_outside += c.points_outside;
        }
    }

    pub fn merge(&mut self, o: &KAccumulator) {
        self.agents += o.agents;
        self.min_ade_m.merge(&o.min_ade_m);
        self.min_fde_m.merge(&o.min_fde_m);
        self.miss.merge(&o.miss);
        self.brier_min_fde_m.merge(&o.brier_min_fde_m);
        for (a, b) in self.min_de_m.iter_mut().zip(&o.min_de_m) {
            a.merge(b);
        }
        self.offroad_agents_checked += o.offroad_agents_checked;
        self.offroad_agents_outside += o.offroad_agents_outside;
        self.offroad_points_checked += o.offroad_points_checked;
        self.offroad_points_outside += o.offroad_points_outside;
    }

    pub fn summary(&self) -> KMetrics {
        let pct = |num: usize, den: usize| (den > 0).then(|| 100.0 * num as f64 / den as f64);
        KMetrics {
            count: self.agents,
            min_ade_m: self.min_ade_m.mean(),
            min_fde_m: self.min_fde_m.mean(),
            miss_rate: self.miss.mean(),
            brier_min_fde_m: self.brier_min_fde_m.mean(),
            min_de_1s_m: self.min_de_m[0].mean(),
            min_de_2s_m: self.min_de_m[1].mean(),
            min_de_3s_m: self.min_de_m[2].mean(),
            min_de_4s_m: self.min_de_m[3].mean(),
            min_de_5s_m: self.min_de_m[4].mean(),
            min_de_6s_m: self.min_de_m[5].mean(),
            hor_pct: pct(self.offroad_agents_outside, self.offroad_agents_checked),
            sor_pct: pct(self.offroad_points_outside, self.offroad_points_checked),
        }
    }
}

/// The summary of one K: means over the agents where each metric is defined;
/// `None` (JSON `null`) where no agent had it defined.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct KMetrics {
    /// Scored agents with a defined minFDE.
    pub count: usize,
    pub min_ade_m: Option<f64>,
    pub min_fde_m: Option<f64>,
    /// Fraction (0..1) of agents with minFDE > 2 m.
    pub miss_rate: Option<f64>,
    pub brier_min_fde_m: Option<f64>,
    pub min_de_1s_m: Option<f64>,
    pub min_de_2s_m: Option<f64>,
    pub min_de_3s_m: Option<f64>,
    /// minDE@4s..6s: only where the scored horizon reaches them (`destine
    /// eval` of AV2's 6 s); left out of the JSON when undefined, so 3 s
    /// summaries keep their keys.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_de_4s_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_de_5s_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_de_6s_m: Option<f64>,
    /// Percent of agents whose top-1 trajectory leaves the drivable area.
    pub hor_pct: Option<f64>,
    /// Percent of top-1 points (at valid truth steps) outside the drivable area.
    pub sor_pct: Option<f64>,
}

/// `metrics.k1` and `metrics.k6` of a run summary, and the mode diversity.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MetricsSummary {
    pub k1: KMetrics,
    pub k6: KMetrics,
    /// Mean over predictions of the mean pairwise distance between the K
    /// modes' endpoints, metres ([`mode_diversity`]); absent where not
    /// measured (closed-loop runs) or no prediction had two modes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diversity_m: Option<f64>,
}

/// Mode diversity of one prediction: the mean distance between the
/// endpoints `[K, 2]` (metres) of every pair of its modes; undefined with
/// fewer than two modes. Near 0 when the modes collapse onto one.
pub fn mode_diversity(endpoints: &[[f64; 2]]) -> MetricResult {
    let k = endpoints.len();
    if k < 2 {
        return MetricResult::UNDEFINED;
    }
    let mut sum_m = 0.0;
    for i in 0..k {
        for j in i + 1..k {
            sum_m += distance_m(endpoints[i], endpoints[j]);
        }
    }
    MetricResult::defined(sum_m / (k * (k - 1) / 2) as f64)
}

/// [`mode_diversity`] of a prediction's modes (the last point of each).
pub fn prediction_diversity(pred: &AgentPrediction) -> MetricResult {
    let ends: Vec<[f64; 2]> = pred
        .modes
        .iter()
        .filter_map(|m| m.last().copied())
        .collect();
    if ends.len() < pred.modes.len() {
        return MetricResult::UNDEFINED;
    }
    mode_diversity(&ends)
}

/// One agent's scores at K = 1 and K = 6 (what
/// [`MetricsAccumulator::add_agent`] adds). `truth_xy`: `[T, 2]`,
/// `truth_valid`: `[T]`.
pub fn score_k1_k6(
    pred: &AgentPrediction,
    truth_xy: &[[f64; 2]],
    truth_valid: &[bool],
    drivable: Option<&dyn DrivableArea>,
) -> (AgentScore, AgentScore) {
    let s1 = score_agent(&MetricInput::new(pred, truth_xy, truth_valid, 1, drivable));
    // With one mode (or none) K = 6 selects what K = 1 does.
    if pred.probabilities.len() <= 1 {
        return (s1, s1);
    }
    // The off-road counts are the top-1 mode's at every K: checked once.
    let mut s6 = score_agent(&MetricInput::new(pred, truth_xy, truth_valid, 6, None));
    s6.offroad = s1.offroad;
    (s1, s6)
}

/// Sums per-agent metrics at K = 1 and K = 6 over agents, scenes, runs and
/// shards; [`MetricsAccumulator::merge`] combines accumulators exactly (the
/// merged summary equals the summary of all agents added to one accumulator).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MetricsAccumulator {
    pub k1: KAccumulator,
    pub k6: KAccumulator,
    /// Mode diversity over all K modes, per prediction
    /// ([`MetricsAccumulator::add_diversity`]); empty (and left out of the
    /// JSON) where nobody added it, so older accumulators read and write as
    /// before.
    #[serde(default, skip_serializing_if = "MeanAccumulator::is_empty")]
    pub diversity_m: MeanAccumulator,
}

impl MetricsAccumulator {
    pub fn new() -> Self {
        Self::default()
    }

    /// Scores one scored agent at K = 1 and K = 6 and adds it.
    ///
    /// `truth_xy`: `[T, 2]`, `truth_valid`: `[T]`. Returns the two scores.
    pub fn add_agent(
        &mut self,
        pred: &AgentPrediction,
        truth_xy: &[[f64; 2]],
        truth_valid: &[bool],
        drivable: Option<&dyn DrivableArea>,
    ) -> (AgentScore, AgentScore) {
        let (s1, s6) = score_k1_k6(pred, truth_xy, truth_valid, drivable);
        self.add_scores(&s1, &s6);
        (s1, s6)
    }

    /// Like [`MetricsAccumulator::add_agent`], with the truth as states
    /// (`[T]`, validity from [`AgentState::valid`]).
    pub fn add_agent_states(
        &mut self,
        pred: &AgentPrediction,
        truth: &[AgentState],
        drivable: Option<&dyn DrivableArea>,
    ) -> (AgentScore, AgentScore) {
        let (xy, valid) = truth_from_states(truth);
        self.add_agent(pred, &xy, &valid, drivable)
    }

    /// Adds already computed K = 1 and K = 6 scores.
    pub fn add_scores(&mut self, k1: &AgentScore, k6: &AgentScore) {
        self.k1.add(k1);
        self.k6.add(k6);
    }

    /// Adds the mode diversity of one prediction ([`prediction_diversity`]).
    /// Separate from [`MetricsAccumulator::add_agent`], so that summaries
    /// recomputed from per-agent scores (which do not carry it) still equal
    /// the ones made while predicting.
    pub fn add_diversity(&mut self, pred: &AgentPrediction) {
        self.diversity_m.add(prediction_diversity(pred));
    }

    pub fn merge(&mut self, other: &MetricsAccumulator) {
        self.k1.merge(&other.k1);
        self.k6.merge(&other.k6);
        self.diversity_m.merge(&other.diversity_m);
    }

    pub fn summary(&self) -> MetricsSummary {
        MetricsSummary {
            k1: self.k1.summary(),
            k6: self.k6.summary(),
            diversity_m: self.diversity_m.mean(),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod diversity_tests {
    use super::*;

    fn pred(ends: &[[f64; 2]]) -> AgentPrediction {
        let k = ends.len();
        AgentPrediction {
            id: "a".into(),
            modes: ends.iter().map(|e| vec![[0.0, 0.0], *e]).collect(),
            scales_m: Vec::new(),
            probabilities: vec![1.0 / k as f64; k],
            goals: Vec::new(),
            waypoints: Vec::new(),
        }
    }

    #[test]
    fn diversity_is_the_mean_pairwise_endpoint_distance() {
        // A 3-4-5 triangle: (3 + 4 + 5) / 3.
        let d = mode_diversity(&[[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]]);
        assert_eq!(d.get(), Some(4.0));
        assert_eq!(mode_diversity(&[[1.0, 1.0]]).get(), None);
        assert_eq!(mode_diversity(&[[1.0, 1.0]; 6]).get(), Some(0.0));
        assert_eq!(
            prediction_diversity(&pred(&[[0.0, 0.0], [0.0, 2.0]])).get(),
            Some(2.0)
        );
    }

    #[test]
    fn one_mode_scores_alike_at_k1_and_k6() {
        let truth: Vec<[f64; 2]> = vec![[0.0, 0.0], [1.0, 0.5]];
        let valid = vec![true, true];
        let on_road = |p: [f64; 2]| p[0] < 0.5;
        for p in [
            pred(&[[3.0, 1.0]]),
            pred(&[]),
            pred(&[[1.0, 0.4], [2.0, 0.0]]),
        ] {
            let (s1, s6) = score_k1_k6(&p, &truth, &valid, Some(&on_road));
            let mut full = score_agent(&MetricInput::new(&p, &truth, &valid, 6, None));
            full.offroad = s1.offroad;
            assert_eq!(format!("{s6:?}"), format!("{full:?}"));
        }
    }

    #[test]
    fn diversity_merges_exactly_and_old_json_reads() {
        let preds = [
            pred(&[[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]]),
            pred(&[[1.0, 0.0], [1.0, 1.0]]),
            pred(&[[5.0, 5.0]]),
        ];
        let truth: Vec<[f64; 2]> = vec![[0.0, 0.0], [1.0, 0.0]];
        let valid = vec![true, true];
        let mut whole = MetricsAccumulator::new();
        let mut parts = [MetricsAccumulator::new(), MetricsAccumulator::new()];
        for (i, p) in preds.iter().enumerate() {
            whole.add_agent(p, &truth, &valid, None);
            whole.add_diversity(p);
            parts[i % 2].add_agent(p, &truth, &valid, None);
            parts[i % 2].add_diversity(p);
        }
        let mut merged = parts[0];
        merged.merge(&parts[1]);
        assert_eq!(merged.summary(), whole.summary());
        assert_eq!(whole.summary().diversity_m, Some(2.5));
        // Accumulators and summaries without diversity write and read as
        // before: no key, and an old JSON reads back.
        let mut plain = MetricsAccumulator::new();
        plain.add_agent(&preds[0], &truth, &valid, None);
        let json = serde_json::to_value(plain).unwrap();
        assert!(json.get("diversity_m").is_none());
        let summary = serde_json::to_value(plain.summary()).unwrap();
        assert!(summary.get("diversity_m").is_none());
        let back: MetricsAccumulator = serde_json::from_value(json).unwrap();
        assert_eq!(back, plain);
        let back: MetricsSummary = serde_json::from_value(summary).unwrap();
        assert_eq!(back, plain.summary());
        let with = serde_json::to_value(whole.summary()).unwrap();
        assert_eq!(with["diversity_m"], serde_json::json!(2.5));
    }

    #[test]
    fn final_error_along_path_splits_timing_from_route() {
        let close =
            |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9;
        // A left turn: 10 m east, then 10 m north; the last step masked.
        let truth = vec![
            [5.0, 0.0],
            [10.0, 0.0],
            [10.0, 5.0],
            [10.0, 10.0],
            [0.0, 0.0],
        ];
        let valid = vec![true, true, true, true, false];
        let at = |end: [f64; 2]| {
            let pred = vec![[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], end, [9.0, 9.0]];
            final_error_along_path(&pred, &truth, &valid, [0.0, 0.0]).unwrap()
        };
        // On the route, 3 m short, and 2 m ahead (the path extended north).
        assert!(close(at([10.0, 7.0]), [-3.0, 0.0]), "{:?}", at([10.0, 7.0]));
        assert!(
            close(at([10.0, 12.0]), [2.0, 0.0]),
            "{:?}",
            at([10.0, 12.0])
        );
        // It went straight on: 5 m off to the right of the northbound leg.
        assert!(
            close(at([15.0, 3.0]), [-7.0, -5.0]),
            "{:?}",
            at([15.0, 3.0])
        );
        // Left of the first leg, before the corner.
        assert!(close(at([4.0, 1.0]), [-16.0, 1.0]), "{:?}", at([4.0, 1.0]));
        // A truth that did not move: all of the error is off the path.
        let still = vec![[0.0, 0.0]; 2];
        let pred = vec![[0.0, 0.0], [3.0, 4.0]];
        let e = final_error_along_path(&pred, &still, &[true, true], [0.0, 0.0]).unwrap();
        assert!(close(e, [0.0, 5.0]), "{e:?}");
        assert!(final_error_along_path(&pred, &still, &[false, false], [0.0, 0.0]).is_none());
    }
}
