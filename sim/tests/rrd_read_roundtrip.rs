//! Round trip of a recording through `record::Recorder` and `rrd_read`:
//! every entity kind comes back; a truncated file reads as far as it is
//! whole, never panics; `inspect` recomputes the summary exactly.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use destine_predictor::metrics::{MetricsAccumulator, MetricsSummary};
use destine_predictor::{AgentKind, AgentPrediction, AgentState, T_PRED};
use destine_sim::driver::ScoreRow;
use destine_sim::record::Recorder;
use destine_sim::rrd_read::{self, RrdReadError};

const STEPS: u64 = 45;
const DT: f64 = 0.1;
const AGENTS: [&str; 3] = ["a0", "a1", "car.7"];
const MADE_STEPS: [u64; 4] = [2, 5, 8, 12];

/// What the test recording holds, to compare with what is read back.
struct Written {
    path: PathBuf,
    run_json: String,
    summary_json: String,
    scores: Vec<ScoreRow>,
    events: Vec<(String, String, f64)>,
    overall: MetricsSummary,
    by_behaviour: BTreeMap<String, MetricsSummary>,
    lanes: Vec<Vec<[f64; 2]>>,
}

fn lane_y(agent: usize) -> f64 {
    agent as f64 * 3.5
}

fn speed(agent: usize) -> f64 {
    8.0 + 2.0 * agent as f64
}

fn state(agent: usize, step: u64) -> AgentState {
    let t = step as f64 * DT;
    AgentState {
        x_m: speed(agent) * t,
        y_m: lane_y(agent) + 0.2 * (t * 0.7).sin(),
        heading_rad: 0.0,
        speed_mps: speed(agent),
        valid: true,
    }
}

fn prediction(agent: usize, made: u64) -> AgentPrediction {
    let s0 = state(agent, made);
    let probs = [0.3, 0.25, 0.2, 0.1, 0.1, 0.05];
    let modes: Vec<Vec<[f64; 2]>> = (0..6)
        .map(|k| {
            let v = speed(agent) * (0.6 + 0.15 * k as f64);
            let lat = (k as f64 - 2.5) * 0.4 * if agent == 1 { 3.0 } else { 1.0 };
            (1..=T_PRED)
                .map(|t| {
                    let dt = t as f64 * DT;
                    [s0.x_m + v * dt, s0.y_m + lat * dt / 3.0]
                })
                .collect()
        })
        .collect();
    let goals = modes.iter().filter_map(|m| m.last().copied()).collect();
    AgentPrediction {
        id: AGENTS[agent].to_owned(),
        modes,
        scales_m: Vec::new(),
        probabilities: probs.to_vec(),
        goals,
        waypoints: Vec::new(),
    }
}

/// Truth of a prediction made at `made`; agent 2 leaves after step 30, so
/// its late truth is masked (undefined metrics, `null` in JSON).
fn truth(agent: usize, made: u64) -> Vec<AgentState> {
    (made + 1..=made + T_PRED as u64)
        .map(|s| {
            if agent == 2 && s > 30 {
                AgentState::INVALID
            } else {
                state(agent, s)
            }
        })
        .collect()
}

fn drivable(xy: [f64; 2]) -> bool {
    xy[1] > -2.0 && xy[1] < 9.0
}

