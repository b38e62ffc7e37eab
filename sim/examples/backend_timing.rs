//! Wall time of a `trace`-like loop (step and read every vehicle) on both
//! backends and of plain `sumo` (no client, the limit), side by side:
//! `cargo run -p destine-sim --example backend_timing [-- STEPS ROUNDS]`
//! (default 3000 steps of scenarios/grid4, seed 42, 2 rounds, interleaved).
//! A measurement, not a test.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use destine_sim::backend::{launch, Backend, BackendKind};
use destine_sim::sumo::{find_sumo, SumoOptions};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let steps: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(3000);
    let rounds: u32 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(2);
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let cfg = root.join("../scenarios/grid4/grid4.sumocfg");
    let install = find_sumo(None)?;
    let opts = SumoOptions::new(&cfg, 42);
    println!("grid4, seed 42, {steps} steps, {rounds} rounds");
    println!("| run | client | launch s | loop s | steps/s | vehicle-steps/s |");
    println!("|---|---|---:|---:|---:|---:|");
    for round in 1..=rounds {
        for kind in [BackendKind::Libsumo, BackendKind::Traci] {
            let t0 = Instant::now();
            let mut b: Box<dyn Backend> = launch(kind, &install, &opts)?;
            let launch_s = t0.elapsed().as_secs_f64();
            let t1 = Instant::now();
            let mut vehicle_steps = 0u64;
            for _ in 0..steps {
                vehicle_steps += b.step()?.vehicles.len() as u64;
            }
            let loop_s = t1.elapsed().as_secs_f64();
            b.close()?;
            println!(
                "| {round} | {kind} | {launch_s:.3} | {loop_s:.3} | {:.0} | {:.0} |",
                steps as f64 / loop_s,
                vehicle_steps as f64 / loop_s
            );
        }
        // Plain sumo: the whole process (load included), no client.
        let t0 = Instant::now();
        let out = Command::new(&install.binary)
            .arg("-c")
            .arg(&cfg)
            .args([
                "--step-length",
                "0.1",
                "--seed",
                "42",
                "--no-step-log",
                "true",
            ])
            .args(["--end", &(steps as f64 * 0.1).to_string()])
            .envs(install.home.iter().map(|h| ("SUMO_HOME", h)))
            .output()?;
        let plain_s = t0.elapsed().as_secs_f64();
        if !out.status.success() {
            return Err(format!(
                "plain sumo failed: {}",
                String::from_utf8_lossy(&out.stderr)
            )
            .into());
        }
        println!(
            "| {round} | plain sumo (whole process) | - | {plain_s:.3} | {:.0} | - |",
            steps as f64 / plain_s
        );
    }
    Ok(())
}
