//! Variable subscriptions that follow vehicles and persons as they depart,
//! so that one simulation step returns the state of every vehicle and of
//! every walking person.
//!
//! Each step is one round trip (`simulationStep`, answered with every
//! subscribed vehicle's variables and the simulation's departed/arrived
//! lists). On steps where vehicles departed, a second round trip subscribes
//! all of them at once; its answers already carry their current values, so
//! every vehicle is observed from its first step on.

use std::collections::BTreeSet;

use super::codec::{SubscribedVar, SubscriptionResult, Value, Writer};
use super::connection::{Connection, Response};
use super::constants as tc;
use super::error::{FatalError, Result, TraciError};

/// SUMO's "no value" double, the default begin/end of a subscription
/// (subscribe from now until the object disappears).
pub const INVALID_DOUBLE: f64 = -1_073_741_824.0;

/// The vehicle variables every step reads, in this order.
pub const VEHICLE_VARS: [u8; 9] = [
    tc::VAR_POSITION,
    tc::VAR_ANGLE,
    tc::VAR_SPEED,
    tc::VAR_LENGTH,
    tc::VAR_WIDTH,
    tc::VAR_LANE_ID,
    tc::VAR_ROAD_ID,
    tc::VAR_VEHICLECLASS,
    tc::VAR_TYPE,
];

/// The person variables every step reads, in this order: the vehicle ones,
/// then the vehicle the person rides in (persons riding are not observed:
/// their vehicle is).
pub const PERSON_VARS: [u8; 10] = {
    let mut vars = [tc::VAR_VEHICLE; 10];
    let mut i = 0;
    while i < VEHICLE_VARS.len() {
        vars[i] = VEHICLE_VARS[i];
        i += 1;
    }
    vars
};

/// The simulation variables every step reads.
pub const SIM_VARS: [u8; 7] = [
    tc::VAR_TIME,
    tc::VAR_DEPARTED_VEHICLES_IDS,
    tc::VAR_ARRIVED_VEHICLES_IDS,
    tc::VAR_TELEPORT_STARTING_VEHICLES_IDS,
    tc::VAR_MIN_EXPECTED_VEHICLES,
    tc::VAR_DEPARTED_PERSONS_IDS,
    tc::VAR_ARRIVED_PERSONS_IDS,
];

/// Which kind of SUMO object a subscription follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Domain {
    Vehicle,
    Person,
}

impl Domain {
    fn subscribe_command(self) -> u8 {
        match self {
            Domain::Vehicle => tc::CMD_SUBSCRIBE_VEHICLE_VARIABLE,
            Domain::Person => tc::CMD_SUBSCRIBE_PERSON_VARIABLE,
        }
    }

    fn vars(self) -> &'static [u8] {
        match self {
            Domain::Vehicle => &VEHICLE_VARS,
            Domain::Person => &PERSON_VARS,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Domain::Vehicle => "vehicle",
            Domain::Person => "person",
        }
    }
}

/// One vehicle's (or walking person's) raw state at one step, in SUMO's own
/// conventions.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleSample {
    pub id: String,
    /// Front-bumper position, metres, network frame (a person's position,
    /// which SUMO also takes as its front).
    pub front_x_m: f64,
    pub front_y_m: f64,
    /// Degrees clockwise from north (SUMO's convention).
    pub angle_deg: f64,
    pub speed_mps: f64,
    pub length_m: f64,
    pub width_m: f64,
    pub lane_id: String,
    pub road_id: String,
    pub vehicle_class: String,
    pub type_id: String,
}

/// What one step observed.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StepObservation {
    /// Simulation time after the step, seconds.
    pub time_s: f64,
    pub departed: Vec<String>,
    pub arrived: Vec<String>,
    /// Vehicles that started a teleport in this step.
    pub teleporting: Vec<String>,
    /// Vehicles in the network plus those waiting to depart.
    pub min_expected_vehicles: i32,
    /// Every vehicle observed, sorted by id.
    pub vehicles: Vec<VehicleSample>,
    /// Vehicles that could not be read this step, with SUMO's reason.
    pub unreadable: Vec<(String, String)>,
    /// Persons that departed / arrived in this step.
    pub persons_departed: Vec<String>,
    pub persons_arrived: Vec<String>,
    /// Every walking person observed (riding ones are not), sorted by id.
    /// Their ids are SUMO's person ids, a namespace apart from vehicles'.
    pub persons: Vec<VehicleSample>,
    /// Persons that could not be read this step, with SUMO's reason.
    pub persons_unreadable: Vec<(String, String)>,
}

/// Keeps a variable subscription on every vehicle and person in the
/// network.
#[derive(Debug, Default)]
pub struct VehicleFollower {
    started: bool,
    subscribed: BTreeSet<String>,
    persons: BTreeSet<String>,
    w: Writer,
}

fn protocol(msg: String) -> TraciError {
    TraciError::Fatal(FatalError::Protocol(msg))
}

impl VehicleFollower {
    pub fn new() -> Self {
        Self::default()
    }

