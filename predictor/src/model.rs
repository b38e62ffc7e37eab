//! [`Destine`]: the whole model (paper fig. 2). Encoder -> intention
//! embedding -> goal predictor -> coarse decoder -> fine decoder -> TTA,
//! batched over the agents of many scenes, with world-frame output, the
//! [`Predictor`] trait, and safetensors save/load with the config beside.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor, D};
use candle_nn::{Init, VarBuilder, VarMap};

use crate::config::{ConfigError, PredictorConfig};
use crate::decoder::{anchor_path, CoarseDecoder, FineCondition, FineDecoder};
use crate::encoder::{Encoder, Encoding};
use crate::features::{
    build_features, lane_feature_dim, FeatureBatch, LANE_SIGNAL_FEATURES, LANE_SPEED_FEATURES,
};

/// The lane embedding's first weight `[C, lane_feature_dim]`: a column per
/// lane feature, the groups in [`lane_feature_dim`]'s order (basic,
/// topology, signals, speed limits).
const LANE_EMBED_WEIGHT: &str = "encoder.local.lane_embed.l1.weight";
use crate::goal::{GoalOutput, GoalPredictor};
use crate::nn::{frozen_tensors, positive_scale, softmax_last, LayerNorm, Linear, SeededInit};
use crate::tta::Tta;
use crate::{AgentPrediction, PredictError, Prediction, Predictor, Scene, T_PRED};

/// Metadata key of the config JSON inside a weights file.
pub const CONFIG_METADATA_KEY: &str = "destine_config";

/// Why a model could not be built, saved or loaded.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("config: {0}")]
    Config(#[from] ConfigError),
    #[error("tensor op: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a valid safetensors file (truncated or corrupt): {reason}")]
    CorruptWeights { path: PathBuf, reason: String },
    #[error("{path}: no config beside the weights (expected {config_path} or embedded metadata)")]
    MissingConfig { path: PathBuf, config_path: PathBuf },
    #[error("{path}: config JSON is invalid: {reason}")]
    BadConfigJson { path: PathBuf, reason: String },
    #[error("weights were made under a different config: {differences}")]
    ConfigMismatch { differences: String },
    #[error("{path} is a training checkpoint (weights with optimizer moments and training state), not a weights file: pass the best.safetensors written beside it, or resume training from it with `destine train --resume`")]
    Checkpoint { path: PathBuf },
    #[error("a mean of weights needs at least one model")]
    NoModels,
    #[error("weights file lacks tensor {name}")]
    MissingTensor { name: String },
    #[error("weights file has unexpected tensor {name}")]
    UnexpectedTensor { name: String },
    #[error("tensor {name}: shape {found:?} in file, model expects {expected:?}")]
    ShapeMismatch {
        name: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
}

/// The intention embedding: K one-hot vectors -> linear to C + learnable
/// positional encoding, combined with h_l and h_g into h `[A, K, C]`
/// (a linear layer on the concatenation, written as a sum of three).
#[derive(Debug, Clone)]
pub struct IntentionEmbedding {
    onehot: Linear,
    /// `[1, K, C]`
    pos: Tensor,
    proj_local: Linear,
    proj_global: Linear,
    proj_intent: Linear,
    ln: LayerNorm,
    num_modes: usize,
}

impl IntentionEmbedding {
    pub fn new(cfg: &PredictorConfig, vb: VarBuilder) -> candle_core::Result<Self> {
        let c = cfg.hidden_dim;
        let k = cfg.num_modes;
        Ok(Self {
            onehot: Linear::new(k, c, vb.pp("onehot"))?,
            pos: vb.get_with_hints(
                (1, k, c),
                "pos",
                Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            )?,
            proj_local: Linear::new(c, c, vb.pp("proj_local"))?,
            proj_global: Linear::with_bias(c, c, false, vb.pp("proj_global"))?,
            proj_intent: Linear::with_bias(c, c, false, vb.pp("proj_intent"))?,
            ln: LayerNorm::new(c, vb.pp("ln"))?,
            num_modes: k,
        })
    }

    /// h `[A, K, C]` from h_l, h_g `[A, C]`.
    pub fn forward(&self, enc: &Encoding) -> candle_core::Result<Tensor> {
        let dev = enc.local.device();
        let eye = Tensor::eye(self.num_modes, DType::F32, dev)?.unsqueeze(0)?;
        // I [1, K, C]
        let intent = crate::fused::broadcast_add(&self.onehot.forward(&eye)?, &self.pos)?;
        let agent =
            (self.proj_local.forward(&enc.local)? + self.proj_global.forward(&enc.global)?)?;
        let h = self
            .proj_intent
            .forward(&intent)?
            .broadcast_add(&agent.unsqueeze(1)?)?;
        self.ln.forward(&h)
    }
}

/// Every output of one forward pass, agent frames, `A` agents, `K` modes.
#[derive(Debug, Clone)]
pub struct ModelOutput {
    /// Goals from the goal predictor (none for `goal = none`).
    pub goal: Option<GoalOutput>,
    /// `[A, K, W, 2]` coarse waypoints, metres (none at 0 Hz).
    pub waypoints_m: Option<Tensor>,
    /// `[A, K, T_PRED, 2]` final trajectories, metres.
    pub traj_m: Tensor,
    /// `[A, K, T_PRED, 2]` Laplace scales, metres.
    pub traj_scale_m: Tensor,
    /// `[A, K]` mode logits (fine decoder + goal confidence).
    pub logits: Tensor,
}

impl ModelOutput {
    /// Two outputs over consecutive agents as one.
    fn cat(x: &Self, y: &Self) -> candle_core::Result<Self> {
        let cat = |a: &Tensor, b: &Tensor| Tensor::cat(&[a, b], 0);
        let goal = match (&x.goal, &y.goal) {
            (Some(a), Some(b)) => Some(GoalOutput {
                mean_m: cat(&a.mean_m, &b.mean_m)?,
                scale_m: cat(&a.scale_m, &b.scale_m)?,
                logit: cat(&a.logit, &b.logit)?,
            }),
            _ => None,
        };
        let waypoints_m = match (&x.waypoints_m, &y.waypoints_m) {
            (Some(a), Some(b)) => Some(cat(a, b)?),
            _ => None,
        };
        Ok(Self {
            goal,
            waypoints_m,
            traj_m: cat(&x.traj_m, &y.traj_m)?,
            traj_scale_m: cat(&x.traj_scale_m, &y.traj_scale_m)?,
            logits: cat(&x.logits, &y.logits)?,
        })
    }

    /// `[A, K]` mode probabilities.
    pub fn probabilities(&self) -> candle_core::Result<Tensor> {
        softmax_last(&self.logits)
    }
}

/// What a training forward pass adds to an inference one.
#[derive(Debug, Clone, Copy, Default)]
pub struct ForwardOptions<'a> {
    /// `[A, 2]` ground-truth goals (agent frame, metres) fed to the waypoint
    /// decoder (and through the anchor path the fine one) instead of the
    /// predicted ones: teacher forcing.
    pub teacher_goal_m: Option<&'a Tensor>,
    /// Seed of the dropout masks of [`PredictorConfig::dropout`]; `None`:
    /// no dropout (inference, validation).
    pub dropout_seed: Option<u64>,
}

