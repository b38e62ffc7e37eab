//! SUMO road networks (`.net.xml`, `.net.xml.gz`) as a [`RoadMap`]: lanes
//! with centre lines and widths, junction outlines, the network's
//! geo-`location`, and spatial queries over the drivable area.
//!
//! Coordinates are metres in the network frame (SUMO's x/y, after its
//! `netOffset`), as `[x, y]` pairs like the predictor's [`SceneLane`].
//!
//! The drivable area is the union of
//! - every vehicle lane's outline: its centre line swept by half the lane
//!   width to each side, flat at the two ends, with round joins at the inner
//!   vertices (so no wedge opens on the outside of a bend), and
//! - every junction's polygon.
//!
//! Lanes that only pedestrians (and wheelchairs) may use — sidewalks,
//! crossings, walking areas — are lanes of the map but not drivable. They
//! make the walkable area ([`RoadMap::is_walkable`]), with every other lane
//! that pedestrians may use.
//!
//! ```no_run
//! # fn main() -> Result<(), destine_sim::net::NetError> {
//! use destine_sim::net::RoadMap;
//! let map = RoadMap::from_file("scenarios/grid4/grid4.net.xml")?;
//! if let Some((lane, distance_m)) = map.nearest_lane([100.0, 95.0]) {
//!     println!("{lane} at {distance_m:.2} m; drivable: {}", map.is_drivable([100.0, 95.0]));
//! }
//! let near = map.lanes_within([100.0, 95.0], 50.0);
//! # let _ = near;
//! # Ok(())
//! # }
//! ```

mod cells;
mod parse;
mod spatial;
mod vclass;

use std::borrow::Borrow;
use std::collections::HashMap;
use std::fmt;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use destine_predictor::geometry::offset_polyline;
use destine_predictor::{LaneType, SceneLane, SignalState};

pub use vclass::{VehicleClass, VehicleClasses};

use spatial::SpatialIndex;

/// SUMO's lane width where a lane gives none (`SUMO_const_laneWidth`).
pub const DEFAULT_LANE_WIDTH_M: f64 = 3.2;

/// What went wrong reading a network. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    #[error("cannot read network file {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: malformed XML near byte {position}: {source}")]
    Xml {
        path: PathBuf,
        position: u64,
        #[source]
        source: quick_xml::Error,
    },
    #[error("{path}: no <net> root element (is this a SUMO network file?)")]
    NotANetwork { path: PathBuf },
    #[error("{path}: <{element}{}> has no `{attribute}` attribute", id_suffix(.id))]
    MissingAttribute {
        path: PathBuf,
        element: &'static str,
        id: Option<Box<str>>,
        attribute: &'static str,
    },
    #[error("{path}: <{element}{}> attribute {attribute}=\"{value}\": {problem}", id_suffix(.id))]
    BadAttribute {
        path: PathBuf,
        element: &'static str,
        id: Option<Box<str>>,
        attribute: &'static str,
        value: Box<str>,
        problem: Box<str>,
    },
    #[error("{path}: <lane> outside an <edge>: lane {id}")]
    LaneOutsideEdge { path: PathBuf, id: String },
    #[error("{path}: lane {id} appears twice")]
    DuplicateLane { path: PathBuf, id: String },
    #[error("{path}: the network has no lanes")]
    NoLanes { path: PathBuf },
    #[error(
        "{path}: the file ends inside <{element}{}> (opened near byte {position}; {depth} element(s) \
         left unclosed): the file is truncated",
        id_suffix(.id)
    )]
    Unclosed {
        path: PathBuf,
        /// The innermost element left open.
        element: Box<str>,
        id: Option<Box<str>>,
        /// Byte offset just after its start tag.
        position: u64,
        /// How many elements were open at the end of the file.
        depth: usize,
    },
}

fn id_suffix(id: &Option<Box<str>>) -> String {
    match id {
        Some(id) => format!(" id=\"{id}\""),
        None => String::new(),
    }
}

