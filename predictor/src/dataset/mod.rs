//! Reading and writing scenarios in the Argoverse 2 motion-forecasting layout,
//! so real AV2 data and SUMO-harvested data go through one loader, and AV2's
//! own tools read what we write.
//!
//! One folder per scenario holds
//! - `scenario_<id>.parquet`: one row per track and timestep ([`scenario`]),
//! - `log_map_archive_<id>.json`: lane segments, drivable areas and
//!   pedestrian crossings ([`map`]).
//!
//! [`convert`] turns a scenario and its map into a [`crate::sample::TrainSample`]
//! (a [`crate::Scene`] at a chosen timestep plus the realized future), and
//! [`cache`] keeps converted samples in binary shards for training, and
//! [`drivable`] builds the drivable-area query of the off-road metrics;
//! [`submission`] reads and writes other tools' predictions in the AV2
//! submission layout.
//!
//! ```text
//! root/<id>/scenario_<id>.parquet      read_scenario / write_scenario_parquet
//! root/<id>/log_map_archive_<id>.json  read_map / write_map
//! ```

pub mod cache;
pub mod convert;
pub mod drivable;
pub mod map;
pub mod scenario;
pub mod submission;

use std::path::{Path, PathBuf};

pub use convert::{
    agent_kind_from_object_type, centerline_from_boundaries, future_steps_in_file, lanes_from_map,
    object_type_from_agent_kind, observed_current_timestep, sample_from_scenario, track_future,
    CenterlineSource,
};
pub use drivable::DrivablePolygons;
pub use map::{
    read_map, write_map, Av2DrivableArea, Av2LaneSegment, Av2LaneType, Av2Map,
    Av2PedestrianCrossing, Av2Point,
};
pub use scenario::{
    read_scenario, write_scenario_parquet, Av2ObjectState, Av2ObjectType, Av2Scenario, Av2Track,
    Av2TrackCategory,
};
pub use submission::{
    check_trajectory_horizon, read_submission, write_submission, Submission,
    PROBABILITY_SUM_TOLERANCE,
};

/// Why a dataset file could not be read, written or converted. Every variant
/// names the file (or the scenario) and the problem.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a readable parquet file (truncated or corrupt?): {source}")]
    Parquet {
        path: PathBuf,
        source: parquet::errors::ParquetError,
    },
    #[error("{path}: writing parquet: {source}")]
    ParquetWrite {
        path: PathBuf,
        source: parquet::errors::ParquetError,
    },
    #[error("{path}: {source}")]
    Arrow {
        path: PathBuf,
        source: arrow::error::ArrowError,
    },
    #[error("{path}: missing column `{column}`")]
    MissingColumn { path: PathBuf, column: String },
    #[error("{path}: column `{column}` has type {found}, expected {expected}")]
    WrongType {
        path: PathBuf,
        column: String,
        expected: String,
        found: String,
    },
    #[error("{path}: column `{column}`, row {row}: {problem}")]
    BadValue {
        path: PathBuf,
        column: String,
        row: usize,
        problem: String,
    },
    #[error("{path}: invalid map archive JSON: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("{path}: map archive has no lane segments")]
    NoLanes { path: PathBuf },
    #[error("{path}: {problem}")]
    Invalid { path: PathBuf, problem: String },
    #[error("{path}: column `{column}`, scenario {scenario_id}, track {track_id}: {problem}")]
    SubmissionTrack {
        path: PathBuf,
        column: String,
        scenario_id: String,
        track_id: String,
        problem: String,
    },
    #[error("scenario {scenario_id}: {problem}")]
    Scenario {
        scenario_id: String,
        problem: String,
    },
}

impl DatasetError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        DatasetError::Io {
            path: path.to_owned(),
            source,
        }
    }

    pub(crate) fn invalid(path: &Path, problem: impl Into<String>) -> Self {
        DatasetError::Invalid {
            path: path.to_owned(),
            problem: problem.into(),
        }
    }
}

