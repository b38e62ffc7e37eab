//! The in-process backend: SUMO as a library (libsumo, from the eclipse-sumo
//! wheel) through a small C++ shim (`sim/cpp/libsumo_shim.{h,cpp}`, built by
//! `sim/build.rs`).
//!
//! One FFI call per step advances the simulation and hands over every
//! followed vehicle's state in flat arrays; [`LibsumoSim::step`] turns them
//! into the same [`StepObservation`] the TCP client builds from its
//! subscriptions: the same vehicles (everyone present before the first step,
//! plus each departure, minus the arrivals), the same nine variables, sorted
//! by id, bit for bit (`sim/tests/libsumo_conformance.rs`).
//!
//! libsumo holds one simulation per process: a second [`LibsumoSim`] while
//! one exists is refused with [`LibsumoError::AlreadyOpen`]. After
//! [`LibsumoSim::close`] (or drop) another one may be launched.
//!
//! Errors keep the TCP client's split: SUMO refusing a command
//! (`libsumo::TraCIException`) is [`TraciError::Command`], named as the TCP
//! client names it (`vehicle.set`, the TraCI variable, the object) with
//! SUMO's own message, and the simulation stays usable. Any other C++
//! exception is [`FatalError::Libsumo`]; the simulation is then unusable and
//! every later call answers the same. A scenario sumo rejects at load is
//! [`LibsumoError::Rejected`] with what sumo wrote ("Error: File ... is not
//! accessible"), and the process goes on.
//!
//! While a simulation runs, SUMO's console output (its warnings and errors;
//! libsumo prints no progress messages) goes to its log file, as the TCP
//! backend's sumo writes to its own, not to the terminal.

mod ffi;

use std::path::{Path, PathBuf};

use crate::sumo::{sumo_args, tail_lines, SumoError, SumoOptions};
use crate::traci::constants as tc;
use crate::traci::trafficlight::{
    NextTls, CMD_GET_TL_VARIABLE, TL_NEXT_SWITCH, TL_RED_YELLOW_GREEN_STATE, VAR_NEXT_TLS,
};
use crate::traci::vehicle::MoveToXy;
use crate::traci::{FatalError, StepObservation, TraciError};

/// Why the build has no libsumo (set by build.rs), if it has none.
#[cfg(destine_no_libsumo)]
const MISSING: Option<&str> = Some(env!("DESTINE_LIBSUMO_MISSING"));
#[cfg(not(destine_no_libsumo))]
const MISSING: Option<&str> = None;

/// True when this build has the libsumo backend (the wheel was found).
pub const fn is_built() -> bool {
    MISSING.is_none()
}

/// Errors of the in-process backend's lifecycle (commands on a running
/// simulation are [`TraciError`]s, as for TCP).
#[derive(Debug, thiserror::Error)]
pub enum LibsumoError {
    #[error("libsumo backend not built: {reason}; run `make setup` or use --backend traci")]
    NotBuilt { reason: &'static str },
    #[error("libsumo holds one simulation per process and one is open in this process; close it first, run each simulation in its own process, or use --backend traci")]
    AlreadyOpen,
    #[error("sumo rejected {config}:\n{message}")]
    Rejected { config: PathBuf, message: String },
    #[error("the path {0} is not UTF-8, which libsumo's command line needs")]
    NotUtf8(PathBuf),
    #[error("{source}; the last lines of its log ({log}):\n{tail}")]
    Failed {
        source: Box<TraciError>,
        log: PathBuf,
        tail: String,
    },
}

/// A failed shim call: SUMO's message, recoverable or not.
#[derive(Debug, Clone)]
struct ShimError {
    recoverable: bool,
    message: String,
}

/// A loaded in-process simulation. Closed on drop.
#[derive(Debug)]
pub struct LibsumoSim {
    session: ffi::Session,
    loaded: bool,
    /// Set by the first fatal error: the simulation is unusable.
    failed: Option<String>,
    /// SUMO's version string (`"SUMO 1.28.0"`).
    version: String,
    /// The TraCI API version libsumo implements (22 for SUMO 1.28).
    api: i32,
    log: PathBuf,
    config: PathBuf,
}

fn utf8(p: &Path) -> Result<String, LibsumoError> {
    p.to_str()
        .map(str::to_owned)
        .ok_or_else(|| LibsumoError::NotUtf8(p.to_path_buf()))
}

impl LibsumoSim {
    /// sumo's command line for `opts`, as the TCP launcher passes it (less
    /// `--remote-port`): `-c <config> --step-length .. --seed .. --no-step-log
    /// true <extra args>`.
    pub fn args(opts: &SumoOptions) -> Result<Vec<String>, LibsumoError> {
        let mut out = vec!["-c".to_string(), utf8(&opts.config)?];
        for a in sumo_args(opts) {
            out.push(
                a.into_string()
                    .map_err(|a| LibsumoError::NotUtf8(PathBuf::from(a)))?,
            );
        }
        Ok(out)
    }

