//! Helpers shared by the integration tests: a real sumo, the committed
//! scenarios. A missing SUMO fails the test with the install command.
#![allow(clippy::unwrap_used, clippy::expect_used)]
#![allow(dead_code)]

use std::path::PathBuf;

use destine_sim::scenario::Scenario;
use destine_sim::sumo::{find_sumo, SumoInstall, SumoOptions, SumoProcess, INSTALL_HINT};

pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("sim/ has a parent")
        .to_path_buf()
}

pub fn sumo_install() -> SumoInstall {
    match find_sumo(None) {
        Ok(i) => i,
        Err(e) => panic!("SUMO is required for this test: {e}\n{INSTALL_HINT}"),
    }
}

pub fn scenario(name: &str) -> Scenario {
    let p = repo_root()
        .join("scenarios")
        .join(name)
        .join("scenario.toml");
    Scenario::load(&p)
        .unwrap_or_else(|e| panic!("{e}; build the scenarios with `scenarios/build.sh`"))
}

pub fn launch(name: &str, seed: u64) -> SumoProcess {
    let s = scenario(name);
    SumoProcess::launch(&sumo_install(), &SumoOptions::new(&s.sumocfg, seed))
        .unwrap_or_else(|e| panic!("launching sumo on {name}: {e}"))
}

/// Step until a vehicle is on the network; returns its id.
pub fn first_vehicle(sumo: &mut SumoProcess) -> String {
    for _ in 0..600 {
        let obs = sumo.step().expect("step");
        if let Some(v) = obs.vehicles.first() {
            return v.id.clone();
        }
    }
    panic!("no vehicle appeared in 60 s");
}

/// The non-internal edge ids of a committed scenario's network.
pub fn net_edges(name: &str) -> Vec<String> {
    let p = repo_root()
        .join("scenarios")
        .join(name)
        .join(format!("{name}.net.xml"));
    let text = std::fs::read_to_string(&p).expect("net file");
    let mut out = Vec::new();
    for line in text.lines() {
        let l = line.trim_start();
        if l.starts_with("<edge ") && !l.contains("function=\"internal\"") {
            if let Some(rest) = l.split("id=\"").nth(1) {
                if let Some(id) = rest.split('"').next() {
                    out.push(id.to_string());
                }
            }
        }
    }
    out
}