/// Decorrelates the dropout masks of h_l and h_g drawn from one seed.
const GLOBAL_DROPOUT_SALT: u64 = 0x6a09_e667_f3bc_c908;

/// The network, built from a [`VarBuilder`].
#[derive(Debug, Clone)]
pub struct DestineNet {
    encoder: Encoder,
    intention: IntentionEmbedding,
    goal: Option<GoalPredictor>,
    coarse: Option<CoarseDecoder>,
    fine: FineDecoder,
    tta: Option<Tta>,
    /// Future steps (1-based) of the waypoints.
    waypoint_steps: Vec<usize>,
    /// Dropout rate on h_l and h_g in training passes.
    dropout: f64,
}

impl DestineNet {
    pub fn new(cfg: &PredictorConfig, vb: VarBuilder) -> candle_core::Result<Self> {
        let goal = GoalPredictor::new(cfg, vb.pp("goal"))?;
        let with_goal = goal.is_some();
        let coarse = if cfg.waypoint_rate_hz > 0 {
            Some(CoarseDecoder::new(cfg, with_goal, vb.pp("coarse"))?)
        } else {
            None
        };
        let cond = match (&coarse, with_goal) {
            (Some(_), _) => FineCondition::Waypoints(cfg.num_waypoints()),
            (None, true) => FineCondition::Goal,
            (None, false) => FineCondition::None,
        };
        Ok(Self {
            encoder: Encoder::new(cfg, vb.pp("encoder"))?,
            intention: IntentionEmbedding::new(cfg, vb.pp("intention"))?,
            goal,
            coarse,
            fine: FineDecoder::new(cfg, cond, vb.pp("fine"))?,
            tta: Tta::new(cfg, vb.pp("tta"))?,
            waypoint_steps: cfg.waypoint_steps(),
            dropout: cfg.dropout,
        })
    }

    /// One forward pass without dropout. `teacher_goal_m` `[A, 2]` (agent
    /// frame): ground-truth goals fed to the waypoint decoder instead of the
    /// predicted ones (teacher forcing).
    pub fn forward(
        &self,
        fb: &FeatureBatch,
        teacher_goal_m: Option<&Tensor>,
    ) -> candle_core::Result<ModelOutput> {
        self.forward_with(
            fb,
            &ForwardOptions {
                teacher_goal_m,
                dropout_seed: None,
            },
        )
    }

    /// One forward pass with the training options of `opts`.
    pub fn forward_with(
        &self,
        fb: &FeatureBatch,
        opts: &ForwardOptions<'_>,
    ) -> candle_core::Result<ModelOutput> {
        let teacher_goal_m = opts.teacher_goal_m;
        let mut enc = self.encoder.forward(fb)?;
        if let Some(seed) = opts.dropout_seed.filter(|_| self.dropout > 0.0) {
            enc = Encoding {
                local: crate::nn::dropout(&enc.local, self.dropout, seed)?,
                global: crate::nn::dropout(&enc.global, self.dropout, seed ^ GLOBAL_DROPOUT_SALT)?,
            };
        }
        let a = fb.num_agents();
        if crate::split_for_threads(a, &enc.local) && teacher_goal_m.is_none() {
            let (x, y) = crate::in_halves(a, |start, n| self.decode(&enc, fb, start, n, None))?;
            return ModelOutput::cat(&x, &y);
        }
        self.decode(&enc, fb, 0, a, teacher_goal_m)
    }

