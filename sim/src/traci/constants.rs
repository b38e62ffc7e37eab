//! TraCI protocol constants (SUMO 1.28, API version 22), named as in SUMO's
//! `traci/constants.py`. Only what destine uses is listed.

/// The TraCI API version this client speaks (SUMO 1.28).
pub const TRACI_VERSION: i32 = 22;

// Control commands.
pub const CMD_GETVERSION: u8 = 0x00;
pub const CMD_SIMSTEP: u8 = 0x02;
pub const CMD_SETORDER: u8 = 0x03;
pub const CMD_CLOSE: u8 = 0x7f;

// Vehicle domain.
pub const CMD_GET_VEHICLE_VARIABLE: u8 = 0xa4;
pub const CMD_SET_VEHICLE_VARIABLE: u8 = 0xc4;
pub const CMD_SUBSCRIBE_VEHICLE_VARIABLE: u8 = 0xd4;

// Person domain.
pub const CMD_GET_PERSON_VARIABLE: u8 = 0xae;
pub const CMD_SET_PERSON_VARIABLE: u8 = 0xce;
pub const CMD_SUBSCRIBE_PERSON_VARIABLE: u8 = 0xde;
/// Person: the vehicle it rides in ("" while walking).
pub const VAR_VEHICLE: u8 = 0xc3;
/// Person: the next edge it walks (a crossing or walking area included).
pub const VAR_NEXT_EDGE: u8 = 0xc1;

// Vehicle-type domain.
pub const CMD_SET_VEHICLETYPE_VARIABLE: u8 = 0xc5;
/// Vehicle type: copy it to a new type (set, string).
pub const COPY: u8 = 0x88;
/// A generic parameter (set: compound of key and value strings).
pub const VAR_PARAMETER: u8 = 0x7e;

// Simulation domain.
pub const CMD_GET_SIM_VARIABLE: u8 = 0xab;
pub const CMD_SET_SIM_VARIABLE: u8 = 0xcb;
pub const CMD_SUBSCRIBE_SIM_VARIABLE: u8 = 0xdb;

/// A get response id is the get command id + this; so is a subscription
/// response id relative to its subscribe command.
pub const RESPONSE_OFFSET: u8 = 0x10;

// Result types.
pub const RTYPE_OK: u8 = 0x00;
pub const RTYPE_NOTIMPLEMENTED: u8 = 0x01;
pub const RTYPE_ERR: u8 = 0xff;

// Value types.
pub const POSITION_LON_LAT: u8 = 0x00;
pub const POSITION_2D: u8 = 0x01;
pub const POSITION_LON_LAT_ALT: u8 = 0x02;
pub const POSITION_3D: u8 = 0x03;
pub const POSITION_ROADMAP: u8 = 0x04;
pub const TYPE_POLYGON: u8 = 0x06;
pub const TYPE_UBYTE: u8 = 0x07;
pub const TYPE_BYTE: u8 = 0x08;
pub const TYPE_INTEGER: u8 = 0x09;
pub const TYPE_DOUBLE: u8 = 0x0b;
pub const TYPE_STRING: u8 = 0x0c;
pub const TYPE_STRINGLIST: u8 = 0x0e;
pub const TYPE_COMPOUND: u8 = 0x0f;
pub const TYPE_DOUBLELIST: u8 = 0x10;
pub const TYPE_COLOR: u8 = 0x11;

// Variables shared by domains.
pub const TRACI_ID_LIST: u8 = 0x00;
pub const ID_COUNT: u8 = 0x01;

