//! Scene -> tensors. Every agent gets its own frame (HiVT): origin at its
//! position at t = 0, x axis along its heading at t = 0. All geometry the
//! network sees is relative and expressed in such a frame, computed in `f64`
//! before the cast to `f32`, so that moving and rotating a whole scene leaves
//! the network's input unchanged.
//!
//! Scenes batch by concatenating their agents: neighbours and lanes are
//! gathered per agent into fixed slots (`M` neighbours, `Ml` lane vectors)
//! with padding masks, and neighbours never cross scene boundaries, so the
//! cost grows linearly with the number of agents at fixed density.

use std::collections::HashMap;

use candle_core::{Device, Result, Tensor};

use crate::config::{LaneFeatureConfig, LaneSelection, PredictorConfig};
use crate::nn::MASK_BIAS;
use crate::point_grid::PointGrid;
use crate::{AgentKind, AgentState, LaneType, PredictError, Scene, SignalState, T_OBS, T_PRED};

/// Positions and displacements enter the network in units of 10 m.
pub const POS_SCALE: f64 = 0.1;
/// Per-step own features: motion (2), position (2), heading cos/sin (2), speed (1).
pub const AGENT_STEP_FEATURES: usize = 7;
/// Per-step neighbour features: relative position (2), motion (2), relative
/// heading cos/sin (2), kind one-hot (7).
pub const NEIGHBOR_FEATURES: usize = 6 + AgentKind::ALL.len();
/// Global edge features: relative position (2), relative heading cos/sin (2).
pub const GLOBAL_FEATURES: usize = 4;
/// Lane vector features: midpoint (2), direction vector (2), width (1),
/// intersection flag (1). With the optional groups of
/// [`crate::config::LaneFeatureConfig`] the vector is longer, see
/// [`lane_feature_dim`].
pub const LANE_FEATURES: usize = 6;
/// Topology features of a lane vector (after the basic ones): lane type
/// one-hot in [`LaneType::index`] order (4), a drivable left / right neighbour
/// in the scene (2), drivable successors and predecessors in the scene / 3,
/// at most 1 (2), the lane's turn one-hot straight / left / right / U-turn
/// (4), whether some successor turns left (U-turns included) / goes straight
/// / turns right (3), the distance from the vector's end to the lane's end
/// / 50 m, at most 1 (1).
pub const LANE_TOPOLOGY_FEATURES: usize = 16;
/// Signal features of a lane vector (after the topology ones, if any): the
/// lane's signal one-hot red / yellow / green, all zero without a signal.
pub const LANE_SIGNAL_FEATURES: usize = 3;
/// Speed-limit features of a lane vector (after the signal ones, if any):
/// the limit / [`SPEED_LIMIT_SCALE_MPS`] (at most 2) and a flag that the
/// scene knows it, both zero where it does not.
pub const LANE_SPEED_FEATURES: usize = 2;
/// The speed limit that gives the feature 1, m/s (108 km/h).
const SPEED_LIMIT_SCALE_MPS: f64 = 30.0;
/// Distance to the lane's end at which its feature saturates, metres.
const LANE_END_SCALE_M: f64 = 50.0;

/// Values per lane vector under `cfg`: [`LANE_FEATURES`] plus the optional
/// topology, signal and speed-limit groups.
pub fn lane_feature_dim(cfg: &PredictorConfig) -> usize {
    LANE_FEATURES
        + if cfg.lane_features.topology {
            LANE_TOPOLOGY_FEATURES
        } else {
            0
        }
        + if cfg.lane_features.signals {
            LANE_SIGNAL_FEATURES
        } else {
            0
        }
        + if cfg.lane_features.speed_limits {
            LANE_SPEED_FEATURES
        } else {
            0
        }
}

/// How a lane turns overall: from the signed heading change along its centre
/// line (counter-clockwise positive): within 30 degrees straight, beyond 150
/// degrees a U-turn, else left or right.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LaneTurn {
    Straight,
    Left,
    Right,
    UTurn,
}

impl LaneTurn {
    /// The turn of a centre line `[P, 2]` (straight with fewer than 3 points).
    pub fn of_centerline(line: &[[f64; 2]]) -> LaneTurn {
        let headings: Vec<f64> = line
            .windows(2)
            .filter(|w| dist2(w[0], w[1]) > 1e-12)
            .map(|w| (w[1][1] - w[0][1]).atan2(w[1][0] - w[0][0]))
            .collect();
        let total_rad: f64 = headings
            .windows(2)
            .map(|h| {
                let d = h[1] - h[0];
                d.sin().atan2(d.cos())
            })
            .sum();
        let deg = total_rad.to_degrees();
        if deg.abs() <= 30.0 {
            LaneTurn::Straight
        } else if deg.abs() >= 150.0 {
            LaneTurn::UTurn
        } else if deg > 0.0 {
            LaneTurn::Left
        } else {
            LaneTurn::Right
        }
    }

    fn index(self) -> usize {
        match self {
            LaneTurn::Straight => 0,
            LaneTurn::Left => 1,
            LaneTurn::Right => 2,
            LaneTurn::UTurn => 3,
        }
    }
}
/// Static agent features: length, width (m / 10).
pub const SIZE_FEATURES: usize = 2;

/// An agent's frame: its pose at t = 0 in the world, with the sine and
/// cosine of its heading computed once (a scene's frames transform every
/// lane, neighbour and predicted point).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentFrame {
    x_m: f64,
    y_m: f64,
    heading_rad: f64,
    sin: f64,
    cos: f64,
}

impl AgentFrame {
    pub fn new(x_m: f64, y_m: f64, heading_rad: f64) -> Self {
        let (sin, cos) = heading_rad.sin_cos();
        Self {
            x_m,
            y_m,
            heading_rad,
            sin,
            cos,
        }
    }

    pub fn x_m(&self) -> f64 {
        self.x_m
    }

    pub fn y_m(&self) -> f64 {
        self.y_m
    }

    pub fn heading_rad(&self) -> f64 {
        self.heading_rad
    }

    /// A world point in this agent's frame.
    pub fn point_in_agent(&self, p: [f64; 2]) -> [f64; 2] {
        self.vector_in_agent([p[0] - self.x_m, p[1] - self.y_m])
    }

    /// A world vector (a displacement) in this agent's frame.
    pub fn vector_in_agent(&self, v: [f64; 2]) -> [f64; 2] {
        let (s, c) = (self.sin, self.cos);
        [c * v[0] + s * v[1], -s * v[0] + c * v[1]]
    }

    /// A point of this agent's frame in the world.
    pub fn world_from_agent(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = (self.sin, self.cos);
        [
            self.x_m + c * p[0] - s * p[1],
            self.y_m + s * p[0] + c * p[1],
        ]
    }

    /// Per-axis scales of this agent's frame as world-axis scales: the
    /// extent of the rotated scale box, `|R| s`.
    pub fn world_scale_from_agent(&self, s_agent: [f64; 2]) -> [f64; 2] {
        let (s, c) = (self.sin, self.cos);
        [
            c.abs() * s_agent[0] + s.abs() * s_agent[1],
            s.abs() * s_agent[0] + c.abs() * s_agent[1],
        ]
    }
}

/// One straight piece of a lane centre line, world frame.
#[derive(Debug, Clone, Copy)]
struct LaneVector {
    start: [f64; 2],
    end: [f64; 2],
    width_m: f64,
    intersection: bool,
    /// Index of its lane in the scene.
    lane: usize,
    /// Distance along the centre line from the piece's end to the lane's end, metres.
    to_lane_end_m: f64,
    /// The lane carries no vehicles ([`LaneType::is_pedestrian`]).
    pedestrian: bool,
    /// The lane is a pedestrian crossing (`LaneType::Crossing`).
    crossing: bool,
}

/// What the topology, signal and speed-limit features say of one lane of a
/// scene.
#[derive(Debug, Clone, Copy)]
struct LaneContext {
    lane_type: Option<LaneType>,
    left: bool,
    right: bool,
    successors: usize,
    predecessors: usize,
    turn: LaneTurn,
    /// Some successor turns left (or U), goes straight, turns right.
    leads: [bool; 3],
    signal: Option<SignalState>,
    speed_limit_mps: Option<f64>,
}

