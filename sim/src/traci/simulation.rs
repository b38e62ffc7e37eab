//! The simulation domain: stepping, time, departed/arrived vehicles.

use super::codec::{Value, Writer};
use super::connection::Connection;
use super::constants as tc;
use super::error::Result;
use super::vehicle::wrong_type;

const GET: u8 = tc::CMD_GET_SIM_VARIABLE;

/// Simulation commands on one connection: `conn.simulation().time_s()`.
#[derive(Debug)]
pub struct Simulation<'a> {
    conn: &'a mut Connection,
}

impl<'a> Simulation<'a> {
    pub(crate) fn new(conn: &'a mut Connection) -> Self {
        Simulation { conn }
    }

    fn string_list(&mut self, var: u8, what: &str) -> Result<Vec<String>> {
        match self.conn.get(GET, var, "")? {
            Value::StringList(l) => Ok(l),
            other => Err(wrong_type(what, "simulation", &other)),
        }
    }

    /// Advance one step (`target_time_s = 0`) or up to `target_time_s`.
    /// Subscription results that come back are discarded: use
    /// [`super::subscription::VehicleFollower`] to step and observe.
    pub fn step(&mut self, target_time_s: f64) -> Result<()> {
        let mut w = Writer::new();
        w.command(tc::CMD_SIMSTEP, |w| {
            w.f64(target_time_s);
            Ok(())
        })?;
        let mut resp = self.conn.exchange(&w)?;
        resp.status(tc::CMD_SIMSTEP, "", 0)?;
        let n = resp.i32()?;
        for _ in 0..n {
            resp.subscription()?;
        }
        Ok(())
    }

    /// Current simulation time, seconds.
    pub fn time_s(&mut self) -> Result<f64> {
        let v = self.conn.get(GET, tc::VAR_TIME, "")?;
        v.as_f64()
            .ok_or_else(|| wrong_type("time", "simulation", &v))
    }

    /// Step length, seconds.
    pub fn delta_t_s(&mut self) -> Result<f64> {
        let v = self.conn.get(GET, tc::VAR_DELTA_T, "")?;
        v.as_f64()
            .ok_or_else(|| wrong_type("delta t", "simulation", &v))
    }

    /// The configured end time (`--end`), seconds; -1 when there is none.
    pub fn end_time_s(&mut self) -> Result<f64> {
        let v = self.conn.get(GET, tc::VAR_END, "")?;
        v.as_f64()
            .ok_or_else(|| wrong_type("end time", "simulation", &v))
    }

    /// Vehicles that departed in the last step.
    pub fn departed_ids(&mut self) -> Result<Vec<String>> {
        self.string_list(tc::VAR_DEPARTED_VEHICLES_IDS, "departed ids")
    }

    /// Vehicles that arrived in the last step.
    pub fn arrived_ids(&mut self) -> Result<Vec<String>> {
        self.string_list(tc::VAR_ARRIVED_VEHICLES_IDS, "arrived ids")
    }

    /// Vehicles involved in a collision in the last step (both sides; SUMO
    /// detects collisions with `--collision.action warn` or stronger).
    pub fn colliding_ids(&mut self) -> Result<Vec<String>> {
        self.string_list(tc::VAR_COLLIDING_VEHICLES_IDS, "colliding ids")
    }

    /// Vehicles loaded (read from the routes) in the last step.
    pub fn loaded_vehicles(&mut self) -> Result<i32> {
        let v = self.conn.get(GET, tc::VAR_LOADED_VEHICLES_NUMBER, "")?;
        v.as_i32()
            .ok_or_else(|| wrong_type("loaded vehicle count", "simulation", &v))
    }

    /// Vehicles in the network plus those still waiting to depart; 0 when
    /// the scenario is over.
    pub fn min_expected_vehicles(&mut self) -> Result<i32> {
        let v = self.conn.get(GET, tc::VAR_MIN_EXPECTED_VEHICLES, "")?;
        v.as_i32()
            .ok_or_else(|| wrong_type("expected vehicle count", "simulation", &v))
    }
}
