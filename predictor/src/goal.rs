//! Goal predictors (paper section III-D): the dynamic goal queries of eq. (1)
//! and the static learned-goal MLP of the ablation (table IV). Both map the
//! per-mode features h `[A, K, C]` to B = 5 values per mode: goal mean x, y
//! (metres, agent frame), scale x, y (metres) and a confidence logit.

use candle_core::{Result, Tensor, D};
use candle_nn::{Init, VarBuilder};

use crate::config::{GoalVariant, PredictorConfig};
use crate::encoder::Encoding;
use crate::nn::{positive_scale, DecoderLayer, LayerNorm, Linear};

/// Values per goal: mean x, y, scale x, y, confidence.
pub const GOAL_VALUES: usize = 5;
/// Position outputs of every head are in units of this many metres.
pub const OUTPUT_UNIT_M: f64 = 10.0;

/// Goals for every agent and mode.
#[derive(Debug, Clone)]
pub struct GoalOutput {
    /// `[A, K, 2]` goal mean, metres, agent frame.
    pub mean_m: Tensor,
    /// `[A, K, 2]` goal standard deviation, metres.
    pub scale_m: Tensor,
    /// `[A, K]` confidence logit.
    pub logit: Tensor,
}

/// Splits raw `[A, K, 5]` head values into a [`GoalOutput`].
fn split_goal(raw: &Tensor) -> Result<GoalOutput> {
    Ok(GoalOutput {
        mean_m: (raw.narrow(D::Minus1, 0, 2)? * OUTPUT_UNIT_M)?,
        scale_m: positive_scale(&raw.narrow(D::Minus1, 2, 2)?)?,
        logit: raw.narrow(D::Minus1, 4, 1)?.squeeze(D::Minus1)?,
    })
}

/// The dynamic goal predictor: goal queries, initialized from a learned
/// embedding conditioned on h, go through `l` layers of self-attention,
/// cross-attention to h (+ position embeddings) and MLP; the final queries
/// generate per-mode filter weights that are applied to h (a dynamic linear
/// layer, as in dynamic instance heads): `G_k = W(Q_k) f(h_k) + b(Q_k)`.
#[derive(Debug, Clone)]
pub struct DynamicGoal {
    /// `[1, K, C]` learned query initialization Q_0.
    query_init: Tensor,
    /// Conditions Q_0 on [h_l, h_g].
    cond_local: Linear,
    cond_global: Linear,
    /// `[1, K, C]` query position embedding P_q.
    pos_q: Tensor,
    /// `[1, K, C]` feature position embedding P_h.
    pos_h: Tensor,
    layers: Vec<DecoderLayer>,
    ln_out: LayerNorm,
    /// C -> B * D + B dynamic filter weights and biases.
    filter_gen: Linear,
    /// C -> D features the filters act on.
    filter_feat: Linear,
    filter_dim: usize,
}

impl DynamicGoal {
    pub fn new(cfg: &PredictorConfig, layers: usize, vb: VarBuilder) -> Result<Self> {
        let c = cfg.hidden_dim;
        let k = cfg.num_modes;
        let d = cfg.goal_filter_dim;
        let randn = Init::Randn {
            mean: 0.0,
            stdev: 0.02,
        };
        Ok(Self {
            query_init: vb.get_with_hints(
                (1, k, c),
                "query_init",
                Init::Randn {
                    mean: 0.0,
                    stdev: 1.0,
                },
            )?,
            cond_local: Linear::new(c, c, vb.pp("cond_local"))?,
            cond_global: Linear::with_bias(c, c, false, vb.pp("cond_global"))?,
            pos_q: vb.get_with_hints((1, k, c), "pos_q", randn)?,
            pos_h: vb.get_with_hints((1, k, c), "pos_h", randn)?,
            layers: (0..layers)
                .map(|i| {
                    DecoderLayer::new(c, cfg.num_heads, cfg.ffn_dim, vb.pp(format!("layer{i}")))
                })
                .collect::<Result<Vec<_>>>()?,
            ln_out: LayerNorm::new(c, vb.pp("ln_out"))?,
            filter_gen: Linear::new(c, GOAL_VALUES * d + GOAL_VALUES, vb.pp("filter_gen"))?,
            filter_feat: Linear::new(c, d, vb.pp("filter_feat"))?,
            filter_dim: d,
        })
    }

