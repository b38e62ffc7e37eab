//! An injected behaviour ends up in the recording: `destine run --behaviours`
//! against a real sumo, the `.rrd` read back, and the summary's
//! `by_behaviour` and `recovery` entries.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::process::Command;

use destine_sim::rrd_read::read_recording;
use serde_json::Value;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn sudden_stop_is_in_the_events_the_summary_and_the_recovery() {
    let dir = tempfile::tempdir().unwrap();
    let schedule = dir.path().join("stop.toml");
    std::fs::write(
        &schedule,
        "[[behaviours]]\n\
         kind = \"sudden_stop\"\n\
         start_s = 30\n\
         share = 0.2\n\
         max = 3\n\
         seed = 1\n\
         decel_mps2 = 7.0\n\
         hold_s = 5.0\n",
    )
    .unwrap();
    let rec = dir.path().join("run.rrd");
    let summary = dir.path().join("summary.json");
    let out = Command::new(env!("CARGO_BIN_EXE_destine"))
        .current_dir(root())
        .arg("run")
        .arg("scenarios/grid4/scenario.toml")
        .args([
            "--predictor",
            "cv",
            "--duration-s",
            "60",
            "--warmup-s",
            "10",
        ])
        .arg("--behaviours")
        .arg(&schedule)
        .arg("--record")
        .arg(&rec)
        .arg("--summary")
        .arg(&summary)
        .output()
        .expect("running destine");
    assert!(
        out.status.success(),
        "destine run failed:\nstdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );

    // The events log of the recording has the injection, with its
    // parameters, at the scheduled time.
    let contents = read_recording(&rec).unwrap();
    assert!(!contents.truncated);
    let stops: Vec<_> = contents
        .events
        .iter()
        .filter(|r| r.text.contains("sudden_stop: braking from"))
        .collect();
    assert!(
        !stops.is_empty() && stops.len() <= 3,
        "sudden_stop events: {:?}",
        contents.events.iter().map(|r| &r.text).collect::<Vec<_>>()
    );
    for r in &stops {
        assert!(r.text.contains("at 7 m/s2, holding 5 s"), "{}", r.text);
        let t = r.sim_time_s.expect("events carry sim_time");
        assert!((t - 30.0).abs() < 0.15, "injected at {t} s");
    }
    assert!(contents
        .events
        .iter()
        .any(|r| r.text.contains("sudden_stop: ended, control back to SUMO")));

    // The summary scores it apart from `none`, with its recovery latency.
    let s: Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let by = s["by_behaviour"].as_object().expect("by_behaviour");
    for b in ["sudden_stop", "none"] {
        assert!(
            by.contains_key(b),
            "by_behaviour lacks {b}: {:?}",
            by.keys()
        );
        assert!(
            by[b]["k6"]["count"].as_u64().unwrap() > 0,
            "{b}: nothing scored"
        );
    }
    let rec_stats = &s["recovery"]["sudden_stop"];
    assert!(rec_stats.is_object(), "no recovery.sudden_stop in {s}");
    assert_eq!(rec_stats["injections"].as_u64(), Some(stops.len() as u64));
    // The recording's own summary says the same.
    let inner: Value = serde_json::from_str(contents.summary_json.as_deref().unwrap()).unwrap();
    assert!(inner["by_behaviour"].get("sudden_stop").is_some());
}
