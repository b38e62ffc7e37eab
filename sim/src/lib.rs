//! destine-sim: everything in destine that knows about SUMO — the TraCI
//! client, the `sumo` process, the in-process libsumo backend, road networks
//! and observation of vehicles.

pub mod backend;
pub mod behaviour;
pub mod driver;
pub mod ego;
pub mod harvest;
pub mod libsumo;
pub mod net;
pub mod observe;
pub mod record;
/// Reading recordings back, their review and renderings under their former
/// path: [`record::read`], [`record::inspect`] and [`record::render`].
pub mod rrd_read {
    pub use crate::record::inspect::*;
    pub use crate::record::read::*;
    pub use crate::record::render::*;
}
pub mod scenario;
pub mod sumo;
pub mod traci;
