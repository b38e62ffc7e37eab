//! The spatial index of a [`super::RoadMap`]: parry BVHs over the lanes'
//! centre-line segments and over the junction polygons, and the cells
//! ([`super::cells`]) that answer most drivable and walkable queries.

use destine_predictor::geometry::point_in_polygon;
use parry2d_f64::bounding_volume::{Aabb, BoundingVolume};
use parry2d_f64::math::{Point, Vector};
use parry2d_f64::partitioning::{Bvh, BvhBuildStrategy};
use parry2d_f64::query::{PointQuery, PointQueryWithLocation};
use parry2d_f64::shape::{Segment, SegmentPointLocation};

use super::cells::{corners, segment_meets_box, AreaCells, Cell, Verdict};
use super::{EdgeFunction, Junction, Lane, VehicleClass};

/// Points this close to an outline count as inside it (metres).
const TOLERANCE_M: f64 = 1e-9;
/// Marks a polygon among the shapes near a block of cells
/// ([`SpatialIndex::shapes_near`]).
const POLYGON_BIT: u32 = 1 << 31;

/// One segment of one lane's centre line.
struct LaneSegment {
    /// Index of the lane in the map's lane list.
    lane: usize,
    segment: Segment,
    half_width_m: f64,
    /// The box of the whole lane piece ([`LaneSegment::aabb`]).
    bounds: Aabb,
    /// The segment's length and its unit direction (zero for a point),
    /// for [`LaneSegment::against_box`].
    length_m: f64,
    unit: Vector<f64>,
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
    /// The box of the whole lane piece of `segment` (so it serves the area
    /// tests and is a lower bound for distances to the centre line).
    fn aabb(segment: &Segment, half_width_m: f64) -> Aabb {
        Aabb::from_points([segment.a, segment.b]).loosened(half_width_m + TOLERANCE_M)
    }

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

