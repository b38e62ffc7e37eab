//! The local encoder: per-step agent-agent attention inside the radius r,
//! a temporal transformer with a class token, and agent-lane attention.
//! Output: h_l `[A, C]`.

use candle_core::{Result, Tensor, D};
use candle_nn::{Init, VarBuilder};

use crate::config::PredictorConfig;
use crate::features::{
    lane_feature_dim, FeatureBatch, AGENT_STEP_FEATURES, NEIGHBOR_FEATURES, SIZE_FEATURES,
};
use crate::fused::broadcast_add;
use crate::nn::{
    EmbedMlp, EncoderLayer, FeedForward, KeyEmbed, LayerNorm, Linear, MultiHeadAttention,
};
use crate::{AgentKind, T_OBS};

/// One query attending over a padded set of keys, with residual and MLP:
/// `z = q + attn(LN(q), keys) * any; z + FFN(LN(z))`.
#[derive(Debug, Clone)]
pub struct SetAttention {
    ln_q: LayerNorm,
    attn: MultiHeadAttention,
    ln_ffn: LayerNorm,
    ffn: FeedForward,
}

impl SetAttention {
    pub fn new(cfg: &PredictorConfig, vb: VarBuilder) -> Result<Self> {
        let c = cfg.hidden_dim;
        Ok(Self {
            ln_q: LayerNorm::new(c, vb.pp("ln_q"))?,
            attn: MultiHeadAttention::new(c, cfg.num_heads, vb.pp("attn"))?,
            ln_ffn: LayerNorm::new(c, vb.pp("ln_ffn"))?,
            ffn: FeedForward::new(c, cfg.ffn_dim, vb.pp("ffn"))?,
        })
    }

    /// `q` `[B, 1, C]`, `keys` `[B, M, C]`, `bias` `[B, 1, 1, M]`, `any`
    /// `[B, 1, 1]` (0 zeroes the message of a row without keys). Returns `[B, 1, C]`.
    pub fn forward(
        &self,
        q: &Tensor,
        keys: &Tensor,
        bias: &Tensor,
        any: &Tensor,
    ) -> Result<Tensor> {
        let x = self.ln_q.forward(q)?;
        let msg = self.attn.forward_set(&x, keys, bias)?.broadcast_mul(any)?;
        let z = (q + msg)?;
        let y = self.ln_ffn.forward(&z)?;
        &z + self.ffn.forward(&y)?
    }
}

/// Floats per chunk of the agent-agent attention's neighbour embeddings (2 MB).
const PAIR_CHUNK_FLOATS: usize = 1 << 19;

#[derive(Debug, Clone)]
pub struct LocalEncoder {
    center_embed: EmbedMlp,
    /// `[kinds, C]`
    kind_embed: Tensor,
    size_embed: Linear,
    nbr_embed: KeyEmbed,
    agent_agent: SetAttention,
    /// `[1, 1, C]`
    cls_token: Tensor,
    /// `[1, T + 1, C]`
    temporal_pos: Tensor,
    temporal: Vec<EncoderLayer>,
    temporal_ln: LayerNorm,
    lane_embed: KeyEmbed,
    agent_lane: SetAttention,
}

impl LocalEncoder {
    pub fn new(cfg: &PredictorConfig, vb: VarBuilder) -> Result<Self> {
        let c = cfg.hidden_dim;
        let randn = Init::Randn {
            mean: 0.0,
            stdev: 0.02,
        };
        let temporal = (0..cfg.temporal_layers)
            .map(|i| {
                EncoderLayer::new(c, cfg.num_heads, cfg.ffn_dim, vb.pp(format!("temporal{i}")))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            center_embed: EmbedMlp::new(AGENT_STEP_FEATURES, c, c, vb.pp("center_embed"))?,
            kind_embed: vb.get_with_hints((AgentKind::ALL.len(), c), "kind_embed", randn)?,
            size_embed: Linear::new(SIZE_FEATURES, c, vb.pp("size_embed"))?,
            nbr_embed: KeyEmbed::new(NEIGHBOR_FEATURES, c, vb.pp("nbr_embed"))?,
            agent_agent: SetAttention::new(cfg, vb.pp("agent_agent"))?,
            cls_token: vb.get_with_hints((1, 1, c), "cls_token", randn)?,
            temporal_pos: vb.get_with_hints((1, T_OBS + 1, c), "temporal_pos", randn)?,
            temporal,
            temporal_ln: LayerNorm::new(c, vb.pp("temporal_ln"))?,
            lane_embed: KeyEmbed::new(lane_feature_dim(cfg), c, vb.pp("lane_embed"))?,
            agent_lane: SetAttention::new(cfg, vb.pp("agent_lane"))?,
        })
    }

