//! The person and vehicle-type commands the pedestrian behaviours issue
//! (SUMO's `traci.person` / `traci.vehicletype`), over the generic get/set of
//! [`Connection`].

use super::codec::Value;
use super::connection::Connection;
use super::constants as tc;
use super::error::Result;
use super::vehicle::wrong_type;

impl Connection {
    /// The next edge person `id` walks (`:C_c0` for a crossing).
    pub fn person_next_edge(&mut self, id: &str) -> Result<String> {
        match self.get(tc::CMD_GET_PERSON_VARIABLE, tc::VAR_NEXT_EDGE, id)? {
            Value::String(s) => Ok(s),
            other => Err(wrong_type("person next edge", id, &other)),
        }
    }

    /// `person.moveToXY`: put person `id` at `xy_m` facing `angle_deg`
    /// (SUMO's convention), mapped onto `edge_id` where possible;
    /// `keep_route` 0 (any edge; it walks on along that edge), 1 (its route)
    /// or 2 (anywhere, off the network included).
    pub fn person_move_to_xy(
        &mut self,
        id: &str,
        edge_id: &str,
        xy_m: [f64; 2],
        angle_deg: f64,
        keep_route: i8,
    ) -> Result<()> {
        let v = Value::Compound(vec![
            Value::String(edge_id.to_owned()),
            Value::Double(xy_m[0]),
            Value::Double(xy_m[1]),
            Value::Double(angle_deg),
            Value::Byte(keep_route),
            Value::Double(100.0),
        ]);
        self.set(tc::CMD_SET_PERSON_VARIABLE, tc::MOVE_TO_XY, id, &v)
    }

    /// Give person `id` the vehicle type `type_id`.
    pub fn person_set_type(&mut self, id: &str, type_id: &str) -> Result<()> {
        let v = Value::String(type_id.to_owned());
        self.set(tc::CMD_SET_PERSON_VARIABLE, tc::VAR_TYPE, id, &v)
    }

    /// Copy vehicle type `type_id` to a new type `new_id`.
    pub fn vehicletype_copy(&mut self, type_id: &str, new_id: &str) -> Result<()> {
        let v = Value::String(new_id.to_owned());
        self.set(tc::CMD_SET_VEHICLETYPE_VARIABLE, tc::COPY, type_id, &v)
    }

    /// Set a generic parameter of vehicle type `type_id`
    /// (`junctionModel.jmDriveAfterRedTime`, ...).
    pub fn vehicletype_set_parameter(
        &mut self,
        type_id: &str,
        key: &str,
        value: &str,
    ) -> Result<()> {
        let v = Value::Compound(vec![
            Value::String(key.to_owned()),
            Value::String(value.to_owned()),
        ]);
        self.set(
            tc::CMD_SET_VEHICLETYPE_VARIABLE,
            tc::VAR_PARAMETER,
            type_id,
            &v,
        )
    }
}
