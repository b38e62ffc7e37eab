//! The path the ego's route gives it through the network: from its position
//! along its lane, through the junctions' internal lanes, onto the next
//! edges of its route, as one polyline with its lanes' speed limits for the
//! [`super::planner`].

use crate::net::{Lane, RoadMap};

use super::planner::PathAhead;

/// Most internal lanes chained inside one junction.
const MAX_INTERNAL_CHAIN: usize = 4;

/// The index of the segment of `line` nearest to `p` and the point on it.
fn project(line: &[[f64; 2]], p: [f64; 2]) -> (usize, [f64; 2]) {
    let mut best = (0, line[0], f64::INFINITY);
    for (i, w) in line.windows(2).enumerate() {
        let (a, b) = (w[0], w[1]);
        let d = [b[0] - a[0], b[1] - a[1]];
        let len2 = d[0] * d[0] + d[1] * d[1];
        let t = if len2 > 0.0 {
            (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = [a[0] + t * d[0], a[1] + t * d[1]];
        let dist2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
        if dist2 < best.2 {
            best = (i, q, dist2);
        }
    }
    (best.0, best.1)
}

/// From `lane`, the chain of lanes (internal ones, then a lane of edge
/// `next_edge`) a vehicle drives into, or `None` when `lane` does not lead
/// there. The first internal successor that does wins (sorted ids).
fn chain_to<'m>(map: &'m RoadMap, lane: &Lane, next_edge: &str) -> Option<Vec<&'m Lane>> {
    fn walk<'m>(
        map: &'m RoadMap,
        lane: &Lane,
        next_edge: &str,
        depth: usize,
    ) -> Option<Vec<&'m Lane>> {
        for id in &lane.successors {
            let Some(succ) = map.lane(id.as_str()) else {
                continue;
            };
            if !succ.is_internal() {
                if succ.edge.as_str() == next_edge {
                    return Some(vec![succ]);
                }
                continue;
            }
            if depth < MAX_INTERNAL_CHAIN {
                if let Some(mut rest) = walk(map, succ, next_edge, depth + 1) {
                    rest.insert(0, succ);
                    return Some(rest);
                }
            }
        }
        None
    }
    walk(map, lane, next_edge, 0)
}

/// The ego's path: from `position` (metres) on lane `lane_id`, along the
/// edges of `route` that follow the lane's edge, until it is at least
/// `min_length_m` long or the route ends. Where the current lane does not
/// lead onto the next edge (SUMO will change lanes first), the path goes
/// through the first lane of the edge that does. `None` for an unknown lane
/// or a path shorter than a few centimetres.
pub fn route_path(
    map: &RoadMap,
    lane_id: &str,
    position: [f64; 2],
    route: &[String],
    min_length_m: f64,
) -> Option<PathAhead> {
    let mut lane = map.lane(lane_id)?;
    let (seg, start) = project(&lane.centerline, position);
    let mut points = vec![start];
    points.extend_from_slice(&lane.centerline[seg + 1..]);
    // The speed limit from each point to the next: its lane's.
    let mut limits_mps = vec![lane.speed_mps; points.len()];
    let mut length_m = polyline_length(&points);
    // Where the lane's edge is on the route (internal lanes: the edge the
    // junction leads to comes next).
    let mut next = if lane.is_internal() {
        None
    } else {
        route
            .iter()
            .position(|e| e == lane.edge.as_str())
            .map(|i| i + 1)
    };
    while length_m < min_length_m {
        let chain = if lane.is_internal() {
            // Follow the junction to the first normal lane on the route.
            let mut chain = Vec::new();
            let mut cur = lane;
            while cur.is_internal() && chain.len() <= MAX_INTERNAL_CHAIN {
                let Some(succ) = cur.successors.iter().find_map(|id| map.lane(id.as_str())) else {
                    break;
                };
                chain.push(succ);
                cur = succ;
            }
            if !cur.is_internal() {
                next = route
                    .iter()
                    .position(|e| e == cur.edge.as_str())
                    .map(|i| i + 1);
            }
            chain
        } else {
            let Some(next_edge) = next.and_then(|i| route.get(i)) else {
                break;
            };
            let direct = chain_to(map, lane, next_edge);
            let chain = direct.or_else(|| {
                map.lanes()
                    .iter()
                    .filter(|l| l.edge == lane.edge && l.id != lane.id)
                    .find_map(|l| chain_to(map, l, next_edge))
            });
            next = next.map(|i| i + 1);
            match chain {
                Some(c) => c,
                None => break,
            }
        };
        let Some(&last) = chain.last() else { break };
        for l in &chain {
            points.extend_from_slice(&l.centerline);
            limits_mps.resize(points.len(), l.speed_mps);
        }
        length_m = polyline_length(&points);
        lane = last;
    }
    PathAhead::with_limits(&points, &limits_mps)
}

fn polyline_length(points: &[[f64; 2]]) -> f64 {
    points
        .windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn grid4() -> RoadMap {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios/grid4/grid4.net.xml");
        RoadMap::from_file(&p).unwrap()
    }

    /// A two-edge route through one junction of grid4: a lane of the first
    /// edge, the edge the junction leads to (straight on or turning).
    fn route_through_a_junction(map: &RoadMap) -> (String, Vec<String>) {
        for lane in map
            .lanes()
            .iter()
            .filter(|l| !l.is_internal() && l.index == 0)
        {
            for s in &lane.successors {
                let Some(internal) = map.lane(s.as_str()) else {
                    continue;
                };
                let normal = internal
                    .successors
                    .iter()
                    .filter_map(|id| map.lane(id.as_str()))
                    .find(|l| !l.is_internal());
                if let Some(n) = normal {
                    if n.length_m > 100.0 && lane.length_m > 100.0 {
                        return (
                            lane.id.to_string(),
                            vec![lane.edge.to_string(), n.edge.to_string()],
                        );
                    }
                }
            }
        }
        panic!("grid4 has no junction with two long edges");
    }

    #[test]
    fn the_path_follows_the_route_through_the_junction() {
        let map = grid4();
        let (lane_id, route) = route_through_a_junction(&map);
        let lane = map.lane(&lane_id).unwrap();
        let mid = lane.centerline[0];
        let want_m = polyline_length(&lane.centerline) + 50.0;
        let path = route_path(&map, &lane_id, mid, &route, want_m).unwrap();
        assert!(path.length_m() >= want_m, "{}", path.length_m());
        // It ends on the route's second edge, not somewhere else.
        let end = path.pose_at(path.length_m());
        let (on, d) = map
            .nearest_lane_where([end.x_m, end.y_m], |l| !l.is_internal())
            .unwrap();
        assert!(d < 0.5, "{d}");
        assert_eq!(map.lane(on.as_str()).unwrap().edge.as_str(), route[1]);
        let start = path.pose_at(0.0);
        assert!((start.x_m - mid[0]).hypot(start.y_m - mid[1]) < 1e-9);
    }

    #[test]
    fn the_path_stops_where_the_route_ends_and_unknown_lanes_are_none() {
        let map = grid4();
        let (lane_id, route) = route_through_a_junction(&map);
        let lane = map.lane(&lane_id).unwrap();
        let only_first = &route[..1];
        let path = route_path(&map, &lane_id, lane.centerline[0], only_first, 1000.0).unwrap();
        assert!((path.length_m() - polyline_length(&lane.centerline)).abs() < 1e-6);
        assert!(route_path(&map, "no_such_lane", [0.0, 0.0], &route, 10.0).is_none());
    }
}