/// The [`LaneContext`] of the lanes of the scene that `wanted` names (all
/// when `None`), `[L]`, `None` for the others. Neighbours, successors and
/// predecessors count only where the scene holds them and they carry
/// vehicles.
fn lane_contexts(scene: &Scene, wanted: Option<&[bool]>) -> Vec<Option<LaneContext>> {
    use rayon::prelude::*;
    let by_id: HashMap<&str, usize> = scene
        .lanes
        .iter()
        .enumerate()
        .map(|(i, l)| (l.id.as_str(), i))
        .collect();
    let drivable = |id: &str| -> Option<usize> {
        by_id.get(id).copied().filter(|&j| {
            !scene.lanes[j]
                .lane_type
                .is_some_and(LaneType::is_pedestrian)
        })
    };
    scene
        .lanes
        .par_iter()
        .enumerate()
        .map(|(i, l)| {
            if wanted.is_some_and(|w| !w.get(i).copied().unwrap_or(false)) {
                return None;
            }
            let succ: Vec<usize> = l.successors.iter().filter_map(|id| drivable(id)).collect();
            let mut leads = [false; 3];
            for &j in &succ {
                match LaneTurn::of_centerline(&scene.lanes[j].centerline) {
                    LaneTurn::Left | LaneTurn::UTurn => leads[0] = true,
                    LaneTurn::Straight => leads[1] = true,
                    LaneTurn::Right => leads[2] = true,
                }
            }
            Some(LaneContext {
                lane_type: l.lane_type,
                left: l.left_neighbor.as_deref().and_then(drivable).is_some(),
                right: l.right_neighbor.as_deref().and_then(drivable).is_some(),
                successors: succ.len(),
                predecessors: l.predecessors.iter().filter_map(|id| drivable(id)).count(),
                turn: LaneTurn::of_centerline(&l.centerline),
                leads,
                // A crossing's light is the pedestrians': harvested map
                // archives do not hold it, so the closed loop does not show it.
                signal: l.signal.filter(|_| l.lane_type != Some(LaneType::Crossing)),
                speed_limit_mps: l.speed_limit_mps.filter(|v| v.is_finite() && *v >= 0.0),
            })
        })
        .collect()
}

/// Appends the optional lane features of vector `l` (topology, signals,
/// then the speed limit), as `cfg` asks for them, to `f`: `[lane_feature_dim(cfg) -
/// LANE_FEATURES]`.
fn lane_extra_features(
    cfg: &PredictorConfig,
    l: &LaneVector,
    ctx: &LaneContext,
    f: &mut impl Extend<f64>,
) {
    let flag = |b: bool| if b { 1.0 } else { 0.0 };
    if cfg.lane_features.topology {
        let mut ty = [0.0; LaneType::ONE_HOT];
        if let Some(t) = ctx.lane_type {
            ty[t.index()] = 1.0;
        }
        f.extend(ty);
        f.extend([
            flag(ctx.left),
            flag(ctx.right),
            (ctx.successors as f64 / 3.0).min(1.0),
            (ctx.predecessors as f64 / 3.0).min(1.0),
        ]);
        let mut turn = [0.0; 4];
        turn[ctx.turn.index()] = 1.0;
        f.extend(turn);
        f.extend(ctx.leads.iter().map(|b| flag(*b)));
        f.extend([(l.to_lane_end_m / LANE_END_SCALE_M).clamp(0.0, 1.0)]);
    }
    if cfg.lane_features.signals {
        let mut sig = [0.0; 3];
        match ctx.signal {
            Some(SignalState::Red) => sig[0] = 1.0,
            Some(SignalState::Yellow) => sig[1] = 1.0,
            Some(SignalState::Green) => sig[2] = 1.0,
            None => {}
        }
        f.extend(sig);
    }
    if cfg.lane_features.speed_limits {
        f.extend(match ctx.speed_limit_mps {
            Some(v) => [(v / SPEED_LIMIT_SCALE_MPS).min(2.0), 1.0],
            None => [0.0, 0.0],
        });
    }
}

/// The network's input for a batch of scenes (`A` agents over all scenes,
/// `T = T_OBS`; `M` and `Ml` the most neighbours and lane vectors any agent
/// of the batch has within r, at most `max_neighbors` and
/// `max_lane_segments`).
#[derive(Debug, Clone)]
pub struct FeatureBatch {
    /// `[A]` frame of each agent.
    pub frames: Vec<AgentFrame>,
    /// `[A]` (scene index, agent index within the scene).
    pub agent_ids: Vec<(usize, usize)>,
    /// `[S]` number of agents per scene.
    pub agents_per_scene: Vec<usize>,
    /// `[A, T, 7]` own features per step (zero where invalid).
    pub agent_steps: Tensor,
    /// `[A, 1, 1, T + 1]` additive key mask of the temporal transformer (the
    /// last key, the class token, is always allowed).
    pub step_bias: Tensor,
    /// `[A]` u32 kind index.
    pub kind: Tensor,
    /// `[A, 2]` length and width / 10.
    pub size: Tensor,
    /// `[A * T, M, 13]` neighbour features per agent and step.
    pub nbr_feat: Tensor,
    /// `[A * T, 1, 1, M]` additive key mask (neighbour valid and within r).
    pub nbr_bias: Tensor,
    /// `[A * T, 1, 1]` 1 where at least one neighbour is valid.
    pub nbr_any: Tensor,
    /// `[A * M]` u32 batch index of each neighbour slot (0 for empty slots).
    pub nbr_index: Tensor,
    /// `[A, M, 4]` neighbour pose at t = 0 relative to the agent.
    pub glob_feat: Tensor,
    /// `[A, 1, 1, M]` additive key mask at t = 0.
    pub glob_bias: Tensor,
    /// `[A, 1, 1]` 1 where at least one neighbour exists at t = 0.
    pub glob_any: Tensor,
    /// `[A, Ml, F]` lane vectors within r, ranked by the config's
    /// [`LaneSelection`] (`F` = [`lane_feature_dim`], 6 without the optional
    /// groups).
    pub lane_feat: Tensor,
    /// `[A, 1, 1, Ml]` additive key mask.
    pub lane_bias: Tensor,
    /// `[A, 1, 1]` 1 where at least one lane vector is near.
    pub lane_any: Tensor,
    /// `[A, T, 2]` observed positions in the agent's frame, metres.
    pub history_m: Tensor,
    /// `[A, T]` 1 where observed.
    pub history_valid: Tensor,
}

impl FeatureBatch {
    /// Number of agents over all scenes.
    pub fn num_agents(&self) -> usize {
        self.frames.len()
    }
}

fn bias_of(valid: bool) -> f32 {
    if valid {
        0.0
    } else {
        MASK_BIAS as f32
    }
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

impl LaneVector {
    fn midpoint(&self) -> [f64; 2] {
        [
            (self.start[0] + self.end[0]) * 0.5,
            (self.start[1] + self.end[1]) * 0.5,
        ]
    }
}

/// A scene's lane vectors with a grid over their midpoints, so that each
/// agent's lane search visits the cells within its radius, not every vector.
struct IndexedLanes {
    vectors: Vec<LaneVector>,
    grid: PointGrid,
}

impl IndexedLanes {
    fn new(scene: &Scene, cfg: &PredictorConfig) -> Self {
        let vectors = lane_vectors(scene, cfg.lane_segment_m);
        let grid = PointGrid::new(vectors.iter().map(LaneVector::midpoint), cfg.local_radius_m);
        IndexedLanes { vectors, grid }
    }
}

/// Lane centre lines cut into vectors at most `max_len_m` long, lane by
/// lane in scene order (the lanes side by side on the compute threads).
fn lane_vectors(scene: &Scene, max_len_m: f64) -> Vec<LaneVector> {
    use rayon::prelude::*;
    let per_lane: Vec<Vec<LaneVector>> = scene
        .lanes
        .par_iter()
        .enumerate()
        .map(|(lane_index, lane)| cut_lane(lane, lane_index, max_len_m))
        .collect();
    per_lane.concat()
}

/// The vectors of one lane (scene index `lane_index`), start to end.
fn cut_lane(lane: &crate::SceneLane, lane_index: usize, max_len_m: f64) -> Vec<LaneVector> {
    let mut out = Vec::new();
    let total_m: f64 = lane
        .centerline
        .windows(2)
        .map(|w| dist2(w[0], w[1]).sqrt())
        .filter(|l| l.is_finite())
        .sum();
    let mut along_m = 0.0;
    for w in lane.centerline.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = dist2(a, b).sqrt();
        if !len.is_finite() || len <= 1e-6 {
            along_m += if len.is_finite() { len } else { 0.0 };
            continue;
        }
        // The tolerance keeps the cut count stable under rigid transforms of
        // the scene (a 400 m lane must not become 81 pieces of 4.94 m).
        let pieces = (len / max_len_m - 1e-6).ceil().max(1.0) as usize;
        for p in 0..pieces {
            let f0 = p as f64 / pieces as f64;
            let f1 = (p + 1) as f64 / pieces as f64;
            let lerp = |f: f64| [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])];
            out.push(LaneVector {
                start: lerp(f0),
                end: lerp(f1),
                width_m: lane.width_m,
                intersection: lane.is_intersection,
                lane: lane_index,
                to_lane_end_m: (total_m - (along_m + f1 * len)).max(0.0),
                pedestrian: lane.lane_type.is_some_and(LaneType::is_pedestrian),
                crossing: lane.lane_type == Some(LaneType::Crossing),
            });
        }
        along_m += len;
    }
    out
}