macro_rules! string_id {
    ($(#[$doc:meta])* $name:ident) => {
        $(#[$doc])*
        #[derive(Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub struct $name(Arc<str>);

        impl $name {
            pub fn new(id: &str) -> Self {
                $name(Arc::from(id))
            }

            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }

        impl fmt::Debug for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "{}({:?})", stringify!($name), &*self.0)
            }
        }

        impl Borrow<str> for $name {
            fn borrow(&self) -> &str {
                &self.0
            }
        }

        impl AsRef<str> for $name {
            fn as_ref(&self) -> &str {
                &self.0
            }
        }

        impl From<&str> for $name {
            fn from(id: &str) -> Self {
                $name::new(id)
            }
        }
    };
}

string_id!(
    /// A SUMO lane id (`<edge>_<index>`, `:<junction>_<n>_<index>` inside
    /// junctions). Cheap to clone.
    LaneId
);
string_id!(
    /// A SUMO edge id.
    EdgeId
);
string_id!(
    /// A SUMO junction (node) id.
    JunctionId
);

/// The `function` of an edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EdgeFunction {
    /// An ordinary road between two junctions.
    Normal,
    /// A connection through a junction (the ids start with `:`).
    Internal,
    /// A macroscopic connector (district source or sink).
    Connector,
    /// A pedestrian crossing.
    Crossing,
    /// A pedestrian walking area.
    WalkingArea,
}

impl EdgeFunction {
    fn from_sumo(name: &str) -> Option<EdgeFunction> {
        match name {
            "normal" => Some(EdgeFunction::Normal),
            "internal" => Some(EdgeFunction::Internal),
            "connector" => Some(EdgeFunction::Connector),
            "crossing" => Some(EdgeFunction::Crossing),
            "walkingarea" => Some(EdgeFunction::WalkingArea),
            _ => None,
        }
    }
}

/// One lane of the network.
#[derive(Debug, Clone, PartialEq)]
pub struct Lane {
    pub id: LaneId,
    pub edge: EdgeId,
    pub function: EdgeFunction,
    /// Index within the edge, 0 = the rightmost lane.
    pub index: usize,
    /// `[P, 2]` centre-line points in driving direction, at least two.
    pub centerline: Vec<[f64; 2]>,
    pub width_m: f64,
    pub speed_mps: f64,
    /// SUMO's lane length (may differ from the length of the centre line).
    pub length_m: f64,
    pub allowed: VehicleClasses,
    /// The lanes a vehicle on this one can drive into next, from the
    /// network's `<connection>`s: internal lanes of the junction ahead, or
    /// (from an internal lane) the next internal or normal lane. Sorted.
    pub successors: Vec<LaneId>,
    /// The lanes whose successor this one is. Sorted.
    pub predecessors: Vec<LaneId>,
    /// The traffic-light links that leave this lane (a normal lane: one per
    /// connection it has; an internal lane: its own connection's), in file
    /// order. Empty where no signal controls it.
    pub signals: Vec<SignalLink>,
}

/// A connection controlled by a traffic light: the light and the link's
/// index in its state string.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SignalLink {
    pub tls: String,
    pub link_index: usize,
    /// The connection goes straight on (`dir="s"`).
    pub straight: bool,
}

/// The signal a state character shows (`r`, `y`, `G`, ...; SUMO's
/// `tlLogic` letters); `None` for off or unknown ones.
pub fn signal_of_char(c: char) -> Option<SignalState> {
    match c {
        'r' | 'R' | 'u' | 's' => Some(SignalState::Red),
        'y' | 'Y' => Some(SignalState::Yellow),
        'g' | 'G' => Some(SignalState::Green),
        _ => None,
    }
}

impl Lane {
    /// True for the lanes inside junctions (`function="internal"`).
    pub fn is_internal(&self) -> bool {
        self.function == EdgeFunction::Internal
    }

    pub fn allows(&self, class: VehicleClass) -> bool {
        self.allowed.contains(class)
    }

