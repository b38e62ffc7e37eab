//! Scenario manifests (`scenario.toml`) and suites (`<suite>.toml`).
//!
//! A scenario manifest names a `.sumocfg` (relative to the manifest) and the
//! defaults of a run; a bare `.sumocfg` is accepted as a scenario too.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("{path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

/// The fields of a `scenario.toml`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioManifest {
    pub name: String,
    /// Path of the `.sumocfg`, relative to the manifest.
    pub sumocfg: PathBuf,
    #[serde(default)]
    pub description: String,
    /// Simulated seconds of one run, warm-up included.
    pub duration_s: f64,
    /// Seconds simulated but not scored at the start of a run.
    #[serde(default)]
    pub warmup_s: f64,
    /// SUMO `--seed` when none is given.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// The ego: `auto` or a vehicle id (issue #15); `--ego` overrides it.
    #[serde(default)]
    pub ego: Option<String>,
}

fn default_seed() -> u64 {
    42
}

/// A scenario ready to run.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: String,
    /// Absolute path of the `.sumocfg`.
    pub sumocfg: PathBuf,
    pub description: String,
    pub duration_s: Option<f64>,
    pub warmup_s: f64,
    pub seed: u64,
    /// The scenario's ego (`auto` or a vehicle id), if it names one.
    pub ego: Option<String>,
}

fn read(path: &Path) -> Result<String, ScenarioError> {
    std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
        path: path.to_path_buf(),
        source,
    })
}

fn absolute(path: &Path) -> PathBuf {
    std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf())
}

impl Scenario {
    /// Load a `scenario.toml`, or take a `.sumocfg` as it is.
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        let is_cfg = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e == "sumocfg");
        if is_cfg {
            if !path.is_file() {
                return Err(ScenarioError::Read {
                    path: path.to_path_buf(),
                    source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
                });
            }
            let name = path
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("scenario")
                .to_string();
            return Ok(Scenario {
                name,
                sumocfg: absolute(path),
                description: String::new(),
                duration_s: None,
                warmup_s: 0.0,
                seed: default_seed(),
                ego: None,
            });
        }
        let text = read(path)?;
        let m: ScenarioManifest = toml::from_str(&text).map_err(|e| ScenarioError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let sumocfg = absolute(&dir.join(&m.sumocfg));
        let invalid = |message: String| ScenarioError::Invalid {
            path: path.to_path_buf(),
            message,
        };
        if !sumocfg.is_file() {
            return Err(invalid(format!(
                "field `sumocfg`: {} does not exist",
                sumocfg.display()
            )));
        }
        if !(m.duration_s.is_finite() && m.duration_s > 0.0) {
            return Err(invalid(format!(
                "field `duration_s`: {} is not a positive number of seconds",
                m.duration_s
            )));
        }
        if !(m.warmup_s.is_finite() && m.warmup_s >= 0.0 && m.warmup_s < m.duration_s) {
            return Err(invalid(format!(
                "field `warmup_s`: {} must be in [0, duration_s)",
                m.warmup_s
            )));
        }
        Ok(Scenario {
            name: m.name,
            sumocfg,
            description: m.description,
            duration_s: Some(m.duration_s),
            warmup_s: m.warmup_s,
            seed: m.seed,
            ego: m.ego.filter(|e| !e.trim().is_empty()),
        })
    }
}

impl Scenario {
    /// The `value` attribute of every element of the `.sumocfg` that has one
    /// (`net-file`, `begin`, `end`, `step-length`, ...), first occurrence of
    /// each name.
    fn config_values(&self) -> Result<BTreeMap<String, String>, ScenarioError> {
        use quick_xml::events::Event;
        let text = read(&self.sumocfg)?;
        let mut reader = quick_xml::Reader::from_str(&text);
        let mut values = BTreeMap::new();
        loop {
            match reader.read_event() {
                Ok(Event::Start(e)) | Ok(Event::Empty(e)) => {
                    let name = e.local_name().as_ref().to_string();
                    for attr in e.attributes().flatten() {
                        if attr.key.as_ref() == "value" {
                            let v = attr
                                .normalized_value(quick_xml::XmlVersion::Implicit1_0)
                                .map_err(|err| ScenarioError::Invalid {
                                    path: self.sumocfg.clone(),
                                    message: format!("<{name}> value: {err}"),
                                })?;
                            values.entry(name.clone()).or_insert_with(|| v.into_owned());
                        }
                    }
                }
                Ok(Event::Eof) => return Ok(values),
                Err(e) => {
                    return Err(ScenarioError::Parse {
                        path: self.sumocfg.clone(),
                        message: e.to_string(),
                    })
                }
                _ => {}
            }
        }
    }

