//! Coarse-to-fine decoders (paper section III-E). The coarse decoder takes
//! [goal, h] as queries and h as memory and predicts waypoints at the
//! waypoint rate (the last one, at 3 s, is the refined goal); the fine
//! decoder takes [h, waypoints] and predicts 30 points at 10 Hz with
//! per-point Laplace scales and a confidence per mode.
//!
//! Coarse to fine is made explicit in the output parameterization: the
//! waypoints are predicted as offsets from the straight line to the goal,
//! and the 10 Hz points as offsets from the piecewise-linear path through the
//! waypoints (or from the line to the goal without a coarse decoder), so that
//! each stage refines the previous one.

use candle_core::{Result, Tensor, D};
use candle_nn::{Init, VarBuilder};

use crate::config::PredictorConfig;
use crate::goal::OUTPUT_UNIT_M;
use crate::nn::{DecoderLayer, EmbedMlp, LayerNorm, Linear};
use crate::T_PRED;

/// A transformer decoder stack over the K mode queries of each agent.
#[derive(Debug, Clone)]
struct ModeDecoder {
    /// `[1, K, C]`
    pos_q: Tensor,
    /// `[1, K, C]`
    pos_h: Tensor,
    layers: Vec<DecoderLayer>,
    ln_out: LayerNorm,
}

impl ModeDecoder {
    fn new(cfg: &PredictorConfig, vb: VarBuilder) -> Result<Self> {
        let c = cfg.hidden_dim;
        let k = cfg.num_modes;
        let randn = Init::Randn {
            mean: 0.0,
            stdev: 0.02,
        };
        Ok(Self {
            pos_q: vb.get_with_hints((1, k, c), "pos_q", randn)?,
            pos_h: vb.get_with_hints((1, k, c), "pos_h", randn)?,
            layers: (0..cfg.decoder_layers)
                .map(|i| {
                    DecoderLayer::new(c, cfg.num_heads, cfg.ffn_dim, vb.pp(format!("layer{i}")))
                })
                .collect::<Result<Vec<_>>>()?,
            ln_out: LayerNorm::new(c, vb.pp("ln_out"))?,
        })
    }

    /// `q` `[A, K, C]`, memory `h` `[A, K, C]` -> `[A, K, C]`.
    fn forward(&self, q: &Tensor, h: &Tensor) -> Result<Tensor> {
        let mut q = q.clone();
        for layer in &self.layers {
            q = layer.forward(&q, &self.pos_q, h, &self.pos_h)?;
        }
        self.ln_out.forward(&q)
    }
}

/// The coarse (waypoint) decoder.
#[derive(Debug, Clone)]
pub struct CoarseDecoder {
    goal_embed: Option<EmbedMlp>,
    query_proj: Linear,
    decoder: ModeDecoder,
    head: EmbedMlp,
    num_waypoints: usize,
    /// `[1, 1, W, 1]` time of each waypoint as a fraction of 3 s.
    fractions: Tensor,
}

impl CoarseDecoder {
    /// `with_goal`: whether a goal predictor feeds this decoder.
    pub fn new(cfg: &PredictorConfig, with_goal: bool, vb: VarBuilder) -> Result<Self> {
        let c = cfg.hidden_dim;
        let w = cfg.num_waypoints();
        Ok(Self {
            goal_embed: if with_goal {
                Some(EmbedMlp::new(2, c, c, vb.pp("goal_embed"))?)
            } else {
                None
            },
            query_proj: Linear::new(c, c, vb.pp("query_proj"))?,
            decoder: ModeDecoder::new(cfg, vb.pp("decoder"))?,
            head: EmbedMlp::new(c, c, w * 2, vb.pp("head"))?,
            num_waypoints: w,
            fractions: Tensor::from_vec(
                cfg.waypoint_steps()
                    .iter()
                    .map(|s| *s as f32 / T_PRED as f32)
                    .collect::<Vec<_>>(),
                (1, 1, w, 1),
                vb.device(),
            )?,
        })
    }

    /// `h` `[A, K, C]`, `goal_m` `[A, K, 2]` (agent frame) -> waypoints
    /// `[A, K, W, 2]`, metres, agent frame: offsets from the straight line
    /// from the origin to the goal.
    pub fn forward(&self, h: &Tensor, goal_m: Option<&Tensor>) -> Result<Tensor> {
        let (a, k, _) = h.dims3()?;
        let mut q = self.query_proj.forward(h)?;
        if let (Some(embed), Some(goal)) = (&self.goal_embed, goal_m) {
            q = (q + embed.forward(&(goal / OUTPUT_UNIT_M)?)?)?;
        }
        let z = self.decoder.forward(&q, h)?;
        let wp = self
            .head
            .forward(&z)?
            .reshape((a, k, self.num_waypoints, 2))?;
        let wp = (wp * OUTPUT_UNIT_M)?;
        match goal_m {
            Some(goal) => wp + self.fractions.broadcast_mul(&goal.unsqueeze(2)?)?,
            None => Ok(wp),
        }
    }
}

/// What the fine decoder is conditioned on besides h.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FineCondition {
    /// Nothing (no goal, no waypoints).
    None,
    /// The goal `[A, K, 2]` (no coarse decoder).
    Goal,
    /// The waypoints `[A, K, W, 2]`.
    Waypoints(usize),
}

/// The fine (10 Hz) decoder's output.
#[derive(Debug, Clone)]
pub struct FineOutput {
    /// `[A, K, T_PRED, 4]` raw values: mean x, y (metres, agent frame) and
    /// unconstrained scale x, y (see [`crate::nn::positive_scale`]).
    pub raw: Tensor,
    /// `[A, K]` confidence logit.
    pub logit: Tensor,
}

