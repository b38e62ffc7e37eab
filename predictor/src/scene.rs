//! The types shared by the simulation side and every predictor: what a
//! predictor sees ([`Scene`]) and what it returns ([`Prediction`]).
//!
//! World coordinates are metres in the source's frame (the SUMO network frame,
//! or an Argoverse 2 city frame), `f64` so that translation invariance holds to
//! well under a millimetre far from the origin. Headings are radians,
//! counter-clockwise from +x.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

/// The class of a traffic participant, as SUMO's vehicle classes and
/// Argoverse 2's object types name them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AgentKind {
    Passenger,
    Truck,
    Bus,
    Motorcycle,
    Bicycle,
    Pedestrian,
    Other,
}

impl AgentKind {
    /// All kinds, in a fixed order (the order of the model's kind embedding).
    pub const ALL: [AgentKind; 7] = [
        AgentKind::Passenger,
        AgentKind::Truck,
        AgentKind::Bus,
        AgentKind::Motorcycle,
        AgentKind::Bicycle,
        AgentKind::Pedestrian,
        AgentKind::Other,
    ];

    /// Index into [`AgentKind::ALL`].
    pub fn index(self) -> usize {
        match self {
            AgentKind::Passenger => 0,
            AgentKind::Truck => 1,
            AgentKind::Bus => 2,
            AgentKind::Motorcycle => 3,
            AgentKind::Bicycle => 4,
            AgentKind::Pedestrian => 5,
            AgentKind::Other => 6,
        }
    }

    /// The kind for a SUMO vehicle class (`vClass`), e.g. `passenger`, `truck`.
    pub fn from_sumo_class(vclass: &str) -> AgentKind {
        match vclass {
            "passenger" | "private" | "taxi" | "emergency" | "authority" | "army" | "vip"
            | "evehicle" | "custom1" | "custom2" => AgentKind::Passenger,
            "truck" | "trailer" | "delivery" | "coach" => AgentKind::Truck,
            "bus" | "tram" | "rail_urban" => AgentKind::Bus,
            "motorcycle" | "moped" => AgentKind::Motorcycle,
            "bicycle" => AgentKind::Bicycle,
            "pedestrian" => AgentKind::Pedestrian,
            _ => AgentKind::Other,
        }
    }

    /// The kind of a snake_case name ([`AgentKind::as_str`]).
    pub fn from_name(name: &str) -> Option<AgentKind> {
        AgentKind::ALL.into_iter().find(|k| k.as_str() == name)
    }

    /// The snake_case name used in summaries and recordings.
    pub fn as_str(self) -> &'static str {
        match self {
            AgentKind::Passenger => "passenger",
            AgentKind::Truck => "truck",
            AgentKind::Bus => "bus",
            AgentKind::Motorcycle => "motorcycle",
            AgentKind::Bicycle => "bicycle",
            AgentKind::Pedestrian => "pedestrian",
            AgentKind::Other => "other",
        }
    }
}

/// One observed state of an agent at one 10 Hz step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AgentState {
    /// Centre of the agent's footprint, metres, world frame.
    pub x_m: f64,
    pub y_m: f64,
    /// Radians, counter-clockwise from +x.
    pub heading_rad: f64,
    pub speed_mps: f64,
    /// False where the agent was not observed at this step (not yet departed,
    /// teleporting, or a gap in the source data); the other fields are then
    /// meaningless and must not be read.
    pub valid: bool,
}

impl AgentState {
    /// A state that marks a missing observation.
    pub const INVALID: AgentState = AgentState {
        x_m: 0.0,
        y_m: 0.0,
        heading_rad: 0.0,
        speed_mps: 0.0,
        valid: false,
    };
}

/// One agent of a scene: who it is and its last `T_obs` states.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneAgent {
    /// The source's id (SUMO vehicle id, AV2 track id).
    pub id: String,
    pub kind: AgentKind,
    pub length_m: f64,
    pub width_m: f64,
    /// `[T_obs]` states at 10 Hz, oldest first; the last one is "now" (t = 0)
    /// and is valid for every agent a predictor is asked about.
    pub history: Vec<AgentState>,
}

