//! Scenario manifests (`scenario.toml`) and suites (`<suite>.toml`).
//!
//! A scenario manifest names a `.sumocfg` (relative to the manifest) and the
//! defaults of a run; a bare `.sumocfg` is accepted as a scenario too.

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
        })
    }
}

impl Scenario {
    /// The network file the `.sumocfg` names (`<net-file value="..."/>`),
    /// resolved relative to the `.sumocfg`.
    pub fn net_file(&self) -> Result<PathBuf, ScenarioError> {
        use quick_xml::events::Event;
        let text = read(&self.sumocfg)?;
        let mut reader = quick_xml::Reader::from_str(&text);
        let invalid = |message: String| ScenarioError::Invalid {
            path: self.sumocfg.clone(),
            message,
        };
        loop {
            match reader.read_event() {
                Ok(Event::Start(e)) | Ok(Event::Empty(e))
                    if e.local_name().as_ref() == "net-file" =>
                {
                    for attr in e.attributes().flatten() {
                        if attr.key.as_ref() == "value" {
                            let v = attr
                                .normalized_value(quick_xml::XmlVersion::Implicit1_0)
                                .map_err(|err| invalid(format!("net-file value: {err}")))?;
                            // SUMO allows a comma-separated list; the first is the network.
                            let first = v.split(',').next().unwrap_or_default().trim();
                            let dir = self.sumocfg.parent().unwrap_or(Path::new("."));
                            return Ok(dir.join(first));
                        }
                    }
                    return Err(invalid("<net-file> has no value attribute".into()));
                }
                Ok(Event::Eof) => return Err(invalid("no <net-file> element".into())),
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
}

/// One run of a suite: a scenario with a seed and the suite's timing.
#[derive(Debug, Clone, PartialEq)]
pub struct SuiteRun {
    pub scenario: Scenario,
    pub seed: u64,
    pub duration_s: f64,
    pub warmup_s: f64,
    pub behaviours: Option<toml::Value>,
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
                });
            }
        }
        Ok(Suite { name: m.name, runs })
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
}
