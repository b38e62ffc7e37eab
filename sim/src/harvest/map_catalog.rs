//! Every map element of a network in AV2 form (lane segments, drivable
//! areas, pedestrian crossings, and destine's walkable areas), computed once
//! per run; a window's map archive is the subset near its agents.

use std::collections::{BTreeSet, HashMap};

use destine_predictor::dataset::{
    Av2DrivableArea, Av2LaneSegment, Av2LaneType, Av2Map, Av2PedestrianCrossing, Av2Point,
};

use super::av2_lane_id;
use crate::net::{EdgeFunction, Lane, LaneId, RoadMap, VehicleClass};

/// Every map element of a network in AV2 form, computed once per run; a
/// window's archive is the subset near its agents.
pub(super) struct MapCatalog {
    /// Per network lane: its lane segment (lanes some vehicle may use, not
    /// crossings or walking areas).
    lane_segments: Vec<Option<Av2LaneSegment>>,
    /// Per network lane: its drivable-area polygon (the lane outline).
    lane_areas: Vec<Option<Vec<Av2Point>>>,
    /// Per network lane: the crossing it is, if it is one.
    crossings: Vec<Option<Av2PedestrianCrossing>>,
    /// Per network lane: its walkable-area polygon, if people may walk on
    /// it (a lane's outline, a walking area's shape), as the closed loop's
    /// walkable area has it.
    walk_areas: Vec<Option<Vec<Av2Point>>>,
    index_of: HashMap<LaneId, usize>,
    /// Junctions with an outline: (centre, reach = max distance of the
    /// outline from the centre, drivable area).
    junctions: Vec<([f64; 2], f64, Av2DrivableArea)>,
}

fn lane_type(lane: &Lane) -> Av2LaneType {
    let only = |c: VehicleClass| {
        lane.allows(c) && !lane.allows(VehicleClass::Passenger) && !lane.allows(VehicleClass::Truck)
    };
    if only(VehicleClass::Bus) {
        Av2LaneType::Bus
    } else if only(VehicleClass::Bicycle) && !lane.allows(VehicleClass::Bus) {
        Av2LaneType::Bike
    } else {
        Av2LaneType::Vehicle
    }
}

fn points(line: &[[f64; 2]]) -> Vec<Av2Point> {
    line.iter().copied().map(Av2Point::from_xy).collect()
}

/// Derived geometry (boundaries, outlines) is stored to the millimetre: the
/// network's own shapes have centimetres, and full doubles would triple the
/// size of the archives.
fn round_mm(p: &mut [Av2Point]) {
    for q in p {
        q.x = (q.x * 1000.0).round() / 1000.0;
        q.y = (q.y * 1000.0).round() / 1000.0;
    }
}

fn points_mm(line: &[[f64; 2]]) -> Vec<Av2Point> {
    let mut v = points(line);
    round_mm(&mut v);
    v
}