/// The two files of one scenario folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScenarioFiles {
    pub scenario_id: String,
    pub dir: PathBuf,
    /// `dir/scenario_<id>.parquet`
    pub scenario_path: PathBuf,
    /// `dir/log_map_archive_<id>.json`
    pub map_path: PathBuf,
    /// `dir/signal_states_<id>.json`: not AV2; the lanes' traffic-light
    /// states at t = 0 (`{"<lane id>": "Red" | "Yellow" | "Green"}`), only
    /// where some lane has one.
    pub signals_path: PathBuf,
}

impl ScenarioFiles {
    /// The file names of scenario `scenario_id` inside `dir`.
    pub fn new(dir: &Path, scenario_id: &str) -> Self {
        ScenarioFiles {
            scenario_id: scenario_id.to_owned(),
            dir: dir.to_owned(),
            scenario_path: dir.join(format!("scenario_{scenario_id}.parquet")),
            map_path: dir.join(format!("log_map_archive_{scenario_id}.json")),
            signals_path: dir.join(format!("signal_states_{scenario_id}.json")),
        }
    }

    /// Finds the scenario of a folder: its one `scenario_<id>.parquet`; the map
    /// archive must be `log_map_archive_<id>.json` beside it.
    pub fn in_dir(dir: &Path) -> Result<Self, DatasetError> {
        let entries = std::fs::read_dir(dir).map_err(|e| DatasetError::io(dir, e))?;
        let mut ids = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|e| DatasetError::io(dir, e))?;
            let name = entry.file_name();
            let Some(name) = name.to_str() else { continue };
            if let Some(id) = name
                .strip_prefix("scenario_")
                .and_then(|r| r.strip_suffix(".parquet"))
            {
                ids.push(id.to_owned());
            }
        }
        ids.sort();
        let id = match ids.as_slice() {
            [id] => id.clone(),
            [] => {
                return Err(DatasetError::invalid(
                    dir,
                    "no scenario_<id>.parquet in folder",
                ))
            }
            _ => {
                return Err(DatasetError::invalid(
                    dir,
                    format!("several scenario files in one folder: {}", ids.join(", ")),
                ))
            }
        };
        let files = ScenarioFiles::new(dir, &id);
        if !files.map_path.is_file() {
            return Err(DatasetError::invalid(
                &files.map_path,
                "map archive missing beside the scenario file",
            ));
        }
        Ok(files)
    }
}

/// Every folder under `root` (itself included) that holds a
/// `scenario_*.parquet`, sorted by path, so a dataset iterates in a fixed order.
pub fn find_scenario_dirs(root: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_owned()];
    while let Some(dir) = stack.pop() {
        let entries = std::fs::read_dir(&dir).map_err(|e| DatasetError::io(&dir, e))?;
        let mut has_scenario = false;
        for entry in entries {
            let entry = entry.map_err(|e| DatasetError::io(&dir, e))?;
            let path = entry.path();
            let file_type = entry.file_type().map_err(|e| DatasetError::io(&path, e))?;
            if file_type.is_dir() {
                stack.push(path);
            } else if entry
                .file_name()
                .to_str()
                .is_some_and(|n| n.starts_with("scenario_") && n.ends_with(".parquet"))
            {
                has_scenario = true;
            }
        }
        if has_scenario {
            out.push(dir);
        }
    }
    out.sort();
    Ok(out)
}

/// Reads the scenario and map of one scenario folder.
pub fn read_scenario_dir(dir: &Path) -> Result<(Av2Scenario, Av2Map), DatasetError> {
    let files = ScenarioFiles::in_dir(dir)?;
    let scenario = read_scenario(&files.scenario_path)?;
    if scenario.scenario_id != files.scenario_id {
        return Err(DatasetError::invalid(
            &files.scenario_path,
            format!(
                "file name says scenario `{}` but its scenario_id column says `{}`",
                files.scenario_id, scenario.scenario_id
            ),
        ));
    }
    let mut map = read_map(&files.map_path)?;
    if files.signals_path.is_file() {
        let text = std::fs::read_to_string(&files.signals_path)
            .map_err(|e| DatasetError::io(&files.signals_path, e))?;
        let states: std::collections::BTreeMap<u64, crate::SignalState> =
            serde_json::from_str(&text)
                .map_err(|e| DatasetError::invalid(&files.signals_path, e.to_string()))?;
        for (id, state) in states {
            if let Some(seg) = map.lane_segments.get_mut(&id) {
                seg.signal = Some(state);
            }
        }
    }
    Ok((scenario, map))
}