/// Indices of the other agents of `scene` within r of `p0` at t = 0, the
/// nearest first (ties by index), at most `cfg.max_neighbors`; an agent that
/// is not a pedestrian keeps pedestrians only within
/// `cfg.pedestrian_neighbor_radius_m`.
fn neighbours_near(
    cfg: &PredictorConfig,
    scene: &Scene,
    on_roadway: &[bool],
    ai: usize,
    p0: [f64; 2],
    r2: f64,
) -> Vec<usize> {
    // A vehicle's pedestrians count only within their own radius, and with
    // `pedestrian_neighbors_on_roadway` only where they are on the roadway.
    let vehicle = scene.agents[ai].kind != AgentKind::Pedestrian;
    let ped_r2 = match cfg.pedestrian_neighbor_radius_m {
        Some(r) if vehicle => (r * r).min(r2),
        _ => r2,
    };
    let roadway_only = vehicle && cfg.pedestrian_neighbors_on_roadway;
    let mut cands: Vec<(f64, usize)> = scene
        .agents
        .iter()
        .enumerate()
        .filter(|(j, _)| *j != ai)
        .filter(|(j, other)| {
            !roadway_only
                || other.kind != AgentKind::Pedestrian
                || on_roadway.get(*j).copied().unwrap_or(false)
        })
        .filter_map(|(j, other)| {
            let s = other.current()?;
            let d2 = dist2(p0, [s.x_m, s.y_m]);
            let reach2 = if other.kind == AgentKind::Pedestrian {
                ped_r2
            } else {
                r2
            };
            (d2 <= reach2).then_some((d2, j))
        })
        .collect();
    cands.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    cands.truncate(cfg.max_neighbors);
    cands.into_iter().map(|(_, j)| j).collect()
}

/// `[agents]` whether each pedestrian of `scene` stands on the roadway at
/// t = 0: within half its width of a crossing's or a vehicle lane's vector
/// (false for every other agent, and for all without
/// `cfg.pedestrian_neighbors_on_roadway`).
fn pedestrians_on_roadway(cfg: &PredictorConfig, scene: &Scene, lanes: &IndexedLanes) -> Vec<bool> {
    if !cfg.pedestrian_neighbors_on_roadway {
        return vec![false; scene.agents.len()];
    }
    // A point within w / 2 of a vector lies within w / 2 plus half the
    // vector's length of its midpoint.
    let reach_m = cfg.lane_segment_m / 2.0 + ROADWAY_SEARCH_HALF_WIDTH_M;
    scene
        .agents
        .iter()
        .map(|a| {
            let Some(s) = a.current().filter(|_| a.kind == AgentKind::Pedestrian) else {
                return false;
            };
            let p = [s.x_m, s.y_m];
            lanes
                .grid
                .candidates(p, reach_m)
                .into_iter()
                .filter_map(|li| lanes.vectors.get(li))
                .filter(|l| l.crossing || !l.pedestrian)
                .any(|l| {
                    crate::geometry::closest_on_polyline(p, &[l.start, l.end])
                        .is_some_and(|(q, _, _)| dist2(p, q) <= (l.width_m / 2.0).powi(2))
                })
        })
        .collect()
}

/// Half the widest lane [`pedestrians_on_roadway`] looks for, metres.
const ROADWAY_SEARCH_HALF_WIDTH_M: f64 = 10.0;

/// Whether agents attend to lane vector `l` under `cfg`: a crossing with
/// `lanes_keep_crossings`, a sidewalk or walking area without
/// `lanes_drivable_only`, any other lane always.
fn lane_kept(cfg: &PredictorConfig, l: &LaneVector) -> bool {
    if l.crossing {
        cfg.lanes_keep_crossings
    } else {
        !(l.pedestrian && cfg.lanes_drivable_only)
    }
}

/// Indices of the lane vectors whose midpoints lie within r of `p0` and that
/// `cfg` keeps ([`lane_kept`]), nearest to `focus` first (ties by index), at
/// most `cfg.max_lane_segments`.
fn lanes_ranked(
    cfg: &PredictorConfig,
    lanes: &IndexedLanes,
    p0: [f64; 2],
    focus: [f64; 2],
    r2: f64,
) -> Vec<usize> {
    // The full sort below makes the result independent of the order in
    // which the grid hands out its candidates.
    let mut lc: Vec<(f64, usize)> = lanes
        .grid
        .candidates(p0, r2.sqrt())
        .into_iter()
        .filter_map(|li| Some((li, lanes.vectors.get(li)?)))
        .filter(|(_, l)| lane_kept(cfg, l))
        .filter_map(|(li, l)| {
            let m = l.midpoint();
            (dist2(p0, m) <= r2).then_some((dist2(focus, m), li))
        })
        .collect();
    // A total order (indices differ), so selecting the first few, then
    // sorting only them, equals sorting all.
    let order = |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    if lc.len() > cfg.max_lane_segments {
        lc.select_nth_unstable_by(cfg.max_lane_segments, order);
        lc.truncate(cfg.max_lane_segments);
    }
    lc.sort_by(order);
    lc.into_iter().map(|(_, li)| li).collect()
}

/// The lane vectors agent `s` (its state at t = 0, frame `fr`) attends to,
/// as `cfg.lane_selection` ranks them.
fn lanes_for_agent(
    cfg: &PredictorConfig,
    lanes: &IndexedLanes,
    fr: AgentFrame,
    s: &AgentState,
    r2: f64,
) -> Vec<usize> {
    let p0 = [fr.x_m, fr.y_m];
    match cfg.lane_selection {
        LaneSelection::Nearest => lanes_ranked(cfg, lanes, p0, p0, r2),
        LaneSelection::Ahead {
            lead_s,
            min_lead_m,
            max_lead_m,
        } => {
            let speed = if s.speed_mps.is_finite() {
                s.speed_mps.max(0.0)
            } else {
                0.0
            };
            let lead_m = (lead_s * speed).clamp(min_lead_m, max_lead_m);
            let focus = fr.world_from_agent([lead_m, 0.0]);
            lanes_ranked(cfg, lanes, p0, focus, r2)
        }
    }
}

/// Appends the features `[lane_feature_dim(cfg)]` of lane vector `l` seen
/// by the agent of frame `fr` to `f`: midpoint, direction (both agent
/// frame, units of 10 m; the direction doubled), width (doubled, 10 m),
/// intersection flag, then the optional groups (`contexts`: the scene's
/// [`LaneContext`]s, empty without them).
fn lane_row(
    cfg: &PredictorConfig,
    fr: AgentFrame,
    l: &LaneVector,
    contexts: &[Option<LaneContext>],
    f: &mut impl Extend<f64>,
) {
    let pm = fr.point_in_agent(l.midpoint());
    let v = fr.vector_in_agent([l.end[0] - l.start[0], l.end[1] - l.start[1]]);
    f.extend([
        pm[0] * POS_SCALE,
        pm[1] * POS_SCALE,
        v[0] * 2.0 * POS_SCALE,
        v[1] * 2.0 * POS_SCALE,
        l.width_m * 2.0 * POS_SCALE,
        if l.intersection { 1.0 } else { 0.0 },
    ]);
    if let Some(ctx) = contexts.get(l.lane).and_then(Option::as_ref) {
        lane_extra_features(cfg, l, ctx, f);
    }
}

/// Writes the f64 values it is extended with, as f32, into a slice from its
/// start (a lane row straight into the batch's feature buffer).
struct F32Writer<'a> {
    out: &'a mut [f32],
    at: usize,
}

impl Extend<f64> for F32Writer<'_> {
    fn extend<I: IntoIterator<Item = f64>>(&mut self, values: I) {
        for x in values {
            if let Some(o) = self.out.get_mut(self.at) {
                *o = x as f32;
            }
            self.at += 1;
        }
    }
}

/// Per agent of `scene` with a state at t = 0 (scene order), the feature
/// rows `[Ml_i, lane_feature_dim(cfg)]` of the lane vectors it attends to
/// under `cfg`, in slot order, as the network sees them (before the cast to
/// `f32`): to compare the inputs of two sources of one scene (a harvested
/// archive and the closed loop's lanes) without building tensors.
pub fn kept_lane_features(cfg: &PredictorConfig, scene: &Scene) -> Vec<Vec<Vec<f64>>> {
    let contexts = if cfg.lane_features == LaneFeatureConfig::default() {
        Vec::new()
    } else {
        lane_contexts(scene, None)
    };
    map_kept_lanes(cfg, scene, |fr, lane| {
        let mut row = Vec::new();
        lane_row(cfg, fr, lane, &contexts, &mut row);
        row
    })
}

/// Per agent of `scene` with a state at t = 0 (scene order), the midpoints
/// (agent frame, metres; `[Ml_i, 2]`) of the lane vectors it attends to under
/// `cfg` (see [`PredictorConfig::lane_selection`]), in slot order: for
/// diagnostics of how much road a config shows the model.
pub fn kept_lane_midpoints(cfg: &PredictorConfig, scene: &Scene) -> Vec<Vec<[f64; 2]>> {
    map_kept_lanes(cfg, scene, |fr, lane| fr.point_in_agent(lane.midpoint()))
}

/// `f(agent frame, lane vector)` over the lane vectors each agent of `scene`
/// with a state at t = 0 attends to under `cfg`, in slot order.
fn map_kept_lanes<T>(
    cfg: &PredictorConfig,
    scene: &Scene,
    f: impl Fn(AgentFrame, &LaneVector) -> T,
) -> Vec<Vec<T>> {
    let lanes = IndexedLanes::new(scene, cfg);
    let r2 = cfg.local_radius_m * cfg.local_radius_m;
    scene
        .agents
        .iter()
        .filter_map(|a| a.current())
        .map(|s| {
            let fr = AgentFrame::new(s.x_m, s.y_m, s.heading_rad);
            lanes_for_agent(cfg, &lanes, fr, s, r2)
                .into_iter()
                .filter_map(|li| lanes.vectors.get(li).map(|l| f(fr, l)))
                .collect()
        })
        .collect()
}

