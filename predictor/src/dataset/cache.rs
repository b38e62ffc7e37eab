//! A binary cache of converted samples, so that a training run (and every
//! resume of it) reads a dataset in seconds instead of parsing thousands of
//! parquet files and map JSON archives.
//!
//! ```text
//! root/.destine-cache/<key>/manifest.json    what the shards hold, written last
//! root/.destine-cache/<key>/shard-0000.bin   MessagePack Vec<TrainSample>, fields by name
//! ```
//!
//! `<key>` is a SHA-256 over the [`SourceStamp`]s of the scenario folders
//! asked for (relative path, both file sizes and modification times) and
//! [`CACHE_FORMAT`]: a different subset, a re-harvested folder or a new
//! sample layout gets a new key and is converted again. The manifest repeats
//! the stamps, so a key is never trusted on its hash alone. A cache that
//! cannot be written is reported and skipped; the samples are still returned.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::{load_sample, DatasetError, ScenarioFiles};
use crate::sample::TrainSample;

/// Folder under a dataset root that holds its caches.
pub const CACHE_DIR: &str = ".destine-cache";
/// Bumped whenever [`TrainSample`] or the conversion of a scenario folder
/// into one changes, so that old caches are converted again.
pub const CACHE_FORMAT: u32 = 2;
/// Samples per shard (~30-60 MB at harvest sizes).
const SHARD_SAMPLES: usize = 256;
const MANIFEST: &str = "manifest.json";

/// What identifies one scenario folder's content without reading it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SourceStamp {
    /// The folder relative to the dataset root, `/`-separated.
    pub dir: String,
    pub parquet_bytes: u64,
    pub map_bytes: u64,
    /// Modification times, nanoseconds since the Unix epoch (0 when unknown).
    pub parquet_mtime_ns: u128,
    pub map_mtime_ns: u128,
}

#[derive(Debug, Serialize, Deserialize)]
struct Manifest {
    format: u32,
    sources: Vec<SourceStamp>,
    shards: Vec<String>,
}

/// How [`load_samples_cached`] got its samples.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CacheOutcome {
    /// Read from the cache in this folder.
    Hit(PathBuf),
    /// Converted from the scenario folders and written to this folder.
    Written(PathBuf),
    /// Converted; the cache could not be written (why).
    NotWritten(String),
}

fn mtime_ns(meta: &std::fs::Metadata) -> u128 {
    meta.modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos())
}

/// The stamp of scenario folder `dir` (under `root`).
pub fn source_stamp(root: &Path, dir: &Path) -> Result<SourceStamp, DatasetError> {
    let files = ScenarioFiles::in_dir(dir)?;
    let meta = |p: &Path| std::fs::metadata(p).map_err(|e| DatasetError::io(p, e));
    let (pq, map) = (meta(&files.scenario_path)?, meta(&files.map_path)?);
    let rel = dir.strip_prefix(root).unwrap_or(dir);
    Ok(SourceStamp {
        dir: rel
            .components()
            .map(|c| c.as_os_str().to_string_lossy())
            .collect::<Vec<_>>()
            .join("/"),
        parquet_bytes: pq.len(),
        map_bytes: map.len(),
        parquet_mtime_ns: mtime_ns(&pq),
        map_mtime_ns: mtime_ns(&map),
    })
}

/// The cache folder of these stamps under `root`.
pub fn cache_dir_for(root: &Path, stamps: &[SourceStamp]) -> PathBuf {
    let mut h = Sha256::new();
    h.update(CACHE_FORMAT.to_le_bytes());
    for s in stamps {
        h.update(s.dir.as_bytes());
        h.update([0]);
        h.update(s.parquet_bytes.to_le_bytes());
        h.update(s.map_bytes.to_le_bytes());
        h.update(s.parquet_mtime_ns.to_le_bytes());
        h.update(s.map_mtime_ns.to_le_bytes());
    }
    let digest = h.finalize();
    let key: String = digest[..8].iter().map(|b| format!("{b:02x}")).collect();
    root.join(CACHE_DIR).join(key)
}

fn read_cache(dir: &Path, stamps: &[SourceStamp]) -> Option<Vec<TrainSample>> {
    let text = std::fs::read_to_string(dir.join(MANIFEST)).ok()?;
    let manifest: Manifest = serde_json::from_str(&text).ok()?;
    if manifest.format != CACHE_FORMAT || manifest.sources != stamps {
        return None;
    }
    let mut out = Vec::with_capacity(stamps.len());
    for shard in &manifest.shards {
        let bytes = std::fs::read(dir.join(shard)).ok()?;
        let samples: Vec<TrainSample> = rmp_serde::from_slice(&bytes).ok()?;
        out.extend(samples);
    }
    (out.len() == stamps.len()).then_some(out)
}

