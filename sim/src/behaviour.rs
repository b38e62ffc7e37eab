//! Out-of-distribution intentions, injected through TraCI set-commands.
//!
//! A [`BehaviourSpec`] says what to do ([`BehaviourKind`], with its
//! parameters), when (`start_s`), and to whom ([`Targets`]: ids, a class, or a
//! seeded random share of the vehicles present at `start_s`). The
//! [`BehaviourEngine`] turns each chosen vehicle into an [`Injection`], a small
//! state machine that issues commands step by step until it is done; while it
//! runs, the driver tags the vehicle's predictions with the behaviour's name.
//!
//! In a suite, a run's schedule is a list of `[[run.behaviours]]` tables:
//!
//! ```toml
//! [[run.behaviours]]
//! kind = "sudden_stop"   # see BehaviourKind for every kind and parameter
//! start_s = 40
//! share = 0.1            # or: ids = ["veh1"], or: class = "passenger"
//! seed = 1
//! decel_mps2 = 7.0
//! hold_s = 5.0
//! ```

use std::collections::BTreeSet;

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::backend::Backend;
use crate::traci::{TraciError, VehicleSample};

/// SUMO's default speed mode (all checks on).
pub const SPEED_MODE_DEFAULT: i32 = 31;
/// Keep safe speed, acceleration and deceleration limits; ignore right of
/// way and red lights (bits 3 and 4 cleared).
pub const SPEED_MODE_RUN_RED: i32 = 7;
/// Ignore every limit but physics: the speed set is the speed driven.
pub const SPEED_MODE_RAW: i32 = 0;
/// All of SUMO's default checks (safe speed, acceleration, deceleration,
/// right of way, red lights) but the speed limit (bit 6 set: exceed it).
pub const SPEED_MODE_IGNORE_LIMIT: i32 = 0b101_1111;
/// SUMO's default lane-change mode.
pub const LANE_CHANGE_MODE_DEFAULT: i32 = 0b0110_0101_0101;
/// Lane changes only when asked, ignoring safety gaps to other vehicles'
/// speed (bits 8-9 = 1: avoid immediate collisions, so still no overlap).
pub const LANE_CHANGE_MODE_FORCED: i32 = 0b0001_0000_0000;

/// What a behaviour does, with its parameters (SI units).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum BehaviourKind {
    /// Brake at `decel_mps2` to a standstill and wait `hold_s`.
    SuddenStop {
        #[serde(default = "d_decel")]
        decel_mps2: f64,
        #[serde(default = "d_hold")]
        hold_s: f64,
    },
    /// Stop as soon as the vehicle is inside a junction and stay `hold_s`.
    JunctionStall {
        #[serde(default = "d_hold")]
        hold_s: f64,
    },
    /// Turn back at the next junction: reroute to the opposite direction of
    /// the edge the vehicle came from (or of its current edge), so it drives
    /// back the way it came.
    UTurn,
    /// Reroute to a seeded random edge off the current route.
    Reroute,
    /// Change lanes `changes` times, one every `interval_s`.
    LaneWeaving {
        #[serde(default = "d_changes")]
        changes: u32,
        #[serde(default = "d_interval")]
        interval_s: f64,
    },
    /// Drive at `factor` x the current lane's limit for `duration_s`,
    /// ignoring the limit (with the car's own acceleration, still keeping a
    /// safe gap and stopping at red lights).
    Speeding {
        #[serde(default = "d_factor")]
        factor: f64,
        #[serde(default = "d_duration")]
        duration_s: f64,
    },
    /// Ignore red lights and right of way for `duration_s`.
    RedLightRunning {
        #[serde(default = "d_duration")]
        duration_s: f64,
    },
    /// Accelerate by `delta_mps` within `ramp_s` (beyond the car's
    /// acceleration limit and the speed limit, but not into its leader), then
    /// hold that speed `hold_s`.
    SuddenAcceleration {
        #[serde(default = "d_delta")]
        delta_mps: f64,
        #[serde(default = "d_ramp")]
        ramp_s: f64,
        #[serde(default = "d_hold")]
        hold_s: f64,
    },
    /// Cut across every lane to the rightmost one at once, forced, and take
    /// the exit to the right at the next junction (a late exit: on a
    /// motorway the off-ramp) where the route went on elsewhere.
    LateExit,
    /// Stop-and-go: `cycles` times brake to 0 over `stop_s`, wait `wait_s`,
    /// then drive on for `go_s`.
    Hesitation {
        #[serde(default = "d_cycles")]
        cycles: u32,
        #[serde(default = "d_stop")]
        stop_s: f64,
        #[serde(default = "d_wait")]
        wait_s: f64,
        #[serde(default = "d_go")]
        go_s: f64,
    },
    /// A pedestrian: once on a sidewalk at least [`JAYWALK_CLEAR_M`] from
    /// either end of it (away from the crossings at the junctions), leave it
    /// and walk straight across the road at `speed_mps` to the nearest point
    /// of the sidewalk on the far side, then walk on along that one.
    Jaywalking {
        #[serde(default = "d_walk")]
        speed_mps: f64,
    },
    /// A pedestrian: once waiting on a walking area for the crossing it
    /// walks next, walk onto it against the light (its type gets SUMO's
    /// `jmDriveAfterRedTime`), for at most `duration_s`.
    CrossingOnRed {
        #[serde(default = "d_duration")]
        duration_s: f64,
    },
}

/// How far a jaywalker's sidewalk position must be from both ends of the
/// sidewalk, metres.
pub const JAYWALK_CLEAR_M: f64 = 12.0;

fn d_walk() -> f64 {
    1.6
}

fn d_decel() -> f64 {
    7.0
}
fn d_hold() -> f64 {
    5.0
}
fn d_changes() -> u32 {
    4
}
fn d_interval() -> f64 {
    3.0
}
fn d_factor() -> f64 {
    1.6
}
fn d_duration() -> f64 {
    20.0
}
fn d_delta() -> f64 {
    6.0
}
fn d_ramp() -> f64 {
    1.5
}
fn d_cycles() -> u32 {
    3
}
fn d_stop() -> f64 {
    1.5
}
fn d_wait() -> f64 {
    2.0
}
fn d_go() -> f64 {
    3.0
}

impl BehaviourKind {
    /// The snake_case name, used as the `by_behaviour` key.
    pub fn name(&self) -> &'static str {
        match self {
            BehaviourKind::SuddenStop { .. } => "sudden_stop",
            BehaviourKind::JunctionStall { .. } => "junction_stall",
            BehaviourKind::UTurn => "u_turn",
            BehaviourKind::Reroute => "reroute",
            BehaviourKind::LaneWeaving { .. } => "lane_weaving",
            BehaviourKind::Speeding { .. } => "speeding",
            BehaviourKind::RedLightRunning { .. } => "red_light_running",
            BehaviourKind::SuddenAcceleration { .. } => "sudden_acceleration",
            BehaviourKind::LateExit => "late_exit",
            BehaviourKind::Hesitation { .. } => "hesitation",
            BehaviourKind::Jaywalking { .. } => "jaywalking",
            BehaviourKind::CrossingOnRed { .. } => "crossing_on_red",
        }
    }

    /// True for the kinds that act on SUMO persons (pedestrians), not on
    /// vehicles.
    pub fn targets_persons(&self) -> bool {
        matches!(
            self,
            BehaviourKind::Jaywalking { .. } | BehaviourKind::CrossingOnRed { .. }
        )
    }
}