/// Writes the test recording. `finish`: log a summary and close properly;
/// otherwise the recorder is flushed and leaked, as if the process was killed.
fn write_recording(dir: &Path, name: &str, finish: bool, tamper_summary: bool) -> Written {
    let path = dir.join(name);
    let rec = Recorder::create(&path, "rrd_read test").unwrap();
    let run_json = r#"{"scenario":"unit","seed":7,"predictor":"cv"}"#.to_owned();
    rec.log_json_static("run", &run_json).unwrap();
    let lanes: Vec<Vec<[f64; 2]>> = (0..3)
        .map(|a| vec![[-10.0, lane_y(a)], [0.0, lane_y(a)], [200.0, lane_y(a)]])
        .collect();
    let drivable_outline = vec![vec![
        [-10.0, -2.0],
        [200.0, -2.0],
        [200.0, 9.0],
        [-10.0, 9.0],
    ]];
    rec.log_map(&lanes, &drivable_outline).unwrap();

    let mut overall = MetricsAccumulator::new();
    let mut by_behaviour: BTreeMap<String, MetricsAccumulator> = BTreeMap::new();
    let mut pending: Vec<(usize, u64, AgentPrediction, String)> = Vec::new();
    let mut scores = Vec::new();
    let mut events = Vec::new();
    let d: &dyn destine_predictor::metrics::DrivableArea = &drivable;
    for step in 1..=STEPS {
        let t = step as f64 * DT;
        rec.set_step(step, t).unwrap();
        for (a, id) in AGENTS.iter().enumerate() {
            if a == 2 && step > 30 {
                continue;
            }
            rec.log_agent(id, AgentKind::Passenger, &state(a, step), 4.5, 1.8)
                .unwrap();
        }
        if step == 5 || step == 20 {
            let (text, level) = if step == 5 {
                ("a1: behaviour swerve starts", "WARN")
            } else {
                ("a1: behaviour swerve ends", "INFO")
            };
            rec.log_event(text, level).unwrap();
            events.push((text.to_owned(), level.to_owned(), t));
        }
        if MADE_STEPS.contains(&step) {
            let preds: Vec<AgentPrediction> =
                (0..AGENTS.len()).map(|a| prediction(a, step)).collect();
            rec.log_predictions(&preds).unwrap();
            for (a, pred) in preds.into_iter().enumerate() {
                let behaviour = if a == 1 && (5..20).contains(&step) {
                    "swerve"
                } else {
                    "none"
                };
                pending.push((a, step, pred, behaviour.to_owned()));
            }
        }
        let mut matured = false;
        for (a, made, pred, behaviour) in &pending {
            if made + T_PRED as u64 != step {
                continue;
            }
            let truth = truth(*a, *made);
            let (k1, k6) = overall.add_agent_states(pred, &truth, Some(d));
            let diversity_m = destine_predictor::metrics::prediction_diversity(pred);
            overall.diversity_m.add(diversity_m);
            let tagged = by_behaviour.entry(behaviour.clone()).or_default();
            tagged.add_scores(&k1, &k6);
            tagged.diversity_m.add(diversity_m);
            let row = ScoreRow {
                agent: pred.id.clone(),
                made_step: *made,
                made_time_s: *made as f64 * DT,
                matured_step: step,
                matured_time_s: t,
                behaviour: behaviour.clone(),
                k1,
                k6,
                diversity_m,
            };
            rec.log_score(row.clone()).unwrap();
            // Read back from the `sim_time` timeline: whole nanoseconds.
            scores.push(ScoreRow {
                matured_time_s: (t * 1e9).round() / 1e9,
                ..row
            });
            matured = true;
        }
        if matured {
            rec.log_metrics(&overall.summary()).unwrap();
        }
    }
    let by_behaviour: BTreeMap<String, MetricsSummary> = by_behaviour
        .into_iter()
        .map(|(k, v)| (k, v.summary()))
        .collect();
    // The summary as `run` writes it (DESIGN.md's keys).
    let mut metrics = overall.summary();
    let mut scored = scores.len();
    if tamper_summary {
        metrics.k6.min_fde_m = metrics.k6.min_fde_m.map(|v| v + 0.5);
        scored += 1;
    }
    let summary = serde_json::json!({
        "scenario": "unit",
        "seed": 7,
        "predictor": "cv",
        "complete": true,
        "steps": STEPS,
        "sim_time_s": STEPS as f64 * DT,
        "wall_s": 1.25,
        "agents_seen": AGENTS.len(),
        "scored": scored,
        "metrics": metrics,
        "by_behaviour": &by_behaviour,
    });
    let summary_json = serde_json::to_string_pretty(&summary).unwrap();
    if finish {
        rec.log_json_static("summary", &summary_json).unwrap();
        rec.flush().unwrap();
        drop(rec);
    } else {
        rec.flush().unwrap();
        std::mem::forget(rec);
    }
    Written {
        path,
        run_json,
        summary_json,
        scores,
        events,
        overall: overall.summary(),
        by_behaviour,
        lanes,
    }
}

