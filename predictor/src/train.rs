//! Training (paper section IV-A): AdamW (lr 5e-4, weight decay 1e-4) with
//! cosine annealing per step, batch 32, teacher forcing with ground-truth
//! goals for the first 3/4 of the epochs, gradient-norm clipping,
//! checkpoints that a later run resumes from, selection of the best epoch on
//! validation, per-epoch curves in a CSV, a progress bar with the running
//! loss. The same seed gives the same run.
//!
//! The switches of issue #13 (all off in [`TrainConfig::default`], on in
//! [`TrainConfig::for_preset`]`("cpu2")`): a teacher-forcing schedule that
//! decays per batch ([`TeacherForcingSchedule::LinearDecay`]), a new cosine
//! cycle when teacher forcing ends (`lr_restart_after_tf`), the goal's
//! winner-take-all by goal distance ([`GoalWta::Goal`]), label smoothing,
//! mirror augmentation, no weight decay on norms, biases and embeddings,
//! and every fully observed agent in the loss (`score_all_observed`).
//! Every random choice is drawn from the seed and the step (or epoch and
//! sample), never from a stream, so a resumed run continues bit for bit.

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor, Var};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::config::PredictorConfig;
use crate::features::{build_features, build_targets, TargetBatch};
pub use crate::loss::GoalWta;
use crate::loss::{destine_loss_with, LossOptions, LossParts};
use crate::model::{
    check_same_config, read_weights_file, save_tensors_with, Destine, ForwardOptions, ModelError,
};
use crate::sample::TrainSample;
use crate::trajectory_type::{classify, TrajectoryType};

/// File names inside the output folder.
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
pub const BEST_FILE: &str = "best.safetensors";
pub const CURVES_FILE: &str = "curves.csv";
pub(crate) const TRAIN_STATE_KEY: &str = "destine_train_state";

/// When the decoders get ground-truth goals instead of predicted ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TeacherForcingSchedule {
    /// Every batch of the first `floor(epochs * teacher_forcing_frac)`
    /// epochs (the paper's and the shipped model's).
    #[default]
    Epochs,
    /// Each batch with probability `1 - step / (teacher_forcing_frac *
    /// total_steps)` (linear from 1 down to 0 at that share of the run, 0
    /// after), drawn from the seed and the step.
    LinearDecay,
}

fn default_true() -> bool {
    true
}

/// Optimization settings; defaults are the paper's.
///
/// Fields added after the shipped model carry serde defaults that give the
/// old behaviour, so old checkpoints resume as they were made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub epochs: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    /// Cosine annealing ends here.
    pub min_learning_rate: f64,
    pub weight_decay: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Gradients are scaled down to this global L2 norm.
    pub grad_clip_norm: f64,
    /// Share of the epochs (the first ones) trained with ground-truth goals;
    /// with [`TeacherForcingSchedule::LinearDecay`] the share of the steps
    /// over which the probability decays to 0.
    pub teacher_forcing_frac: f64,
    pub seed: u64,
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// How teacher forcing is scheduled.
    #[serde(default)]
    pub teacher_forcing_schedule: TeacherForcingSchedule,
    /// Start a second cosine cycle (from `learning_rate`) at the step where
    /// teacher forcing ends, the first cycle annealing up to it (SGDR, as
    /// the paper's scheduler); off: one cycle over the whole run.
    #[serde(default)]
    pub lr_restart_after_tf: bool,
    /// Which mode the goal loss trains.
    #[serde(default)]
    pub goal_wta: GoalWta,
    /// Label smoothing of the mode classification (0: hard targets).
    #[serde(default)]
    pub label_smoothing: f64,
    /// Probability that a training sample is reflected about its x axis
    /// ([`TrainSample::mirrored`]) in an epoch, drawn from the seed, the
    /// epoch and the sample's index (0: never).
    #[serde(default)]
    pub mirror_prob: f64,
    /// Weight decay on every variable (true, the shipped model); false:
    /// only on the weight matrices of linear layers, not on norms, biases,
    /// embeddings and position encodings.
    #[serde(default = "default_true")]
    pub weight_decay_norms_and_biases: bool,
    /// Every agent observed at all 50 steps of its window enters the loss
    /// and the validation metrics, scored or not (the harvest scores only
    /// tracks that moved more than 1 m, so stopped vehicles were never
    /// learned; the closed loop scores them).
    #[serde(default)]
    pub score_all_observed: bool,
    /// Loss weight of the agents whose truth manoeuvres: turns, U-turns and
    /// straight runs that end more than 5 m sideways (every trajectory type
    /// but `stationary` and `straight`, [`crate::trajectory_type`]); 1:
    /// every agent alike. Validation is never weighted.
    #[serde(default = "default_one")]
    pub manoeuvre_loss_weight: f64,
}

fn default_one() -> f64 {
    1.0
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 80,
            batch_size: 32,
            learning_rate: 5e-4,
            min_learning_rate: 0.0,
            weight_decay: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            grad_clip_norm: 5.0,
            teacher_forcing_frac: 0.75,
            seed: 42,
            progress: true,
            teacher_forcing_schedule: TeacherForcingSchedule::Epochs,
            lr_restart_after_tf: false,
            goal_wta: GoalWta::Trajectory,
            label_smoothing: 0.0,
            mirror_prob: 0.0,
            weight_decay_norms_and_biases: true,
            score_all_observed: false,
            manoeuvre_loss_weight: 1.0,
        }
    }
}

impl TrainConfig {
    /// The training recipe that goes with a model preset: the defaults for
    /// `paper` and `cpu`; for `cpu2` and `mid` the fixes of issue #13 (teacher forcing
    /// decaying linearly over the first half of the steps, then a new cosine
    /// cycle, goal winner-take-all by goal distance, label smoothing 0.1,
    /// mirroring half the samples, no weight decay on norms, biases and
    /// embeddings, stopped agents in the loss). Epochs, batch size and seed
    /// are the caller's.
    pub fn for_preset(preset: &str) -> Self {
        match preset {
            "cpu2" | "mid" => Self {
                teacher_forcing_frac: 0.5,
                teacher_forcing_schedule: TeacherForcingSchedule::LinearDecay,
                lr_restart_after_tf: true,
                goal_wta: GoalWta::Goal,
                label_smoothing: 0.1,
                mirror_prob: 0.5,
                weight_decay_norms_and_biases: false,
                score_all_observed: true,
                ..Self::default()
            },
            _ => Self::default(),
        }
    }
}

