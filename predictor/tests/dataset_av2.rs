//! The Argoverse 2 reader and writer: the real sample, round trips, the schema
//! as pyarrow sees it, bad files, and the drivable-area query.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, RecordBatch, StringArray};
use arrow::datatypes::{Field, Schema};
use destine_predictor::baseline::{ConstantTurnRate, ConstantVelocity};
use destine_predictor::dataset::convert::{resample_polyline, scene_lane};
use destine_predictor::dataset::scenario::scenario_record_batch;
use destine_predictor::dataset::{
    centerline_from_boundaries, find_scenario_dirs, lanes_from_map, load_sample,
    object_type_from_agent_kind, observed_current_timestep, read_map, read_scenario,
    read_scenario_dir, sample_from_scenario, write_map, write_scenario, Av2DrivableArea,
    Av2LaneSegment, Av2LaneType, Av2Map, Av2ObjectState, Av2Point, Av2Scenario, Av2Track,
    Av2TrackCategory, CenterlineSource, DatasetError, DrivablePolygons, ScenarioFiles,
};
use destine_predictor::metrics::{DrivableArea, MetricsAccumulator};
use destine_predictor::{AgentKind, AgentState, LaneType, Predictor, T_OBS, T_PRED};

const SAMPLE_ID: &str = "0a1e6f0a-1817-4a98-b02e-db8c9327d151";

/// `tests/data/av2-sample` in the repository (vendored, with its NOTICE and licence).
fn sample_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/av2-sample");
    assert!(
        dir.join(format!("scenario_{SAMPLE_ID}.parquet")).is_file(),
        "the real Argoverse 2 sample is missing: expected {}/scenario_{SAMPLE_ID}.parquet \
         (and log_map_archive_{SAMPLE_ID}.json); it is vendored in the \
         repository (tests/data/av2-sample, see its NOTICE.md)",
        dir.display()
    );
    dir
}

fn sample_files() -> ScenarioFiles {
    ScenarioFiles::new(&sample_dir(), SAMPLE_ID)
}

fn ok<T>(r: Result<T, DatasetError>) -> T {
    match r {
        Ok(v) => v,
        Err(e) => panic!("{e}"),
    }
}

fn tempdir() -> tempfile::TempDir {
    match tempfile::tempdir() {
        Ok(d) => d,
        Err(e) => panic!("tempdir: {e}"),
    }
}

