//! Variable subscriptions that follow vehicles as they depart, so that one
//! simulation step returns the state of every vehicle.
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

/// The simulation variables every step reads.
pub const SIM_VARS: [u8; 5] = [
    tc::VAR_TIME,
    tc::VAR_DEPARTED_VEHICLES_IDS,
    tc::VAR_ARRIVED_VEHICLES_IDS,
    tc::VAR_TELEPORT_STARTING_VEHICLES_IDS,
    tc::VAR_MIN_EXPECTED_VEHICLES,
];

/// One vehicle's raw state at one step, in SUMO's own conventions.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleSample {
    pub id: String,
    /// Front-bumper position, metres, network frame.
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
}

/// Keeps a vehicle-variable subscription on every vehicle in the network.
#[derive(Debug, Default)]
pub struct VehicleFollower {
    started: bool,
    subscribed: BTreeSet<String>,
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
        self.subscribe_vehicles(conn, &existing, &mut scratch)?;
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
                        push_vehicle(result, &mut obs)?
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
        let departed = obs.departed.clone();
        self.subscribe_vehicles(conn, &departed, &mut obs)?;
        obs.vehicles.sort_by(|a, b| a.id.cmp(&b.id));
        obs.vehicles.dedup_by(|a, b| a.id == b.id);
        Ok(obs)
    }

    /// Subscribe `ids` in one round trip; their current states go into `obs`.
    /// A vehicle SUMO refuses (it already left) is listed as unreadable.
    fn subscribe_vehicles(
        &mut self,
        conn: &mut Connection,
        ids: &[String],
        obs: &mut StepObservation,
    ) -> Result<()> {
        let new: Vec<&String> = ids
            .iter()
            .filter(|id| !self.subscribed.contains(*id))
            .collect();
        if new.is_empty() {
            return Ok(());
        }
        self.w.clear();
        for id in &new {
            self.w.subscribe_command(
                tc::CMD_SUBSCRIBE_VEHICLE_VARIABLE,
                INVALID_DOUBLE,
                INVALID_DOUBLE,
                id,
                &VEHICLE_VARS,
            )?;
        }
        let mut resp: Response<'_> = conn.exchange(&self.w)?;
        for id in new {
            match resp.status(tc::CMD_SUBSCRIBE_VEHICLE_VARIABLE, id, 0) {
                Ok(()) => {
                    let result = resp.subscription()?;
                    if result.object != *id {
                        return Err(protocol(format!(
                            "subscribed '{id}', got the answer for '{}'",
                            result.object
                        )));
                    }
                    push_vehicle(result, obs)?;
                    self.subscribed.insert(id.clone());
                }
                Err(TraciError::Command { message, .. }) => {
                    obs.unreadable.push((id.clone(), message));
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

/// Turn one vehicle's subscription result into a sample; a vehicle whose
/// variables SUMO could not read goes to `obs.unreadable`.
fn push_vehicle(result: SubscriptionResult, obs: &mut StepObservation) -> Result<()> {
    let SubscriptionResult { object, vars, .. } = result;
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
                obs.unreadable.push((s.id, reason));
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
            (var, other) => {
                return Err(protocol(format!(
                    "vehicle '{}' variable 0x{var:02x} came as {}",
                    s.id,
                    other.type_name()
                )))
            }
        }
        seen += 1;
    }
    if seen != VEHICLE_VARS.len() {
        obs.unreadable.push((
            s.id,
            format!(
                "{seen} of {} subscribed variables came back",
                VEHICLE_VARS.len()
            ),
        ));
        return Ok(());
    }
    obs.vehicles.push(s);
    Ok(())
}