/// Salts of the per-step and per-sample random draws (any odd constants).
const TEACHER_SALT: u64 = 0x5851_f42d_4c95_7f2d;
const DROPOUT_SALT: u64 = 0xd1b5_4a32_d192_ed03;
const MIRROR_SALT: u64 = 0x94d0_49bb_1331_11eb;

/// A uniform draw in [0, 1) that depends only on `seed`, `salt` and `index`.
fn draw(seed: u64, salt: u64, index: u64) -> f64 {
    use rand::Rng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
        seed ^ salt ^ index.wrapping_add(1).wrapping_mul(0x9e37_79b9_7f4a_7c15),
    );
    rng.random::<f64>()
}

/// Whether the variable `name` (of `rank` dimensions) gets weight decay
/// when norms, biases and embeddings are spared: the weight matrices of
/// linear layers only.
pub fn decays_without_norms_and_biases(name: &str, rank: usize) -> bool {
    rank == 2 && name.ends_with(".weight")
}

/// Why training failed.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("tensor op: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("features: {0}")]
    Predict(#[from] crate::PredictError),
    #[error("sample {index}: {source}")]
    Sample {
        index: usize,
        source: crate::sample::SampleError,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("checkpoint {path}: {reason}")]
    BadCheckpoint { path: PathBuf, reason: String },
    #[error("no training samples")]
    NoSamples,
    #[error("loss is not finite ({0}) at step {1}")]
    NonFiniteLoss(f64, usize),
    #[error("training data: {0}")]
    Dataset(#[from] crate::dataset::DatasetError),
    #[error("no sample {index} (the set holds {len})")]
    NoSuchSample { index: usize, len: usize },
}

/// Training samples by index: held in memory (a slice or `Vec`) or read
/// from disk on use ([`crate::dataset::cache::CachedSamples`]), with the
/// same samples in the same order either way.
pub trait SampleSet {
    fn len(&self) -> usize;

    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Sample `index` (`< len()`).
    fn sample(&self, index: usize) -> Result<Cow<'_, TrainSample>, TrainError>;

    /// Checks every sample ([`TrainSample::validate`]).
    fn validate(&self) -> Result<(), TrainError> {
        for index in 0..self.len() {
            self.sample(index)?
                .validate()
                .map_err(|source| TrainError::Sample { index, source })?;
        }
        Ok(())
    }
}

impl SampleSet for [TrainSample] {
    fn len(&self) -> usize {
        <[TrainSample]>::len(self)
    }

    fn sample(&self, index: usize) -> Result<Cow<'_, TrainSample>, TrainError> {
        self.get(index)
            .map(Cow::Borrowed)
            .ok_or(TrainError::NoSuchSample {
                index,
                len: <[TrainSample]>::len(self),
            })
    }
}

/// Several sample sets one after the other: sample `i` of the second set
/// is sample `first.len() + i` here.
pub struct ChainedSamples(pub Vec<Box<dyn SampleSet>>);

impl SampleSet for ChainedSamples {
    fn len(&self) -> usize {
        self.0.iter().map(|s| s.len()).sum()
    }

    fn sample(&self, index: usize) -> Result<Cow<'_, TrainSample>, TrainError> {
        let mut rest = index;
        for set in &self.0 {
            if rest < set.len() {
                return set.sample(rest);
            }
            rest -= set.len();
        }
        Err(TrainError::NoSuchSample {
            index,
            len: self.len(),
        })
    }

    fn validate(&self) -> Result<(), TrainError> {
        let mut first = 0;
        for set in &self.0 {
            set.validate().map_err(|e| match e {
                TrainError::Sample { index, source } => TrainError::Sample {
                    index: first + index,
                    source,
                },
                e => e,
            })?;
            first += set.len();
        }
        Ok(())
    }
}

impl SampleSet for Vec<TrainSample> {
    fn len(&self) -> usize {
        self.as_slice().len()
    }

    fn sample(&self, index: usize) -> Result<Cow<'_, TrainSample>, TrainError> {
        self.as_slice().sample(index)
    }
}

/// The numbers of one epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochStats {
    /// 0-based.
    pub epoch: usize,
    pub train_loss: f64,
    pub val_loss: Option<f64>,
    pub val_min_ade_m: Option<f64>,
    pub val_min_fde_m: Option<f64>,
    /// Learning rate at the end of the epoch.
    pub learning_rate: f64,
    /// Whether any batch of the epoch had ground-truth goals.
    pub teacher_forcing: bool,
    pub wall_s: f64,
    /// Share of the epoch's batches with ground-truth goals.
    #[serde(default)]
    pub teacher_forced_share: f64,
    /// Validation: mean pairwise distance of the K modes' endpoints, metres.
    #[serde(default)]
    pub val_diversity_m: Option<f64>,
}

/// Losses and metrics over a set of samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalStats {
    pub loss: f64,
    pub min_ade_m: f64,
    pub min_fde_m: f64,
    pub num_agents: usize,
    /// Mean over the agents of the mean pairwise distance of the K modes'
    /// endpoints, metres (see [`crate::metrics::mode_diversity`]): near 0
    /// when the modes collapse.
    pub diversity_m: f64,
}

/// What a training step reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepStats {
    pub loss: f64,
    pub grad_norm: f64,
    pub learning_rate: f64,
    pub min_fde_m: f64,
}

/// State saved in the checkpoint beside the weights and moments.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct TrainState {
    next_epoch: usize,
    step: usize,
    history: Vec<EpochStats>,
    best_epoch: Option<usize>,
    best_score: Option<f64>,
    train_config: TrainConfig,
}

/// AdamW (decoupled weight decay) with moments that can be saved.
struct AdamW {
    /// name -> (first, second) moment.
    moments: HashMap<String, (Tensor, Tensor)>,
}

/// The model, the optimizer and the bookkeeping of a training run.
pub struct Trainer {
    model: Destine,
    tc: TrainConfig,
    opt: AdamW,
    /// `(name, var)` sorted by name.
    vars: Vec<(String, Var)>,
    state: TrainState,
    /// Optimizer steps of the whole run (for the cosine schedule).
    total_steps: usize,
    /// Optimizer steps per epoch.
    batches_per_epoch: usize,
    /// Per variable of `vars`: whether it gets weight decay.
    decay: Vec<bool>,
}

fn sorted_vars(model: &Destine) -> Result<Vec<(String, Var)>, TrainError> {
    let data = model
        .varmap()
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("var map lock poisoned".into()))?;
    let mut v: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(v)
}