    /// The network file the `.sumocfg` names (`<net-file value="..."/>`),
    /// resolved relative to the `.sumocfg`.
    pub fn net_file(&self) -> Result<PathBuf, ScenarioError> {
        let values = self.config_values()?;
        let v = values
            .get("net-file")
            .ok_or_else(|| ScenarioError::Invalid {
                path: self.sumocfg.clone(),
                message: "no <net-file> element with a value".into(),
            })?;
        // SUMO allows a comma-separated list; the first is the network.
        let first = v.split(',').next().unwrap_or_default().trim();
        if first.is_empty() {
            return Err(ScenarioError::Invalid {
                path: self.sumocfg.clone(),
                message: "<net-file> has an empty value".into(),
            });
        }
        let dir = self.sumocfg.parent().unwrap_or(Path::new("."));
        Ok(dir.join(first))
    }

    /// The simulated time span of a run of `duration_s` seconds: it starts
    /// at the configuration's `<begin>` (0 when absent; real scenarios start
    /// at 25200 s and later) and ends `duration_s` later, or at the
    /// configuration's `<end>` when that comes first.
    pub fn run_window(&self, duration_s: f64) -> Result<RunWindow, ScenarioError> {
        let values = self.config_values()?;
        let time = |field: &str| -> Result<Option<f64>, ScenarioError> {
            values
                .get(field)
                .map(|v| {
                    parse_sumo_time(v).ok_or_else(|| ScenarioError::Invalid {
                        path: self.sumocfg.clone(),
                        message: format!("<{field} value=\"{v}\">: not a time (seconds or h:m:s)"),
                    })
                })
                .transpose()
        };
        let begin_s = time("begin")?.unwrap_or(0.0);
        // SUMO's default end is -1: run until the demand is done.
        let config_end_s = time("end")?.filter(|e| *e >= 0.0);
        let wanted_end_s = begin_s + duration_s;
        let end_s = match config_end_s {
            Some(e) if e < wanted_end_s => e,
            _ => wanted_end_s,
        };
        if end_s <= begin_s {
            return Err(ScenarioError::Invalid {
                path: self.sumocfg.clone(),
                message: format!(
                    "the configuration ends at {end_s} s, not after its begin time {begin_s} s"
                ),
            });
        }
        Ok(RunWindow {
            begin_s,
            end_s,
            cut_by_config: end_s < wanted_end_s,
        })
    }
}

/// The simulated time span of one run (absolute SUMO times).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunWindow {
    /// The configuration's `<begin>`, seconds.
    pub begin_s: f64,
    /// Where the run stops, seconds: `begin_s + duration_s`, or the
    /// configuration's `<end>` when that comes first.
    pub end_s: f64,
    /// The configuration's `<end>` came before `begin_s + duration_s`.
    pub cut_by_config: bool,
}

impl RunWindow {
    /// Simulated seconds of the run.
    pub fn duration_s(&self) -> f64 {
        self.end_s - self.begin_s
    }

    /// Steps of `dt_s` seconds in the run.
    pub fn steps(&self, dt_s: f64) -> u64 {
        (self.duration_s() / dt_s).round().max(0.0) as u64
    }
}

/// A SUMO time value: seconds (`25200`, `0.5`) or `[[d:]h:]m:s`
/// (`7:00:00`). `None` when it is neither, or not finite.
pub fn parse_sumo_time(text: &str) -> Option<f64> {
    let text = text.trim();
    let v = if text.contains(':') {
        let parts: Vec<&str> = text.split(':').collect();
        if parts.len() > 4 {
            return None;
        }
        let units = [86400.0, 3600.0, 60.0, 1.0];
        let mut total = 0.0;
        for (p, unit) in parts.iter().rev().zip(units.iter().rev()) {
            let x: f64 = p.trim().parse().ok()?;
            total += x * unit;
        }
        total
    } else {
        text.parse().ok()?
    };
    v.is_finite().then_some(v)
}