#[test]
fn every_entity_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let w = write_recording(dir.path(), "full.rrd", true, false);
    let c = rrd_read::read_recording(&w.path).unwrap();
    assert!(!c.truncated, "{:?}", c.stream);
    assert!(c.stream.footer);
    assert_eq!(c.stream.bytes_decoded, c.stream.file_bytes);

    for e in [
        "run",
        "summary",
        "map/lanes",
        "map/drivable",
        "agents",
        "predictions/modes",
        "predictions/goals",
        "scores",
        "events",
        "metrics/k1/min_fde_m",
        "metrics/k6/min_ade_m",
        "metrics/k6/miss_rate",
    ] {
        assert!(
            c.entities.contains_key(e),
            "missing {e}: {:?}",
            c.entities.keys()
        );
    }
    let modes = &c.entities["predictions/modes"];
    assert!(modes.archetypes.contains("LineStrips2D"), "{modes:?}");
    assert!(modes.components.contains("LineStrips2D:strips"));
    assert!(modes.components.contains("LineStrips2D:colors"));
    assert!(c.entities["predictions/goals"]
        .components
        .contains("Points2D:positions"));
    let scores = &c.entities["scores"];
    assert!(scores.archetypes.contains("destine.Score"), "{scores:?}");
    assert!(!scores.archetypes.contains("TextLog"));
    assert!(scores.components.contains("destine.Score:values"));
    // One row per step with agents, not one per agent.
    assert_eq!(
        c.entities["agents"].rows,
        STEPS as usize + 2,
        "two static style rows, then one row a step"
    );
    assert!(c.entities["run"].is_static);
    assert!(c.entities["map/lanes"].is_static);
    assert!(c.entities["metrics/k6/min_fde_m"]
        .archetypes
        .contains("Scalars"));
    assert_eq!(
        c.agents.iter().cloned().collect::<Vec<_>>(),
        vec!["a0", "a1", "car.7"]
    );

    let steps = c.step_range.unwrap();
    assert_eq!((steps.min, steps.max), (1, STEPS as i64));
    let t = c.sim_time_range_s.unwrap();
    assert!((t.min - DT).abs() < 1e-9 && (t.max - STEPS as f64 * DT).abs() < 1e-9);

    assert_eq!(c.run_json.as_deref(), Some(w.run_json.as_str()));
    assert_eq!(c.summary_json.as_deref(), Some(w.summary_json.as_str()));

    let json = |rows: &[ScoreRow]| -> Vec<String> {
        rows.iter()
            .map(|r| serde_json::to_string(r).unwrap())
            .collect()
    };
    assert_eq!(json(&c.scores), json(&w.scores));
    assert!(c.unreadable_scores.is_empty());

    assert_eq!(c.events.len(), w.events.len());
    for (r, (text, level, t)) in c.events.iter().zip(&w.events) {
        assert_eq!(&r.text, text);
        assert_eq!(r.level.as_deref(), Some(level.as_str()));
        assert!((r.sim_time_s.unwrap() - t).abs() < 1e-9);
    }

    let last = |k: &str| c.metrics_last[k].value;
    assert_eq!(
        last("metrics/k6/min_fde_m"),
        w.overall.k6.min_fde_m.unwrap()
    );
    assert_eq!(
        last("metrics/k1/min_ade_m"),
        w.overall.k1.min_ade_m.unwrap()
    );
    assert_eq!(
        last("metrics/k6/miss_rate"),
        w.overall.k6.miss_rate.unwrap()
    );
    assert_eq!(c.metrics_last["metrics/k6/min_fde_m"].step, Some(42));

    let lanes_f32: Vec<Vec<[f32; 2]>> = w
        .lanes
        .iter()
        .map(|l| l.iter().map(|p| [p[0] as f32, p[1] as f32]).collect())
        .collect();
    assert_eq!(c.map_lanes, lanes_f32);
    assert_eq!(c.map_drivable.len(), 1);
    assert_eq!(c.map_drivable[0].len(), 5, "closed outline");
}

