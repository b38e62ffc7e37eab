//! What the closed loop needs from SUMO, behind one trait with two
//! implementations: [`SumoProcess`] (a `sumo` child over TraCI/TCP) and
//! [`LibsumoSim`] (SUMO in this process through libsumo).
//!
//! A step returns a [`StepObservation`] (every vehicle's raw state, sorted by
//! id, in SUMO's units and conventions); the vehicle set-commands are the
//! ones behaviours issue; the queries are the ones the driver, behaviours
//! and harvest read. Commands answer [`TraciError`] on both backends, with
//! the same split: [`TraciError::Command`] when SUMO refused (unknown
//! vehicle, unreachable edge; the simulation goes on, and the message is
//! SUMO's own, the same on both backends but for one period: TCP's server
//! checks a vehicle id itself and answers "Vehicle 'x' is not known",
//! libsumo "Vehicle 'x' is not known."), fatal otherwise. Lifecycle
//! errors (launch, step, close) are [`SumoError`]s.
//!
//! # How the driver takes it (next step, not done here)
//!
//! `Driver::new` takes `Box<dyn Backend>` instead of `SumoProcess`;
//! `Driver::step` calls `backend.step()`; the behaviour engine's `update`
//! and its helpers take `&mut dyn Backend` instead of `&mut Connection`
//! (every `conn.vehicle().set_speed(..)` becomes `backend.set_speed(..)`,
//! `conn.lane_max_speed(..)` becomes `backend.lane_max_speed(..)`, and the
//! raw `conn.get(..)` helpers become [`Backend::vehicle_accel_mps2`],
//! [`Backend::set_accel`], [`Backend::lane_shape`] and
//! [`Backend::edge_junction`]); a fatal command error goes through
//! [`Backend::explain`] as `self.sumo.explain(e)` does today, and the end of
//! the run calls [`Backend::close`] (`Box<Self>`). The CLI's `--backend
//! libsumo|traci` parses into [`BackendKind`] and [`launch`] starts either.
//! Since libsumo holds one simulation per process, `suite --jobs N` and
//! `harvest --jobs N` run each libsumo job in a child process.

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use crate::libsumo::LibsumoSim;
use crate::sumo::{SumoError, SumoInstall, SumoOptions, SumoProcess};
use crate::traci::trafficlight::NextTls;
use crate::traci::vehicle::MoveToXy;
use crate::traci::{StepObservation, TraciError};

/// Which backend runs SUMO.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BackendKind {
    /// In-process, through libsumo (the default).
    #[default]
    Libsumo,
    /// A `sumo` child process over TraCI/TCP (isolation: a crash of sumo
    /// cannot take the caller down).
    Traci,
}

impl BackendKind {
    /// `"libsumo"` or `"traci"`, as `--backend` spells it.
    pub fn name(self) -> &'static str {
        match self {
            BackendKind::Libsumo => "libsumo",
            BackendKind::Traci => "traci",
        }
    }
}

impl fmt::Display for BackendKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown `--backend` value.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown backend '{0}': use libsumo or traci")]
pub struct UnknownBackend(pub String);

impl FromStr for BackendKind {
    type Err = UnknownBackend;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "libsumo" => Ok(BackendKind::Libsumo),
            "traci" => Ok(BackendKind::Traci),
            other => Err(UnknownBackend(other.to_string())),
        }
    }
}

/// Start a simulation on the chosen backend. `install` is used by TCP (the
/// `sumo` binary and its SUMO_HOME); libsumo runs the library it was built
/// against. Both pass sumo the same options ([`crate::sumo::sumo_args`]).
pub fn launch(
    kind: BackendKind,
    install: &SumoInstall,
    opts: &SumoOptions,
) -> Result<Box<dyn Backend>, SumoError> {
    Ok(match kind {
        BackendKind::Libsumo => Box::new(LibsumoSim::launch(opts)?),
        BackendKind::Traci => Box::new(SumoProcess::launch(install, opts)?),
    })
}

/// One running SUMO simulation, whichever way it runs. Units: metres,
/// seconds, m/s, m/s^2; angles in SUMO's degrees clockwise from north;
/// positions are front bumpers in the network frame.
pub trait Backend: Send {
    /// Which backend this is.
    fn kind(&self) -> BackendKind;

    /// SUMO's version string (`"SUMO 1.28.0"`).
    fn version(&self) -> &str;

    /// SUMO's log (its console output), for error messages.
    fn log_path(&self) -> &Path;

    /// Advance one step (0.1 s) and observe every vehicle.
    fn step(&mut self) -> Result<StepObservation, SumoError>;

