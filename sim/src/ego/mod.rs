//! The ego vehicle of issue #15: a vehicle whose speed a planner that reads
//! the predictions controls. [`planner`] is the speed planner (longitudinal
//! only; lane changes stay with SUMO).

pub mod planner;
