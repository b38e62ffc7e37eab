//! The vehicle domain: typed getters and setters over the generic get/set of
//! [`Connection`].

use super::codec::Value;
use super::connection::Connection;
use super::constants as tc;
use super::error::{FatalError, Result, TraciError};

const GET: u8 = tc::CMD_GET_VEHICLE_VARIABLE;
const SET: u8 = tc::CMD_SET_VEHICLE_VARIABLE;

/// Where `moveToXY` puts a vehicle: `(x_m, y_m)` with `angle_deg` (SUMO
/// convention), mapped onto `edge_id`/`lane_index` where possible;
/// `keep_route` is SUMO's bitset (1: stay on the route, 2: any lane, ...).
#[derive(Debug, Clone, PartialEq)]
pub struct MoveToXy {
    pub edge_id: String,
    pub lane_index: i32,
    pub x_m: f64,
    pub y_m: f64,
    pub angle_deg: f64,
    pub keep_route: i8,
}

/// Vehicle commands on one connection: `conn.vehicle().speed("v0")`.
#[derive(Debug)]
pub struct Vehicle<'a> {
    conn: &'a mut Connection,
}

/// A value of the wrong type is fatal: it means we and SUMO disagree on the
/// protocol.
pub(crate) fn wrong_type(what: &str, object: &str, got: &Value) -> TraciError {
    TraciError::Fatal(FatalError::Protocol(format!(
        "{what} of '{object}' came as {}",
        got.type_name()
    )))
}

impl<'a> Vehicle<'a> {
    pub(crate) fn new(conn: &'a mut Connection) -> Self {
        Vehicle { conn }
    }

    fn double(&mut self, var: u8, id: &str, what: &str) -> Result<f64> {
        let v = self.conn.get(GET, var, id)?;
        v.as_f64().ok_or_else(|| wrong_type(what, id, &v))
    }

    fn string(&mut self, var: u8, id: &str, what: &str) -> Result<String> {
        let v = self.conn.get(GET, var, id)?;
        match v {
            Value::String(s) => Ok(s),
            other => Err(wrong_type(what, id, &other)),
        }
    }

    fn int(&mut self, var: u8, id: &str, what: &str) -> Result<i32> {
        let v = self.conn.get(GET, var, id)?;
        v.as_i32().ok_or_else(|| wrong_type(what, id, &v))
    }

    fn string_list(&mut self, var: u8, id: &str, what: &str) -> Result<Vec<String>> {
        match self.conn.get(GET, var, id)? {
            Value::StringList(l) => Ok(l),
            other => Err(wrong_type(what, id, &other)),
        }
    }

    /// Ids of every vehicle in the network.
    pub fn id_list(&mut self) -> Result<Vec<String>> {
        self.string_list(tc::TRACI_ID_LIST, "", "vehicle id list")
    }

    /// Front-bumper position `(x_m, y_m)` in the network frame.
    pub fn position(&mut self, id: &str) -> Result<(f64, f64)> {
        let v = self.conn.get(GET, tc::VAR_POSITION, id)?;
        v.as_position_2d()
            .ok_or_else(|| wrong_type("position", id, &v))
    }

    /// SUMO's angle: degrees clockwise from north.
    pub fn angle_deg(&mut self, id: &str) -> Result<f64> {
        self.double(tc::VAR_ANGLE, id, "angle")
    }

    pub fn speed_mps(&mut self, id: &str) -> Result<f64> {
        self.double(tc::VAR_SPEED, id, "speed")
    }

    pub fn length_m(&mut self, id: &str) -> Result<f64> {
        self.double(tc::VAR_LENGTH, id, "length")
    }

    pub fn width_m(&mut self, id: &str) -> Result<f64> {
        self.double(tc::VAR_WIDTH, id, "width")
    }

    pub fn lane_id(&mut self, id: &str) -> Result<String> {
        self.string(tc::VAR_LANE_ID, id, "lane id")
    }

    pub fn lane_index(&mut self, id: &str) -> Result<i32> {
        self.int(tc::VAR_LANE_INDEX, id, "lane index")
    }