    /// Vehicles currently followed.
    pub fn followed(&self) -> impl Iterator<Item = &str> {
        self.subscribed.iter().map(String::as_str)
    }

    /// Subscribe to the simulation variables and to every vehicle already in
    /// the network. Called by the first [`VehicleFollower::step`] if needed.
    pub fn start(&mut self, conn: &mut Connection) -> Result<()> {
        if self.started {
            return Ok(());
        }
        self.w.clear();
        self.w.subscribe_command(
            tc::CMD_SUBSCRIBE_SIM_VARIABLE,
            INVALID_DOUBLE,
            INVALID_DOUBLE,
            "",
            &SIM_VARS,
        )?;
        let mut resp = conn.exchange(&self.w)?;
        resp.status(tc::CMD_SUBSCRIBE_SIM_VARIABLE, "", 0)?;
        resp.subscription()?;
        let existing = conn.vehicle().id_list()?;
        let mut scratch = StepObservation::default();
        self.subscribe(conn, Domain::Vehicle, &existing, &mut scratch)?;
        let persons = match conn.get(tc::CMD_GET_PERSON_VARIABLE, tc::TRACI_ID_LIST, "")? {
            Value::StringList(l) => l,
            other => {
                return Err(protocol(format!(
                    "person id list came as {}",
                    other.type_name()
                )))
            }
        };
        self.subscribe(conn, Domain::Person, &persons, &mut scratch)?;
        self.started = true;
        Ok(())
    }

    /// Advance the simulation one step and observe every vehicle.
    pub fn step(&mut self, conn: &mut Connection) -> Result<StepObservation> {
        self.start(conn)?;
        self.w.clear();
        self.w.command(tc::CMD_SIMSTEP, |w| {
            w.f64(0.0);
            Ok(())
        })?;
        let mut obs = StepObservation::default();
        {
            let mut resp = conn.exchange(&self.w)?;
            resp.status(tc::CMD_SIMSTEP, "", 0)?;
            let n = resp.i32()?;
            for _ in 0..n {
                let result = resp.subscription()?;
                match result.response_id {
                    id if id
                        == tc::CMD_SUBSCRIBE_SIM_VARIABLE.wrapping_add(tc::RESPONSE_OFFSET) =>
                    {
                        read_simulation(result, &mut obs)?
                    }
                    id if id
                        == tc::CMD_SUBSCRIBE_VEHICLE_VARIABLE.wrapping_add(tc::RESPONSE_OFFSET) =>
                    {
                        push_sample(result, Domain::Vehicle, &mut obs)?
                    }
                    id if id
                        == tc::CMD_SUBSCRIBE_PERSON_VARIABLE.wrapping_add(tc::RESPONSE_OFFSET) =>
                    {
                        push_sample(result, Domain::Person, &mut obs)?
                    }
                    other => {
                        return Err(protocol(format!(
                            "unexpected subscription result 0x{other:02x} for '{}'",
                            result.object
                        )))
                    }
                }
            }
        }
        for id in &obs.arrived {
            self.subscribed.remove(id);
        }
        for id in &obs.persons_arrived {
            self.persons.remove(id);
        }
        let departed = std::mem::take(&mut obs.departed);
        self.subscribe(conn, Domain::Vehicle, &departed, &mut obs)?;
        obs.departed = departed;
        let departed = std::mem::take(&mut obs.persons_departed);
        self.subscribe(conn, Domain::Person, &departed, &mut obs)?;
        obs.persons_departed = departed;
        for list in [&mut obs.vehicles, &mut obs.persons] {
            list.sort_by(|a, b| a.id.cmp(&b.id));
            list.dedup_by(|a, b| a.id == b.id);
        }
        Ok(obs)
    }

