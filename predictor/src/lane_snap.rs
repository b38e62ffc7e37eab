//! Lane snapping: a map-based refinement of another predictor's modes. Each
//! predicted point of a vehicle that lies within `max_offset_m` of a lane
//! centre line running its way (within `max_angle_rad` of the point's
//! direction of travel) moves onto that centre line, sideways only: the
//! projection keeps how far along the lane the point is. Points far from
//! every such lane (a vehicle leaving the road, a mode through a place the
//! scene has no lane for) stay where they are. Pedestrians and bicycles
//! are left alone: people walk anywhere on a sidewalk, and SUMO's bicycles
//! ride at a lane's side (snapped, validation cyclists' K = 6 ADE went
//! 0.18 -> 1.03 m). SUMO's motor vehicles drive on their lanes' centre
//! lines, and a recorded driver keeps close to them.

use rayon::prelude::*;

use crate::point_grid::PointGrid;
use crate::scene::{
    AgentKind, AgentPrediction, LaneType, PredictError, Prediction, Predictor, PredictorInfo,
    Scene, SceneAgent,
};

/// How far and at what angle a point is snapped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SnapConfig {
    /// The farthest a point moves, metres.
    pub max_offset_m: f64,
    /// The largest angle between the point's direction of travel and the
    /// lane's, radians.
    pub max_angle_rad: f64,
    /// A point moves the whole way to the lane only once the mode has gone
    /// this far from the agent's position at t = 0, and that share of the
    /// way before, metres: a parked or stopped vehicle stays where it is.
    pub ramp_m: f64,
}

impl Default for SnapConfig {
    /// Chosen on the validation split (session 25): 2.5 m, 30 degrees, a 3 m
    /// ramp.
    fn default() -> Self {
        Self {
            max_offset_m: 2.5,
            max_angle_rad: 30f64.to_radians(),
            ramp_m: 3.0,
        }
    }
}

/// A lane-snap offset that is negative or not finite.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("the lane-snap offset must be finite and >= 0 m, got {0}")]
pub struct BadSnapOffset(pub f64);

impl SnapConfig {
    /// The default angle and ramp with the offset `max_offset_m`; `None`
    /// for 0 (no snapping). A negative or non-finite offset is an error.
    pub fn with_max_offset(max_offset_m: f64) -> Result<Option<Self>, BadSnapOffset> {
        if !(max_offset_m.is_finite() && max_offset_m >= 0.0) {
            return Err(BadSnapOffset(max_offset_m));
        }
        Ok((max_offset_m > 0.0).then(|| Self {
            max_offset_m,
            ..Self::default()
        }))
    }
}

/// One straight piece of a lane's centre line, at most [`PIECE_M`] long.
#[derive(Debug, Clone, Copy)]
struct Segment {
    a: [f64; 2],
    /// Unit direction a -> b.
    u: [f64; 2],
    length_m: f64,
}

/// The vehicle lanes' centre-line segments of a scene, gridded by their
/// midpoints, one grid per heading sector.
pub struct LaneSegments {
    segments: Vec<Segment>,
    /// `[SECTORS]` grids over the midpoints of the segments heading into
    /// each sector, and those segments' indices.
    sectors: Vec<(PointGrid, Vec<usize>)>,
    /// Half the longest piece: a point within `r` of a piece lies within
    /// `r + reach_m` of its midpoint.
    reach_m: f64,
}

/// Grid cell of the segment index, metres.
const CELL_M: f64 = 10.0;

/// The longest piece a centre-line segment is indexed as, metres.
const PIECE_M: f64 = 5.0;

/// Longer centre-line segments are not snapped to, metres.
const MAX_SEGMENT_M: f64 = 50_000.0;

/// Heading sectors of the index: a query looks only at the segments whose
/// heading may lie within its angle.
const SECTORS: usize = 8;
const SECTOR_RAD: f64 = std::f64::consts::TAU / SECTORS as f64;

/// The sector of a unit direction, `0..SECTORS`.
fn sector_of(u: [f64; 2]) -> usize {
    let k = (u[1].atan2(u[0]) / SECTOR_RAD).floor() as i64;
    k.rem_euclid(SECTORS as i64) as usize
}