impl SceneAgent {
    /// The state at t = 0 (the last of the history), if any.
    pub fn current(&self) -> Option<&AgentState> {
        self.history.last().filter(|s| s.valid)
    }
}

/// What may use a lane (Argoverse 2's `lane_type`, SUMO's allowed classes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LaneType {
    /// Cars and any other motor vehicle.
    Vehicle,
    /// Buses only.
    Bus,
    /// Bicycles only.
    Bike,
    /// No vehicle at all (SUMO sidewalks and walking areas).
    Pedestrian,
    /// A pedestrian crossing over a carriageway (SUMO crossings, Argoverse
    /// 2 `pedestrian_crossings`): people walk along it, vehicles across.
    Crossing,
}

impl LaneType {
    /// Columns of the lane-type one-hot features: vehicle, bus, bike, no
    /// vehicles.
    pub const ONE_HOT: usize = 4;

    /// Column of the lane-type one-hot features. A crossing shares the
    /// no-vehicles column with the sidewalks, so that the lane input keeps
    /// its width (see
    /// [`crate::config::PredictorConfig::lanes_keep_crossings`]).
    pub fn index(self) -> usize {
        match self {
            LaneType::Vehicle => 0,
            LaneType::Bus => 1,
            LaneType::Bike => 2,
            LaneType::Pedestrian | LaneType::Crossing => 3,
        }
    }

    /// True for lanes no vehicle drives along (sidewalks, walking areas,
    /// crossings).
    pub fn is_pedestrian(self) -> bool {
        matches!(self, LaneType::Pedestrian | LaneType::Crossing)
    }
}

/// The state of the traffic signal at the end of a lane (SUMO's link
/// state; Argoverse 2 has none).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SignalState {
    Red,
    Yellow,
    Green,
}

/// One lane near the agents, as a centre line with a width, and what the
/// source knows of its topology and signal.
///
/// Everything after `is_intersection` is optional (serde defaults, left out
/// of the JSON when empty), so older scenes read back unchanged. Lane ids
/// in `successors`, `predecessors` and the neighbours refer to other lanes
/// of the same scene; ids of lanes the scene does not hold are ignored.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SceneLane {
    pub id: String,
    /// `[P, 2]` centre-line points, metres, world frame, in driving direction.
    pub centerline: Vec<[f64; 2]>,
    pub width_m: f64,
    /// True inside a junction (SUMO internal lanes, AV2 `is_intersection`).
    pub is_intersection: bool,
    /// What may drive on it; `None` where the source does not say.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lane_type: Option<LaneType>,
    /// Ids of the lanes a vehicle on this one can drive into next.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub successors: Vec<String>,
    /// Ids of the lanes whose successor this one is.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub predecessors: Vec<String>,
    /// The lane to the left (seen in driving direction), same direction.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub left_neighbor: Option<String>,
    /// The lane to the right (seen in driving direction), same direction.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub right_neighbor: Option<String>,
    /// The signal state at the lane's end at t = 0; `None` for lanes without
    /// a signal or sources without signal states.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub signal: Option<SignalState>,
    /// The lane's speed limit, m/s; `None` where the source does not say
    /// (Argoverse 2 maps never do; SUMO networks always do).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_limit_mps: Option<f64>,
}

/// What a predictor sees at one instant.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Scene {
    /// Simulation (or log) time of t = 0, seconds.
    pub time_s: f64,
    /// `[N]` agents; all share the same history length.
    pub agents: Vec<SceneAgent>,
    /// `[L]` lanes near the agents, shared: a closed loop hands out the
    /// same lane every step without copying it.
    pub lanes: Vec<Arc<SceneLane>>,
}