    /// Everything after the encoder for agents `start..start + n` (each
    /// agent's intentions, goals and trajectories read only its own rows):
    /// `teacher_goal_m` `[n, 2]`.
    fn decode(
        &self,
        enc: &Encoding,
        fb: &FeatureBatch,
        start: usize,
        n: usize,
        teacher_goal_m: Option<&Tensor>,
    ) -> candle_core::Result<ModelOutput> {
        let enc = Encoding {
            local: enc.local.narrow(0, start, n)?,
            global: enc.global.narrow(0, start, n)?,
        };
        let history_m = fb.history_m.narrow(0, start, n)?;
        let history_valid = fb.history_valid.narrow(0, start, n)?;
        // h [A, K, C]
        let h = self.intention.forward(&enc)?;
        let (a, k, _) = h.dims3()?;
        let goal = match &self.goal {
            Some(g) => Some(g.forward(&h, &enc)?),
            None => None,
        };
        // [A, K, 2]
        let goal_in = match (teacher_goal_m, &goal) {
            (Some(t), Some(_)) => Some(t.unsqueeze(1)?.broadcast_as((a, k, 2))?.contiguous()?),
            (None, Some(g)) => Some(g.mean_m.clone()),
            (_, None) => None,
        };
        let waypoints_m = match &self.coarse {
            Some(c) => Some(c.forward(&h, goal_in.as_ref())?),
            None => None,
        };
        let cond = match (&waypoints_m, &goal_in) {
            (Some(w), _) => Some(w.flatten_from(2)?),
            (None, Some(g)) => Some(g.clone()),
            (None, None) => None,
        };
        let anchor = anchor_path(waypoints_m.as_ref(), &self.waypoint_steps, goal_in.as_ref())?;
        let fine = self.fine.forward(&h, cond.as_ref(), anchor.as_ref())?;
        let raw = match &self.tta {
            Some(t) => t.forward(&fine.raw, &history_m, &history_valid)?,
            None => fine.raw,
        };
        let traj_m = raw.narrow(D::Minus1, 0, 2)?;
        let traj_scale_m = positive_scale(&raw.narrow(D::Minus1, 2, 2)?)?;
        let logits = match &goal {
            Some(g) => (fine.logit + &g.logit)?,
            None => fine.logit,
        };
        Ok(ModelOutput {
            goal,
            waypoints_m,
            traj_m,
            traj_scale_m,
            logits,
        })
    }
}

/// The DESTINE predictor: config, variables, and the network over them.
pub struct Destine {
    cfg: PredictorConfig,
    device: Device,
    varmap: VarMap,
    net: DestineNet,
    /// A copy over plain tensors (fused kernels, no graph) for inference;
    /// refreshed by [`Destine::freeze`].
    frozen: Option<DestineNet>,
}

impl std::fmt::Debug for Destine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Destine")
            .field("preset", &self.cfg.preset)
            .field("num_parameters", &self.num_parameters())
            .finish()
    }
}

impl Destine {
    /// A freshly initialized model; the same seed gives the same weights.
    pub fn new(cfg: &PredictorConfig, seed: u64, device: &Device) -> Result<Self, ModelError> {
        cfg.validate()?;
        let varmap = VarMap::new();
        let vb = SeededInit::var_builder(&varmap, seed, device);
        let net = DestineNet::new(cfg, vb)?;
        let mut model = Self {
            cfg: cfg.clone(),
            device: device.clone(),
            varmap,
            net,
            frozen: None,
        };
        model.freeze()?;
        Ok(model)
    }

    pub fn config(&self) -> &PredictorConfig {
        &self.cfg
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The trainable variables.
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// The network over the trainable variables (use for training).
    pub fn net(&self) -> &DestineNet {
        &self.net
    }

    /// Total number of scalar parameters.
    pub fn num_parameters(&self) -> usize {
        self.varmap.all_vars().iter().map(|v| v.elem_count()).sum()
    }

    /// `(name, tensor)` of every variable, sorted by name.
    pub fn named_tensors(&self) -> Result<Vec<(String, Tensor)>, ModelError> {
        let mut v: Vec<(String, Tensor)> = frozen_tensors(&self.varmap)?.into_iter().collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(v)
    }

    /// Rebuilds the inference copy from the current variables. Call after
    /// training steps and before predicting.
    pub fn freeze(&mut self) -> Result<(), ModelError> {
        let tensors = frozen_tensors(&self.varmap)?;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &self.device);
        self.frozen = Some(DestineNet::new(&self.cfg, vb)?);
        Ok(())
    }

    /// Forward pass over scenes with the inference copy.
    pub fn forward_scenes(
        &self,
        scenes: &[&Scene],
    ) -> Result<(FeatureBatch, ModelOutput), PredictError> {
        let fb = build_features(&self.cfg, scenes, &self.device)?;
        let net = self.frozen.as_ref().unwrap_or(&self.net);
        let out = crate::in_pool(|| net.forward(&fb, None))
            .map_err(|e| PredictError::Model(e.to_string()))?;
        Ok((fb, out))
    }

