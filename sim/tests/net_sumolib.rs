//! The network parser agrees with SUMO's own reader, sumolib, on every
//! committed scenario: lanes (ids, edges, indices, shapes, widths, speeds,
//! lengths, permissions, successors), junction outlines and the location.
//!
//! Needs the project virtualenv (`make setup`) for sumolib.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use destine_sim::net::{EdgeFunction, RoadMap, VehicleClass};
use serde_json::Value;

fn repo_root() -> PathBuf {
    let sim = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    sim.parent().map(Path::to_path_buf).unwrap_or(sim)
}

fn venv_python() -> PathBuf {
    let python = repo_root().join(".venv").join("bin").join("python");
    assert!(
        python.exists(),
        "{} not found: run `make setup` to create the project virtualenv with sumolib",
        python.display()
    );
    python
}

/// Every `.net.xml` of the committed scenarios.
fn scenario_nets() -> Vec<PathBuf> {
    let dir = repo_root().join("scenarios");
    let mut nets = Vec::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let scenario = entry.unwrap().path();
        if !scenario.is_dir() {
            continue;
        }
        for file in std::fs::read_dir(&scenario).unwrap() {
            let file = file.unwrap().path();
            let name = file.file_name().unwrap().to_string_lossy().into_owned();
            if name.ends_with(".net.xml") || name.ends_with(".net.xml.gz") {
                nets.push(file);
            }
        }
    }
    nets.sort();
    assert!(!nets.is_empty(), "no networks under {}", dir.display());
    nets
}

/// Dumps what sumolib reads from each network as JSON, one object a file.
const SUMOLIB_DUMP: &str = r#"
import json, sys
import sumolib

CLASSES = ["passenger", "truck", "bus", "motorcycle", "bicycle", "pedestrian", "tram", "rail"]
out = {}
for path in sys.argv[1:]:
    net = sumolib.net.readNet(path, withInternal=True, withPedestrianConnections=True)
    lanes = []
    for edge in net.getEdges(withInternal=True):
        for lane in edge.getLanes():
            successors = sorted(
                (c.getViaLaneID() or c.getToLane().getID()) for c in lane.getOutgoing()
            )
            lanes.append({
                "id": lane.getID(),
                "edge": edge.getID(),
                "function": edge.getFunction() or "normal",
                "index": lane.getIndex(),
                "shape": [list(p) for p in lane.getShape()],
                "width": lane.getWidth(),
                "speed": lane.getSpeed(),
                "length": lane.getLength(),
                "allows": {c: lane.allows(c) for c in CLASSES},
                "successors": successors,
            })
    junctions = [{"id": n.getID(), "shape": [list(p) for p in n.getShape()]} for n in net.getNodes()]
    out[path] = {
        "lanes": lanes,
        "junctions": junctions,
        "net_offset": list(net.getLocationOffset()),
        "conv_boundary": list(net.getBoundary()),
    }
json.dump(out, sys.stdout)
"#;

fn sumolib_dump(nets: &[PathBuf]) -> Value {
    let output = Command::new(venv_python())
        .arg("-c")
        .arg(SUMOLIB_DUMP)
        .args(nets)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "sumolib failed (run `make setup`?): {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap()
}

fn f64_of(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn points_of(v: &Value) -> Vec<[f64; 2]> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|p| [f64_of(&p[0]), f64_of(&p[1])])
        .collect()
}

fn assert_points_close(ours: &[[f64; 2]], theirs: &[[f64; 2]], what: &str) {
    assert_eq!(ours.len(), theirs.len(), "{what}: point count");
    for (a, b) in ours.iter().zip(theirs) {
        assert!(
            (a[0] - b[0]).abs() <= 1e-6 && (a[1] - b[1]).abs() <= 1e-6,
            "{what}: {a:?} != {b:?}"
        );
    }
}