/// Per agent of `scene` with a state at t = 0 (scene order), how many lane
/// vectors it attends to under `cfg` (see [`kept_lane_midpoints`]).
pub fn lane_vectors_per_agent(cfg: &PredictorConfig, scene: &Scene) -> Vec<usize> {
    kept_lane_midpoints(cfg, scene)
        .iter()
        .map(Vec::len)
        .collect()
}

/// The kind and size (length, width, metres) the network sees of `agent`:
/// as given, or with [`PredictorConfig::canonical_agent_attributes`] as an
/// Argoverse 2 archive holds them (its object type, which has no trucks,
/// and that type's default size), what a harvested training window shows.
fn agent_attributes(cfg: &PredictorConfig, agent: &crate::SceneAgent) -> (AgentKind, f64, f64) {
    if !cfg.canonical_agent_attributes {
        return (agent.kind, agent.length_m, agent.width_m);
    }
    use crate::dataset::convert::{
        agent_kind_from_object_type, default_size_m, object_type_from_agent_kind,
    };
    let t = object_type_from_agent_kind(agent.kind);
    let (length_m, width_m) = default_size_m(t);
    (agent_kind_from_object_type(t), length_m, width_m)
}

/// Checks the scene's shape: `T_OBS` states per agent, valid at t = 0.
pub fn check_scene(scene: &Scene) -> std::result::Result<(), PredictError> {
    for a in &scene.agents {
        if a.history.len() != T_OBS {
            return Err(PredictError::BadAgent {
                agent: a.id.clone(),
                reason: format!("history has {} states, expected {T_OBS}", a.history.len()),
            });
        }
        if a.current().is_none() {
            return Err(PredictError::BadAgent {
                agent: a.id.clone(),
                reason: "no valid state at t = 0".into(),
            });
        }
    }
    Ok(())
}

/// The frame of every agent of the scenes, in batch order.
pub fn frames_of(scenes: &[&Scene]) -> std::result::Result<Vec<AgentFrame>, PredictError> {
    let mut frames = Vec::new();
    for scene in scenes {
        check_scene(scene)?;
        for a in &scene.agents {
            let Some(s) = a.current() else {
                return Err(PredictError::BadAgent {
                    agent: a.id.clone(),
                    reason: "no valid state at t = 0".into(),
                });
            };
            frames.push(AgentFrame::new(s.x_m, s.y_m, s.heading_rad));
        }
    }
    Ok(frames)
}

/// Builds the network's input for a batch of scenes.
pub fn build_features(
    cfg: &PredictorConfig,
    scenes: &[&Scene],
    dev: &Device,
) -> std::result::Result<FeatureBatch, PredictError> {
    let frames = frames_of(scenes)?;
    build_with_frames(cfg, scenes, frames, dev).map_err(|e| PredictError::Model(e.to_string()))
}

/// One agent's rows of every buffer of a [`FeatureBatch`] (per-agent
/// strides: `agent_steps` `[T_obs * 7]`, `nbr_feat` `[T_obs * M * F]`,
/// `lane_feat` `[Ml * lane_dim]`, ...).
struct AgentRows<'a> {
    agent_steps: &'a mut [f32],
    step_bias: &'a mut [f32],
    kind: &'a mut u32,
    size: &'a mut [f32],
    nbr_feat: &'a mut [f32],
    nbr_bias: &'a mut [f32],
    nbr_any: &'a mut [f32],
    nbr_index: &'a mut [u32],
    glob_feat: &'a mut [f32],
    glob_bias: &'a mut [f32],
    glob_any: &'a mut f32,
    lane_feat: &'a mut [f32],
    lane_bias: &'a mut [f32],
    lane_any: &'a mut f32,
    history_m: &'a mut [f32],
    history_valid: &'a mut [f32],
}

/// The batch's neighbour slots `m` and the width of a lane row.
#[derive(Clone, Copy)]
struct Slots {
    m: usize,
    lane_dim: usize,
}

/// Agent `ai` of `scene`, whose agents start at batch index `base`, with
/// what the search found for it (`near`: neighbours, lane vectors).
struct AgentAt<'a> {
    scene: &'a Scene,
    base: usize,
    ai: usize,
    frames: &'a [AgentFrame],
    near: &'a (Vec<usize>, Vec<usize>),
    lanes: &'a [LaneVector],
    contexts: &'a [Option<LaneContext>],
}

/// Writes one agent's features into its rows (slots it does not fill keep
/// their zero features and masked biases).
fn fill_agent(cfg: &PredictorConfig, r2: f64, slots: Slots, at: &AgentAt<'_>, out: AgentRows<'_>) {
    let t_obs = T_OBS;
    let Slots { m, lane_dim } = slots;
    let n_kinds = AgentKind::ALL.len();
    let pos = |s: &AgentState| [s.x_m, s.y_m];
    let agent = &at.scene.agents[at.ai];
    let fr = at.frames[at.base + at.ai];
    let (agent_kind, length_m, width_m) = agent_attributes(cfg, agent);
    *out.kind = agent_kind.index() as u32;
    out.size[0] = (length_m * POS_SCALE) as f32;
    out.size[1] = (width_m * POS_SCALE) as f32;

    // Own steps.
    for t in 0..t_obs {
        let s = agent.history[t];
        let o = t * AGENT_STEP_FEATURES;
        out.step_bias[t] = bias_of(s.valid);
        if !s.valid {
            continue;
        }
        let p = fr.point_in_agent(pos(&s));
        out.history_m[t * 2] = p[0] as f32;
        out.history_m[t * 2 + 1] = p[1] as f32;
        out.history_valid[t] = 1.0;
        let motion = match t.checked_sub(1).map(|tp| agent.history[tp]) {
            Some(prev) if prev.valid => fr.vector_in_agent([s.x_m - prev.x_m, s.y_m - prev.y_m]),
            _ => [0.0, 0.0],
        };
        let dh = s.heading_rad - fr.heading_rad;
        let f = [
            motion[0] / (10.0 * crate::DT_S),
            motion[1] / (10.0 * crate::DT_S),
            p[0] * POS_SCALE,
            p[1] * POS_SCALE,
            dh.cos(),
            dh.sin(),
            s.speed_mps * POS_SCALE,
        ];
        for (k, v) in f.iter().enumerate() {
            out.agent_steps[o + k] = *v as f32;
        }
    }

    // Neighbours: the nearest within r at t = 0.
    let (cands, lc) = at.near;
    if !cands.is_empty() {
        *out.glob_any = 1.0;
    }
    for (slot, &j) in cands.iter().enumerate() {
        let other = &at.scene.agents[j];
        out.nbr_index[slot] = (at.base + j) as u32;
        let oframe = at.frames[at.base + j];
        let rel = fr.point_in_agent([oframe.x_m, oframe.y_m]);
        let dh = oframe.heading_rad - fr.heading_rad;
        let g = [rel[0] * POS_SCALE, rel[1] * POS_SCALE, dh.cos(), dh.sin()];
        let go = slot * GLOBAL_FEATURES;
        for (k, v) in g.iter().enumerate() {
            out.glob_feat[go + k] = *v as f32;
        }
        out.glob_bias[slot] = 0.0;
        for t in 0..t_obs {
            let si_ = agent.history[t];
            let sj = other.history[t];
            if !(si_.valid && sj.valid) || dist2(pos(&si_), pos(&sj)) > r2 {
                continue;
            }
            let rel = fr.vector_in_agent([sj.x_m - si_.x_m, sj.y_m - si_.y_m]);
            let motion = match t.checked_sub(1).map(|tp| other.history[tp]) {
                Some(prev) if prev.valid => {
                    fr.vector_in_agent([sj.x_m - prev.x_m, sj.y_m - prev.y_m])
                }
                _ => [0.0, 0.0],
            };
            let dh = sj.heading_rad - fr.heading_rad;
            let o = (t * m + slot) * NEIGHBOR_FEATURES;
            let f = [
                rel[0] * POS_SCALE,
                rel[1] * POS_SCALE,
                motion[0] / (10.0 * crate::DT_S),
                motion[1] / (10.0 * crate::DT_S),
                dh.cos(),
                dh.sin(),
            ];
            for (k, v) in f.iter().enumerate() {
                out.nbr_feat[o + k] = *v as f32;
            }
            let other_kind = agent_attributes(cfg, other).0;
            out.nbr_feat[o + 6 + other_kind.index().min(n_kinds - 1)] = 1.0;
            out.nbr_bias[t * m + slot] = 0.0;
            out.nbr_any[t] = 1.0;
        }
    }

    // Lane vectors: midpoints within r, as the config ranks them.
    if !lc.is_empty() {
        *out.lane_any = 1.0;
    }
    for (slot, &li) in lc.iter().enumerate() {
        let o = slot * lane_dim;
        let mut row = F32Writer {
            out: &mut out.lane_feat[o..o + lane_dim],
            at: 0,
        };
        lane_row(cfg, fr, &at.lanes[li], at.contexts, &mut row);
        out.lane_bias[slot] = 0.0;
    }
}