/// Features and targets for a batch of samples (scored agents only).
pub fn batch_inputs(
    cfg: &PredictorConfig,
    batch: &[&TrainSample],
    dev: &Device,
) -> Result<(crate::features::FeatureBatch, TargetBatch), TrainError> {
    batch_inputs_scoring(cfg, batch, dev, false, 1.0)
}

/// `[N]` which agents of `sample` enter the loss: the scored ones, and with
/// `all_observed` also every agent observed at every history and future step.
pub fn loss_agents(sample: &TrainSample, all_observed: bool) -> Vec<bool> {
    sample
        .scored
        .iter()
        .enumerate()
        .map(|(i, &scored)| {
            scored
                || (all_observed
                    && sample.scene.agents[i].history.iter().all(|s| s.valid)
                    && sample
                        .future
                        .get(i)
                        .is_some_and(|f| f.iter().all(|s| s.valid)))
        })
        .collect()
}

/// [`batch_inputs`], with every fully observed agent in the targets when
/// `all_observed` (see [`TrainConfig::score_all_observed`]) and the agents
/// whose truth manoeuvres weighted by `manoeuvre_weight`
/// ([`TrainConfig::manoeuvre_loss_weight`]).
pub fn batch_inputs_scoring(
    cfg: &PredictorConfig,
    batch: &[&TrainSample],
    dev: &Device,
    all_observed: bool,
    manoeuvre_weight: f64,
) -> Result<(crate::features::FeatureBatch, TargetBatch), TrainError> {
    let scenes: Vec<&crate::Scene> = batch.iter().map(|s| &s.scene).collect();
    let fb = build_features(cfg, &scenes, dev)?;
    let futures: Vec<&[crate::AgentState]> = batch
        .iter()
        .flat_map(|s| s.future.iter().map(|f| f.as_slice()))
        .collect();
    let scored: Vec<bool> = batch
        .iter()
        .flat_map(|s| loss_agents(s, all_observed))
        .collect();
    let mut tgt = build_targets(&fb.frames, &futures, &scored, dev)?;
    if manoeuvre_weight != 1.0 {
        let starts = batch
            .iter()
            .flat_map(|s| s.scene.agents.iter().map(|a| a.current()));
        for ((w, start), future) in tgt.agent_weight_host.iter_mut().zip(starts).zip(&futures) {
            let kind = start.and_then(|s| classify(s, future));
            if kind.is_some_and(TrajectoryType::is_manoeuvre) {
                *w = manoeuvre_weight as f32;
            }
        }
    }
    Ok((fb, tgt))
}

impl Trainer {
    /// A new run from a freshly initialized model (seeded by `tc.seed`).
    pub fn new(
        cfg: &PredictorConfig,
        tc: &TrainConfig,
        num_train: usize,
    ) -> Result<Self, TrainError> {
        let model = Destine::new(cfg, tc.seed, &Device::Cpu)?;
        Self::from_model(model, tc, num_train)
    }

    /// A new run that starts from `model`'s weights.
    pub fn from_model(
        model: Destine,
        tc: &TrainConfig,
        num_train: usize,
    ) -> Result<Self, TrainError> {
        let vars = sorted_vars(&model)?;
        let mut moments = HashMap::new();
        for (name, var) in &vars {
            let z = var.as_tensor().zeros_like()?;
            moments.insert(name.clone(), (z.clone(), z));
        }
        let batches = num_train.div_ceil(tc.batch_size.max(1)).max(1);
        let decay = vars
            .iter()
            .map(|(name, var)| {
                tc.weight_decay_norms_and_biases
                    || decays_without_norms_and_biases(name, var.rank())
            })
            .collect();
        Ok(Self {
            model,
            tc: tc.clone(),
            opt: AdamW { moments },
            vars,
            batches_per_epoch: batches,
            decay,
            state: TrainState {
                next_epoch: 0,
                step: 0,
                history: Vec::new(),
                best_epoch: None,
                best_score: None,
                train_config: tc.clone(),
            },
            total_steps: batches * tc.epochs.max(1),
        })
    }

    /// Resumes from `out_dir/checkpoint.safetensors`; the checkpoint must have
    /// been made under `cfg`. `tc.epochs` may differ (to extend a run).
    pub fn resume(
        out_dir: &Path,
        cfg: &PredictorConfig,
        tc: &TrainConfig,
        num_train: usize,
    ) -> Result<Self, TrainError> {
        let path = out_dir.join(CHECKPOINT_FILE);
        let file = read_weights_file(&path)?;
        if let Some(found) = &file.config {
            check_same_config(cfg, found)?;
        }
        let bad = |reason: String| TrainError::BadCheckpoint {
            path: path.clone(),
            reason,
        };
        let state: TrainState = match file.metadata.get(TRAIN_STATE_KEY) {
            Some(s) => serde_json::from_str(s).map_err(|e| bad(e.to_string()))?,
            None => return Err(bad("no training state".into())),
        };
        let mut model_t = HashMap::new();
        let mut m_t = HashMap::new();
        let mut v_t = HashMap::new();
        for (name, t) in file.tensors {
            if let Some(n) = name.strip_prefix("model.") {
                model_t.insert(n.to_string(), t);
            } else if let Some(n) = name.strip_prefix("adam_m.") {
                m_t.insert(n.to_string(), t);
            } else if let Some(n) = name.strip_prefix("adam_v.") {
                v_t.insert(n.to_string(), t);
            } else {
                return Err(bad(format!("unexpected tensor {name}")));
            }
        }
        let mut model = Destine::new(cfg, tc.seed, &Device::Cpu)?;
        model.assign(&model_t)?;
        let mut trainer = Self::from_model(model, tc, num_train)?;
        for (name, var) in &trainer.vars {
            let (Some(m), Some(v)) = (m_t.remove(name), v_t.remove(name)) else {
                return Err(bad(format!("no optimizer moments for {name}")));
            };
            if m.dims() != var.dims() || v.dims() != var.dims() {
                return Err(bad(format!(
                    "optimizer moments for {name} have the wrong shape"
                )));
            }
            trainer.opt.moments.insert(name.clone(), (m, v));
        }
        trainer.state = TrainState {
            train_config: tc.clone(),
            ..state
        };
        Ok(trainer)
    }

    pub fn model(&self) -> &Destine {
        &self.model
    }

    pub fn into_model(mut self) -> Result<Destine, TrainError> {
        self.model.freeze()?;
        Ok(self.model)
    }

    /// Per-epoch numbers so far.
    pub fn history(&self) -> &[EpochStats] {
        &self.state.history
    }