    pub fn road_id(&mut self, id: &str) -> Result<String> {
        self.string(tc::VAR_ROAD_ID, id, "road id")
    }

    pub fn route_id(&mut self, id: &str) -> Result<String> {
        self.string(tc::VAR_ROUTE_ID, id, "route id")
    }

    /// The edges of the vehicle's current route.
    pub fn route(&mut self, id: &str) -> Result<Vec<String>> {
        self.string_list(tc::VAR_EDGES, id, "route")
    }

    pub fn type_id(&mut self, id: &str) -> Result<String> {
        self.string(tc::VAR_TYPE, id, "type")
    }

    /// SUMO vehicle class (`passenger`, `truck`, ...).
    pub fn vehicle_class(&mut self, id: &str) -> Result<String> {
        self.string(tc::VAR_VEHICLECLASS, id, "vehicle class")
    }

    /// The vehicle's acceleration limit, m/s^2.
    pub fn accel_mps2(&mut self, id: &str) -> Result<f64> {
        self.double(tc::VAR_ACCEL, id, "acceleration limit")
    }

    /// Set the vehicle's acceleration limit, m/s^2 (SUMO gives the vehicle
    /// its own copy of its type).
    pub fn set_accel(&mut self, id: &str, accel_mps2: f64) -> Result<()> {
        self.conn
            .set(SET, tc::VAR_ACCEL, id, &Value::Double(accel_mps2))
    }

    /// Slow down (or speed up) linearly to `speed_mps` over `duration_s`.
    pub fn slow_down(&mut self, id: &str, speed_mps: f64, duration_s: f64) -> Result<()> {
        let v = Value::Compound(vec![Value::Double(speed_mps), Value::Double(duration_s)]);
        self.conn.set(SET, tc::CMD_SLOWDOWN, id, &v)
    }

    /// Hold the speed at `speed_mps`; a negative value gives control back to
    /// the car-following model.
    pub fn set_speed(&mut self, id: &str, speed_mps: f64) -> Result<()> {
        self.conn
            .set(SET, tc::VAR_SPEED, id, &Value::Double(speed_mps))
    }

    /// The speed-mode bitset (which safety checks apply to set speeds).
    pub fn set_speed_mode(&mut self, id: &str, mode: i32) -> Result<()> {
        self.conn
            .set(SET, tc::VAR_SPEEDSETMODE, id, &Value::Int(mode))
    }

    /// Change to lane `lane_index` of the current edge and stay for `duration_s`.
    pub fn change_lane(&mut self, id: &str, lane_index: i8, duration_s: f64) -> Result<()> {
        let v = Value::Compound(vec![Value::Byte(lane_index), Value::Double(duration_s)]);
        self.conn.set(SET, tc::CMD_CHANGELANE, id, &v)
    }

    /// The lane-change-mode bitset.
    pub fn set_lane_change_mode(&mut self, id: &str, mode: i32) -> Result<()> {
        self.conn
            .set(SET, tc::VAR_LANECHANGE_MODE, id, &Value::Int(mode))
    }

    /// Reroute to a new destination edge (fastest route).
    pub fn change_target(&mut self, id: &str, edge_id: &str) -> Result<()> {
        self.conn.set(
            SET,
            tc::CMD_CHANGETARGET,
            id,
            &Value::String(edge_id.to_string()),
        )
    }

    /// Replace the route by `edges`; the first must be the current edge.
    pub fn set_route(&mut self, id: &str, edges: &[String]) -> Result<()> {
        self.conn
            .set(SET, tc::VAR_ROUTE, id, &Value::StringList(edges.to_vec()))
    }

    /// Move the vehicle to a position (see [`MoveToXy`]).
    pub fn move_to_xy(&mut self, id: &str, m: &MoveToXy) -> Result<()> {
        let v = Value::Compound(vec![
            Value::String(m.edge_id.clone()),
            Value::Int(m.lane_index),
            Value::Double(m.x_m),
            Value::Double(m.y_m),
            Value::Double(m.angle_deg),
            Value::Byte(m.keep_route),
        ]);
        self.conn.set(SET, tc::MOVE_TO_XY, id, &v)
    }
}