/// Who a behaviour applies to (the vehicles present at `start_s`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Targets {
    /// These vehicles (if present).
    #[serde(default)]
    pub ids: Vec<String>,
    /// Every vehicle of this SUMO class (`passenger`, `truck`, ...).
    #[serde(default)]
    pub class: Option<String>,
    /// A seeded random share (0..1] of the candidates (after `class`).
    #[serde(default)]
    pub share: Option<f64>,
    /// At most this many vehicles.
    #[serde(default)]
    pub max: Option<usize>,
    /// Seed of the random choice.
    #[serde(default)]
    pub seed: u64,
    /// Only vehicles within this distance of the ego (its centre, metres)
    /// at injection time; none when no ego is driven.
    #[serde(default)]
    pub near_ego_m: Option<f64>,
}

/// One scheduled behaviour.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BehaviourSpec {
    #[serde(flatten)]
    pub kind: BehaviourKind,
    /// Simulation time of the injection, seconds.
    pub start_s: f64,
    #[serde(flatten)]
    pub targets: Targets,
    /// Inject again every this many seconds after `start_s` (to the end of
    /// the run), so one run holds many conflicts.
    #[serde(default)]
    pub every_s: Option<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum BehaviourError {
    #[error("behaviour schedule: {0}")]
    Schedule(String),
    #[error(transparent)]
    Traci(#[from] TraciError),
}

/// The vehicle classes SUMO 1.28 knows (`vClass`), for `class = "..."`.
pub const SUMO_VEHICLE_CLASSES: [&str; 34] = [
    "ignoring",
    "private",
    "emergency",
    "authority",
    "army",
    "vip",
    "pedestrian",
    "passenger",
    "hov",
    "taxi",
    "bus",
    "coach",
    "delivery",
    "truck",
    "trailer",
    "motorcycle",
    "moped",
    "bicycle",
    "evehicle",
    "tram",
    "rail_urban",
    "rail",
    "rail_electric",
    "rail_fast",
    "ship",
    "container",
    "cable_car",
    "subway",
    "aircraft",
    "wheelchair",
    "scooter",
    "drone",
    "custom1",
    "custom2",
];

/// The keys of the [`Targets`] (flattened into every behaviour table).
const TARGET_KEYS: [&str; 7] = [
    "ids",
    "class",
    "share",
    "max",
    "seed",
    "near_ego_m",
    "every_s",
];

/// Parse a run's `behaviours` value (an array of tables) into specs, and
/// check every parameter: an error names the behaviour (1-based, in file
/// order), its kind and the field.
pub fn parse_schedule(value: &toml::Value) -> Result<Vec<BehaviourSpec>, BehaviourError> {
    let tables = value.as_array().ok_or_else(|| {
        BehaviourError::Schedule(format!(
            "expected an array of [[behaviours]] tables, found a {}",
            value.type_str()
        ))
    })?;
    let mut specs = Vec::with_capacity(tables.len());
    for (i, table) in tables.iter().enumerate() {
        let n = i + 1;
        let s: BehaviourSpec = table.clone().try_into().map_err(|e: toml::de::Error| {
            BehaviourError::Schedule(format!("behaviour {n}: {}", e.to_string().trim()))
        })?;
        // `flatten` cannot deny unknown fields: check the keys by hand, so a
        // typo is an error rather than a silent default.
        let known =
            toml::Value::try_from(&s).map_err(|e| BehaviourError::Schedule(e.to_string()))?;
        let known: BTreeSet<&str> = known
            .as_table()
            .map(|t| t.keys().map(String::as_str).collect())
            .unwrap_or_default();
        if let Some(t) = table.as_table() {
            for key in t.keys() {
                if !known.contains(key.as_str()) && !TARGET_KEYS.contains(&key.as_str()) {
                    return Err(BehaviourError::Schedule(format!(
                        "behaviour {n} ({}): unknown field `{key}`",
                        s.kind.name()
                    )));
                }
            }
        }
        validate(n, &s)?;
        specs.push(s);
    }
    Ok(specs)
}

/// Check the parameters of behaviour `n` (1-based).
fn validate(n: usize, s: &BehaviourSpec) -> Result<(), BehaviourError> {
    let name = s.kind.name();
    let bad = |field: &str, value: &dyn std::fmt::Display, want: &str| {
        BehaviourError::Schedule(format!(
            "behaviour {n} ({name}): field `{field}` = {value}: {want}"
        ))
    };
    let positive = |field: &str, v: f64, unit: &str| {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(bad(
                field,
                &v,
                &format!("must be a positive number ({unit})"),
            ))
        }
    };
    let seconds = |field: &str, v: f64| positive(field, v, "seconds");
    let count = |field: &str, v: u32| {
        if v >= 1 {
            Ok(())
        } else {
            Err(bad(field, &v, "must be at least 1"))
        }
    };
    match &s.kind {
        BehaviourKind::SuddenStop { decel_mps2, hold_s } => {
            positive("decel_mps2", *decel_mps2, "m/s2")?;
            seconds("hold_s", *hold_s)?;
        }
        BehaviourKind::JunctionStall { hold_s } => seconds("hold_s", *hold_s)?,
        BehaviourKind::UTurn | BehaviourKind::Reroute | BehaviourKind::LateExit => {}
        BehaviourKind::LaneWeaving {
            changes,
            interval_s,
        } => {
            count("changes", *changes)?;
            seconds("interval_s", *interval_s)?;
        }
        BehaviourKind::Speeding { factor, duration_s } => {
            positive("factor", *factor, "times the speed limit")?;
            seconds("duration_s", *duration_s)?;
        }
        BehaviourKind::RedLightRunning { duration_s } => seconds("duration_s", *duration_s)?,
        BehaviourKind::SuddenAcceleration {
            delta_mps,
            ramp_s,
            hold_s,
        } => {
            positive("delta_mps", *delta_mps, "m/s")?;
            seconds("ramp_s", *ramp_s)?;
            seconds("hold_s", *hold_s)?;
        }
        BehaviourKind::Hesitation {
            cycles,
            stop_s,
            wait_s,
            go_s,
        } => {
            count("cycles", *cycles)?;
            seconds("stop_s", *stop_s)?;
            seconds("wait_s", *wait_s)?;
            seconds("go_s", *go_s)?;
        }
        BehaviourKind::Jaywalking { speed_mps } => positive("speed_mps", *speed_mps, "m/s")?,
        BehaviourKind::CrossingOnRed { duration_s } => seconds("duration_s", *duration_s)?,
    }
    if !(s.start_s.is_finite() && s.start_s >= 0.0) {
        return Err(bad(
            "start_s",
            &s.start_s,
            "must be a number of seconds >= 0",
        ));
    }
    if let Some(every_s) = s.every_s {
        if !(every_s.is_finite() && every_s >= 0.1) {
            return Err(bad("every_s", &every_s, "must be at least 0.1 seconds"));
        }
    }
    let t = &s.targets;
    if let Some(r) = t.near_ego_m {
        positive("near_ego_m", r, "metres")?;
    }
    if let Some(share) = t.share {
        if !(share > 0.0 && share <= 1.0) {
            return Err(bad("share", &share, "must be in (0, 1]"));
        }
    }
    if t.max == Some(0) {
        return Err(bad("max", &0, "must be at least 1"));
    }
    if let Some(class) = &t.class {
        if !SUMO_VEHICLE_CLASSES.contains(&class.as_str()) {
            return Err(bad(
                "class",
                &format!("\"{class}\""),
                &format!(
                    "not a SUMO vehicle class (one of {})",
                    SUMO_VEHICLE_CLASSES.join(", ")
                ),
            ));
        }
    }
    if let Some(id) = t.ids.iter().find(|id| id.trim().is_empty()) {
        return Err(bad(
            "ids",
            &format!("{id:?}"),
            "a vehicle id cannot be empty",
        ));
    }
    Ok(())
}