    /// Turn a command's error into the most useful [`SumoError`]: a fatal
    /// one says how SUMO ended (TCP: its exit status and last log lines;
    /// libsumo: the exception and the log's last lines).
    fn explain(&mut self, e: TraciError) -> SumoError;

    /// `Some(description)` once SUMO has ended on its own (TCP: the process
    /// exited; libsumo: a fatal error made the simulation unusable).
    fn exit_status(&mut self) -> Option<String>;

    /// End the simulation cleanly (TCP: and wait for the process).
    fn close(self: Box<Self>) -> Result<(), SumoError>;

    // --- Simulation queries ---

    /// Simulation time, seconds.
    fn time_s(&mut self) -> Result<f64, TraciError>;
    /// Step length, seconds.
    fn delta_t_s(&mut self) -> Result<f64, TraciError>;
    /// The configured end time (`--end`), seconds; negative when none.
    fn end_time_s(&mut self) -> Result<f64, TraciError>;
    /// Vehicles in the network plus those waiting to depart; 0 when over.
    fn min_expected_vehicles(&mut self) -> Result<i32, TraciError>;
    /// Vehicles loaded (read from the routes) in the last step.
    fn loaded_vehicles(&mut self) -> Result<i32, TraciError>;
    /// Every vehicle in the network.
    fn vehicle_ids(&mut self) -> Result<Vec<String>, TraciError>;
    /// Vehicles involved in a collision in the last step (both sides).
    fn colliding_vehicle_ids(&mut self) -> Result<Vec<String>, TraciError>;

    // --- Vehicle getters ---

    /// Index of the vehicle's lane on its edge (0: rightmost).
    fn vehicle_lane_index(&mut self, id: &str) -> Result<i32, TraciError>;
    /// The edges of the vehicle's current route.
    fn vehicle_route(&mut self, id: &str) -> Result<Vec<String>, TraciError>;
    /// The vehicle's acceleration limit, m/s^2.
    fn vehicle_accel_mps2(&mut self, id: &str) -> Result<f64, TraciError>;
    /// The traffic lights ahead of the vehicle, nearest first.
    fn vehicle_next_tls(&mut self, id: &str) -> Result<Vec<NextTls>, TraciError>;

    // --- Vehicle set-commands ---

    /// Hold the speed at `speed_mps`; a negative value gives control back
    /// to the car-following model.
    fn set_speed(&mut self, id: &str, speed_mps: f64) -> Result<(), TraciError>;
    /// Change speed linearly to `speed_mps` over `duration_s`.
    fn slow_down(&mut self, id: &str, speed_mps: f64, duration_s: f64) -> Result<(), TraciError>;
    /// The speed-mode bitset (which checks apply to set speeds).
    fn set_speed_mode(&mut self, id: &str, mode: i32) -> Result<(), TraciError>;
    /// Change to lane `lane_index` of the current edge and stay `duration_s`.
    fn change_lane(&mut self, id: &str, lane_index: i8, duration_s: f64) -> Result<(), TraciError>;
    /// The lane-change-mode bitset.
    fn set_lane_change_mode(&mut self, id: &str, mode: i32) -> Result<(), TraciError>;
    /// Reroute to a new destination edge (fastest route).
    fn change_target(&mut self, id: &str, edge_id: &str) -> Result<(), TraciError>;
    /// Replace the route by `edges`; the first must be the current edge.
    fn set_route(&mut self, id: &str, edges: &[String]) -> Result<(), TraciError>;
    /// Set the vehicle's acceleration limit, m/s^2 (it gets its own type).
    fn set_accel(&mut self, id: &str, accel_mps2: f64) -> Result<(), TraciError>;
    /// Move the vehicle to a position (see [`MoveToXy`]).
    fn move_to_xy(&mut self, id: &str, m: &MoveToXy) -> Result<(), TraciError>;

    // --- Persons and vehicle types (the pedestrian behaviours) ---

    /// The next edge a person walks (`:C_c0` for a crossing).
    fn person_next_edge(&mut self, id: &str) -> Result<String, TraciError>;
    /// `person.moveToXY`: `keep_route` 0 (walk on along `edge_id`), 1 (stay
    /// on the route) or 2 (anywhere).
    fn person_move_to_xy(
        &mut self,
        id: &str,
        edge_id: &str,
        xy_m: [f64; 2],
        angle_deg: f64,
        keep_route: i8,
    ) -> Result<(), TraciError>;
    /// Give a person another vehicle type.
    fn person_set_type(&mut self, id: &str, type_id: &str) -> Result<(), TraciError>;
    /// Copy vehicle type `type_id` to `new_id`.
    fn vehicletype_copy(&mut self, type_id: &str, new_id: &str) -> Result<(), TraciError>;
    /// Set a generic parameter of a vehicle type.
    fn vehicletype_set_parameter(
        &mut self,
        type_id: &str,
        key: &str,
        value: &str,
    ) -> Result<(), TraciError>;

