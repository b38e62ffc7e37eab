//! A TraCI client for SUMO 1.28 (API 22), in three layers:
//! [`codec`] (bytes, no I/O), [`connection`] (framing, status, timeouts) and
//! the typed domains ([`vehicle`], [`simulation`], [`subscription`]).

pub mod codec;
pub mod connection;
pub mod constants;
pub mod error;
pub mod simulation;
pub mod subscription;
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