impl LaneSegments {
    /// The segments of `scene`'s lanes that vehicles drive on (lanes without
    /// a type count as such).
    pub fn new(scene: &Scene) -> Self {
        let mut segments = Vec::new();
        for lane in &scene.lanes {
            if matches!(
                lane.lane_type,
                Some(LaneType::Pedestrian) | Some(LaneType::Crossing)
            ) {
                continue;
            }
            for w in lane.centerline.windows(2) {
                let d = [w[1][0] - w[0][0], w[1][1] - w[0][1]];
                let length_m = d[0].hypot(d[1]);
                // No real lane segment is longer than MAX_SEGMENT_M; a
                // broken map's would take the memory of its pieces.
                if !(length_m > 1e-6 && length_m <= MAX_SEGMENT_M) {
                    continue;
                }
                // Pieces of at most PIECE_M, so that a grid query reaches
                // only the cells near a point, whatever the lanes' lengths.
                let u = [d[0] / length_m, d[1] / length_m];
                let pieces = (length_m / PIECE_M).ceil().max(1.0);
                let piece_m = length_m / pieces;
                for i in 0..pieces as usize {
                    let s = i as f64 * piece_m;
                    segments.push(Segment {
                        a: [w[0][0] + s * u[0], w[0][1] + s * u[1]],
                        u,
                        length_m: piece_m,
                    });
                }
            }
        }
        let reach_m = segments
            .iter()
            .map(|s| 0.5 * s.length_m)
            .fold(0.0, f64::max);
        let mut members = vec![Vec::new(); SECTORS];
        for (i, s) in segments.iter().enumerate() {
            members[sector_of(s.u)].push(i);
        }
        let sectors = members
            .into_iter()
            .map(|ids| {
                let mids = ids.iter().map(|&i| {
                    let s = &segments[i];
                    [
                        s.a[0] + 0.5 * s.length_m * s.u[0],
                        s.a[1] + 0.5 * s.length_m * s.u[1],
                    ]
                });
                (PointGrid::new(mids, CELL_M), ids)
            })
            .collect();
        Self {
            segments,
            sectors,
            reach_m,
        }
    }

    /// The closest point to `p` on a segment within `cfg.max_offset_m` whose
    /// direction is within `cfg.max_angle_rad` of `dir` (a unit vector).
    pub fn snap(&self, p: [f64; 2], dir: [f64; 2], cfg: &SnapConfig) -> Option<[f64; 2]> {
        let min_cos = cfg.max_angle_rad.cos();
        let max_d2 = cfg.max_offset_m * cfg.max_offset_m;
        let mut best: Option<(f64, [f64; 2])> = None;
        // The sectors that the cone of directions within the angle touches.
        let heading = dir[1].atan2(dir[0]);
        let half = cfg.max_angle_rad.min(std::f64::consts::PI);
        let first = ((heading - half) / SECTOR_RAD).floor() as i64;
        let last = ((heading + half) / SECTOR_RAD).floor() as i64;
        let count = (last - first + 1).min(SECTORS as i64);
        for k in first..first + count {
            let (grid, ids) = &self.sectors[k.rem_euclid(SECTORS as i64) as usize];
            grid.for_each_candidate(p, cfg.max_offset_m + self.reach_m, |j| {
                let s = &self.segments[ids[j]];
                if s.u[0] * dir[0] + s.u[1] * dir[1] < min_cos {
                    return;
                }
                let along =
                    ((p[0] - s.a[0]) * s.u[0] + (p[1] - s.a[1]) * s.u[1]).clamp(0.0, s.length_m);
                let q = [s.a[0] + along * s.u[0], s.a[1] + along * s.u[1]];
                let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
                if d2 <= max_d2 && best.is_none_or(|(bd2, _)| d2 < bd2) {
                    best = Some((d2, q));
                }
            });
        }
        best.map(|(_, q)| q)
    }
}

/// Whether lane snapping applies to an agent of `kind`.
fn snaps(kind: AgentKind) -> bool {
    !matches!(kind, AgentKind::Pedestrian | AgentKind::Bicycle)
}

/// Every this many steps (and at the last) a point is snapped; the points
/// between move by the blend of their neighbours' moves (a third of the
/// lane queries, and the same moves where the lane is straight).
const SNAP_EVERY: usize = 3;

/// Steps shorter than this keep the previous direction of travel, metres.
const MIN_STEP_M: f64 = 0.05;