    /// The next epoch to run (0-based).
    pub fn next_epoch(&self) -> usize {
        self.state.next_epoch
    }

    /// Optimizer steps taken.
    pub fn step_count(&self) -> usize {
        self.state.step
    }

    /// The best epoch so far and its score (validation loss, or training
    /// loss without validation data).
    pub fn best(&self) -> Option<(usize, f64)> {
        self.state.best_epoch.zip(self.state.best_score)
    }

    /// Whether `epoch` uses ground-truth goals under
    /// [`TeacherForcingSchedule::Epochs`] (every batch of it).
    pub fn teacher_forcing(&self, epoch: usize) -> bool {
        (epoch as f64) < self.teacher_forced_epochs() as f64
    }

    /// The epochs with teacher forcing under [`TeacherForcingSchedule::Epochs`].
    fn teacher_forced_epochs(&self) -> usize {
        (self.tc.epochs as f64 * self.tc.teacher_forcing_frac)
            .floor()
            .max(0.0) as usize
    }

    /// Optimizer steps per epoch.
    pub fn batches_per_epoch(&self) -> usize {
        self.batches_per_epoch
    }

    /// Optimizer steps of the whole run.
    pub fn total_steps(&self) -> usize {
        self.total_steps
    }

    /// The first optimizer step without teacher forcing (from there on
    /// none has it): the start of the second cosine cycle with
    /// `lr_restart_after_tf`.
    pub fn teacher_forcing_end_step(&self) -> usize {
        match self.tc.teacher_forcing_schedule {
            TeacherForcingSchedule::Epochs => self.batches_per_epoch * self.teacher_forced_epochs(),
            TeacherForcingSchedule::LinearDecay => self.decay_steps(),
        }
        .min(self.total_steps)
    }

    /// Steps over which [`TeacherForcingSchedule::LinearDecay`] decays.
    fn decay_steps(&self) -> usize {
        (self.total_steps as f64 * self.tc.teacher_forcing_frac.clamp(0.0, 1.0)).round() as usize
    }

    /// The probability that the batch of optimizer step `step` (in `epoch`)
    /// gets ground-truth goals.
    pub fn teacher_forcing_probability(&self, epoch: usize, step: usize) -> f64 {
        match self.tc.teacher_forcing_schedule {
            TeacherForcingSchedule::Epochs => {
                if self.teacher_forcing(epoch) {
                    1.0
                } else {
                    0.0
                }
            }
            TeacherForcingSchedule::LinearDecay => {
                let n = self.decay_steps();
                if n == 0 {
                    0.0
                } else {
                    (1.0 - step as f64 / n as f64).max(0.0)
                }
            }
        }
    }

    /// Whether the batch of optimizer step `step` (in `epoch`) gets
    /// ground-truth goals: a draw from the seed and the step against
    /// [`Self::teacher_forcing_probability`].
    pub fn teacher_forcing_at(&self, epoch: usize, step: usize) -> bool {
        let p = self.teacher_forcing_probability(epoch, step);
        p >= 1.0 || (p > 0.0 && draw(self.tc.seed, TEACHER_SALT, step as u64) < p)
    }

    /// Whether training sample `index` is mirrored in `epoch`.
    pub fn mirrored_in(&self, epoch: usize, index: usize) -> bool {
        self.tc.mirror_prob > 0.0
            && draw(
                self.tc.seed ^ (epoch as u64).wrapping_mul(0xbf58_476d_1ce4_e5b9),
                MIRROR_SALT,
                index as u64,
            ) < self.tc.mirror_prob
    }