// Vehicle variables.
pub const VAR_SPEED: u8 = 0x40;
pub const VAR_POSITION: u8 = 0x42;
pub const VAR_ANGLE: u8 = 0x43;
pub const VAR_LENGTH: u8 = 0x44;
pub const VAR_VEHICLECLASS: u8 = 0x49;
pub const VAR_WIDTH: u8 = 0x4d;
pub const VAR_TYPE: u8 = 0x4f;
pub const VAR_ROAD_ID: u8 = 0x50;
pub const VAR_LANE_ID: u8 = 0x51;
pub const VAR_LANE_INDEX: u8 = 0x52;
pub const VAR_ROUTE_ID: u8 = 0x53;
pub const VAR_EDGES: u8 = 0x54;
pub const VAR_ROUTE: u8 = 0x57;
pub const VAR_SIGNALS: u8 = 0x5b;
pub const VAR_ACCELERATION: u8 = 0x72;
pub const VAR_SPEEDSETMODE: u8 = 0xb3;
pub const MOVE_TO_XY: u8 = 0xb4;
pub const VAR_LANECHANGE_MODE: u8 = 0xb6;
pub const CMD_CHANGELANE: u8 = 0x13;
pub const CMD_SLOWDOWN: u8 = 0x14;
pub const CMD_CHANGETARGET: u8 = 0x31;

// Simulation variables.
pub const VAR_TIME: u8 = 0x66;
pub const VAR_DEPARTED_VEHICLES_IDS: u8 = 0x74;
/// Vehicles involved in a collision in the last step (simulation domain).
pub const VAR_COLLIDING_VEHICLES_IDS: u8 = 0x81;
pub const VAR_TELEPORT_STARTING_VEHICLES_IDS: u8 = 0x76;
pub const VAR_TELEPORT_ENDING_VEHICLES_IDS: u8 = 0x78;
pub const VAR_ARRIVED_VEHICLES_IDS: u8 = 0x7a;
pub const VAR_DELTA_T: u8 = 0x7b;
pub const VAR_MIN_EXPECTED_VEHICLES: u8 = 0x7d;
pub const VAR_DEPARTED_PERSONS_IDS: u8 = 0x25;
pub const VAR_ARRIVED_PERSONS_IDS: u8 = 0x27;
/// The configured end time (`--end`), seconds; -1 when none.
pub const VAR_END: u8 = 0x1d;

/// A human-readable name of a command id, for error messages.
pub fn command_name(id: u8) -> &'static str {
    match id {
        CMD_GETVERSION => "getVersion",
        CMD_SIMSTEP => "simulationStep",
        CMD_SETORDER => "setOrder",
        CMD_CLOSE => "close",
        CMD_GET_VEHICLE_VARIABLE => "vehicle.get",
        CMD_SET_VEHICLE_VARIABLE => "vehicle.set",
        CMD_SUBSCRIBE_VEHICLE_VARIABLE => "vehicle.subscribe",
        CMD_GET_PERSON_VARIABLE => "person.get",
        CMD_SET_PERSON_VARIABLE => "person.set",
        CMD_SUBSCRIBE_PERSON_VARIABLE => "person.subscribe",
        CMD_GET_SIM_VARIABLE => "simulation.get",
        CMD_SET_SIM_VARIABLE => "simulation.set",
        CMD_SUBSCRIBE_SIM_VARIABLE => "simulation.subscribe",
        _ => "command",
    }
}

// Lane and edge domains.
pub const CMD_GET_LANE_VARIABLE: u8 = 0xa3;
pub const CMD_GET_EDGE_VARIABLE: u8 = 0xaa;
pub const VAR_MAXSPEED: u8 = 0x41;
pub const VAR_ROUTE_INDEX: u8 = 0x69;

// Used by the backends' typed queries (see crate::backend).
/// Vehicle: the acceleration limit, m/s^2 (get and set).
pub const VAR_ACCEL: u8 = 0x46;
/// Lane: the centre line, a polygon.
pub const VAR_SHAPE: u8 = 0x4e;
/// Edge: the junction it starts at.
pub const FROM_JUNCTION: u8 = 0x7b;
/// Edge: the junction it ends at.
pub const TO_JUNCTION: u8 = 0x7c;
/// Simulation: vehicles loaded in the last step.
pub const VAR_LOADED_VEHICLES_NUMBER: u8 = 0x71;
