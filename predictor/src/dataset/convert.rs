//! Argoverse 2 scenario + map -> [`TrainSample`] (a [`Scene`] at a chosen
//! timestep and the realized future), and the small conversions between AV2's
//! vocabulary and ours.

use std::sync::Arc;

use super::map::{Av2LaneSegment, Av2LaneType, Av2Map, Av2PedestrianCrossing, Av2Point};
use super::scenario::{Av2ObjectType, Av2Scenario, Av2Track};
use super::DatasetError;
use crate::sample::TrainSample;
use crate::scene::{AgentKind, AgentState, LaneType, Scene, SceneAgent, SceneLane};
use crate::{T_OBS, T_PRED};

/// Target spacing of centre lines computed from boundaries, metres.
pub const CENTERLINE_SPACING_M: f64 = 2.0;
/// At most this many points per computed centre line.
pub const MAX_CENTERLINE_POINTS: usize = 200;

/// Where a [`SceneLane`]'s centre line comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CenterlineSource {
    /// The archive's `centerline` when it has one (real AV2 archives and ours
    /// do), else [`CenterlineSource::Boundaries`].
    #[default]
    ArchiveOrBoundaries,
    /// Always the mean of the left and right boundaries, each resampled to the
    /// same number of points by arc length ([`centerline_from_boundaries`]).
    Boundaries,
}

/// Our kind for an AV2 object type.
pub fn agent_kind_from_object_type(t: Av2ObjectType) -> AgentKind {
    match t {
        Av2ObjectType::Vehicle => AgentKind::Passenger,
        Av2ObjectType::Bus => AgentKind::Bus,
        Av2ObjectType::Motorcyclist => AgentKind::Motorcycle,
        Av2ObjectType::Cyclist | Av2ObjectType::RiderlessBicycle => AgentKind::Bicycle,
        Av2ObjectType::Pedestrian => AgentKind::Pedestrian,
        Av2ObjectType::Static
        | Av2ObjectType::Background
        | Av2ObjectType::Construction
        | Av2ObjectType::Unknown => AgentKind::Other,
    }
}

/// The AV2 object type for one of our kinds (AV2 has no trucks: `vehicle`).
pub fn object_type_from_agent_kind(k: AgentKind) -> Av2ObjectType {
    match k {
        AgentKind::Passenger | AgentKind::Truck => Av2ObjectType::Vehicle,
        AgentKind::Bus => Av2ObjectType::Bus,
        AgentKind::Motorcycle => Av2ObjectType::Motorcyclist,
        AgentKind::Bicycle => Av2ObjectType::Cyclist,
        AgentKind::Pedestrian => Av2ObjectType::Pedestrian,
        AgentKind::Other => Av2ObjectType::Unknown,
    }
}

/// `(length_m, width_m)` assumed for an AV2 object type (AV2 stores no sizes).
pub fn default_size_m(t: Av2ObjectType) -> (f64, f64) {
    match t {
        Av2ObjectType::Vehicle => (4.5, 2.0),
        Av2ObjectType::Bus => (12.0, 2.5),
        Av2ObjectType::Motorcyclist => (2.2, 0.8),
        Av2ObjectType::Cyclist | Av2ObjectType::RiderlessBicycle => (1.8, 0.6),
        Av2ObjectType::Pedestrian => (0.5, 0.5),
        Av2ObjectType::Static
        | Av2ObjectType::Background
        | Av2ObjectType::Construction
        | Av2ObjectType::Unknown => (1.0, 1.0),
    }
}

fn polyline_length_m(line: &[[f64; 2]]) -> f64 {
    line.windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum()
}