/// Snaps every mode of `pred` (the forecast of `agent`) onto `lanes`.
pub fn snap_agent(
    agent: &SceneAgent,
    pred: &mut AgentPrediction,
    lanes: &LaneSegments,
    cfg: &SnapConfig,
) {
    if !snaps(agent.kind) {
        return;
    }
    let Some(now) = agent.current() else {
        return;
    };
    let mut moves = Vec::new();
    for mode in &mut pred.modes {
        // The move of every SNAP_EVERY-th point (and the last), by step.
        moves.clear();
        let mut prev = [now.x_m, now.y_m];
        let mut dir = [now.heading_rad.cos(), now.heading_rad.sin()];
        let mut travel_m = 0.0;
        let last = mode.len().saturating_sub(1);
        for (t, p) in mode.iter().enumerate() {
            let d = [p[0] - prev[0], p[1] - prev[1]];
            let n = d[0].hypot(d[1]);
            if n > MIN_STEP_M {
                dir = [d[0] / n, d[1] / n];
            }
            travel_m += n;
            prev = *p;
            if (t + 1) % SNAP_EVERY != 0 && t != last {
                continue;
            }
            let w = if cfg.ramp_m > 0.0 {
                (travel_m / cfg.ramp_m).min(1.0)
            } else {
                1.0
            };
            let m = lanes
                .snap(*p, dir, cfg)
                .map_or([0.0, 0.0], |q| [w * (q[0] - p[0]), w * (q[1] - p[1])]);
            moves.push((t, m));
        }
        // The points between move by the straight blend of the moves on
        // either side (none at t = 0).
        let mut before: (f64, [f64; 2]) = (-1.0, [0.0, 0.0]);
        let mut next = moves.iter().copied();
        let mut after = next.next();
        for (t, p) in mode.iter_mut().enumerate() {
            let Some((ta, ma)) = after else {
                break;
            };
            let f = (t as f64 - before.0) / (ta as f64 - before.0);
            let m = [
                before.1[0] + f * (ma[0] - before.1[0]),
                before.1[1] + f * (ma[1] - before.1[1]),
            ];
            *p = [p[0] + m[0], p[1] + m[1]];
            if t == ta {
                before = (ta as f64, ma);
                after = next.next();
            }
        }
    }
}

/// Another predictor with its vehicles' modes snapped onto the scene's
/// lanes.
pub struct LaneSnap {
    inner: Box<dyn Predictor>,
    cfg: SnapConfig,
    info: PredictorInfo,
}

impl LaneSnap {
    /// `inner` snapped under `cfg`; its info says the offset.
    pub fn new(inner: Box<dyn Predictor>, cfg: SnapConfig) -> Self {
        let info = PredictorInfo {
            lane_snap_m: Some(cfg.max_offset_m),
            ..inner.info()
        };
        Self { inner, cfg, info }
    }
}

impl Predictor for LaneSnap {
    fn name(&self) -> &str {
        &self.info.name
    }

    fn info(&self) -> PredictorInfo {
        self.info.clone()
    }

    fn uses_lanes(&self) -> bool {
        true
    }

    fn uses_signals(&self) -> bool {
        self.inner.uses_signals()
    }