/// The phase of one injection.
#[derive(Debug, Clone, PartialEq)]
enum Phase {
    /// Waiting for a trigger (junction stall: for the junction).
    Armed,
    /// Doing it until this time.
    Until(f64),
    /// Sudden stop: braking until `stop_s`, then standing until `until`.
    Brake {
        stop_s: f64,
        until: f64,
    },
    /// Sudden acceleration: ramping until `ramp_end`, then holding `speed`
    /// until `until`.
    Ramp {
        ramp_end: f64,
        speed: f64,
        until: f64,
        /// The vehicle's own acceleration limit, restored after the ramp.
        accel_mps2: f64,
    },
    /// Hesitation: cycle `n`, in sub-phase `stage` (0 braking, 1 waiting,
    /// 2 going) until `t`.
    Cycle {
        n: u32,
        stage: u8,
        t: f64,
    },
    /// Weaving: `left` changes to go, next one at `t`.
    Weave {
        left: u32,
        t: f64,
    },
    /// Jaywalking: from `from` (at `t0`) straight to `to`, then on along
    /// `edge`.
    Walk {
        from: [f64; 2],
        to: [f64; 2],
        t0: f64,
        edge: String,
    },
    /// Crossing on red until `until` with a type that ignores red;
    /// `original` is the type to restore, `on_crossing` whether the person
    /// has reached the crossing.
    Red {
        until: f64,
        original: String,
        on_crossing: bool,
    },
    Done,
}

/// One behaviour acting on one vehicle or person.
#[derive(Debug, Clone, PartialEq)]
pub struct Injection {
    /// SUMO's id of the vehicle, or of the person for the kinds that
    /// [target persons](BehaviourKind::targets_persons).
    pub vehicle: String,
    pub kind: BehaviourKind,
    pub started_s: f64,
    phase: Phase,
}

impl Injection {
    pub fn name(&self) -> &'static str {
        self.kind.name()
    }

    /// The id of the agent acted on (a person's is
    /// [`person_agent_id`](crate::observe::person_agent_id)).
    pub fn agent_id(&self) -> String {
        if self.kind.targets_persons() {
            crate::observe::person_agent_id(&self.vehicle)
        } else {
            self.vehicle.clone()
        }
    }

    pub fn is_done(&self) -> bool {
        self.phase == Phase::Done
    }
}

/// Something the engine did, for the recording's `events`.
#[derive(Debug, Clone, PartialEq)]
pub struct BehaviourEvent {
    pub vehicle: String,
    pub behaviour: &'static str,
    pub time_s: f64,
    pub text: String,
}

/// Runs a schedule of behaviours against a running SUMO (either backend).
#[derive(Debug, Default)]
pub struct BehaviourEngine {
    pending: Vec<BehaviourSpec>,
    active: Vec<Injection>,
    /// Vehicle types copied for persons (`crossing_on_red`), by new id: SUMO
    /// refuses a second copy to an existing id.
    copied_types: BTreeSet<String>,
}

/// The ego a behaviour may target the surroundings of: its id and centre
/// (metres). Behaviours never act on the ego itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoAt<'a> {
    pub id: &'a str,
    pub xy: [f64; 2],
}

/// Choose the targets of `spec` among the `present` vehicles (sorted by id),
/// never the ego; with `near_ego_m`, only those that near the ego.
pub fn choose_targets(
    spec: &BehaviourSpec,
    present: &[&VehicleSample],
    ego: Option<EgoAt<'_>>,
) -> Vec<String> {
    let t = &spec.targets;
    if t.near_ego_m.is_some() && ego.is_none() {
        return Vec::new();
    }
    let near = |v: &VehicleSample| match (t.near_ego_m, ego) {
        (Some(r), Some(e)) => {
            // The front bumper within r of the ego's centre, or the centre.
            let h = crate::observe::heading_from_sumo_angle(v.angle_deg);
            let cx = v.front_x_m - 0.5 * v.length_m * h.cos();
            let cy = v.front_y_m - 0.5 * v.length_m * h.sin();
            (cx - e.xy[0]).hypot(cy - e.xy[1]) <= r
        }
        _ => true,
    };
    let mut candidates: Vec<&str> = present
        .iter()
        .filter(|v| ego.is_none_or(|e| e.id != v.id))
        .filter(|v| t.class.as_deref().is_none_or(|c| v.vehicle_class == c))
        .filter(|v| t.ids.is_empty() || t.ids.contains(&v.id))
        .filter(|v| near(v))
        .map(|v| v.id.as_str())
        .collect();
    candidates.sort_unstable();
    if let Some(share) = t.share {
        let mut rng = ChaCha8Rng::seed_from_u64(t.seed);
        candidates.shuffle(&mut rng);
        let n = ((candidates.len() as f64) * share).ceil() as usize;
        candidates.truncate(n.max(1).min(candidates.len()));
        candidates.sort_unstable();
    }
    if let Some(max) = t.max {
        candidates.truncate(max);
    }
    candidates.into_iter().map(str::to_string).collect()
}

impl BehaviourEngine {
    pub fn new(schedule: Vec<BehaviourSpec>) -> Self {
        let mut pending = schedule;
        pending.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
        BehaviourEngine {
            pending,
            active: Vec::new(),
            copied_types: BTreeSet::new(),
        }
    }