/// Writes `scenario` and `map` into the folder `dir` (created if missing) as
/// `scenario_<id>.parquet` and `log_map_archive_<id>.json`. For the AV2
/// layout pass `root.join(&scenario.scenario_id)`. Each file is written to a
/// temporary name and renamed, so a killed run leaves no truncated file.
pub fn write_scenario(
    dir: &Path,
    scenario: &Av2Scenario,
    map: &Av2Map,
) -> Result<ScenarioFiles, DatasetError> {
    let id = &scenario.scenario_id;
    if id.is_empty() || id.contains(['/', '\\']) || id.starts_with('.') {
        return Err(DatasetError::Scenario {
            scenario_id: id.clone(),
            problem: "scenario id must be a non-empty file-name part".to_owned(),
        });
    }
    std::fs::create_dir_all(dir).map_err(|e| DatasetError::io(dir, e))?;
    let files = ScenarioFiles::new(dir, id);
    write_scenario_parquet(&files.scenario_path, scenario)?;
    write_map(&files.map_path, map)?;
    let signals: std::collections::BTreeMap<u64, crate::SignalState> = map
        .lane_segments
        .iter()
        .filter_map(|(id, seg)| seg.signal.map(|s| (*id, s)))
        .collect();
    if !signals.is_empty() {
        write_atomically(&files.signals_path, |f| {
            serde_json::to_writer(std::io::BufWriter::new(f), &signals)
                .map_err(|e| DatasetError::invalid(&files.signals_path, e.to_string()))
        })?;
    }
    Ok(files)
}

/// Reads a scenario folder and converts it at the end of its observed window
/// ([`observed_current_timestep`]): the one-call loader of training and
/// `destine eval`.
pub fn load_sample(dir: &Path) -> Result<crate::sample::TrainSample, DatasetError> {
    let (scenario, map) = read_scenario_dir(dir)?;
    let current = observed_current_timestep(&scenario).ok_or_else(|| DatasetError::Scenario {
        scenario_id: scenario.scenario_id.clone(),
        problem: "focal track has no observed state".to_owned(),
    })?;
    sample_from_scenario(&scenario, &map, current, CenterlineSource::default())
}

/// Writes `bytes` produced by `write` to `path` through a temporary file in the
/// same folder.
pub(crate) fn write_atomically(
    path: &Path,
    write: impl FnOnce(std::fs::File) -> Result<(), DatasetError>,
) -> Result<(), DatasetError> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let file = std::fs::File::create(&tmp).map_err(|e| DatasetError::io(&tmp, e))?;
    if let Err(e) = write(file) {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path).map_err(|e| DatasetError::io(path, e))
}

/// Write one record batch as a SNAPPY-compressed parquet file, atomically.
pub(crate) fn write_parquet(
    path: &Path,
    batch: &arrow::array::RecordBatch,
) -> Result<(), DatasetError> {
    use parquet::arrow::ArrowWriter;
    use parquet::basic::Compression;
    use parquet::file::properties::WriterProperties;
    write_atomically(path, |file| {
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .build();
        let parquet_err = |source| DatasetError::ParquetWrite {
            path: path.to_owned(),
            source,
        };
        let mut writer =
            ArrowWriter::try_new(file, batch.schema(), Some(props)).map_err(parquet_err)?;
        writer.write(batch).map_err(parquet_err)?;
        writer.close().map_err(parquet_err)?;
        Ok(())
    })
}