    /// Load the scenario of `opts` in this process. SUMO's output goes to
    /// `opts.log` (default: a file in the temp folder). Fails when the build
    /// has no libsumo, when a simulation is already open in this process,
    /// or when sumo rejects the scenario (with sumo's message).
    pub fn launch(opts: &SumoOptions) -> Result<Self, SumoError> {
        if let Some(reason) = MISSING {
            return Err(LibsumoError::NotBuilt { reason }.into());
        }
        if !opts.config.is_file() {
            return Err(SumoError::MissingConfig(opts.config.clone()));
        }
        let args = Self::args(opts)?;
        let session = ffi::Session::acquire().ok_or(LibsumoError::AlreadyOpen)?;
        let log = opts.log.clone().unwrap_or_else(|| {
            std::env::temp_dir().join(format!("destine-libsumo-{}.log", std::process::id()))
        });
        let mut sim = LibsumoSim {
            session,
            loaded: false,
            failed: None,
            version: String::new(),
            api: 0,
            log,
            config: opts.config.clone(),
        };
        let log = utf8(&sim.log)?;
        match sim.session.load(&args, &log) {
            Ok(()) => sim.loaded = true,
            Err(e) if e.recoverable => {
                return Err(LibsumoError::Rejected {
                    config: opts.config.clone(),
                    message: e.message,
                }
                .into())
            }
            Err(e) => {
                let e = TraciError::Fatal(FatalError::Libsumo(e.message));
                return Err(sim.failure(e));
            }
        }
        match sim.session.version() {
            Ok((api, version)) => {
                sim.api = api;
                sim.version = version;
            }
            Err(e) => {
                let e = sim.command_error("getVersion", 0, "", e);
                return Err(sim.explain(e));
            }
        }
        Ok(sim)
    }

    /// SUMO's version string.
    pub fn version(&self) -> &str {
        &self.version
    }

    /// The TraCI API version (22 for SUMO 1.28).
    pub fn api_version(&self) -> i32 {
        self.api
    }

    /// SUMO's log file (its console output while loaded).
    pub fn log(&self) -> &Path {
        &self.log
    }

    /// The `.sumocfg` loaded.
    pub fn config(&self) -> &Path {
        &self.config
    }

    /// Advance one step and observe every vehicle and walking person: one
    /// FFI call.
    pub fn step(&mut self) -> Result<StepObservation, SumoError> {
        let r = self.live().and_then(|s| s.session.step());
        match r {
            Ok(mut obs) => {
                for list in [&mut obs.vehicles, &mut obs.persons] {
                    list.sort_by(|a, b| a.id.cmp(&b.id));
                    list.dedup_by(|a, b| a.id == b.id);
                }
                Ok(obs)
            }
            Err(e) => {
                let e = self.command_error("simulationStep", 0, "", e);
                Err(self.explain(e))
            }
        }
    }

