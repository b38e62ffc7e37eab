//! Conformance: positions, speeds and angles read by our client equal, to
//! the last bit, what SUMO's own Python `traci` reads for the same scenario
//! and seed. The test runs the Python client (tools/traci_client.py) from the
//! project .venv.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::BTreeMap;
use std::process::Command;

use common::{launch, repo_root, scenario, sumo_install};
use destine_sim::sumo::venv_python;

const STEPS: u64 = 600;

type Row = (f64, f64, f64, f64);

#[test]
fn our_client_matches_python_traci_bit_for_bit() {
    let python = venv_python().unwrap_or_else(|| {
        panic!("the project .venv with SUMO's traci is missing: run `make setup`")
    });
    let install = sumo_install();
    let s = scenario("grid4");
    let out = Command::new(&python)
        .arg(repo_root().join("tools/traci_client.py"))
        .arg("dump")
        .arg(&install.binary)
        .arg(&s.sumocfg)
        .args(["42", &STEPS.to_string()])
        .envs(install.home.iter().map(|h| ("SUMO_HOME", h)))
        .output()
        .expect("running python traci");
    assert!(
        out.status.success(),
        "python traci failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut theirs: BTreeMap<(u64, String), Row> = BTreeMap::new();
    // traci.start prints its own chatter; our rows start with "row,".
    let stdout = String::from_utf8(out.stdout).unwrap();
    for line in stdout.lines().filter_map(|l| l.strip_prefix("row,")) {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 6, "{line}");
        let num = |i: usize| -> f64 { f[i].parse().unwrap() };
        theirs.insert(
            (f[0].parse().unwrap(), f[1].to_string()),
            (num(2), num(3), num(4), num(5)),
        );
    }

    let mut sumo = launch("grid4", 42);
    let mut ours: BTreeMap<(u64, String), Row> = BTreeMap::new();
    for step in 1..=STEPS {
        for v in sumo.step().unwrap().vehicles {
            ours.insert(
                (step, v.id),
                (v.front_x_m, v.front_y_m, v.angle_deg, v.speed_mps),
            );
        }
    }
    sumo.close().unwrap();

    assert!(ours.len() > 5000, "only {} vehicle-steps", ours.len());
    assert_eq!(
        ours.keys().collect::<Vec<_>>(),
        theirs.keys().collect::<Vec<_>>(),
        "the same vehicles at the same steps"
    );
    for (key, a) in &ours {
        let b = &theirs[key];
        let bits = |r: &Row| [r.0.to_bits(), r.1.to_bits(), r.2.to_bits(), r.3.to_bits()];
        assert_eq!(bits(a), bits(b), "{key:?}: ours {a:?}, python {b:?}");
    }
}
