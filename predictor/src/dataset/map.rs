//! `log_map_archive_<id>.json`: the map of one Argoverse 2 scenario.
//!
//! # Structure (as the real archives have it)
//!
//! ```text
//! {
//!   "drivable_areas":       { "<id>": { "area_boundary": [P...], "id": int } },
//!   "lane_segments":        { "<id>": {
//!       "centerline": [P...],                  (optional; present in the sample)
//!       "id": int, "is_intersection": bool,
//!       "lane_type": "VEHICLE" | "BIKE" | "BUS",
//!       "left_lane_boundary": [P...], "left_lane_mark_type": str,
//!       "left_neighbor_id": int | null, "predecessors": [int],
//!       "right_lane_boundary": [P...], "right_lane_mark_type": str,
//!       "right_neighbor_id": int | null,
//!       "speed_limit_mps": m/s,                (destine's own, optional)
//!       "successors": [int] } },
//!   "pedestrian_crossings": { "<id>": { "edge1": [P...], "edge2": [P...], "id": int } },
//!   "walkable_areas":       { "<id>": { "area_boundary": [P...], "id": int } }
//! }
//! P = { "x": m, "y": m, "z": m }
//! ```
//!
//! `walkable_areas` is destine's own addition (AV2 has no sidewalks): the
//! outlines of the lanes people may walk on (sidewalks, crossings, shared
//! lanes) and of the walking areas, against which harvested pedestrians are
//! scored off-road. It is left out when empty, so real archives read and
//! write as they are, and other AV2 readers pass over it.
//!
//! Keys are written in this (alphabetical) order, ids as JSON object keys in
//! ascending order. Mark types are kept as strings (`SOLID_WHITE`,
//! `DASHED_YELLOW`, `NONE`, ...).

use std::collections::BTreeMap;
use std::io::{BufReader, BufWriter, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{write_atomically, DatasetError};

/// A map point, metres, city frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Av2Point {
    pub x: f64,
    pub y: f64,
    #[serde(default)]
    pub z: f64,
}

impl Av2Point {
    pub fn xy(&self) -> [f64; 2] {
        [self.x, self.y]
    }

    pub fn from_xy(xy: [f64; 2]) -> Self {
        Av2Point {
            x: xy[0],
            y: xy[1],
            z: 0.0,
        }
    }
}

/// What may drive on a lane.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum Av2LaneType {
    Vehicle,
    Bike,
    Bus,
}

/// One lane segment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Av2LaneSegment {
    /// `[P]` centre line in driving direction, if the archive has it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub centerline: Option<Vec<Av2Point>>,
    pub id: u64,
    pub is_intersection: bool,
    pub lane_type: Av2LaneType,
    /// `[P_left]` left boundary in driving direction.
    pub left_lane_boundary: Vec<Av2Point>,
    pub left_lane_mark_type: String,
    pub left_neighbor_id: Option<u64>,
    pub predecessors: Vec<u64>,
    /// `[P_right]` right boundary in driving direction.
    pub right_lane_boundary: Vec<Av2Point>,
    pub right_lane_mark_type: String,
    pub right_neighbor_id: Option<u64>,
    /// The lane's speed limit, m/s. Not part of AV2 (left out when unknown,
    /// so real archives read and write as they are): harvests of SUMO
    /// networks write the lane's `speed`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_limit_mps: Option<f64>,
    pub successors: Vec<u64>,
    /// The lane's signal at the scenario's t = 0 (the last observed step).
    /// Not part of AV2, so not in the archive: harvests of signalized SUMO
    /// networks write it beside it ([`super::write_scenario`]).
    #[serde(skip)]
    pub signal: Option<crate::SignalState>,
}

/// Lane marks written by [`Av2LaneSegment::from_centerline`].
pub const MARK_NONE: &str = "NONE";

impl Av2LaneSegment {
    /// A lane segment from a centre line and a width: the boundaries are the
    /// centre line offset by `width_m / 2` to either side (along the normal of
    /// the averaged neighbouring segment directions), the centre line is kept,
    /// marks are `NONE`, and no neighbours, predecessors or successors are set
    /// (the caller fills them in).
    ///
    /// `centerline`: `[P, 2]`, `P >= 2`, in driving direction.
    pub fn from_centerline(
        id: u64,
        centerline: &[[f64; 2]],
        width_m: f64,
        is_intersection: bool,
        lane_type: Av2LaneType,
    ) -> Self {
        let left = crate::geometry::offset_polyline(centerline, 0.5 * width_m);
        let right = crate::geometry::offset_polyline(centerline, -0.5 * width_m);
        Av2LaneSegment {
            centerline: Some(centerline.iter().copied().map(Av2Point::from_xy).collect()),
            id,
            is_intersection,
            lane_type,
            left_lane_boundary: left.into_iter().map(Av2Point::from_xy).collect(),
            left_lane_mark_type: MARK_NONE.to_owned(),
            left_neighbor_id: None,
            predecessors: Vec::new(),
            right_lane_boundary: right.into_iter().map(Av2Point::from_xy).collect(),
            right_lane_mark_type: MARK_NONE.to_owned(),
            right_neighbor_id: None,
            speed_limit_mps: None,
            successors: Vec::new(),
            signal: None,
        }
    }