/// Resamples a polyline (`[P, 2]`, `P >= 1`) to `n >= 2` points evenly spaced
/// by arc length, keeping both ends.
pub fn resample_polyline(line: &[[f64; 2]], n: usize) -> Vec<[f64; 2]> {
    let Some(&first) = line.first() else {
        return Vec::new();
    };
    let n = n.max(2);
    let total_m = polyline_length_m(line);
    if line.len() == 1 || total_m <= 0.0 {
        return vec![first; n];
    }
    let mut out = Vec::with_capacity(n);
    let mut seg = 0usize;
    let mut seg_start_m = 0.0;
    for i in 0..n {
        let target_m = total_m * i as f64 / (n - 1) as f64;
        loop {
            let a = line[seg];
            let b = line[seg + 1];
            let len_m = (b[0] - a[0]).hypot(b[1] - a[1]);
            if target_m <= seg_start_m + len_m || seg + 2 >= line.len() {
                let f = if len_m > 0.0 {
                    ((target_m - seg_start_m) / len_m).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                out.push([a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]);
                break;
            }
            seg_start_m += len_m;
            seg += 1;
        }
    }
    out
}

/// The centre line and width of a lane from its boundaries (`[P_l, 2]`,
/// `[P_r, 2]`, both in driving direction): both are resampled to the same
/// number of points by arc length (at least as many as either has, at most
/// [`CENTERLINE_SPACING_M`] apart, capped at [`MAX_CENTERLINE_POINTS`]) and
/// averaged pairwise; the width is the mean distance between the pairs.
/// `None` when a boundary is empty.
pub fn centerline_from_boundaries(
    left: &[[f64; 2]],
    right: &[[f64; 2]],
) -> Option<(Vec<[f64; 2]>, f64)> {
    if left.is_empty() || right.is_empty() {
        return None;
    }
    let mean_len_m = 0.5 * (polyline_length_m(left) + polyline_length_m(right));
    let by_spacing = (mean_len_m / CENTERLINE_SPACING_M).ceil() as usize + 1;
    let n = left
        .len()
        .max(right.len())
        .max(by_spacing)
        .clamp(2, MAX_CENTERLINE_POINTS);
    Some(mean_of_pairs(
        &resample_polyline(left, n),
        &resample_polyline(right, n),
    ))
}

/// The midpoints of the point pairs of two boundaries of equal length
/// (`[P, 2]` each, P >= 1), and the mean distance between the pairs.
fn mean_of_pairs(left: &[[f64; 2]], right: &[[f64; 2]]) -> (Vec<[f64; 2]>, f64) {
    let center = left
        .iter()
        .zip(right)
        .map(|(a, b)| [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])])
        .collect();
    let width_m = left
        .iter()
        .zip(right)
        .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
        .sum::<f64>()
        / left.len().max(1) as f64;
    (center, width_m)
}

/// One lane segment as a [`SceneLane`] (id = the segment id in decimal;
/// lane type, successors, predecessors and neighbours from the archive, ids
/// in decimal too; the signal state and speed limit where a harvest wrote
/// them, which AV2 does not have).
pub fn scene_lane(lane: &Av2LaneSegment, source: CenterlineSource) -> Option<SceneLane> {
    let (computed, width_m) = centerline_from_boundaries(&lane.left_xy(), &lane.right_xy())?;
    let centerline = match (&lane.centerline, source) {
        (Some(c), CenterlineSource::ArchiveOrBoundaries) if c.len() >= 2 => {
            c.iter().map(|p| p.xy()).collect()
        }
        _ => computed,
    };
    let ids = |v: &[u64]| v.iter().map(u64::to_string).collect();
    Some(SceneLane {
        id: lane.id.to_string(),
        centerline,
        width_m,
        is_intersection: lane.is_intersection,
        lane_type: Some(lane_type_from_av2(lane.lane_type)),
        successors: ids(&lane.successors),
        predecessors: ids(&lane.predecessors),
        left_neighbor: lane.left_neighbor_id.map(|i| i.to_string()),
        right_neighbor: lane.right_neighbor_id.map(|i| i.to_string()),
        signal: lane.signal,
        speed_limit_mps: lane.speed_limit_mps,
    })
}

/// Our lane type for an AV2 `lane_type`.
pub fn lane_type_from_av2(t: Av2LaneType) -> LaneType {
    match t {
        Av2LaneType::Vehicle => LaneType::Vehicle,
        Av2LaneType::Bus => LaneType::Bus,
        Av2LaneType::Bike => LaneType::Bike,
    }
}

/// One pedestrian crossing as a [`SceneLane`] of type
/// [`LaneType::Crossing`] (id = the crossing id in decimal): its centre line
/// runs between `edge2` (left) and `edge1` (right), pointwise where the two
/// have as many points (as harvests write them and AV2's two-point edges
/// are), else as [`centerline_from_boundaries`] resamples them. A crossing
/// lies inside a junction and has no topology. `None` when an edge is empty.
pub fn crossing_lane(crossing: &Av2PedestrianCrossing) -> Option<SceneLane> {
    let left: Vec<[f64; 2]> = crossing.edge2.iter().map(Av2Point::xy).collect();
    let right: Vec<[f64; 2]> = crossing.edge1.iter().map(Av2Point::xy).collect();
    let (centerline, width_m) = if left.len() == right.len() && left.len() >= 2 {
        mean_of_pairs(&left, &right)
    } else {
        centerline_from_boundaries(&left, &right)?
    };
    Some(SceneLane {
        id: crossing.id.to_string(),
        centerline,
        width_m,
        is_intersection: true,
        lane_type: Some(LaneType::Crossing),
        successors: Vec::new(),
        predecessors: Vec::new(),
        left_neighbor: None,
        right_neighbor: None,
        signal: None,
        speed_limit_mps: None,
    })
}

