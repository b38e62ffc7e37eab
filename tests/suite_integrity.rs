//! Suites and merges that cannot lie, and behaviour schedules taken only
//! when they make sense: the `destine` binary against a real sumo, on short
//! runs of the grid.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Output;

use serde_json::Value;

mod common;
use common::{destine, grid4, read_json};

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "destine failed:\nstdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        stderr(out)
    );
}

/// The command failed, and its stderr contains every one of `parts`.
fn refused(out: &Output, parts: &[&str]) -> String {
    let e = stderr(out);
    assert!(!out.status.success(), "destine succeeded; stderr: {e}");
    for p in parts {
        assert!(e.contains(p), "stderr lacks {p:?}:\n{e}");
    }
    e
}

/// A suite manifest of grid4 runs, short.
fn write_suite(dir: &Path, file: &str, name: &str, seeds: &[u64]) -> PathBuf {
    let path = dir.join(file);
    let seeds: Vec<String> = seeds.iter().map(u64::to_string).collect();
    std::fs::write(
        &path,
        format!(
            "name = \"{name}\"\nduration_s = 6\nwarmup_s = 2\n[[run]]\nscenario = \"{}\"\nseeds = [{}]\n",
            grid4(),
            seeds.join(", ")
        ),
    )
    .unwrap();
    path
}

/// `destine suite` with cv, no recordings, optionally one shard.
fn run_suite(suite: &Path, out: &Path, shard: Option<&str>) -> Output {
    let mut args: Vec<String> = vec![
        "suite".into(),
        suite.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--predictor".into(),
        "cv".into(),
        "--no-record".into(),
    ];
    if let Some(s) = shard {
        args.extend(["--shard".into(), s.into()]);
    }
    destine(&args)
}

fn merge(files: &[&Path], out: &Path, partial: bool) -> Output {
    let mut args: Vec<String> = vec!["merge".into()];
    args.extend(files.iter().map(|f| f.display().to_string()));
    args.extend(["--out".into(), out.display().to_string()]);
    if partial {
        args.push("--allow-partial".into());
    }
    destine(&args)
}

#[test]
fn merge_refuses_missing_foreign_and_differently_split_shards() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mini = write_suite(d, "mini.toml", "mini", &[1, 2, 3]);
    let shards = d.join("shards");
    for s in ["0/2", "1/2", "2/3"] {
        ok(&run_suite(&mini, &shards, Some(s)));
    }
    let s0 = shards.join("suite_mini_shard_0_of_2.json");
    let s1 = shards.join("suite_mini_shard_1_of_2.json");
    let s2of3 = shards.join("suite_mini_shard_2_of_3.json");
    // A shard file says what it is and what it was meant to run.
    let j0 = read_json(&s0);
    assert_eq!(j0["suite"], "mini");
    assert_eq!(j0["shard"], serde_json::json!([0, 2]));
    assert_eq!(j0["complete"], true);
    assert_eq!(
        j0["planned"],
        serde_json::json!(["grid4_s1_cv", "grid4_s3_cv"])
    );
    assert_eq!(j0["suite_planned"].as_array().unwrap().len(), 3);
    // Another suite, and the same suite name with other seeds.
    let other = write_suite(d, "other.toml", "other", &[1]);
    let other_out = d.join("other");
    ok(&run_suite(&other, &other_out, None));
    let alt = write_suite(d, "alt.toml", "mini", &[1, 2, 4]);
    let alt_out = d.join("alt");
    ok(&run_suite(&alt, &alt_out, Some("1/2")));
    let merged = d.join("merged.json");

    let e = refused(&merge(&[], &merged, false), &["no input files"]);
    assert!(!merged.exists(), "{e}");
    // Shard 0 of 2 alone: the missing shard and its run are named.
    refused(
        &merge(&[&s0], &merged, false),
        &["shards missing: 1 of 2", "grid4_s2_cv", "--allow-partial"],
    );
    assert!(!merged.exists());
    refused(
        &merge(&[&s0, &s2of3], &merged, false),
        &[
            "different numbers of shards",
            "suite_mini_shard_0_of_2.json (shard 0 of 2)",
            "suite_mini_shard_2_of_3.json (shard 2 of 3)",
        ],
    );
    refused(
        &merge(
            &[&s0, &s1, &other_out.join("suite_other.json")],
            &merged,
            false,
        ),
        &["different suites", "suite `other`", "suite_other.json"],
    );
    refused(
        &merge(
            &[&s0, &alt_out.join("suite_mini_shard_1_of_2.json")],
            &merged,
            false,
        ),
        &["plan other runs of suite `mini`", "alt"],
    );
    refused(
        &merge(&[&s0, &s0], &merged, false),
        &["shard 0 of 2 of suite `mini` is given 2 times"],
    );
    // Foreign and differently split shards stay refused with --allow-partial.
    refused(
        &merge(&[&s0, &s2of3], &merged, true),
        &["different numbers of shards"],
    );
    assert!(!merged.exists());

    // --allow-partial writes shard 0 alone, marked incomplete.
    ok(&merge(&[&s0], &merged, true));
    let p = read_json(&merged);
    assert_eq!(p["complete"], false);
    assert_eq!(p["missing_shards"], serde_json::json!([[1, 2]]));
    assert_eq!(p["missing_runs"], serde_json::json!(["grid4_s2_cv"]));
    assert_eq!(p["runs"].as_array().unwrap().len(), 2);
    assert_eq!(p["by_predictor"]["cv"]["complete"], false);
    // And both shards merge complete.
    ok(&merge(&[&s1, &s0], &merged, false));
    let m = read_json(&merged);
    assert_eq!(m["complete"], true, "{m}");
    assert_eq!(m["shard"], Value::Null);
    assert!(m.get("missing_shards").is_none() && m.get("missing_runs").is_none());
    assert_eq!(m["runs"].as_array().unwrap().len(), 3);
    assert_eq!(m["by_predictor"]["cv"]["complete"], true);
    assert_eq!(m["by_predictor"]["cv"]["runs"], 3);
}