/// The fine decoder.
#[derive(Debug, Clone)]
pub struct FineDecoder {
    cond_embed: Option<EmbedMlp>,
    query_proj: Linear,
    decoder: ModeDecoder,
    head: EmbedMlp,
    conf: EmbedMlp,
}

impl FineDecoder {
    pub fn new(cfg: &PredictorConfig, cond: FineCondition, vb: VarBuilder) -> Result<Self> {
        let c = cfg.hidden_dim;
        let cond_dim = match cond {
            FineCondition::None => 0,
            FineCondition::Goal => 2,
            FineCondition::Waypoints(w) => 2 * w,
        };
        Ok(Self {
            cond_embed: if cond_dim > 0 {
                Some(EmbedMlp::new(cond_dim, c, c, vb.pp("cond_embed"))?)
            } else {
                None
            },
            query_proj: Linear::new(c, c, vb.pp("query_proj"))?,
            decoder: ModeDecoder::new(cfg, vb.pp("decoder"))?,
            head: EmbedMlp::new(c, c, T_PRED * 4, vb.pp("head"))?,
            conf: EmbedMlp::with_out_bias(c, c, 1, false, vb.pp("conf"))?,
        })
    }

    /// `h` `[A, K, C]`, `cond_m` `[A, K, X]` (goal or flattened waypoints,
    /// metres), `anchor_m` `[A, K, T_PRED, 2]` the path the 10 Hz points are
    /// offsets from (see [`anchor_path`]) -> trajectories.
    pub fn forward(
        &self,
        h: &Tensor,
        cond_m: Option<&Tensor>,
        anchor_m: Option<&Tensor>,
    ) -> Result<FineOutput> {
        let (a, k, _) = h.dims3()?;
        let mut q = self.query_proj.forward(h)?;
        if let (Some(embed), Some(cond)) = (&self.cond_embed, cond_m) {
            q = (q + embed.forward(&(cond / OUTPUT_UNIT_M)?)?)?;
        }
        let z = self.decoder.forward(&q, h)?;
        let raw = self.head.forward(&z)?.reshape((a, k, T_PRED, 4))?;
        let raw = crate::fused::scale_mean(&raw, OUTPUT_UNIT_M, anchor_m)?;
        let logit = self.conf.forward(&z)?.squeeze(D::Minus1)?;
        Ok(FineOutput { raw, logit })
    }
}

/// `[T_PRED, W]` weights of the piecewise-linear path from the origin (step
/// 0) through waypoints at `steps` (1-based, increasing, the last at T_PRED).
pub fn waypoint_interpolation(steps: &[usize]) -> Vec<f32> {
    let w = steps.len();
    let mut m = vec![0f32; T_PRED * w];
    for t in 1..=T_PRED {
        let row = &mut m[(t - 1) * w..t * w];
        let mut prev_step = 0usize;
        for (j, &s) in steps.iter().enumerate() {
            if t <= s {
                let alpha = (t - prev_step) as f32 / (s - prev_step).max(1) as f32;
                row[j] = alpha;
                if j > 0 {
                    row[j - 1] = 1.0 - alpha;
                }
                break;
            }
            prev_step = s;
            if j + 1 == w {
                row[j] = 1.0;
            }
        }
    }
    m
}

/// The path the fine decoder refines, `[A, K, T_PRED, 2]`: through the
/// waypoints `[A, K, W, 2]` at `steps` if given, else the straight line to
/// the goal `[A, K, 2]`, else none.
pub fn anchor_path(
    waypoints_m: Option<&Tensor>,
    steps: &[usize],
    goal_m: Option<&Tensor>,
) -> Result<Option<Tensor>> {
    match (waypoints_m, goal_m) {
        (Some(wp), _) => {
            let (a, k, w, _) = wp.dims4()?;
            // [W, T] so that [A K 2, W] x [W, T] is one matrix product.
            let m = Tensor::from_vec(waypoint_interpolation(steps), (T_PRED, w), wp.device())?
                .t()?
                .contiguous()?;
            let x = wp
                .permute((0, 1, 3, 2))?
                .contiguous()?
                .reshape((a * k * 2, w))?;
            let path = x.matmul(&m)?.reshape((a, k, 2, T_PRED))?;
            Ok(Some(path.permute((0, 1, 3, 2))?.contiguous()?))
        }
        (None, Some(goal)) => {
            let frac: Vec<f32> = (1..=T_PRED).map(|t| t as f32 / T_PRED as f32).collect();
            let frac = Tensor::from_vec(frac, (1, 1, T_PRED, 1), goal.device())?;
            Ok(Some(frac.broadcast_mul(&goal.unsqueeze(2)?)?))
        }
        (None, None) => Ok(None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_passes_through_waypoints() {
        let steps = [10, 20, 30];
        let m = waypoint_interpolation(&steps);
        let row = |t: usize| &m[(t - 1) * 3..t * 3];
        assert_eq!(row(10), &[1.0, 0.0, 0.0]);
        assert_eq!(row(5), &[0.5, 0.0, 0.0]);
        assert_eq!(row(15), &[0.5, 0.5, 0.0]);
        assert_eq!(row(30), &[0.0, 0.0, 1.0]);
        let m3 = waypoint_interpolation(&[3, 7, 10, 13, 17, 20, 23, 27, 30]);
        for t in 1..=T_PRED {
            let s: f32 = m3[(t - 1) * 9..t * 9].iter().sum();
            assert!(t < 3 || (s - 1.0).abs() < 1e-6, "t={t} sum={s}");
        }
    }
}