#[test]
fn inspect_recomputes_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let w = write_recording(dir.path(), "full.rrd", true, false);
    let r = rrd_read::inspect(&w.path).unwrap();
    assert_eq!(r.scenario.as_deref(), Some("unit"));
    assert_eq!(r.seed, Some(7));
    assert_eq!(r.predictor.as_deref(), Some("cv"));
    assert!(r.complete && !r.truncated);
    assert_eq!(r.steps, STEPS);
    assert!((r.sim_time_s - STEPS as f64 * DT).abs() < 1e-9);
    assert_eq!(r.wall_s, Some(1.25));
    assert_eq!(r.agents_seen, 3);
    assert_eq!(r.scored, w.scores.len());
    assert_eq!(r.unreadable_scores, 0);
    assert_eq!(r.metrics, w.overall);
    assert_eq!(r.by_behaviour, w.by_behaviour);
    assert_eq!(
        r.by_behaviour.keys().cloned().collect::<Vec<_>>(),
        vec!["none", "swerve"]
    );
    assert_eq!(r.summary_check.matches, Some(true), "{:?}", r.summary_check);
    assert!(r.metrics.k1.min_de_3s_m.is_some());
    assert!(r.metrics.k6.hor_pct.is_some());

    assert_eq!(r.worst.len(), 10);
    for pair in r.worst.windows(2) {
        assert!(pair[0].k6_min_fde_m >= pair[1].k6_min_fde_m);
    }
    let w0 = &r.worst[0];
    assert_eq!(w0.matured_step, Some(w0.made_step as i64 + T_PRED as i64));
    assert!((w0.made_time_s - w0.made_step as f64 * DT).abs() < 1e-9);

    for (kind, count) in [
        ("run", 1),
        ("summary", 1),
        ("map/lanes", 1),
        ("map/drivable", 1),
        ("agents", 1),
        ("predictions/modes", 1),
        ("predictions/goals", 1),
        ("scores", 1),
        ("events", 1),
        ("metrics/k6/min_fde_m", 1),
    ] {
        assert_eq!(r.entities.get(kind).map(|g| g.count), Some(count), "{kind}");
    }
    assert!(r.entities["predictions/modes"]
        .components
        .contains("LineStrips2D:strips"));
    assert_eq!(
        r.metrics_last["metrics/k6/min_fde_m"],
        w.overall.k6.min_fde_m.unwrap()
    );

    assert_eq!(r.events.len(), 2);
    assert_eq!(r.events[0].level, "WARN");
    assert!((r.events[0].sim_time_s.unwrap() - 0.5).abs() < 1e-9);

    // --json's shape: the summary keys of DESIGN.md, plus worst and events.
    let v = serde_json::to_value(&r).unwrap();
    for key in [
        "scenario",
        "seed",
        "predictor",
        "complete",
        "steps",
        "sim_time_s",
        "wall_s",
        "agents_seen",
        "scored",
        "metrics",
        "by_behaviour",
        "worst",
        "events",
    ] {
        assert!(v.get(key).is_some(), "{key}");
    }
    for k in ["k1", "k6"] {
        for m in [
            "min_ade_m",
            "min_fde_m",
            "miss_rate",
            "brier_min_fde_m",
            "min_de_1s_m",
            "min_de_2s_m",
            "min_de_3s_m",
            "hor_pct",
            "sor_pct",
        ] {
            assert!(v["metrics"][k].get(m).is_some(), "metrics.{k}.{m}");
            assert!(v["by_behaviour"]["none"][k].get(m).is_some());
        }
    }
}