    // --- Network and traffic lights ---

    /// A lane's speed limit, m/s.
    fn lane_max_speed(&mut self, lane_id: &str) -> Result<f64, TraciError>;
    /// A lane's centre line, `(x_m, y_m)` points.
    fn lane_shape(&mut self, lane_id: &str) -> Result<Vec<(f64, f64)>, TraciError>;
    /// The number of lanes of an edge.
    fn edge_lane_count(&mut self, edge_id: &str) -> Result<i32, TraciError>;
    /// Every edge id of the network (internal ones included).
    fn edge_ids(&mut self) -> Result<Vec<String>, TraciError>;
    /// The junction an edge starts at (`to == false`) or ends at.
    fn edge_junction(&mut self, edge_id: &str, to: bool) -> Result<String, TraciError>;
    /// A traffic light's state string, one character per link (`"GGrr"`).
    fn tls_state(&mut self, tls_id: &str) -> Result<String, TraciError>;
    /// Simulation time (s) of the light's next phase switch.
    fn tls_next_switch_s(&mut self, tls_id: &str) -> Result<f64, TraciError>;
}

impl Backend for SumoProcess {
    fn kind(&self) -> BackendKind {
        BackendKind::Traci
    }
    fn version(&self) -> &str {
        &self.version
    }
    fn log_path(&self) -> &Path {
        &self.log
    }
    fn step(&mut self) -> Result<StepObservation, SumoError> {
        SumoProcess::step(self)
    }
    fn explain(&mut self, e: TraciError) -> SumoError {
        SumoProcess::explain(self, e)
    }
    fn exit_status(&mut self) -> Option<String> {
        SumoProcess::exit_status(self)
    }
    fn close(self: Box<Self>) -> Result<(), SumoError> {
        SumoProcess::close(*self)
    }

    fn time_s(&mut self) -> Result<f64, TraciError> {
        self.conn.simulation().time_s()
    }
    fn delta_t_s(&mut self) -> Result<f64, TraciError> {
        self.conn.simulation().delta_t_s()
    }
    fn end_time_s(&mut self) -> Result<f64, TraciError> {
        self.conn.simulation().end_time_s()
    }
    fn min_expected_vehicles(&mut self) -> Result<i32, TraciError> {
        self.conn.simulation().min_expected_vehicles()
    }
    fn loaded_vehicles(&mut self) -> Result<i32, TraciError> {
        self.conn.simulation().loaded_vehicles()
    }
    fn vehicle_ids(&mut self) -> Result<Vec<String>, TraciError> {
        self.conn.vehicle().id_list()
    }
    fn colliding_vehicle_ids(&mut self) -> Result<Vec<String>, TraciError> {
        self.conn.simulation().colliding_ids()
    }

    fn vehicle_lane_index(&mut self, id: &str) -> Result<i32, TraciError> {
        self.conn.vehicle().lane_index(id)
    }
    fn vehicle_route(&mut self, id: &str) -> Result<Vec<String>, TraciError> {
        self.conn.vehicle().route(id)
    }
    fn vehicle_accel_mps2(&mut self, id: &str) -> Result<f64, TraciError> {
        self.conn.vehicle().accel_mps2(id)
    }
    fn vehicle_next_tls(&mut self, id: &str) -> Result<Vec<NextTls>, TraciError> {
        self.conn.vehicle_next_tls(id)
    }

    fn set_speed(&mut self, id: &str, speed_mps: f64) -> Result<(), TraciError> {
        self.conn.vehicle().set_speed(id, speed_mps)
    }
    fn slow_down(&mut self, id: &str, speed_mps: f64, duration_s: f64) -> Result<(), TraciError> {
        self.conn.vehicle().slow_down(id, speed_mps, duration_s)
    }
    fn set_speed_mode(&mut self, id: &str, mode: i32) -> Result<(), TraciError> {
        self.conn.vehicle().set_speed_mode(id, mode)
    }
    fn change_lane(&mut self, id: &str, lane_index: i8, duration_s: f64) -> Result<(), TraciError> {
        self.conn.vehicle().change_lane(id, lane_index, duration_s)
    }
    fn set_lane_change_mode(&mut self, id: &str, mode: i32) -> Result<(), TraciError> {
        self.conn.vehicle().set_lane_change_mode(id, mode)
    }
    fn change_target(&mut self, id: &str, edge_id: &str) -> Result<(), TraciError> {
        self.conn.vehicle().change_target(id, edge_id)
    }
    fn set_route(&mut self, id: &str, edges: &[String]) -> Result<(), TraciError> {
        self.conn.vehicle().set_route(id, edges)
    }
    fn set_accel(&mut self, id: &str, accel_mps2: f64) -> Result<(), TraciError> {
        self.conn.vehicle().set_accel(id, accel_mps2)
    }
    fn move_to_xy(&mut self, id: &str, m: &MoveToXy) -> Result<(), TraciError> {
        self.conn.vehicle().move_to_xy(id, m)
    }