    /// Turn an error into the most useful one: a fatal error carries the
    /// log's last lines (SUMO's own "Error: ..." messages).
    pub fn explain(&mut self, e: TraciError) -> SumoError {
        if e.is_fatal() {
            self.failure(e)
        } else {
            SumoError::Traci(e)
        }
    }

    fn failure(&self, e: TraciError) -> SumoError {
        LibsumoError::Failed {
            source: Box::new(e),
            log: self.log.clone(),
            tail: tail_lines(&self.log, 10),
        }
        .into()
    }

    /// `Some(description)` once the simulation is unusable (a fatal error);
    /// in-process, it cannot exit on its own.
    pub fn exit_status(&self) -> Option<String> {
        self.failed.as_ref().map(|m| format!("libsumo failed: {m}"))
    }

    /// End the simulation (SUMO writes its end-of-run lines to the log).
    pub fn close(mut self) -> Result<(), SumoError> {
        self.shutdown().map_err(|e| self.explain(e))
    }

    fn shutdown(&mut self) -> Result<(), TraciError> {
        if !self.loaded {
            return Ok(());
        }
        self.loaded = false;
        self.session
            .close()
            .map_err(|e| TraciError::Fatal(FatalError::Libsumo(e.message)))
    }

    /// The simulation, unless it failed or was closed.
    fn live(&mut self) -> Result<&mut Self, ShimError> {
        let message = match (&self.failed, self.loaded) {
            (None, true) => return Ok(self),
            (Some(m), _) => format!("the simulation failed earlier: {m}"),
            (None, false) => "the simulation is closed".to_string(),
        };
        Err(ShimError {
            recoverable: false,
            message,
        })
    }

    /// A shim failure as the TCP client would report the same command:
    /// recoverable as [`TraciError::Command`], else fatal (and remembered).
    fn command_error(
        &mut self,
        command: &'static str,
        var: u8,
        object: &str,
        e: ShimError,
    ) -> TraciError {
        if e.recoverable {
            TraciError::Command {
                command,
                var,
                object: object.to_string(),
                message: e.message,
            }
        } else {
            if self.failed.is_none() && self.loaded {
                self.failed = Some(e.message.clone());
            }
            TraciError::Fatal(FatalError::Libsumo(e.message))
        }
    }

    /// Run one shim command; its failure named as `command` / `var` on `object`.
    fn call<T>(
        &mut self,
        command: &'static str,
        var: u8,
        object: &str,
        f: impl FnOnce(&mut ffi::Session) -> Result<T, ShimError>,
    ) -> Result<T, TraciError> {
        let r = self.live().and_then(|s| f(&mut s.session));
        r.map_err(|e| self.command_error(command, var, object, e))
    }

    fn get_double(&mut self, domain: u8, var: u8, id: &str) -> Result<f64, TraciError> {
        self.call(get_name(domain), var, id, |s| s.get_double(domain, var, id))
    }

    fn get_int(&mut self, domain: u8, var: u8, id: &str) -> Result<i32, TraciError> {
        self.call(get_name(domain), var, id, |s| s.get_int(domain, var, id))
    }

    fn get_string(&mut self, domain: u8, var: u8, id: &str) -> Result<String, TraciError> {
        self.call(get_name(domain), var, id, |s| s.get_string(domain, var, id))
    }

    fn get_string_list(
        &mut self,
        domain: u8,
        var: u8,
        id: &str,
    ) -> Result<Vec<String>, TraciError> {
        self.call(get_name(domain), var, id, |s| {
            s.get_string_list(domain, var, id)
        })
    }

    // --- Simulation queries -------------------------------------------

    /// Simulation time, seconds.
    pub fn time_s(&mut self) -> Result<f64, TraciError> {
        self.get_double(tc::CMD_GET_SIM_VARIABLE, tc::VAR_TIME, "")
    }

    /// Step length, seconds.
    pub fn delta_t_s(&mut self) -> Result<f64, TraciError> {
        self.get_double(tc::CMD_GET_SIM_VARIABLE, tc::VAR_DELTA_T, "")
    }

