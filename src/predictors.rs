//! `--predictor NAME [--weights F]` -> a predictor, and what it is.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use destine_predictor::baseline::{baseline_by_name, BASELINE_NAMES};
use destine_predictor::config::PredictorConfig;
use destine_predictor::lane_snap::{LaneSnap, SnapConfig};
use destine_predictor::model::Destine;
use destine_predictor::{Predictor, PredictorInfo};
use sha2::Digest;

/// The weights `--predictor destine` loads without `--weights`:
/// `$DESTINE_WEIGHTS`, else the shipped ones (config beside them).
pub fn default_weights() -> PathBuf {
    match std::env::var_os("DESTINE_WEIGHTS") {
        Some(p) => PathBuf::from(p),
        None => Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("predictor/weights/destine_cpu2pw.safetensors"),
    }
}

/// The names `--predictor` takes.
pub fn names() -> Vec<&'static str> {
    let mut v = vec!["destine", "destine:PATH", "none"];
    v.extend(BASELINE_NAMES.iter().copied());
    v
}

/// Whether `--predictor` `name` is DESTINE (`destine` or `destine:PATH`).
pub fn is_destine(name: &str) -> bool {
    name == "destine" || name.starts_with("destine:")
}

/// The name of an untrained DESTINE in summaries and tables.
pub const UNTRAINED_NAME: &str = "destine:untrained";

/// A predictor with a description that its loader completed (name, weights
/// file and hash), so that several DESTINE variants (`destine:PATH`) stay
/// apart in suite tables and every summary says what predicted.
struct Described {
    info: PredictorInfo,
    inner: Box<dyn Predictor>,
}

impl Predictor for Described {
    fn name(&self) -> &str {
        &self.info.name
    }

    fn info(&self) -> PredictorInfo {
        self.info.clone()
    }

    fn uses_lanes(&self) -> bool {
        self.inner.uses_lanes()
    }

    fn uses_signals(&self) -> bool {
        self.inner.uses_signals()
    }

    fn predict(
        &self,
        scene: &destine_predictor::Scene,
    ) -> Result<destine_predictor::Prediction, destine_predictor::PredictError> {
        self.inner.predict(scene)
    }
}

/// How `--predictor` is to be built.
#[derive(Debug, Clone, Default)]
pub struct PredictorRequest {
    /// `--weights`: for `destine` only.
    pub weights: Option<PathBuf>,
    /// `--allow-untrained`: run DESTINE on random weights when it has none.
    pub allow_untrained: bool,
    /// `--pedestrian-neighbor-radius-m`: overrides the weights' radius within
    /// which DESTINE's vehicles see pedestrians.
    pub pedestrian_neighbor_radius_m: Option<f64>,
    /// `--lane-snap-m`: DESTINE's vehicle modes are snapped onto the lanes
    /// within this offset (0: not snapped); `None`: the default
    /// ([`SnapConfig::default`]).
    pub lane_snap_m: Option<f64>,
}

impl PredictorRequest {
    /// The lane snapping asked for; `None` for none.
    fn lane_snap(&self) -> anyhow::Result<Option<SnapConfig>> {
        match self.lane_snap_m {
            None => Ok(Some(SnapConfig::default())),
            Some(m) => SnapConfig::with_max_offset(m).context("--lane-snap-m"),
        }
    }

    /// `--weights` only makes sense when some predictor is a plain `destine`.
    pub fn check_against(&self, names: &[String]) -> anyhow::Result<()> {
        if let Some(w) = &self.weights {
            if !names.iter().any(|n| n == "destine") {
                bail!(
                    "--weights {} is for --predictor destine only (given: {}); use \
                     --predictor destine:PATH to name weights per predictor",
                    w.display(),
                    names.join(",")
                );
            }
        }
        let any_destine = names.iter().any(|n| is_destine(n));
        if let Some(r) = self.pedestrian_neighbor_radius_m {
            if !any_destine {
                bail!(
                    "--pedestrian-neighbor-radius-m {r} is for DESTINE only (given: {})",
                    names.join(",")
                );
            }
        }
        if let Some(m) = self.lane_snap_m {
            if !any_destine {
                bail!(
                    "--lane-snap-m {m} is for DESTINE only (given: {})",
                    names.join(",")
                );
            }
        }
        Ok(())
    }
}