    fn person_next_edge(&mut self, id: &str) -> Result<String, TraciError> {
        self.conn.person_next_edge(id)
    }
    fn person_move_to_xy(
        &mut self,
        id: &str,
        edge_id: &str,
        xy_m: [f64; 2],
        angle_deg: f64,
        keep_route: i8,
    ) -> Result<(), TraciError> {
        self.conn
            .person_move_to_xy(id, edge_id, xy_m, angle_deg, keep_route)
    }
    fn person_set_type(&mut self, id: &str, type_id: &str) -> Result<(), TraciError> {
        self.conn.person_set_type(id, type_id)
    }
    fn vehicletype_copy(&mut self, type_id: &str, new_id: &str) -> Result<(), TraciError> {
        self.conn.vehicletype_copy(type_id, new_id)
    }
    fn vehicletype_set_parameter(
        &mut self,
        type_id: &str,
        key: &str,
        value: &str,
    ) -> Result<(), TraciError> {
        self.conn.vehicletype_set_parameter(type_id, key, value)
    }

    fn lane_max_speed(&mut self, lane_id: &str) -> Result<f64, TraciError> {
        self.conn.lane_max_speed(lane_id)
    }
    fn lane_shape(&mut self, lane_id: &str) -> Result<Vec<(f64, f64)>, TraciError> {
        self.conn.lane_shape(lane_id)
    }
    fn edge_lane_count(&mut self, edge_id: &str) -> Result<i32, TraciError> {
        self.conn.edge_lane_count(edge_id)
    }
    fn edge_ids(&mut self) -> Result<Vec<String>, TraciError> {
        self.conn.edge_ids()
    }
    fn edge_junction(&mut self, edge_id: &str, to: bool) -> Result<String, TraciError> {
        self.conn.edge_junction(edge_id, to)
    }
    fn tls_state(&mut self, tls_id: &str) -> Result<String, TraciError> {
        self.conn.tls_state(tls_id)
    }
    fn tls_next_switch_s(&mut self, tls_id: &str) -> Result<f64, TraciError> {
        self.conn.tls_next_switch_s(tls_id)
    }
}

impl Backend for LibsumoSim {
    fn kind(&self) -> BackendKind {
        BackendKind::Libsumo
    }
    fn version(&self) -> &str {
        LibsumoSim::version(self)
    }
    fn log_path(&self) -> &Path {
        self.log()
    }
    fn step(&mut self) -> Result<StepObservation, SumoError> {
        LibsumoSim::step(self)
    }
    fn explain(&mut self, e: TraciError) -> SumoError {
        LibsumoSim::explain(self, e)
    }
    fn exit_status(&mut self) -> Option<String> {
        LibsumoSim::exit_status(self)
    }
    fn close(self: Box<Self>) -> Result<(), SumoError> {
        LibsumoSim::close(*self)
    }

    fn time_s(&mut self) -> Result<f64, TraciError> {
        LibsumoSim::time_s(self)
    }
    fn delta_t_s(&mut self) -> Result<f64, TraciError> {
        LibsumoSim::delta_t_s(self)
    }
    fn end_time_s(&mut self) -> Result<f64, TraciError> {
        LibsumoSim::end_time_s(self)
    }
    fn min_expected_vehicles(&mut self) -> Result<i32, TraciError> {
        LibsumoSim::min_expected_vehicles(self)
    }
    fn loaded_vehicles(&mut self) -> Result<i32, TraciError> {
        LibsumoSim::loaded_vehicles(self)
    }
    fn vehicle_ids(&mut self) -> Result<Vec<String>, TraciError> {
        LibsumoSim::vehicle_ids(self)
    }
    fn colliding_vehicle_ids(&mut self) -> Result<Vec<String>, TraciError> {
        LibsumoSim::colliding_vehicle_ids(self)
    }

