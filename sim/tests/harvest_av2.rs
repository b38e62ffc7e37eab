//! `destine harvest` end to end against a real SUMO: a tiny suite on the grid
//! is harvested, then read back with the dataset reader and with pyarrow.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use destine_predictor::dataset::{
    find_scenario_dirs, load_sample, read_scenario_dir, Av2TrackCategory,
};
use destine_predictor::AgentState;
use destine_sim::harvest::{harvest_suite, HarvestOptions, HarvestSummary, WindowConfig};
use destine_sim::net::{EdgeFunction, RoadMap};
use destine_sim::observe::observe;
use destine_sim::scenario::Suite;
use destine_sim::sumo::{SumoOptions, SumoProcess};

const SEED: u64 = 7;
const DURATION_S: f64 = 40.0;
const WARMUP_S: f64 = 15.0;

fn grid4() -> PathBuf {
    common::repo_root().join("scenarios/grid4/scenario.toml")
}

/// A suite of one short grid run, written into `dir`.
fn tiny_suite(dir: &Path) -> Suite {
    let path = dir.join("tiny.toml");
    std::fs::write(
        &path,
        format!(
            "name = \"tiny\"\nduration_s = {DURATION_S}\nwarmup_s = {WARMUP_S}\n\n[[run]]\nscenario = \"{}\"\nseeds = [{SEED}]\n",
            grid4().display()
        ),
    )
    .unwrap();
    Suite::load(&path).unwrap()
}

fn harvest(dir: &Path, window: WindowConfig) -> (PathBuf, HarvestSummary) {
    let suite = tiny_suite(dir);
    let out = dir.join("data");
    let opts = HarvestOptions {
        window,
        // Tests of this file harvest side by side: one libsumo per process.
        backend: destine_sim::backend::BackendKind::Traci,
        ..HarvestOptions::default()
    };
    let summary = harvest_suite(&suite, &out, &opts).unwrap();
    (out, summary)
}