impl MapCatalog {
    pub(super) fn new(net: &RoadMap) -> Self {
        let lanes = net.lanes();
        let index_of: HashMap<LaneId, usize> = lanes
            .iter()
            .enumerate()
            .map(|(i, l)| (l.id.clone(), i))
            .collect();
        let is_segment = |l: &Lane| {
            l.is_drivable()
                && matches!(l.function, EdgeFunction::Normal | EdgeFunction::Internal)
                && l.centerline.len() >= 2
        };
        let by_edge_index: HashMap<(&str, usize), usize> = lanes
            .iter()
            .enumerate()
            .filter(|(_, l)| is_segment(l))
            .map(|(i, l)| ((l.edge.as_str(), l.index), i))
            .collect();
        let segment_ids = |ids: &[LaneId]| -> Vec<u64> {
            let mut v: Vec<u64> = ids
                .iter()
                .filter_map(|id| index_of.get(id))
                .filter(|&&i| is_segment(&lanes[i]))
                .map(|&i| av2_lane_id(i))
                .collect();
            v.sort_unstable();
            v.dedup();
            v
        };
        let mut lane_segments = Vec::with_capacity(lanes.len());
        let mut lane_areas = Vec::with_capacity(lanes.len());
        let mut crossings = Vec::with_capacity(lanes.len());
        let walk_areas = lanes
            .iter()
            .map(|lane| {
                if lane.function == EdgeFunction::WalkingArea {
                    (lane.centerline.len() >= 3).then(|| points_mm(&lane.centerline))
                } else {
                    (lane.allows(VehicleClass::Pedestrian) && lane.centerline.len() >= 2)
                        .then(|| points_mm(&lane.outline()))
                }
            })
            .collect();
        for (i, lane) in lanes.iter().enumerate() {
            if lane.function == EdgeFunction::Crossing && lane.centerline.len() >= 2 {
                crossings.push(Some(Av2PedestrianCrossing {
                    edge1: points_mm(&lane.right_boundary()),
                    edge2: points_mm(&lane.left_boundary()),
                    id: av2_lane_id(i),
                }));
            } else {
                crossings.push(None);
            }
            if !is_segment(lane) {
                lane_segments.push(None);
                lane_areas.push(None);
                continue;
            }
            let mut seg = Av2LaneSegment::from_centerline(
                av2_lane_id(i),
                &lane.centerline,
                lane.width_m,
                lane.is_internal(),
                lane_type(lane),
            );
            let neighbour = |index: Option<usize>| {
                index
                    .and_then(|k| by_edge_index.get(&(lane.edge.as_str(), k)))
                    .map(|&j| av2_lane_id(j))
            };
            round_mm(&mut seg.left_lane_boundary);
            round_mm(&mut seg.right_lane_boundary);
            seg.left_neighbor_id = neighbour(lane.index.checked_add(1));
            seg.right_neighbor_id = neighbour(lane.index.checked_sub(1));
            seg.successors = segment_ids(&lane.successors);
            seg.predecessors = segment_ids(&lane.predecessors);
            seg.speed_limit_mps = Some(lane.speed_mps);
            if !lane.is_internal() {
                let mark = |n: Option<u64>| {
                    if n.is_some() {
                        "DASHED_WHITE"
                    } else {
                        "SOLID_WHITE"
                    }
                };
                seg.left_lane_mark_type = mark(seg.left_neighbor_id).to_owned();
                seg.right_lane_mark_type = mark(seg.right_neighbor_id).to_owned();
            }
            lane_segments.push(Some(seg));
            lane_areas.push(Some(points_mm(&lane.outline())));
        }
        let junction_base = lanes.len() as u64;
        let junctions = net
            .junctions()
            .iter()
            .enumerate()
            .filter(|(_, j)| j.outline.len() >= 3)
            .map(|(k, j)| {
                let reach_m = j
                    .outline
                    .iter()
                    .map(|p| (p[0] - j.position[0]).hypot(p[1] - j.position[1]))
                    .fold(0.0, f64::max);
                let area = Av2DrivableArea {
                    area_boundary: points_mm(&j.outline),
                    id: junction_base + k as u64,
                };
                (j.position, reach_m, area)
            })
            .collect();
        MapCatalog {
            lane_segments,
            lane_areas,
            crossings,
            walk_areas,
            index_of,
            junctions,
        }
    }