    /// Learning rate at optimizer step `step` (cosine annealing; with
    /// `lr_restart_after_tf` two cycles, split where teacher forcing ends).
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        let cosine = |step: usize, len: usize| {
            let frac = (step as f64 / len.max(1) as f64).min(1.0);
            self.tc.min_learning_rate
                + 0.5
                    * (self.tc.learning_rate - self.tc.min_learning_rate)
                    * (1.0 + (std::f64::consts::PI * frac).cos())
        };
        let end = self.teacher_forcing_end_step();
        if self.tc.lr_restart_after_tf && end > 0 && end < self.total_steps {
            if step < end {
                cosine(step, end)
            } else {
                cosine(step - end, self.total_steps - end)
            }
        } else {
            cosine(step, self.total_steps)
        }
    }

    /// The loss options of training (`teacher_forced` as given).
    fn loss_options(&self, teacher_forced: bool) -> LossOptions {
        LossOptions {
            goal_wta: self.tc.goal_wta,
            label_smoothing: self.tc.label_smoothing,
            teacher_forced,
        }
    }

    /// Loss of a batch under the training network (no dropout).
    pub fn loss(
        &self,
        batch: &[&TrainSample],
        teacher_forcing: bool,
    ) -> Result<LossParts, TrainError> {
        self.loss_with(batch, teacher_forcing, None)
    }

    /// Loss of a batch under the training network, with dropout masks from
    /// `dropout_seed`.
    fn loss_with(
        &self,
        batch: &[&TrainSample],
        teacher_forcing: bool,
        dropout_seed: Option<u64>,
    ) -> Result<LossParts, TrainError> {
        let cfg = self.model.config();
        let (fb, tgt) = batch_inputs_scoring(
            cfg,
            batch,
            self.model.device(),
            self.tc.score_all_observed,
            self.tc.manoeuvre_loss_weight,
        )?;
        let opts = ForwardOptions {
            teacher_goal_m: teacher_forcing.then_some(&tgt.goal_m),
            dropout_seed,
        };
        let out = self.model.net().forward_with(&fb, &opts)?;
        Ok(destine_loss_with(
            cfg,
            &out,
            &tgt,
            &self.loss_options(teacher_forcing),
        )?)
    }

    /// One optimizer step on a batch.
    pub fn train_step(
        &mut self,
        batch: &[&TrainSample],
        teacher_forcing: bool,
    ) -> Result<StepStats, TrainError> {
        crate::in_pool(|| self.train_step_in_pool(batch, teacher_forcing))
    }

    fn train_step_in_pool(
        &mut self,
        batch: &[&TrainSample],
        teacher_forcing: bool,
    ) -> Result<StepStats, TrainError> {
        let dropout_seed = (self.model.config().dropout > 0.0).then(|| {
            self.tc.seed
                ^ DROPOUT_SALT
                ^ (self.state.step as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
        });
        let parts = self.loss_with(batch, teacher_forcing, dropout_seed)?;
        let loss = f64::from(parts.total.to_scalar::<f32>()?);
        if !loss.is_finite() {
            return Err(TrainError::NonFiniteLoss(loss, self.state.step));
        }
        let grads = parts.total.backward()?;
        // Global gradient norm for clipping.
        let mut sq = 0.0f64;
        for (_, var) in &self.vars {
            if let Some(g) = grads.get(var.as_tensor()) {
                sq += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
            }
        }
        let norm = sq.sqrt();
        let clip = if norm > self.tc.grad_clip_norm && norm > 0.0 {
            self.tc.grad_clip_norm / norm
        } else {
            1.0
        };
        let lr = self.learning_rate_at(self.state.step);
        self.state.step += 1;
        let t = self.state.step as i32;
        let (b1, b2) = (self.tc.beta1, self.tc.beta2);
        let scale_m = 1.0 / (1.0 - b1.powi(t));
        let scale_v = 1.0 / (1.0 - b2.powi(t));
        for ((name, var), &decays) in self.vars.iter().zip(&self.decay) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let g = (g * clip)?;
            let Some((m, v)) = self.opt.moments.get_mut(name) else {
                continue;
            };
            let next_m = ((&*m * b1)? + (&g * (1.0 - b1))?)?;
            let next_v = ((&*v * b2)? + (g.sqr()? * (1.0 - b2))?)?;
            let step = ((&next_m * scale_m)? / ((&next_v * scale_v)?.sqrt()? + self.tc.eps)?)?;
            let wd = if decays { self.tc.weight_decay } else { 0.0 };
            let theta = (var.as_tensor() * (1.0 - lr * wd))?;
            var.set(&(theta - (step * lr)?)?)?;
            *m = next_m;
            *v = next_v;
        }
        Ok(StepStats {
            loss,
            grad_norm: norm,
            learning_rate: lr,
            min_fde_m: parts.sum_min_fde_m / parts.num_agents.max(1) as f64,
        })
    }

    /// Loss and best-of-K errors over `samples`, predicted goals, inference copy.
    pub fn evaluate(&mut self, samples: &[TrainSample]) -> Result<EvalStats, TrainError> {
        self.model.freeze()?;
        let cfg = self.model.config().clone();
        let opts = self.loss_options(false);
        let (mut loss_sum, mut ade, mut fde, mut n) = (0.0, 0.0, 0.0, 0usize);
        let mut diversity = crate::metrics::MeanAccumulator::default();
        for chunk in samples.chunks(self.tc.batch_size.max(1)) {
            let refs: Vec<&TrainSample> = chunk.iter().collect();
            let scenes: Vec<&crate::Scene> = refs.iter().map(|s| &s.scene).collect();
            let (fb, out) = self.model.forward_scenes(&scenes)?;
            let futures: Vec<&[crate::AgentState]> = refs
                .iter()
                .flat_map(|s| s.future.iter().map(|f| f.as_slice()))
                .collect();
            let scored: Vec<bool> = refs
                .iter()
                .flat_map(|s| loss_agents(s, self.tc.score_all_observed))
                .collect();
            let tgt = build_targets(&fb.frames, &futures, &scored, self.model.device())?;
            let parts = destine_loss_with(&cfg, &out, &tgt, &opts)?;
            let l = f64::from(parts.total.to_scalar::<f32>()?);
            loss_sum += l * parts.num_agents as f64;
            ade += parts.sum_min_ade_m;
            fde += parts.sum_min_fde_m;
            n += parts.num_agents;
            // Diversity of the agents in the loss: endpoints [A, K, 2].
            let (a, k, t, _) = out.traj_m.dims4()?;
            let ends: Vec<f32> = out.traj_m.narrow(2, t - 1, 1)?.flatten_all()?.to_vec1()?;
            for (i, valid) in tgt.valid_host.iter().enumerate().take(a) {
                if !valid.iter().any(|v| *v) {
                    continue;
                }
                let pts: Vec<[f64; 2]> = (0..k)
                    .map(|m| {
                        let o = (i * k + m) * 2;
                        [f64::from(ends[o]), f64::from(ends[o + 1])]
                    })
                    .collect();
                diversity.add(crate::metrics::mode_diversity(&pts));
            }
        }
        let d = n.max(1) as f64;
        Ok(EvalStats {
            loss: loss_sum / d,
            min_ade_m: ade / d,
            min_fde_m: fde / d,
            num_agents: n,
            diversity_m: diversity.mean().unwrap_or(0.0),
        })
    }

    /// Runs one epoch (the next one): shuffled batches, then validation,
    /// checkpoint, best model and curves under `out_dir` (if given).
    pub fn run_epoch<S: SampleSet + ?Sized>(
        &mut self,
        train: &S,
        val: &[TrainSample],
        out_dir: Option<&Path>,
    ) -> Result<EpochStats, TrainError> {
        if train.is_empty() {
            return Err(TrainError::NoSamples);
        }
        let epoch = self.state.next_epoch;
        let t0 = std::time::Instant::now();
        let mut order: Vec<usize> = (0..train.len()).collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
            self.tc.seed ^ (epoch as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15),
        );
        order.shuffle(&mut rng);
        let bs = self.tc.batch_size.max(1);
        let batches = order.len().div_ceil(bs);
        let bar = if self.tc.progress {
            let b = indicatif::ProgressBar::new(batches as u64);
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "epoch {prefix} [{bar:30}] {pos}/{len} {msg} ({eta})",
            ) {
                b.set_style(style);
            }
            b.set_prefix(format!("{}/{}", epoch + 1, self.tc.epochs));
            b
        } else {
            indicatif::ProgressBar::hidden()
        };
        let mut loss_sum = 0.0;
        let mut forced = 0usize;
        let mut lr = self.learning_rate_at(self.state.step);
        for (bi, idx) in order.chunks(bs).enumerate() {
            let samples = idx
                .iter()
                .map(|&i| {
                    let s = train.sample(i)?;
                    Ok(if self.mirrored_in(epoch, i) {
                        Cow::Owned(s.mirrored())
                    } else {
                        s
                    })
                })
                .collect::<Result<Vec<_>, TrainError>>()?;
            let batch: Vec<&TrainSample> = samples.iter().map(AsRef::as_ref).collect();
            let teacher = self.teacher_forcing_at(epoch, self.state.step);
            forced += usize::from(teacher);
            let st = self.train_step(&batch, teacher)?;
            loss_sum += st.loss;
            lr = st.learning_rate;
            bar.set_message(format!("loss {:.3}", loss_sum / (bi + 1) as f64));
            bar.inc(1);
        }
        bar.finish_and_clear();
        let train_loss = loss_sum / batches.max(1) as f64;
        let val_stats = if val.is_empty() {
            None
        } else {
            Some(self.evaluate(val)?)
        };
        let stats = EpochStats {
            epoch,
            train_loss,
            val_loss: val_stats.map(|v| v.loss),
            val_min_ade_m: val_stats.map(|v| v.min_ade_m),
            val_min_fde_m: val_stats.map(|v| v.min_fde_m),
            learning_rate: lr,
            teacher_forcing: forced > 0,
            wall_s: t0.elapsed().as_secs_f64(),
            teacher_forced_share: forced as f64 / batches.max(1) as f64,
            val_diversity_m: val_stats.map(|v| v.diversity_m),
        };
        let score = stats.val_loss.unwrap_or(train_loss);
        let improved = self.state.best_score.is_none_or(|b| score < b);
        if improved {
            self.state.best_score = Some(score);
            self.state.best_epoch = Some(epoch);
        }
        self.state.history.push(stats.clone());
        self.state.next_epoch = epoch + 1;
        if let Some(dir) = out_dir {
            std::fs::create_dir_all(dir).map_err(|source| TrainError::Io {
                path: dir.to_path_buf(),
                source,
            })?;
            if improved {
                self.model.freeze()?;
                self.model.save(&dir.join(BEST_FILE))?;
            }
            self.save_checkpoint(dir)?;
            write_curves(&dir.join(CURVES_FILE), &self.state.history)?;
        }
        Ok(stats)
    }

    /// Runs the remaining epochs; `on_epoch` sees each epoch's numbers.
    pub fn fit<S: SampleSet + ?Sized>(
        &mut self,
        train: &S,
        val: &[TrainSample],
        out_dir: Option<&Path>,
        on_epoch: &mut dyn FnMut(&EpochStats),
    ) -> Result<(), TrainError> {
        train.validate()?;
        // Validation samples are numbered after the training ones.
        for (i, s) in val.iter().enumerate() {
            s.validate().map_err(|source| TrainError::Sample {
                index: train.len() + i,
                source,
            })?;
        }
        while self.state.next_epoch < self.tc.epochs {
            let stats = self.run_epoch(train, val, out_dir)?;
            on_epoch(&stats);
        }
        self.model.freeze()?;
        Ok(())
    }

    /// Writes weights, optimizer moments and the training state.
    pub fn save_checkpoint(&self, out_dir: &Path) -> Result<(), TrainError> {
        let mut tensors = Vec::with_capacity(3 * self.vars.len());
        for (name, var) in &self.vars {
            tensors.push((format!("model.{name}"), var.as_tensor().detach()));
            if let Some((m, v)) = self.opt.moments.get(name) {
                tensors.push((format!("adam_m.{name}"), m.clone()));
                tensors.push((format!("adam_v.{name}"), v.clone()));
            }
        }
        let state = serde_json::to_string(&self.state).map_err(|e| TrainError::BadCheckpoint {
            path: out_dir.join(CHECKPOINT_FILE),
            reason: e.to_string(),
        })?;
        save_tensors_with(
            &out_dir.join(CHECKPOINT_FILE),
            &tensors,
            self.model.config(),
            &[(TRAIN_STATE_KEY.to_string(), state)],
        )?;
        Ok(())
    }
}

