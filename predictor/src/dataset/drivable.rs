//! The drivable-area query of the off-road metrics (HOR, SOR) for maps given
//! as polygons: a point is drivable when it lies inside any polygon.

use parry2d_f64::math::Point;

use super::map::Av2Map;
use crate::geometry::{point_in_polygon, polygon_points};
use crate::metrics::DrivableArea;

/// One simple polygon with its bounding box.
#[derive(Debug, Clone, PartialEq)]
struct Polygon {
    /// `[P, 2]` vertices, world frame, not repeated at the end.
    points: Vec<Point<f64>>,
    min: [f64; 2],
    max: [f64; 2],
}

impl Polygon {
    fn new(points: Vec<[f64; 2]>) -> Option<Self> {
        if points.len() < 3 {
            return None;
        }
        let mut min = [f64::INFINITY; 2];
        let mut max = [f64::NEG_INFINITY; 2];
        for p in &points {
            for d in 0..2 {
                min[d] = min[d].min(p[d]);
                max[d] = max[d].max(p[d]);
            }
        }
        Some(Polygon {
            points: polygon_points(&points),
            min,
            max,
        })
    }

    fn contains(&self, q: [f64; 2]) -> bool {
        if q[0] < self.min[0] || q[0] > self.max[0] || q[1] < self.min[1] || q[1] > self.max[1] {
            return false;
        }
        point_in_polygon(q, &self.points)
    }
}

/// A union of polygons (drivable areas, lane areas, junction shapes).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DrivablePolygons {
    polygons: Vec<Polygon>,
}

impl DrivablePolygons {
    /// From `[M][P, 2]` polygons; those with fewer than 3 points are ignored.
    pub fn from_polygons(polygons: impl IntoIterator<Item = Vec<[f64; 2]>>) -> Self {
        DrivablePolygons {
            polygons: polygons.into_iter().filter_map(Polygon::new).collect(),
        }
    }

    /// The drivable area of an AV2 map: its drivable-area polygons united with
    /// every lane segment's area (left boundary, then the right one reversed),
    /// so maps whose drivable areas leave out some lanes still work.
    pub fn from_av2_map(map: &Av2Map) -> Self {
        let areas = map
            .drivable_areas
            .values()
            .map(|a| a.area_boundary.iter().map(|p| p.xy()).collect::<Vec<_>>());
        let lanes = map.lane_segments.values().map(|l| l.polygon_xy());
        Self::from_polygons(areas.chain(lanes))
    }

    /// The walkable area of a harvested map (its `walkable_areas`: sidewalks,
    /// crossings, shared lanes, walking areas), against which pedestrians are
    /// scored off-road; `None` for a map without one (AV2's own archives).
    pub fn walkable_from_av2_map(map: &Av2Map) -> Option<Self> {
        if map.walkable_areas.is_empty() {
            return None;
        }
        let areas = map
            .walkable_areas
            .values()
            .map(|a| a.area_boundary.iter().map(|p| p.xy()).collect::<Vec<_>>());
        Some(Self::from_polygons(areas))
    }

    /// Number of polygons.
    pub fn len(&self) -> usize {
        self.polygons.len()
    }

    pub fn is_empty(&self) -> bool {
        self.polygons.is_empty()
    }

    /// True when `xy_m` lies inside any polygon.
    pub fn contains_point_xy(&self, xy_m: [f64; 2]) -> bool {
        self.polygons.iter().any(|p| p.contains(xy_m))
    }
}

impl DrivableArea for DrivablePolygons {
    fn contains_point(&self, xy_m: [f64; 2]) -> bool {
        self.contains_point_xy(xy_m)
    }
}