    /// How the box `cell` lies against this piece, decided cheaply and on
    /// the safe side: `Some(true)` when the rectangle along the segment holds
    /// its four corners (the rectangle is convex: the whole box is in the
    /// piece), `None` when the box is too far from the centre line to meet
    /// the piece, else `Some(false)` (it may meet the outline).
    fn against_box(&self, cell: &Aabb) -> Option<bool> {
        let (length_m, u) = (self.length_m, self.unit);
        if length_m <= TOLERANCE_M {
            let holds = corners(cell).iter().all(|c| self.contains(c));
            return Some(holds);
        }
        // Along the segment and across it (signed), from its start.
        let frame = |q: &Point<f64>| {
            let v = q - self.segment.a;
            (v.dot(&u), u.x * v.y - u.y * v.x)
        };
        let centre = cell.center();
        let (along_m, across_m) = frame(&centre);
        let centre_distance_m = if along_m < 0.0 {
            (centre - self.segment.a).norm()
        } else if along_m > length_m {
            (centre - self.segment.b).norm()
        } else {
            across_m.abs()
        };
        // Every point of the box is within its half diagonal of the centre.
        let reach_m = self.half_width_m + TOLERANCE_M + cell.half_extents().norm();
        if centre_distance_m > reach_m {
            return None;
        }
        let in_rectangle = |q: &Point<f64>| {
            let (along_m, across_m) = frame(q);
            (0.0..=length_m).contains(&along_m) && across_m.abs() <= self.half_width_m
        };
        Some(corners(cell).iter().all(in_rectangle))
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
    /// `junctions`' boxes (the leaves of `junction_bvh`).
    junction_boxes: Vec<Aabb>,
    junction_bvh: Bvh,
    /// The walking areas' polygons (their lanes' shapes).
    walking_areas: Vec<Vec<Point<f64>>>,
    walking_area_boxes: Vec<Aabb>,
    walking_area_bvh: Bvh,
    drivable_cells: AreaCells,
    walkable_cells: AreaCells,
}

/// A lane piece or a polygon of an area.
enum Shape<'a> {
    Piece(&'a LaneSegment),
    /// The polygon and its box.
    Polygon(&'a [Point<f64>], &'a Aabb),
}

/// One of the two areas points are tested against.
#[derive(Debug, Clone, Copy)]
enum Area {
    Drivable,
    Walkable,
}

/// `polygons`' boxes and a BVH over them, leaf `i` for polygon `i`.
fn polygon_bvh(polygons: &[Vec<Point<f64>>]) -> (Vec<Aabb>, Bvh) {
    let boxes: Vec<Aabb> = polygons
        .iter()
        .map(|poly| Aabb::from_points(poly.iter().copied()).loosened(TOLERANCE_M))
        .collect();
    let bvh = Bvh::from_iter(
        BvhBuildStrategy::default(),
        boxes.iter().copied().enumerate(),
    );
    (boxes, bvh)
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
                let (segment, half_width_m) = (
                    Segment::new(point(pair[0]), point(pair[1])),
                    0.5 * lane.width_m,
                );
                let d = segment.b - segment.a;
                let length_m = d.norm();
                segments.push(LaneSegment {
                    lane: lane_index,
                    segment,
                    half_width_m,
                    bounds: LaneSegment::aabb(&segment, half_width_m),
                    length_m,
                    unit: if length_m > TOLERANCE_M {
                        d / length_m
                    } else {
                        Vector::zeros()
                    },
                    starts_lane: i == 0,
                    ends_lane: i + 1 == count,
                    drivable: lane.is_drivable(),
                    walkable: !walking_area && lane.allows(VehicleClass::Pedestrian),
                });
            }
        }
        let segment_bvh = Bvh::from_iter(
            BvhBuildStrategy::default(),
            segments.iter().map(|s| s.bounds).enumerate(),
        );
        let subset = |keep: fn(&LaneSegment) -> bool| {
            let chosen: Vec<usize> = (0..segments.len())
                .filter(|&i| keep(&segments[i]))
                .collect();
            let bvh = Bvh::from_iter(
                BvhBuildStrategy::default(),
                chosen.iter().map(|&i| segments[i].bounds).enumerate(),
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
        let (junction_boxes, junction_bvh) = polygon_bvh(&polygons);
        let (walking_area_boxes, walking_area_bvh) = polygon_bvh(&walking_areas);
        let bounds = |subset: &[usize], polygons: &[Vec<Point<f64>>]| {
            subset
                .iter()
                .map(|&i| segments[i].bounds)
                .chain(
                    polygons
                        .iter()
                        .map(|p| Aabb::from_points(p.iter().copied())),
                )
                .reduce(|a, b| a.merged(&b))
        };
        let drivable_cells = AreaCells::new(bounds(&drivable, &polygons));
        let walkable_cells = AreaCells::new(bounds(&walkable, &walking_areas));

        SpatialIndex {
            segments,
            segment_bvh,
            drivable,
            drivable_bvh,
            walkable,
            walkable_bvh,
            junctions: polygons,
            junction_boxes,
            junction_bvh,
            walking_areas,
            walking_area_boxes,
            walking_area_bvh,
            drivable_cells,
            walkable_cells,
        }
    }

    /// The segments (their BVH and index list) and polygons of `area`.
    fn area_parts(&self, area: Area) -> (&Bvh, &[usize], &Bvh, &[Vec<Point<f64>>]) {
        match area {
            Area::Drivable => (
                &self.drivable_bvh,
                &self.drivable,
                &self.junction_bvh,
                &self.junctions,
            ),
            Area::Walkable => (
                &self.walkable_bvh,
                &self.walkable,
                &self.walking_area_bvh,
                &self.walking_areas,
            ),
        }
    }

    /// The shapes of `area` whose boxes meet `bounds`: lane pieces as their
    /// leaf in the area's segment BVH, polygons as their index plus
    /// [`POLYGON_BIT`].
    fn shapes_near(&self, area: Area, bounds: &Aabb) -> Vec<u32> {
        let (bvh, _, polygon_bvh, _) = self.area_parts(area);
        bvh.intersect_aabb(bounds)
            .chain(
                polygon_bvh
                    .intersect_aabb(bounds)
                    .map(|leaf| leaf | POLYGON_BIT),
            )
            .collect()
    }

    /// One entry of the shapes near a block ([`SpatialIndex::shapes_near`]).
    fn shape(&self, area: Area, entry: u32) -> Option<Shape<'_>> {
        let (_, subset, _, polygons) = self.area_parts(area);
        let index = (entry & !POLYGON_BIT) as usize;
        if entry & POLYGON_BIT == 0 {
            subset
                .get(index)
                .and_then(|&i| self.segments.get(i))
                .map(Shape::Piece)
        } else {
            Some(Shape::Polygon(
                polygons.get(index)?,
                self.polygon_box(area, index)?,
            ))
        }
    }

    /// The class of one cell (`cell`: its box) of `area` among the shapes
    /// `near` it ([`SpatialIndex::shapes_near`]): inside when the rectangle
    /// of one lane piece holds its four corners ([`LaneSegment::against_box`])
    /// or when a polygon holds its centre and no edge of that polygon meets
    /// it; outside when no piece comes within reach and no polygon's edge or
    /// inside meets it; else to be checked point by point.
    fn classify_cell(&self, area: Area, cell: &Aabb, near: &[u32]) -> Cell {
        let mut crossed = false;
        for shape in near.iter().filter_map(|&entry| self.shape(area, entry)) {
            match shape {
                Shape::Piece(piece) if piece.bounds.intersects(cell) => {
                    match piece.against_box(cell) {
                        Some(true) => return Cell::Inside,
                        Some(false) => crossed = true,
                        None => {}
                    }
                }
                Shape::Polygon(poly, bounds) if bounds.intersects(cell) => {
                    let mut edges = poly.iter().zip(poly.iter().cycle().skip(1));
                    if edges.any(|(a, b)| segment_meets_box(a, b, cell)) {
                        crossed = true;
                    } else if point_in_polygon([cell.center().x, cell.center().y], poly) {
                        return Cell::Inside;
                    }
                }
                _ => {}
            }
        }
        if crossed {
            Cell::Check
        } else {
            Cell::Outside
        }
    }

    /// The box of polygon `i` of `area`.
    fn polygon_box(&self, area: Area, i: usize) -> Option<&Aabb> {
        match area {
            Area::Drivable => self.junction_boxes.get(i),
            Area::Walkable => self.walking_area_boxes.get(i),
        }
    }

    /// Whether `p` is in `area`: its cell when that decides, else the exact
    /// query over the shapes near the cell (or over the whole area).
    fn in_area(&self, area: Area, p: [f64; 2]) -> bool {
        let cells = match area {
            Area::Drivable => &self.drivable_cells,
            Area::Walkable => &self.walkable_cells,
        };
        match cells.cell(
            p,
            |block| self.shapes_near(area, block),
            |cell, near| self.classify_cell(area, cell, near),
        ) {
            Verdict::Known(inside) => inside,
            Verdict::Among(near) => self.in_shapes(area, near, &point(p)),
            Verdict::Exact => self.in_area_exact(area, p),
        }
    }

    /// Whether `p` is in one of the shapes `near` lists
    /// ([`SpatialIndex::shapes_near`]) whose boxes hold it: the exact query
    /// when `near` holds every shape of `area` whose box holds `p`.
    fn in_shapes(&self, area: Area, near: &[u32], p: &Point<f64>) -> bool {
        near.iter()
            .filter_map(|&entry| self.shape(area, entry))
            .any(|shape| match shape {
                Shape::Piece(piece) => piece.bounds.contains_local_point(p) && piece.contains(p),
                Shape::Polygon(poly, bounds) => {
                    bounds.contains_local_point(p) && point_in_polygon([p.x, p.y], poly)
                }
            })
    }

    fn in_area_exact(&self, area: Area, p: [f64; 2]) -> bool {
        let (bvh, subset, polygon_bvh, polygons) = self.area_parts(area);
        let p = point(p);
        self.on_segments(bvh, subset, &p) || in_polygons(polygon_bvh, polygons, &p)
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
        self.in_area(Area::Drivable, p)
    }

    pub fn is_walkable(&self, p: [f64; 2]) -> bool {
        self.in_area(Area::Walkable, p)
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::net::RoadMap;

    /// The cells never change an answer: on real networks, at random points
    /// and at points a hair inside and outside every lane's edges and ends,
    /// both areas' answers equal the exact queries'. And most points are
    /// decided by their cell.
    #[test]
    fn cells_answer_as_the_exact_queries_do() {
        for net in [
            "grid4/grid4.net.xml",
            "roundabout/roundabout.net.xml",
            "random/random.net.xml",
            "walkers/walkers.net.xml",
            "spider/spider.net.xml",
        ] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../scenarios")
                .join(net);
            let map = RoadMap::from_file(&path).unwrap();
            let index = &map.index;
            let mut points = Vec::new();
            for s in &index.segments {
                let (a, b) = (s.segment.a, s.segment.b);
                let d = b - a;
                let len = d.norm();
                if len < 1e-6 {
                    continue;
                }
                let n = [-d.y / len, d.x / len];
                for t in [0.0, 0.5, 1.0] {
                    let c = a + d * t;
                    for side in [-1.0, 1.0] {
                        for delta in [-1e-3, -1e-7, 0.0, 1e-7, 1e-3, 0.3] {
                            let r = side * (s.half_width_m + delta);
                            points.push([c.x + n[0] * r, c.y + n[1] * r]);
                        }
                    }
                    for delta in [-1e-7, 1e-7, 1e-3] {
                        let e = if t < 0.5 {
                            a - d * (delta / len)
                        } else {
                            b + d * (delta / len)
                        };
                        points.push([e.x, e.y]);
                    }
                }
            }
            let bounds = index
                .segments
                .iter()
                .map(|s| s.bounds)
                .reduce(|a, b| a.merged(&b))
                .unwrap();
            let mut state = 0x9e37_79b9_7f4a_7c15_u64;
            let mut unit = || {
                state = state
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                (state >> 11) as f64 / (1u64 << 53) as f64
            };
            let random_from = points.len();
            for _ in 0..50_000 {
                let x = bounds.mins.x - 5.0 + unit() * (bounds.extents().x + 10.0);
                let y = bounds.mins.y - 5.0 + unit() * (bounds.extents().y + 10.0);
                points.push([x, y]);
            }
            for area in [Area::Drivable, Area::Walkable] {
                let cells = match area {
                    Area::Drivable => &index.drivable_cells,
                    Area::Walkable => &index.walkable_cells,
                };
                let (mut inside, mut checked) = (0usize, 0usize);
                for (i, p) in points.iter().enumerate() {
                    let exact = index.in_area_exact(area, *p);
                    assert_eq!(index.in_area(area, *p), exact, "{net} {area:?} at {p:?}");
                    if i >= random_from && exact {
                        inside += 1;
                        let cell = cells.cell(
                            *p,
                            |b| index.shapes_near(area, b),
                            |c, near| index.classify_cell(area, c, near),
                        );
                        checked += usize::from(!matches!(cell, Verdict::Known(_)));
                    }
                }
                // The fast path answers most points that lie on the area.
                if inside > 0 {
                    assert!(
                        checked * 4 < inside,
                        "{net} {area:?}: {checked} of {inside} points needed the exact query"
                    );
                }
            }
        }
    }
}