    fn vehicle_lane_index(&mut self, id: &str) -> Result<i32, TraciError> {
        LibsumoSim::vehicle_lane_index(self, id)
    }
    fn vehicle_route(&mut self, id: &str) -> Result<Vec<String>, TraciError> {
        LibsumoSim::vehicle_route(self, id)
    }
    fn vehicle_accel_mps2(&mut self, id: &str) -> Result<f64, TraciError> {
        LibsumoSim::vehicle_accel_mps2(self, id)
    }
    fn vehicle_next_tls(&mut self, id: &str) -> Result<Vec<NextTls>, TraciError> {
        LibsumoSim::vehicle_next_tls(self, id)
    }

    fn set_speed(&mut self, id: &str, speed_mps: f64) -> Result<(), TraciError> {
        LibsumoSim::set_speed(self, id, speed_mps)
    }
    fn slow_down(&mut self, id: &str, speed_mps: f64, duration_s: f64) -> Result<(), TraciError> {
        LibsumoSim::slow_down(self, id, speed_mps, duration_s)
    }
    fn set_speed_mode(&mut self, id: &str, mode: i32) -> Result<(), TraciError> {
        LibsumoSim::set_speed_mode(self, id, mode)
    }
    fn change_lane(&mut self, id: &str, lane_index: i8, duration_s: f64) -> Result<(), TraciError> {
        LibsumoSim::change_lane(self, id, lane_index, duration_s)
    }
    fn set_lane_change_mode(&mut self, id: &str, mode: i32) -> Result<(), TraciError> {
        LibsumoSim::set_lane_change_mode(self, id, mode)
    }
    fn change_target(&mut self, id: &str, edge_id: &str) -> Result<(), TraciError> {
        LibsumoSim::change_target(self, id, edge_id)
    }
    fn set_route(&mut self, id: &str, edges: &[String]) -> Result<(), TraciError> {
        LibsumoSim::set_route(self, id, edges)
    }
    fn set_accel(&mut self, id: &str, accel_mps2: f64) -> Result<(), TraciError> {
        LibsumoSim::set_accel(self, id, accel_mps2)
    }
    fn move_to_xy(&mut self, id: &str, m: &MoveToXy) -> Result<(), TraciError> {
        LibsumoSim::move_to_xy(self, id, m)
    }

    fn person_next_edge(&mut self, id: &str) -> Result<String, TraciError> {
        LibsumoSim::person_next_edge(self, id)
    }
    fn person_move_to_xy(
        &mut self,
        id: &str,
        edge_id: &str,
        xy_m: [f64; 2],
        angle_deg: f64,
        keep_route: i8,
    ) -> Result<(), TraciError> {
        LibsumoSim::person_move_to_xy(self, id, edge_id, xy_m, angle_deg, keep_route)
    }
    fn person_set_type(&mut self, id: &str, type_id: &str) -> Result<(), TraciError> {
        LibsumoSim::person_set_type(self, id, type_id)
    }
    fn vehicletype_copy(&mut self, type_id: &str, new_id: &str) -> Result<(), TraciError> {
        LibsumoSim::vehicletype_copy(self, type_id, new_id)
    }
    fn vehicletype_set_parameter(
        &mut self,
        type_id: &str,
        key: &str,
        value: &str,
    ) -> Result<(), TraciError> {
        LibsumoSim::vehicletype_set_parameter(self, type_id, key, value)
    }

    fn lane_max_speed(&mut self, lane_id: &str) -> Result<f64, TraciError> {
        LibsumoSim::lane_max_speed(self, lane_id)
    }
    fn lane_shape(&mut self, lane_id: &str) -> Result<Vec<(f64, f64)>, TraciError> {
        LibsumoSim::lane_shape(self, lane_id)
    }
    fn edge_lane_count(&mut self, edge_id: &str) -> Result<i32, TraciError> {
        LibsumoSim::edge_lane_count(self, edge_id)
    }
    fn edge_ids(&mut self) -> Result<Vec<String>, TraciError> {
        LibsumoSim::edge_ids(self)
    }
    fn edge_junction(&mut self, edge_id: &str, to: bool) -> Result<String, TraciError> {
        LibsumoSim::edge_junction(self, edge_id, to)
    }
    fn tls_state(&mut self, tls_id: &str) -> Result<String, TraciError> {
        LibsumoSim::tls_state(self, tls_id)
    }
    fn tls_next_switch_s(&mut self, tls_id: &str) -> Result<f64, TraciError> {
        LibsumoSim::tls_next_switch_s(self, tls_id)
    }
}
