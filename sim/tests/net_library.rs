//! The committed scenario library is consistent: every manifest names a
//! config that exists, every config's network reads, the suites point at real
//! manifests, and the test suite's networks are never trained or validated on.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use destine_sim::net::RoadMap;
use toml::Value;

fn scenarios_dir() -> PathBuf {
    let sim = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    sim.parent()
        .map(Path::to_path_buf)
        .unwrap_or(sim)
        .join("scenarios")
}

fn read_toml(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.parse::<toml::Table>()
        .map(Value::Table)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The value of `<name value="..."/>` in a .sumocfg.
fn sumocfg_value(config: &str, name: &str) -> Option<String> {
    let start = config.find(&format!("<{name} value=\""))? + name.len() + 9;
    let end = config[start..].find('"')?;
    Some(config[start..start + end].to_owned())
}

#[test]
fn every_manifest_is_complete_and_its_files_exist() {
    let mut count = 0;
    for entry in std::fs::read_dir(scenarios_dir()).unwrap() {
        let dir = entry.unwrap().path();
        let manifest = dir.join("scenario.toml");
        if !manifest.exists() {
            continue;
        }
        count += 1;
        let m = read_toml(&manifest);
        let name = m["name"].as_str().unwrap();
        assert_eq!(Some(name), dir.file_name().and_then(|n| n.to_str()));
        assert!(!m["description"].as_str().unwrap().is_empty());
        let duration_s = m["duration_s"].as_integer().unwrap();
        let warmup_s = m["warmup_s"].as_integer().unwrap();
        assert!(0 <= warmup_s && warmup_s < duration_s, "{name}");
        assert!(m["seed"].as_integer().is_some(), "{name}: seed");

        let config_path = dir.join(m["sumocfg"].as_str().unwrap());
        let config = std::fs::read_to_string(&config_path).unwrap();
        // 0.1 s, or none at all (scenarios/morning: destine steps at 0.1 s
        // whatever the configuration says).
        let step = sumocfg_value(&config, "step-length");
        assert!(
            matches!(step.as_deref(), None | Some("0.1")),
            "{name}: {step:?}"
        );
        let scenario = destine_sim::scenario::Scenario::load(&manifest).unwrap();
        let window = scenario.run_window(duration_s as f64).unwrap();
        assert!(!window.cut_by_config, "{name}: demand ends before the run");
        let net = scenario.net_file().unwrap();
        assert!(net.exists(), "{}", net.display());
        // The vehicles' routes first, then any others (walkers: its people).
        let routes = sumocfg_value(&config, "route-files").unwrap();
        let routes: Vec<PathBuf> = routes.split(',').map(|r| dir.join(r)).collect();
        assert_eq!(routes[0], dir.join(format!("{name}.rou.xml")));
        for r in &routes {
            assert!(r.exists(), "{}", r.display());
        }
        let map = RoadMap::from_file(&net).unwrap();
        // `crossing` (issue #15's scripted conflict) is one junction: 8 lanes.
        assert!(map.lanes().len() >= 8, "{name}");
    }
    assert!(count >= 8, "only {count} scenarios");
}

#[test]
fn suites_name_real_scenarios_and_hold_out_the_test_networks() {
    let suites = scenarios_dir().join("suites");
    let networks = |suite: &str| -> BTreeSet<String> {
        let path = suites.join(format!("{suite}.toml"));
        let s = read_toml(&path);
        assert_eq!(s["name"].as_str(), Some(suite));
        let duration_s = s["duration_s"].as_integer().unwrap();
        let warmup_s = s["warmup_s"].as_integer().unwrap();
        assert!(0 <= warmup_s && warmup_s < duration_s, "{suite}");
        let mut names = BTreeSet::new();
        for run in s["run"].as_array().unwrap() {
            let manifest = suites.join(run["scenario"].as_str().unwrap());
            assert!(manifest.exists(), "{suite}: {}", manifest.display());
            let seeds = run["seeds"].as_array().unwrap();
            assert!(!seeds.is_empty() && seeds.iter().all(|s| s.as_integer().is_some()));
            names.insert(read_toml(&manifest)["name"].as_str().unwrap().to_owned());
        }
        names
    };
    let smoke = networks("smoke");
    let train = networks("train");
    let val = networks("val");
    let test = networks("test");
    assert_eq!(
        smoke,
        BTreeSet::from(["grid4".to_owned(), "walkers".to_owned()])
    );
    assert!(val.is_subset(&train), "val uses the training networks");
    assert!(!test.is_empty());
    assert!(
        test.is_disjoint(&train),
        "test networks {test:?} are in train"
    );

    // smoke must stay short enough for CI.
    let smoke_suite = read_toml(&suites.join("smoke.toml"));
    assert!(smoke_suite["duration_s"].as_integer().unwrap() <= 60);
}

#[test]
fn the_scenario_loader_reads_every_manifest_and_suite() {
    use destine_sim::scenario::{Scenario, Suite};
    let dir = scenarios_dir();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let manifest = entry.unwrap().path().join("scenario.toml");
        if manifest.exists() {
            let scenario =
                Scenario::load(&manifest).unwrap_or_else(|e| panic!("{}: {e}", manifest.display()));
            assert!(scenario.sumocfg.is_file());
            assert!(scenario.duration_s.is_some_and(|d| d > scenario.warmup_s));
        }
    }
    for suite in ["smoke", "train", "val", "test"] {
        let path = dir.join("suites").join(format!("{suite}.toml"));
        let loaded = Suite::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(loaded.name, suite);
        assert!(!loaded.runs.is_empty());
    }
}

