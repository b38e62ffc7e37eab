//! The global interactor: attention of each agent over its neighbours' local
//! representations, keyed by their pose relative to the agent at t = 0.
//! Output: h_g `[A, C]`.

use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

use crate::config::PredictorConfig;
use crate::features::{FeatureBatch, GLOBAL_FEATURES};
use crate::nn::{EmbedMlp, LayerNorm, Linear};

use super::local::SetAttention;

#[derive(Debug, Clone)]
struct GlobalLayer {
    ln_node: LayerNorm,
    node_proj: Linear,
    edge_proj: Linear,
    attend: SetAttention,
}

#[derive(Debug, Clone)]
pub struct GlobalInteractor {
    edge_embed: EmbedMlp,
    layers: Vec<GlobalLayer>,
}

impl GlobalInteractor {
    pub fn new(cfg: &PredictorConfig, vb: VarBuilder) -> Result<Self> {
        let c = cfg.hidden_dim;
        let layers = (0..cfg.global_layers)
            .map(|i| {
                let vb = vb.pp(format!("layer{i}"));
                Ok(GlobalLayer {
                    ln_node: LayerNorm::new(c, vb.pp("ln_node"))?,
                    node_proj: Linear::new(c, c, vb.pp("node_proj"))?,
                    edge_proj: Linear::new(c, c, vb.pp("edge_proj"))?,
                    attend: SetAttention::new(cfg, vb.pp("attend"))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            edge_embed: EmbedMlp::new(GLOBAL_FEATURES, c, c, vb.pp("edge_embed"))?,
            layers,
        })
    }

    /// `h_local` `[A, C]` -> h_g `[A, C]`.
    pub fn forward(&self, h_local: &Tensor, fb: &FeatureBatch) -> Result<Tensor> {
        let (a, c) = h_local.dims2()?;
        let (_, m, _) = fb.glob_feat.dims3()?;
        // [A, M, C]
        let edge = self.edge_embed.forward(&fb.glob_feat)?;
        let mut x = h_local.clone();
        for layer in &self.layers {
            // [A, M, C] neighbours' current representation.
            // Node terms per agent, then gathered per pair (the same as
            // gathering first, at 1/M of the cost).
            let node = layer.node_proj.forward(&layer.ln_node.forward(&x)?)?;
            let nb = node.index_select(&fb.nbr_index, 0)?.reshape((a, m, c))?;
            let keys = (nb + layer.edge_proj.forward(&edge)?)?;
            x = layer
                .attend
                .forward(&x.unsqueeze(1)?, &keys, &fb.glob_bias, &fb.glob_any)?
                .reshape((a, c))?;
        }
        Ok(x)
    }
}