fn build_with_frames(
    cfg: &PredictorConfig,
    scenes: &[&Scene],
    frames: Vec<AgentFrame>,
    dev: &Device,
) -> Result<FeatureBatch> {
    let t_obs = T_OBS;
    let r2 = cfg.local_radius_m * cfg.local_radius_m;
    let n_total = frames.len();
    // Per scene its lane vectors, per agent its neighbours and lane vectors
    // within r. The slot counts M and Ml are the most any agent of the batch
    // has (at most the config's caps): slots no agent fills cost work and
    // change nothing (they are masked).
    let mut lanes_of = Vec::with_capacity(scenes.len());
    let mut contexts_of = Vec::with_capacity(scenes.len());
    let mut near = Vec::with_capacity(n_total);
    let mut base = 0usize;
    for scene in scenes {
        use rayon::prelude::*;
        let lanes = IndexedLanes::new(scene, cfg);
        let on_roadway = pedestrians_on_roadway(cfg, scene, &lanes);
        // Agent by agent, side by side on the compute threads, in order.
        let found: Vec<(Vec<usize>, Vec<usize>)> = scene
            .agents
            .par_iter()
            .enumerate()
            .map(|(ai, agent)| {
                let fr = frames[base + ai];
                let p0 = [fr.x_m, fr.y_m];
                let nb = neighbours_near(cfg, scene, &on_roadway, ai, p0, r2);
                let ln = match agent.current() {
                    Some(s) => lanes_for_agent(cfg, &lanes, fr, s, r2),
                    None => Vec::new(),
                };
                (nb, ln)
            })
            .collect();
        contexts_of.push(if cfg.lane_features == LaneFeatureConfig::default() {
            Vec::new()
        } else {
            // Only the lanes some agent attends to.
            let mut used = vec![false; scene.lanes.len()];
            for &v in found.iter().flat_map(|(_, ln)| ln) {
                if let Some(u) = lanes.vectors.get(v).and_then(|l| used.get_mut(l.lane)) {
                    *u = true;
                }
            }
            lane_contexts(scene, Some(&used))
        });
        near.extend(found);
        base += scene.agents.len();
        lanes_of.push(lanes.vectors);
    }
    let lane_dim = lane_feature_dim(cfg);
    let most = |len: fn(&(Vec<usize>, Vec<usize>)) -> usize| {
        near.iter().map(len).max().unwrap_or(0).max(1)
    };
    let (m, ml) = (most(|n| n.0.len()), most(|n| n.1.len()));

    let mut agent_steps = vec![0f32; n_total * t_obs * AGENT_STEP_FEATURES];
    let mut step_bias = vec![0f32; n_total * (t_obs + 1)];
    let mut kind = vec![0u32; n_total];
    let mut size = vec![0f32; n_total * SIZE_FEATURES];
    let mut nbr_feat = vec![0f32; n_total * t_obs * m * NEIGHBOR_FEATURES];
    let mut nbr_bias = vec![MASK_BIAS as f32; n_total * t_obs * m];
    let mut nbr_any = vec![0f32; n_total * t_obs];
    let mut nbr_index = vec![0u32; n_total * m];
    let mut glob_feat = vec![0f32; n_total * m * GLOBAL_FEATURES];
    let mut glob_bias = vec![MASK_BIAS as f32; n_total * m];
    let mut glob_any = vec![0f32; n_total];
    let mut lane_feat = vec![0f32; n_total * ml * lane_dim];
    let mut lane_bias = vec![MASK_BIAS as f32; n_total * ml];
    let mut lane_any = vec![0f32; n_total];
    let mut history_m = vec![0f32; n_total * t_obs * 2];
    let mut history_valid = vec![0f32; n_total * t_obs];
    let mut agent_ids = Vec::with_capacity(n_total);
    let mut agents_per_scene = Vec::with_capacity(scenes.len());
    // The batch index of its scene's first agent, per agent.
    let mut first_of = Vec::with_capacity(n_total);
    let mut base = 0usize;
    for (si, scene) in scenes.iter().enumerate() {
        let n = scene.agents.len();
        agents_per_scene.push(n);
        for ai in 0..n {
            agent_ids.push((si, ai));
            first_of.push(base);
        }
        base += n;
    }
    {
        use rayon::prelude::*;
        let mut steps = agent_steps.chunks_mut(t_obs * AGENT_STEP_FEATURES);
        let mut sbias = step_bias.chunks_mut(t_obs + 1);
        let mut kinds = kind.iter_mut();
        let mut sizes = size.chunks_mut(SIZE_FEATURES);
        let mut nf = nbr_feat.chunks_mut(t_obs * m * NEIGHBOR_FEATURES);
        let mut nb = nbr_bias.chunks_mut(t_obs * m);
        let mut na = nbr_any.chunks_mut(t_obs);
        let mut ni = nbr_index.chunks_mut(m);
        let mut gf = glob_feat.chunks_mut(m * GLOBAL_FEATURES);
        let mut gb = glob_bias.chunks_mut(m);
        let mut ga = glob_any.iter_mut();
        let mut lf = lane_feat.chunks_mut(ml * lane_dim);
        let mut lb = lane_bias.chunks_mut(ml);
        let mut la = lane_any.iter_mut();
        let mut hm = history_m.chunks_mut(t_obs * 2);
        let mut hv = history_valid.chunks_mut(t_obs);
        let rows: Vec<AgentRows<'_>> = (0..n_total)
            .map_while(|_| {
                Some(AgentRows {
                    agent_steps: steps.next()?,
                    step_bias: sbias.next()?,
                    kind: kinds.next()?,
                    size: sizes.next()?,
                    nbr_feat: nf.next()?,
                    nbr_bias: nb.next()?,
                    nbr_any: na.next()?,
                    nbr_index: ni.next()?,
                    glob_feat: gf.next()?,
                    glob_bias: gb.next()?,
                    glob_any: ga.next()?,
                    lane_feat: lf.next()?,
                    lane_bias: lb.next()?,
                    lane_any: la.next()?,
                    history_m: hm.next()?,
                    history_valid: hv.next()?,
                })
            })
            .collect();
        // Agent by agent, side by side on the compute threads: each writes
        // only its own rows.
        rows.into_par_iter().enumerate().for_each(|(gi, rows)| {
            let ((si, ai), base) = (agent_ids[gi], first_of[gi]);
            let slots = Slots { m, lane_dim };
            let at = AgentAt {
                scene: scenes[si],
                base,
                ai,
                frames: &frames,
                near: &near[gi],
                lanes: &lanes_of[si],
                contexts: &contexts_of[si],
            };
            fill_agent(cfg, r2, slots, &at, rows);
        });
    }

    let a = n_total;
    Ok(FeatureBatch {
        frames,
        agent_ids,
        agents_per_scene,
        agent_steps: Tensor::from_vec(agent_steps, (a, t_obs, AGENT_STEP_FEATURES), dev)?,
        step_bias: Tensor::from_vec(step_bias, (a, 1, 1, t_obs + 1), dev)?,
        kind: Tensor::from_vec(kind, a, dev)?,
        size: Tensor::from_vec(size, (a, SIZE_FEATURES), dev)?,
        nbr_feat: Tensor::from_vec(nbr_feat, (a * t_obs, m, NEIGHBOR_FEATURES), dev)?,
        nbr_bias: Tensor::from_vec(nbr_bias, (a * t_obs, 1, 1, m), dev)?,
        nbr_any: Tensor::from_vec(nbr_any, (a * t_obs, 1, 1), dev)?,
        nbr_index: Tensor::from_vec(nbr_index, a * m, dev)?,
        glob_feat: Tensor::from_vec(glob_feat, (a, m, GLOBAL_FEATURES), dev)?,
        glob_bias: Tensor::from_vec(glob_bias, (a, 1, 1, m), dev)?,
        glob_any: Tensor::from_vec(glob_any, (a, 1, 1), dev)?,
        lane_feat: Tensor::from_vec(lane_feat, (a, ml, lane_dim), dev)?,
        lane_bias: Tensor::from_vec(lane_bias, (a, 1, 1, ml), dev)?,
        lane_any: Tensor::from_vec(lane_any, (a, 1, 1), dev)?,
        history_m: Tensor::from_vec(history_m, (a, t_obs, 2), dev)?,
        history_valid: Tensor::from_vec(history_valid, (a, t_obs), dev)?,
    })
}

/// Ground truth for a batch, in each agent's frame.
#[derive(Debug, Clone)]
pub struct TargetBatch {
    /// `[A, T_PRED, 2]` future positions in the agent's frame, metres.
    pub future_m: Tensor,
    /// `[A, T_PRED]` 1 where observed (and the agent is scored).
    pub valid: Tensor,
    /// `[A, 2]` the position at the last step (the goal), metres.
    pub goal_m: Tensor,
    /// `[A]` 1 where the last step is observed and the agent is scored.
    pub goal_valid: Tensor,
    /// Host copy of `future_m`, `[A][T_PRED]`.
    pub future_host: Vec<Vec<[f64; 2]>>,
    /// Host copy of `valid`.
    pub valid_host: Vec<Vec<bool>>,
    /// `[A]` loss weight of each agent: 1 from [`build_targets`]; a trainer
    /// may emphasize some ([`crate::train::TrainConfig::manoeuvre_loss_weight`]).
    pub agent_weight_host: Vec<f32>,
}