#[test]
fn a_summary_that_disagrees_is_flagged() {
    let dir = tempfile::tempdir().unwrap();
    let w = write_recording(dir.path(), "tampered.rrd", true, true);
    let r = rrd_read::inspect(&w.path).unwrap();
    assert_eq!(r.summary_check.matches, Some(false));
    let m = r.summary_check.mismatches.join("\n");
    assert!(m.contains("metrics.k6.min_fde_m"), "{m}");
    assert!(m.contains("scored"), "{m}");
    assert_eq!(r.metrics, w.overall, "recomputed, not copied");
}

#[test]
fn a_killed_run_reads_back_as_truncated() {
    let dir = tempfile::tempdir().unwrap();
    let w = write_recording(dir.path(), "killed.rrd", false, false);
    let c = rrd_read::read_recording(&w.path).unwrap();
    assert!(c.truncated);
    assert!(c.summary_json.is_none());
    assert_eq!(c.scores.len(), w.scores.len(), "all that was flushed");
    let r = rrd_read::inspect_contents(&c);
    assert!(!r.complete && r.truncated);
    assert_eq!(r.summary_check.matches, None);
    assert_eq!(r.metrics, w.overall);
}

#[test]
fn truncated_files_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let w = write_recording(dir.path(), "full.rrd", true, false);
    let bytes = std::fs::read(&w.path).unwrap();
    let len = bytes.len();
    let mut cuts: Vec<usize> = vec![0, 1, 3, 4, 8, 12, 16, 17, 40, 100, 333, len - 1, len - 7];
    cuts.extend((1..40).map(|i| len * i / 40));
    cuts.sort_unstable();
    cuts.dedup();
    let mut last_scores = 0;
    for cut in cuts {
        let p = dir.path().join(format!("cut_{cut}.rrd"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let c = match rrd_read::read_recording(&p) {
            Ok(c) => c,
            Err(e) => panic!("cut at {cut} of {len}: {e}"),
        };
        assert!(c.truncated, "cut at {cut} of {len}");
        assert!(c.scores.len() >= last_scores, "cut at {cut}");
        last_scores = c.scores.len();
        assert!(c.scores.len() <= w.scores.len());
        for (r, s) in c.scores.iter().zip(&w.scores) {
            assert_eq!(
                serde_json::to_string(r).unwrap(),
                serde_json::to_string(s).unwrap(),
                "whole rows only, in order (cut at {cut})"
            );
        }
        let r = rrd_read::inspect_contents(&c);
        assert!(!r.complete);
        assert_eq!(r.scored, c.scores.len());
        assert_eq!(r.unreadable_scores, 0);
    }
    assert!(last_scores > 0, "late cuts keep the scores");
}

#[test]
fn errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.rrd");
    let e = rrd_read::read_recording(&missing).unwrap_err();
    assert!(matches!(e, RrdReadError::Io { .. }));
    assert!(e.to_string().contains("missing.rrd"), "{e}");

    let garbage = dir.path().join("garbage.rrd");
    std::fs::write(
        &garbage,
        b"this is not an rrd file at all, just text\n".repeat(20),
    )
    .unwrap();
    let e = rrd_read::read_recording(&garbage).unwrap_err();
    assert!(matches!(e, RrdReadError::NotRrd { .. }), "{e}");
    assert!(e.to_string().contains("garbage.rrd"), "{e}");
}