    /// True where the lane is part of the drivable area (some class other
    /// than pedestrians may use it).
    pub fn is_drivable(&self) -> bool {
        self.allowed.has_vehicles()
    }

    /// The left boundary (seen in driving direction): the centre line offset
    /// by half the width ([`offset_polyline`]).
    pub fn left_boundary(&self) -> Vec<[f64; 2]> {
        offset_polyline(&self.centerline, 0.5 * self.width_m)
    }

    /// The right boundary (seen in driving direction).
    pub fn right_boundary(&self) -> Vec<[f64; 2]> {
        offset_polyline(&self.centerline, -0.5 * self.width_m)
    }

    /// The closed outline: the right boundary forward, then the left one
    /// backward (counter-clockwise for a straight lane).
    pub fn outline(&self) -> Vec<[f64; 2]> {
        let mut outline = self.right_boundary();
        outline.extend(self.left_boundary().into_iter().rev());
        outline
    }

    /// What may use the lane, in the predictor's terms: a crossing is
    /// `Crossing`, any other lane without vehicles (sidewalks, walking
    /// areas) `Pedestrian`; buses or
    /// bicycles only (no passenger cars, no trucks) `Bus` or `Bike`, as the
    /// harvest's AV2 `lane_type`; anything else `Vehicle`.
    pub fn lane_type(&self) -> LaneType {
        let only = |c: VehicleClass| {
            self.allows(c)
                && !self.allows(VehicleClass::Passenger)
                && !self.allows(VehicleClass::Truck)
        };
        if !self.is_drivable() {
            if self.function == EdgeFunction::Crossing {
                LaneType::Crossing
            } else {
                LaneType::Pedestrian
            }
        } else if only(VehicleClass::Bus) {
            LaneType::Bus
        } else if only(VehicleClass::Bicycle) && !self.allows(VehicleClass::Bus) {
            LaneType::Bike
        } else {
            LaneType::Vehicle
        }
    }

    /// The lane as the predictor sees it: centre line, width, junction flag,
    /// lane type, successors and predecessors, and the lanes at index +- 1
    /// of its edge as left / right neighbours (by SUMO's `<edge>_<index>`
    /// lane ids; the predictor ignores ids its scene does not hold). No
    /// signal state: that is the driver's to add.
    /// The link whose light this lane shows: an internal lane's own, a
    /// normal lane's straight-on one, else its first. `None` without a
    /// signal.
    pub fn signal_link(&self) -> Option<&SignalLink> {
        self.signals
            .iter()
            .find(|l| l.straight)
            .or_else(|| self.signals.first())
    }

    /// The lane's signal now, from the state strings of the traffic lights
    /// (`states(tls id)`, e.g. `"GGrr"`).
    pub fn signal_state<'s>(
        &self,
        states: impl Fn(&str) -> Option<&'s str>,
    ) -> Option<SignalState> {
        let link = self.signal_link()?;
        let c = states(&link.tls)?.chars().nth(link.link_index)?;
        signal_of_char(c)
    }

    pub fn to_scene_lane(&self) -> SceneLane {
        let ids = |v: &[LaneId]| v.iter().map(|l| l.as_str().to_owned()).collect();
        let edge = self.edge.as_str();
        let by_index = self.id.as_str() == format!("{edge}_{}", self.index);
        let neighbour =
            |index: Option<usize>| index.filter(|_| by_index).map(|i| format!("{edge}_{i}"));
        SceneLane {
            id: self.id.as_str().to_owned(),
            centerline: self.centerline.clone(),
            width_m: self.width_m,
            is_intersection: self.function != EdgeFunction::Normal,
            lane_type: Some(self.lane_type()),
            successors: ids(&self.successors),
            predecessors: ids(&self.predecessors),
            left_neighbor: neighbour(self.index.checked_add(1)),
            right_neighbor: neighbour(self.index.checked_sub(1)),
            signal: None,
            speed_limit_mps: Some(self.speed_mps),
        }
    }
}