#[test]
fn a_run_that_fails_at_start_is_listed_and_the_suite_is_incomplete() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A scenario whose network does not exist: its run fails before sumo.
    let broken = d.join("broken");
    std::fs::create_dir_all(&broken).unwrap();
    std::fs::write(
        broken.join("broken.sumocfg"),
        "<configuration><input><net-file value=\"missing.net.xml\"/></input></configuration>\n",
    )
    .unwrap();
    std::fs::write(
        broken.join("scenario.toml"),
        "name = \"broken\"\nsumocfg = \"broken.sumocfg\"\nduration_s = 6\n",
    )
    .unwrap();
    let suite = d.join("half.toml");
    std::fs::write(
        &suite,
        format!(
            "name = \"half\"\nduration_s = 6\nwarmup_s = 2\n\
             [[run]]\nscenario = \"{}\"\nseeds = [7]\n\
             [[run]]\nscenario = \"broken/scenario.toml\"\nseeds = [9]\n",
            grid4()
        ),
    )
    .unwrap();
    let out = d.join("out");
    let e = refused(
        &run_suite(&suite, &out, None),
        &["1 of 2 runs failed", "broken_s9_cv", "missing.net.xml"],
    );
    let s = read_json(&out.join("suite_half.json"));
    assert_eq!(s["complete"], false, "{e}");
    assert_eq!(
        s["planned"],
        serde_json::json!(["broken_s9_cv", "grid4_s7_cv"])
    );
    let runs = s["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2, "{s}");
    let bad = &runs[0];
    assert_eq!(bad["id"], "broken_s9_cv");
    assert_eq!(bad["scenario"], "broken");
    assert_eq!(bad["seed"], 9);
    assert_eq!(bad["predictor"], "cv");
    assert_eq!(bad["complete"], false);
    assert!(
        bad["error"].as_str().unwrap().contains("missing.net.xml"),
        "{bad}"
    );
    assert!(bad.get("summary").is_none());
    let good = &runs[1];
    assert_eq!(good["id"], "grid4_s7_cv");
    assert_eq!(good["complete"], true);
    assert!(good.get("error").is_none());
    assert_eq!(good["summary"]["complete"], true);
    assert!(good["summary"]["scored"].as_u64().unwrap() > 0);
    assert_eq!(s["by_predictor"]["cv"]["complete"], false);
    assert_eq!(s["by_predictor"]["cv"]["runs"], 2);
    // The good run's metrics are there as they are.
    assert_eq!(
        s["by_predictor"]["cv"]["metrics"],
        good["summary"]["metrics"]
    );
    // A merge of it is refused, naming the failed run.
    let merged = d.join("merged.json");
    refused(
        &merge(&[&out.join("suite_half.json")], &merged, false),
        &["broken_s9_cv", "failed or were cut short"],
    );
    ok(&merge(&[&out.join("suite_half.json")], &merged, true));
    assert_eq!(read_json(&merged)["complete"], false);
}

/// A `[[behaviours]]` file with `body`, in `dir`.
fn schedule(dir: &Path, file: &str, body: &str) -> PathBuf {
    let p = dir.join(file);
    std::fs::write(&p, body).unwrap();
    p
}

