//! `destine trace`: raw observed states as CSV, one row per vehicle and step.

use std::path::Path;

use anyhow::Context;
use destine_sim::observe::observe;
use destine_sim::scenario::Scenario;
use destine_sim::sumo::{find_sumo, SumoOptions};

use crate::SumoArgs;

/// The CSV header, as DESIGN.md specifies it.
pub const HEADER: [&str; 10] = [
    "step",
    "time_s",
    "vehicle_id",
    "x_m",
    "y_m",
    "heading_rad",
    "speed_mps",
    "length_m",
    "width_m",
    "lane_id",
];

pub fn run(scenario: &Path, steps: u64, out: &Path, args: &SumoArgs) -> anyhow::Result<()> {
    let scenario = Scenario::load(scenario)?;
    let install = find_sumo(args.sumo.as_deref())?;
    let mut sumo = destine_sim::backend::launch(
        args.backend,
        &install,
        &SumoOptions::new(&scenario.sumocfg, args.seed),
    )?;
    let mut csv =
        csv::Writer::from_path(out).with_context(|| format!("cannot write {}", out.display()))?;
    csv.write_record(HEADER)?;
    let mut rows = 0u64;
    for step in 1..=steps {
        let obs = sumo.step()?;
        for sample in &obs.vehicles {
            let o = match observe(sample) {
                Ok(o) => o,
                Err(e) => {
                    eprintln!("step {step}: skipped {e}");
                    continue;
                }
            };
            csv.write_record([
                step.to_string(),
                obs.time_s.to_string(),
                o.id,
                o.state.x_m.to_string(),
                o.state.y_m.to_string(),
                o.state.heading_rad.to_string(),
                o.state.speed_mps.to_string(),
                o.length_m.to_string(),
                o.width_m.to_string(),
                o.lane_id,
            ])?;
            rows += 1;
        }
    }
    csv.flush()
        .with_context(|| format!("cannot write {}", out.display()))?;
    sumo.close()?;
    eprintln!(
        "wrote {rows} rows for {steps} steps of {} to {}",
        scenario.name,
        out.display()
    );
    Ok(())
}
