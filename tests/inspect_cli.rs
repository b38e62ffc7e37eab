//! `destine inspect` through the binary: a file with nothing to review
//! (empty, not an rrd, no step) fails with a message naming the file; a
//! recording with steps succeeds.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Command, Output};

use destine_predictor::{AgentKind, AgentState};
use destine_sim::record::Recorder;

fn inspect(path: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_destine"))
        .arg("inspect")
        .arg(path)
        .output()
        .unwrap()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A recording of `steps` steps of one agent (no steps: static data only).
fn write_recording(path: &Path, steps: u64) {
    let rec = Recorder::create(path, "inspect cli test").unwrap();
    rec.log_json_static("run", r#"{"scenario":"unit","seed":1,"predictor":"cv"}"#)
        .unwrap();
    rec.log_map(&[vec![[0.0, 0.0], [100.0, 0.0]]], &[]).unwrap();
    for step in 1..=steps {
        let t_s = step as f64 * 0.1;
        rec.set_step(step, t_s).unwrap();
        let state = AgentState {
            x_m: t_s * 10.0,
            y_m: 0.0,
            heading_rad: 0.0,
            speed_mps: 10.0,
            valid: true,
        };
        rec.log_agent("car0", AgentKind::Passenger, &state, 4.5, 1.8)
            .unwrap();
    }
    rec.flush().unwrap();
}

#[test]
fn inspect_fails_on_files_without_steps() {
    let dir = tempfile::tempdir().unwrap();

    let good = dir.path().join("good.rrd");
    write_recording(&good, 5);
    let out = inspect(&good);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(String::from_utf8_lossy(&out.stdout).contains("5 steps"));

    let empty = dir.path().join("empty.rrd");
    std::fs::write(&empty, b"").unwrap();
    let out = inspect(&empty);
    assert!(!out.status.success(), "empty file accepted");
    let err = stderr(&out);
    assert!(err.contains("empty.rrd") && err.contains("empty"), "{err}");

    let bytes = std::fs::read(&good).unwrap();
    let head = dir.path().join("head100.rrd");
    std::fs::write(&head, &bytes[..100]).unwrap();
    let out = inspect(&head);
    assert!(!out.status.success(), "100-byte prefix accepted");
    let err = stderr(&out);
    assert!(
        err.contains("head100.rrd")
            && (err.contains("no steps") || err.contains("not a rerun recording")),
        "{err}"
    );

    let text = dir.path().join("notes.rrd");
    std::fs::write(&text, b"not a recording\n".repeat(10)).unwrap();
    let out = inspect(&text);
    assert!(!out.status.success(), "text file accepted");
    let err = stderr(&out);
    assert!(
        err.contains("notes.rrd") && err.contains("not a rerun recording"),
        "{err}"
    );

    let no_steps = dir.path().join("no_steps.rrd");
    write_recording(&no_steps, 0);
    let out = inspect(&no_steps);
    assert!(!out.status.success(), "recording without steps accepted");
    let err = stderr(&out);
    assert!(
        err.contains("no_steps.rrd") && err.contains("no steps"),
        "{err}"
    );
}