/// Distance from `q` to the polyline `line: [P, 2]`, metres.
fn distance_to_polyline_m(q: [f64; 2], line: &[[f64; 2]]) -> f64 {
    line.windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let d = [b[0] - a[0], b[1] - a[1]];
            let len2 = d[0] * d[0] + d[1] * d[1];
            let t = if len2 > 0.0 {
                (((q[0] - a[0]) * d[0] + (q[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            (a[0] + t * d[0] - q[0]).hypot(a[1] + t * d[1] - q[1])
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn reads_the_real_sample() {
    let files = sample_files();
    let scenario = ok(read_scenario(&files.scenario_path));
    assert_eq!(scenario.scenario_id, SAMPLE_ID);
    assert_eq!(scenario.city, "austin");
    assert_eq!(scenario.focal_track_id, "138951");
    assert_eq!(scenario.num_timestamps, 110);
    assert_eq!(scenario.map_id, Some(74806));
    assert!(scenario.slice_id.is_some());
    assert_eq!(scenario.tracks.len(), 58);
    assert_eq!(scenario.num_rows(), 2434);
    // 10 Hz: 109 steps of 0.1 s between the first and last timestamp.
    let span_s = (scenario.end_timestamp_ns - scenario.start_timestamp_ns) * 1e-9;
    assert!((span_s - 10.9).abs() < 1e-3, "{span_s}");
    for t in &scenario.tracks {
        for s in &t.states {
            assert!(s.timestep < 110);
            for v in [
                s.position_x_m,
                s.position_y_m,
                s.heading_rad,
                s.velocity_x_mps,
                s.velocity_y_mps,
            ] {
                assert!(v.is_finite(), "track {}: {s:?}", t.track_id);
            }
        }
        assert!(t.states.windows(2).all(|w| w[0].timestep < w[1].timestep));
    }
    let focal = scenario.focal_track().map(|t| (t.category, t.states.len()));
    assert_eq!(focal, Some((Av2TrackCategory::FocalTrack, 110)));
    assert_eq!(observed_current_timestep(&scenario), Some(49));

    let map = ok(read_map(&files.map_path));
    assert_eq!(map.lane_segments.len(), 71);
    assert_eq!(map.drivable_areas.len(), 2);
    assert_eq!(map.pedestrian_crossings.len(), 6);
    assert!(map
        .lane_segments
        .values()
        .any(|l| l.lane_type == Av2LaneType::Bike));
}

#[test]
fn real_sample_becomes_a_sensible_scene() {
    let sample = ok(load_sample(&sample_dir()));
    let scene = &sample.scene;
    assert!(!scene.agents.is_empty());
    // The focal track comes first, fully observed over the history and future.
    let focal = &scene.agents[0];
    assert_eq!(focal.id, "138951");
    assert_eq!(focal.kind, AgentKind::Passenger);
    assert_eq!(focal.history.len(), T_OBS);
    assert!(focal.history.iter().all(|s| s.valid));
    assert!(sample.future[0].iter().all(|s| s.valid));
    assert!(sample.scored[0]);
    assert_eq!(sample.future.len(), scene.agents.len());
    assert!(sample.future.iter().all(|f| f.len() == T_PRED));
    for a in &scene.agents {
        assert!(a.current().is_some(), "agent {} has no current state", a.id);
        for s in a.history.iter().filter(|s| s.valid) {
            assert!(s.x_m.is_finite() && s.y_m.is_finite() && s.speed_mps.is_finite());
            assert!(s.speed_mps < 40.0);
        }
    }
    // 10 Hz: consecutive focal positions are a plausible step apart.
    for w in focal.history.windows(2) {
        let step_m = (w[1].x_m - w[0].x_m).hypot(w[1].y_m - w[0].y_m);
        assert!(step_m < 4.0, "{step_m}");
    }
    // 71 lane segments, then the 6 pedestrian crossings.
    assert_eq!(scene.lanes.len(), 77);
    assert!(scene.lanes[..71]
        .iter()
        .all(|l| l.lane_type != Some(LaneType::Crossing)));
    assert!(scene.lanes[71..]
        .iter()
        .all(|l| l.lane_type == Some(LaneType::Crossing) && l.is_intersection));
    // Each crossing runs from kerb to kerb: 12-16 m in the sample.
    for l in &scene.lanes[71..] {
        let (a, b) = (l.centerline[0], l.centerline[l.centerline.len() - 1]);
        let len_m = (b[0] - a[0]).hypot(b[1] - a[1]);
        assert!(
            (10.0..20.0).contains(&len_m),
            "crossing {}: {len_m} m",
            l.id
        );
    }
    assert!(scene
        .lanes
        .iter()
        .all(|l| l.centerline.len() >= 2 && l.width_m > 0.5 && l.width_m < 8.0));
    assert!(scene.time_s > 3.0e8);

    // The focal agent is on the drivable area, and the baselines score finitely.
    let (_, map) = ok(read_scenario_dir(&sample_dir()));
    let drivable = DrivablePolygons::from_av2_map(&map);
    let now = focal
        .current()
        .map(|s| [s.x_m, s.y_m])
        .unwrap_or([0.0, 0.0]);
    assert!(drivable.contains_point(now));
    for p in [&ConstantVelocity as &dyn Predictor, &ConstantTurnRate] {
        let pred = match p.predict(scene) {
            Ok(p) => p,
            Err(e) => panic!("{e}"),
        };
        let mut acc = MetricsAccumulator::new();
        for (i, a) in pred.agents.iter().enumerate() {
            if sample.scored[i] {
                acc.add_agent_states(a, &sample.future[i], Some(&drivable));
            }
        }
        let s = acc.summary();
        assert!(s.k1.count >= 1);
        for v in [s.k1.min_ade_m, s.k1.min_fde_m, s.k6.min_fde_m, s.k1.sor_pct] {
            assert!(v.is_some_and(f64::is_finite), "{}: {s:?}", p.name());
        }
    }
}

#[test]
fn centerlines_from_boundaries_match_the_archive() {
    let map = ok(read_map(&sample_files().map_path));
    for lane in map.lane_segments.values() {
        let archive: Vec<[f64; 2]> = lane
            .centerline
            .as_ref()
            .map(|c| c.iter().map(|p| p.xy()).collect())
            .unwrap_or_default();
        assert!(archive.len() >= 2);
        let computed = scene_lane(lane, CenterlineSource::Boundaries).map(|l| l.centerline);
        let computed = computed.unwrap_or_default();
        for q in &archive {
            let d = distance_to_polyline_m(*q, &computed);
            assert!(
                d < 0.2,
                "lane {}: archive point {q:?} is {d} m off",
                lane.id
            );
        }
    }
}

#[test]
fn real_sample_round_trips_exactly() {
    let files = sample_files();
    let scenario = ok(read_scenario(&files.scenario_path));
    let map = ok(read_map(&files.map_path));
    let dir = tempdir();
    let out = dir.path().join(SAMPLE_ID);
    let written = ok(write_scenario(&out, &scenario, &map));
    assert_eq!(written, ScenarioFiles::new(&out, SAMPLE_ID));
    let (scenario2, map2) = ok(read_scenario_dir(&out));
    assert_eq!(scenario2, scenario);
    assert_eq!(map2, map);
    assert_eq!(ok(find_scenario_dirs(dir.path())), vec![out]);
}

/// A harvest-like scenario: one straight and one turning vehicle, a lane
/// along each; 20 observed + 30 future steps.
fn synthetic() -> (Av2Scenario, Av2Map) {
    let steps = T_OBS + T_PRED;
    let straight = |t: usize| AgentState {
        x_m: 500.0 + 10.0 * 0.1 * t as f64,
        y_m: -200.0,
        heading_rad: 0.0,
        speed_mps: 10.0,
        valid: true,
    };
    let turning = |t: usize| {
        let phase = 0.03 * t as f64;
        AgentState {
            x_m: 520.0 + 30.0 * phase.sin(),
            y_m: -180.0 + 30.0 * (1.0 - phase.cos()),
            heading_rad: phase,
            speed_mps: 9.0,
            valid: true,
        }
    };
    let track = |id: &str, kind, category, f: &dyn Fn(usize) -> AgentState, from: usize| Av2Track {
        track_id: id.to_owned(),
        object_type: object_type_from_agent_kind(kind),
        category,
        states: (from..steps)
            .map(|t| Av2ObjectState::from_agent_state(t, t < T_OBS, &f(t)))
            .collect(),
    };
    let scenario = Av2Scenario {
        scenario_id: "sumo-grid-seed42-000017".to_owned(),
        city: "sumo_grid".to_owned(),
        focal_track_id: "veh1".to_owned(),
        start_timestamp_ns: 12.0e9,
        end_timestamp_ns: 12.0e9 + (steps - 1) as f64 * 1e8,
        num_timestamps: steps,
        map_id: None,
        slice_id: None,
        tracks: vec![
            track(
                "veh0",
                AgentKind::Truck,
                Av2TrackCategory::ScoredTrack,
                &straight,
                0,
            ),
            track(
                "veh1",
                AgentKind::Passenger,
                Av2TrackCategory::FocalTrack,
                &turning,
                0,
            ),
            // Appears late: history partly invalid, unscored.
            track(
                "ped",
                AgentKind::Pedestrian,
                Av2TrackCategory::UnscoredTrack,
                &|t| AgentState {
                    y_m: -195.0,
                    speed_mps: 1.0,
                    ..straight(t / 10)
                },
                12,
            ),
        ],
    };
    let mut map = Av2Map::default();
    let line: Vec<[f64; 2]> = (0..11).map(|i| [480.0 + 10.0 * i as f64, -200.0]).collect();
    map.insert_lane(Av2LaneSegment::from_centerline(
        7,
        &line,
        3.2,
        false,
        Av2LaneType::Vehicle,
    ));
    let arc: Vec<[f64; 2]> = (0..16)
        .map(|i| {
            let phase = 0.1 * i as f64;
            [
                520.0 + 30.0 * phase.sin(),
                -180.0 + 30.0 * (1.0 - phase.cos()),
            ]
        })
        .collect();
    let mut lane = Av2LaneSegment::from_centerline(8, &arc, 3.5, true, Av2LaneType::Vehicle);
    lane.predecessors = vec![7];
    map.insert_lane(lane);
    map.drivable_areas.insert(
        3,
        Av2DrivableArea {
            id: 3,
            area_boundary: [
                [470.0, -210.0],
                [600.0, -210.0],
                [600.0, -140.0],
                [470.0, -140.0],
            ]
            .into_iter()
            .map(Av2Point::from_xy)
            .collect(),
        },
    );
    (scenario, map)
}

#[test]
fn harvest_round_trip_gives_back_tracks_and_lanes() {
    let (scenario, map) = synthetic();
    let dir = tempdir();
    let out = dir.path().join(&scenario.scenario_id);
    ok(write_scenario(&out, &scenario, &map));
    let (back, map_back) = ok(read_scenario_dir(&out));
    assert_eq!(back, scenario);
    assert_eq!(map_back, map);

    let current = observed_current_timestep(&back);
    assert_eq!(current, Some(T_OBS - 1));
    let sample = ok(sample_from_scenario(
        &back,
        &map_back,
        T_OBS - 1,
        CenterlineSource::default(),
    ));
    let ids: Vec<&str> = sample.scene.agents.iter().map(|a| a.id.as_str()).collect();
    assert_eq!(ids, vec!["veh1", "veh0", "ped"]);
    assert_eq!(sample.scored, vec![true, true, false]);
    // Positions come back to float precision, speed from the velocity norm.
    let original = scenario
        .track("veh0")
        .map(|t| t.states.clone())
        .unwrap_or_default();
    let veh0 = &sample.scene.agents[1];
    for (i, s) in veh0.history.iter().enumerate() {
        let o = original[i].to_agent_state();
        assert_eq!((s.x_m, s.y_m, s.heading_rad), (o.x_m, o.y_m, o.heading_rad));
        assert!((s.speed_mps - 10.0).abs() < 1e-12);
    }
    for (i, s) in sample.future[1].iter().enumerate() {
        let o = original[T_OBS + i].to_agent_state();
        assert!(s.valid);
        assert_eq!((s.x_m, s.y_m), (o.x_m, o.y_m));
    }
    // The late pedestrian: invalid before step 12.
    let ped = &sample.scene.agents[2];
    assert!(ped.history[..12].iter().all(|s| !s.valid));
    assert!(ped.history[12..].iter().all(|s| s.valid));

    // Lanes: the archive centre line exactly; the boundary-derived one close.
    let lanes = &sample.scene.lanes;
    assert_eq!(lanes.len(), 2);
    assert_eq!(lanes[0].id, "7");
    assert!(!lanes[0].is_intersection && lanes[1].is_intersection);
    assert!((lanes[0].width_m - 3.2).abs() < 1e-9);
    assert!((lanes[1].width_m - 3.5).abs() < 0.05);
    let straight_line = map.lane_segments[&7].centerline.clone().unwrap_or_default();
    assert_eq!(
        lanes[0].centerline,
        straight_line.iter().map(|p| p.xy()).collect::<Vec<_>>()
    );
    for lane in lanes_from_map(&map_back, CenterlineSource::Boundaries) {
        let orig = map
            .lane_segments
            .values()
            .find(|l| l.id.to_string() == lane.id);
        let orig: Vec<[f64; 2]> = orig
            .and_then(|l| l.centerline.clone())
            .unwrap_or_default()
            .iter()
            .map(|p| p.xy())
            .collect();
        for q in &orig {
            let d = distance_to_polyline_m(*q, &lane.centerline);
            assert!(d < 0.05, "lane {}: {d} m", lane.id);
        }
    }
}

#[test]
fn sample_past_the_end_masks_the_future() {
    let (scenario, map) = synthetic();
    let last = scenario.num_timestamps - 1;
    let sample = ok(sample_from_scenario(
        &scenario,
        &map,
        last - 5,
        CenterlineSource::Boundaries,
    ));
    assert!(sample.future[0][..5].iter().all(|s| s.valid));
    assert!(sample.future[0][5..].iter().all(|s| !s.valid));
    let err = sample_from_scenario(&scenario, &map, last + 1, CenterlineSource::Boundaries);
    assert!(matches!(err, Err(DatasetError::Scenario { .. })));
}

fn python() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python")
}

/// Runs the project venv's python with pyarrow; fails with an install hint.
fn run_pyarrow(script: &str, args: &[&Path]) -> String {
    let py = python();
    assert!(
        py.is_file(),
        "the project venv is missing: expected {}",
        py.display()
    );
    let probe = std::process::Command::new(&py)
        .args(["-c", "import pyarrow"])
        .output();
    assert!(
        probe.as_ref().is_ok_and(|o| o.status.success()),
        "pyarrow is not installed in the project venv; install it with `{} -m pip install pyarrow`",
        py.display()
    );
    let out = std::process::Command::new(&py)
        .arg("-c")
        .arg(script)
        .args(args)
        .output();
    let out = match out {
        Ok(o) => o,
        Err(e) => panic!("running {}: {e}", py.display()),
    };
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "pyarrow check failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

const SCHEMA_CHECK: &str = r#"
import sys
import pyarrow as pa
import pyarrow.parquet as pq
ours, real = sys.argv[1], sys.argv[2]
a = pq.read_schema(ours).remove_metadata()
want = pq.read_schema(real).remove_metadata()
print(a)
if len(a) < len(want):
    # Without map_id / slice_id: the leading columns must match.
    want = pa.schema([want.field(i) for i in range(len(a))])
assert a.equals(want), f"schema differs:\nours:\n{a}\nreal:\n{want}"
t = pq.read_table(ours)
f = pq.ParquetFile(ours)
comp = {f.metadata.row_group(0).column(i).compression for i in range(f.metadata.num_columns)}
assert comp == {"SNAPPY"}, comp
print("rows", t.num_rows)
"#;

#[test]
fn pyarrow_sees_the_real_schema_in_our_files() {
    let files = sample_files();
    let real = ok(read_scenario(&files.scenario_path));
    let map = ok(read_map(&files.map_path));
    let dir = tempdir();
    // With map_id and slice_id, as the real file.
    let ours = ok(write_scenario(&dir.path().join("real"), &real, &map));
    let out = run_pyarrow(SCHEMA_CHECK, &[&ours.scenario_path, &files.scenario_path]);
    assert!(out.contains("rows 2434"), "{out}");
    // Our harvest-like file, without them.
    let (scenario, map) = synthetic();
    let ours = ok(write_scenario(&dir.path().join("syn"), &scenario, &map));
    run_pyarrow(SCHEMA_CHECK, &[&ours.scenario_path, &files.scenario_path]);
}

/// The key structure of a JSON value: objects keep their keys (object-valued
/// maps keyed by ids collapse to one representative), arrays their first
/// element.
fn shape(v: &serde_json::Value, depth: usize) -> serde_json::Value {
    use serde_json::Value;
    match v {
        Value::Object(m) => {
            let id_keyed = m.keys().all(|k| k.parse::<u64>().is_ok());
            if id_keyed && depth > 0 {
                // The entry with the smallest id stands for all.
                m.iter()
                    .min_by_key(|(k, _)| k.parse::<u64>().unwrap_or(u64::MAX))
                    .map(|(_, x)| shape(x, depth + 1))
                    .unwrap_or(Value::Null)
            } else {
                Value::Object(
                    m.iter()
                        .map(|(k, x)| (k.clone(), shape(x, depth + 1)))
                        .collect(),
                )
            }
        }
        Value::Array(a) => Value::Array(a.iter().take(1).map(|x| shape(x, depth + 1)).collect()),
        Value::Number(_) => Value::String("number".into()),
        Value::String(_) => Value::String("string".into()),
        Value::Bool(_) => Value::String("bool".into()),
        Value::Null => Value::Null,
    }
}

#[test]
fn our_map_json_has_the_real_structure() {
    let files = sample_files();
    let read_json = |p: &Path| -> serde_json::Value {
        let text = std::fs::read_to_string(p).unwrap_or_default();
        serde_json::from_str(&text).unwrap_or_default()
    };
    let real = read_json(&files.map_path);
    let (scenario, map) = synthetic();
    let dir = tempdir();
    let ours = ok(write_scenario(dir.path(), &scenario, &map));
    let ours = read_json(&ours.map_path);
    // Compare one lane segment (with a null neighbour), drivable area, crossing.
    let mut real_shape = shape(&real, 0);
    let ours_shape = shape(&ours, 0);
    // Our synthetic map has no crossings: compare that part by key only.
    real_shape["pedestrian_crossings"] = serde_json::Value::Null;
    let mut ours_cmp = ours_shape.clone();
    ours_cmp["pedestrian_crossings"] = serde_json::Value::Null;
    for k in ["lane_segments", "drivable_areas"] {
        let mut a = real_shape[k].clone();
        let mut b = ours_cmp[k].clone();
        // Neighbour ids are int or null in the real file.
        for v in [&mut a, &mut b] {
            if let Some(o) = v.as_object_mut() {
                for n in ["left_neighbor_id", "right_neighbor_id"] {
                    if o.contains_key(n) {
                        o.insert(n.into(), serde_json::Value::Null);
                    }
                }
                for n in ["predecessors", "successors"] {
                    if o.contains_key(n) {
                        o.insert(n.into(), serde_json::Value::Array(vec![]));
                    }
                }
            }
        }
        assert_eq!(a, b, "{k}");
    }
    let top = |v: &serde_json::Value| -> Vec<String> {
        v.as_object()
            .map(|o| o.keys().cloned().collect())
            .unwrap_or_default()
    };
    assert_eq!(top(&real), top(&ours));
    // The real crossings deserialize and serialize to the same structure.
    let real_map = ok(read_map(&files.map_path));
    let again = serde_json::to_value(&real_map).unwrap_or_default();
    assert_eq!(shape(&again, 0), shape(&real, 0));
}

/// Writes a record batch as parquet (for crafting bad files).
fn write_batch(path: &Path, batch: &RecordBatch) {
    let file = std::fs::File::create(path).unwrap_or_else(|e| panic!("{e}"));
    let mut w = parquet::arrow::ArrowWriter::try_new(file, batch.schema(), None)
        .unwrap_or_else(|e| panic!("{e}"));
    w.write(batch).unwrap_or_else(|e| panic!("{e}"));
    w.close().unwrap_or_else(|e| panic!("{e}"));
}

/// The synthetic scenario's batch with column `name` replaced (or removed).
fn batch_with(name: &str, replacement: Option<ArrayRef>) -> RecordBatch {
    let (scenario, _) = synthetic();
    let batch = scenario_record_batch(&scenario).unwrap_or_else(|e| panic!("{e}"));
    let mut fields = Vec::new();
    let mut columns = Vec::new();
    for (f, c) in batch.schema().fields().iter().zip(batch.columns()) {
        if f.name() == name {
            if let Some(r) = &replacement {
                fields.push(Field::new(name, r.data_type().clone(), true));
                columns.push(r.clone());
            }
        } else {
            fields.push(f.as_ref().clone());
            columns.push(c.clone());
        }
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), columns).unwrap_or_else(|e| panic!("{e}"))
}

fn read_err(batch: &RecordBatch) -> (PathBuf, DatasetError) {
    let dir = tempdir();
    let path = dir.path().join("scenario_bad.parquet");
    write_batch(&path, batch);
    match read_scenario(&path) {
        Ok(_) => panic!("bad file accepted"),
        Err(e) => {
            assert!(
                e.to_string().contains(&path.display().to_string()),
                "error does not name the file: {e}"
            );
            (path, e)
        }
    }
}

#[test]
fn dictionary_encoded_strings_are_read() {
    let (scenario, _) = synthetic();
    let batch = scenario_record_batch(&scenario).unwrap_or_else(|e| panic!("{e}"));
    let dict_type = arrow::datatypes::DataType::Dictionary(
        Box::new(arrow::datatypes::DataType::Int32),
        Box::new(arrow::datatypes::DataType::Utf8),
    );
    let object_type = batch
        .column_by_name("object_type")
        .map(|c| arrow::compute::cast(c, &dict_type))
        .and_then(Result::ok);
    let Some(object_type) = object_type else {
        panic!("cast to dictionary failed")
    };
    let dir = tempdir();
    let path = dir.path().join("scenario_dict.parquet");
    write_batch(&path, &batch_with("object_type", Some(object_type)));
    assert_eq!(ok(read_scenario(&path)), scenario);
}

#[test]
fn tracks_from_agent_states_skip_invalid_steps() {
    let states: Vec<AgentState> = (0..6)
        .map(|i| AgentState {
            x_m: i as f64,
            y_m: 2.0,
            heading_rad: 0.5,
            speed_mps: 3.0,
            valid: i != 2,
        })
        .collect();
    let t = Av2Track::from_agent_states(
        "v",
        object_type_from_agent_kind(AgentKind::Bus),
        Av2TrackCategory::ScoredTrack,
        10,
        13,
        &states,
    );
    let steps: Vec<(usize, bool)> = t.states.iter().map(|s| (s.timestep, s.observed)).collect();
    assert_eq!(
        steps,
        vec![
            (10, true),
            (11, true),
            (13, false),
            (14, false),
            (15, false)
        ]
    );
    assert!(t.state_at(12).is_none());
    let back = t.state_at(13).map(|s| s.to_agent_state());
    assert!(back.is_some_and(|b| (b.speed_mps - 3.0).abs() < 1e-12 && b.x_m == 3.0));
}

#[test]
fn missing_column_is_named() {
    let (_, e) = read_err(&batch_with("heading", None));
    assert!(
        matches!(&e, DatasetError::MissingColumn { column, .. } if column == "heading"),
        "{e}"
    );
    assert!(e.to_string().contains("missing column `heading`"));
}

#[test]
fn wrong_type_is_named() {
    let n = synthetic().0.num_rows();
    let strings: ArrayRef = Arc::new(StringArray::from(vec!["x"; n]));
    let (_, e) = read_err(&batch_with("timestep", Some(strings)));
    assert!(
        matches!(&e, DatasetError::WrongType { column, .. } if column == "timestep"),
        "{e}"
    );
    let floats: ArrayRef = Arc::new(Float64Array::from(vec![1.0; n]));
    let (_, e) = read_err(&batch_with("track_id", Some(floats)));
    assert!(
        e.to_string().contains("column `track_id` has type Float64"),
        "{e}"
    );
}

#[test]
fn null_and_unknown_values_are_named() {
    let n = synthetic().0.num_rows();
    let mut xs: Vec<Option<f64>> = vec![Some(1.0); n];
    xs[5] = None;
    let (_, e) = read_err(&batch_with(
        "position_x",
        Some(Arc::new(Float64Array::from(xs))),
    ));
    assert!(
        matches!(&e, DatasetError::BadValue { column, row: 5, .. } if column == "position_x"),
        "{e}"
    );
    let types: ArrayRef = Arc::new(StringArray::from(vec!["spaceship"; n]));
    let (_, e) = read_err(&batch_with("object_type", Some(types)));
    assert!(
        e.to_string().contains("unknown object type `spaceship`"),
        "{e}"
    );
}

#[test]
fn truncated_parquet_is_an_error_naming_the_file() {
    let (scenario, map) = synthetic();
    let dir = tempdir();
    let files = ok(write_scenario(dir.path(), &scenario, &map));
    let bytes = std::fs::read(&files.scenario_path).unwrap_or_default();
    std::fs::write(&files.scenario_path, &bytes[..bytes.len() / 2])
        .unwrap_or_else(|e| panic!("{e}"));
    match read_scenario(&files.scenario_path) {
        Err(e @ DatasetError::Parquet { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains(&files.scenario_path.display().to_string()),
                "{msg}"
            );
            assert!(msg.contains("truncated or corrupt"), "{msg}");
        }
        other => panic!("truncated file: {other:?}"),
    }
    // Not parquet at all.
    std::fs::write(&files.scenario_path, b"hello").unwrap_or_else(|e| panic!("{e}"));
    assert!(matches!(
        read_scenario(&files.scenario_path),
        Err(DatasetError::Parquet { .. })
    ));
}

#[test]
fn map_without_lanes_or_bad_json_is_an_error() {
    let dir = tempdir();
    let path = dir.path().join("log_map_archive_x.json");
    std::fs::write(
        &path,
        r#"{"drivable_areas": {}, "lane_segments": {}, "pedestrian_crossings": {}}"#,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    match read_map(&path) {
        Err(e @ DatasetError::NoLanes { .. }) => {
            assert!(e.to_string().contains("no lane segments"));
            assert!(e.to_string().contains(&path.display().to_string()));
        }
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        write_map(&path, &Av2Map::default()),
        Err(DatasetError::NoLanes { .. })
    ));
    std::fs::write(&path, r#"{"lane_segments": {"1": {"id": 1}}"#)
        .unwrap_or_else(|e| panic!("{e}"));
    let e = read_map(&path);
    assert!(matches!(e, Err(DatasetError::Json { .. })), "{e:?}");
    // A missing map archive beside a scenario file is named.
    let (scenario, map) = synthetic();
    let files = ok(write_scenario(&dir.path().join("s"), &scenario, &map));
    std::fs::remove_file(&files.map_path).unwrap_or_else(|e| panic!("{e}"));
    let e = read_scenario_dir(&files.dir);
    assert!(
        matches!(&e, Err(DatasetError::Invalid { path, .. }) if *path == files.map_path),
        "{e:?}"
    );
}

#[test]
fn drivable_polygons_contain_points() {
    let square = vec![[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
    // A concave "U".
    let u = vec![
        [20.0, 0.0],
        [30.0, 0.0],
        [30.0, 10.0],
        [28.0, 10.0],
        [28.0, 2.0],
        [22.0, 2.0],
        [22.0, 10.0],
        [20.0, 10.0],
    ];
    let d = DrivablePolygons::from_polygons(vec![square, u, vec![[0.0, 0.0]]]);
    assert_eq!(d.len(), 2);
    assert!(d.contains_point([5.0, 5.0]));
    assert!(!d.contains_point([15.0, 5.0]));
    assert!(d.contains_point([21.0, 8.0]));
    assert!(!d.contains_point([25.0, 8.0]));
    assert!(d.contains_point([25.0, 1.0]));

    let (_, map) = synthetic();
    let d = DrivablePolygons::from_av2_map(&map);
    assert_eq!(d.len(), 3);
    assert!(d.contains_point([505.0, -200.0]));
    assert!(!d.contains_point([0.0, 0.0]));
    // The lane polygon alone covers its lane.
    let lane_only = DrivablePolygons::from_polygons(vec![map.lane_segments[&7].polygon_xy()]);
    assert!(lane_only.contains_point([530.0, -201.5]));
    assert!(!lane_only.contains_point([530.0, -202.0]));
}

#[test]
fn resampling_keeps_ends_and_spacing() {
    let line = [[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]];
    let r = resample_polyline(&line, 8);
    assert_eq!(r.len(), 8);
    assert_eq!(r[0], [0.0, 0.0]);
    assert!((r[7][0] - 3.0).abs() < 1e-12 && (r[7][1] - 4.0).abs() < 1e-12);
    // 7 m in 7 pieces: the point at 3 m is the corner.
    assert!((r[3][0] - 3.0).abs() < 1e-12 && r[3][1].abs() < 1e-12);
}

#[test]
fn boundaries_of_a_straight_lane_give_back_its_centre() {
    let left = [[0.0, 1.5], [100.0, 1.5]];
    let right = [[0.0, -1.5], [40.0, -1.5], [100.0, -1.5]];
    let (c, w) = centerline_from_boundaries(&left, &right).unwrap_or_default();
    assert!((w - 3.0).abs() < 1e-12);
    assert_eq!(c.len(), 51);
    assert!(c.iter().all(|p| p[1].abs() < 1e-12));
    assert!((c[25][0] - 50.0).abs() < 1e-9);
    assert!(centerline_from_boundaries(&[], &right).is_none());
}
