//! What a new user and a real scenario hit first (issue #12), through the
//! `destine` binary against a real sumo: scenarios that begin at 25200 s,
//! SIGINT / SIGTERM, hangs, bad flag values checked before any work, and
//! summaries that say what predicted.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

mod common;
use common::{children_named, read_json, rerun_verify, root, scenario};

fn destine() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_destine"));
    c.current_dir(root());
    c
}

fn run(args: &[&str]) -> Output {
    destine().args(args).output().expect("running destine")
}

fn text(out: &Output) -> String {
    format!(
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Wait for `child`'s sumo, then `after` more.
fn sumo_of(child: &Child, after: Duration) -> u32 {
    let start = Instant::now();
    let pid = loop {
        if let Some(p) = children_named(child.id(), "sumo").first() {
            break *p;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "no sumo child");
        std::thread::sleep(Duration::from_millis(50));
    };
    std::thread::sleep(after);
    pid
}

/// Wait until some `.rrd` under `dir` has grown past 64 KB (a run in
/// progress, whichever backend), then `after` more.
fn recording_under(dir: &Path, after: Duration) {
    let start = Instant::now();
    loop {
        let big = std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .any(|e| {
                e.path().extension().is_some_and(|x| x == "rrd")
                    && e.metadata().is_ok_and(|m| m.len() > 64 * 1024)
            });
        if big {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no recording grew"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(after);
}

fn kill(sig: &str, pid: u32) {
    assert!(Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap()
        .success());
}

fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        !s.rsplit(')')
            .next()
            .unwrap_or("")
            .trim_start()
            .starts_with('Z')
    })
}

#[test]
fn a_scenario_that_begins_at_25200_s_runs_from_its_begin_time() {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("morning.rrd");
    let summary = dir.path().join("morning.json");
    let out = run(&[
        "run",
        &scenario("morning"),
        "--predictor",
        "cv",
        "--duration-s",
        "40",
        "--warmup-s",
        "10",
        "--record",
        rrd.to_str().unwrap(),
        "--summary",
        summary.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let s = read_json(&summary);
    assert_eq!(s["complete"], true);
    // 40 s at 0.1 s, although the configuration has no <step-length>.
    assert_eq!(s["steps"], 400);
    let end = s["sim_time_s"].as_f64().unwrap();
    assert!((end - 25240.0).abs() < 1e-6, "ends at {end}");
    assert!(s["scored"].as_u64().unwrap() > 0, "{s}");

    let rec = destine_sim::rrd_read::read_recording(&rrd).unwrap();
    let first = rec
        .scores
        .iter()
        .map(|r| r.made_time_s)
        .fold(f64::INFINITY, f64::min);
    // The warm-up counts from the begin time too.
    assert!(
        (25210.0 - 1e-6..25212.0).contains(&first),
        "first prediction at {first}"
    );

    // A configured <end> before begin + duration stops the run there.
    let cfg_dir = root().join("scenarios/morning");
    let cut = dir.path().join("cut.sumocfg");
    let cfg = std::fs::read_to_string(cfg_dir.join("morning.sumocfg"))
        .unwrap()
        .replace("<end value=\"26100\"/>", "<end value=\"25230\"/>")
        .replace(
            "../grid4/grid4.net.xml",
            cfg_dir.join("../grid4/grid4.net.xml").to_str().unwrap(),
        )
        .replace(
            "morning.rou.xml",
            cfg_dir.join("morning.rou.xml").to_str().unwrap(),
        );
    std::fs::write(&cut, cfg).unwrap();
    let summary = dir.path().join("cut.json");
    let out = run(&[
        "run",
        cut.to_str().unwrap(),
        "--predictor",
        "cv",
        "--duration-s",
        "60",
        "--warmup-s",
        "5",
        "--summary",
        summary.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(read_json(&summary)["steps"], 300);
    // ... and a warm-up past that end is refused before sumo starts.
    let out = run(&[
        "run",
        cut.to_str().unwrap(),
        "--predictor",
        "cv",
        "--duration-s",
        "60",
        "--warmup-s",
        "40",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("warm-up") && err.contains("<end> 25230"),
        "{err}"
    );
}

/// SIGTERM / SIGINT to destine mid-run: exit 143 / 130, a summary marked
/// incomplete with the signal, a recording that rerun verifies, and (over
/// TCP) sumo gone.
fn interrupted_run(backend: &str, sig: &str, name: &str, code: i32) {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("run.rrd");
    let summary = dir.path().join("run.json");
    let child = destine()
        .args([
            "run",
            &scenario("grid4"),
            // DESTINE (~6x real time here): the run is still going when the
            // signal comes; cv finishes 300 s in about 2 s.
            "--predictor",
            "destine",
            "--duration-s",
            "300",
            "--warmup-s",
            "5",
            "--record",
            rrd.to_str().unwrap(),
            "--summary",
            summary.to_str().unwrap(),
            "--backend",
            backend,
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let sumo = (backend == "traci").then(|| sumo_of(&child, Duration::from_secs(3)));
    if sumo.is_none() {
        recording_under(dir.path(), Duration::from_secs(2));
    }
    kill(sig, child.id());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(code), "{stderr}");
    assert!(
        stderr.contains(&format!("interrupted by {name}")),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    let s = read_json(&summary);
    assert_eq!(s["complete"], false);
    assert_eq!(s["error"], format!("interrupted by {name}"));
    let steps = s["steps"].as_u64().unwrap();
    assert!(steps > 10 && steps < 3000, "steps {steps}");
    assert!(s["scored"].as_u64().unwrap() > 0);
    rerun_verify(&rrd);
    let report = destine_sim::rrd_read::inspect(&rrd).unwrap();
    assert!(!report.complete);
    if let Some(sumo) = sumo {
        assert!(!alive(sumo), "sumo {sumo} still runs after destine exited");
    }
}

#[test]
fn sigterm_keeps_the_run_libsumo() {
    interrupted_run("libsumo", "-TERM", "SIGTERM", 143);
}

#[test]
fn sigint_keeps_the_run_traci() {
    interrupted_run("traci", "-INT", "SIGINT", 130);
}

#[test]
fn a_hung_sumo_is_named_once_and_a_killed_one_without_an_empty_log_tail() {
    let dir = tempfile::tempdir().unwrap();
    let summary = dir.path().join("hang.json");
    let child = destine()
        .args([
            "run",
            &scenario("grid4"),
            "--predictor",
            "destine",
            "--duration-s",
            "300",
            "--sumo-timeout-s",
            "2",
            "--backend",
            "traci",
            "--summary",
            summary.to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let sumo = sumo_of(&child, Duration::from_secs(2));
    kill("-STOP", sumo);
    let out = child.wait_with_output().unwrap();
    // It is killed on drop; make sure a stopped one goes too.
    let _ = Command::new("kill")
        .args(["-9", &sumo.to_string()])
        .stderr(Stdio::null())
        .status();
    assert!(!out.status.success());
    let s = read_json(&summary);
    assert_eq!(s["complete"], false);
    let error = s["error"].as_str().unwrap();
    assert_eq!(error.matches("no answer from SUMO").count(), 1, "{error}");

    // kill -9: the message ends in what the log holds, not an empty list.
    let child = destine()
        .args([
            "run",
            &scenario("grid4"),
            "--predictor",
            "destine",
            "--duration-s",
            "300",
            "--backend",
            "traci",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let sumo = sumo_of(&child, Duration::from_secs(2));
    kill("-9", sumo);
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("signal 9"), "{stderr}");
    assert!(
        !stderr.trim_end().ends_with(':'),
        "ends in an empty list of log lines: {stderr}"
    );
}

/// `args` fail before anything runs, naming `needle`.
fn refused(args: &[&str], needle: &str) {
    let out = run(args);
    assert!(!out.status.success(), "accepted: {args:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(needle), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bad_flag_values_are_refused_before_the_work() {
    let grid4 = scenario("grid4");
    for v in ["0", "-5", "nan", "inf"] {
        refused(&["run", &grid4, "--duration-s", v], "--duration-s");
    }
    for v in ["-1", "NaN"] {
        refused(&["run", &grid4, "--warmup-s", v], "--warmup-s");
    }
    refused(&["run", &grid4, "--predict-every", "0"], "--predict-every");
    let smoke = root().join("scenarios/suites/smoke.toml");
    let smoke = smoke.to_str().unwrap();
    refused(&["suite", smoke, "--jobs", "0"], "--jobs");
    refused(&["suite", smoke, "--predict-every", "0"], "--predict-every");
    // grid4 warms up for 90 s.
    refused(&["run", &grid4, "--duration-s", "30"], "warm-up (90 s)");
    let weights = root().join("predictor/weights/destine_cpu.safetensors");
    refused(
        &[
            "run",
            &grid4,
            "--predictor",
            "cv",
            "--weights",
            weights.to_str().unwrap(),
        ],
        "--weights",
    );
    refused(
        &[
            "suite",
            smoke,
            "--predictor",
            "cv,physics6",
            "--weights",
            weights.to_str().unwrap(),
        ],
        "--weights",
    );

    // An unwritable --summary fails at the start: nothing is recorded.
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("never.rrd");
    refused(
        &[
            "run",
            &grid4,
            "--predictor",
            "cv",
            "--record",
            rrd.to_str().unwrap(),
            "--summary",
            "/dev/null/summary.json",
        ],
        "/dev/null",
    );
    assert!(
        !rrd.exists(),
        "the run started although --summary was unwritable"
    );
}

fn sha256_of(path: &Path) -> String {
    let out = Command::new("sha256sum").arg(path).output().unwrap();
    assert!(out.status.success());
    String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .next()
        .unwrap()
        .to_string()
}

#[test]
fn summaries_and_recordings_say_what_predicted() {
    let dir = tempfile::tempdir().unwrap();
    let weights = root().join("predictor/weights/destine_cpu2pw.safetensors");
    let rrd = dir.path().join("d.rrd");
    let summary = dir.path().join("d.json");
    let args = |rrd: &Path, summary: &Path| {
        vec![
            "run".to_string(),
            scenario("grid4"),
            "--duration-s".into(),
            "95".into(),
            "--record".into(),
            rrd.display().to_string(),
            "--summary".into(),
            summary.display().to_string(),
        ]
    };
    let out = destine().args(args(&rrd, &summary)).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let info = &read_json(&summary)["predictor_info"];
    assert_eq!(info["name"], "destine");
    assert_eq!(info["trained"], true);
    assert_eq!(info["preset"], "cpu2");
    assert_eq!(info["weights_sha256"], sha256_of(&weights).as_str());
    assert!(info["weights"]
        .as_str()
        .unwrap()
        .ends_with("destine_cpu2pw.safetensors"));
    assert_eq!(info["pedestrian_neighbor_radius_m"], 10.0);
    assert_eq!(info["pedestrian_neighbors_on_roadway"], true);
    assert!(info["parameters"].as_u64().unwrap() > 10_000, "{info}");
    let rec = destine_sim::rrd_read::read_recording(&rrd).unwrap();
    let run_info: Value = serde_json::from_str(rec.run_json.as_deref().unwrap()).unwrap();
    assert_eq!(&run_info["predictor_info"], info);

    // Without weights DESTINE is refused, unless allowed, and then marked.
    let missing = dir.path().join("none.safetensors");
    let out = destine()
        .args(args(&rrd, &summary))
        .env("DESTINE_WEIGHTS", &missing)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--allow-untrained"),
        "{}",
        text(&out)
    );
    let out = destine()
        .args(args(&rrd, &summary))
        .arg("--allow-untrained")
        .env("DESTINE_WEIGHTS", &missing)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let s = read_json(&summary);
    assert_eq!(s["predictor"], "destine:untrained");
    assert_eq!(s["predictor_info"]["trained"], false);
    assert!(s["predictor_info"].get("weights_sha256").is_none());
    let rec = destine_sim::rrd_read::read_recording(&rrd).unwrap();
    assert!(
        rec.events.iter().any(|e| e.text.contains("UNTRAINED")),
        "the recording's events say it"
    );
}

/// A suite of three grid4 runs (seeds 1-3) of `duration_s`, 5 s warm-up.
fn three_grid4_runs(dir: &Path, duration_s: u32) -> std::path::PathBuf {
    let suite = dir.join("three.toml");
    std::fs::write(
        &suite,
        format!(
            "name = \"three\"\nduration_s = {duration_s}\nwarmup_s = 5\n[[run]]\nscenario = \"{}\"\nseeds = [1, 2, 3]\n",
            scenario("grid4")
        ),
    )
    .unwrap();
    suite
}

/// Of three runs stopped by SIGTERM with `jobs` at once: `jobs` were cut
/// short, the others never started, and each says so.
fn cut_and_unstarted(runs: &[Value], jobs: usize) {
    let errors: Vec<&str> = runs.iter().map(|r| r["error"].as_str().unwrap()).collect();
    let count = |want: &str| errors.iter().filter(|e| **e == want).count();
    assert_eq!(count("interrupted by SIGTERM"), jobs, "{errors:?}");
    assert_eq!(
        count("not started: interrupted by SIGTERM"),
        3 - jobs,
        "{errors:?}"
    );
}

/// SIGTERM to `destine suite --jobs N` (libsumo: N > 1 runs each job in a
/// child process): the runs in flight end as `run` does, the others never
/// start, and the suite summary lists all of them.
fn interrupted_suite(jobs: usize) {
    let dir = tempfile::tempdir().unwrap();
    let suite = three_grid4_runs(dir.path(), 300);
    let out_dir = dir.path().join("out");
    let child = destine()
        .args([
            "suite",
            suite.to_str().unwrap(),
            // Slow enough to be cut short (see interrupted_run).
            "--predictor",
            "destine",
            "--out",
            out_dir.to_str().unwrap(),
            "--jobs",
            &jobs.to_string(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    recording_under(&out_dir, Duration::from_secs(2));
    kill("-TERM", child.id());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(143), "{stderr}");
    let s = read_json(&out_dir.join("suite_three.json"));
    assert_eq!(s["complete"], false);
    let runs = s["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 3, "{s}");
    cut_and_unstarted(runs, jobs);
    for cut in runs.iter().filter(|r| r["summary"].is_object()) {
        assert_eq!(cut["summary"]["complete"], false);
        rerun_verify(Path::new(cut["recording"].as_str().unwrap()));
    }
}

#[test]
fn sigterm_stops_a_suite_and_its_summary_lists_every_run() {
    interrupted_suite(1);
}

#[test]
fn sigterm_stops_a_suite_of_child_processes() {
    interrupted_suite(2);
}

/// A command that never looks at the stop flags (here `bench predictor`)
/// ends at the first SIGTERM, as any program does, instead of swallowing it
/// and running on until a second one.
#[test]
fn one_sigterm_ends_a_command_without_steps() {
    use std::os::unix::process::ExitStatusExt;
    let mut child = destine()
        .args([
            "bench",
            "predictor",
            "--preset",
            "cpu2",
            "--agents",
            "64",
            "--runs",
            "100000",
            "--no-train",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(2));
    kill("-TERM", child.id());
    let deadline = Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            child.kill().unwrap();
            panic!("destine bench ran on 20 s after one SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert_eq!(status.signal(), Some(15), "{status:?}");
}

/// Window folders under `dir` (each a written window).
fn window_folders(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.path().is_dir())
        .count()
}

/// SIGTERM to `destine harvest` (`--jobs 1` over TCP in this process;
/// libsumo with `--jobs 2`, each run a child): the runs in flight stop
/// between two steps, the rest never start, the summary is written marked
/// incomplete, and every window written until then reads back.
fn interrupted_harvest(backend: &str, jobs: usize) {
    let dir = tempfile::tempdir().unwrap();
    let suite = three_grid4_runs(dir.path(), 600);
    let out_dir = dir.path().join("data");
    let summary = dir.path().join("harvest.json");
    let child = destine()
        .args([
            "harvest",
            suite.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
            "--stride-s",
            "1",
            "--summary",
            summary.to_str().unwrap(),
            "--quiet",
            "--backend",
            backend,
            "--jobs",
            &jobs.to_string(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while window_folders(&out_dir) < 2 {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no window written"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    kill("-TERM", child.id());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(143), "{stderr}");
    assert!(stderr.contains("interrupted by SIGTERM"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let s = read_json(&summary);
    assert_eq!(s["complete"], false, "{s}");
    let runs = s["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 3, "{s}");
    cut_and_unstarted(runs, jobs);
    // Cut short: none ran its 6000 steps (a second job may have only begun).
    let steps: Vec<u64> = runs.iter().map(|r| r["steps"].as_u64().unwrap()).collect();
    assert!(steps.iter().all(|&n| n < 6000), "{steps:?}");
    assert!(steps.iter().any(|&n| n > 100), "{steps:?}");
    // Every window the summary counts is on disk, and each one reads back.
    let windows = s["windows"].as_u64().unwrap() as usize;
    assert!(windows >= 2, "{s}");
    assert_eq!(window_folders(&out_dir), windows);
    let eval = run(&[
        "eval",
        "--data",
        out_dir.to_str().unwrap(),
        "--predictor",
        "cv",
    ]);
    assert!(eval.status.success(), "{}", text(&eval));
}

#[test]
fn sigterm_stops_a_harvest_and_keeps_its_windows() {
    interrupted_harvest("traci", 1);
}

#[test]
fn sigterm_stops_a_harvest_of_child_processes() {
    interrupted_harvest("libsumo", 2);
}

/// A run that fails (here its network is missing) does not stop the
/// others: the summary, marked incomplete, names it and why, and the good
/// run's windows are all there.
#[test]
fn a_failed_run_leaves_the_rest_of_the_harvest() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("broken.sumocfg"),
        r#"<configuration><input><net-file value="missing.net.xml"/></input></configuration>"#,
    )
    .unwrap();
    std::fs::write(
        dir.path().join("broken.toml"),
        "name = \"broken\"\nsumocfg = \"broken.sumocfg\"\nduration_s = 40\nwarmup_s = 5\n",
    )
    .unwrap();
    let suite = dir.path().join("two.toml");
    std::fs::write(
        &suite,
        format!(
            "name = \"two\"\nduration_s = 40\nwarmup_s = 5\n[[run]]\nscenario = \"broken.toml\"\nseeds = [1]\n[[run]]\nscenario = \"{}\"\nseeds = [1]\n",
            scenario("grid4")
        ),
    )
    .unwrap();
    let out_dir = dir.path().join("data");
    let summary = dir.path().join("harvest.json");
    let out = run(&[
        "harvest",
        suite.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
        "--summary",
        summary.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("missing.net.xml"),
        "{}",
        text(&out)
    );
    let s = read_json(&summary);
    assert_eq!(s["complete"], false, "{s}");
    let runs = s["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2, "{s}");
    assert_eq!(runs[0]["complete"], false);
    assert!(
        runs[0]["error"]
            .as_str()
            .unwrap()
            .contains("missing.net.xml"),
        "{s}"
    );
    assert_eq!(runs[1]["complete"], true, "{s}");
    assert!(runs[1].get("error").is_none(), "{s}");
    let windows = runs[1]["windows"].as_u64().unwrap() as usize;
    assert!(windows >= 1, "{s}");
    assert_eq!(window_folders(&out_dir), windows);
}

/// `bench loop` runs, records and times a predictor given by its weights
/// path (whose slashes stay out of the recording's file name), and says the
/// machine it measured.
#[test]
fn bench_loop_times_a_recorded_run_of_a_predictor_named_by_path() {
    let name = "destine:predictor/weights/destine_cpu2pw.safetensors";
    let out = run(&[
        "bench",
        "loop",
        "scenarios/grid4/scenario.toml",
        "--predictor",
        name,
        "--backends",
        "libsumo",
        "--warmup-s",
        "5",
        "--seconds",
        "1",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let bench: Value = serde_json::from_slice(&out.stdout).expect("bench loop --json");
    assert!(bench["machine"].as_str().is_some(), "{bench}");
    let row = &bench["rows"][0];
    assert_eq!(row["predictor"], name, "{row}");
    assert_eq!(row["steps"], 10, "{row}");
    assert!(row["real_time_factor"].as_f64().unwrap() > 0.0, "{row}");
    assert!(
        row["record_ms"].as_f64().unwrap() > 0.0,
        "nothing recorded: {row}"
    );
}