/// Writes the per-epoch curves as CSV.
pub fn write_curves(path: &Path, history: &[EpochStats]) -> Result<(), TrainError> {
    let opt = |v: Option<f64>| v.map(|x| format!("{x:.6}")).unwrap_or_default();
    let mut s = String::from(
        "epoch,train_loss,val_loss,val_min_ade_m,val_min_fde_m,learning_rate,teacher_forcing,wall_s,teacher_forced_share,val_diversity_m\n",
    );
    for e in history {
        s.push_str(&format!(
            "{},{:.6},{},{},{},{:.8},{},{:.3},{:.4},{}\n",
            e.epoch,
            e.train_loss,
            opt(e.val_loss),
            opt(e.val_min_ade_m),
            opt(e.val_min_fde_m),
            e.learning_rate,
            e.teacher_forcing,
            e.wall_s,
            e.teacher_forced_share,
            opt(e.val_diversity_m)
        ));
    }
    std::fs::write(path, s).map_err(|source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// What [`train`] returns.
#[derive(Debug)]
pub struct TrainOutcome {
    /// The model after the last epoch.
    pub model: Destine,
    pub history: Vec<EpochStats>,
    pub best_epoch: Option<usize>,
    /// `out_dir/best.safetensors` (config beside it).
    pub best_path: PathBuf,
}

/// Trains a model of `cfg` on `train`, validating on `val`, writing into
/// `out_dir`; with `resume` and a checkpoint there, continues that run, else
/// starts from `init`'s weights (fine-tuning: fresh optimizer and schedule)
/// or from a fresh initialization.
#[allow(clippy::too_many_arguments)] // the data, where, and how to start
pub fn train<S: SampleSet + ?Sized>(
    cfg: &PredictorConfig,
    tc: &TrainConfig,
    train: &S,
    val: &[TrainSample],
    out_dir: &Path,
    resume: bool,
    init: Option<Destine>,
    on_epoch: &mut dyn FnMut(&EpochStats),
) -> Result<TrainOutcome, TrainError> {
    let ckpt = out_dir.join(CHECKPOINT_FILE);
    let mut trainer = if resume && ckpt.exists() {
        Trainer::resume(out_dir, cfg, tc, train.len())?
    } else if let Some(model) = init {
        Trainer::from_model(model, tc, train.len())?
    } else {
        Trainer::new(cfg, tc, train.len())?
    };
    trainer.fit(train, val, Some(out_dir), on_epoch)?;
    let history = trainer.history().to_vec();
    let best_epoch = trainer.best().map(|b| b.0);
    Ok(TrainOutcome {
        model: trainer.into_model()?,
        history,
        best_epoch,
        best_path: out_dir.join(BEST_FILE),
    })
}

/// Training throughput: samples (scenes) per second over `steps` optimizer
/// steps on batches of `batch_size` synthetic scenes of `n_agents` agents
/// each (see [`crate::sample::synthetic_sample`]), after one warm-up step.
pub fn bench_train(
    preset: &str,
    batch_size: usize,
    n_agents: usize,
    steps: usize,
) -> Result<f64, TrainError> {
    let cfg = PredictorConfig::preset(preset).map_err(ModelError::from)?;
    let samples: Vec<TrainSample> = (0..batch_size.max(1))
        .map(|i| crate::sample::synthetic_sample(1000 + i as u64, n_agents))
        .collect();
    let batch: Vec<&TrainSample> = samples.iter().collect();
    let tc = TrainConfig {
        progress: false,
        ..TrainConfig::default()
    };
    let mut trainer = Trainer::new(&cfg, &tc, samples.len())?;
    trainer.train_step(&batch, false)?;
    let t0 = std::time::Instant::now();
    for _ in 0..steps.max(1) {
        trainer.train_step(&batch, false)?;
    }
    Ok((steps.max(1) * batch.len()) as f64 / t0.elapsed().as_secs_f64())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::sample::{motion_zoo, synthetic_sample};

    fn trainer(tc: &TrainConfig, num_train: usize) -> Trainer {
        Trainer::new(&PredictorConfig::cpu(), tc, num_train).unwrap()
    }

    fn quiet() -> TrainConfig {
        TrainConfig {
            progress: false,
            ..TrainConfig::default()
        }
    }

    #[test]
    fn old_train_config_json_reads_with_the_old_behaviour() {
        // A TrainConfig as checkpoints stored it before the new switches.
        let old = r#"{"epochs":12,"batch_size":4,"learning_rate":0.0005,
            "min_learning_rate":0.0,"weight_decay":0.0001,"beta1":0.9,"beta2":0.999,
            "eps":1e-8,"grad_clip_norm":5.0,"teacher_forcing_frac":0.75,"seed":42,
            "progress":true}"#;
        let tc: TrainConfig = serde_json::from_str(old).unwrap();
        assert_eq!(
            tc,
            TrainConfig {
                epochs: 12,
                batch_size: 4,
                ..TrainConfig::default()
            }
        );
        assert_eq!(TrainConfig::for_preset("cpu"), TrainConfig::default());
        assert_eq!(TrainConfig::for_preset("paper"), TrainConfig::default());
        let cpu2 = TrainConfig::for_preset("cpu2");
        assert_ne!(cpu2, TrainConfig::default());
        let back: TrainConfig =
            serde_json::from_str(&serde_json::to_string(&cpu2).unwrap()).unwrap();
        assert_eq!(back, cpu2);
    }

    #[test]
    fn manoeuvring_agents_get_the_manoeuvre_weight() {
        let cfg = PredictorConfig::cpu();
        let zoo = motion_zoo();
        let batch: Vec<&TrainSample> = zoo.iter().collect();
        let (_, plain) = batch_inputs_scoring(&cfg, &batch, &Device::Cpu, false, 1.0).unwrap();
        assert!(plain.agent_weight_host.iter().all(|w| *w == 1.0));
        let (_, tgt) = batch_inputs_scoring(&cfg, &batch, &Device::Cpu, false, 3.0).unwrap();
        let kinds: Vec<Option<TrajectoryType>> = zoo
            .iter()
            .flat_map(|s| s.scene.agents.iter().zip(&s.future))
            .map(|(a, f)| a.current().and_then(|c| classify(c, f)))
            .collect();
        assert_eq!(kinds.len(), tgt.agent_weight_host.len());
        for (kind, w) in kinds.iter().zip(&tgt.agent_weight_host) {
            let expect = if kind.is_some_and(TrajectoryType::is_manoeuvre) {
                3.0
            } else {
                1.0
            };
            assert_eq!(*w, expect, "{kind:?}");
        }
        // The zoo turns and drives straight.
        assert!(tgt.agent_weight_host.contains(&3.0), "{kinds:?}");
        assert!(tgt.agent_weight_host.contains(&1.0), "{kinds:?}");
    }

    #[test]
    fn epoch_schedule_is_the_old_one() {
        let tc = TrainConfig {
            epochs: 4,
            batch_size: 2,
            ..quiet()
        };
        let t = trainer(&tc, 4);
        assert_eq!((t.batches_per_epoch(), t.total_steps()), (2, 8));
        let forced: Vec<bool> = (0..8).map(|s| t.teacher_forcing_at(s / 2, s)).collect();
        assert_eq!(forced, [true, true, true, true, true, true, false, false]);
        assert_eq!(t.teacher_forcing_end_step(), 6);
        // One cosine cycle over the whole run, restart or not at 6.
        let lrs: Vec<f64> = (0..8).map(|s| t.learning_rate_at(s)).collect();
        assert_eq!(lrs[0], tc.learning_rate);
        assert!(lrs.windows(2).all(|w| w[1] < w[0]), "{lrs:?}");
    }

    #[test]
    fn linear_decay_schedule_is_what_it_says() {
        let tc = TrainConfig {
            epochs: 10,
            batch_size: 1,
            teacher_forcing_frac: 0.5,
            teacher_forcing_schedule: TeacherForcingSchedule::LinearDecay,
            ..quiet()
        };
        let t = trainer(&tc, 100);
        assert_eq!(t.total_steps(), 1000);
        assert_eq!(t.teacher_forcing_end_step(), 500);
        let p = |s| t.teacher_forcing_probability(s / 100, s);
        assert_eq!(p(0), 1.0);
        assert!((p(250) - 0.5).abs() < 1e-12);
        assert!((p(400) - 0.2).abs() < 1e-12);
        assert_eq!(p(500), 0.0);
        assert_eq!(p(999), 0.0);
        // The draws follow the probability: every batch at first, about
        // half around the middle of the decay, none after it; the same seed
        // draws the same batches, another seed others.
        let forced = |t: &Trainer, r: std::ops::Range<usize>| -> Vec<bool> {
            r.map(|s| t.teacher_forcing_at(s / 100, s)).collect()
        };
        assert!(forced(&t, 0..1).iter().all(|b| *b));
        let mid = forced(&t, 200..300).iter().filter(|b| **b).count();
        assert!(
            (35..=65).contains(&mid),
            "{mid} of 100 forced around p = 0.5"
        );
        let early = forced(&t, 0..100).iter().filter(|b| **b).count();
        assert!(early >= 80, "{early}");
        assert!(forced(&t, 500..1000).iter().all(|b| !*b));
        assert_eq!(forced(&t, 0..500), forced(&trainer(&tc, 100), 0..500));
        let other = trainer(
            &TrainConfig {
                seed: tc.seed + 1,
                ..tc.clone()
            },
            100,
        );
        assert_ne!(forced(&t, 0..500), forced(&other, 0..500));
    }

    #[test]
    fn learning_rate_restarts_when_teacher_forcing_ends() {
        let base = TrainConfig {
            epochs: 4,
            batch_size: 2,
            ..quiet()
        };
        let plain = trainer(&base, 4);
        let tc = TrainConfig {
            lr_restart_after_tf: true,
            ..base.clone()
        };
        let t = trainer(&tc, 4);
        let lr = |t: &Trainer| -> Vec<f64> { (0..8).map(|s| t.learning_rate_at(s)).collect() };
        let (a, b) = (lr(&plain), lr(&t));
        // Teacher forcing ends at step 6: a first cycle over 0..6, a second
        // from the full rate over 6..8.
        assert_eq!(b[0], tc.learning_rate);
        assert_eq!(b[6], tc.learning_rate);
        assert!(b[5] < 0.1 * tc.learning_rate, "{b:?}");
        assert!(b[6] > 3.0 * a[6], "{a:?} {b:?}");
        assert!((b[3] - 0.5 * tc.learning_rate).abs() < 1e-12);
        // Without teacher forcing there is nothing to restart after.
        let never = trainer(
            &TrainConfig {
                teacher_forcing_frac: 0.0,
                ..tc
            },
            4,
        );
        assert_eq!(lr(&never), a);
    }

    #[test]
    fn chained_sets_number_their_samples_one_after_the_other() {
        let a: Vec<TrainSample> = (0..2).map(|i| synthetic_sample(300 + i, 4)).collect();
        let mut b: Vec<TrainSample> = (0..3).map(|i| synthetic_sample(400 + i, 4)).collect();
        let chain = ChainedSamples(vec![Box::new(a.clone()), Box::new(b.clone())]);
        assert_eq!(chain.len(), 5);
        for (i, want) in a.iter().chain(&b).enumerate() {
            assert_eq!(chain.sample(i).unwrap().as_ref(), want);
        }
        assert!(matches!(
            chain.sample(5),
            Err(TrainError::NoSuchSample { index: 5, len: 5 })
        ));
        chain.validate().unwrap();
        // A broken sample is named by its index in the chain.
        b[1].scored.pop();
        let chain = ChainedSamples(vec![Box::new(a), Box::new(b)]);
        assert!(matches!(
            chain.validate(),
            Err(TrainError::Sample { index: 3, .. })
        ));
    }

    #[test]
    fn mirroring_draws_are_seeded_per_epoch_and_sample() {
        let tc = TrainConfig {
            mirror_prob: 0.5,
            ..quiet()
        };
        let t = trainer(&tc, 10);
        let draws = |t: &Trainer, e: usize| -> Vec<bool> {
            (0..200).map(|i| t.mirrored_in(e, i)).collect()
        };
        let n = draws(&t, 0).iter().filter(|b| **b).count();
        assert!((70..=130).contains(&n), "{n} of 200 mirrored at p = 0.5");
        assert_eq!(draws(&t, 3), draws(&trainer(&tc, 10), 3));
        assert_ne!(draws(&t, 0), draws(&t, 1));
        assert!(draws(&trainer(&quiet(), 10), 0).iter().all(|b| !*b));
    }

    #[test]
    fn decay_spares_norms_biases_and_embeddings() {
        assert!(decays_without_norms_and_biases(
            "encoder.local.agent_lane.ffn.l1.weight",
            2
        ));
        assert!(!decays_without_norms_and_biases(
            "encoder.local.agent_lane.ffn.l1.bias",
            1
        ));
        assert!(!decays_without_norms_and_biases(
            "encoder.local.temporal_ln.weight",
            1
        ));
        assert!(!decays_without_norms_and_biases(
            "encoder.local.kind_embed",
            2
        ));
        assert!(!decays_without_norms_and_biases("intention.pos", 3));
        // With lr * weight_decay = 1 one step zeroes every decayed variable
        // before the Adam update (at most lr per element): the layer norms'
        // gains (initialized to 1) survive only when spared.
        let samples = motion_zoo();
        let batch: Vec<&TrainSample> = samples.iter().collect();
        let gain = |spare: bool| -> f32 {
            let tc = TrainConfig {
                learning_rate: 1e-3,
                weight_decay: 1e3,
                weight_decay_norms_and_biases: !spare,
                ..quiet()
            };
            let mut t = trainer(&tc, samples.len());
            t.train_step(&batch, false).unwrap();
            let (_, v) = t
                .vars
                .iter()
                .find(|(n, _)| n == "encoder.local.temporal_ln.weight")
                .unwrap();
            v.as_tensor()
                .mean_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        };
        let (decayed, spared) = (gain(false), gain(true));
        assert!(decayed.abs() < 2e-3, "{decayed}");
        assert!((spared - 1.0).abs() < 2e-3, "{spared}");
    }

    #[test]
    fn all_observed_agents_enter_the_loss() {
        let mut s = synthetic_sample(3, 6);
        s.scored = vec![true, false, false, true, true, true];
        // Agent 2 is missing its first history step: not fully observed.
        s.scene.agents[2].history[0].valid = false;
        assert_eq!(loss_agents(&s, false), s.scored);
        assert_eq!(
            loss_agents(&s, true),
            vec![true, true, false, true, true, true]
        );
        let batch = [&s];
        let n = |all: bool| {
            let tc = TrainConfig {
                score_all_observed: all,
                ..quiet()
            };
            trainer(&tc, 1).loss(&batch, false).unwrap().num_agents
        };
        assert_eq!((n(false), n(true)), (4, 5));
    }

    #[test]
    fn dropout_and_mirroring_change_training_and_repeat_exactly() {
        let train_set: Vec<TrainSample> = (0..4).map(|i| synthetic_sample(300 + i, 5)).collect();
        let run = |cfg: &PredictorConfig, tc: &TrainConfig| -> Vec<f64> {
            let mut t = Trainer::new(cfg, tc, train_set.len()).unwrap();
            (0..2)
                .map(|_| t.run_epoch(&train_set, &[], None).unwrap().train_loss)
                .collect()
        };
        let tc = TrainConfig {
            epochs: 2,
            batch_size: 2,
            ..quiet()
        };
        let cpu = PredictorConfig::cpu();
        let plain = run(&cpu, &tc);
        let drop_cfg = PredictorConfig {
            dropout: 0.3,
            ..cpu.clone()
        };
        let dropped = run(&drop_cfg, &tc);
        assert_ne!(plain, dropped);
        assert_eq!(dropped, run(&drop_cfg, &tc));
        let mirror_tc = TrainConfig {
            mirror_prob: 0.5,
            ..tc.clone()
        };
        let mirrored = run(&cpu, &mirror_tc);
        assert_ne!(plain, mirrored);
        assert_eq!(mirrored, run(&cpu, &mirror_tc));
    }
}