    /// `h` `[A, K, C]` -> goals.
    pub fn forward(&self, h: &Tensor, enc: &Encoding) -> Result<GoalOutput> {
        let (a, k, _) = h.dims3()?;
        let d = self.filter_dim;
        // Q_0 [A, K, C]
        let cond =
            (self.cond_local.forward(&enc.local)? + self.cond_global.forward(&enc.global)?)?;
        let mut q = self.query_init.broadcast_add(&cond.unsqueeze(1)?)?;
        for layer in &self.layers {
            q = layer.forward(&q, &self.pos_q, h, &self.pos_h)?;
        }
        let q = self.ln_out.forward(&q)?;
        // Dynamic filters [A, K, B, D] and biases [A, K, B].
        let gen = self.filter_gen.forward(&q)?;
        let w = gen
            .narrow(D::Minus1, 0, GOAL_VALUES * d)?
            .reshape((a, k, GOAL_VALUES, d))?;
        let b = gen.narrow(D::Minus1, GOAL_VALUES * d, GOAL_VALUES)?;
        // [A, K, 1, D]
        let f = crate::fused::relu(&self.filter_feat.forward(h)?)?.unsqueeze(2)?;
        let raw = (w.broadcast_mul(&f)?.sum(D::Minus1)? / (d as f64).sqrt())?;
        split_goal(&(raw + b)?)
    }
}

/// The static learned-goal predictor: an MLP with `layers` linear layers on h.
#[derive(Debug, Clone)]
pub struct LearnedGoal {
    layers: Vec<Linear>,
}

impl LearnedGoal {
    pub fn new(cfg: &PredictorConfig, layers: usize, vb: VarBuilder) -> Result<Self> {
        let c = cfg.hidden_dim;
        let layers = (0..layers)
            .map(|i| {
                let out = if i + 1 == layers { GOAL_VALUES } else { c };
                Linear::new(c, out, vb.pp(format!("l{i}")))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { layers })
    }

    /// `h` `[A, K, C]` -> goals.
    pub fn forward(&self, h: &Tensor) -> Result<GoalOutput> {
        let mut x = h.clone();
        for (i, l) in self.layers.iter().enumerate() {
            x = l.forward(&x)?;
            if i + 1 < self.layers.len() {
                x = crate::fused::relu(&x)?;
            }
        }
        split_goal(&x)
    }
}

/// The configured goal predictor.
#[derive(Debug, Clone)]
pub enum GoalPredictor {
    Learned(LearnedGoal),
    Dynamic(Box<DynamicGoal>),
}

impl GoalPredictor {
    /// `None` for [`GoalVariant::None`].
    pub fn new(cfg: &PredictorConfig, vb: VarBuilder) -> Result<Option<Self>> {
        Ok(match cfg.goal {
            GoalVariant::None => None,
            GoalVariant::LearnedMlp { layers } => Some(Self::Learned(LearnedGoal::new(
                cfg,
                layers,
                vb.pp("learned"),
            )?)),
            GoalVariant::Dynamic { layers } => {
                let g = DynamicGoal::new(cfg, layers, vb.pp("dynamic"))?;
                Some(Self::Dynamic(Box::new(g)))
            }
        })
    }

    /// `h` `[A, K, C]` -> goals.
    pub fn forward(&self, h: &Tensor, enc: &Encoding) -> Result<GoalOutput> {
        match self {
            Self::Learned(g) => g.forward(h),
            Self::Dynamic(g) => g.forward(h, enc),
        }
    }
}
