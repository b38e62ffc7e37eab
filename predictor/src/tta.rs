//! Temporal transductive alignment (paper section III-F, eq. 2): masked
//! self-attention over the 30 predicted steps of each mode, with a learnable
//! temporal position embedding added to queries and keys and the values taken
//! from the unshifted trajectory. The default windowed square-subsequent
//! mask lets step t see steps t - tw ..= t.

use candle_core::{Device, Result, Tensor, D};
use candle_nn::{Init, VarBuilder};

use crate::config::{PredictorConfig, TtaMode};
use crate::goal::OUTPUT_UNIT_M;
use crate::nn::{LayerNorm, Linear, MultiHeadAttention, MASK_BIAS};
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

/// One TTA layer: exactly eq. (2), masked attention with a residual (no MLP).
#[derive(Debug, Clone)]
struct TtaLayer {
    ln: LayerNorm,
    attn: MultiHeadAttention,
}

/// The TTA module.
#[derive(Debug, Clone)]
pub struct Tta {
    mode: TtaMode,
    window: usize,
    embed: Linear,
    /// `[1, T_hist + T_PRED, Ct]` temporal position embedding P_t.
    pos: Tensor,
    layers: Vec<TtaLayer>,
    out: Linear,
    /// `[T_PRED, Lk]` additive mask.
    bias: Tensor,
    dim: usize,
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
                let vb = vb.pp(format!("layer{i}"));
                Ok(TtaLayer {
                    ln: LayerNorm::new(ct, vb.pp("ln"))?,
                    attn: MultiHeadAttention::new(ct, cfg.tta.num_heads, vb.pp("attn"))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Some(Self {
            mode,
            window: cfg.tta.window_steps,
            embed: Linear::new(4, ct, vb.pp("embed"))?,
            pos: vb.get_with_hints(
                (1, hist + T_PRED, ct),
                "pos",
                Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            )?,
            layers,
            out: Linear::new(ct, 4, vb.pp("out"))?,
            bias: tta_bias(mode, cfg.tta.window_steps, vb.device())?,
            dim: ct,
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
        let ct = self.dim;
        let mean = (raw.narrow(D::Minus1, 0, 2)? / OUTPUT_UNIT_M)?;
        let x = Tensor::cat(&[&mean, &raw.narrow(D::Minus1, 2, 2)?], D::Minus1)?.reshape((
            a * k,
            t,
            4,
        ))?;
        // [A K, T, Ct]
        let mut z = self.embed.forward(&x)?;
        let with_hist = self.mode == TtaMode::MaskedWithHistory;
        let (hist_tok, bias) = if with_hist {
            // History tokens [x, y, 0, 0], keys only: [A K, T_OBS, Ct].
            let zeros = Tensor::zeros((a, T_OBS, 2), raw.dtype(), raw.device())?;
            let h = Tensor::cat(&[&(history_m / OUTPUT_UNIT_M)?, &zeros], D::Minus1)?;
            let h = self.embed.forward(&h)?;
            let h = h
                .unsqueeze(1)?
                .broadcast_as((a, k, T_OBS, ct))?
                .reshape((a * k, T_OBS, ct))?;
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
        for layer in &self.layers {
            let y = layer.ln.forward(&z)?;
            // Queries and keys get P_t, values are the unshifted tokens.
            let msg = match &hist_tok {
                Some(h) => {
                    let mem = Tensor::cat(&[h, &y], 1)?;
                    layer.attn.forward_pos(
                        &y,
                        Some(&pos_fut),
                        &mem,
                        Some(&self.pos),
                        Some(&bias),
                    )?
                }
                None => {
                    layer
                        .attn
                        .forward_pos(&y, Some(&pos_fut), &y, Some(&pos_fut), Some(&bias))?
                }
            };
            z = (z + msg)?;
        }
        let delta = self.out.forward(&z)?.reshape((a, k, t, 4))?;
        let dmean = (delta.narrow(D::Minus1, 0, 2)? * OUTPUT_UNIT_M)?;
        let delta = Tensor::cat(&[&dmean, &delta.narrow(D::Minus1, 2, 2)?], D::Minus1)?;
        raw + delta
    }
}
