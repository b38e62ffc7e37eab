//! `--predictor NAME [--weights F]` -> a predictor.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use destine_predictor::baseline::{baseline_by_name, BASELINE_NAMES};
use destine_predictor::config::PredictorConfig;
use destine_predictor::model::Destine;
use destine_predictor::Predictor;

/// Where the shipped DESTINE weights live (with their config beside them).
pub fn default_weights() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("predictor/weights/destine_cpu.safetensors")
}

/// The names `--predictor` takes.
pub fn names() -> Vec<&'static str> {
    let mut v = vec!["destine", "destine:PATH", "none"];
    v.extend(BASELINE_NAMES.iter().copied());
    v
}

/// A predictor under another name, so that several DESTINE variants
/// (`destine:PATH`) stay apart in suite tables.
struct Labelled {
    label: String,
    inner: Box<dyn Predictor>,
}

impl Predictor for Labelled {
    fn name(&self) -> &str {
        &self.label
    }

    fn predict(
        &self,
        scene: &destine_predictor::Scene,
    ) -> Result<destine_predictor::Prediction, destine_predictor::PredictError> {
        self.inner.predict(scene)
    }
}

/// Build the predictor `name`; `None` for `none` (run without predicting).
/// `destine` loads `weights`, else the shipped weights, else runs with
/// random weights and says so on stderr. `destine:PATH` loads the weights
/// at PATH (an ablation variant: its config sits beside it) and is named
/// `destine:<file stem>` in summaries.
pub fn make(name: &str, weights: Option<&Path>) -> anyhow::Result<Option<Box<dyn Predictor>>> {
    if let Some(path) = name.strip_prefix("destine:") {
        let path = Path::new(path);
        let model = Destine::load(path, &candle_core::Device::Cpu)
            .with_context(|| format!("loading DESTINE weights {}", path.display()))?;
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("weights");
        return Ok(Some(Box::new(Labelled {
            label: format!("destine:{stem}"),
            inner: Box::new(model),
        })));
    }
    match name {
        "none" => Ok(None),
        "destine" => {
            let device = candle_core::Device::Cpu;
            let path = weights.map(Path::to_path_buf).or_else(|| {
                let d = default_weights();
                d.is_file().then_some(d)
            });
            let model = match path {
                Some(p) => Destine::load(&p, &device)
                    .with_context(|| format!("loading DESTINE weights {}", p.display()))?,
                None => {
                    eprintln!(
                        "warning: DESTINE is UNTRAINED: no weights at {} and no --weights given; predicting with random weights (cpu preset, seed 0)",
                        default_weights().display()
                    );
                    Destine::new(&PredictorConfig::cpu(), 0, &device)?
                }
            };
            Ok(Some(Box::new(model)))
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