/// Every file under `root` (relative path -> bytes).
fn tree(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

/// The same run replayed independently: (step, vehicle) -> observed state.
fn replay() -> HashMap<(u64, String), AgentState> {
    let suite_dir = tempfile::tempdir().unwrap();
    let run = tiny_suite(suite_dir.path()).runs.remove(0);
    let mut sumo = SumoProcess::launch(
        &common::sumo_install(),
        &SumoOptions::new(&run.scenario.sumocfg, SEED),
    )
    .unwrap();
    let mut states = HashMap::new();
    let steps = (DURATION_S * 10.0).round() as u64;
    for step in 1..=steps {
        let obs = sumo.step().unwrap();
        for v in &obs.vehicles {
            if let Ok(o) = observe(v) {
                states.insert((step, o.id.clone()), o.state);
            }
        }
    }
    sumo.close().unwrap();
    states
}

#[test]
fn harvest_then_load_gives_back_the_tracks_and_lanes() {
    let dir = tempfile::tempdir().unwrap();
    let window = WindowConfig::default();
    let (out, summary) = harvest(dir.path(), window.clone());
    // 400 steps, 150 of warm-up, windows of 50 steps every 50: starts 151..=351.
    assert_eq!(summary.windows + summary.windows_skipped, 5, "{summary:?}");
    assert!(summary.windows >= 3, "{summary:?}");
    assert_eq!(summary.windows_by_split.get("tiny"), Some(&summary.windows));
    assert!(summary.vehicle_steps > 0 && summary.bytes > 0);

    let truth = replay();
    let suite_dir = tempfile::tempdir().unwrap();
    let run = tiny_suite(suite_dir.path()).runs.remove(0);
    let net = RoadMap::from_file(run.scenario.net_file().unwrap()).unwrap();
    let dirs = find_scenario_dirs(&out).unwrap();
    assert_eq!(dirs.len(), summary.windows);
    let w = window.window_steps();
    for d in &dirs {
        let (scenario, map) = read_scenario_dir(d).unwrap();
        let first_step = (scenario.start_timestamp_ns / 1e8).round() as u64;
        assert_eq!(
            scenario.scenario_id,
            format!("grid4_s{SEED}_{first_step:07}")
        );
        assert_eq!(scenario.num_timestamps, w);
        assert_eq!(scenario.city, "grid4");

        // Every row is the simulator's state at that step, bit for bit.
        let mut rows = 0;
        for track in &scenario.tracks {
            for s in &track.states {
                let step = first_step + s.timestep as u64;
                let t = truth
                    .get(&(step, track.track_id.clone()))
                    .unwrap_or_else(|| {
                        panic!("{} at step {step} not in the replay", track.track_id)
                    });
                assert_eq!(s.position_x_m, t.x_m);
                assert_eq!(s.position_y_m, t.y_m);
                assert_eq!(s.heading_rad, t.heading_rad);
                assert_eq!(s.velocity_x_mps, t.speed_mps * t.heading_rad.cos());
                assert_eq!(s.velocity_y_mps, t.speed_mps * t.heading_rad.sin());
                assert_eq!(s.observed, s.timestep < window.obs_steps);
                rows += 1;
            }
        }
        // ... and every state of the replay inside the window is a row.
        let in_window = truth
            .keys()
            .filter(|(step, _)| *step >= first_step && *step < first_step + w as u64)
            .count();
        assert_eq!(rows, in_window, "{}", scenario.scenario_id);

        // Categories.
        let focal = scenario.focal_track().unwrap();
        assert_eq!(focal.category, Av2TrackCategory::FocalTrack);
        let focal_tracks = scenario
            .tracks
            .iter()
            .filter(|t| t.category == Av2TrackCategory::FocalTrack)
            .count();
        assert_eq!(focal_tracks, 1);
        for t in scenario.tracks.iter().filter(|t| t.category.is_scored()) {
            assert_eq!(
                t.states.len(),
                w,
                "scored track {} not fully observed",
                t.track_id
            );
            let (a, b) = (t.states[0], t.states[w - 1]);
            let moved = (a.position_x_m - b.position_x_m).hypot(a.position_y_m - b.position_y_m);
            assert!(moved > 1.0, "scored track {} moved {moved} m", t.track_id);
        }

        // Lanes: the network's centre lines as they are, its topology.
        assert!(!map.lane_segments.is_empty());
        for (id, seg) in &map.lane_segments {
            let lane = &net.lanes()[*id as usize];
            let centre: Vec<[f64; 2]> = seg
                .centerline
                .as_ref()
                .unwrap()
                .iter()
                .map(|p| p.xy())
                .collect();
            assert_eq!(centre, lane.centerline, "lane {}", lane.id);
            assert_eq!(seg.is_intersection, lane.is_internal());
            assert_eq!(
                seg.speed_limit_mps,
                Some(lane.speed_mps),
                "lane {}",
                lane.id
            );
            assert_eq!(seg.left_lane_boundary.len(), lane.centerline.len());
            for s in &seg.successors {
                let succ = &net.lanes()[*s as usize];
                assert!(
                    lane.successors.contains(&succ.id),
                    "{} -> {}",
                    lane.id,
                    succ.id
                );
            }
            if let Some(l) = seg.left_neighbor_id {
                let n = &net.lanes()[l as usize];
                assert_eq!(
                    (n.edge.clone(), n.index),
                    (lane.edge.clone(), lane.index + 1)
                );
            }
            if let Some(r) = seg.right_neighbor_id {
                let n = &net.lanes()[r as usize];
                assert_eq!(
                    (n.edge.clone(), n.index + 1),
                    (lane.edge.clone(), lane.index)
                );
            }
            assert!(matches!(
                lane.function,
                EdgeFunction::Normal | EdgeFunction::Internal
            ));
        }
        // Each agent at t = 0 has its lane in the archive.
        let t0 = window.obs_steps - 1;
        for track in &scenario.tracks {
            if let Some(s) = track.state_at(t0) {
                let near = net.lanes_within([s.position_x_m, s.position_y_m], 5.0);
                assert!(
                    near.iter().any(|id| map
                        .lane_segments
                        .values()
                        .any(|seg| net.lanes()[seg.id as usize].id == *id)),
                    "no lane of the archive near {}",
                    track.track_id
                );
            }
        }
        assert!(!map.drivable_areas.is_empty());

        // The loader: tracks and lanes as the simulator and the network have them.
        let sample = load_sample(d).unwrap();
        assert_eq!(sample.scene.agents[0].id, scenario.focal_track_id);
        for (agent, future) in sample.scene.agents.iter().zip(&sample.future) {
            for (k, h) in agent.history.iter().enumerate() {
                let step = first_step + (t0 + k + 1 - agent.history.len()) as u64;
                match truth.get(&(step, agent.id.clone())) {
                    Some(t) if h.valid => {
                        assert_eq!((h.x_m, h.y_m, h.heading_rad), (t.x_m, t.y_m, t.heading_rad));
                        assert!((h.speed_mps - t.speed_mps).abs() < 1e-9);
                    }
                    Some(_) => panic!("{} step {step}: missing from the history", agent.id),
                    None => assert!(!h.valid),
                }
            }
            for (k, f) in future.iter().enumerate() {
                let step = first_step + (t0 + 1 + k) as u64;
                let in_window = step < first_step + w as u64;
                match truth.get(&(step, agent.id.clone())) {
                    Some(t) if in_window => {
                        assert!(f.valid);
                        assert_eq!((f.x_m, f.y_m), (t.x_m, t.y_m));
                    }
                    _ => assert!(!f.valid),
                }
            }
        }
        assert_eq!(sample.scene.lanes.len(), map.lane_segments.len());
        for sl in &sample.scene.lanes {
            let lane = &net.lanes()[sl.id.parse::<usize>().unwrap()];
            let want = lane.to_scene_lane();
            assert_eq!(sl.centerline, want.centerline);
            assert_eq!(sl.is_intersection, want.is_intersection);
            // The speed limit travels through the archive, as the closed
            // loop's scene has it.
            assert_eq!(sl.speed_limit_mps, want.speed_limit_mps, "lane {}", lane.id);
            let tol = if lane.centerline.len() == 2 {
                2e-3
            } else {
                0.3
            };
            assert!(
                (sl.width_m - want.width_m).abs() < tol,
                "lane {}: width {} vs {}",
                lane.id,
                sl.width_m,
                want.width_m
            );
        }
    }
}

#[test]
fn harvest_is_deterministic_for_a_seed() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    // AV2's 5 s + 6 s windows, so the longer configuration is covered too.
    let window = WindowConfig::av2();
    let (out_a, sa) = harvest(a.path(), window.clone());
    let (out_b, sb) = harvest(b.path(), window);
    assert!(sa.windows >= 2, "{sa:?}");
    assert_eq!(sa.windows, sb.windows);
    let (ta, tb) = (tree(&out_a), tree(&out_b));
    // A scenario, a map archive and (grid4 is signalized) the lanes'
    // signal states per window.
    let named = |prefix: &str| {
        ta.keys()
            .filter(|k| {
                k.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with(prefix))
            })
            .count()
    };
    assert_eq!(named("scenario_"), sa.windows);
    assert_eq!(named("log_map_archive_"), sa.windows);
    assert_eq!(named("signal_states_"), sa.windows);
    assert_eq!(ta.len(), 3 * sa.windows);
    assert_eq!(ta.keys().collect::<Vec<_>>(), tb.keys().collect::<Vec<_>>());
    for (k, v) in &ta {
        assert!(tb[k] == *v, "{} differs between two harvests", k.display());
    }
    for d in find_scenario_dirs(&out_a).unwrap() {
        let (s, _) = read_scenario_dir(&d).unwrap();
        assert_eq!(s.num_timestamps, 110);
        let sample = load_sample(&d).unwrap();
        assert!(sample.scored.iter().any(|&x| x));
    }
}

