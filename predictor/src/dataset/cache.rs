//! A binary cache of converted samples, so that a training run (and every
//! resume of it) reads a dataset in seconds instead of parsing thousands of
//! parquet files and map JSON archives.
//!
//! ```text
//! root/.destine-cache/<key>/manifest.json    what the shards hold, written last
//! root/.destine-cache/<key>/shard-0000.bin   MessagePack Vec<TrainSample>, fields by name
//! ```
//!
//! A shard is a MessagePack array whose items are the samples, one after
//! the other; [`open_samples_cached`] indexes where each one starts, so that
//! a training set larger than memory is read one sample at a time on use
//! ([`CachedSamples`]) instead of all at once ([`load_samples_cached`]).
//!
//! `<key>` is a SHA-256 over the [`SourceStamp`]s of the scenario folders
//! asked for (relative path, both file sizes and modification times) and
//! [`CACHE_FORMAT`]: a different subset, a re-harvested folder or a new
//! sample layout gets a new key and is converted again. The manifest repeats
//! the stamps, so a key is never trusted on its hash alone. A cache that
//! cannot be written is reported and skipped; the samples are still returned.

use std::borrow::Cow;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::{load_sample, DatasetError, ScenarioFiles};
use crate::sample::TrainSample;
use crate::train::{SampleSet, TrainError};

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

/// The manifest in `dir` when it is of this format and these stamps.
fn read_manifest(dir: &Path, stamps: &[SourceStamp]) -> Option<Manifest> {
    let text = std::fs::read_to_string(dir.join(MANIFEST)).ok()?;
    let manifest: Manifest = serde_json::from_str(&text).ok()?;
    (manifest.format == CACHE_FORMAT && manifest.sources == stamps).then_some(manifest)
}

fn read_cache(dir: &Path, stamps: &[SourceStamp]) -> Option<Vec<TrainSample>> {
    let manifest = read_manifest(dir, stamps)?;
    let mut out = Vec::with_capacity(stamps.len());
    for shard in &manifest.shards {
        let bytes = std::fs::read(dir.join(shard)).ok()?;
        let samples: Vec<TrainSample> = rmp_serde::from_slice(&bytes).ok()?;
        out.extend(samples);
    }
    (out.len() == stamps.len()).then_some(out)
}

/// Where one sample's bytes lie in its shard: offset and length.
type Span = (u64, usize);

fn shard_name(i: usize) -> String {
    format!("shard-{i:04}.bin")
}

/// Writes shard `i` (the MessagePack array of `samples`) and returns where
/// each sample lies in it.
fn write_shard(dir: &Path, i: usize, samples: &[TrainSample]) -> Result<Vec<Span>, String> {
    let name = shard_name(i);
    let encoding = |e: &dyn std::fmt::Display| format!("encoding {name}: {e}");
    let mut bytes = Vec::new();
    let len = u32::try_from(samples.len()).map_err(|e| encoding(&e))?;
    rmp::encode::write_array_len(&mut bytes, len).map_err(|e| encoding(&e))?;
    let mut spans = Vec::with_capacity(samples.len());
    for s in samples {
        let start = bytes.len();
        rmp_serde::encode::write_named(&mut bytes, s).map_err(|e| encoding(&e))?;
        spans.push((start as u64, bytes.len() - start));
    }
    let path = dir.join(&name);
    super::write_atomically(&path, |mut f| {
        std::io::Write::write_all(&mut f, &bytes).map_err(|e| DatasetError::io(&path, e))
    })
    .map_err(|e| e.to_string())?;
    Ok(spans)
}

fn write_manifest(dir: &Path, stamps: &[SourceStamp], shards: usize) -> Result<(), String> {
    let manifest = Manifest {
        format: CACHE_FORMAT,
        sources: stamps.to_vec(),
        shards: (0..shards).map(shard_name).collect(),
    };
    let json = serde_json::to_string(&manifest).map_err(|e| e.to_string())?;
    let path = dir.join(MANIFEST);
    super::write_atomically(&path, |mut f| {
        std::io::Write::write_all(&mut f, json.as_bytes()).map_err(|e| DatasetError::io(&path, e))
    })
    .map_err(|e| e.to_string())
}