    /// The archive of the map elements within `radius_m` of any of `points`,
    /// with the walkable areas when `walkable` (windows with people: the
    /// area is only for scoring them).
    pub(super) fn map_near(
        &self,
        net: &RoadMap,
        points: &[[f64; 2]],
        radius_m: f64,
        walkable: bool,
    ) -> Av2Map {
        let mut selected: BTreeSet<usize> = BTreeSet::new();
        for p in points {
            for (lane, _) in net.lanes_within_with_distance(*p, radius_m) {
                if let Some(&i) = self.index_of.get(&lane.id) {
                    selected.insert(i);
                }
            }
        }
        let mut map = Av2Map::default();
        for &i in &selected {
            if let Some(seg) = &self.lane_segments[i] {
                map.insert_lane(seg.clone());
            }
            if let Some(area) = &self.lane_areas[i] {
                if area.len() >= 3 {
                    map.drivable_areas.insert(
                        av2_lane_id(i),
                        Av2DrivableArea {
                            area_boundary: area.clone(),
                            id: av2_lane_id(i),
                        },
                    );
                }
            }
            if let Some(c) = &self.crossings[i] {
                map.pedestrian_crossings.insert(c.id, c.clone());
            }
            if let Some(area) = self
                .walk_areas
                .get(i)
                .and_then(Option::as_ref)
                .filter(|_| walkable)
            {
                map.walkable_areas.insert(
                    av2_lane_id(i),
                    Av2DrivableArea {
                        area_boundary: area.clone(),
                        id: av2_lane_id(i),
                    },
                );
            }
        }
        for (centre, reach_m, area) in &self.junctions {
            let limit = radius_m + reach_m;
            if points
                .iter()
                .any(|p| (p[0] - centre[0]).hypot(p[1] - centre[1]) <= limit)
            {
                map.drivable_areas.insert(area.id, area.clone());
            }
        }
        map
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use destine_predictor::config::PredictorConfig;
    use destine_predictor::dataset::{lanes_from_map, CenterlineSource};
    use destine_predictor::features::{kept_lane_features, LANE_FEATURES};
    use destine_predictor::sample::{synthetic_track, SyntheticMotion};
    use destine_predictor::{AgentKind, LaneType, Scene, SceneAgent, SceneLane};

    /// The lane inputs of an agent under `cfg` are the same whether its
    /// lanes come from a harvested map archive (training) or from the network
    /// as the driver gathers them (closed loop): same vectors, same topology
    /// features, widths to the archive's millimetres. Returns how many agents
    /// were compared (one on every `step`-th lane) and how many of their lane
    /// rows are crossings.
    fn same_lane_inputs(net_file: &str, cfg: &PredictorConfig, step: usize) -> (usize, usize) {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios")
            .join(net_file);
        let net = RoadMap::from_file(path).unwrap();
        let catalog = MapCatalog::new(&net);
        let crossing_column = LANE_FEATURES + LaneType::Crossing.index();
        let mut crossing_rows = 0;
        let mut compared = 0;
        let mut worst_width_m = 0.0f64;
        for lane in net
            .lanes()
            .iter()
            .filter(|l| l.function == EdgeFunction::Normal && l.allows(VehicleClass::Passenger))
            .step_by(step)
        {
            let (p, q) = (lane.centerline[0], lane.centerline[1]);
            let mid = [(p[0] + q[0]) / 2.0, (p[1] + q[1]) / 2.0];
            let heading = (q[1] - p[1]).atan2(q[0] - p[0]);
            let (history, _) = synthetic_track(
                [mid[0], mid[1], heading],
                12.0,
                SyntheticMotion::Straight,
                1.0,
            );
            let scene = |lanes: Vec<SceneLane>| Scene {
                time_s: 0.0,
                agents: vec![SceneAgent {
                    id: "a".into(),
                    kind: AgentKind::Passenger,
                    length_m: 4.5,
                    width_m: 1.8,
                    history: history.clone(),
                }],
                lanes: lanes.into_iter().map(std::sync::Arc::new).collect(),
            };
            let closed_loop = scene(
                net.lanes_within_with_distance(mid, 50.0)
                    .into_iter()
                    .map(|(l, _)| l.to_scene_lane())
                    .collect(),
            );
            let archive = catalog.map_near(&net, &[mid], 50.0, false);
            let harvested = scene(lanes_from_map(&archive, CenterlineSource::default()));
            // Every feature to 1e-2 (decimetres of position) but the width
            // (index 4), which the archive derives from its mitred
            // boundaries and so reads up to ~6 % wider on sharp curves
            // (3.38 m for a 3.2 m lane): compared after, to 0.25 m.
            let rows = |s: &Scene| -> Vec<(Vec<i64>, f64)> {
                let mut v: Vec<(Vec<i64>, f64)> = kept_lane_features(cfg, s)[0]
                    .iter()
                    .map(|r| {
                        let key = r
                            .iter()
                            .enumerate()
                            .filter(|(k, _)| *k != 4)
                            .map(|(_, x)| (x * 100.0).round() as i64)
                            .collect();
                        (key, r[4] / (2.0 * destine_predictor::features::POS_SCALE))
                    })
                    .collect();
                v.sort_by(|a, b| a.0.cmp(&b.0));
                v
            };
            let (a, b) = (rows(&closed_loop), rows(&harvested));
            assert_eq!(a.len(), b.len(), "lane {}", lane.id);
            for ((ka, wa), (kb, wb)) in a.iter().zip(&b) {
                assert_eq!(ka, kb, "lane {}", lane.id);
                worst_width_m = worst_width_m.max((wa - wb).abs());
                assert!(
                    (wa - wb).abs() < 0.25,
                    "lane {}: width {wa} vs {wb} m",
                    lane.id
                );
            }
            crossing_rows += kept_lane_features(cfg, &harvested)[0]
                .iter()
                .filter(|r| r[crossing_column] == 1.0)
                .count();
            compared += 1;
        }
        eprintln!(
            "{net_file}: {compared} agents, same lane inputs, {crossing_rows} crossing rows; \
             widths differ by up to {worst_width_m:.3} m"
        );
        (compared, crossing_rows)
    }

    #[test]
    fn harvested_and_closed_loop_lanes_give_the_same_inputs() {
        let (compared, crossing_rows) =
            same_lane_inputs("random/random.net.xml", &PredictorConfig::cpu2(), 7);
        assert!(compared > 20, "{compared}");
        assert_eq!(crossing_rows, 0);
    }

    /// With `lanes_keep_crossings`, the crossings of a network with
    /// sidewalks reach the model the same way from both sources, and the
    /// sidewalks and walking areas reach it from neither.
    #[test]
    fn harvested_and_closed_loop_crossings_give_the_same_inputs() {
        let cfg = PredictorConfig {
            lanes_keep_crossings: true,
            ..PredictorConfig::cpu2()
        };
        let (compared, crossing_rows) = same_lane_inputs("walkers/walkers.net.xml", &cfg, 1);
        assert!(compared > 20, "{compared}");
        assert!(crossing_rows > 0, "no crossing reached the model");
    }
}