impl From<&Lane> for SceneLane {
    fn from(lane: &Lane) -> SceneLane {
        lane.to_scene_lane()
    }
}

/// One junction (node) of the network. (SUMO's `internal` junctions, the
/// waiting points inside a junction, are not kept.)
#[derive(Debug, Clone, PartialEq)]
pub struct Junction {
    pub id: JunctionId,
    /// SUMO's junction `type`: `priority`, `traffic_light`, `dead_end`,
    /// `right_before_left`, ...
    pub kind: String,
    /// The node's position.
    pub position: [f64; 2],
    /// The junction's outline polygon (not closed: the last point is not a
    /// copy of the first). Empty where the network gives none; fewer than
    /// three points add nothing to the drivable area.
    pub outline: Vec<[f64; 2]>,
}

/// The `<location>` element: how the network frame relates to the source
/// data's coordinates.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Location {
    /// Added to the original (projected) coordinates to get network ones.
    pub net_offset_m: [f64; 2],
    /// Bounding box of the network after conversion: `[x_min, y_min, x_max, y_max]`.
    pub conv_boundary_m: [f64; 4],
    /// Bounding box of the input data, in its own units (degrees for
    /// geo-referenced input).
    pub orig_boundary: [f64; 4],
    /// The proj.4 definition of the projection; `!` for none.
    pub proj_parameter: String,
}

/// A parsed SUMO network with a spatial index over its lanes and junctions.
pub struct RoadMap {
    source: PathBuf,
    location: Location,
    lanes: Vec<Lane>,
    lane_by_id: HashMap<LaneId, usize>,
    junctions: Vec<Junction>,
    index: SpatialIndex,
    /// `[lanes]` each lane as the predictor's [`SceneLane`], made the first
    /// time a scene asks for it.
    scene_lanes: Vec<OnceLock<Arc<SceneLane>>>,
    /// `[lanes]` each lane's [`SceneLane`] with its signal red / yellow /
    /// green, made the first time a scene sees the lane in that state.
    signalled_scene_lanes: Vec<[OnceLock<Arc<SceneLane>>; 3]>,
    /// `[lanes]` the indices each lane names in its topology
    /// ([`RoadMap::linked_lane_indices`]), looked up the first time asked.
    linked: Vec<OnceLock<Box<[usize]>>>,
}

impl fmt::Debug for RoadMap {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("RoadMap")
            .field("source", &self.source)
            .field("lanes", &self.lanes.len())
            .field("junctions", &self.junctions.len())
            .finish_non_exhaustive()
    }
}

impl RoadMap {
    /// Reads a `.net.xml` or gzip-compressed `.net.xml.gz` (recognised by its
    /// content, not its name).
    pub fn from_file(path: impl AsRef<Path>) -> Result<RoadMap, NetError> {
        let path = path.as_ref();
        parse::read_file(path).and_then(|parsed| RoadMap::build(path, parsed))
    }

    /// Reads an uncompressed network from `reader`; `source` names it in
    /// errors.
    pub fn from_reader(
        reader: impl BufRead,
        source: impl AsRef<Path>,
    ) -> Result<RoadMap, NetError> {
        let source = source.as_ref();
        parse::read(reader, source).and_then(|parsed| RoadMap::build(source, parsed))
    }