fn write_cache(dir: &Path, stamps: &[SourceStamp], samples: &[TrainSample]) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let chunks = samples.chunks(SHARD_SAMPLES);
    let shards = chunks.len();
    for (i, chunk) in chunks.enumerate() {
        write_shard(dir, i, chunk)?;
    }
    write_manifest(dir, stamps, shards)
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

/// The samples of a cache, left on disk and read one at a time on use: a
/// training set that does not fit in memory (session 22's 29,174 harvest
/// windows took ~16 GB as [`TrainSample`]s). Every sample was decoded and
/// checked once when the cache was opened.
#[derive(Debug)]
pub struct CachedSamples {
    dir: PathBuf,
    /// `[shards]` the open shard files and their paths.
    shards: Vec<(std::fs::File, PathBuf)>,
    /// `[samples]` the shard of each sample and where it lies there.
    spans: Vec<(usize, Span)>,
}

impl CachedSamples {
    /// The cache folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Reads and decodes sample `index`.
    pub fn read(&self, index: usize) -> Result<TrainSample, DatasetError> {
        let (shard, (offset, len)) = *self.spans.get(index).ok_or_else(|| {
            DatasetError::invalid(
                &self.dir,
                format!("no sample {index} (the cache holds {})", self.spans.len()),
            )
        })?;
        let (file, path) = &self.shards[shard];
        let mut bytes = vec![0u8; len];
        file.read_exact_at(&mut bytes, offset)
            .map_err(|e| DatasetError::io(path, e))?;
        rmp_serde::from_slice(&bytes)
            .map_err(|e| DatasetError::invalid(path, format!("sample at byte {offset}: {e}")))
    }

    /// Opens the shards of a valid manifest in `dir` and indexes them (None
    /// when anything does not match or does not decode).
    fn open(dir: &Path, stamps: &[SourceStamp]) -> Option<Self> {
        let manifest = read_manifest(dir, stamps)?;
        let indexed = manifest
            .shards
            .par_iter()
            .map(|name| Some((name.clone(), index_shard(&dir.join(name))?)))
            .collect::<Option<Vec<_>>>()?;
        let out = Self::from_spans(dir, indexed).ok()?;
        (out.spans.len() == stamps.len()).then_some(out)
    }

    /// The cache in `dir` of these shards (file name, where its samples lie).
    fn from_spans(dir: &Path, spans: Vec<(String, Vec<Span>)>) -> Result<Self, DatasetError> {
        let mut out = CachedSamples {
            dir: dir.to_path_buf(),
            shards: Vec::with_capacity(spans.len()),
            spans: Vec::new(),
        };
        for (i, (name, shard)) in spans.into_iter().enumerate() {
            let path = dir.join(name);
            let file = std::fs::File::open(&path).map_err(|e| DatasetError::io(&path, e))?;
            out.shards.push((file, path));
            out.spans.extend(shard.into_iter().map(|s| (i, s)));
        }
        Ok(out)
    }
}

impl SampleSet for CachedSamples {
    fn len(&self) -> usize {
        self.spans.len()
    }

    fn sample(&self, index: usize) -> Result<Cow<'_, TrainSample>, TrainError> {
        Ok(Cow::Owned(self.read(index)?))
    }

    /// Checked when the cache was opened.
    fn validate(&self) -> Result<(), TrainError> {
        Ok(())
    }
}