#[test]
fn parser_agrees_with_sumolib_on_every_scenario() {
    let nets = scenario_nets();
    let reference = sumolib_dump(&nets);
    for path in &nets {
        let map = RoadMap::from_file(path).unwrap();
        let theirs = &reference[path.to_string_lossy().as_ref()];
        let name = path.display();

        let their_lanes = theirs["lanes"].as_array().unwrap();
        assert_eq!(map.lanes().len(), their_lanes.len(), "{name}: lane count");
        let our_lanes: BTreeMap<&str, _> = map.lanes().iter().map(|l| (l.id.as_str(), l)).collect();
        for t in their_lanes {
            let id = t["id"].as_str().unwrap();
            let ours = our_lanes
                .get(id)
                .unwrap_or_else(|| panic!("{name}: lane {id} missing"));
            let what = format!("{name}: lane {id}");
            assert_eq!(
                ours.edge.as_str(),
                t["edge"].as_str().unwrap(),
                "{what}: edge"
            );
            assert_eq!(
                ours.index as u64,
                t["index"].as_u64().unwrap(),
                "{what}: index"
            );
            let function = match ours.function {
                EdgeFunction::Normal => "normal",
                EdgeFunction::Internal => "internal",
                EdgeFunction::Connector => "connector",
                EdgeFunction::Crossing => "crossing",
                EdgeFunction::WalkingArea => "walkingarea",
            };
            assert_eq!(
                function,
                t["function"].as_str().unwrap(),
                "{what}: function"
            );
            assert_eq!(ours.is_internal(), function == "internal");
            assert_points_close(&ours.centerline, &points_of(&t["shape"]), &what);
            assert!(
                (ours.width_m - f64_of(&t["width"])).abs() <= 1e-9,
                "{what}: width"
            );
            assert!(
                (ours.speed_mps - f64_of(&t["speed"])).abs() <= 1e-9,
                "{what}: speed"
            );
            assert!(
                (ours.length_m - f64_of(&t["length"])).abs() <= 1e-9,
                "{what}: length"
            );
            for (class, allowed) in t["allows"].as_object().unwrap() {
                let class = VehicleClass::from_sumo_name(class).unwrap();
                assert_eq!(
                    ours.allows(class),
                    allowed.as_bool().unwrap(),
                    "{what}: allows {class}"
                );
            }
            // sumolib links only the normal lanes through their connections.
            if function == "normal" {
                let theirs: Vec<&str> = t["successors"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|s| s.as_str().unwrap())
                    .collect();
                let ours: Vec<&str> = ours.successors.iter().map(|s| s.as_str()).collect();
                assert_eq!(ours, theirs, "{what}: successors");
            }
        }

        let their_junctions = theirs["junctions"].as_array().unwrap();
        assert_eq!(
            map.junctions().len(),
            their_junctions.len(),
            "{name}: junction count"
        );
        let our_junctions: BTreeMap<&str, _> =
            map.junctions().iter().map(|j| (j.id.as_str(), j)).collect();
        for t in their_junctions {
            let id = t["id"].as_str().unwrap();
            let ours = our_junctions
                .get(id)
                .unwrap_or_else(|| panic!("{name}: junction {id} missing"));
            let mut theirs = points_of(&t["shape"]);
            // SUMO closes the polygon by repeating the first point; we do not.
            if theirs.len() > 1 && theirs.first() == theirs.last() {
                theirs.pop();
            }
            assert_points_close(
                &ours.outline,
                &theirs,
                &format!("{name}: junction {}", ours.id),
            );
        }

        let location = map.location();
        let offset = points_of(&Value::Array(vec![theirs["net_offset"].clone()]))[0];
        assert_eq!(location.net_offset_m, offset, "{name}: netOffset");
        let conv: Vec<f64> = theirs["conv_boundary"]
            .as_array()
            .unwrap()
            .iter()
            .map(f64_of)
            .collect();
        assert_eq!(
            location.conv_boundary_m.to_vec(),
            conv,
            "{name}: convBoundary"
        );
    }
}