    fn build(source: &Path, parsed: parse::ParsedNet) -> Result<RoadMap, NetError> {
        let parse::ParsedNet {
            location,
            mut lanes,
            junctions,
            connections,
            signal_links,
        } = parsed;
        if lanes.is_empty() {
            return Err(NetError::NoLanes {
                path: source.to_owned(),
            });
        }
        let mut lane_by_id = HashMap::with_capacity(lanes.len());
        for (i, lane) in lanes.iter().enumerate() {
            if lane_by_id.insert(lane.id.clone(), i).is_some() {
                return Err(NetError::DuplicateLane {
                    path: source.to_owned(),
                    id: lane.id.to_string(),
                });
            }
        }
        // Connections to lanes the file does not define (a network written
        // without internal lanes still names `via` lanes) are skipped.
        for (from, to) in connections {
            if let (Some(&f), Some(&t)) = (lane_by_id.get(&from), lane_by_id.get(&to)) {
                lanes[f].successors.push(to);
                lanes[t].predecessors.push(from);
            }
        }
        for (from, to, link) in signal_links {
            if let Some(&f) = lane_by_id.get(&from) {
                lanes[f].signals.push(link.clone());
            }
            // A light controls the junction lane it leads into, and the
            // pedestrian crossing it leads onto.
            let controlled = |l: &Lane| l.is_internal() || l.function == EdgeFunction::Crossing;
            if let Some(&t) = lane_by_id.get(&to).filter(|&&t| controlled(&lanes[t])) {
                lanes[t].signals.push(link);
            }
        }
        for lane in &mut lanes {
            lane.successors.sort();
            lane.successors.dedup();
            lane.predecessors.sort();
            lane.predecessors.dedup();
        }
        let index = SpatialIndex::new(&lanes, &junctions);
        let scene_lanes = lanes.iter().map(|_| OnceLock::new()).collect();
        let signalled_scene_lanes = lanes.iter().map(|_| Default::default()).collect();
        let linked = lanes.iter().map(|_| OnceLock::new()).collect();
        Ok(RoadMap {
            source: source.to_owned(),
            location,
            lanes,
            lane_by_id,
            junctions,
            index,
            scene_lanes,
            signalled_scene_lanes,
            linked,
        })
    }

    /// The file this map was read from.
    pub fn source(&self) -> &Path {
        &self.source
    }

    pub fn location(&self) -> &Location {
        &self.location
    }

    /// Every lane, internal ones included, in file order.
    pub fn lanes(&self) -> &[Lane] {
        &self.lanes
    }

    pub fn lane(&self, id: &str) -> Option<&Lane> {
        self.lane_by_id.get(id).map(|&i| &self.lanes[i])
    }

    pub fn junctions(&self) -> &[Junction] {
        &self.junctions
    }

    /// The lane to the left of `lane` on the same edge (index + 1), seen in
    /// driving direction.
    pub fn left_neighbour(&self, lane: &Lane) -> Option<&Lane> {
        self.lane_on_edge(&lane.edge, lane.index.checked_add(1)?)
    }

    /// The lane to the right of `lane` on the same edge (index - 1).
    pub fn right_neighbour(&self, lane: &Lane) -> Option<&Lane> {
        self.lane_on_edge(&lane.edge, lane.index.checked_sub(1)?)
    }

    /// Lane `index` of `edge`, by SUMO's `<edge>_<index>` naming.
    fn lane_on_edge(&self, edge: &EdgeId, index: usize) -> Option<&Lane> {
        self.lane(&format!("{edge}_{index}"))
            .filter(|l| l.edge == *edge && l.index == index)
    }

    /// The drivable area as polygons: each drivable lane's outline, then
    /// every junction outline with three points or more. (Round joins at a
    /// lane's inner vertices are not drawn; [`RoadMap::is_drivable`]
    /// includes them.)
    pub fn drivable_polygons(&self) -> Vec<Vec<[f64; 2]>> {
        self.lanes
            .iter()
            .filter(|l| l.is_drivable())
            .map(Lane::outline)
            .chain(
                self.junctions
                    .iter()
                    .filter(|j| j.outline.len() >= 3)
                    .map(|j| j.outline.clone()),
            )
            .collect()
    }

    /// Whether `point` lies on the drivable area (boundary included).
    ///
    /// Performance: most points are answered by the lazily classified
    /// 0.5 m cell they fall in (one array read); points in cells the
    /// outline crosses by a BVH descent to the few lane segments and
    /// junctions whose boxes hold them.
    pub fn is_drivable(&self, point: [f64; 2]) -> bool {
        self.index.is_drivable(point)
    }

