//! Where SUMO itself puts its vehicles agrees with the road map: every
//! position SUMO reports (floating-car data, the first simulated minute of
//! every committed scenario) lies on the drivable area, on the centre line of
//! the lane SUMO names.
//!
//! Needs SUMO in the project virtualenv (`make setup`).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use destine_sim::net::RoadMap;
use quick_xml::events::Event;
use quick_xml::{Reader, XmlVersion};

fn repo_root() -> PathBuf {
    let sim = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    sim.parent().map(Path::to_path_buf).unwrap_or(sim)
}

/// `$SUMO_HOME/bin/sumo`, else the real binary inside the project virtualenv.
fn sumo_binary() -> PathBuf {
    if let Some(home) = std::env::var_os("SUMO_HOME") {
        let sumo = PathBuf::from(home).join("bin").join("sumo");
        if sumo.exists() {
            return sumo;
        }
    }
    let lib = repo_root().join(".venv").join("lib");
    if let Ok(entries) = std::fs::read_dir(&lib) {
        for entry in entries.flatten() {
            let sumo = entry.path().join("site-packages/sumo/bin/sumo");
            if sumo.exists() {
                return sumo;
            }
        }
    }
    panic!(
        "no sumo binary under $SUMO_HOME or {}: run `make setup`",
        lib.display()
    );
}

fn scenario_configs() -> Vec<PathBuf> {
    let dir = repo_root().join("scenarios");
    let mut configs = Vec::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let scenario = entry.unwrap().path();
        let name = scenario.file_name().unwrap().to_string_lossy().into_owned();
        let config = scenario.join(format!("{name}.sumocfg"));
        if config.exists() {
            configs.push(config);
        }
    }
    configs.sort();
    assert!(!configs.is_empty(), "no scenarios under {}", dir.display());
    configs
}

struct Sample {
    vehicle: String,
    time_s: f64,
    xy: [f64; 2],
    lane: String,
}

fn read_fcd(path: &Path) -> Vec<Sample> {
    let mut reader = Reader::from_file(path).unwrap();
    let mut buf = Vec::new();
    let mut time_s = 0.0;
    let mut samples = Vec::new();
    loop {
        match reader.read_event_into(&mut buf).unwrap() {
            Event::Start(e) | Event::Empty(e) => {
                let get = |key: &str| {
                    e.attributes()
                        .map(|a| a.unwrap())
                        .find(|a| a.key.as_ref() == key)
                        .map(|a| {
                            a.normalized_value(XmlVersion::Implicit1_0)
                                .unwrap()
                                .into_owned()
                        })
                };
                match e.local_name().as_ref() {
                    "timestep" => time_s = get("time").unwrap().parse().unwrap(),
                    "vehicle" => samples.push(Sample {
                        vehicle: get("id").unwrap(),
                        time_s,
                        xy: [
                            get("x").unwrap().parse().unwrap(),
                            get("y").unwrap().parse().unwrap(),
                        ],
                        lane: get("lane").unwrap(),
                    }),
                    _ => {}
                }
            }
            Event::Eof => break,
            _ => {}
        }
        buf.clear();
    }
    samples
}

#[test]
fn sumo_vehicle_positions_lie_on_their_lanes_and_the_drivable_area() {
    let sumo = sumo_binary();
    let out = tempfile::tempdir().unwrap();
    for config in scenario_configs() {
        let name = config.file_stem().unwrap().to_string_lossy().into_owned();
        let fcd = out.path().join(format!("{name}.fcd.xml"));
        // 60 s from the configuration's begin (scenarios/morning starts at 25200 s).
        let scenario = destine_sim::scenario::Scenario::load(&config).unwrap();
        let end_s = scenario.run_window(60.0).unwrap().end_s.to_string();
        let status = Command::new(&sumo)
            .arg("-c")
            .arg(&config)
            .args(["--end", &end_s, "--precision", "6", "--no-warnings", "true"])
            .arg("--fcd-output")
            .arg(&fcd)
            .status()
            .unwrap();
        assert!(status.success(), "{}: sumo failed", config.display());
        let net = scenario.net_file().unwrap();
        let map = RoadMap::from_file(&net).unwrap();
        let samples = read_fcd(&fcd);
        assert!(
            samples.len() > 100,
            "{name}: only {} samples",
            samples.len()
        );
        for s in &samples {
            let what = format!(
                "{name}: {} at t={} {:?} on {}",
                s.vehicle, s.time_s, s.xy, s.lane
            );
            assert!(map.is_drivable(s.xy), "{what}: off the drivable area");
            let lane = map
                .lane(&s.lane)
                .unwrap_or_else(|| panic!("{what}: unknown lane"));
            let near: Vec<_> = map
                .lanes_within_with_distance(s.xy, 1e-3)
                .into_iter()
                .map(|(l, _)| l.id.clone())
                .collect();
            assert!(
                near.contains(&lane.id),
                "{what}: not on its lane's centre line ({near:?})"
            );
        }
    }
}