/// The fields of a suite TOML.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SuiteManifest {
    pub name: String,
    /// Overrides every scenario's `duration_s` when set.
    pub duration_s: Option<f64>,
    /// Overrides every scenario's `warmup_s` when set.
    pub warmup_s: Option<f64>,
    /// The ego of every run (`auto` or a vehicle id), unless a run or its
    /// scenario names one.
    #[serde(default)]
    pub ego: Option<String>,
    /// The ego's planners (`sumo`, `predictive`): every run is run with
    /// each. Default: `predictive`.
    #[serde(default)]
    pub planners: Vec<String>,
    #[serde(rename = "run")]
    pub runs: Vec<SuiteRunManifest>,
}

/// One `[[run]]` of a suite: a scenario and the seeds to run it with.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SuiteRunManifest {
    /// Path of the scenario.toml or .sumocfg, relative to the suite file.
    pub scenario: PathBuf,
    pub seeds: Vec<u64>,
    /// Optional behaviour schedule, read by the behaviour module.
    #[serde(default)]
    pub behaviours: Option<toml::Value>,
    /// This run's ego (`auto` or a vehicle id).
    #[serde(default)]
    pub ego: Option<String>,
}

/// One run of a suite: a scenario with a seed and the suite's timing.
#[derive(Debug, Clone, PartialEq)]
pub struct SuiteRun {
    pub scenario: Scenario,
    pub seed: u64,
    pub duration_s: f64,
    pub warmup_s: f64,
    pub behaviours: Option<toml::Value>,
    /// The ego: the run's, else the scenario's, else the suite's.
    pub ego: Option<String>,
}

impl SuiteRun {
    /// A stable name: `<scenario>_s<seed>`.
    pub fn id(&self) -> String {
        format!("{}_s{}", self.scenario.name, self.seed)
    }
}

/// A loaded suite: every scenario x seed, in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct Suite {
    pub name: String,
    pub runs: Vec<SuiteRun>,
    /// The ego's planners (empty: the default).
    pub planners: Vec<String>,
}

impl Suite {
    pub fn load(path: &Path) -> Result<Suite, ScenarioError> {
        let text = read(path)?;
        let m: SuiteManifest = toml::from_str(&text).map_err(|e| ScenarioError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let mut runs = Vec::new();
        for (i, r) in m.runs.iter().enumerate() {
            let scenario =
                Scenario::load(&dir.join(&r.scenario)).map_err(|e| ScenarioError::Invalid {
                    path: path.to_path_buf(),
                    message: format!("run {}: {e}", i + 1),
                })?;
            let duration_s =
                m.duration_s
                    .or(scenario.duration_s)
                    .ok_or_else(|| ScenarioError::Invalid {
                        path: path.to_path_buf(),
                        message: format!(
                            "run {}: no duration_s in the suite or the scenario",
                            i + 1
                        ),
                    })?;
            let warmup_s = m.warmup_s.unwrap_or(scenario.warmup_s);
            if r.seeds.is_empty() {
                return Err(ScenarioError::Invalid {
                    path: path.to_path_buf(),
                    message: format!("run {}: field `seeds` is empty", i + 1),
                });
            }
            for &seed in &r.seeds {
                runs.push(SuiteRun {
                    scenario: scenario.clone(),
                    seed,
                    duration_s,
                    warmup_s,
                    behaviours: r.behaviours.clone(),
                    ego: r
                        .ego
                        .clone()
                        .or_else(|| scenario.ego.clone())
                        .or_else(|| m.ego.clone()),
                });
            }
        }
        Ok(Suite {
            name: m.name,
            runs,
            planners: m.planners,
        })
    }

    /// The runs of shard `index` of `count` (0-based): every `count`-th run,
    /// so shards are balanced and together cover the suite exactly once.
    pub fn shard(&self, index: usize, count: usize) -> Vec<SuiteRun> {
        self.runs
            .iter()
            .enumerate()
            .filter(|(i, _)| in_shard(*i, index, count))
            .map(|(_, r)| r.clone())
            .collect()
    }
}

/// Whether the suite's run number `run` (0-based, file order) belongs to
/// shard `index` of `count`.
pub fn in_shard(run: usize, index: usize, count: usize) -> bool {
    count > 0 && run % count == index
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manifest_errors_name_the_file_and_field() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("scenario.toml");
        std::fs::write(
            &p,
            "name = \"x\"\nsumocfg = \"missing.sumocfg\"\nduration_s = 10\n",
        )
        .unwrap();
        let e = Scenario::load(&p).unwrap_err().to_string();
        assert!(e.contains("scenario.toml") && e.contains("sumocfg"), "{e}");
        std::fs::write(&p, "name = 3").unwrap();
        let e = Scenario::load(&p).unwrap_err().to_string();
        assert!(e.contains("scenario.toml"), "{e}");
        let e = Scenario::load(&dir.path().join("nope.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope.toml"), "{e}");
    }