    /// Whether `point` lies on the walkable area, where pedestrians are
    /// scored on-road: every lane pedestrians may use (sidewalks, crossings,
    /// shared lanes) swept by half its width as the drivable lanes are, and
    /// every walking area's polygon. The drivable area is not part of it: a
    /// person on the carriageway away from a crossing is off-road.
    pub fn is_walkable(&self, point: [f64; 2]) -> bool {
        self.index.is_walkable(point)
    }

    /// The lane whose centre line passes closest to `point`, with that
    /// distance in metres; internal lanes and sidewalks included. `None` only
    /// for a map without lanes, which [`RoadMap::from_file`] never returns.
    pub fn nearest_lane(&self, point: [f64; 2]) -> Option<(LaneId, f64)> {
        self.nearest_lane_where(point, |_| true)
    }

    /// As [`RoadMap::nearest_lane`], among the lanes for which `keep` holds
    /// (e.g. `|l| l.allows(VehicleClass::Passenger)`).
    pub fn nearest_lane_where(
        &self,
        point: [f64; 2],
        keep: impl Fn(&Lane) -> bool,
    ) -> Option<(LaneId, f64)> {
        self.index
            .nearest_lane(point, |lane| keep(&self.lanes[lane]))
            .map(|(lane, distance_m)| (self.lanes[lane].id.clone(), distance_m))
    }

    /// The lanes whose centre line comes within `radius_m` of `point`,
    /// nearest first (ties in file order); internal lanes and sidewalks included.
    pub fn lanes_within(&self, point: [f64; 2], radius_m: f64) -> Vec<LaneId> {
        self.index
            .lanes_within(point, radius_m)
            .into_iter()
            .map(|(lane, _)| self.lanes[lane].id.clone())
            .collect()
    }

    /// As [`RoadMap::lanes_within`], with each lane's distance in metres.
    pub fn lanes_within_with_distance(&self, point: [f64; 2], radius_m: f64) -> Vec<(&Lane, f64)> {
        self.index
            .lanes_within(point, radius_m)
            .into_iter()
            .map(|(lane, distance_m)| (&self.lanes[lane], distance_m))
            .collect()
    }

    /// The indices (into [`RoadMap::lanes`]) of the lanes within `radius_m`
    /// of `point`, nearest first.
    pub fn lane_indices_within(&self, point: [f64; 2], radius_m: f64) -> Vec<usize> {
        let near = self.index.lanes_within(point, radius_m);
        near.into_iter().map(|(lane, _)| lane).collect()
    }

