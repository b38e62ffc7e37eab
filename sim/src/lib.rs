pub mod traci;
