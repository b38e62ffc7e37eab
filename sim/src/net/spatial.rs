//! The spatial index of a [`super::RoadMap`]: parry BVHs over the lanes'
//! centre-line segments and over the junction polygons.

use destine_predictor::geometry::point_in_polygon;
use parry2d_f64::bounding_volume::{Aabb, BoundingVolume};
use parry2d_f64::math::Point;
use parry2d_f64::partitioning::{Bvh, BvhBuildStrategy};
use parry2d_f64::query::{PointQuery, PointQueryWithLocation};
use parry2d_f64::shape::{Segment, SegmentPointLocation};

use super::{EdgeFunction, Junction, Lane, VehicleClass};

/// Points this close to an outline count as inside it (metres).
const TOLERANCE_M: f64 = 1e-9;

/// One segment of one lane's centre line.
struct LaneSegment {
    /// Index of the lane in the map's lane list.
    lane: usize,
    segment: Segment,
    half_width_m: f64,
    /// The segment starts (ends) the lane: its outline is cut flat there
    /// instead of rounded.
    starts_lane: bool,
    ends_lane: bool,
    drivable: bool,
    /// Pedestrians may walk on it (a sidewalk, a crossing, a shared lane);
    /// walking areas are polygons of their own, not segments.
    walkable: bool,
}

impl LaneSegment {
    /// Whether `point` is inside this segment's piece of the lane outline:
    /// the rectangle along the segment, plus a disc of half the width at each
    /// inner vertex of the lane (the round join with the next segment).
    fn contains(&self, point: &Point<f64>) -> bool {
        let (projection, location) = self
            .segment
            .project_local_point_and_get_location(point, true);
        let distance_m = (projection.point - point).norm();
        if distance_m > self.half_width_m + TOLERANCE_M {
            return false;
        }
        match location {
            SegmentPointLocation::OnEdge(_) => true,
            SegmentPointLocation::OnVertex(vertex) => {
                let is_lane_end = if vertex == 0 {
                    self.starts_lane
                } else {
                    self.ends_lane
                };
                // At a lane's ends only the points on the end line itself
                // are inside (the outline is flat there).
                !is_lane_end || self.distance_beyond_end_m(point, vertex) <= TOLERANCE_M
            }
        }
    }

    /// How far `point` lies beyond the segment's end `vertex` (0 = a,
    /// 1 = b), measured along the segment.
    fn distance_beyond_end_m(&self, point: &Point<f64>, vertex: u32) -> f64 {
        let direction = self.segment.b - self.segment.a;
        let length_m = direction.norm();
        if length_m <= TOLERANCE_M {
            return (point - self.segment.a).norm();
        }
        let along_m = (point - self.segment.a).dot(&direction) / length_m;
        if vertex == 0 {
            -along_m
        } else {
            along_m - length_m
        }
    }
}

pub(super) struct SpatialIndex {
    segments: Vec<LaneSegment>,
    segment_bvh: Bvh,
    /// The drivable segments only (leaf `i` is `segments[drivable[i]]`), for
    /// [`SpatialIndex::is_drivable`], which never needs the others.
    drivable: Vec<usize>,
    drivable_bvh: Bvh,
    /// The walkable segments only, as `drivable`.
    walkable: Vec<usize>,
    walkable_bvh: Bvh,
    junctions: Vec<Vec<Point<f64>>>,
    junction_bvh: Bvh,
    /// The walking areas' polygons (their lanes' shapes).
    walking_areas: Vec<Vec<Point<f64>>>,
    walking_area_bvh: Bvh,
}

/// A BVH over `polygons`' boxes, leaf `i` for polygon `i`.
fn polygon_bvh(polygons: &[Vec<Point<f64>>]) -> Bvh {
    let boxes = polygons
        .iter()
        .map(|poly| Aabb::from_points(poly.iter().copied()).loosened(TOLERANCE_M));
    Bvh::from_iter(BvhBuildStrategy::default(), boxes.enumerate())
}

/// Whether `p` is in one of the polygons whose boxes `bvh` holds.
fn in_polygons(bvh: &Bvh, polygons: &[Vec<Point<f64>>], p: &Point<f64>) -> bool {
    bvh.leaves(|node| node.aabb().contains_local_point(p))
        .any(|leaf| {
            polygons
                .get(leaf as usize)
                .is_some_and(|poly| point_in_polygon([p.x, p.y], poly))
        })
}

fn point(p: [f64; 2]) -> Point<f64> {
    Point::new(p[0], p[1])
}