    /// Predicts every agent of every scene in one batched forward pass.
    pub fn predict_batch(&self, scenes: &[&Scene]) -> Result<Vec<Prediction>, PredictError> {
        let mut preds: Vec<Prediction> = scenes.iter().map(|_| Prediction::default()).collect();
        if scenes.iter().all(|s| s.agents.is_empty()) {
            return Ok(preds);
        }
        let (fb, out) = self.forward_scenes(scenes)?;
        let model_err = |e: candle_core::Error| PredictError::Model(e.to_string());
        let host = |t: &Tensor| -> Result<Vec<f32>, PredictError> {
            t.flatten_all()
                .and_then(|t| t.to_vec1::<f32>())
                .map_err(model_err)
        };
        let k = self.cfg.num_modes;
        let traj = host(&out.traj_m)?;
        let scale = host(&out.traj_scale_m)?;
        let probs = host(&out.probabilities().map_err(model_err)?)?;
        let (goals, goals_per_mode) = match (&out.waypoints_m, &out.goal) {
            (Some(w), _) => {
                let nw = w.dim(2).map_err(model_err)?;
                let last = w.narrow(2, nw - 1, 1).map_err(model_err)?;
                (Some(host(&last)?), true)
            }
            (None, Some(g)) => (Some(host(&g.mean_m)?), true),
            (None, None) => (None, false),
        };
        let (waypoints, nw) = match &out.waypoints_m {
            Some(w) => (Some(host(w)?), w.dim(2).map_err(model_err)?),
            None => (None, 0),
        };
        for (gi, &(si, ai)) in fb.agent_ids.iter().enumerate() {
            let fr = fb.frames[gi];
            let agent = &scenes[si].agents[ai];
            let mut modes = Vec::with_capacity(k);
            let mut scales = Vec::with_capacity(k);
            let mut gs = Vec::new();
            let mut wps = Vec::new();
            for m in 0..k {
                let base = (gi * k + m) * T_PRED * 2;
                let pts: Vec<[f64; 2]> = (0..T_PRED)
                    .map(|t| {
                        let o = base + 2 * t;
                        fr.world_from_agent([f64::from(traj[o]), f64::from(traj[o + 1])])
                    })
                    .collect();
                let sc: Vec<[f64; 2]> = (0..T_PRED)
                    .map(|t| {
                        let o = base + 2 * t;
                        fr.world_scale_from_agent([f64::from(scale[o]), f64::from(scale[o + 1])])
                    })
                    .collect();
                modes.push(pts);
                scales.push(sc);
                if let (Some(g), true) = (&goals, goals_per_mode) {
                    let o = (gi * k + m) * 2;
                    gs.push(fr.world_from_agent([f64::from(g[o]), f64::from(g[o + 1])]));
                }
                if let Some(w) = &waypoints {
                    let wb = (gi * k + m) * nw * 2;
                    wps.push(
                        (0..nw)
                            .map(|j| {
                                let o = wb + 2 * j;
                                fr.world_from_agent([f64::from(w[o]), f64::from(w[o + 1])])
                            })
                            .collect(),
                    );
                }
            }
            let p: Vec<f64> = (0..k).map(|m| f64::from(probs[gi * k + m])).collect();
            let total: f64 = p.iter().sum();
            let probabilities = p.iter().map(|x| x / total).collect();
            preds[si].agents.push(AgentPrediction {
                id: agent.id.clone(),
                modes,
                scales_m: scales,
                probabilities,
                goals: gs,
                waypoints: wps,
            });
        }
        Ok(preds)
    }

    /// The config file written beside `weights`: `x.safetensors` -> `x.config.json`.
    pub fn config_path(weights: &Path) -> PathBuf {
        weights.with_extension("config.json")
    }

