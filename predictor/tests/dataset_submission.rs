//! External predictions in the AV2 submission layout: scoring them gives the
//! same numbers as scoring the same predictions inside the project.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{
    ArrayRef, Float64Array, ListArray, ListBuilder, RecordBatch, StringArray, StringBuilder,
};
use arrow::datatypes::{DataType, Field, Float64Type, Schema};
use destine_predictor::baseline::{ConstantVelocity, Physics6};
use destine_predictor::dataset::{
    check_trajectory_horizon, load_sample, read_scenario_dir, read_submission, write_submission,
    DatasetError, DrivablePolygons,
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

/// A list column of `[T]` float points per row (`None`: a null point).
fn points(rows: &[Vec<Option<f64>>]) -> ArrayRef {
    Arc::new(ListArray::from_iter_primitive::<Float64Type, _, _>(
        rows.iter().map(|r| Some(r.clone())),
    ))
}

/// Writes a two-row submission (scenario `s`, track `t`, two modes) with the
/// given columns and returns its path.
fn write_rows(dir: &Path, name: &str, prob: ArrayRef, xs: ArrayRef, ys: ArrayRef) -> PathBuf {
    let schema = Schema::new(vec![
        Field::new("scenario_id", DataType::Utf8, true),
        Field::new("track_id", DataType::Utf8, true),
        Field::new("probability", prob.data_type().clone(), true),
        Field::new("predicted_trajectory_x", xs.data_type().clone(), true),
        Field::new("predicted_trajectory_y", ys.data_type().clone(), true),
    ]);
    let batch = RecordBatch::try_new(
        Arc::new(schema),
        vec![
            Arc::new(StringArray::from(vec!["s", "s"])) as ArrayRef,
            Arc::new(StringArray::from(vec!["t", "t"])),
            prob,
            xs,
            ys,
        ],
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let path = dir.join(name);
    let file = std::fs::File::create(&path).unwrap_or_else(|e| panic!("{e}"));
    let mut w = parquet::arrow::ArrowWriter::try_new(file, batch.schema(), None)
        .unwrap_or_else(|e| panic!("{e}"));
    w.write(&batch).unwrap_or_else(|e| panic!("{e}"));
    w.close().unwrap_or_else(|e| panic!("{e}"));
    path
}

fn good_points() -> ArrayRef {
    points(&[vec![Some(1.0), Some(2.0)], vec![Some(1.5), Some(2.5)]])
}

fn probs(p: [f64; 2]) -> ArrayRef {
    Arc::new(Float64Array::from(p.to_vec()))
}

/// The error of reading `path`, as text, after checking it names the file.
fn read_error(path: &Path) -> String {
    match read_submission(path) {
        Ok(sub) => panic!("{} was accepted: {sub:?}", path.display()),
        Err(e) => {
            let msg = e.to_string();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("?");
            assert!(msg.contains(name), "error does not name the file: {msg}");
            msg
        }
    }
}

#[test]
fn a_well_formed_two_mode_file_reads() {
    let dir = tempdir();
    let path = write_rows(
        dir.path(),
        "good.parquet",
        probs([0.25, 0.75]),
        good_points(),
        good_points(),
    );
    let sub = ok(read_submission(&path));
    let t = &sub["s"]["t"];
    assert_eq!(t.probabilities, vec![0.75, 0.25]);
    assert_eq!(t.modes[0], vec![[1.5, 1.5], [2.5, 2.5]]);
}

/// A probability given as text is refused, not read as 0 (which changed
/// K = 1 minFDE from 5.19 to 7.27 m on real data).
#[test]
fn probabilities_given_as_text_are_refused() {
    let dir = tempdir();
    for (name, values) in [
        ("words.parquet", ["abc", "high"]),
        ("numbers_as_text.parquet", ["0.25", "0.75"]),
    ] {
        let path = write_rows(
            dir.path(),
            name,
            Arc::new(StringArray::from(values.to_vec())),
            good_points(),
            good_points(),
        );
        let msg = read_error(&path);
        assert!(
            msg.contains("`probability`") && msg.contains("Utf8"),
            "{name}: {msg}"
        );
    }
    // Coordinates given as text, likewise.
    let text_points: ArrayRef = {
        let mut b = ListBuilder::new(StringBuilder::new());
        for _ in 0..2 {
            b.values().append_value("1.0");
            b.values().append_value("north");
            b.append(true);
        }
        Arc::new(b.finish())
    };
    let path = write_rows(
        dir.path(),
        "text_x.parquet",
        probs([0.5, 0.5]),
        text_points,
        good_points(),
    );
    let msg = read_error(&path);
    assert!(msg.contains("`predicted_trajectory_x`"), "{msg}");
}

/// An empty trajectory is an error (it used to drop the agent silently,
/// counted neither in the metrics nor in `agents_missing`).
#[test]
fn empty_trajectories_are_refused() {
    let dir = tempdir();
    let empty_second = points(&[vec![Some(1.0), Some(2.0)], vec![]]);
    let path = write_rows(
        dir.path(),
        "empty.parquet",
        probs([0.5, 0.5]),
        empty_second.clone(),
        empty_second,
    );
    let msg = read_error(&path);
    assert!(
        msg.contains("`predicted_trajectory_x`") && msg.contains("row 1") && msg.contains("empty"),
        "{msg}"
    );
}

/// Each problem is reported on the column that has it.
#[test]
fn errors_name_the_column_at_fault() {
    let dir = tempdir();
    let with_inf = points(&[
        vec![Some(1.0), Some(f64::INFINITY)],
        vec![Some(1.0), Some(2.0)],
    ]);
    let path = write_rows(
        dir.path(),
        "inf_in_y.parquet",
        probs([0.5, 0.5]),
        good_points(),
        with_inf,
    );
    let msg = read_error(&path);
    assert!(
        msg.contains("`predicted_trajectory_y`, row 0") && msg.contains("point 1"),
        "{msg}"
    );
    let path = write_rows(
        dir.path(),
        "nan_in_x.parquet",
        probs([0.5, 0.5]),
        points(&[vec![Some(1.0), Some(2.0)], vec![Some(f64::NAN), Some(2.0)]]),
        good_points(),
    );
    let msg = read_error(&path);
    assert!(
        msg.contains("`predicted_trajectory_x`, row 1") && msg.contains("point 0"),
        "{msg}"
    );

    let with_null = points(&[vec![Some(1.0), None], vec![Some(1.0), Some(2.0)]]);
    let path = write_rows(
        dir.path(),
        "null_in_x.parquet",
        probs([0.5, 0.5]),
        with_null.clone(),
        good_points(),
    );
    let msg = read_error(&path);
    assert!(
        msg.contains("`predicted_trajectory_x`, row 0") && msg.contains("null"),
        "{msg}"
    );
    let path = write_rows(
        dir.path(),
        "null_in_y.parquet",
        probs([0.5, 0.5]),
        good_points(),
        with_null,
    );
    let msg = read_error(&path);
    assert!(msg.contains("`predicted_trajectory_y`, row 0"), "{msg}");

    let short_y = points(&[vec![Some(1.0), Some(2.0)], vec![Some(1.0)]]);
    let path = write_rows(
        dir.path(),
        "short_y.parquet",
        probs([0.5, 0.5]),
        good_points(),
        short_y,
    );
    let msg = read_error(&path);
    assert!(
        msg.contains("`predicted_trajectory_y`, row 1") && msg.contains("1 points"),
        "{msg}"
    );
}

/// Probabilities lie in [0, 1] and sum to 1 per track, as the `av2`
/// package's submission check requires.
#[test]
fn probabilities_must_sum_to_one_per_track() {
    let dir = tempdir();
    let path = write_rows(
        dir.path(),
        "sum.parquet",
        probs([0.5, 0.4]),
        good_points(),
        good_points(),
    );
    let msg = read_error(&path);
    assert!(
        msg.contains("`probability`")
            && msg.contains("scenario s")
            && msg.contains("track t")
            && msg.contains("0.9"),
        "{msg}"
    );
    let path = write_rows(
        dir.path(),
        "above_one.parquet",
        probs([1.5, -0.5]),
        good_points(),
        good_points(),
    );
    let msg = read_error(&path);
    assert!(
        msg.contains("`probability`, row 0") && msg.contains("1.5"),
        "{msg}"
    );
    // Within numpy.isclose's tolerance of 1: accepted.
    let path = write_rows(
        dir.path(),
        "close.parquet",
        probs([0.5, 0.5 + 5e-6]),
        good_points(),
        good_points(),
    );
    assert!(read_submission(&path).is_ok());
}

/// A trajectory shorter than the scored horizon is an error naming the file,
/// column, scenario and track; one at least as long passes.
#[test]
fn trajectories_shorter_than_the_horizon_are_refused() {
    let dir = tempdir();
    let path = write_rows(
        dir.path(),
        "two_points.parquet",
        probs([0.5, 0.5]),
        good_points(),
        good_points(),
    );
    let sub = ok(read_submission(&path));
    let pred = &sub["s"]["t"];
    assert!(check_trajectory_horizon(&path, "s", pred, 2).is_ok());
    assert!(check_trajectory_horizon(&path, "s", pred, 1).is_ok());
    match check_trajectory_horizon(&path, "s", pred, 3) {
        Err(e @ DatasetError::SubmissionTrack { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains("two_points.parquet")
                    && msg.contains("`predicted_trajectory_x`")
                    && msg.contains("scenario s")
                    && msg.contains("track t")
                    && msg.contains("2 points")
                    && msg.contains("3 steps"),
                "{msg}"
            );
        }
        other => panic!("{other:?}"),
    }
}