    /// Returns h_l `[A, C]`; an inference pass over many agents in two
    /// halves side by side (see [`crate::split_for_threads`]).
    pub fn forward(&self, fb: &FeatureBatch) -> Result<Tensor> {
        let a = fb.num_agents();
        if crate::split_for_threads(a, &self.cls_token) {
            let (x, y) = crate::in_halves(a, |start, n| self.forward_agents(fb, start, n))?;
            return Tensor::cat(&[x, y], 0);
        }
        self.forward_agents(fb, 0, a)
    }

    /// h_l `[n, C]` of agents `start..start + n` of the batch alone (each
    /// agent's local encoding reads only its own features).
    pub fn forward_agents(&self, fb: &FeatureBatch, start: usize, a: usize) -> Result<Tensor> {
        let (_, t, _) = fb.agent_steps.dims3()?;
        let agents = |x: &Tensor| x.narrow(0, start, a);
        let steps = |x: &Tensor| x.narrow(0, start * t, a * t);
        // [A, T, C]: own motion + kind + size.
        let own = self.center_embed.forward(&agents(&fb.agent_steps)?)?;
        let c = own.dim(D::Minus1)?;
        let kind = self.kind_embed.index_select(&agents(&fb.kind)?, 0)?;
        let stat = (kind + self.size_embed.forward(&agents(&fb.size)?)?)?.unsqueeze(1)?;
        let own = own.broadcast_add(&stat)?;
        // Per-step agent-agent attention: [A * T, 1, C] over [A * T, M, C].
        // In chunks of query rows, so that the per-pair tensors (neighbour
        // embeddings [rows, M, C]) stay near PAIR_CHUNK_FLOATS: large buffers
        // come fresh from the kernel each time, small ones are reused.
        let q = own.reshape((a * t, 1, c))?;
        let rows = a * t;
        let m = fb.nbr_feat.dim(1)?;
        let chunk = (PAIR_CHUNK_FLOATS / (m * c).max(1)).max(1);
        let (nbr_feat, nbr_bias, nbr_any) = (
            steps(&fb.nbr_feat)?,
            steps(&fb.nbr_bias)?,
            steps(&fb.nbr_any)?,
        );
        let attend = |start: usize, n: usize| -> Result<Tensor> {
            let nbr = self.nbr_embed.forward(&nbr_feat.narrow(0, start, n)?)?;
            self.agent_agent.forward(
                &q.narrow(0, start, n)?,
                &nbr,
                &nbr_bias.narrow(0, start, n)?,
                &nbr_any.narrow(0, start, n)?,
            )
        };
        let steps = if rows <= chunk {
            attend(0, rows)?
        } else {
            let parts = (0..rows)
                .step_by(chunk)
                .map(|s| attend(s, chunk.min(rows - s)))
                .collect::<Result<Vec<_>>>()?;
            Tensor::cat(&parts, 0)?
        }
        .reshape((a, t, c))?;
        // Temporal transformer with a class token at the end: [A, T + 1, C].
        let cls = self.cls_token.broadcast_as((a, 1, c))?;
        let mut x = broadcast_add(&Tensor::cat(&[&steps, &cls], 1)?, &self.temporal_pos)?;
        let step_bias = agents(&fb.step_bias)?;
        if let Some((last, first)) = self.temporal.split_last() {
            for layer in first {
                x = layer.forward(&x, Some(&step_bias))?;
            }
            // Only the class token leaves the encoder: [A, 1, C].
            x = last.forward_last(&x, Some(&step_bias))?;
        } else {
            x = x.narrow(1, t, 1)?;
        }
        let cls_out = self.temporal_ln.forward(&x)?;
        // Agent-lane attention.
        let lanes = self.lane_embed.forward(&agents(&fb.lane_feat)?)?;
        let h = self.agent_lane.forward(
            &cls_out,
            &lanes,
            &agents(&fb.lane_bias)?,
            &agents(&fb.lane_any)?,
        )?;
        h.reshape((a, c))
    }
}