    /// The configured end time (`--end`), seconds; negative when none.
    pub fn end_time_s(&mut self) -> Result<f64, TraciError> {
        self.get_double(tc::CMD_GET_SIM_VARIABLE, tc::VAR_END, "")
    }

    /// Vehicles in the network plus those waiting to depart.
    pub fn min_expected_vehicles(&mut self) -> Result<i32, TraciError> {
        self.get_int(tc::CMD_GET_SIM_VARIABLE, tc::VAR_MIN_EXPECTED_VEHICLES, "")
    }

    /// Vehicles involved in a collision in the last step (both sides).
    pub fn colliding_vehicle_ids(&mut self) -> Result<Vec<String>, TraciError> {
        self.get_string_list(tc::CMD_GET_SIM_VARIABLE, tc::VAR_COLLIDING_VEHICLES_IDS, "")
    }

    /// Vehicles loaded in the last step.
    pub fn loaded_vehicles(&mut self) -> Result<i32, TraciError> {
        self.get_int(tc::CMD_GET_SIM_VARIABLE, tc::VAR_LOADED_VEHICLES_NUMBER, "")
    }

    /// Every vehicle in the network.
    pub fn vehicle_ids(&mut self) -> Result<Vec<String>, TraciError> {
        self.get_string_list(tc::CMD_GET_VEHICLE_VARIABLE, tc::TRACI_ID_LIST, "")
    }

    // --- Vehicle getters ------------------------------------------------

    /// Front-bumper position `(x_m, y_m)`.
    pub fn vehicle_position(&mut self, id: &str) -> Result<(f64, f64), TraciError> {
        let (domain, var) = (tc::CMD_GET_VEHICLE_VARIABLE, tc::VAR_POSITION);
        self.call(get_name(domain), var, id, |s| {
            s.get_position(domain, var, id)
        })
    }

    pub fn vehicle_speed_mps(&mut self, id: &str) -> Result<f64, TraciError> {
        self.get_double(tc::CMD_GET_VEHICLE_VARIABLE, tc::VAR_SPEED, id)
    }

    pub fn vehicle_lane_index(&mut self, id: &str) -> Result<i32, TraciError> {
        self.get_int(tc::CMD_GET_VEHICLE_VARIABLE, tc::VAR_LANE_INDEX, id)
    }

    pub fn vehicle_road_id(&mut self, id: &str) -> Result<String, TraciError> {
        self.get_string(tc::CMD_GET_VEHICLE_VARIABLE, tc::VAR_ROAD_ID, id)
    }

    pub fn vehicle_lane_id(&mut self, id: &str) -> Result<String, TraciError> {
        self.get_string(tc::CMD_GET_VEHICLE_VARIABLE, tc::VAR_LANE_ID, id)
    }

    /// The edges of the vehicle's current route.
    pub fn vehicle_route(&mut self, id: &str) -> Result<Vec<String>, TraciError> {
        self.get_string_list(tc::CMD_GET_VEHICLE_VARIABLE, tc::VAR_EDGES, id)
    }

    /// The vehicle's acceleration limit, m/s^2.
    pub fn vehicle_accel_mps2(&mut self, id: &str) -> Result<f64, TraciError> {
        self.get_double(tc::CMD_GET_VEHICLE_VARIABLE, tc::VAR_ACCEL, id)
    }

    /// The traffic lights ahead of the vehicle, nearest first.
    pub fn vehicle_next_tls(&mut self, id: &str) -> Result<Vec<NextTls>, TraciError> {
        let next = self.call(
            get_name(tc::CMD_GET_VEHICLE_VARIABLE),
            VAR_NEXT_TLS,
            id,
            |s| s.vehicle_next_tls(id),
        )?;
        Ok(next
            .into_iter()
            .map(|(tls_id, link_index, distance_m, state)| NextTls {
                tls_id,
                link_index,
                distance_m,
                state: char::from(state),
            })
            .collect())
    }

    // --- Vehicle set-commands -------------------------------------------