/// Futures (world frame, `[A][T_PRED]`) in the agents' frames; agents not
/// scored get an all-invalid row.
pub fn build_targets(
    frames: &[AgentFrame],
    futures: &[&[AgentState]],
    scored: &[bool],
    dev: &Device,
) -> Result<TargetBatch> {
    let a = frames.len();
    let mut fut = vec![0f32; a * T_PRED * 2];
    let mut valid = vec![0f32; a * T_PRED];
    let mut goal = vec![0f32; a * 2];
    let mut goal_valid = vec![0f32; a];
    let mut future_host = vec![vec![[0.0; 2]; T_PRED]; a];
    let mut valid_host = vec![vec![false; T_PRED]; a];
    for (i, fr) in frames.iter().enumerate() {
        let Some(row) = futures.get(i) else { continue };
        if !scored.get(i).copied().unwrap_or(false) {
            continue;
        }
        for (t, s) in row.iter().take(T_PRED).enumerate() {
            if !s.valid {
                continue;
            }
            let p = fr.point_in_agent([s.x_m, s.y_m]);
            fut[(i * T_PRED + t) * 2] = p[0] as f32;
            fut[(i * T_PRED + t) * 2 + 1] = p[1] as f32;
            valid[i * T_PRED + t] = 1.0;
            future_host[i][t] = p;
            valid_host[i][t] = true;
            if t == T_PRED - 1 {
                goal[i * 2] = p[0] as f32;
                goal[i * 2 + 1] = p[1] as f32;
                goal_valid[i] = 1.0;
            }
        }
    }
    Ok(TargetBatch {
        future_m: Tensor::from_vec(fut, (a, T_PRED, 2), dev)?,
        valid: Tensor::from_vec(valid, (a, T_PRED), dev)?,
        goal_m: Tensor::from_vec(goal, (a, 2), dev)?,
        goal_valid: Tensor::from_vec(goal_valid, a, dev)?,
        future_host,
        valid_host,
        agent_weight_host: vec![1.0; a],
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::sample::{mirror_scene, synthetic_track, SyntheticMotion};
    use crate::{SceneAgent, SceneLane};
    use std::sync::Arc;

    /// One agent at the origin heading +x at `speed` m/s.
    fn agent(speed: f64) -> SceneAgent {
        let (history, _) = synthetic_track([0.0, 0.0, 0.0], speed, SyntheticMotion::Straight, 1.0);
        SceneAgent {
            id: "a".into(),
            kind: AgentKind::Passenger,
            length_m: 4.5,
            width_m: 1.8,
            history,
        }
    }

    fn straight(id: &str, x0: f64, x1: f64, y: f64) -> SceneLane {
        SceneLane {
            id: id.into(),
            centerline: vec![[x0, y], [x1, y]],
            width_m: 3.5,
            lane_type: Some(LaneType::Vehicle),
            ..SceneLane::default()
        }
    }

    /// A quarter circle of radius 10 m from `start` heading +x, turning left
    /// (`sign` 1) or right (-1); `quarters` 2 makes a U-turn.
    fn arc(id: &str, start: [f64; 2], sign: f64, quarters: usize) -> SceneLane {
        let n = 8 * quarters;
        let centerline = (0..=n)
            .map(|i| {
                let a = i as f64 / n as f64 * quarters as f64 * std::f64::consts::FRAC_PI_2;
                [
                    start[0] + 10.0 * a.sin(),
                    start[1] + sign * 10.0 * (1.0 - a.cos()),
                ]
            })
            .collect();
        SceneLane {
            id: id.into(),
            centerline,
            width_m: 3.5,
            is_intersection: true,
            lane_type: Some(LaneType::Vehicle),
            ..SceneLane::default()
        }
    }

    /// `[Ml][F]` the kept lane vectors of agent 0.
    fn kept(cfg: &PredictorConfig, scene: &Scene) -> Vec<Vec<f32>> {
        let fb = build_features(cfg, &[scene], &Device::Cpu).unwrap();
        let feat: Vec<Vec<Vec<f32>>> = fb.lane_feat.to_vec3().unwrap();
        let bias: Vec<f32> = fb.lane_bias.flatten_all().unwrap().to_vec1().unwrap();
        feat[0]
            .iter()
            .zip(&bias)
            .filter(|(_, b)| **b == 0.0)
            .map(|(f, _)| f.clone())
            .collect()
    }

    fn three_lanes() -> Scene {
        Scene {
            time_s: 0.0,
            agents: vec![agent(10.0)],
            lanes: [
                straight("m", -60.0, 60.0, 0.0),
                straight("l", -60.0, 60.0, 3.5),
                straight("r", -60.0, 60.0, -3.5),
            ]
            .map(Arc::new)
            .to_vec(),
        }
    }

    #[test]
    fn ahead_selection_keeps_the_road_ahead() {
        let scene = three_lanes();
        let cpu = PredictorConfig::cpu();
        let x_of = |v: &Vec<Vec<f32>>| -> Vec<f64> {
            v.iter().map(|f| f64::from(f[0]) / POS_SCALE).collect()
        };
        let near = x_of(&kept(&cpu, &scene));
        assert_eq!(near.len(), 16);
        assert!(near.iter().any(|x| *x < 0.0), "{near:?}");
        assert!(near.iter().all(|x| x.abs() < 15.0), "{near:?}");
        let ahead_cfg = PredictorConfig {
            lane_selection: LaneSelection::AHEAD,
            ..cpu.clone()
        };
        let ahead = x_of(&kept(&ahead_cfg, &scene));
        assert_eq!(ahead.len(), 16);
        // 10 m/s * 1.5 s: the 16 nearest to x = 15 m, all ahead of the agent.
        assert!(ahead.iter().all(|x| *x > 0.0), "{ahead:?}");
        assert!(ahead.iter().any(|x| *x > 20.0), "{ahead:?}");
        // A stopped agent looks min_lead_m = 5 m ahead.
        let mut stopped = scene.clone();
        stopped.agents[0] = agent(0.0);
        let s = x_of(&kept(&ahead_cfg, &stopped));
        assert!(
            s.iter().any(|x| *x < 0.0) && s.iter().all(|x| *x < 20.0),
            "{s:?}"
        );
        // Without a binding cap both keep everything within r.
        let all = |c: &PredictorConfig| {
            let mut v = x_of(&kept(
                &PredictorConfig {
                    max_lane_segments: 1000,
                    ..c.clone()
                },
                &scene,
            ));
            v.sort_by(f64::total_cmp);
            v
        };
        assert_eq!(all(&cpu), all(&ahead_cfg));
        assert_eq!(lane_vectors_per_agent(&cpu, &scene), vec![16]);
        assert_eq!(
            lane_vectors_per_agent(
                &PredictorConfig {
                    max_lane_segments: 1000,
                    ..cpu
                },
                &scene
            ),
            vec![60]
        );
    }

    #[test]
    fn drivable_only_drops_pedestrian_lanes() {
        let mut scene = three_lanes();
        scene.lanes.push(Arc::new(SceneLane {
            lane_type: Some(LaneType::Pedestrian),
            ..straight("walk", -60.0, 60.0, 1.0)
        }));
        let cfg = PredictorConfig {
            max_lane_segments: 1000,
            ..PredictorConfig::cpu()
        };
        assert_eq!(kept(&cfg, &scene).len(), 80);
        let only = PredictorConfig {
            lanes_drivable_only: true,
            ..cfg.clone()
        };
        let v = kept(&only, &scene);
        assert_eq!(v.len(), 60);
        assert!(v
            .iter()
            .all(|f| (f64::from(f[1]) / POS_SCALE - 1.0).abs() > 0.1));
        // A crossing is dropped unless lanes_keep_crossings, with or
        // without the sidewalks.
        scene.lanes.push(Arc::new(SceneLane {
            lane_type: Some(LaneType::Crossing),
            ..straight("zebra", -2.0, 2.0, -1.0)
        }));
        assert_eq!(kept(&only, &scene).len(), 60);
        let crossings = PredictorConfig {
            lanes_keep_crossings: true,
            ..only.clone()
        };
        let v = kept(&crossings, &scene);
        assert_eq!(v.len(), 61);
        assert_eq!(
            v.iter()
                .filter(|f| (f64::from(f[1]) / POS_SCALE + 1.0).abs() < 0.1)
                .count(),
            1
        );
        let everything = PredictorConfig {
            lanes_drivable_only: false,
            ..crossings.clone()
        };
        assert_eq!(kept(&everything, &scene).len(), 81);
        assert_eq!(kept(&cfg, &scene).len(), 80);
    }

    #[test]
    fn lane_turns_from_geometry() {
        assert_eq!(
            LaneTurn::of_centerline(&straight("s", 0.0, 10.0, 0.0).centerline),
            LaneTurn::Straight
        );
        let left = arc("l", [0.0, 0.0], 1.0, 1);
        assert_eq!(LaneTurn::of_centerline(&left.centerline), LaneTurn::Left);
        assert_eq!(
            LaneTurn::of_centerline(&arc("r", [0.0, 0.0], -1.0, 1).centerline),
            LaneTurn::Right
        );
        assert_eq!(
            LaneTurn::of_centerline(&arc("u", [0.0, 0.0], 1.0, 2).centerline),
            LaneTurn::UTurn
        );
        let mirrored: Vec<[f64; 2]> = left.centerline.iter().map(|p| [p[0], -p[1]]).collect();
        assert_eq!(LaneTurn::of_centerline(&mirrored), LaneTurn::Right);
        assert_eq!(LaneTurn::of_centerline(&[[0.0, 0.0]]), LaneTurn::Straight);
    }

    /// An approach lane `a` (x -50..0) into a left, a straight and a right
    /// turn and a crossing, with a neighbour on its left and a missing one on
    /// its right; the agent 20 m before the junction.
    fn junction() -> Scene {
        let mut a = straight("a", -50.0, 0.0, 0.0);
        a.successors = vec!["tl".into(), "ts".into(), "tr".into(), "walk".into()];
        a.left_neighbor = Some("b".into());
        a.right_neighbor = Some("missing".into());
        a.signal = Some(SignalState::Red);
        let mut b = straight("b", -50.0, 0.0, 3.5);
        b.right_neighbor = Some("a".into());
        b.lane_type = Some(LaneType::Bus);
        let mut tl = arc("tl", [0.0, 0.0], 1.0, 1);
        tl.predecessors = vec!["a".into()];
        let walk = SceneLane {
            lane_type: Some(LaneType::Pedestrian),
            ..straight("walk", 0.0, 0.0, 0.0)
        };
        let mut agent = agent(8.0);
        for s in &mut agent.history {
            s.x_m -= 20.0;
        }
        Scene {
            time_s: 0.0,
            agents: vec![agent],
            lanes: [
                a,
                b,
                tl,
                straight("ts", 0.0, 10.0, 0.0),
                arc("tr", [0.0, 0.0], -1.0, 1),
                walk,
            ]
            .map(Arc::new)
            .to_vec(),
        }
    }

    #[test]
    fn topology_and_signal_features() {
        let scene = junction();
        let base = PredictorConfig {
            max_lane_segments: 1000,
            ..PredictorConfig::cpu()
        };
        let topo = PredictorConfig {
            lane_features: LaneFeatureConfig {
                topology: true,
                signals: false,
                speed_limits: false,
            },
            ..base.clone()
        };
        let both = PredictorConfig {
            lane_features: LaneFeatureConfig {
                topology: true,
                signals: true,
                speed_limits: false,
            },
            ..base.clone()
        };
        assert_eq!(lane_feature_dim(&base), 6);
        assert_eq!(lane_feature_dim(&topo), 6 + LANE_TOPOLOGY_FEATURES);
        assert_eq!(
            lane_feature_dim(&both),
            6 + LANE_TOPOLOGY_FEATURES + LANE_SIGNAL_FEATURES
        );
        let plain = kept(&base, &scene);
        let rich = kept(&both, &scene);
        assert_eq!(plain.len(), rich.len());
        for (p, r) in plain.iter().zip(&rich) {
            assert_eq!(&r[..6], &p[..]);
        }
        // The first vector of lane `a` (x -50..-45, agent at -20): find it by
        // its midpoint, 27.5 m behind the agent on its own line.
        let is_a0 = |f: &Vec<f32>| {
            (f64::from(f[0]) / POS_SCALE + 27.5).abs() < 1e-3 && f64::from(f[1]).abs() < 1e-4
        };
        let a0 = rich.iter().find(|f| is_a0(f)).unwrap();
        let t = &a0[6..6 + LANE_TOPOLOGY_FEATURES];
        let expect: [f32; LANE_TOPOLOGY_FEATURES] = [
            1.0, 0.0, 0.0, 0.0, // vehicle lane
            1.0, 0.0, // left neighbour b (a bus lane, but drivable); right one missing
            1.0, 0.0, // three drivable successors (the crossing is not), no predecessor
            1.0, 0.0, 0.0, 0.0, // straight itself
            1.0, 1.0, 1.0, // leads left, straight and right
            0.9, // 45 m to the lane's end
        ];
        for (k, (x, y)) in t.iter().zip(&expect).enumerate() {
            assert!(
                (x - y).abs() < 1e-6,
                "topology feature {k}: {x} vs {y} ({t:?})"
            );
        }
        assert_eq!(&a0[6 + LANE_TOPOLOGY_FEATURES..], &[1.0, 0.0, 0.0]);
        // The bus lane b: type bus, right neighbour a, no signal.
        let b0 = rich
            .iter()
            .find(|f| (f64::from(f[1]) / POS_SCALE - 3.5).abs() < 1e-3)
            .unwrap();
        assert_eq!(&b0[6..12], &[0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        assert_eq!(&b0[6 + LANE_TOPOLOGY_FEATURES..], &[0.0, 0.0, 0.0]);
        // The left turn: turn one-hot left, one predecessor.
        let tl = rich
            .iter()
            .find(|f| f[5] == 1.0 && f64::from(f[1]) > 0.2)
            .unwrap();
        assert_eq!(&tl[14..18], &[0.0, 1.0, 0.0, 0.0]);
        assert!((tl[13] - 1.0 / 3.0).abs() < 1e-6);
        // Signals alone sit right after the basic features.
        let sig = PredictorConfig {
            lane_features: LaneFeatureConfig {
                topology: false,
                signals: true,
                speed_limits: false,
            },
            ..base
        };
        let s = kept(&sig, &scene);
        let sa0 = s.iter().find(|f| is_a0(f)).unwrap();
        assert_eq!(&sa0[6..], &[1.0, 0.0, 0.0]);
    }

    /// The speed-limit group comes last, after the signals: limit / 30 m/s
    /// and a known flag, zeros where the lane has none (or a bad one).
    #[test]
    fn speed_limit_features() {
        let mut scene = junction();
        for (i, lane) in scene.lanes.iter_mut().enumerate() {
            Arc::make_mut(lane).speed_limit_mps = [Some(15.0), None, Some(f64::NAN)][i % 3];
        }
        let cfg = PredictorConfig {
            max_lane_segments: 1000,
            lane_features: LaneFeatureConfig {
                topology: false,
                signals: true,
                speed_limits: true,
            },
            ..PredictorConfig::cpu()
        };
        assert_eq!(
            lane_feature_dim(&cfg),
            6 + LANE_SIGNAL_FEATURES + LANE_SPEED_FEATURES
        );
        let rows = kept(&cfg, &scene);
        let speeds: std::collections::BTreeSet<[u32; 2]> = rows
            .iter()
            .map(|f| [f[9].to_bits(), f[10].to_bits()])
            .collect();
        let want: std::collections::BTreeSet<[u32; 2]> = [[0.5f32, 1.0], [0.0, 0.0]]
            .iter()
            .map(|v| [v[0].to_bits(), v[1].to_bits()])
            .collect();
        assert_eq!(speeds, want, "{rows:?}");
        // Lane a (the first, 15 m/s) keeps its red light before its limit.
        let a0 = rows
            .iter()
            .find(|f| (f64::from(f[0]) / POS_SCALE + 27.5).abs() < 1e-3 && f[1].abs() < 1e-4)
            .unwrap();
        assert_eq!(&a0[6..], &[1.0, 0.0, 0.0, 0.5, 1.0]);
    }

    /// A truck of 12 x 2.5 m next to a car: as given, or (canonical) both
    /// vehicles of 4.5 x 2.0 m as a harvested archive holds them.
    #[test]
    fn canonical_agent_attributes_are_what_archives_hold() {
        let mut scene = three_lanes();
        let mut truck = agent(10.0);
        truck.id = "t".into();
        truck.kind = AgentKind::Truck;
        (truck.length_m, truck.width_m) = (12.0, 2.5);
        for s in &mut truck.history {
            s.y_m += 3.5;
        }
        scene.agents.push(truck);
        let inputs = |canonical: bool| {
            let cfg = PredictorConfig {
                canonical_agent_attributes: canonical,
                ..PredictorConfig::cpu()
            };
            let fb = build_features(&cfg, &[&scene], &Device::Cpu).unwrap();
            let kind: Vec<u32> = fb.kind.to_vec1().unwrap();
            let size: Vec<Vec<f32>> = fb.size.to_vec2().unwrap();
            // The car's view of the truck: kind one-hot at t = 0.
            let nbr: Vec<Vec<Vec<f32>>> = fb.nbr_feat.to_vec3().unwrap();
            let one_hot = nbr[T_OBS - 1][0][6..].to_vec();
            (kind, size, one_hot)
        };
        let (kind, size, one_hot) = inputs(false);
        assert_eq!(kind, vec![0, 1]);
        assert_eq!(size[1], vec![1.2, 0.25]);
        assert_eq!(one_hot[1], 1.0);
        let (kind, size, one_hot) = inputs(true);
        assert_eq!(kind, vec![0, 0]);
        assert_eq!(size[0], vec![0.45, 0.2]);
        assert_eq!(size[1], vec![0.45, 0.2]);
        assert_eq!((one_hot[0], one_hot[1]), (1.0, 0.0));
    }

    /// Feature building runs agent by agent on the compute threads: one
    /// thread and four give the same batch, bit for bit, for two scenes
    /// batched with topology features on (a lane context per lane used).
    #[test]
    fn features_do_not_depend_on_thread_count() {
        let cfg = PredictorConfig::cpu2();
        use crate::sample::synthetic_sample;
        let (a, b) = (synthetic_sample(3, 70).scene, synthetic_sample(9, 23).scene);
        let on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| build_features(&cfg, &[&a, &b], &Device::Cpu).unwrap())
        };
        let (one, four) = (on(1), on(4));
        let flat = |t: &Tensor| -> Vec<u32> {
            let t = t.flatten_all().unwrap();
            match t.dtype() {
                candle_core::DType::U32 => t.to_vec1::<u32>().unwrap(),
                _ => t
                    .to_vec1::<f32>()
                    .unwrap()
                    .iter()
                    .map(|v| v.to_bits())
                    .collect(),
            }
        };
        let fields = |fb: &FeatureBatch| {
            [
                &fb.agent_steps,
                &fb.step_bias,
                &fb.kind,
                &fb.size,
                &fb.nbr_feat,
                &fb.nbr_bias,
                &fb.nbr_any,
                &fb.nbr_index,
                &fb.glob_feat,
                &fb.glob_bias,
                &fb.glob_any,
                &fb.lane_feat,
                &fb.lane_bias,
                &fb.lane_any,
                &fb.history_m,
                &fb.history_valid,
            ]
            .map(flat)
        };
        assert_eq!(one.agent_ids, four.agent_ids);
        assert_eq!(one.agent_ids.len(), 93);
        let (x, y) = (fields(&one), fields(&four));
        for (i, (x, y)) in x.iter().zip(&y).enumerate() {
            assert_eq!(x, y, "field {i} differs");
        }
        // The lanes were seen, with their topology.
        let lanes = flat(&one.lane_bias);
        assert!(lanes.iter().filter(|&&v| v == 0f32.to_bits()).count() > 93 * 50);
    }

    /// Adds to `scene` an agent of `kind` (a pedestrian at 1.2 m/s, else at
    /// 10 m/s) moved by (dx, dy) from [`agent`]'s track.
    fn push_other(scene: &mut Scene, id: &str, kind: AgentKind, dx: f64, dy: f64) {
        let mut a = agent(if kind == AgentKind::Pedestrian {
            1.2
        } else {
            10.0
        });
        a.id = id.into();
        a.kind = kind;
        for s in &mut a.history {
            s.x_m += dx;
            s.y_m += dy;
        }
        scene.agents.push(a);
    }

    /// Per agent of `scene`, its number of neighbours at t = 0 under `cfg`.
    fn neighbour_counts(cfg: &PredictorConfig, scene: &Scene) -> Vec<usize> {
        let fb = build_features(cfg, &[scene], &Device::Cpu).unwrap();
        let bias: Vec<Vec<f32>> = fb.glob_bias.flatten_from(1).unwrap().to_vec2().unwrap();
        bias.iter()
            .map(|row| row.iter().filter(|b| **b == 0.0).count())
            .collect()
    }

    #[test]
    fn vehicles_see_pedestrians_only_within_their_radius() {
        let mut scene = three_lanes();
        push_other(&mut scene, "near", AgentKind::Pedestrian, 0.0, 6.0);
        push_other(&mut scene, "far", AgentKind::Pedestrian, 0.0, -25.0);
        push_other(&mut scene, "truck", AgentKind::Truck, 30.0, 3.5);
        // Per agent, the number of neighbours at t = 0.
        let counts = |radius: Option<f64>| {
            let cfg = PredictorConfig {
                pedestrian_neighbor_radius_m: radius,
                ..PredictorConfig::cpu2()
            };
            cfg.validate().unwrap();
            neighbour_counts(&cfg, &scene)
        };
        assert_eq!(counts(None), vec![3, 3, 3, 3]);
        // The car and the truck keep the near pedestrian only (the truck is
        // 30 m from both), the pedestrians keep everyone.
        assert_eq!(counts(Some(10.0)), vec![2, 3, 3, 1]);
        assert_eq!(counts(Some(40.0)), vec![3, 3, 3, 2]);
        let bad = PredictorConfig {
            pedestrian_neighbor_radius_m: Some(-1.0),
            ..PredictorConfig::cpu2()
        };
        let err = bad.validate().unwrap_err().to_string();
        assert!(err.contains("pedestrian_neighbor_radius_m"), "{err}");
    }

    #[test]
    fn vehicles_see_only_the_pedestrians_on_the_roadway_when_asked() {
        let mut scene = three_lanes();
        let sidewalk = SceneLane {
            lane_type: Some(LaneType::Pedestrian),
            width_m: 2.0,
            ..straight("sidewalk", -60.0, 60.0, -6.5)
        };
        let crossing = SceneLane {
            id: "crossing".into(),
            centerline: vec![[20.0, -6.0], [20.0, 6.0]],
            width_m: 4.0,
            lane_type: Some(LaneType::Crossing),
            ..SceneLane::default()
        };
        scene.lanes.push(Arc::new(sidewalk));
        scene.lanes.push(Arc::new(crossing));
        // On the left lane (a jaywalker), on the sidewalk, on the crossing
        // (1.5 m off its centre line, inside its 4 m), and a truck.
        push_other(&mut scene, "road", AgentKind::Pedestrian, 0.0, 3.0);
        push_other(&mut scene, "walk", AgentKind::Pedestrian, 0.0, -6.5);
        push_other(&mut scene, "cross", AgentKind::Pedestrian, 21.5, 0.0);
        push_other(&mut scene, "truck", AgentKind::Truck, 30.0, 3.5);
        let counts = |on_roadway: bool| {
            let cfg = PredictorConfig {
                pedestrian_neighbors_on_roadway: on_roadway,
                ..PredictorConfig::cpu2()
            };
            neighbour_counts(&cfg, &scene)
        };
        assert_eq!(counts(false), vec![4, 4, 4, 4, 4]);
        // The car and the truck lose the pedestrian on the sidewalk; the
        // pedestrians keep everyone.
        assert_eq!(counts(true), vec![3, 4, 4, 4, 3]);
    }

    #[test]
    fn kept_lane_features_are_the_network_inputs() {
        let cfg = PredictorConfig::cpu2();
        let scene = junction();
        let rows = kept_lane_features(&cfg, &scene);
        let as_f32: Vec<Vec<f32>> = rows[0]
            .iter()
            .map(|r| r.iter().map(|x| *x as f32).collect())
            .collect();
        assert_eq!(as_f32, kept(&cfg, &scene));
        let mids = kept_lane_midpoints(&cfg, &scene);
        assert_eq!(mids[0].len(), rows[0].len());
    }

    /// Mirroring a scene mirrors every agent's view: features with y
    /// components negated, left and right swapped.
    #[test]
    fn mirrored_scene_mirrors_the_features() {
        let cfg = PredictorConfig {
            lane_features: LaneFeatureConfig {
                topology: true,
                signals: true,
                speed_limits: false,
            },
            max_lane_segments: 1000,
            ..PredictorConfig::cpu2()
        };
        for scene in [junction(), crate::sample::synthetic_sample(5, 8).scene] {
            let fa = build_features(&cfg, &[&scene], &Device::Cpu).unwrap();
            let fb = build_features(&cfg, &[&mirror_scene(&scene)], &Device::Cpu).unwrap();
            // Own steps: motion y, position y and heading sin flip.
            let sa: Vec<f32> = fa.agent_steps.flatten_all().unwrap().to_vec1().unwrap();
            let sb: Vec<f32> = fb.agent_steps.flatten_all().unwrap().to_vec1().unwrap();
            for (i, (a, b)) in sa.iter().zip(&sb).enumerate() {
                let sign = if [1, 3, 5].contains(&(i % AGENT_STEP_FEATURES)) {
                    -1.0
                } else {
                    1.0
                };
                assert!((a * sign - b).abs() < 1e-5, "step feature {i}: {a} vs {b}");
            }
            // Lane vectors, as sets per agent: mirror each row of the original.
            let mirror_row = |f: &Vec<f32>| -> Vec<f32> {
                let mut g = f.clone();
                g[1] = -g[1];
                g[3] = -g[3];
                g.swap(10, 11); // left / right neighbour
                g.swap(15, 16); // left / right turn
                g.swap(18, 20); // leads left / right
                g
            };
            let rows = |fb: &FeatureBatch| -> Vec<Vec<Vec<f32>>> {
                let feat: Vec<Vec<Vec<f32>>> = fb.lane_feat.to_vec3().unwrap();
                let (a, _, _, ml) = fb.lane_bias.dims4().unwrap();
                let bias: Vec<Vec<f32>> = fb.lane_bias.reshape((a, ml)).unwrap().to_vec2().unwrap();
                feat.into_iter()
                    .zip(bias)
                    .map(|(f, b)| {
                        f.into_iter()
                            .zip(&b)
                            .filter(|(_, b)| **b == 0.0)
                            .map(|(f, _)| f)
                            .collect()
                    })
                    .collect()
            };
            let key =
                |v: &[f32]| -> Vec<i64> { v.iter().map(|x| (x * 1e4).round() as i64).collect() };
            for (ra, rb) in rows(&fa).iter().zip(rows(&fb)) {
                let mut a: Vec<Vec<i64>> = ra.iter().map(|f| key(&mirror_row(f))).collect();
                let mut b: Vec<Vec<i64>> = rb.iter().map(|f| key(f)).collect();
                a.sort();
                b.sort();
                assert_eq!(a, b);
            }
        }
    }
}