    /// The indices of the lanes that lane `index` names in its topology:
    /// successors, predecessors, and the side neighbours on its edge.
    /// None past the last lane.
    pub fn linked_lane_indices(&self, index: usize) -> impl Iterator<Item = usize> + '_ {
        let (lane, cell) = (self.lanes.get(index), self.linked.get(index));
        lane.zip(cell)
            .map(|(l, cell)| {
                cell.get_or_init(|| {
                    let sides = [self.left_neighbour(l), self.right_neighbour(l)]
                        .into_iter()
                        .flatten()
                        .map(|l| &l.id);
                    l.successors
                        .iter()
                        .chain(&l.predecessors)
                        .chain(sides)
                        .filter_map(|id| self.lane_by_id.get(id).copied())
                        .collect()
                })
            })
            .into_iter()
            .flat_map(|ids| ids.iter().copied())
    }

    /// Lane `index` (of [`RoadMap::lanes`]) as the predictor's [`SceneLane`],
    /// converted once per map and shared; `None` past the last lane.
    pub fn scene_lane(&self, index: usize) -> Option<&Arc<SceneLane>> {
        let lane = self.lanes.get(index)?;
        Some(
            self.scene_lanes
                .get(index)?
                .get_or_init(|| Arc::new(lane.to_scene_lane())),
        )
    }

    /// The scene lane of the lane named `id` with its signal `state`, made
    /// once per map and state and shared (light states change every few
    /// seconds, scenes every step); `None` for an unknown id.
    pub fn signalled_scene_lane(&self, id: &str, state: SignalState) -> Option<&Arc<SceneLane>> {
        let index = *self.lane_by_id.get(id)?;
        let source = self.lanes.get(index)?;
        let slot = match state {
            SignalState::Red => 0,
            SignalState::Yellow => 1,
            SignalState::Green => 2,
        };
        let cell = self.signalled_scene_lanes.get(index)?.get(slot)?;
        Some(cell.get_or_init(|| {
            let mut lane = source.to_scene_lane();
            lane.signal = Some(state);
            Arc::new(lane)
        }))
    }

    /// The lanes within `radius_m` of `point` as the predictor's
    /// [`SceneLane`]s, nearest first.
    pub fn scene_lanes_within(&self, point: [f64; 2], radius_m: f64) -> Vec<Arc<SceneLane>> {
        self.index
            .lanes_within(point, radius_m)
            .into_iter()
            .filter_map(|(lane, _)| self.scene_lane(lane).cloned())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A real network cut at a line boundary (every tag whole, some left
    /// open) is an error naming the file and the innermost open element; the
    /// whole file reads.
    #[test]
    fn a_network_cut_at_a_line_is_an_error_naming_the_unclosed_element() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/grid4/grid4.net.xml");
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{e}"));
        let whole = RoadMap::from_reader(text.as_bytes(), "grid4.net.xml");
        assert!(whole.is_ok(), "{:?}", whole.err());

        let lines: Vec<&str> = text.lines().collect();
        let cut_before = |n: usize| lines[..n].join("\n") + "\n";
        // Cut before a `<lane` line in the middle of the file: its `<edge>`
        // (the nearest `<edge` line above it) is left open.
        let lane_line = (lines.len() / 2..lines.len())
            .find(|&i| {
                lines[i].trim_start().starts_with("<lane ") && lines[i - 1].contains("<edge ")
            })
            .unwrap_or_else(|| panic!("no <lane> after an <edge> line in the second half"));
        let edge_id = lines[lane_line - 1]
            .split("id=\"")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .unwrap_or_else(|| panic!("no id in {}", lines[lane_line - 1]));
        match RoadMap::from_reader(cut_before(lane_line).as_bytes(), "cut.net.xml") {
            Err(e @ NetError::Unclosed { .. }) => {
                let msg = e.to_string();
                let want = format!("<edge id=\"{edge_id}\">");
                assert!(msg.contains("cut.net.xml") && msg.contains(&want), "{msg}");
                assert!(msg.contains("2 element(s) left unclosed"), "{msg}");
            }
            other => panic!("expected an unclosed <edge>, got {other:?}"),
        }
        // Cut between two top-level elements (after a `</edge>` line): only
        // the root `<net>` is open.
        let after_edge = (lines.len() / 2..lines.len())
            .find(|&i| lines[i].trim() == "</edge>")
            .unwrap_or_else(|| panic!("no </edge> line in the second half"));
        match RoadMap::from_reader(cut_before(after_edge + 1).as_bytes(), "cut.net.xml") {
            Err(e @ NetError::Unclosed { .. }) => {
                let msg = e.to_string();
                assert!(
                    msg.contains("cut.net.xml") && msg.contains("inside <net>"),
                    "{msg}"
                );
            }
            other => panic!("expected an unclosed <net>, got {other:?}"),
        }
        // Everything but the closing `</net>` line.
        let last = lines
            .iter()
            .rposition(|l| l.trim() == "</net>")
            .unwrap_or_else(|| panic!("no </net>"));
        assert!(matches!(
            RoadMap::from_reader(cut_before(last).as_bytes(), "cut.net.xml"),
            Err(NetError::Unclosed { .. })
        ));
    }

    #[test]
    fn error_messages_name_element_and_attribute() {
        let e = NetError::MissingAttribute {
            path: PathBuf::from("a.net.xml"),
            element: "lane",
            id: Some(Box::from("e_0")),
            attribute: "shape",
        };
        assert_eq!(
            e.to_string(),
            "a.net.xml: <lane id=\"e_0\"> has no `shape` attribute"
        );
    }
}