/// The multimodal forecast for one agent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentPrediction {
    /// The agent's id, as in the scene.
    pub id: String,
    /// `[K, T_pred, 2]` predicted centre positions, metres, world frame, at
    /// 10 Hz starting 0.1 s after t = 0.
    pub modes: Vec<Vec<[f64; 2]>>,
    /// `[K, T_pred, 2]` per-point scale of the predictive distribution along
    /// world x and y (the Laplace scale of the NLL), metres. Empty for
    /// predictors without an uncertainty estimate.
    pub scales_m: Vec<Vec<[f64; 2]>>,
    /// `[K]` mode probabilities, summing to 1.
    pub probabilities: Vec<f64>,
    /// `[K, 2]` predicted goals (the endpoint the mode aims for), world frame.
    /// Empty for predictors without goals.
    pub goals: Vec<[f64; 2]>,
    /// `[K, W, 2]` coarse waypoints, world frame. Empty when not produced.
    pub waypoints: Vec<Vec<[f64; 2]>>,
}

impl AgentPrediction {
    /// Number of modes K.
    pub fn num_modes(&self) -> usize {
        self.modes.len()
    }

    /// Index of the most probable mode (ties: the lowest index).
    pub fn most_probable_mode(&self) -> Option<usize> {
        let mut best: Option<(usize, f64)> = None;
        for (k, &p) in self.probabilities.iter().enumerate() {
            if best.is_none_or(|(_, bp)| p > bp) {
                best = Some((k, p));
            }
        }
        best.map(|(k, _)| k)
    }
}

/// A predictor's answer for a whole scene: one entry per scene agent, in the
/// scene's order.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Prediction {
    pub agents: Vec<AgentPrediction>,
}

/// Why a prediction could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PredictError {
    #[error("agent {agent}: {reason}")]
    BadAgent { agent: String, reason: String },
    #[error("model: {0}")]
    Model(String),
}

/// What predicted: written into every summary and recording, so that a
/// number can always be traced to the model behind it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PredictorInfo {
    /// The name in summaries and tables (`destine`, `cv`, `destine:full`).
    pub name: String,
    /// The weights file, as given (absent for baselines and untrained models).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<String>,
    /// SHA-256 of the weights file, hex.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights_sha256: Option<String>,
    /// The model's config preset (`cpu`, `paper`, ...).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// DESTINE's vehicles see pedestrians as neighbours only within this
    /// radius, metres ([`crate::PredictorConfig::pedestrian_neighbor_radius_m`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pedestrian_neighbor_radius_m: Option<f64>,
    /// DESTINE's vehicles see as neighbours only the pedestrians on the
    /// roadway ([`crate::PredictorConfig::pedestrian_neighbors_on_roadway`]).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub pedestrian_neighbors_on_roadway: bool,
    /// Modes snapped onto lane centre lines within this offset, metres
    /// ([`crate::lane_snap`]); absent when not snapped.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lane_snap_m: Option<f64>,
    /// Learned parameters (0 for the physics baselines).
    pub parameters: usize,
    /// False for a learned model running on its random initialisation.
    pub trained: bool,
}

/// Anything that forecasts the agents of a scene: DESTINE and the baselines.
pub trait Predictor: Send + Sync {
    /// A short name (`destine`, `cv`, `ctrv`, ...), used in summaries.
    fn name(&self) -> &str;
    /// What this predictor is. The default suits a predictor without learned
    /// parameters; a learned one says its preset and size.
    fn info(&self) -> PredictorInfo {
        PredictorInfo {
            name: self.name().to_string(),
            trained: true,
            ..PredictorInfo::default()
        }
    }
    /// Whether the predictor reads the scene's lanes. One that does not
    /// (the kinematic baselines) gets scenes without them, which saves the
    /// lane search of every step.
    fn uses_lanes(&self) -> bool {
        true
    }
    /// Whether the predictor reads the lanes' signal states
    /// ([`SceneLane::signal`]); the closed loop asks SUMO for them only then.
    fn uses_signals(&self) -> bool {
        false
    }
    /// Forecast every agent of the scene. The answer has one
    /// [`AgentPrediction`] per scene agent, in the scene's order.
    fn predict(&self, scene: &Scene) -> Result<Prediction, PredictError>;
}