    /// Hold the speed at `speed_mps`; negative gives control back to SUMO.
    pub fn set_speed(&mut self, id: &str, speed_mps: f64) -> Result<(), TraciError> {
        self.call(SET, tc::VAR_SPEED, id, |s| s.set_speed(id, speed_mps))
    }

    /// Change speed linearly to `speed_mps` over `duration_s`.
    pub fn slow_down(
        &mut self,
        id: &str,
        speed_mps: f64,
        duration_s: f64,
    ) -> Result<(), TraciError> {
        self.call(SET, tc::CMD_SLOWDOWN, id, |s| {
            s.slow_down(id, speed_mps, duration_s)
        })
    }

    /// The speed-mode bitset.
    pub fn set_speed_mode(&mut self, id: &str, mode: i32) -> Result<(), TraciError> {
        self.call(SET, tc::VAR_SPEEDSETMODE, id, |s| {
            s.set_speed_mode(id, mode)
        })
    }

    /// Change to lane `lane_index` of the current edge for `duration_s`.
    pub fn change_lane(
        &mut self,
        id: &str,
        lane_index: i8,
        duration_s: f64,
    ) -> Result<(), TraciError> {
        self.call(SET, tc::CMD_CHANGELANE, id, |s| {
            s.change_lane(id, i32::from(lane_index), duration_s)
        })
    }

    /// The lane-change-mode bitset.
    pub fn set_lane_change_mode(&mut self, id: &str, mode: i32) -> Result<(), TraciError> {
        self.call(SET, tc::VAR_LANECHANGE_MODE, id, |s| {
            s.set_lane_change_mode(id, mode)
        })
    }

    /// Reroute to a new destination edge (fastest route).
    pub fn change_target(&mut self, id: &str, edge_id: &str) -> Result<(), TraciError> {
        self.call(SET, tc::CMD_CHANGETARGET, id, |s| {
            s.change_target(id, edge_id)
        })
    }

    /// Replace the route by `edges` (the first must be the current edge).
    pub fn set_route(&mut self, id: &str, edges: &[String]) -> Result<(), TraciError> {
        self.call(SET, tc::VAR_ROUTE, id, |s| s.set_route(id, edges))
    }

    /// Set the vehicle's acceleration limit, m/s^2.
    pub fn set_accel(&mut self, id: &str, accel_mps2: f64) -> Result<(), TraciError> {
        self.call(SET, tc::VAR_ACCEL, id, |s| s.set_accel(id, accel_mps2))
    }

    /// Move the vehicle to a position (see [`MoveToXy`]).
    pub fn move_to_xy(&mut self, id: &str, m: &MoveToXy) -> Result<(), TraciError> {
        self.call(SET, tc::MOVE_TO_XY, id, |s| {
            s.move_to_xy(
                id,
                &m.edge_id,
                m.lane_index,
                m.x_m,
                m.y_m,
                m.angle_deg,
                i32::from(m.keep_route),
            )
        })
    }

    // --- Persons and vehicle types -----------------------------------------

    /// The next edge a person walks.
    pub fn person_next_edge(&mut self, id: &str) -> Result<String, TraciError> {
        self.get_string(tc::CMD_GET_PERSON_VARIABLE, tc::VAR_NEXT_EDGE, id)
    }

    /// `person.moveToXY` (see [`crate::traci::Connection::person_move_to_xy`]).
    pub fn person_move_to_xy(
        &mut self,
        id: &str,
        edge_id: &str,
        xy_m: [f64; 2],
        angle_deg: f64,
        keep_route: i8,
    ) -> Result<(), TraciError> {
        self.call(PERSON_SET, tc::MOVE_TO_XY, id, |s| {
            s.person_move_to_xy(id, edge_id, xy_m, angle_deg, i32::from(keep_route))
        })
    }

    /// Give a person another vehicle type.
    pub fn person_set_type(&mut self, id: &str, type_id: &str) -> Result<(), TraciError> {
        self.call(PERSON_SET, tc::VAR_TYPE, id, |s| {
            s.person_set_type(id, type_id)
        })
    }