#[test]
fn bad_behaviour_parameters_fail_run_and_suite_before_sumo_starts() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cases = [
        (
            "kind = \"sudden_stop\"\nstart_s = 3\ndecel_mps2 = -7.0",
            "behaviour 2 (sudden_stop): field `decel_mps2` = -7",
        ),
        (
            "kind = \"speeding\"\nstart_s = 3\nfactor = -1.5",
            "behaviour 2 (speeding): field `factor` = -1.5",
        ),
        (
            "kind = \"hesitation\"\nstart_s = 3\nwait_s = nan",
            "behaviour 2 (hesitation): field `wait_s` = NaN",
        ),
        (
            "kind = \"red_light_running\"\nstart_s = 3\nduration_s = 0",
            "behaviour 2 (red_light_running): field `duration_s` = 0",
        ),
        (
            "kind = \"u_turn\"\nstart_s = 3\nclass = \"hovercraft\"",
            "behaviour 2 (u_turn): field `class` = \"hovercraft\"",
        ),
    ];
    for (i, (table, message)) in cases.iter().enumerate() {
        let file = format!("bad{i}.toml");
        let path = schedule(
            d,
            &file,
            &format!(
                "[[behaviours]]\nkind = \"reroute\"\nstart_s = 3\n\n[[behaviours]]\n{table}\n"
            ),
        );
        let summary = d.join(format!("bad{i}.json"));
        let args: Vec<String> = vec![
            "run".into(),
            grid4(),
            "--predictor".into(),
            "none".into(),
            "--duration-s".into(),
            "5".into(),
            "--behaviours".into(),
            path.display().to_string(),
            "--summary".into(),
            summary.display().to_string(),
        ];
        refused(&destine(&args), &[&file, message]);
        assert!(!summary.exists(), "{file}: a run was made");
    }
    // In a suite: the suite file, the run and the behaviour are named, and
    // nothing runs (not even the valid first run).
    let suite = d.join("badsuite.toml");
    std::fs::write(
        &suite,
        format!(
            "name = \"badsuite\"\nduration_s = 6\nwarmup_s = 2\n\
             [[run]]\nscenario = \"{g}\"\nseeds = [1]\n\
             [[run]]\nscenario = \"{g}\"\nseeds = [2]\n\
             [[run.behaviours]]\nkind = \"speeding\"\nstart_s = 3\n\
             [[run.behaviours]]\nkind = \"sudden_stop\"\nstart_s = 3\nhold_s = 0\n",
            g = grid4()
        ),
    )
    .unwrap();
    let out = d.join("suite_out");
    refused(
        &run_suite(&suite, &out, Some("0/2")),
        &[
            "badsuite.toml",
            "run 2 (grid4_s2)",
            "behaviour 2 (sudden_stop): field `hold_s` = 0",
        ],
    );
    let written: Vec<_> = std::fs::read_dir(&out)
        .map(|r| r.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    assert!(written.is_empty(), "the suite ran: {written:?}");
}

#[test]
fn behaviours_that_never_act_are_warned_about_on_stderr_in_events_and_summary() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let path = schedule(
        d,
        "never.toml",
        "[[behaviours]]\nkind = \"sudden_stop\"\nstart_s = 3\nids = [\"no_such_car\", \"nor_this\"]\n\n\
         [[behaviours]]\nkind = \"speeding\"\nstart_s = 3\nshare = 0.5\n\n\
         [[behaviours]]\nkind = \"hesitation\"\nstart_s = 50\n",
    );
    let rec = d.join("never.rrd");
    let summary = d.join("never.json");
    let args: Vec<String> = vec![
        "run".into(),
        grid4(),
        "--predictor".into(),
        "cv".into(),
        "--duration-s".into(),
        "8".into(),
        "--warmup-s".into(),
        "2".into(),
        "--behaviours".into(),
        path.display().to_string(),
        "--record".into(),
        rec.display().to_string(),
        "--summary".into(),
        summary.display().to_string(),
    ];
    let out = destine(&args);
    ok(&out);
    let late = "behaviour 3 (hesitation): start_s 50 is after the run's end at 8 s";
    let absent = "behaviour 1 (sudden_stop): ids no_such_car, nor_this never appeared";
    let e = stderr(&out);
    for w in [late, absent] {
        assert!(
            e.contains(&format!("warning: grid4 seed 42, predictor cv: {w}")),
            "stderr lacks {w:?}:\n{e}"
        );
    }
    assert!(!e.contains("behaviour 2"), "{e}");
    let s = read_json(&summary);
    let warnings: Vec<&str> = s["warnings"]
        .as_array()
        .expect("summary warnings")
        .iter()
        .map(|w| w.as_str().unwrap())
        .collect();
    assert_eq!(warnings.len(), 2, "{warnings:?}");
    assert!(warnings[0].starts_with(late), "{warnings:?}");
    assert!(warnings[1].starts_with(absent), "{warnings:?}");
    let contents = destine_sim::rrd_read::read_recording(&rec).unwrap();
    for w in [late, absent] {
        assert!(
            contents.events.iter().any(|ev| ev.text.starts_with(w)),
            "events lack {w:?}: {:?}",
            contents
                .events
                .iter()
                .map(|ev| &ev.text)
                .collect::<Vec<_>>()
        );
    }
}