#[test]
fn worst_cases_render_to_png() {
    let dir = tempfile::tempdir().unwrap();
    let w = write_recording(dir.path(), "full.rrd", true, false);
    let c = rrd_read::read_recording(&w.path).unwrap();
    let r = rrd_read::inspect_contents(&c);
    let geometry = rrd_read::read_case_geometry(&w.path, &r.worst).unwrap();
    assert_eq!(geometry.len(), r.worst.len());
    for (case, g) in r.worst.iter().zip(&geometry) {
        assert_eq!(g.modes.len(), 6, "{case:?}");
        assert!(g.modes.iter().all(|m| m.len() == T_PRED));
        assert_eq!(g.mode_alpha.len(), 6);
        assert!(g.mode_alpha[0] > g.mode_alpha[5], "opacity by probability");
        assert_eq!(g.goals.len(), 6);
        assert_eq!(g.footprint.len(), 5);
        // Box centres of the observation window (the boxes start at step 1).
        assert_eq!(g.history.len(), 20.min(case.made_step as usize));
        let a = AGENTS.iter().position(|id| *id == case.agent).unwrap();
        let last = g.history[g.history.len() - 1];
        assert!((last[0] as f64 - state(a, case.made_step).x_m).abs() < 1e-3);
        assert!(!g.realized.is_empty());
        let s = state(a, case.made_step + 1);
        let first = g.realized[0];
        assert!(
            (first[0] as f64 - s.x_m).abs() < 1e-3,
            "realized starts after made"
        );
    }
    let out = dir.path().join("png");
    let files = rrd_read::render_worst_pngs(&c, &r, &out).unwrap();
    assert_eq!(files.len(), r.worst.len());
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", f.display());
    }
    if let Ok(keep) = std::env::var("RRD_READ_KEEP_PNG") {
        std::fs::copy(&files[0], keep).unwrap();
    }
}

/// A file with no step cannot be reviewed: an empty file, the first 100
/// bytes of a recording, a recording of the static run data only. Each error
/// names the file and says what is wrong; the whole recording reviews.
#[test]
fn files_without_steps_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let w = write_recording(dir.path(), "full.rrd", true, false);
    let r = rrd_read::inspect(&w.path).unwrap();
    assert_eq!(r.steps, STEPS);

    let empty = dir.path().join("empty.rrd");
    std::fs::write(&empty, b"").unwrap();
    match rrd_read::inspect(&empty) {
        Err(e @ RrdReadError::Empty { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains("empty.rrd") && msg.contains("empty"), "{msg}");
        }
        other => panic!("empty file: {other:?}"),
    }

    let bytes = std::fs::read(&w.path).unwrap();
    let head = dir.path().join("head100.rrd");
    std::fs::write(&head, &bytes[..100]).unwrap();
    // Read leniently it is a (truncated) prefix; reviewed, an error.
    assert!(rrd_read::read_recording(&head).unwrap().truncated);
    match rrd_read::inspect(&head) {
        Err(e @ (RrdReadError::NotRrd { .. } | RrdReadError::NoSteps { .. })) => {
            let msg = e.to_string();
            assert!(msg.contains("head100.rrd"), "{msg}");
            assert!(
                msg.contains("no steps") || msg.contains("not a rerun recording"),
                "{msg}"
            );
        }
        other => panic!("100-byte prefix: {other:?}"),
    }

    let static_only = dir.path().join("static_only.rrd");
    let rec = Recorder::create(&static_only, "no steps").unwrap();
    rec.log_json_static("run", r#"{"scenario":"unit"}"#)
        .unwrap();
    rec.log_map(&[vec![[0.0, 0.0], [10.0, 0.0]]], &[]).unwrap();
    rec.flush().unwrap();
    drop(rec);
    match rrd_read::inspect(&static_only) {
        Err(e @ RrdReadError::NoSteps { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains("static_only.rrd") && msg.contains("no steps"),
                "{msg}"
            );
        }
        other => panic!("static-only recording: {other:?}"),
    }
}