    /// Copy a vehicle type.
    pub fn vehicletype_copy(&mut self, type_id: &str, new_id: &str) -> Result<(), TraciError> {
        self.call(TYPE_SET, tc::COPY, type_id, |s| {
            s.vehicletype_copy(type_id, new_id)
        })
    }

    /// Set a generic parameter of a vehicle type.
    pub fn vehicletype_set_parameter(
        &mut self,
        type_id: &str,
        key: &str,
        value: &str,
    ) -> Result<(), TraciError> {
        self.call(TYPE_SET, tc::VAR_PARAMETER, type_id, |s| {
            s.vehicletype_set_parameter(type_id, key, value)
        })
    }

    // --- Network and traffic lights ----------------------------------------

    /// A lane's speed limit, m/s.
    pub fn lane_max_speed(&mut self, lane_id: &str) -> Result<f64, TraciError> {
        self.get_double(tc::CMD_GET_LANE_VARIABLE, tc::VAR_MAXSPEED, lane_id)
    }

    /// A lane's centre line, `(x_m, y_m)` points.
    pub fn lane_shape(&mut self, lane_id: &str) -> Result<Vec<(f64, f64)>, TraciError> {
        let (domain, var) = (tc::CMD_GET_LANE_VARIABLE, tc::VAR_SHAPE);
        self.call(get_name(domain), var, lane_id, |s| {
            s.get_shape(domain, var, lane_id)
        })
    }

    /// The number of lanes of an edge.
    pub fn edge_lane_count(&mut self, edge_id: &str) -> Result<i32, TraciError> {
        self.get_int(tc::CMD_GET_EDGE_VARIABLE, tc::VAR_LANE_INDEX, edge_id)
    }

    /// Every edge id (internal ones included).
    pub fn edge_ids(&mut self) -> Result<Vec<String>, TraciError> {
        self.get_string_list(tc::CMD_GET_EDGE_VARIABLE, tc::TRACI_ID_LIST, "")
    }

    /// The junction an edge starts at (`to == false`) or ends at.
    pub fn edge_junction(&mut self, edge_id: &str, to: bool) -> Result<String, TraciError> {
        let var = if to {
            tc::TO_JUNCTION
        } else {
            tc::FROM_JUNCTION
        };
        self.get_string(tc::CMD_GET_EDGE_VARIABLE, var, edge_id)
    }

    /// A traffic light's state string (`"GGrr..."`).
    pub fn tls_state(&mut self, tls_id: &str) -> Result<String, TraciError> {
        self.get_string(CMD_GET_TL_VARIABLE, TL_RED_YELLOW_GREEN_STATE, tls_id)
    }

    /// Simulation time (s) of the light's next phase switch.
    pub fn tls_next_switch_s(&mut self, tls_id: &str) -> Result<f64, TraciError> {
        self.get_double(CMD_GET_TL_VARIABLE, TL_NEXT_SWITCH, tls_id)
    }
}

/// The TCP client's name of a set command.
const SET: &str = "vehicle.set";
const PERSON_SET: &str = "person.set";
const TYPE_SET: &str = "vehicletype.set";

/// The TCP client's name of a get command of `domain`.
fn get_name(domain: u8) -> &'static str {
    match domain {
        tc::CMD_GET_VEHICLE_VARIABLE => "vehicle.get",
        tc::CMD_GET_SIM_VARIABLE => "simulation.get",
        tc::CMD_GET_LANE_VARIABLE => "lane.get",
        tc::CMD_GET_EDGE_VARIABLE => "edge.get",
        CMD_GET_TL_VARIABLE => "trafficlight.get",
        tc::CMD_GET_PERSON_VARIABLE => "person.get",
        _ => "get",
    }
}

impl Drop for LibsumoSim {
    fn drop(&mut self) {
        // Close before the session (and with it the one-per-process flag)
        // goes; an error here has nowhere to go.
        let _ = self.shutdown();
    }
}