impl SpatialIndex {
    pub fn new(lanes: &[Lane], junctions: &[Junction]) -> SpatialIndex {
        let mut segments = Vec::new();
        let mut walking_areas = Vec::new();
        for (lane_index, lane) in lanes.iter().enumerate() {
            let walking_area = lane.function == EdgeFunction::WalkingArea;
            if walking_area && lane.centerline.len() >= 3 {
                walking_areas.push(lane.centerline.iter().copied().map(point).collect());
            }
            let count = lane.centerline.len().saturating_sub(1);
            for (i, pair) in lane.centerline.windows(2).enumerate() {
                segments.push(LaneSegment {
                    lane: lane_index,
                    segment: Segment::new(point(pair[0]), point(pair[1])),
                    half_width_m: 0.5 * lane.width_m,
                    starts_lane: i == 0,
                    ends_lane: i + 1 == count,
                    drivable: lane.is_drivable(),
                    walkable: !walking_area && lane.allows(VehicleClass::Pedestrian),
                });
            }
        }
        // Boxes hold the whole lane piece, so that they serve the drivable
        // test and are lower bounds for distances to the centre line.
        let segment_box = |s: &LaneSegment| {
            Aabb::from_points([s.segment.a, s.segment.b]).loosened(s.half_width_m + TOLERANCE_M)
        };
        let segment_bvh = Bvh::from_iter(
            BvhBuildStrategy::default(),
            segments.iter().map(segment_box).enumerate(),
        );
        let subset = |keep: fn(&LaneSegment) -> bool| {
            let chosen: Vec<usize> = (0..segments.len())
                .filter(|&i| keep(&segments[i]))
                .collect();
            let bvh = Bvh::from_iter(
                BvhBuildStrategy::default(),
                chosen
                    .iter()
                    .map(|&i| segment_box(&segments[i]))
                    .enumerate(),
            );
            (chosen, bvh)
        };
        let (drivable, drivable_bvh) = subset(|s| s.drivable);
        let (walkable, walkable_bvh) = subset(|s| s.walkable);

        let polygons: Vec<Vec<Point<f64>>> = junctions
            .iter()
            .filter(|j| j.outline.len() >= 3)
            .map(|j| j.outline.iter().copied().map(point).collect())
            .collect();
        let junction_bvh = polygon_bvh(&polygons);
        let walking_area_bvh = polygon_bvh(&walking_areas);

        SpatialIndex {
            segments,
            segment_bvh,
            drivable,
            drivable_bvh,
            walkable,
            walkable_bvh,
            junctions: polygons,
            junction_bvh,
            walking_areas,
            walking_area_bvh,
        }
    }

    /// Whether `p` is on one of the segments `subset` lists, whose boxes
    /// `bvh` holds.
    fn on_segments(&self, bvh: &Bvh, subset: &[usize], p: &Point<f64>) -> bool {
        bvh.leaves(|node| node.aabb().contains_local_point(p))
            .any(|leaf| {
                subset
                    .get(leaf as usize)
                    .and_then(|&i| self.segments.get(i))
                    .is_some_and(|s| s.contains(p))
            })
    }

    pub fn is_drivable(&self, p: [f64; 2]) -> bool {
        let p = point(p);
        self.on_segments(&self.drivable_bvh, &self.drivable, &p)
            || in_polygons(&self.junction_bvh, &self.junctions, &p)
    }

    pub fn is_walkable(&self, p: [f64; 2]) -> bool {
        let p = point(p);
        self.on_segments(&self.walkable_bvh, &self.walkable, &p)
            || in_polygons(&self.walking_area_bvh, &self.walking_areas, &p)
    }

    /// The nearest lane for which `keep` holds, by distance from `p` to its
    /// centre line: `(lane index, distance_m)`.
    pub fn nearest_lane(&self, p: [f64; 2], keep: impl Fn(usize) -> bool) -> Option<(usize, f64)> {
        let p = point(p);
        self.segment_bvh
            .find_best(
                f64::INFINITY,
                |node, _| node.aabb().distance_to_local_point(&p, true),
                |leaf, _| {
                    let s = self.segments.get(leaf as usize)?;
                    keep(s.lane).then(|| s.segment.distance_to_local_point(&p, true))
                },
            )
            .and_then(|(leaf, distance_m)| {
                self.segments
                    .get(leaf as usize)
                    .map(|s| (s.lane, distance_m))
            })
    }

    /// Every lane whose centre line comes within `radius_m` of `p`, as
    /// `(lane index, distance_m)`, nearest first, ties in file order.
    pub fn lanes_within(&self, p: [f64; 2], radius_m: f64) -> Vec<(usize, f64)> {
        let centre = point(p);
        let r = radius_m.max(0.0);
        let query = Aabb::new(
            Point::new(p[0] - r, p[1] - r),
            Point::new(p[0] + r, p[1] + r),
        );
        let mut hits: Vec<(usize, f64)> = self
            .segment_bvh
            .intersect_aabb(&query)
            .filter_map(|leaf| {
                let s = self.segments.get(leaf as usize)?;
                let distance_m = s.segment.distance_to_local_point(&centre, true);
                (distance_m <= r).then_some((s.lane, distance_m))
            })
            .collect();
        // One entry a lane, at its nearest segment.
        hits.sort_unstable_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
        hits.dedup_by_key(|hit| hit.0);
        hits.sort_unstable_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        hits
    }
}
