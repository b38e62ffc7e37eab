//! A TraCI client for SUMO 1.28 (API 22), in three layers:
//! [`codec`] (bytes, no I/O), [`connection`] (framing, status, timeouts) and
//! the typed domains ([`vehicle`], [`simulation`], [`subscription`]).

pub mod codec;
pub mod connection;
pub mod constants;
pub mod error;
pub mod person;
pub mod simulation;
pub mod subscription;
pub mod trafficlight;
pub mod vehicle;

pub use codec::Value;
pub use connection::{ConnectOptions, Connection, Response};
pub use error::{FatalError, TraciError};
pub use subscription::{StepObservation, VehicleFollower, VehicleSample};

impl Connection {
    /// Vehicle-domain commands.
    pub fn vehicle(&mut self) -> vehicle::Vehicle<'_> {
        vehicle::Vehicle::new(self)
    }

    /// Simulation-domain commands.
    pub fn simulation(&mut self) -> simulation::Simulation<'_> {
        simulation::Simulation::new(self)
    }
}

impl Connection {
    /// The speed limit of a lane, m/s.
    pub fn lane_max_speed(&mut self, lane_id: &str) -> error::Result<f64> {
        let v = self.get(
            constants::CMD_GET_LANE_VARIABLE,
            constants::VAR_MAXSPEED,
            lane_id,
        )?;
        v.as_f64()
            .ok_or_else(|| vehicle::wrong_type("lane max speed", lane_id, &v))
    }

    /// The number of lanes of an edge.
    pub fn edge_lane_count(&mut self, edge_id: &str) -> error::Result<i32> {
        let v = self.get(
            constants::CMD_GET_EDGE_VARIABLE,
            constants::VAR_LANE_INDEX,
            edge_id,
        )?;
        v.as_i32()
            .ok_or_else(|| vehicle::wrong_type("edge lane count", edge_id, &v))
    }

    /// A lane's centre line, `(x_m, y_m)` points in the network frame.
    pub fn lane_shape(&mut self, lane_id: &str) -> error::Result<Vec<(f64, f64)>> {
        match self.get(
            constants::CMD_GET_LANE_VARIABLE,
            constants::VAR_SHAPE,
            lane_id,
        )? {
            Value::Polygon(p) => Ok(p),
            other => Err(vehicle::wrong_type("lane shape", lane_id, &other)),
        }
    }

    /// The junction an edge starts at (`to == false`) or ends at.
    pub fn edge_junction(&mut self, edge_id: &str, to: bool) -> error::Result<String> {
        let var = if to {
            constants::TO_JUNCTION
        } else {
            constants::FROM_JUNCTION
        };
        match self.get(constants::CMD_GET_EDGE_VARIABLE, var, edge_id)? {
            Value::String(s) => Ok(s),
            other => Err(vehicle::wrong_type("edge junction", edge_id, &other)),
        }
    }

    /// Every edge id of the network (internal ones included).
    pub fn edge_ids(&mut self) -> error::Result<Vec<String>> {
        match self.get(
            constants::CMD_GET_EDGE_VARIABLE,
            constants::TRACI_ID_LIST,
            "",
        )? {
            Value::StringList(l) => Ok(l),
            other => Err(vehicle::wrong_type("edge id list", "", &other)),
        }
    }
}
