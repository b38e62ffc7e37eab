//! Capture TraCI answers from a real sumo as byte fixtures for the codec
//! tests: `cargo run -p destine-sim --example capture_fixtures`.
//! Writes sim/tests/fixtures/*.bin (committed; rerun only when the protocol
//! changes).

use std::path::PathBuf;

use destine_sim::sumo::{find_sumo, SumoOptions, SumoProcess};
use destine_sim::traci::codec::Writer;
use destine_sim::traci::constants as tc;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let cfg = root.join("../scenarios/grid4/grid4.sumocfg");
    let out = root.join("tests/fixtures");
    std::fs::create_dir_all(&out)?;
    let mut sumo = SumoProcess::launch(&find_sumo(None)?, &SumoOptions::new(cfg, 42))?;
    // The handshake was the first exchange; redo it to capture the answer.
    sumo.conn.handshake()?;
    std::fs::write(out.join("get_version.bin"), sumo.conn.last_answer())?;
    // Steps with vehicle subscriptions: keep a step answer holding several.
    let mut kept = false;
    for _ in 0..200 {
        let obs = sumo.step()?;
        if !kept && obs.vehicles.len() >= 3 && obs.departed.is_empty() {
            std::fs::write(
                out.join("step_with_subscriptions.bin"),
                sumo.conn.last_answer(),
            )?;
            kept = true;
        }
    }
    // A get answer and an error status.
    let id = sumo
        .conn
        .vehicle()
        .id_list()?
        .into_iter()
        .next()
        .ok_or("no vehicle")?;
    sumo.conn.vehicle().speed_mps(&id)?;
    std::fs::write(out.join("get_speed.bin"), sumo.conn.last_answer())?;
    std::fs::write(out.join("get_speed.id"), &id)?;
    let _ = sumo.conn.vehicle().speed_mps("no_such_vehicle");
    std::fs::write(out.join("error_status.bin"), sumo.conn.last_answer())?;
    // The request side too: what we send for a vehicle subscription.
    let mut w = Writer::new();
    w.subscribe_command(
        tc::CMD_SUBSCRIBE_VEHICLE_VARIABLE,
        -1_073_741_824.0,
        -1_073_741_824.0,
        &id,
        &destine_sim::traci::subscription::VEHICLE_VARS,
    )?;
    std::fs::write(out.join("subscribe_request.bin"), w.finish_message()?)?;
    sumo.close()?;
    println!("fixtures written to {}", out.display());
    Ok(())
}
