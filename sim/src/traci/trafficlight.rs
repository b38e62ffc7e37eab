//! Traffic lights: the state of a signal and a vehicle's view of the signals
//! ahead of it (enough to show that a vehicle passed a red light).

use super::codec::Value;
use super::connection::Connection;
use super::constants as tc;
use super::error::Result;
use super::vehicle::wrong_type;

/// Traffic-light get command (SUMO's `CMD_GET_TL_VARIABLE`).
pub const CMD_GET_TL_VARIABLE: u8 = 0xa2;
/// The signal state string, one character per controlled link.
pub const TL_RED_YELLOW_GREEN_STATE: u8 = 0x20;
/// Absolute simulation time of the next phase switch.
pub const TL_NEXT_SWITCH: u8 = 0x2d;
/// Vehicle variable: the traffic lights ahead on the vehicle's route.
pub const VAR_NEXT_TLS: u8 = 0x70;

/// One traffic light ahead of a vehicle (SUMO's `vehicle.getNextTLS`).
#[derive(Debug, Clone, PartialEq)]
pub struct NextTls {
    pub tls_id: String,
    /// Index of the vehicle's link in the signal's state string.
    pub link_index: i32,
    /// Distance to the stop line, metres.
    pub distance_m: f64,
    /// The link's signal state: `r`/`R` red, `y`/`Y` yellow, `g`/`G` green, ...
    pub state: char,
}

impl NextTls {
    /// True when the link shows red.
    pub fn is_red(&self) -> bool {
        matches!(self.state, 'r' | 'R')
    }
}

impl Connection {
    /// The state string of a traffic light (`"GGrr..."`).
    pub fn tls_state(&mut self, tls_id: &str) -> Result<String> {
        match self.get(CMD_GET_TL_VARIABLE, TL_RED_YELLOW_GREEN_STATE, tls_id)? {
            Value::String(s) => Ok(s),
            other => Err(wrong_type("traffic light state", tls_id, &other)),
        }
    }

    /// Simulation time (s) at which the traffic light switches phase next.
    pub fn tls_next_switch_s(&mut self, tls_id: &str) -> Result<f64> {
        let v = self.get(CMD_GET_TL_VARIABLE, TL_NEXT_SWITCH, tls_id)?;
        v.as_f64()
            .ok_or_else(|| wrong_type("traffic light next switch", tls_id, &v))
    }

    /// The traffic lights ahead of a vehicle, nearest first.
    pub fn vehicle_next_tls(&mut self, vehicle_id: &str) -> Result<Vec<NextTls>> {
        let v = self.get(tc::CMD_GET_VEHICLE_VARIABLE, VAR_NEXT_TLS, vehicle_id)?;
        let bad = || wrong_type("next traffic lights", vehicle_id, &v);
        let Value::Compound(items) = &v else {
            return Err(bad());
        };
        let Some((count, rest)) = items.split_first() else {
            return Err(bad());
        };
        let n = count
            .as_i32()
            .and_then(|n| usize::try_from(n).ok())
            .ok_or_else(bad)?;
        if rest.len() != 4 * n {
            return Err(bad());
        }
        rest.chunks_exact(4)
            .map(|c| match c {
                [Value::String(id), index, distance, state] => {
                    let state = match state {
                        Value::Byte(b) => b.to_ne_bytes()[0],
                        Value::UByte(b) => *b,
                        _ => return Err(bad()),
                    };
                    Ok(NextTls {
                        tls_id: id.clone(),
                        link_index: index.as_i32().ok_or_else(bad)?,
                        distance_m: distance.as_f64().ok_or_else(bad)?,
                        state: char::from(state),
                    })
                }
                _ => Err(bad()),
            })
            .collect()
    }
}
