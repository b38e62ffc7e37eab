//! External predictions in the AV2 submission layout: scoring them gives the
//! same numbers as scoring the same predictions inside the project.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, RecordBatch, StringArray};
use arrow::datatypes::{Field, Schema};
use destine_predictor::baseline::{ConstantVelocity, Physics6};
use destine_predictor::dataset::{
    load_sample, read_scenario_dir, read_submission, write_submission, DatasetError,
    DrivablePolygons,
};
use destine_predictor::metrics::{metric_names, MetricsAccumulator};
use destine_predictor::{Prediction, Predictor};

const SAMPLE_ID: &str = "0a1e6f0a-1817-4a98-b02e-db8c9327d151";

fn sample_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/av2-sample");
    assert!(
        dir.join(format!("scenario_{SAMPLE_ID}.parquet")).is_file(),
        "the real Argoverse 2 sample is missing: expected it in {} (tests/data/av2-sample \
         in the repository, see its NOTICE.md)",
        dir.display()
    );
    dir
}

fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap_or_else(|e| panic!("tempdir: {e}"))
}

fn ok<T>(r: Result<T, DatasetError>) -> T {
    r.unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn external_predictions_score_like_internal_ones() {
    let sample = ok(load_sample(&sample_dir()));
    let (_, map) = ok(read_scenario_dir(&sample_dir()));
    let drivable = DrivablePolygons::from_av2_map(&map);
    for p in [&ConstantVelocity as &dyn Predictor, &Physics6] {
        let pred: Prediction = p.predict(&sample.scene).unwrap_or_else(|e| panic!("{e}"));
        let dir = tempdir();
        let path = dir.path().join("submission.parquet");
        ok(write_submission(
            &path,
            &[(SAMPLE_ID, &pred, sample.scored.as_slice())],
        ));
        let sub = ok(read_submission(&path));
        assert_eq!(sub.len(), 1);
        let tracks = &sub[SAMPLE_ID];
        assert_eq!(tracks.len(), sample.scored.iter().filter(|&&s| s).count());

        let mut internal = MetricsAccumulator::new();
        let mut external = MetricsAccumulator::new();
        for (i, agent) in pred.agents.iter().enumerate() {
            if !sample.scored[i] {
                continue;
            }
            internal.add_agent_states(agent, &sample.future[i], Some(&drivable));
            let ext = &tracks[&agent.id];
            assert_eq!(ext.modes.len(), agent.modes.len());
            external.add_agent_states(ext, &sample.future[i], Some(&drivable));
        }
        let a = serde_json::to_value(internal.summary()).unwrap_or_default();
        let b = serde_json::to_value(external.summary()).unwrap_or_default();
        for k in ["k1", "k6"] {
            for name in metric_names().into_iter().chain(["count"]) {
                let (x, y) = (&a[k][name], &b[k][name]);
                match (x.as_f64(), y.as_f64()) {
                    (Some(x), Some(y)) => {
                        assert!((x - y).abs() < 1e-12, "{}: {k}.{name} {x} vs {y}", p.name())
                    }
                    _ => assert_eq!(x, y, "{k}.{name}"),
                }
            }
        }
        assert!(a["k6"]["min_fde_m"].as_f64().is_some_and(f64::is_finite));
    }
}

#[test]
fn modes_are_sorted_by_probability_and_bad_files_are_named() {
    let sample = ok(load_sample(&sample_dir()));
    let pred = Physics6
        .predict(&sample.scene)
        .unwrap_or_else(|e| panic!("{e}"));
    let dir = tempdir();
    let path = dir.path().join("sub.parquet");
    ok(write_submission(&path, &[("s1", &pred, &[])]));
    let sub = ok(read_submission(&path));
    assert_eq!(sub["s1"].len(), sample.scene.agents.len());
    let a = &sub["s1"][&pred.agents[0].id];
    assert!(a.probabilities.windows(2).all(|w| w[0] >= w[1]));
    assert_eq!(a.modes[0], pred.agents[0].modes[0]);
    assert_eq!(a.modes[0].len(), 30);

    // Missing the y column.
    let batch = RecordBatch::try_new(
        Arc::new(Schema::new(vec![
            Field::new("scenario_id", arrow::datatypes::DataType::Utf8, true),
            Field::new("track_id", arrow::datatypes::DataType::Utf8, true),
            Field::new("probability", arrow::datatypes::DataType::Float64, true),
        ])),
        vec![
            Arc::new(StringArray::from(vec!["s"])) as ArrayRef,
            Arc::new(StringArray::from(vec!["t"])),
            Arc::new(Float64Array::from(vec![1.0])),
        ],
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let bad = dir.path().join("bad.parquet");
    let file = std::fs::File::create(&bad).unwrap_or_else(|e| panic!("{e}"));
    let mut w = parquet::arrow::ArrowWriter::try_new(file, batch.schema(), None)
        .unwrap_or_else(|e| panic!("{e}"));
    w.write(&batch).unwrap_or_else(|e| panic!("{e}"));
    w.close().unwrap_or_else(|e| panic!("{e}"));
    match read_submission(&bad) {
        Err(e @ DatasetError::MissingColumn { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains("predicted_trajectory_x") && msg.contains("bad.parquet"),
                "{msg}"
            );
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn pyarrow_reads_our_submission() {
    let py = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    let probe = std::process::Command::new(&py)
        .args(["-c", "import pyarrow"])
        .output();
    assert!(
        probe.as_ref().is_ok_and(|o| o.status.success()),
        "pyarrow is not installed in the project venv; install it with `{} -m pip install pyarrow`",
        py.display()
    );
    let sample = ok(load_sample(&sample_dir()));
    let pred = Physics6
        .predict(&sample.scene)
        .unwrap_or_else(|e| panic!("{e}"));
    let dir = tempdir();
    let path = dir.path().join("sub.parquet");
    ok(write_submission(
        &path,
        &[(SAMPLE_ID, &pred, &sample.scored)],
    ));
    let script = r#"
import sys, pyarrow.parquet as pq
t = pq.read_table(sys.argv[1])
assert t.column_names == ["scenario_id", "track_id", "probability", "predicted_trajectory_x", "predicted_trajectory_y"], t.column_names
assert str(t.schema.field("predicted_trajectory_x").type) == "list<item: double>", t.schema
row = t.slice(0, 1).to_pylist()[0]
assert len(row["predicted_trajectory_x"]) == 30
print("ok", t.num_rows)
"#;
    let out = std::process::Command::new(&py)
        .arg("-c")
        .arg(script)
        .arg(&path)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
