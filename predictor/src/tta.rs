//! Temporal transductive alignment (paper section III-F, eq. 2): masked
//! self-attention over the 30 predicted steps of each mode, with a learnable
//! temporal position embedding added to queries and keys and the values taken
//! from the unshifted trajectory. The default windowed square-subsequent
//! mask lets step t see steps t - tw ..= t.

use candle_core::{Device, Result, Tensor, D};
use candle_nn::{Init, VarBuilder};

use crate::config::{PredictorConfig, TtaMode};
use crate::fused::scale_mean;
use crate::goal::OUTPUT_UNIT_M;
use crate::nn::{MultiHeadAttention, MASK_BIAS};
use crate::{T_OBS, T_PRED};

/// Whether future step `t` (1-based) may attend to the token at time `tau`
/// (steps; history tokens have `tau <= 0`) under `mode` with window `tw`.
pub fn tta_allowed(mode: TtaMode, tw: usize, t: i64, tau: i64) -> bool {
    match mode {
        TtaMode::Off => false,
        TtaMode::NoMask => true,
        TtaMode::Masked | TtaMode::MaskedWithHistory => tau <= t && tau >= t - tw as i64,
    }
}

/// The additive mask `[T_PRED, Lk]` of TTA: queries are the future steps
/// 1..=30, keys the history times -(T_OBS-1)..=0 (with history only) then the
/// future steps.
pub fn tta_bias(mode: TtaMode, tw: usize, dev: &Device) -> Result<Tensor> {
    let hist = if mode == TtaMode::MaskedWithHistory {
        T_OBS
    } else {
        0
    };
    let lk = hist + T_PRED;
    let mut v = vec![0f32; T_PRED * lk];
    for qi in 0..T_PRED {
        let t = qi as i64 + 1;
        for ki in 0..lk {
            let tau = ki as i64 - hist as i64 + 1;
            if !tta_allowed(mode, tw, t, tau) {
                v[qi * lk + ki] = MASK_BIAS as f32;
            }
        }
    }
    Tensor::from_vec(v, (T_PRED, lk), dev)
}

/// The TTA module: `layers` applications of eq. (2) to the 4-dim tokens
/// (mean x, y in units of 10 m, raw scale x, y) of every step:
/// `Y' = Y + P_t`, `Y <- Y + S(Y' W_q (Y' W_k)^T / sqrt(d) + M) Y W_v W_o`.
#[derive(Debug, Clone)]
pub struct Tta {
    mode: TtaMode,
    window: usize,
    /// `[1, T_hist + T_PRED, 4]` temporal position embedding P_t.
    pos: Tensor,
    layers: Vec<MultiHeadAttention>,
    /// `[T_PRED, Lk]` additive mask.
    bias: Tensor,
}

impl Tta {
    /// `None` when TTA is off.
    pub fn new(cfg: &PredictorConfig, vb: VarBuilder) -> Result<Option<Self>> {
        let mode = cfg.tta.mode;
        if mode == TtaMode::Off {
            return Ok(None);
        }
        let ct = cfg.tta.hidden_dim;
        let hist = if mode == TtaMode::MaskedWithHistory {
            T_OBS
        } else {
            0
        };
        let layers = (0..cfg.tta.layers)
            .map(|i| {
                MultiHeadAttention::with_dims(
                    4,
                    ct,
                    4,
                    cfg.tta.num_heads,
                    vb.pp(format!("layer{i}")),
                )
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Some(Self {
            mode,
            window: cfg.tta.window_steps,
            pos: vb.get_with_hints(
                (1, hist + T_PRED, 4),
                "pos",
                Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            )?,
            layers,
            bias: tta_bias(mode, cfg.tta.window_steps, vb.device())?,
        }))
    }

    /// The mode and window this module was built with.
    pub fn mask_params(&self) -> (TtaMode, usize) {
        (self.mode, self.window)
    }

    /// `raw` `[A, K, T_PRED, 4]` (mean metres, raw scale) -> aligned, same
    /// shape. `history_m` `[A, T_OBS, 2]` and `history_valid` `[A, T_OBS]`
    /// are used with history only.
    pub fn forward(
        &self,
        raw: &Tensor,
        history_m: &Tensor,
        history_valid: &Tensor,
    ) -> Result<Tensor> {
        let (a, k, t, _) = raw.dims4()?;
        // [A K, T, 4]
        let mut y = scale_mean(raw, 1.0 / OUTPUT_UNIT_M, None)?.reshape((a * k, t, 4))?;
        let (hist_tok, bias) = if self.mode == TtaMode::MaskedWithHistory {
            // History tokens [x, y, 0, 0], keys and values only: [A K, T_OBS, 4].
            let zeros = Tensor::zeros((a, T_OBS, 2), raw.dtype(), raw.device())?;
            let h = Tensor::cat(&[&(history_m / OUTPUT_UNIT_M)?, &zeros], D::Minus1)?
                .unsqueeze(1)?
                .broadcast_as((a, k, T_OBS, 4))?
                .reshape((a * k, T_OBS, 4))?;
            // Key validity [A K, 1, 1, T_OBS + T_PRED].
            let ones = Tensor::ones((a, T_PRED), raw.dtype(), raw.device())?;
            let valid = Tensor::cat(&[history_valid, &ones], 1)?;
            let vbias = ((valid - 1.0)? * (-MASK_BIAS))?
                .unsqueeze(1)?
                .broadcast_as((a, k, T_OBS + T_PRED))?
                .reshape((a * k, 1, 1, T_OBS + T_PRED))?;
            (
                Some(h),
                vbias.broadcast_add(&self.bias.unsqueeze(0)?.unsqueeze(0)?)?,
            )
        } else {
            (None, self.bias.unsqueeze(0)?.unsqueeze(0)?)
        };
        let pos_fut = self.pos.narrow(1, self.pos.dim(1)? - T_PRED, T_PRED)?;
        for attn in &self.layers {
            // Queries and keys get P_t; values are the unshifted tokens.
            let delta = match &hist_tok {
                Some(h) => {
                    let mem = Tensor::cat(&[h, &y], 1)?;
                    attn.forward_pos(&y, Some(&pos_fut), &mem, Some(&self.pos), Some(&bias))?
                }
                // Inference: the same attention over the 4 token features,
                // its residual added in the same pass.
                None if !y.track_op() && !pos_fut.track_op() => {
                    y = attn.forward_tokens(&y, &pos_fut, &self.bias)?;
                    continue;
                }
                None => attn.forward_pos(&y, Some(&pos_fut), &y, Some(&pos_fut), Some(&bias))?,
            };
            y = (y + delta)?;
        }
        scale_mean(&y.reshape((a, k, t, 4))?, OUTPUT_UNIT_M, None)
    }
}