    /// True when nothing is scheduled or acting.
    pub fn is_idle(&self) -> bool {
        self.pending.is_empty() && self.active.is_empty()
    }

    /// The behaviour acting on each agent now, by agent id.
    pub fn acting(&self) -> impl Iterator<Item = (String, &'static str)> + '_ {
        self.active
            .iter()
            .filter(|i| !i.is_done())
            .map(|i| (i.agent_id(), i.name()))
    }

    /// Every injection so far (done ones included).
    pub fn injections(&self) -> &[Injection] {
        &self.active
    }

    /// Start due behaviours and advance the active ones, after the step that
    /// reached `time_s` observed `vehicles` and walking `persons` (each
    /// sorted by id). Vehicles and persons that left end their injection.
    /// SUMO refusing a command for one ends that injection with an event; a
    /// fatal error stops the run.
    pub fn update(
        &mut self,
        time_s: f64,
        vehicles: &[VehicleSample],
        persons: &[VehicleSample],
        sim: &mut dyn Backend,
        ego: Option<EgoAt<'_>>,
    ) -> Result<Vec<BehaviourEvent>, BehaviourError> {
        let mut events = Vec::new();
        while self.pending.first().is_some_and(|s| s.start_s <= time_s) {
            let spec = self.pending.remove(0);
            if let Some(every_s) = spec.every_s.filter(|e| *e > 0.0) {
                // The next repetition, in start order.
                let mut next = spec.clone();
                next.start_s += every_s;
                let at = self.pending.partition_point(|s| s.start_s <= next.start_s);
                self.pending.insert(at, next);
            }
            let of_persons = spec.kind.targets_persons();
            let busy: BTreeSet<&str> = self
                .active
                .iter()
                .filter(|i| !i.is_done() && i.kind.targets_persons() == of_persons)
                .map(|i| i.vehicle.as_str())
                .collect();
            let present = if of_persons { persons } else { vehicles };
            let free: Vec<&VehicleSample> = present
                .iter()
                .filter(|v| !busy.contains(v.id.as_str()))
                .collect();
            let chosen = choose_targets(&spec, &free, ego);
            if chosen.is_empty() {
                let what = if of_persons { "person" } else { "vehicle" };
                events.push(BehaviourEvent {
                    vehicle: String::new(),
                    behaviour: spec.kind.name(),
                    time_s,
                    text: format!("{}: no {what} to apply it to", spec.kind.name()),
                });
            }
            for vehicle in chosen {
                self.active.push(Injection {
                    vehicle,
                    kind: spec.kind.clone(),
                    started_s: time_s,
                    phase: Phase::Armed,
                });
            }
        }
        for inj in self.active.iter_mut().filter(|i| !i.is_done()) {
            let present = if inj.kind.targets_persons() {
                persons
            } else {
                vehicles
            };
            let Ok(i) = present.binary_search_by(|v| v.id.as_str().cmp(&inj.vehicle)) else {
                inj.phase = Phase::Done;
                events.push(event(inj, time_s, "left; behaviour ended".into()));
                continue;
            };
            let v = &present[i];
            let advanced = if inj.kind.targets_persons() {
                advance_person(inj, v, time_s, sim, &mut self.copied_types)
            } else {
                advance(inj, v, time_s, sim)
            };
            match advanced {
                Ok(Some(text)) => events.push(event(inj, time_s, text)),
                Ok(None) => {}
                Err(TraciError::Command { message, .. }) => {
                    inj.phase = Phase::Done;
                    events.push(event(
                        inj,
                        time_s,
                        format!("SUMO refused: {message}; ended"),
                    ));
                }
                Err(e) => return Err(e.into()),
            }
        }
        Ok(events)
    }
}

fn event(inj: &Injection, time_s: f64, text: String) -> BehaviourEvent {
    BehaviourEvent {
        vehicle: inj.vehicle.clone(),
        behaviour: inj.name(),
        time_s,
        text,
    }
}

/// The edge the vehicle came from, if its route has one before the current.
fn previous_edge(
    sim: &mut dyn Backend,
    id: &str,
    road: &str,
) -> Result<Option<String>, TraciError> {
    let route = sim.vehicle_route(id)?;
    let idx = route.iter().position(|e| e == road);
    Ok(idx.and_then(|i| i.checked_sub(1)).map(|i| route[i].clone()))
}

/// Heading (radians, counter-clockwise from +x) of a lane's last segment
/// (`at_end`), else of the chord from its start to its end (a ramp bends
/// away from the main road only gradually).
fn lane_heading(
    sim: &mut dyn Backend,
    lane: &str,
    at_end: bool,
) -> Result<Option<f64>, TraciError> {
    let p = sim.lane_shape(lane)?;
    let seg = if at_end {
        p.len().checked_sub(2).map(|i| (p[i], p[i + 1]))
    } else {
        p.first()
            .zip(p.last())
            .filter(|_| p.len() >= 2)
            .map(|(a, b)| (*a, *b))
    };
    Ok(seg.map(|((x0, y0), (x1, y1))| (y1 - y0).atan2(x1 - x0)))
}

/// The exit to the right at one of the next three junctions of the
/// vehicle's route (a motorway diverge may come after an added ramp edge).
fn right_exit(sim: &mut dyn Backend, id: &str, road: &str) -> Result<Option<String>, TraciError> {
    let route = sim.vehicle_route(id)?;
    let Some(here) = route.iter().position(|e| e == road) else {
        return Ok(None);
    };
    for w in route[here..].windows(2).take(3) {
        if let Some(e) = exit_at(sim, &w[0], &w[1])? {
            return Ok(Some(e));
        }
    }
    Ok(None)
}

/// The exit to the right at the end of `road`: of the edges leaving its end
/// junction (not the way back), the one turning most to the right, if it
/// turns further right than the route's `next` edge by 10 degrees.
fn exit_at(sim: &mut dyn Backend, road: &str, next: &str) -> Result<Option<String>, TraciError> {
    let Some(heading_in) = lane_heading(sim, &format!("{road}_0"), true)? else {
        return Ok(None);
    };
    let from = sim.edge_junction(road, false)?;
    let end = sim.edge_junction(road, true)?;
    // Signed turn, degrees in (-180, 180]: negative is to the right.
    let turn = |sim: &mut dyn Backend, e: &str| -> Result<Option<f64>, TraciError> {
        let out = lane_heading(sim, &format!("{e}_0"), false)?;
        Ok(out.map(|h| {
            let d = (h - heading_in).to_degrees().rem_euclid(360.0);
            if d > 180.0 {
                d - 360.0
            } else {
                d
            }
        }))
    };
    let Some(next_turn) = turn(sim, next)? else {
        return Ok(None);
    };
    let mut best: Option<(f64, String)> = None;
    for e in sim.edge_ids()? {
        if e.starts_with(':') || e == next || e == road {
            continue;
        }
        if sim.edge_junction(&e, false)? != end || sim.edge_junction(&e, true)? == from {
            continue;
        }
        if let Some(a) = turn(sim, &e)? {
            if a < next_turn - 10.0 && a > -150.0 && best.as_ref().is_none_or(|(b, _)| a < *b) {
                best = Some((a, e));
            }
        }
    }
    Ok(best.map(|(_, e)| e))
}

/// The edge in the opposite direction of `edge` (from its end junction to
/// its start), if the network has one.
fn opposite_edge(sim: &mut dyn Backend, edge: &str) -> Result<Option<String>, TraciError> {
    if edge.starts_with(':') {
        return Ok(None);
    }
    let from = sim.edge_junction(edge, false)?;
    let to = sim.edge_junction(edge, true)?;
    for e in sim.edge_ids()? {
        if e.starts_with(':') || e == edge {
            continue;
        }
        if sim.edge_junction(&e, false)? == to && sim.edge_junction(&e, true)? == from {
            return Ok(Some(e));
        }
    }
    Ok(None)
}

/// SUMO's angle (degrees clockwise from north) of walking from `a` to `b`.
fn sumo_angle_deg(a: [f64; 2], b: [f64; 2]) -> f64 {
    (90.0 - (b[1] - a[1]).atan2(b[0] - a[0]).to_degrees()).rem_euclid(360.0)
}

fn lane_points(sim: &mut dyn Backend, lane: &str) -> Result<Vec<[f64; 2]>, TraciError> {
    Ok(sim
        .lane_shape(lane)?
        .into_iter()
        .map(|(x, y)| [x, y])
        .collect())
}

/// Whether `edge` is one of the pedestrian edges SUMO builds inside a
/// junction: `':<node>_<tag><index>'` with `tag` `'w'` (a walking area) or
/// `'c'` (a crossing).
fn is_junction_edge(edge: &str, tag: char) -> bool {
    edge.strip_prefix(':')
        .and_then(|e| e.rsplit_once('_'))
        .and_then(|(_, last)| last.strip_prefix(tag))
        .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
}

/// The parameter that lets a person's type walk against red lights (for up
/// to this many seconds of red).
const IGNORE_RED_PARAM: &str = "junctionModel.jmDriveAfterRedTime";

/// One step of one pedestrian injection; returns an event text when
/// something started or ended.
fn advance_person(
    inj: &mut Injection,
    p: &VehicleSample,
    t: f64,
    sim: &mut dyn Backend,
    copied_types: &mut BTreeSet<String>,
) -> Result<Option<String>, TraciError> {
    use destine_predictor::geometry::closest_on_polyline;
    let id = inj.vehicle.clone();
    let here = [p.front_x_m, p.front_y_m];
    match (&inj.kind, inj.phase.clone()) {
        (BehaviourKind::Jaywalking { .. }, Phase::Armed) => {
            if p.road_id.is_empty() || p.road_id.starts_with(':') {
                return Ok(None); // on a crossing or walking area: wait
            }
            let own = lane_points(sim, &p.lane_id)?;
            let Some((_, along_m, length_m)) = closest_on_polyline(here, &own) else {
                return Ok(None);
            };
            if along_m < JAYWALK_CLEAR_M || length_m - along_m < JAYWALK_CLEAR_M {
                return Ok(None); // near a junction: wait for mid-block
            }
            let Some(far_edge) = opposite_edge(sim, &p.road_id)? else {
                inj.phase = Phase::Done;
                return Ok(Some(format!(
                    "jaywalking: no far side to {}; skipped",
                    p.road_id
                )));
            };
            let far = lane_points(sim, &format!("{far_edge}_0"))?;
            let Some((to, _, _)) = closest_on_polyline(here, &far) else {
                return Ok(None);
            };
            let width_m = (to[0] - here[0]).hypot(to[1] - here[1]);
            if !(2.0..=40.0).contains(&width_m) {
                inj.phase = Phase::Done;
                return Ok(Some(format!(
                    "jaywalking: the far side of {} is {width_m:.1} m away; skipped",
                    p.road_id
                )));
            }
            inj.phase = Phase::Walk {
                from: here,
                to,
                t0: t,
                edge: far_edge.clone(),
            };
            Ok(Some(format!(
                "jaywalking: crossing {} mid-block to {far_edge} ({width_m:.1} m)",
                p.road_id
            )))
        }
        (BehaviourKind::Jaywalking { speed_mps }, Phase::Walk { from, to, t0, edge }) => {
            let width_m = (to[0] - from[0]).hypot(to[1] - from[1]);
            let walked_m = speed_mps * (t - t0);
            let angle_deg = sumo_angle_deg(from, to);
            if walked_m < width_m {
                let f = walked_m / width_m;
                let xy = [
                    from[0] + f * (to[0] - from[0]),
                    from[1] + f * (to[1] - from[1]),
                ];
                sim.person_move_to_xy(&id, &edge, xy, angle_deg, 2)?;
                return Ok(None);
            }
            // On the far sidewalk: walk on along it (SUMO keeps the rest of
            // the person's route).
            sim.person_move_to_xy(&id, &edge, to, angle_deg, 0)?;
            inj.phase = Phase::Done;
            Ok(Some(format!("jaywalking: reached {edge}")))
        }
        (BehaviourKind::CrossingOnRed { duration_s }, Phase::Armed) => {
            if !is_junction_edge(&p.road_id, 'w') || p.speed_mps > 0.1 {
                return Ok(None);
            }
            let next = sim.person_next_edge(&id)?;
            if !is_junction_edge(&next, 'c') {
                return Ok(None);
            }
            let reckless = format!("{}@crossing_on_red", p.type_id);
            if !copied_types.contains(&reckless) {
                sim.vehicletype_copy(&p.type_id, &reckless)?;
                sim.vehicletype_set_parameter(&reckless, IGNORE_RED_PARAM, "100000")?;
                copied_types.insert(reckless.clone());
            }
            sim.person_set_type(&id, &reckless)?;
            inj.phase = Phase::Red {
                until: t + duration_s,
                original: p.type_id.clone(),
                on_crossing: false,
            };
            Ok(Some(format!(
                "crossing_on_red: walking onto {next} against the light"
            )))
        }
        (
            BehaviourKind::CrossingOnRed { .. },
            Phase::Red {
                until,
                original,
                on_crossing,
            },
        ) => {
            let now_on_crossing = is_junction_edge(&p.road_id, 'c');
            if now_on_crossing || (!on_crossing && t < until) {
                inj.phase = Phase::Red {
                    until,
                    original,
                    on_crossing: on_crossing || now_on_crossing,
                };
                return Ok(None);
            }
            // Across (or out of time): obey the lights again.
            sim.person_set_type(&id, &original)?;
            inj.phase = Phase::Done;
            Ok(Some(if on_crossing {
                format!("crossing_on_red: across, on {}", p.lane_id)
            } else {
                "crossing_on_red: did not reach the crossing; ended".into()
            }))
        }
        _ => {
            inj.phase = Phase::Done;
            Ok(None)
        }
    }
}

/// One step of one injection; returns an event text when something started
/// or ended.
fn advance(
    inj: &mut Injection,
    v: &VehicleSample,
    t: f64,
    sim: &mut dyn Backend,
) -> Result<Option<String>, TraciError> {
    let id = inj.vehicle.clone();
    let veh = &mut *sim;
    let on_internal = v.road_id.starts_with(':');
    match (&inj.kind, inj.phase.clone()) {
        (BehaviourKind::SuddenStop { decel_mps2, hold_s }, Phase::Armed) => {
            let brake_s = (v.speed_mps / decel_mps2.max(0.1)).max(0.1);
            veh.set_speed_mode(&id, SPEED_MODE_RAW)?;
            veh.slow_down(&id, 0.0, brake_s)?;
            // slowDown brakes linearly at decel; setSpeed(0) before the end
            // would stop the car at once.
            inj.phase = Phase::Brake {
                stop_s: t + brake_s,
                until: t + brake_s + hold_s,
            };
            Ok(Some(format!(
                "sudden_stop: braking from {:.1} m/s at {decel_mps2} m/s2, holding {hold_s} s",
                v.speed_mps
            )))
        }
        (BehaviourKind::SuddenStop { .. }, Phase::Brake { stop_s, until }) => {
            if t + 1e-9 >= stop_s {
                // Braked: hold the standstill (setSpeed persists).
                veh.set_speed(&id, 0.0)?;
                inj.phase = Phase::Until(until);
            }
            Ok(None)
        }
        (BehaviourKind::SuddenStop { .. }, Phase::Until(end)) if t < end => {
            veh.set_speed(&id, 0.0)?;
            Ok(None)
        }
        (BehaviourKind::JunctionStall { hold_s }, Phase::Armed) => {
            if on_internal {
                veh.set_speed_mode(&id, SPEED_MODE_RAW)?;
                veh.set_speed(&id, 0.0)?;
                inj.phase = Phase::Until(t + hold_s);
                Ok(Some(format!(
                    "junction_stall: stopped on {} for {hold_s} s",
                    v.lane_id
                )))
            } else {
                Ok(None)
            }
        }
        (BehaviourKind::JunctionStall { .. }, Phase::Until(end)) if t < end => {
            veh.set_speed(&id, 0.0)?;
            Ok(None)
        }
        (BehaviourKind::UTurn, Phase::Armed) => {
            if on_internal {
                return Ok(None); // wait until on a normal edge
            }
            // Back the way it came: the opposite of the edge it came from,
            // else the opposite of the current edge, else (no opposite
            // direction) around to the edge it came from.
            let prev = previous_edge(sim, &id, &v.road_id)?;
            let mut targets = Vec::new();
            if let Some(p) = &prev {
                targets.extend(opposite_edge(sim, p)?);
            }
            targets.extend(opposite_edge(sim, &v.road_id)?);
            targets.extend(prev);
            for back in targets {
                match sim.change_target(&id, &back) {
                    Ok(()) => {
                        inj.phase = Phase::Until(t + 60.0);
                        return Ok(Some(format!("u_turn: from {} back to {back}", v.road_id)));
                    }
                    Err(TraciError::Command { .. }) => {} // unreachable: next
                    Err(e) => return Err(e),
                }
            }
            inj.phase = Phase::Done;
            Ok(Some(format!(
                "u_turn: no way back from {}; skipped",
                v.road_id
            )))
        }
        (BehaviourKind::UTurn, Phase::Until(end)) if t < end => {
            if v.road_id.starts_with(':') {
                return Ok(None);
            }
            let route = sim.vehicle_route(&id)?;
            if route.last() == Some(&v.road_id) {
                inj.phase = Phase::Done;
                return Ok(Some(format!("u_turn: back on {}", v.road_id)));
            }
            Ok(None)
        }
        (BehaviourKind::Reroute, Phase::Armed) => {
            if on_internal {
                return Ok(None);
            }
            let route = veh.vehicle_route(&id)?;
            // Seeded by the vehicle id and time: deterministic per run.
            let seed = id
                .bytes()
                .fold(t.to_bits(), |h, b| h.rotate_left(5) ^ u64::from(b));
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut edges: Vec<String> = sim
                .edge_ids()?
                .into_iter()
                .filter(|e| !e.starts_with(':') && !route.contains(e))
                .collect();
            edges.shuffle(&mut rng);
            for e in edges.iter().take(20) {
                if sim.change_target(&id, e).is_ok() {
                    inj.phase = Phase::Until(t + 30.0);
                    return Ok(Some(format!("reroute: new destination {e}")));
                }
            }
            inj.phase = Phase::Done;
            Ok(Some(
                "reroute: no reachable new destination; skipped".into(),
            ))
        }
        (BehaviourKind::LaneWeaving { changes, .. }, Phase::Armed) => {
            veh.set_lane_change_mode(&id, LANE_CHANGE_MODE_FORCED)?;
            inj.phase = Phase::Weave { left: *changes, t };
            Ok(Some(format!("lane_weaving: {changes} forced lane changes")))
        }
        (BehaviourKind::LaneWeaving { interval_s, .. }, Phase::Weave { left, t: next }) => {
            if left == 0 {
                if t < next {
                    return Ok(None); // the last change's interval
                }
                veh.set_lane_change_mode(&id, LANE_CHANGE_MODE_DEFAULT)?;
                inj.phase = Phase::Done;
                return Ok(Some("lane_weaving: done".into()));
            }
            if t >= next && !on_internal {
                let lane_index = veh.vehicle_lane_index(&id)?;
                let lanes = sim.edge_lane_count(&v.road_id)?;
                if lanes < 2 {
                    inj.phase = Phase::Weave { left, t: t + 0.5 };
                    return Ok(None);
                }
                let target = if lane_index + 1 < lanes {
                    lane_index + 1
                } else {
                    lane_index - 1
                };
                let target = i8::try_from(target).unwrap_or(0);
                sim.change_lane(&id, target, *interval_s)?;
                inj.phase = Phase::Weave {
                    left: left - 1,
                    t: t + interval_s,
                };
            }
            Ok(None)
        }
        (BehaviourKind::Speeding { factor, duration_s }, Phase::Armed) => {
            veh.set_speed_mode(&id, SPEED_MODE_IGNORE_LIMIT)?;
            inj.phase = Phase::Until(t + duration_s);
            Ok(Some(format!(
                "speeding: {factor} x the limit for {duration_s} s"
            )))
        }
        (BehaviourKind::Speeding { factor, .. }, Phase::Until(end)) if t < end => {
            let limit = sim.lane_max_speed(&v.lane_id)?;
            sim.set_speed(&id, limit * factor)?;
            Ok(None)
        }
        (BehaviourKind::RedLightRunning { duration_s }, Phase::Armed) => {
            veh.set_speed_mode(&id, SPEED_MODE_RUN_RED)?;
            inj.phase = Phase::Until(t + duration_s);
            Ok(Some(format!(
                "red_light_running: ignoring signals for {duration_s} s"
            )))
        }
        (
            BehaviourKind::SuddenAcceleration {
                delta_mps,
                ramp_s,
                hold_s,
            },
            Phase::Armed,
        ) => {
            // Raise the car's acceleration limit for the ramp rather than
            // switch off the safe-speed check (which alone bounds the
            // acceleration): it accelerates hard but not into its leader.
            let accel_mps2 = sim.vehicle_accel_mps2(&id)?;
            let ramp_accel = delta_mps / ramp_s.max(0.1);
            sim.set_accel(&id, accel_mps2.max(1.2 * ramp_accel))?;
            let veh = &mut *sim;
            veh.set_speed_mode(&id, SPEED_MODE_IGNORE_LIMIT)?;
            let target = v.speed_mps + delta_mps;
            veh.slow_down(&id, target, *ramp_s)?;
            inj.phase = Phase::Ramp {
                ramp_end: t + ramp_s,
                speed: target,
                until: t + ramp_s + hold_s,
                accel_mps2,
            };
            Ok(Some(format!(
                "sudden_acceleration: {:.1} -> {target:.1} m/s in {ramp_s} s",
                v.speed_mps
            )))
        }
        (
            BehaviourKind::SuddenAcceleration { .. },
            Phase::Ramp {
                ramp_end,
                speed,
                until,
                accel_mps2,
            },
        ) => {
            if t + 1e-9 >= ramp_end {
                // The slowDown ramp is over: hold the speed (setSpeed
                // persists; SUMO alone would fall back to its own speed).
                veh.set_speed(&id, speed)?;
                sim.set_accel(&id, accel_mps2)?;
                inj.phase = Phase::Until(until);
            }
            Ok(None)
        }
        (BehaviourKind::LateExit, Phase::Armed) => {
            if on_internal {
                return Ok(None);
            }
            let lane_index = veh.vehicle_lane_index(&id)?;
            if lane_index == 0 {
                // Already on the exit side: pick the far side first.
                let lanes = sim.edge_lane_count(&v.road_id)?;
                if lanes < 2 {
                    inj.phase = Phase::Done;
                    return Ok(Some("late_exit: single-lane road; skipped".into()));
                }
            }
            // Take the exit on the right at the next junction (a ramp), if
            // the route went on elsewhere.
            let exit = match right_exit(sim, &id, &v.road_id)? {
                Some(e) => match sim.change_target(&id, &e) {
                    Ok(()) => Some(e),
                    Err(TraciError::Command { .. }) => None,
                    Err(e) => return Err(e),
                },
                None => None,
            };
            sim.set_lane_change_mode(&id, LANE_CHANGE_MODE_FORCED)?;
            sim.change_lane(&id, 0, 10.0)?;
            inj.phase = Phase::Until(t + 10.0);
            let onto = exit
                .map(|e| format!(", exiting onto {e}"))
                .unwrap_or_default();
            Ok(Some(format!(
                "late_exit: cutting from lane {lane_index} to lane 0{onto}"
            )))
        }
        (BehaviourKind::Hesitation { cycles, stop_s, .. }, Phase::Armed) => {
            veh.set_speed_mode(&id, SPEED_MODE_RAW)?;
            veh.slow_down(&id, 0.0, *stop_s)?;
            inj.phase = Phase::Cycle {
                n: 0,
                stage: 0,
                t: t + stop_s,
            };
            Ok(Some(format!("hesitation: {cycles} stop-and-go cycles")))
        }
        (
            BehaviourKind::Hesitation {
                cycles,
                stop_s,
                wait_s,
                go_s,
            },
            Phase::Cycle { n, stage, t: until },
        ) => {
            if t < until {
                if stage == 1 {
                    veh.set_speed(&id, 0.0)?;
                }
                return Ok(None);
            }
            match stage {
                0 => {
                    veh.set_speed(&id, 0.0)?;
                    inj.phase = Phase::Cycle {
                        n,
                        stage: 1,
                        t: t + wait_s,
                    };
                }
                1 => {
                    // Drive on under SUMO's own rules (the raw mode would
                    // also ignore red lights and right of way).
                    veh.set_speed(&id, -1.0)?;
                    veh.set_speed_mode(&id, SPEED_MODE_DEFAULT)?;
                    inj.phase = Phase::Cycle {
                        n,
                        stage: 2,
                        t: t + go_s,
                    };
                }
                _ if n + 1 < *cycles => {
                    veh.set_speed_mode(&id, SPEED_MODE_RAW)?;
                    veh.slow_down(&id, 0.0, *stop_s)?;
                    inj.phase = Phase::Cycle {
                        n: n + 1,
                        stage: 0,
                        t: t + stop_s,
                    };
                }
                _ => {
                    veh.set_speed_mode(&id, SPEED_MODE_DEFAULT)?;
                    inj.phase = Phase::Done;
                    return Ok(Some("hesitation: done".into()));
                }
            }
            Ok(None)
        }
        (_, Phase::Until(end)) if t >= end => {
            // Time is up: hand control back to SUMO.
            let veh = &mut *sim;
            veh.set_speed(&id, -1.0)?;
            veh.set_speed_mode(&id, SPEED_MODE_DEFAULT)?;
            veh.set_lane_change_mode(&id, LANE_CHANGE_MODE_DEFAULT)?;
            inj.phase = Phase::Done;
            Ok(Some(format!("{}: ended, control back to SUMO", inj.name())))
        }
        _ => Ok(None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walking_areas_and_crossings_by_sumo_naming() {
        assert!(is_junction_edge(":C2_w3", 'w'));
        assert!(is_junction_edge(":C2_c12", 'c'));
        assert!(is_junction_edge(":a_w_b_w0", 'w'));
        // An internal lane of a junction whose id holds `_w` / `_c`.
        assert!(!is_junction_edge(":x_west_0", 'w'));
        assert!(!is_junction_edge(":n_c_3", 'c'));
        assert!(!is_junction_edge("C2B2", 'w'));
        assert!(!is_junction_edge(":C2_w", 'w'));
        assert!(!is_junction_edge(":C2_w3", 'c'));
    }

    fn car(id: &str, x_m: f64) -> VehicleSample {
        VehicleSample {
            id: id.to_owned(),
            front_x_m: x_m,
            front_y_m: 0.0,
            angle_deg: 90.0,
            speed_mps: 10.0,
            length_m: 4.0,
            width_m: 2.0,
            lane_id: "e_0".to_owned(),
            road_id: "e".to_owned(),
            vehicle_class: "passenger".to_owned(),
            type_id: "car".to_owned(),
        }
    }

    #[test]
    fn near_ego_targets_only_vehicles_around_the_ego_and_never_the_ego() {
        let spec = &parse(
            "[[behaviours]]\nkind = \"sudden_stop\"\nstart_s = 5\nnear_ego_m = 30\nevery_s = 10",
        )
        .unwrap()[0];
        assert_eq!(spec.every_s, Some(10.0));
        // Centres at 8, 38, 98 m (front bumpers 2 m ahead).
        let cars = [car("a", 10.0), car("b", 40.0), car("ego", 100.0)];
        let present: Vec<&VehicleSample> = cars.iter().collect();
        let at = |x: f64| EgoAt {
            id: "ego",
            xy: [x, 0.0],
        };
        assert_eq!(choose_targets(spec, &present, Some(at(20.0))), ["a", "b"]);
        assert_eq!(choose_targets(spec, &present, Some(at(60.0))), ["b"]);
        assert!(choose_targets(spec, &present, Some(at(98.0))).is_empty());
        // No ego driven: nothing is near it.
        assert!(choose_targets(spec, &present, None).is_empty());
        // Without near_ego_m every vehicle but the ego may be chosen.
        let anywhere = &parse("[[behaviours]]\nkind = \"u_turn\"\nstart_s = 5").unwrap()[0];
        assert_eq!(
            choose_targets(anywhere, &present, Some(at(0.0))),
            ["a", "b"]
        );
    }

    /// Parse a `[[behaviours]]` file's text.
    fn parse(text: &str) -> Result<Vec<BehaviourSpec>, BehaviourError> {
        let v: toml::Value = toml::from_str(text).unwrap();
        parse_schedule(&v["behaviours"])
    }

    /// The error of the second of two behaviours (the first is valid), so
    /// the index in the message is checked too.
    fn second_fails(table: &str) -> String {
        let text = format!(
            "[[behaviours]]\nkind = \"speeding\"\nstart_s = 1\n\n[[behaviours]]\n{table}\n"
        );
        match parse(&text) {
            Ok(specs) => panic!("accepted {table:?}: {specs:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn behaviour_parameters_out_of_range_are_refused_naming_index_and_field() {
        let cases = [
            (
                "kind = \"sudden_stop\"\nstart_s = 5\ndecel_mps2 = -3.0",
                "decel_mps2",
            ),
            (
                "kind = \"sudden_stop\"\nstart_s = 5\nhold_s = nan",
                "hold_s",
            ),
            ("kind = \"speeding\"\nstart_s = 5\nfactor = -1.6", "factor"),
            (
                "kind = \"speeding\"\nstart_s = 5\nduration_s = 0",
                "duration_s",
            ),
            (
                "kind = \"red_light_running\"\nstart_s = 5\nduration_s = nan",
                "duration_s",
            ),
            (
                "kind = \"junction_stall\"\nstart_s = 5\nhold_s = 0",
                "hold_s",
            ),
            (
                "kind = \"lane_weaving\"\nstart_s = 5\ninterval_s = -1",
                "interval_s",
            ),
            (
                "kind = \"lane_weaving\"\nstart_s = 5\nchanges = 0",
                "changes",
            ),
            (
                "kind = \"sudden_acceleration\"\nstart_s = 5\nramp_s = 0",
                "ramp_s",
            ),
            (
                "kind = \"sudden_acceleration\"\nstart_s = 5\ndelta_mps = -2",
                "delta_mps",
            ),
            ("kind = \"hesitation\"\nstart_s = 5\nwait_s = inf", "wait_s"),
            ("kind = \"hesitation\"\nstart_s = 5\ncycles = 0", "cycles"),
            ("kind = \"u_turn\"\nstart_s = nan", "start_s"),
            ("kind = \"u_turn\"\nstart_s = 5\nshare = 1.5", "share"),
            ("kind = \"u_turn\"\nstart_s = 5\nmax = 0", "max"),
            (
                "kind = \"u_turn\"\nstart_s = 5\nclass = \"spaceship\"",
                "class",
            ),
            ("kind = \"u_turn\"\nstart_s = 5\nids = [\"\"]", "ids"),
            (
                "kind = \"u_turn\"\nstart_s = 5\nnear_ego_m = 0",
                "near_ego_m",
            ),
            ("kind = \"u_turn\"\nstart_s = 5\nevery_s = 0", "every_s"),
        ];
        for (table, field) in cases {
            let e = second_fails(table);
            let kind = table.split('"').nth(1).unwrap_or_default().to_string();
            assert!(
                e.contains(&format!("behaviour 2 ({kind}): field `{field}`")),
                "{table:?}: {e}"
            );
        }
        let e = second_fails("kind = \"u_turn\"\nstart_s = 5\nclass = \"spaceship\"");
        assert!(
            e.contains("\"spaceship\"") && e.contains("passenger"),
            "{e}"
        );
    }

    #[test]
    fn behaviour_schedule_type_errors_name_the_index() {
        let e = second_fails("kind = \"warp\"\nstart_s = 5");
        assert!(e.contains("behaviour 2:") && e.contains("warp"), "{e}");
        let e = second_fails("kind = \"sudden_stop\"\nstart_s = 5\nhold = 5");
        assert!(
            e.contains("behaviour 2 (sudden_stop): unknown field `hold`"),
            "{e}"
        );
        let v: toml::Value = toml::from_str("behaviours = 3").unwrap();
        let e = parse_schedule(&v["behaviours"]).unwrap_err().to_string();
        assert!(e.contains("array of [[behaviours]] tables"), "{e}");
    }

    #[test]
    fn behaviour_schedules_in_range_are_taken_with_their_defaults() {
        let specs = parse(
            "[[behaviours]]\nkind = \"sudden_stop\"\nstart_s = 0\nclass = \"passenger\"\n\
             ids = [\"a\"]\nmax = 1\nshare = 1.0\n\n\
             [[behaviours]]\nkind = \"speeding\"\nstart_s = 3.5\nfactor = 0.8\n",
        )
        .unwrap();
        assert_eq!(
            specs[0].kind,
            BehaviourKind::SuddenStop {
                decel_mps2: 7.0,
                hold_s: 5.0
            }
        );
        assert_eq!(specs[0].targets.class.as_deref(), Some("passenger"));
        assert_eq!(
            specs[1].kind,
            BehaviourKind::Speeding {
                factor: 0.8,
                duration_s: 20.0
            }
        );
        // Every shipped suite's schedules are valid.
        let suites = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/suites");
        let mut n = 0;
        for entry in std::fs::read_dir(&suites).unwrap() {
            let path = entry.unwrap().path();
            let v: toml::Value = toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
            for run in v["run"].as_array().unwrap() {
                if let Some(b) = run.get("behaviours") {
                    n += parse_schedule(b)
                        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
                        .len();
                }
            }
        }
        assert!(n >= 10, "{n} behaviours in the shipped suites");
    }
}