fn write_cache(dir: &Path, stamps: &[SourceStamp], samples: &[TrainSample]) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut shards = Vec::new();
    for (i, chunk) in samples.chunks(SHARD_SAMPLES).enumerate() {
        let name = format!("shard-{i:04}.bin");
        let bytes = rmp_serde::to_vec_named(chunk).map_err(|e| format!("encoding {name}: {e}"))?;
        let path = dir.join(&name);
        super::write_atomically(&path, |mut f| {
            std::io::Write::write_all(&mut f, &bytes).map_err(|e| DatasetError::io(&path, e))
        })
        .map_err(|e| e.to_string())?;
        shards.push(name);
    }
    let manifest = Manifest {
        format: CACHE_FORMAT,
        sources: stamps.to_vec(),
        shards,
    };
    let json = serde_json::to_string(&manifest).map_err(|e| e.to_string())?;
    let path = dir.join(MANIFEST);
    super::write_atomically(&path, |mut f| {
        std::io::Write::write_all(&mut f, json.as_bytes()).map_err(|e| DatasetError::io(&path, e))
    })
    .map_err(|e| e.to_string())
}

/// The samples of scenario folders `dirs` (under `root`, in this order):
/// from the cache when one matches, else converted ([`load_sample`], in
/// parallel) and cached. A folder that fails to convert is an error naming it.
pub fn load_samples_cached(
    root: &Path,
    dirs: &[PathBuf],
) -> Result<(Vec<TrainSample>, CacheOutcome), DatasetError> {
    let stamps = dirs
        .iter()
        .map(|d| source_stamp(root, d))
        .collect::<Result<Vec<_>, _>>()?;
    let dir = cache_dir_for(root, &stamps);
    if let Some(samples) = read_cache(&dir, &stamps) {
        return Ok((samples, CacheOutcome::Hit(dir)));
    }
    let samples = dirs
        .par_iter()
        .map(|d| load_sample(d))
        .collect::<Result<Vec<_>, _>>()?;
    let outcome = match write_cache(&dir, &stamps, &samples) {
        Ok(()) => CacheOutcome::Written(dir),
        Err(why) => CacheOutcome::NotWritten(why),
    };
    Ok((samples, outcome))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::dataset::{find_scenario_dirs, write_scenario};

    fn av2_sample_root() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/data/av2-sample")
    }

    /// A dataset root with two copies of the AV2 sample under other ids.
    fn dataset() -> tempfile::TempDir {
        let tmp = tempfile::tempdir().unwrap();
        let src = find_scenario_dirs(&av2_sample_root()).unwrap();
        let (mut scenario, map) = super::super::read_scenario_dir(&src[0]).unwrap();
        for id in ["a", "b"] {
            scenario.scenario_id = id.to_owned();
            write_scenario(&tmp.path().join(id), &scenario, &map).unwrap();
        }
        tmp
    }

    #[test]
    fn second_load_hits_the_cache_with_equal_samples() {
        let tmp = dataset();
        let dirs = find_scenario_dirs(tmp.path()).unwrap();
        let (first, o1) = load_samples_cached(tmp.path(), &dirs).unwrap();
        assert!(matches!(o1, CacheOutcome::Written(_)), "{o1:?}");
        let (second, o2) = load_samples_cached(tmp.path(), &dirs).unwrap();
        assert!(matches!(o2, CacheOutcome::Hit(_)), "{o2:?}");
        assert_eq!(first, second);
        let direct: Vec<TrainSample> = dirs.iter().map(|d| load_sample(d).unwrap()).collect();
        assert_eq!(first, direct);
        // The cache folder is not itself a scenario folder.
        assert_eq!(find_scenario_dirs(tmp.path()).unwrap(), dirs);
    }

    #[test]
    fn a_changed_folder_or_subset_is_converted_again() {
        let tmp = dataset();
        let dirs = find_scenario_dirs(tmp.path()).unwrap();
        let (_, o1) = load_samples_cached(tmp.path(), &dirs).unwrap();
        let (_, o2) = load_samples_cached(tmp.path(), &dirs[..1]).unwrap();
        assert!(matches!(o2, CacheOutcome::Written(_)), "{o2:?}");
        assert_ne!(o1, o2);
        // Re-harvesting a folder (here: appending to its map file) changes the key.
        let files = ScenarioFiles::in_dir(&dirs[1]).unwrap();
        let mut text = std::fs::read_to_string(&files.map_path).unwrap();
        text.push('\n');
        std::fs::write(&files.map_path, text).unwrap();
        let (_, o3) = load_samples_cached(tmp.path(), &dirs).unwrap();
        assert!(matches!(o3, CacheOutcome::Written(_)), "{o3:?}");
    }

    #[test]
    fn a_corrupt_shard_is_converted_again_not_trusted() {
        let tmp = dataset();
        let dirs = find_scenario_dirs(tmp.path()).unwrap();
        let (first, o1) = load_samples_cached(tmp.path(), &dirs).unwrap();
        let CacheOutcome::Written(dir) = o1 else {
            panic!("{o1:?}")
        };
        std::fs::write(dir.join("shard-0000.bin"), b"garbage").unwrap();
        let (again, o2) = load_samples_cached(tmp.path(), &dirs).unwrap();
        assert!(matches!(o2, CacheOutcome::Written(_)), "{o2:?}");
        assert_eq!(first, again);
    }
}
