//! The ego vehicle of issue #15: a vehicle whose speed a planner that reads
//! the predictions controls. [`planner`] is the speed planner (longitudinal
//! only; lane changes stay with SUMO) along the path [`route_path`] builds
//! from the ego's route, [`metrics`] its safety and progress metrics, and
//! [`controller`] the ego's episodes and commands in the loop.

pub mod controller;
pub mod metrics;
pub mod planner;
pub mod route_path;