/// SHA-256 of a file, hex.
fn sha256_hex(path: &Path) -> anyhow::Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(format!("{:x}", sha2::Sha256::digest(&bytes)))
}

/// DESTINE with the weights at `path`, named `label`, under `req`'s
/// overrides.
fn load_destine(
    path: &Path,
    label: String,
    req: &PredictorRequest,
) -> anyhow::Result<Box<dyn Predictor>> {
    let mut model = Destine::load(path, &candle_core::Device::Cpu)
        .with_context(|| format!("loading DESTINE weights {}", path.display()))?;
    if let Some(r) = req.pedestrian_neighbor_radius_m {
        model = model
            .with_pedestrian_neighbor_radius(r)
            .with_context(|| format!("--pedestrian-neighbor-radius-m {r}"))?;
    }
    let info = PredictorInfo {
        name: label,
        weights: Some(path.display().to_string()),
        weights_sha256: Some(sha256_hex(path)?),
        trained: true,
        ..model.info()
    };
    let described: Box<dyn Predictor> = Box::new(Described {
        info,
        inner: Box::new(model),
    });
    match req.lane_snap()? {
        Some(cfg) => Ok(Box::new(LaneSnap::new(described, cfg))),
        None => Ok(described),
    }
}

/// [`make_with`] for one predictor with `--weights`, `--lane-snap-m` and no
/// untrained DESTINE (`eval`, `bench`).
pub fn make(
    name: &str,
    weights: Option<&Path>,
    lane_snap_m: Option<f64>,
) -> anyhow::Result<Option<Box<dyn Predictor>>> {
    let req = PredictorRequest {
        weights: weights.map(Path::to_path_buf),
        allow_untrained: false,
        pedestrian_neighbor_radius_m: None,
        lane_snap_m,
    };
    req.check_against(&[name.to_string()])?;
    make_with(name, &req)
}

/// Build the predictor `name`; `None` for `none` (run without predicting).
/// `destine` loads `--weights`, else the shipped weights; without either it
/// is refused unless `allow_untrained`, and then runs on random weights
/// named [`UNTRAINED_NAME`]. `destine:PATH` loads the weights at PATH (an
/// ablation variant: its config sits beside it) and is named
/// `destine:<file stem>` in summaries.
pub fn make_with(name: &str, req: &PredictorRequest) -> anyhow::Result<Option<Box<dyn Predictor>>> {
    if let Some(path) = name.strip_prefix("destine:") {
        let path = Path::new(path);
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("weights");
        return load_destine(path, format!("destine:{stem}"), req).map(Some);
    }
    match name {
        "none" => Ok(None),
        "destine" => {
            let path = req.weights.clone().or_else(|| {
                let d = default_weights();
                d.is_file().then_some(d)
            });
            if let Some(p) = path {
                return load_destine(&p, "destine".into(), req).map(Some);
            }
            if !req.allow_untrained {
                bail!(
                    "no DESTINE weights: none at {} and no --weights given. Pass --weights F, \
                     or --allow-untrained to run on random weights (named {UNTRAINED_NAME} \
                     in the summary and the recording)",
                    default_weights().display()
                );
            }
            eprintln!(
                "warning: DESTINE is UNTRAINED (--allow-untrained): predicting with random \
                 weights (cpu preset, seed 0), named {UNTRAINED_NAME}"
            );
            let model = Destine::new(&PredictorConfig::cpu(), 0, &candle_core::Device::Cpu)?;
            let info = PredictorInfo {
                name: UNTRAINED_NAME.into(),
                trained: false,
                ..model.info()
            };
            Ok(Some(Box::new(Described {
                info,
                inner: Box::new(model),
            })))
        }
        other => match baseline_by_name(other) {
            Some(p) => Ok(Some(p)),
            None => bail!(
                "unknown predictor '{other}'; choose one of {}",
                names().join(", ")
            ),
        },
    }
}