    /// Writes the weights (safetensors, config embedded as metadata) and the
    /// config as JSON beside them.
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        save_tensors(path, &self.named_tensors()?, &self.cfg)?;
        let json =
            serde_json::to_string_pretty(&self.cfg).map_err(|e| ModelError::BadConfigJson {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?;
        let cpath = Self::config_path(path);
        std::fs::write(&cpath, json).map_err(|source| ModelError::Io {
            path: cpath,
            source,
        })
    }

    /// Loads weights under the config saved beside (or inside) them.
    pub fn load(path: &Path, device: &Device) -> Result<Self, ModelError> {
        let file = read_model_weights(path)?;
        let cpath = Self::config_path(path);
        let cfg = match std::fs::read_to_string(&cpath) {
            Ok(s) => serde_json::from_str(&s).map_err(|e| ModelError::BadConfigJson {
                path: cpath.clone(),
                reason: e.to_string(),
            })?,
            Err(_) => file.config.clone().ok_or(ModelError::MissingConfig {
                path: path.to_path_buf(),
                config_path: cpath,
            })?,
        };
        Self::from_file(file, &cfg, device)
    }

    /// Loads weights that must have been made under `cfg`; a file made under
    /// another config is [`ModelError::ConfigMismatch`].
    pub fn load_with_config(
        path: &Path,
        cfg: &PredictorConfig,
        device: &Device,
    ) -> Result<Self, ModelError> {
        let file = read_model_weights(path)?;
        Self::from_file(file, cfg, device)
    }

    fn from_file(
        file: WeightsFile,
        cfg: &PredictorConfig,
        device: &Device,
    ) -> Result<Self, ModelError> {
        if let Some(found) = &file.config {
            check_same_config(cfg, found)?;
        }
        let mut model = Self::new(cfg, 0, device)?;
        model.assign(&file.tensors)?;
        Ok(model)
    }

    /// The parameter-wise mean of `models`, all made under one config: a
    /// "model soup" (Wortsman et al., 2022). Fine-tunes of one start lie in
    /// one basin, so their mean is a working model; whether it beats them
    /// is for validation to say. An empty list is [`ModelError::NoModels`];
    /// models under different configs are [`ModelError::ConfigMismatch`].
    pub fn mean_of(models: &[Destine]) -> Result<Self, ModelError> {
        let Some(first) = models.first() else {
            return Err(ModelError::NoModels);
        };
        let mut sums: HashMap<String, Tensor> = first.named_tensors()?.into_iter().collect();
        for model in &models[1..] {
            check_same_config(first.config(), model.config())?;
            for (name, t) in model.named_tensors()? {
                let Some(sum) = sums.get_mut(&name) else {
                    return Err(ModelError::UnexpectedTensor { name });
                };
                *sum = sum.add(&t)?;
            }
        }
        let n = models.len() as f64;
        let mut means = HashMap::with_capacity(sums.len());
        for (name, sum) in sums {
            means.insert(name, (sum / n)?);
        }
        let mut out = Self::new(first.config(), 0, first.device())?;
        out.assign(&means)?;
        Ok(out)
    }

    /// This model with `lane_features.signals` turned on: the lane
    /// embedding's input grows by the [`LANE_SIGNAL_FEATURES`] signal
    /// features, their weights zero, so the grown model predicts what this one
    /// does until it is trained. A model that has them already is returned as
    /// it is.
    pub fn with_lane_signals(self) -> Result<Self, ModelError> {
        if self.cfg.lane_features.signals {
            return Ok(self);
        }
        let mut cfg = self.cfg.clone();
        cfg.lane_features.signals = true;
        // The signal group goes in before the speed limits, if any.
        let speed = if self.cfg.lane_features.speed_limits {
            LANE_SPEED_FEATURES
        } else {
            0
        };
        let at = lane_feature_dim(&self.cfg) - speed;
        self.grown_lane_input(cfg, at, LANE_SIGNAL_FEATURES)
    }

    /// This model with `lane_features.speed_limits` turned on, grown as
    /// [`Destine::with_lane_signals`] is by the [`LANE_SPEED_FEATURES`]
    /// speed-limit features (the last group): it predicts as before until it
    /// is trained.
    pub fn with_lane_speed_limits(self) -> Result<Self, ModelError> {
        if self.cfg.lane_features.speed_limits {
            return Ok(self);
        }
        let mut cfg = self.cfg.clone();
        cfg.lane_features.speed_limits = true;
        let at = lane_feature_dim(&self.cfg);
        self.grown_lane_input(cfg, at, LANE_SPEED_FEATURES)
    }

    /// This model's weights under `cfg`, the lane embedding's input grown by
    /// `width` zero columns inserted at column `at`.
    fn grown_lane_input(
        self,
        cfg: PredictorConfig,
        at: usize,
        width: usize,
    ) -> Result<Self, ModelError> {
        let mut tensors = frozen_tensors(&self.varmap)?;
        let name = LANE_EMBED_WEIGHT.to_string();
        let w = tensors
            .get(&name)
            .ok_or_else(|| ModelError::MissingTensor { name: name.clone() })?;
        let (out_dim, in_dim) = w.dims2()?;
        let pad = Tensor::zeros((out_dim, width), w.dtype(), w.device())?;
        let grown = Tensor::cat(
            &[&w.narrow(1, 0, at)?, &pad, &w.narrow(1, at, in_dim - at)?],
            1,
        )?;
        tensors.insert(name, grown);
        let mut model = Self::new(&cfg, 0, &self.device)?;
        model.assign(&tensors)?;
        Ok(model)
    }

    /// This model with `lanes_keep_crossings` turned on: the same weights,
    /// shown the pedestrian crossings among its lane vectors too (only the
    /// feature building reads the switch; the network is unchanged).
    pub fn with_lane_crossings(mut self) -> Self {
        self.cfg.lanes_keep_crossings = true;
        self
    }

    /// This model with vehicles shown only the pedestrians within `radius_m`
    /// as neighbours ([`PredictorConfig::pedestrian_neighbor_radius_m`]; only
    /// the feature building reads it).
    pub fn with_pedestrian_neighbor_radius(mut self, radius_m: f64) -> Result<Self, ModelError> {
        self.cfg.pedestrian_neighbor_radius_m = Some(radius_m);
        self.cfg.validate()?;
        Ok(self)
    }

    /// This model with vehicles shown only the pedestrians on the roadway as
    /// neighbours ([`PredictorConfig::pedestrian_neighbors_on_roadway`];
    /// only the feature building reads it).
    pub fn with_pedestrian_neighbors_on_roadway(mut self, on_roadway: bool) -> Self {
        self.cfg.pedestrian_neighbors_on_roadway = on_roadway;
        self
    }

    /// Sets every variable from `tensors` (names as [`Destine::named_tensors`]);
    /// missing, extra or mis-shaped tensors are errors.
    pub fn assign(&mut self, tensors: &HashMap<String, Tensor>) -> Result<(), ModelError> {
        {
            let data = self
                .varmap
                .data()
                .lock()
                .map_err(|_| candle_core::Error::Msg("var map lock poisoned".into()))?;
            let mut names: Vec<&String> = data.keys().collect();
            names.sort();
            for name in names {
                let Some(t) = tensors.get(name) else {
                    return Err(ModelError::MissingTensor { name: name.clone() });
                };
                let var = &data[name];
                if t.dims() != var.dims() {
                    return Err(ModelError::ShapeMismatch {
                        name: name.clone(),
                        expected: var.dims().to_vec(),
                        found: t.dims().to_vec(),
                    });
                }
            }
            let mut extra: Vec<&String> =
                tensors.keys().filter(|n| !data.contains_key(*n)).collect();
            extra.sort();
            if let Some(name) = extra.first() {
                return Err(ModelError::UnexpectedTensor {
                    name: (*name).clone(),
                });
            }
            for (name, var) in data.iter() {
                if let Some(t) = tensors.get(name) {
                    var.set(&t.to_dtype(DType::F32)?.to_device(&self.device)?)?;
                }
            }
        }
        self.freeze()
    }
}

impl Predictor for Destine {
    fn name(&self) -> &str {
        "destine"
    }