    /// Subscribe `ids` of `domain` in one round trip; their current states go
    /// into `obs`. One SUMO refuses (it already left) is listed as unreadable.
    fn subscribe(
        &mut self,
        conn: &mut Connection,
        domain: Domain,
        ids: &[String],
        obs: &mut StepObservation,
    ) -> Result<()> {
        let followed = match domain {
            Domain::Vehicle => &self.subscribed,
            Domain::Person => &self.persons,
        };
        let new: Vec<&String> = ids.iter().filter(|id| !followed.contains(*id)).collect();
        if new.is_empty() {
            return Ok(());
        }
        self.w.clear();
        for id in &new {
            self.w.subscribe_command(
                domain.subscribe_command(),
                INVALID_DOUBLE,
                INVALID_DOUBLE,
                id,
                domain.vars(),
            )?;
        }
        let mut resp: Response<'_> = conn.exchange(&self.w)?;
        let followed = match domain {
            Domain::Vehicle => &mut self.subscribed,
            Domain::Person => &mut self.persons,
        };
        for id in new {
            match resp.status(domain.subscribe_command(), id, 0) {
                Ok(()) => {
                    let result = resp.subscription()?;
                    if result.object != *id {
                        return Err(protocol(format!(
                            "subscribed '{id}', got the answer for '{}'",
                            result.object
                        )));
                    }
                    push_sample(result, domain, obs)?;
                    followed.insert(id.clone());
                }
                Err(TraciError::Command { message, .. }) => {
                    unreadable_of(obs, domain).push((id.clone(), message));
                }
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }
}

fn string_list(v: &SubscribedVar, what: &str) -> Result<Vec<String>> {
    match &v.value {
        Ok(Value::StringList(l)) => Ok(l.clone()),
        Ok(other) => Err(protocol(format!(
            "simulation {what} came as {}",
            other.type_name()
        ))),
        Err(e) => Err(protocol(format!("simulation {what}: {e}"))),
    }
}

fn read_simulation(result: SubscriptionResult, obs: &mut StepObservation) -> Result<()> {
    for v in &result.vars {
        match v.var {
            tc::VAR_TIME => {
                obs.time_s = match &v.value {
                    Ok(Value::Double(t)) => *t,
                    _ => return Err(protocol("simulation time is not a double".into())),
                }
            }
            tc::VAR_DEPARTED_VEHICLES_IDS => obs.departed = string_list(v, "departed ids")?,
            tc::VAR_ARRIVED_VEHICLES_IDS => obs.arrived = string_list(v, "arrived ids")?,
            tc::VAR_TELEPORT_STARTING_VEHICLES_IDS => {
                obs.teleporting = string_list(v, "teleporting ids")?
            }
            tc::VAR_DEPARTED_PERSONS_IDS => {
                obs.persons_departed = string_list(v, "departed person ids")?
            }
            tc::VAR_ARRIVED_PERSONS_IDS => {
                obs.persons_arrived = string_list(v, "arrived person ids")?
            }
            tc::VAR_MIN_EXPECTED_VEHICLES => {
                obs.min_expected_vehicles = match &v.value {
                    Ok(Value::Int(n)) => *n,
                    _ => return Err(protocol("expected vehicle count is not an int".into())),
                }
            }
            _ => {}
        }
    }
    Ok(())
}

fn unreadable_of(obs: &mut StepObservation, domain: Domain) -> &mut Vec<(String, String)> {
    match domain {
        Domain::Vehicle => &mut obs.unreadable,
        Domain::Person => &mut obs.persons_unreadable,
    }
}

/// Turn one vehicle's or person's subscription result into a sample; one
/// whose variables SUMO could not read goes to the domain's unreadable list,
/// a person riding a vehicle is left out.
fn push_sample(
    result: SubscriptionResult,
    domain: Domain,
    obs: &mut StepObservation,
) -> Result<()> {
    let SubscriptionResult { object, vars, .. } = result;
    let mut riding = false;
    let mut s = VehicleSample {
        id: object,
        front_x_m: f64::NAN,
        front_y_m: f64::NAN,
        angle_deg: f64::NAN,
        speed_mps: f64::NAN,
        length_m: f64::NAN,
        width_m: f64::NAN,
        lane_id: String::new(),
        road_id: String::new(),
        vehicle_class: String::new(),
        type_id: String::new(),
    };
    let mut seen = 0usize;
    for SubscribedVar { var, value } in vars {
        let value = match value {
            Ok(v) => v,
            Err(reason) => {
                unreadable_of(obs, domain).push((s.id, reason));
                return Ok(());
            }
        };
        match (var, value) {
            (tc::VAR_POSITION, Value::Position2D { x, y }) => {
                s.front_x_m = x;
                s.front_y_m = y;
            }
            (tc::VAR_ANGLE, Value::Double(d)) => {
                s.angle_deg = d;
            }
            (tc::VAR_SPEED, Value::Double(d)) => {
                s.speed_mps = d;
            }
            (tc::VAR_LENGTH, Value::Double(d)) => {
                s.length_m = d;
            }
            (tc::VAR_WIDTH, Value::Double(d)) => {
                s.width_m = d;
            }
            (tc::VAR_LANE_ID, Value::String(v)) => {
                s.lane_id = v;
            }
            (tc::VAR_ROAD_ID, Value::String(v)) => {
                s.road_id = v;
            }
            (tc::VAR_VEHICLECLASS, Value::String(v)) => {
                s.vehicle_class = v;
            }
            (tc::VAR_TYPE, Value::String(v)) => {
                s.type_id = v;
            }
            (tc::VAR_VEHICLE, Value::String(v)) if domain == Domain::Person => {
                riding = !v.is_empty();
            }
            (var, other) => {
                return Err(protocol(format!(
                    "{} '{}' variable 0x{var:02x} came as {}",
                    domain.name(),
                    s.id,
                    other.type_name()
                )))
            }
        }
        seen += 1;
    }
    let expected = domain.vars().len();
    if seen != expected {
        let reason = format!("{seen} of {expected} subscribed variables came back");
        unreadable_of(obs, domain).push((s.id, reason));
        return Ok(());
    }
    match domain {
        Domain::Vehicle => obs.vehicles.push(s),
        Domain::Person if !riding => obs.persons.push(s),
        Domain::Person => {}
    }
    Ok(())
}