/// pyarrow reads our parquet, its schema equals the real AV2 sample's
/// (names, types, order), the categories and object types are AV2's, and the
/// map archive has the real archive's structure (plus destine's own
/// `walkable_areas` and lane `speed_limit_mps`).
#[test]
fn pyarrow_reads_our_files_with_the_av2_schema() {
    let dir = tempfile::tempdir().unwrap();
    let (out, summary) = harvest(dir.path(), WindowConfig::default());
    assert!(summary.windows > 0);
    let python = destine_sim::sumo::venv_python()
        .unwrap_or_else(|| panic!("the project .venv with pyarrow is required: run `make setup`"));
    let real = common::repo_root().join("tests/data/av2-sample");
    let script = r#"
import glob, json, sys
import pyarrow.parquet as pq
real_dir, ours_dir = sys.argv[1], sys.argv[2]
real = pq.read_schema(glob.glob(real_dir + "/scenario_*.parquet")[0]).remove_metadata()
real_map = json.load(open(glob.glob(real_dir + "/log_map_archive_*.json")[0]))
def keys(d):
    return sorted(next(iter(d.values())).keys()) if d else None
files = sorted(glob.glob(ours_dir + "/*/scenario_*.parquet"))
assert files, "no files"
types = {"vehicle", "pedestrian", "motorcyclist", "cyclist", "bus", "static", "background", "construction", "riderless_bicycle", "unknown"}
for f in files:
    ours = pq.read_schema(f).remove_metadata()
    assert ours.equals(real), f"schema differs:\nours:\n{ours}\nreal:\n{real}"
    t = pq.read_table(f)
    cats = set(t.column("object_category").to_pylist())
    assert cats <= {0, 1, 2, 3} and 3 in cats, cats
    assert set(t.column("object_type").to_pylist()) <= types
    sid = set(t.column("scenario_id").to_pylist())
    assert len(sid) == 1 and f.endswith("scenario_" + sid.pop() + ".parquet")
    m = json.load(open(f.replace("scenario_", "log_map_archive_").replace(".parquet", ".json")))
    # walkable_areas: destine's addition, only where people walk
    assert sorted(k for k in m.keys() if k != "walkable_areas") == sorted(real_map.keys()), m.keys()
    if "walkable_areas" in m:
        assert m["walkable_areas"] and keys(m["walkable_areas"]) == keys(real_map["drivable_areas"])
    # speed_limit_mps: destine's addition, the SUMO lane's speed
    ours_keys = [k for k in keys(m["lane_segments"]) if k != "speed_limit_mps"]
    assert ours_keys == keys(real_map["lane_segments"]), (keys(m["lane_segments"]), keys(real_map["lane_segments"]))
    assert keys(m["drivable_areas"]) == keys(real_map["drivable_areas"])
    if m["pedestrian_crossings"]:
        assert keys(m["pedestrian_crossings"]) == keys(real_map["pedestrian_crossings"])
    for k, seg in m["lane_segments"].items():
        assert int(k) == seg["id"]
        assert seg["lane_type"] in ("VEHICLE", "BIKE", "BUS")
        assert set(seg["left_lane_boundary"][0].keys()) == {"x", "y", "z"}
        assert seg["speed_limit_mps"] > 0, seg["speed_limit_mps"]
print("ok", len(files))
"#;
    let output = std::process::Command::new(&python)
        .arg("-c")
        .arg(script)
        .arg(&real)
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "pyarrow check failed:\n{stdout}\n{stderr}"
    );
    assert!(stdout.starts_with("ok"), "{stdout}");
}