/// Where each sample of a shard lies, every one decoded and checked (None
/// when the shard does not read, decode or check).
fn index_shard(path: &Path) -> Option<Vec<Span>> {
    let bytes = std::fs::read(path).ok()?;
    let mut rest: &[u8] = &bytes;
    let n = rmp::decode::read_array_len(&mut rest).ok()?;
    let mut spans = Vec::with_capacity(n as usize);
    for _ in 0..n {
        let start = bytes.len() - rest.len();
        let sample: TrainSample = rmp_serde::from_read(&mut rest).ok()?;
        sample.validate().ok()?;
        spans.push((start as u64, bytes.len() - rest.len() - start));
    }
    rest.is_empty().then_some(spans)
}

/// The samples of scenario folders `dirs` (under `root`, in this order),
/// left on disk: the cache when one matches, else converted shard by shard
/// (at most one shard's samples in memory) into a new one. Unlike
/// [`load_samples_cached`], a cache that cannot be written is an error, as
/// is a folder that fails to convert or a sample that fails its check.
pub fn open_samples_cached(
    root: &Path,
    dirs: &[PathBuf],
) -> Result<(CachedSamples, CacheOutcome), DatasetError> {
    let stamps = dirs
        .iter()
        .map(|d| source_stamp(root, d))
        .collect::<Result<Vec<_>, _>>()?;
    let dir = cache_dir_for(root, &stamps);
    if let Some(samples) = CachedSamples::open(&dir, &stamps) {
        return Ok((samples, CacheOutcome::Hit(dir)));
    }
    let unwritable = |why: String| DatasetError::invalid(&dir, format!("writing the cache: {why}"));
    std::fs::create_dir_all(&dir).map_err(|e| DatasetError::io(&dir, e))?;
    let mut spans = Vec::new();
    for (i, chunk) in dirs.chunks(SHARD_SAMPLES).enumerate() {
        let samples = chunk
            .par_iter()
            .map(|d| load_sample(d))
            .collect::<Result<Vec<_>, _>>()?;
        for (s, d) in samples.iter().zip(chunk) {
            s.validate()
                .map_err(|e| DatasetError::invalid(d, e.to_string()))?;
        }
        spans.push((
            shard_name(i),
            write_shard(&dir, i, &samples).map_err(unwritable)?,
        ));
    }
    write_manifest(&dir, &stamps, spans.len()).map_err(unwritable)?;
    let samples = CachedSamples::from_spans(&dir, spans)?;
    Ok((samples, CacheOutcome::Written(dir)))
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
        dataset_of(&["a", "b"])
    }

    /// A dataset root with the AV2 sample under each of these ids, each
    /// later copy's tracks 1 m further along x, so that no two samples are
    /// equal.
    fn dataset_of(ids: &[&str]) -> tempfile::TempDir {
        let tmp = tempfile::tempdir().unwrap();
        let src = find_scenario_dirs(&av2_sample_root()).unwrap();
        let (mut scenario, map) = super::super::read_scenario_dir(&src[0]).unwrap();
        for id in ids {
            scenario.scenario_id = (*id).to_owned();
            write_scenario(&tmp.path().join(id), &scenario, &map).unwrap();
            for state in scenario.tracks.iter_mut().flat_map(|t| &mut t.states) {
                state.position_x_m += 1.0;
            }
        }
        tmp
    }

    fn read_all(set: &CachedSamples) -> Vec<TrainSample> {
        (0..set.len()).map(|i| set.read(i).unwrap()).collect()
    }

    #[test]
    fn streamed_samples_are_the_loaded_ones_in_order() {
        let tmp = dataset_of(&["a", "b", "c"]);
        let dirs = find_scenario_dirs(tmp.path()).unwrap();
        let direct: Vec<TrainSample> = dirs.iter().map(|d| load_sample(d).unwrap()).collect();
        assert!(direct[0] != direct[1] && direct[1] != direct[2]);
        // Written by the streaming side, read by both.
        let (set, o1) = open_samples_cached(tmp.path(), &dirs).unwrap();
        assert!(matches!(o1, CacheOutcome::Written(_)), "{o1:?}");
        assert_eq!(set.len(), 3);
        assert_eq!(read_all(&set), direct);
        let (loaded, o2) = load_samples_cached(tmp.path(), &dirs).unwrap();
        assert!(matches!(o2, CacheOutcome::Hit(_)), "{o2:?}");
        assert_eq!(loaded, direct);
        let (again, o3) = open_samples_cached(tmp.path(), &dirs).unwrap();
        assert!(matches!(o3, CacheOutcome::Hit(_)), "{o3:?}");
        assert_eq!(again.sample(2).unwrap().as_ref(), &direct[2]);
        assert!(matches!(
            again.sample(3),
            Err(TrainError::Dataset(DatasetError::Invalid { .. }))
        ));
        // Written by the in-memory side (another subset), read streaming.
        let (_, o4) = load_samples_cached(tmp.path(), &dirs[1..]).unwrap();
        assert!(matches!(o4, CacheOutcome::Written(_)), "{o4:?}");
        let (tail, o5) = open_samples_cached(tmp.path(), &dirs[1..]).unwrap();
        assert!(matches!(o5, CacheOutcome::Hit(_)), "{o5:?}");
        assert_eq!(read_all(&tail), direct[1..]);
    }

    #[test]
    fn training_on_the_streamed_cache_is_the_in_memory_run() {
        use crate::config::PredictorConfig;
        use crate::train::{TrainConfig, Trainer};
        let tmp = dataset_of(&["a", "b", "c", "d"]);
        let dirs = find_scenario_dirs(tmp.path()).unwrap();
        let (streamed, _) = open_samples_cached(tmp.path(), &dirs).unwrap();
        let (in_memory, _) = load_samples_cached(tmp.path(), &dirs).unwrap();
        // cpu2's recipe mirrors some samples, chosen by their index.
        let cfg = PredictorConfig::preset("cpu2").unwrap();
        let tc = TrainConfig {
            epochs: 2,
            batch_size: 2,
            progress: false,
            ..TrainConfig::for_preset("cpu2")
        };
        let run = |set: &dyn SampleSet| {
            let mut t = Trainer::new(&cfg, &tc, set.len()).unwrap();
            let epochs: Vec<f64> = (0..2)
                .map(|_| t.run_epoch(set, &[], None).unwrap().train_loss)
                .collect();
            epochs
        };
        let a = run(&streamed);
        assert!(a.iter().all(|l| l.is_finite()), "{a:?}");
        assert_eq!(a, run(&in_memory));
        // Another order of the same samples is another run.
        let reversed: Vec<TrainSample> = in_memory.iter().rev().cloned().collect();
        assert_ne!(a, run(&reversed));
    }

    #[test]
    fn a_streamed_cache_with_a_bad_shard_is_converted_again() {
        let tmp = dataset();
        let dirs = find_scenario_dirs(tmp.path()).unwrap();
        let (first, o1) = open_samples_cached(tmp.path(), &dirs).unwrap();
        let expected = read_all(&first);
        let shard = first.dir().join("shard-0000.bin");
        // A shard cut short: the last sample would not decode.
        let bytes = std::fs::read(&shard).unwrap();
        std::fs::write(&shard, &bytes[..bytes.len() - 10]).unwrap();
        let (again, o2) = open_samples_cached(tmp.path(), &dirs).unwrap();
        assert!(matches!(o2, CacheOutcome::Written(_)), "{o2:?}");
        assert_eq!(o1, o2);
        assert_eq!(read_all(&again), expected);
        // A file that fails to convert is an error naming it.
        let files = ScenarioFiles::in_dir(&dirs[0]).unwrap();
        std::fs::write(&files.map_path, "{").unwrap();
        let err = open_samples_cached(tmp.path(), &dirs).unwrap_err();
        assert!(
            err.to_string()
                .contains(&files.map_path.display().to_string()),
            "{err}"
        );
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