    fn predict(&self, scene: &Scene) -> Result<Prediction, PredictError> {
        let mut pred = self.inner.predict(scene)?;
        let lanes = LaneSegments::new(scene);
        crate::in_pool(|| {
            scene
                .agents
                .par_iter()
                .zip(pred.agents.par_iter_mut())
                .for_each(|(agent, p)| snap_agent(agent, p, &lanes, &self.cfg));
        });
        Ok(pred)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{AgentState, SceneLane};
    use std::sync::Arc;

    fn lane(id: &str, centerline: Vec<[f64; 2]>, lane_type: Option<LaneType>) -> Arc<SceneLane> {
        Arc::new(SceneLane {
            id: id.into(),
            centerline,
            width_m: 3.2,
            is_intersection: false,
            lane_type,
            ..SceneLane::default()
        })
    }

    fn agent(kind: AgentKind, speed_mps: f64) -> SceneAgent {
        let state = AgentState {
            x_m: 0.0,
            y_m: 0.0,
            heading_rad: 0.0,
            speed_mps,
            valid: true,
        };
        SceneAgent {
            id: "a".into(),
            kind,
            length_m: 4.5,
            width_m: 1.8,
            history: vec![state; crate::T_OBS],
        }
    }

    fn prediction(mode: Vec<[f64; 2]>) -> AgentPrediction {
        AgentPrediction {
            id: "a".into(),
            modes: vec![mode],
            scales_m: Vec::new(),
            probabilities: vec![1.0],
            goals: Vec::new(),
            waypoints: Vec::new(),
        }
    }

    /// A mode along +x at 10 m/s drifting sideways by `drift_mps`.
    fn drifting(drift_mps: f64) -> Vec<[f64; 2]> {
        (1..=crate::T_PRED)
            .map(|t| {
                let s = t as f64 * crate::DT_S;
                [10.0 * s, drift_mps * s]
            })
            .collect()
    }

    fn scene(lanes: Vec<Arc<SceneLane>>) -> Scene {
        Scene {
            time_s: 0.0,
            agents: Vec::new(),
            lanes,
        }
    }

    #[test]
    fn a_drifting_mode_moves_back_onto_its_lane_sideways_only() {
        let s = scene(vec![
            lane(
                "east",
                vec![[-10.0, 0.0], [20.0, 0.0], [50.0, 0.0]],
                Some(LaneType::Vehicle),
            ),
            // The opposite carriageway, nearer the drifted points: not taken.
            lane(
                "west",
                vec![[50.0, 1.5], [-10.0, 1.5]],
                Some(LaneType::Vehicle),
            ),
        ]);
        let lanes = LaneSegments::new(&s);
        let cfg = SnapConfig::default();
        let mut p = prediction(drifting(0.6));
        snap_agent(&agent(AgentKind::Passenger, 10.0), &mut p, &lanes, &cfg);
        let before = drifting(0.6);
        for (t, (q, b)) in p.modes[0].iter().zip(&before).enumerate() {
            assert!(
                (q[0] - b[0]).abs() < 1e-9,
                "step {t}: along moved {q:?} {b:?}"
            );
            // Past the 3 m ramp (from step 3) the point is on the centre line.
            if t >= 2 {
                assert!(q[1].abs() < 1e-9, "step {t}: {q:?}");
            } else {
                assert!(q[1].abs() < b[1], "step {t}: {q:?} {b:?}");
            }
        }
    }

    #[test]
    fn far_points_people_and_sidewalks_stay_put() {
        let road = lane(
            "east",
            vec![[-10.0, 0.0], [50.0, 0.0]],
            Some(LaneType::Vehicle),
        );
        let walk = lane(
            "walk",
            vec![[-10.0, 0.5], [50.0, 0.5]],
            Some(LaneType::Pedestrian),
        );
        let cfg = SnapConfig::default();
        // 1 m/s sideways ends 3 m off: the last steps are beyond 2.5 m.
        let lanes = LaneSegments::new(&scene(vec![road]));
        let mut p = prediction(drifting(1.0));
        snap_agent(&agent(AgentKind::Passenger, 10.0), &mut p, &lanes, &cfg);
        assert_eq!(p.modes[0][29], drifting(1.0)[29]);
        assert_eq!(p.modes[0][20][1], 0.0);
        // A pedestrian or a bicycle is never snapped.
        for kind in [AgentKind::Pedestrian, AgentKind::Bicycle] {
            let mut p = prediction(drifting(0.6));
            snap_agent(&agent(kind, 10.0), &mut p, &lanes, &cfg);
            assert_eq!(p.modes[0], drifting(0.6), "{kind:?}");
        }
        // A sidewalk is no lane to snap to.
        let lanes = LaneSegments::new(&scene(vec![walk]));
        let mut p = prediction(drifting(0.6));
        snap_agent(&agent(AgentKind::Passenger, 10.0), &mut p, &lanes, &cfg);
        assert_eq!(p.modes[0], drifting(0.6));
    }

    #[test]
    fn a_parked_vehicle_stays_where_it_is() {
        let lanes = LaneSegments::new(&scene(vec![lane(
            "east",
            vec![[-10.0, 1.0], [50.0, 1.0]],
            None,
        )]));
        let mut p = prediction(vec![[0.0, 0.0]; crate::T_PRED]);
        snap_agent(
            &agent(AgentKind::Bus, 0.0),
            &mut p,
            &lanes,
            &SnapConfig::default(),
        );
        assert_eq!(p.modes[0], vec![[0.0, 0.0]; crate::T_PRED]);
    }

    #[test]
    fn offsets_are_checked() {
        assert_eq!(SnapConfig::with_max_offset(0.0), Ok(None));
        assert_eq!(
            SnapConfig::with_max_offset(1.0).map(|c| c.map(|c| c.max_offset_m)),
            Ok(Some(1.0))
        );
        assert!(SnapConfig::with_max_offset(-1.0).is_err());
        assert!(SnapConfig::with_max_offset(f64::NAN).is_err());
    }
}