    fn uses_signals(&self) -> bool {
        self.config().lane_features.signals
    }

    /// Preset and size; whoever loaded the weights adds their file, hash and
    /// whether they were trained.
    fn info(&self) -> crate::PredictorInfo {
        crate::PredictorInfo {
            name: self.name().to_string(),
            preset: Some(self.config().preset.clone()),
            pedestrian_neighbor_radius_m: self.config().pedestrian_neighbor_radius_m,
            pedestrian_neighbors_on_roadway: self.config().pedestrian_neighbors_on_roadway,
            parameters: self.num_parameters(),
            ..crate::PredictorInfo::default()
        }
    }

    fn predict(&self, scene: &Scene) -> Result<Prediction, PredictError> {
        let mut v = self.predict_batch(&[scene])?;
        Ok(v.pop().unwrap_or_default())
    }
}

/// A weights file read into memory.
pub(crate) struct WeightsFile {
    pub tensors: HashMap<String, Tensor>,
    pub config: Option<PredictorConfig>,
    pub metadata: HashMap<String, String>,
}

/// Reads a weights file for inference; a training checkpoint is
/// [`ModelError::Checkpoint`].
fn read_model_weights(path: &Path) -> Result<WeightsFile, ModelError> {
    let file = read_weights_file(path)?;
    if file.metadata.contains_key(crate::train::TRAIN_STATE_KEY) {
        return Err(ModelError::Checkpoint {
            path: path.to_path_buf(),
        });
    }
    Ok(file)
}

/// Reads and checks a safetensors file.
pub(crate) fn read_weights_file(path: &Path) -> Result<WeightsFile, ModelError> {
    let bytes = std::fs::read(path).map_err(|source| ModelError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let corrupt = |reason: String| ModelError::CorruptWeights {
        path: path.to_path_buf(),
        reason,
    };
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| corrupt(e.to_string()))?;
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| corrupt(e.to_string()))?;
    let metadata = meta.metadata().clone().unwrap_or_default();
    let config = match metadata.get(CONFIG_METADATA_KEY) {
        Some(s) => Some(
            serde_json::from_str(s).map_err(|e| ModelError::BadConfigJson {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?,
        ),
        None => None,
    };
    let mut tensors = HashMap::new();
    for (name, view) in st.tensors() {
        let t = candle_core::safetensors::Load::load(&view, &Device::Cpu)
            .map_err(|e| corrupt(format!("tensor {name}: {e}")))?;
        tensors.insert(name, t);
    }
    Ok(WeightsFile {
        tensors,
        config,
        metadata,
    })
}

/// Writes tensors as safetensors with the config (and `extra` metadata).
pub(crate) fn save_tensors_with(
    path: &Path,
    tensors: &[(String, Tensor)],
    cfg: &PredictorConfig,
    extra: &[(String, String)],
) -> Result<(), ModelError> {
    let json = serde_json::to_string(cfg).map_err(|e| ModelError::BadConfigJson {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    let mut meta = HashMap::new();
    meta.insert(CONFIG_METADATA_KEY.to_string(), json);
    for (k, v) in extra {
        meta.insert(k.clone(), v.clone());
    }
    let data: Vec<(&str, &Tensor)> = tensors.iter().map(|(n, t)| (n.as_str(), t)).collect();
    // Write to a temporary file then rename, so a crash never leaves a
    // half-written checkpoint under the final name.
    let tmp = path.with_extension("safetensors.tmp");
    safetensors::tensor::serialize_to_file(data, Some(meta), &tmp).map_err(|e| ModelError::Io {
        path: tmp.clone(),
        source: std::io::Error::other(e.to_string()),
    })?;
    std::fs::rename(&tmp, path).map_err(|source| ModelError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn save_tensors(
    path: &Path,
    tensors: &[(String, Tensor)],
    cfg: &PredictorConfig,
) -> Result<(), ModelError> {
    save_tensors_with(path, tensors, cfg, &[])
}

/// `Ok` when the configs are equal, else the differing fields.
pub fn check_same_config(
    expected: &PredictorConfig,
    found: &PredictorConfig,
) -> Result<(), ModelError> {
    if expected == found {
        return Ok(());
    }
    let a = serde_json::to_value(expected).unwrap_or_default();
    let b = serde_json::to_value(found).unwrap_or_default();
    let mut diffs = Vec::new();
    if let (Some(a), Some(b)) = (a.as_object(), b.as_object()) {
        let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
        keys.sort();
        keys.dedup();
        for key in keys {
            if a.get(key) != b.get(key) {
                diffs.push(format!(
                    "{key}: expected {}, file has {}",
                    a.get(key).map(|v| v.to_string()).unwrap_or_default(),
                    b.get(key).map(|v| v.to_string()).unwrap_or_default()
                ));
            }
        }
    }
    Err(ModelError::ConfigMismatch {
        differences: diffs.join("; "),
    })
}

/// Milliseconds to predict one synthetic scene of `n_agents` agents (see
/// [`crate::sample::synthetic_sample`]) with a randomly initialized model of
/// `preset` (the median of `runs` timed runs after one warm-up run), and the
/// matrix-product FLOPs of one prediction (see [`crate::nn::matmul_flops`]).
pub fn bench_predict(preset: &str, n_agents: usize, runs: usize) -> Result<(f64, u64), ModelError> {
    let cfg = PredictorConfig::preset(preset)?;
    let model = Destine::new(&cfg, 0, &Device::Cpu)?;
    let sample = crate::sample::synthetic_sample(7, n_agents);
    let predict = || {
        model
            .predict(&sample.scene)
            .map(|_| ())
            .map_err(|e| ModelError::Candle(candle_core::Error::Msg(e.to_string())))
    };
    let before = crate::nn::matmul_flops();
    predict()?;
    let flops = crate::nn::matmul_flops() - before;
    let ms = crate::block_bench::median_ms(runs, predict)?;
    Ok((ms, flops))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::features::build_features;
    use crate::sample::synthetic_sample;

    #[test]
    fn dropout_is_seeded_and_training_only() {
        let cfg = PredictorConfig {
            dropout: 0.3,
            ..PredictorConfig::cpu()
        };
        let model = Destine::new(&cfg, 2, &Device::Cpu).unwrap();
        let sample = synthetic_sample(6, 8);
        let fb = build_features(&cfg, &[&sample.scene], &Device::Cpu).unwrap();
        let run = |seed: Option<u64>| -> Vec<f32> {
            let opts = ForwardOptions {
                teacher_goal_m: None,
                dropout_seed: seed,
            };
            let out = model.net().forward_with(&fb, &opts).unwrap();
            out.traj_m.flatten_all().unwrap().to_vec1().unwrap()
        };
        let plain = run(None);
        let plain_forward: Vec<f32> = model
            .net()
            .forward(&fb, None)
            .unwrap()
            .traj_m
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(plain, plain_forward);
        assert_eq!(run(Some(1)), run(Some(1)));
        assert_ne!(run(Some(1)), run(Some(2)));
        assert_ne!(run(Some(1)), plain);
        // Inference never drops: the same weights predict alike at any rate.
        let off = Destine::new(
            &PredictorConfig {
                dropout: 0.0,
                ..cfg.clone()
            },
            2,
            &Device::Cpu,
        )
        .unwrap();
        assert_eq!(
            model.predict(&sample.scene).unwrap(),
            off.predict(&sample.scene).unwrap()
        );
        // The mask: zeros at about the rate, the rest scaled by 1 / (1 - p).
        let x = Tensor::ones(10_000, DType::F32, &Device::Cpu).unwrap();
        let y: Vec<f32> = crate::nn::dropout(&x, 0.3, 9).unwrap().to_vec1().unwrap();
        let zeros = y.iter().filter(|v| **v == 0.0).count();
        assert!((2_700..3_300).contains(&zeros), "{zeros}");
        assert!(y.iter().all(|v| *v == 0.0 || (v - 1.0 / 0.7).abs() < 1e-6));
        let same: Vec<f32> = crate::nn::dropout(&x, 0.0, 9).unwrap().to_vec1().unwrap();
        assert!(same.iter().all(|v| *v == 1.0));
    }

    #[test]
    fn mean_of_averages_every_parameter_under_one_config() {
        let cfg = PredictorConfig::cpu();
        let seeded = |seed: u64| Destine::new(&cfg, seed, &Device::Cpu).unwrap();
        let (a, b) = (seeded(1), seeded(2));
        let mean = Destine::mean_of(&[seeded(1), seeded(2)]).unwrap();
        let (ta, tb, tm) = (
            a.named_tensors().unwrap(),
            b.named_tensors().unwrap(),
            mean.named_tensors().unwrap(),
        );
        assert_eq!(tm.len(), ta.len());
        let mut differed = 0;
        for ((name, x), ((_, y), (mname, m))) in ta.iter().zip(tb.iter().zip(tm.iter())) {
            assert_eq!(name, mname);
            let x: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
            let y: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
            let m: Vec<f32> = m.flatten_all().unwrap().to_vec1().unwrap();
            for ((x, y), m) in x.iter().zip(&y).zip(&m) {
                assert!((m - (x + y) / 2.0).abs() < 1e-6, "{name}: {m} vs {x}, {y}");
            }
            differed += usize::from(x != y);
        }
        assert!(differed > 0, "two seeds gave identical models");
        // The inference copy is rebuilt: the mean of a model with itself
        // predicts what the model does.
        let scene = synthetic_sample(3, 6).scene;
        let same = Destine::mean_of(&[seeded(1), seeded(1)]).unwrap();
        assert_eq!(same.predict(&scene).unwrap(), a.predict(&scene).unwrap());
        assert_ne!(mean.predict(&scene).unwrap(), a.predict(&scene).unwrap());
        assert!(matches!(Destine::mean_of(&[]), Err(ModelError::NoModels)));
        let other = Destine::new(&PredictorConfig::cpu2(), 1, &Device::Cpu).unwrap();
        assert!(matches!(
            Destine::mean_of(&[a, other]),
            Err(ModelError::ConfigMismatch { .. })
        ));
    }

    #[test]
    fn grown_lane_signals_predict_as_before_until_trained() {
        let model = Destine::new(&PredictorConfig::cpu2(), 5, &Device::Cpu).unwrap();
        assert!(!model.config().lane_features.signals);
        let mut scene = synthetic_sample(3, 6).scene;
        assert!(!scene.lanes.is_empty());
        for (i, lane) in scene.lanes.iter_mut().enumerate() {
            std::sync::Arc::make_mut(lane).signal =
                [None, Some(crate::scene::SignalState::Red)][i % 2];
        }
        let before = model.predict(&scene).unwrap();
        let grown = model.with_lane_signals().unwrap();
        assert!(grown.config().lane_features.signals);
        let w = grown
            .named_tensors()
            .unwrap()
            .into_iter()
            .find(|(n, _)| n == LANE_EMBED_WEIGHT)
            .unwrap()
            .1;
        let (_, in_dim) = w.dims2().unwrap();
        assert_eq!(in_dim, crate::features::lane_feature_dim(grown.config()));
        let added: Vec<f32> = w
            .narrow(1, in_dim - LANE_SIGNAL_FEATURES, LANE_SIGNAL_FEATURES)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert!(added.iter().all(|v| *v == 0.0));
        let after = grown.predict(&scene).unwrap();
        assert_eq!(before.agents.len(), after.agents.len());
        for (a, b) in before.agents.iter().zip(&after.agents) {
            for (ma, mb) in a.modes.iter().zip(&b.modes) {
                for (pa, pb) in ma.iter().zip(mb) {
                    assert!((pa[0] - pb[0]).abs() < 1e-4 && (pa[1] - pb[1]).abs() < 1e-4);
                }
            }
            for (pa, pb) in a.probabilities.iter().zip(&b.probabilities) {
                assert!((pa - pb).abs() < 1e-5);
            }
        }
        // Growing twice is growing once.
        let again = grown.with_lane_signals().unwrap();
        assert_eq!(crate::features::lane_feature_dim(again.config()), in_dim);
    }

    /// Speed limits grown first, then signals: the signal columns go in
    /// before the speed-limit ones, the old columns keep their order, and
    /// the model predicts as before throughout.
    #[test]
    fn grown_speed_limits_then_signals_predict_as_before() {
        let model = Destine::new(&PredictorConfig::cpu2(), 7, &Device::Cpu).unwrap();
        let mut scene = synthetic_sample(3, 6).scene;
        for (i, lane) in scene.lanes.iter_mut().enumerate() {
            let lane = std::sync::Arc::make_mut(lane);
            lane.signal = [None, Some(crate::scene::SignalState::Green)][i % 2];
            lane.speed_limit_mps = [Some(13.9), None, Some(27.8)][i % 3];
        }
        let lane_weight = |m: &Destine| {
            m.named_tensors()
                .unwrap()
                .into_iter()
                .find(|(n, _)| n == LANE_EMBED_WEIGHT)
                .unwrap()
                .1
                .to_vec2::<f32>()
                .unwrap()
        };
        let w0 = lane_weight(&model);
        let before = model.predict(&scene).unwrap();
        let grown = model
            .with_lane_speed_limits()
            .unwrap()
            .with_lane_signals()
            .unwrap();
        let lf = grown.config().lane_features;
        assert!(lf.speed_limits && lf.signals && lf.topology, "{lf:?}");
        let w = lane_weight(&grown);
        let old = w0[0].len();
        assert_eq!(w[0].len(), old + LANE_SIGNAL_FEATURES + LANE_SPEED_FEATURES);
        for (r0, r) in w0.iter().zip(&w) {
            assert_eq!(&r[..old], &r0[..]);
            assert!(r[old..].iter().all(|v| *v == 0.0));
        }
        let after = grown.predict(&scene).unwrap();
        for (a, b) in before.agents.iter().zip(&after.agents) {
            for (ma, mb) in a.modes.iter().zip(&b.modes) {
                for (pa, pb) in ma.iter().zip(mb) {
                    assert!((pa[0] - pb[0]).abs() < 1e-4 && (pa[1] - pb[1]).abs() < 1e-4);
                }
            }
        }
    }
}