/// `[L]` every lane segment of the map by ascending id, then every
/// pedestrian crossing whose id no lane segment has, by ascending id
/// ([`crossing_lane`]).
pub fn lanes_from_map(map: &Av2Map, source: CenterlineSource) -> Vec<SceneLane> {
    let segments = map
        .lane_segments
        .values()
        .filter_map(|l| scene_lane(l, source));
    let crossings = map
        .pedestrian_crossings
        .values()
        .filter(|c| !map.lane_segments.contains_key(&c.id))
        .filter_map(crossing_lane);
    segments.chain(crossings).collect()
}

/// The last timestep at which the focal track is observed (`observed` flag):
/// t = 0 of the scenario's forecasting task (AV2: 49; our harvests: the end
/// of the observed window).
pub fn observed_current_timestep(scenario: &Av2Scenario) -> Option<usize> {
    scenario
        .focal_track()?
        .states
        .iter()
        .filter(|s| s.observed)
        .map(|s| s.timestep)
        .max()
}

/// How many steps follow `current_timestep` in the scenario's files (AV2:
/// 110 - 1 - 49 = 60, the whole 6 s future).
pub fn future_steps_in_file(scenario: &Av2Scenario, current_timestep: usize) -> usize {
    scenario
        .num_timestamps
        .saturating_sub(current_timestep.saturating_add(1))
}

/// `[steps]` realized states of a track after `current_timestep` (the first
/// 0.1 s after it), invalid where the track has no state; the truth of any
/// horizon, where [`sample_from_scenario`]'s `future` holds [`T_PRED`] steps.
pub fn track_future(track: &Av2Track, current_timestep: usize, steps: usize) -> Vec<AgentState> {
    states_over(track, current_timestep as isize + 1, steps)
}

/// `[len]` states of a track at timesteps `first, first + 1, ...`; invalid
/// where the track has no state (before 0 included).
fn states_over(track: &Av2Track, first: isize, len: usize) -> Vec<AgentState> {
    (0..len)
        .map(|i| {
            let t = first + i as isize;
            usize::try_from(t)
                .ok()
                .and_then(|t| track.state_at(t))
                .map_or(AgentState::INVALID, |s| s.to_agent_state())
        })
        .collect()
}

/// The sample at `current_timestep` (t = 0): every track with a state at that
/// step becomes an agent (the focal track first, the others in file order),
/// with [`T_OBS`] history steps ending at t = 0 and [`T_PRED`] future steps
/// after it (invalid where the track has no state, e.g. past the scenario's
/// end); scored flags from the AV2 categories (scored and focal tracks); lanes
/// from [`lanes_from_map`]; `time_s` is the log time of t = 0 in seconds.
pub fn sample_from_scenario(
    scenario: &Av2Scenario,
    map: &Av2Map,
    current_timestep: usize,
    source: CenterlineSource,
) -> Result<TrainSample, DatasetError> {
    let err = |problem: String| DatasetError::Scenario {
        scenario_id: scenario.scenario_id.clone(),
        problem,
    };
    if current_timestep >= scenario.num_timestamps {
        return Err(err(format!(
            "current timestep {current_timestep} is past the scenario's {} steps",
            scenario.num_timestamps
        )));
    }
    let first = current_timestep as isize - (T_OBS as isize - 1);
    let mut order: Vec<&Av2Track> = scenario
        .tracks
        .iter()
        .filter(|t| t.state_at(current_timestep).is_some())
        .collect();
    // Focal first (stable for the rest).
    order.sort_by_key(|t| t.track_id != scenario.focal_track_id);
    if order.is_empty() {
        return Err(err(format!(
            "no track has a state at timestep {current_timestep}"
        )));
    }
    let mut agents = Vec::with_capacity(order.len());
    let mut future = Vec::with_capacity(order.len());
    let mut scored = Vec::with_capacity(order.len());
    for track in order {
        let (length_m, width_m) = default_size_m(track.object_type);
        agents.push(SceneAgent {
            id: track.track_id.clone(),
            kind: agent_kind_from_object_type(track.object_type),
            length_m,
            width_m,
            history: states_over(track, first, T_OBS),
        });
        future.push(states_over(track, current_timestep as isize + 1, T_PRED));
        scored.push(track.category.is_scored());
    }
    let sample = TrainSample {
        scene: Scene {
            time_s: scenario.timestamp_ns(current_timestep) * 1e-9,
            agents,
            lanes: lanes_from_map(map, source)
                .into_iter()
                .map(Arc::new)
                .collect(),
        },
        future,
        scored,
    };
    sample.validate().map_err(|e| err(e.to_string()))?;
    Ok(sample)
}