    /// `[P, 2]` left boundary.
    pub fn left_xy(&self) -> Vec<[f64; 2]> {
        self.left_lane_boundary.iter().map(Av2Point::xy).collect()
    }

    /// `[P, 2]` right boundary.
    pub fn right_xy(&self) -> Vec<[f64; 2]> {
        self.right_lane_boundary.iter().map(Av2Point::xy).collect()
    }

    /// The lane's area: the left boundary, then the right one reversed.
    pub fn polygon_xy(&self) -> Vec<[f64; 2]> {
        let mut p = self.left_xy();
        p.extend(self.right_xy().into_iter().rev());
        p
    }
}

/// One drivable-area polygon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Av2DrivableArea {
    /// `[P]` the polygon's boundary (not repeated at the end).
    pub area_boundary: Vec<Av2Point>,
    pub id: u64,
}

/// One pedestrian crossing: two edges along the walking direction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Av2PedestrianCrossing {
    pub edge1: Vec<Av2Point>,
    pub edge2: Vec<Av2Point>,
    pub id: u64,
}

/// A map archive.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Av2Map {
    pub drivable_areas: BTreeMap<u64, Av2DrivableArea>,
    pub lane_segments: BTreeMap<u64, Av2LaneSegment>,
    pub pedestrian_crossings: BTreeMap<u64, Av2PedestrianCrossing>,
    /// The areas people may walk on (see the module docs); empty in AV2's
    /// own archives.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub walkable_areas: BTreeMap<u64, Av2DrivableArea>,
}

impl Av2Map {
    /// Inserts a lane segment under its id.
    pub fn insert_lane(&mut self, lane: Av2LaneSegment) {
        self.lane_segments.insert(lane.id, lane);
    }

    /// Checks what every reader relies on: lanes exist, boundaries have at
    /// least two points, keys equal the ids.
    pub fn validate(&self, path: &Path) -> Result<(), DatasetError> {
        if self.lane_segments.is_empty() {
            return Err(DatasetError::NoLanes {
                path: path.to_owned(),
            });
        }
        for (key, lane) in &self.lane_segments {
            if *key != lane.id {
                return Err(DatasetError::invalid(
                    path,
                    format!("lane segment under key {key} has id {}", lane.id),
                ));
            }
            if lane.left_lane_boundary.len() < 2 || lane.right_lane_boundary.len() < 2 {
                return Err(DatasetError::invalid(
                    path,
                    format!(
                        "lane segment {key}: boundaries need at least 2 points (left {}, right {})",
                        lane.left_lane_boundary.len(),
                        lane.right_lane_boundary.len()
                    ),
                ));
            }
        }
        let areas = [
            ("drivable", &self.drivable_areas),
            ("walkable", &self.walkable_areas),
        ];
        for (what, areas) in areas {
            for (key, area) in areas {
                if area.area_boundary.len() < 3 {
                    return Err(DatasetError::invalid(
                        path,
                        format!("{what} area {key}: fewer than 3 boundary points"),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Reads `log_map_archive_<id>.json`. A map without lane segments, malformed
/// JSON or a lane with fewer than two boundary points is an error naming the
/// file.
pub fn read_map(path: &Path) -> Result<Av2Map, DatasetError> {
    let file = std::fs::File::open(path).map_err(|e| DatasetError::io(path, e))?;
    let map: Av2Map =
        serde_json::from_reader(BufReader::new(file)).map_err(|source| DatasetError::Json {
            path: path.to_owned(),
            source,
        })?;
    map.validate(path)?;
    Ok(map)
}

/// Writes `log_map_archive_<id>.json` (compact JSON, the real structure). The
/// map is validated first: we never write a map we would refuse to read.
pub fn write_map(path: &Path, map: &Av2Map) -> Result<(), DatasetError> {
    map.validate(path)?;
    write_atomically(path, |file| {
        let mut w = BufWriter::new(file);
        serde_json::to_writer(&mut w, map).map_err(|source| DatasetError::Json {
            path: path.to_owned(),
            source,
        })?;
        w.flush().map_err(|e| DatasetError::io(path, e))
    })
}