    #[test]
    fn manifest_resolves_relative_to_itself() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.sumocfg"), "<configuration/>").unwrap();
        let p = dir.path().join("scenario.toml");
        std::fs::write(
            &p,
            "name = \"a\"\nsumocfg = \"a.sumocfg\"\nduration_s = 10\nwarmup_s = 2\n",
        )
        .unwrap();
        let s = Scenario::load(&p).unwrap();
        assert_eq!(s.sumocfg, dir.path().join("a.sumocfg"));
        assert_eq!(s.duration_s, Some(10.0));
        assert_eq!(s.seed, 42);
    }

    fn cfg_scenario(dir: &Path, time: &str) -> Scenario {
        let cfg = dir.join("t.sumocfg");
        std::fs::write(
            &cfg,
            format!("<configuration><input><net-file value=\"n.net.xml\"/></input><time>{time}</time></configuration>"),
        )
        .unwrap();
        Scenario::load(&cfg).unwrap()
    }

    #[test]
    fn run_window_counts_from_the_configured_begin() {
        let dir = tempfile::tempdir().unwrap();
        let s = cfg_scenario(dir.path(), "<begin value=\"25200\"/><end value=\"28800\"/>");
        let w = s.run_window(60.0).unwrap();
        assert_eq!(
            (w.begin_s, w.end_s, w.cut_by_config),
            (25200.0, 25260.0, false)
        );
        assert_eq!(w.steps(0.1), 600);
        // A configured end before begin + duration wins.
        let w = s.run_window(7200.0).unwrap();
        assert_eq!((w.end_s, w.cut_by_config), (28800.0, true));
        // h:m:s, and no <end> (or -1) means no limit.
        let s = cfg_scenario(dir.path(), "<begin value=\"7:00:00\"/><end value=\"-1\"/>");
        assert_eq!(s.run_window(10.0).unwrap().end_s, 25210.0);
        let s = cfg_scenario(dir.path(), "");
        assert_eq!(s.run_window(10.0).unwrap().begin_s, 0.0);
        assert_eq!(s.net_file().unwrap(), dir.path().join("n.net.xml"));
        // An end at the begin, or an unreadable time, names the file and field.
        let s = cfg_scenario(dir.path(), "<begin value=\"100\"/><end value=\"100\"/>");
        let e = s.run_window(10.0).unwrap_err().to_string();
        assert!(e.contains("t.sumocfg") && e.contains("begin"), "{e}");
        let s = cfg_scenario(dir.path(), "<begin value=\"noon\"/>");
        let e = s.run_window(10.0).unwrap_err().to_string();
        assert!(e.contains("<begin value=\"noon\">"), "{e}");
    }

    #[test]
    fn sumo_times_parse_as_seconds_or_clock() {
        assert_eq!(parse_sumo_time("25200"), Some(25200.0));
        assert_eq!(parse_sumo_time(" 0.5 "), Some(0.5));
        assert_eq!(parse_sumo_time("1:01:00:10"), Some(90010.0));
        assert_eq!(parse_sumo_time("2:30"), Some(150.0));
        assert_eq!(parse_sumo_time("inf"), None);
        assert_eq!(parse_sumo_time("a:b"), None);
    }
}
