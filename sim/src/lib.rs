//! destine-sim: everything in destine that knows about SUMO — the TraCI
//! client, the `sumo` process, the in-process libsumo backend, road networks
//! and observation of vehicles.

pub mod backend;
pub mod behaviour;
pub mod driver;
pub mod harvest;
pub mod libsumo;
pub mod net;
pub mod observe;
pub mod record;
pub mod rrd_read;
pub mod scenario;
pub mod sumo;
pub mod traci;