/// The network (folder name) each run of suite `name` uses, from the paths
/// alone: the procedural networks need not be built for this check.
fn suite_networks(name: &str) -> BTreeSet<String> {
    let s = read_toml(&scenarios_dir().join("suites").join(format!("{name}.toml")));
    assert_eq!(s["name"].as_str(), Some(name));
    s["run"]
        .as_array()
        .unwrap()
        .iter()
        .map(|run| {
            let path = std::path::Path::new(run["scenario"].as_str().unwrap());
            let dir = path.parent().unwrap().file_name().unwrap();
            dir.to_string_lossy().into_owned()
        })
        .collect()
}

/// The network `n`'s builder in procedural.sh varies (`cf_variant SRC ...`
/// or `cf_variant_resco SRC`).
fn cf_source<'a>(script: &'a str, n: &str) -> &'a str {
    script
        .split(&format!("build_{n}() {{"))
        .nth(1)
        .and_then(|body| {
            let body = body.trim_start();
            body.strip_prefix("cf_variant ")
                .or_else(|| body.strip_prefix("cf_variant_resco "))
        })
        .and_then(|rest| rest.split_whitespace().next())
        .unwrap_or_else(|| panic!("{n}: no `cf_variant SRC` builder in procedural.sh"))
}

/// Issue #13's split: whole networks apart in train_big (with train_more ..
/// train_more11, the later-hour RESCO runs of train_late .. train_late5 and
/// the car-following variants of train_cf1 and the fast networks of
/// train_fast1) / val_big (with the fast networks of val_fast) / test_big,
/// RESCO ingolstadt* (and cologne1/3, parts of cologne8) in none of them,
/// and the held-out closed-loop suite free of anything trained or selected
/// on. Every procedural network named is one procedural.sh builds.
#[test]
fn the_big_suites_split_whole_networks_and_hold_out_ingolstadt() {
    let (train, val_big, test) = (
        suite_networks("train_big"),
        suite_networks("val_big"),
        suite_networks("test_big"),
    );
    // val_fast (session 29) only adds validation networks.
    let val_fast = suite_networks("val_fast");
    assert_eq!(val_fast.len(), 3, "{val_fast:?}");
    assert!(val_big.is_disjoint(&val_fast));
    let val: BTreeSet<String> = val_big.union(&val_fast).cloned().collect();
    let heldout = suite_networks("heldout");
    assert!(train.len() >= 30 && val.len() >= 4 && test.len() >= 4);
    // train_more, train_more2 (session 21), train_more3..train_more5,
    // train_late and train_late2 (session 22), train_more6..train_more11,
    // train_late3 and train_late4 (session 23), train_late5, train_late6 and
    // train_cf1 (session 24) and train_fast1 (session 28) only add training
    // networks.
    let more: BTreeSet<String> = [
        "train_more",
        "train_more2",
        "train_more3",
        "train_more4",
        "train_more5",
        "train_more6",
        "train_more7",
        "train_more8",
        "train_more9",
        "train_more10",
        "train_more11",
        "train_late",
        "train_late2",
        "train_late3",
        "train_late4",
        "train_late5",
        "train_late6",
        "train_cf1",
        "train_fast1",
    ]
    .into_iter()
    .flat_map(suite_networks)
    .collect();
    assert!(more.len() >= 213, "{more:?}");
    let resco_late: BTreeSet<String> = [
        "train_late",
        "train_late2",
        "train_late3",
        "train_late4",
        "train_late5",
    ]
    .into_iter()
    .flat_map(suite_networks)
    .collect();
    assert!(
        resco_late.is_subset(&train),
        "later-hour runs of networks train_big does not train on: {:?}",
        resco_late.difference(&train)
    );
    for other in [&val, &test, &heldout] {
        assert!(more.is_disjoint(other), "{:?}", more.intersection(other));
    }
    let train: BTreeSet<String> = train.union(&more).cloned().collect();
    assert!(train.is_disjoint(&val), "{:?}", train.intersection(&val));
    assert!(train.is_disjoint(&test), "{:?}", train.intersection(&test));
    assert!(val.is_disjoint(&test), "{:?}", val.intersection(&test));
    assert!(heldout.is_disjoint(&train) && heldout.is_disjoint(&val));
    for n in train.iter().chain(&val).chain(&test) {
        assert!(
            !n.starts_with("ingolstadt"),
            "{n} is held out for evaluation"
        );
        assert!(
            n != "cologne1" && n != "cologne3",
            "{n} is part of cologne8"
        );
    }
    assert!(heldout.iter().any(|n| n.starts_with("ingolstadt")));
    let script = std::fs::read_to_string(scenarios_dir().join("procedural.sh")).unwrap();
    // A car-following variant re-demands a network of its split: train_cf1
    // training networks, val_cf validation ones (beside those as they are).
    let cf = suite_networks("train_cf1");
    assert_eq!(cf.len(), 16, "{cf:?}");
    for n in cf.iter().chain(&suite_networks("train_late6")) {
        let src = cf_source(&script, n);
        assert!(
            train.contains(src) && src != n,
            "{n} varies {src}, not a training network"
        );
    }
    let val_cf = suite_networks("val_cf");
    assert_eq!(val_cf.len(), 8, "{val_cf:?}");
    for n in val_cf.difference(&val) {
        let src = cf_source(&script, n);
        assert!(val.contains(src), "{n} varies {src}, not a val network");
        assert!(!train.contains(n) && !test.contains(n) && !heldout.contains(n));
    }
    for n in train.iter().chain(&val).chain(&test).chain(&heldout) {
        if n.starts_with('p') && n.as_bytes().get(1).is_some_and(u8::is_ascii_digit) {
            assert!(
                script.contains(&format!("build_{n}()")),
                "{n} is not in procedural.sh"
            );
        }
    }
}
