//! Context encoding (paper section III-C, after HiVT): a local encoder per
//! agent and a global interactor over the agents' relative poses.

pub mod global;
pub mod local;

use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

use crate::config::PredictorConfig;
use crate::features::FeatureBatch;

pub use global::GlobalInteractor;
pub use local::LocalEncoder;

/// Local encoder followed by the global interactor.
#[derive(Debug, Clone)]
pub struct Encoder {
    pub local: LocalEncoder,
    pub global: GlobalInteractor,
}

/// The encoder's output for every agent of a batch.
#[derive(Debug, Clone)]
pub struct Encoding {
    /// `[A, C]` local representation h_l.
    pub local: Tensor,
    /// `[A, C]` global representation h_g.
    pub global: Tensor,
}

impl Encoder {
    pub fn new(cfg: &PredictorConfig, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            local: LocalEncoder::new(cfg, vb.pp("local"))?,
            global: GlobalInteractor::new(cfg, vb.pp("global"))?,
        })
    }

    pub fn forward(&self, fb: &FeatureBatch) -> Result<Encoding> {
        let local = self.local.forward(fb)?;
        let global = self.global.forward(&local, fb)?;
        Ok(Encoding { local, global })
    }
}
