//! Shared layers: seeded initialization, linear, layer norm, MLPs, multi-head
//! attention and transformer sub-layers.
//!
//! candle 0.11.1 has no backward pass for its fused `softmax_last_dim`,
//! `layer_norm` and `rms_norm`; the layers here use the fused kernels only
//! when the input does not track gradients (inference from plain tensors) and
//! fall back to compositions of basic ops otherwise.

use std::collections::HashMap;

use candle_core::{DType, Device, Result, Shape, Tensor, Var, D};
use candle_nn::{Init, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Additive bias for masked attention keys (finite, so that a row with every
/// key masked stays finite; such rows are zeroed by the callers).
pub const MASK_BIAS: f64 = -1e9;

/// FNV-1a, a hash that is stable across Rust versions and platforms.
fn fnv1a(s: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Draws a tensor for `init` from a generator seeded by `seed` and `name`, so
/// that a variable's initial value depends only on the seed and its name.
fn sample_init(shape: &Shape, init: Init, seed: u64, name: &str, dev: &Device) -> Result<Tensor> {
    let n = shape.elem_count();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ fnv1a(name));
    let normal = |rng: &mut ChaCha8Rng| {
        // Box-Muller.
        let u1: f64 = rng.random::<f64>().max(1e-12);
        let u2: f64 = rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    };
    let values: Vec<f32> = match init {
        Init::Const(c) => vec![c as f32; n],
        Init::Randn { mean, stdev } => (0..n)
            .map(|_| (mean + stdev * normal(&mut rng)) as f32)
            .collect(),
        Init::Uniform { lo, up } => (0..n)
            .map(|_| (lo + (up - lo) * rng.random::<f64>()) as f32)
            .collect(),
        Init::Kaiming { .. } => {
            let dims = shape.dims();
            let fan_in: usize = dims.iter().skip(1).product::<usize>().max(1);
            let std = (2.0 / fan_in as f64).sqrt();
            (0..n).map(|_| (std * normal(&mut rng)) as f32).collect()
        }
    };
    Tensor::from_vec(values, shape.clone(), dev)
}

/// A [`candle_nn::var_builder::SimpleBackend`] that creates missing variables
/// in a [`VarMap`] with seeded, name-keyed initial values (candle's own CPU
/// generator cannot be seeded), making model construction deterministic.
pub struct SeededInit {
    varmap: VarMap,
    seed: u64,
}

impl SeededInit {
    /// A [`VarBuilder`] whose variables land in `varmap`.
    pub fn var_builder(varmap: &VarMap, seed: u64, dev: &Device) -> VarBuilder<'static> {
        let backend = SeededInit {
            varmap: varmap.clone(),
            seed,
        };
        VarBuilder::from_backend(Box::new(backend), DType::F32, dev.clone())
    }

    fn lock(&self) -> Result<std::sync::MutexGuard<'_, HashMap<String, Var>>> {
        self.varmap
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("var map lock poisoned".into()))
    }
}

impl candle_nn::var_builder::SimpleBackend for SeededInit {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        let mut data = self.lock()?;
        if let Some(v) = data.get(name) {
            if v.shape() != &s {
                candle_core::bail!("variable {name}: shape {:?} != {:?}", v.shape(), s);
            }
            return Ok(v.as_tensor().clone());
        }
        let t = sample_init(&s, h, self.seed, name, dev)?.to_dtype(dtype)?;
        let var = Var::from_tensor(&t)?;
        let out = var.as_tensor().clone();
        data.insert(name.to_string(), var);
        Ok(out)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> Result<Tensor> {
        match self.lock()?.get(name) {
            Some(v) => Ok(v.as_tensor().clone()),
            None => candle_core::bail!("variable {name} is missing"),
        }
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.lock().map(|d| d.contains_key(name)).unwrap_or(false)
    }
}

/// Softmax over the last dimension: the fused kernel at inference, basic ops
/// (with a backward pass) when gradients are tracked.
pub fn softmax_last(x: &Tensor) -> Result<Tensor> {
    if x.track_op() {
        candle_nn::ops::softmax(x, D::Minus1)
    } else {
        candle_nn::ops::softmax_last_dim(&x.contiguous()?)
    }
}

/// Inverted dropout with a seeded mask: each element of `x` is zeroed with
/// probability `rate` and the others scaled by `1 / (1 - rate)`, the mask
/// drawn from a ChaCha8 generator seeded by `seed` (candle's own CPU
/// generator cannot be seeded), so the same seed drops the same elements.
/// `rate <= 0` returns `x` itself. Any shape; gradients flow through the
/// kept elements.
pub fn dropout(x: &Tensor, rate: f64, seed: u64) -> Result<Tensor> {
    if rate <= 0.0 {
        return Ok(x.clone());
    }
    if rate >= 1.0 {
        candle_core::bail!("dropout rate {rate} must be below 1");
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let keep = (1.0 / (1.0 - rate)) as f32;
    let mask: Vec<f32> = (0..x.elem_count())
        .map(|_| {
            if rng.random::<f64>() < rate {
                0.0
            } else {
                keep
            }
        })
        .collect();
    let mask = Tensor::from_vec(mask, x.shape(), x.device())?.to_dtype(x.dtype())?;
    x * mask
}

/// `ln(1 + exp(x))`, stable for large |x|, with a backward pass.
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    // max(x, 0) + ln(1 + exp(-|x|))
    let pos = crate::fused::relu(x)?;
    let tail = (x.abs()?.neg()?.exp()? + 1.0)?.log()?;
    pos + tail
}

/// The smallest scale [`positive_scale`] gives, metres.
pub const SCALE_FLOOR_M: f64 = 1e-2;

/// A positive scale from an unconstrained value: `softplus(x) + 1e-2` metres
/// (one fused pass for plain tensors, [`crate::fused::positive_scale_plain`]).
pub fn positive_scale(x: &Tensor) -> Result<Tensor> {
    if plain_f32_cpu(&[x]) {
        return crate::fused::positive_scale_plain(x);
    }
    softplus(x)? + SCALE_FLOOR_M
}

/// Multiply-add FLOPs (2 per multiply-add) of the linear layers and the
/// attention products since the start of the process: for FLOP estimates
/// in `destine bench predictor`.
static MATMUL_FLOPS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Adds `2 * m * k * n` to [`matmul_flops`].
pub(crate) fn count_matmul(m: usize, k: usize, n: usize) {
    let f = 2 * (m as u64) * (k as u64) * (n as u64);
    MATMUL_FLOPS.fetch_add(f, std::sync::atomic::Ordering::Relaxed);
}

/// The FLOPs counted so far (see [`count_matmul`]).
pub fn matmul_flops() -> u64 {
    MATMUL_FLOPS.load(std::sync::atomic::Ordering::Relaxed)
}

/// `y = x W^T + b`, over any leading dimensions: `[..., in] -> [..., out]`,
/// computed as one matrix product against a contiguous `W^T` (candle's
/// product with a transposed right-hand side is ~5x slower).
#[derive(Debug, Clone)]
pub struct Linear {
    /// `[out, in]`
    weight: Tensor,
    /// `[in, out]` contiguous copy, cached for plain (inference) tensors.
    weight_t: Option<Tensor>,
    /// `[out]`
    bias: Option<Tensor>,
    in_dim: usize,
    out_dim: usize,
}

impl Linear {
    pub fn new(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        Self::with_bias(in_dim, out_dim, true, vb)
    }

    pub fn with_bias(in_dim: usize, out_dim: usize, bias: bool, vb: VarBuilder) -> Result<Self> {
        let bound = 1.0 / (in_dim as f64).sqrt();
        let weight = vb.get_with_hints(
            (out_dim, in_dim),
            "weight",
            Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        let bias = if bias {
            Some(vb.get_with_hints(
                out_dim,
                "bias",
                Init::Uniform {
                    lo: -bound,
                    up: bound,
                },
            )?)
        } else {
            None
        };
        let weight_t = if weight.track_op() {
            None
        } else {
            Some(weight.t()?.contiguous()?)
        };
        Ok(Self {
            weight,
            weight_t,
            bias,
            in_dim,
            out_dim,
        })
    }

    /// `x W[start..start + len]^T` without bias: `[..., in] -> [..., len]`
    /// (the projection of a position embedding, for `W (x + p) = W x + W p`).
    pub fn forward_rows_no_bias(&self, x: &Tensor, start: usize, len: usize) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let rows = x.elem_count() / self.in_dim.max(1);
        let x2 = x.reshape((rows, self.in_dim))?;
        let w = self.weight.narrow(0, start, len)?.t()?.contiguous()?;
        count_matmul(rows, self.in_dim, len);
        let mut out_dims = dims;
        if let Some(last) = out_dims.last_mut() {
            *last = len;
        }
        x2.matmul(&w)?.reshape(out_dims)
    }

    /// `[..., in] -> [..., out]`
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if let (Some(wt), Some(b)) = (&self.weight_t, &self.bias) {
            if plain_f32_cpu(&[x, b]) {
                let rows = x.elem_count() / self.in_dim.max(1);
                count_matmul(rows, self.in_dim, self.out_dim);
                let x2 = x.reshape((rows, self.in_dim))?.contiguous()?;
                let y = x2.apply_op3_no_bwd(wt, b, &crate::fused::LinearBias)?;
                return self.unflatten(x, &y);
            }
        }
        let mut y = self.product(x)?;
        if let Some(b) = &self.bias {
            y = crate::fused::broadcast_add(&y, b)?;
        }
        self.unflatten(x, &y)
    }

    /// `x W^T` as `[rows, out]`, without the bias.
    fn product(&self, x: &Tensor) -> Result<Tensor> {
        let rows = x.elem_count() / self.in_dim.max(1);
        let x2 = x.reshape((rows, self.in_dim))?;
        count_matmul(rows, self.in_dim, self.out_dim);
        match &self.weight_t {
            Some(wt) => x2.matmul(wt),
            None => x2.matmul(&self.weight.t()?.contiguous()?),
        }
    }

    /// `y` `[rows, out]` back to the leading dimensions of `x`.
    fn unflatten(&self, x: &Tensor, y: &Tensor) -> Result<Tensor> {
        let mut out_dims = x.dims().to_vec();
        if let Some(last) = out_dims.last_mut() {
            *last = self.out_dim;
        }
        y.reshape(out_dims)
    }

    /// `relu(ln(self(x)))`. For plain (inference) tensors the product and
    /// its bias are one op ([`crate::fused::LinearBias`]) and the layer norm
    /// and the ReLU one pass in place over its output
    /// ([`crate::fused::LayerNormReluInPlace`]); otherwise three ops with
    /// backward passes.
    pub fn forward_ln_relu(&self, ln: &LayerNorm, x: &Tensor) -> Result<Tensor> {
        if !plain_f32_cpu(&[x, &self.weight, &ln.weight, &ln.bias]) {
            return crate::fused::relu(&ln.forward(&self.forward(x)?)?);
        }
        let y = self.forward(x)?.contiguous()?;
        let params = Tensor::stack(&[&ln.weight, &ln.bias], 0)?;
        y.inplace_op2(&params, &crate::fused::LayerNormReluInPlace { eps: LN_EPS })?;
        Ok(y)
    }
}

/// Whether the inference-only kernels (no backward pass, f32 on the CPU)
/// can take these tensors: none is tracked.
pub(crate) fn plain_f32_cpu(ts: &[&Tensor]) -> bool {
    ts.iter()
        .all(|t| !t.track_op() && t.dtype() == DType::F32 && t.device().is_cpu())
}

/// The layer norms' epsilon.
const LN_EPS: f32 = 1e-5;

/// Layer normalization over the last dimension with learned gain and bias.
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
}

impl LayerNorm {
    pub fn new(dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            weight: vb.get_with_hints(dim, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(dim, "bias", Init::Const(0.0))?,
        })
    }

    /// `[..., C] -> [..., C]`, one fused kernel with a backward pass.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.contiguous()?.apply_op3(
            &self.weight,
            &self.bias,
            crate::fused::FusedLayerNorm { eps: LN_EPS },
        )
    }

    /// The same from candle's basic ops (to test the fused kernel).
    pub fn forward_basic(&self, x: &Tensor) -> Result<Tensor> {
        candle_nn::ops::layer_norm_slow(x, &self.weight, &self.bias, LN_EPS)
    }
}

/// The embedding MLP of HiVT: Linear -> LayerNorm -> ReLU -> Linear.
/// `[..., in] -> [..., out]`
#[derive(Debug, Clone)]
pub struct EmbedMlp {
    l1: Linear,
    ln: LayerNorm,
    l2: Linear,
}

impl EmbedMlp {
    pub fn new(in_dim: usize, hidden: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        Self::with_out_bias(in_dim, hidden, out_dim, true, vb)
    }

    /// `out_bias = false` drops the output bias (for a score that enters a
    /// softmax over modes, where a shared bias cancels).
    pub fn with_out_bias(
        in_dim: usize,
        hidden: usize,
        out_dim: usize,
        out_bias: bool,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            l1: Linear::new(in_dim, hidden, vb.pp("l1"))?,
            ln: LayerNorm::new(hidden, vb.pp("ln"))?,
            l2: Linear::with_bias(hidden, out_dim, out_bias, vb.pp("l2"))?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.l2.forward(&self.l1.forward_ln_relu(&self.ln, x)?)
    }
}

/// A key embedding: Linear -> LayerNorm -> ReLU, `[..., in] -> [..., out]`.
/// Used where an attention's key/value projection follows directly, so a
/// second linear layer would only multiply into that projection.
#[derive(Debug, Clone)]
pub struct KeyEmbed {
    l1: Linear,
    ln: LayerNorm,
}

impl KeyEmbed {
    pub fn new(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            l1: Linear::new(in_dim, out_dim, vb.pp("l1"))?,
            ln: LayerNorm::new(out_dim, vb.pp("ln"))?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.l1.forward_ln_relu(&self.ln, x)
    }
}

/// The transformer feed-forward: Linear -> ReLU -> Linear. `[..., C] -> [..., C]`
#[derive(Debug, Clone)]
pub struct FeedForward {
    l1: Linear,
    l2: Linear,
}

impl FeedForward {
    pub fn new(dim: usize, hidden: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            l1: Linear::new(dim, hidden, vb.pp("l1"))?,
            l2: Linear::new(hidden, dim, vb.pp("l2"))?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.l2.forward(&crate::fused::relu(&self.l1.forward(x)?)?)
    }
}

/// Multi-head scaled dot-product attention with input and output
/// projections (keys and values from one fused projection).
#[derive(Debug, Clone)]
pub struct MultiHeadAttention {
    q: Linear,
    kv: Linear,
    o: Linear,
    heads: usize,
    dim: usize,
}

impl MultiHeadAttention {
    pub fn new(dim: usize, heads: usize, vb: VarBuilder) -> Result<Self> {
        Self::with_dims(dim, dim, dim, heads, vb)
    }

    /// Inputs of width `in_dim`, attention over `inner_dim` (split into
    /// `heads`), output of width `out_dim`.
    pub fn with_dims(
        in_dim: usize,
        inner_dim: usize,
        out_dim: usize,
        heads: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            q: Linear::new(in_dim, inner_dim, vb.pp("q"))?,
            kv: Linear::new(in_dim, 2 * inner_dim, vb.pp("kv"))?,
            o: Linear::new(inner_dim, out_dim, vb.pp("o"))?,
            heads,
            dim: inner_dim,
        })
    }

    /// Attention of `query` `[B, Lq, C]` over keys `key` and values `value`
    /// `[B, Lk, C]`. `bias` is an additive mask broadcastable to
    /// `[B, 1, Lq, Lk]` (0 where allowed, [`MASK_BIAS`] where not).
    /// Returns `[B, Lq, C]`.
    pub fn forward(
        &self,
        query: &Tensor,
        key: &Tensor,
        value: &Tensor,
        bias: Option<&Tensor>,
    ) -> Result<Tensor> {
        let c = self.dim;
        let q = self.q.forward(query)?;
        // [B, Lk, 2C]: keys then values.
        let kv = if key.id() == value.id() {
            self.kv.forward(key)?
        } else {
            let k = self.kv.forward(key)?.narrow(D::Minus1, 0, c)?;
            let v = self.kv.forward(value)?.narrow(D::Minus1, c, c)?;
            Tensor::cat(&[&k, &v], D::Minus1)?
        };
        self.attend(&q, &kv, bias)
    }

    /// One query per batch row attending over a set that gives both the keys
    /// and the values: `query` `[B, 1, C_in]`, `set` `[B, M, C_in]`, `bias`
    /// broadcastable to `[B, 1, 1, M]`. Returns `[B, 1, C_out]`, the same as
    /// [`Self::forward`] with `key = value = set`, at a fraction of its cost
    /// when M is large: the key and value projections act on the B queries
    /// and outputs instead of the B*M set members (see
    /// [`crate::fused::SharedKeyAttention`]; the key bias drops out of the
    /// softmax exactly, the value bias moves after the weighted sum because
    /// the weights sum to 1).
    pub fn forward_set(&self, query: &Tensor, set: &Tensor, bias: &Tensor) -> Result<Tensor> {
        let (b, lq, c_in) = query.dims3()?;
        let (_, m, _) = set.dims3()?;
        if lq != 1 {
            candle_core::bail!("forward_set takes one query per row, got {lq}");
        }
        let (h, c) = (self.heads, self.dim);
        let dh = c / h;
        let w = &self.kv.weight;
        // [H, B, dh] -> absorbed queries [B, H, C_in].
        let q = self.q.forward(query)?;
        let q = q.reshape((b, h, dh))?.transpose(0, 1)?.contiguous()?;
        let wk = w.narrow(0, 0, c)?.reshape((h, dh, c_in))?;
        count_matmul(h * b, dh, c_in);
        let qt = q.matmul(&wk)?.transpose(0, 1)?.contiguous()?;
        let bias3 = bias.reshape((bias.dim(0)?, 1, m))?.contiguous()?;
        let op = crate::fused::SharedKeyAttention {
            scale: 1.0 / (dh as f32).sqrt(),
        };
        count_matmul(2 * b * h, c_in, m);
        // [B, H, C_in] -> [H, B, C_in] -> values [H, B, dh] -> [B, C].
        let z = qt.apply_op3(&set.contiguous()?, &bias3, op)?;
        let z = z.transpose(0, 1)?.contiguous()?;
        let wv_t = w
            .narrow(0, c, c)?
            .reshape((h, dh, c_in))?
            .transpose(1, 2)?
            .contiguous()?;
        count_matmul(h * b, c_in, dh);
        let mut v = z.matmul(&wv_t)?.transpose(0, 1)?.reshape((b, c))?;
        if let Some(bv) = &self.kv.bias {
            v = crate::fused::broadcast_add(&v, &bv.narrow(0, c, c)?)?;
        }
        self.o.forward(&v.reshape((b, 1, c))?)
    }

    /// Attention with position embeddings added to queries and keys but not
    /// to values (paper eqs. 1 and 2): queries `query + q_pos` `[B, Lq, C]`,
    /// keys `mem + k_pos`, values `mem` `[B, Lk, C]`; the positions broadcast
    /// over B. Projects `mem` once: `W_k (m + p) = W_k m + W_k p`.
    /// Returns `[B, Lq, C]`.
    pub fn forward_pos(
        &self,
        query: &Tensor,
        q_pos: Option<&Tensor>,
        mem: &Tensor,
        k_pos: Option<&Tensor>,
        bias: Option<&Tensor>,
    ) -> Result<Tensor> {
        let c = self.dim;
        let mut q = self.q.forward(query)?;
        if let Some(p) = q_pos {
            q = crate::fused::broadcast_add(&q, &self.q.forward_rows_no_bias(p, 0, c)?)?;
        }
        let mut kv = self.kv.forward(mem)?;
        if let Some(p) = k_pos {
            let pk = self.kv.forward_rows_no_bias(p, 0, c)?;
            let pk = Tensor::cat(&[&pk, &pk.zeros_like()?], D::Minus1)?;
            kv = crate::fused::broadcast_add(&kv, &pk)?;
        }
        self.attend(&q, &kv, bias)
    }

    /// [`Self::forward_pos`] for self-attention of TTA's 4-feature tokens
    /// with positions on queries and keys (eq. 2): `y` `[N, T, 4]` (queries,
    /// keys and values), `pos` broadcastable to `[1, T, 4]`, `bias` `[T, T]`.
    /// Inference only (no backward), for a layer of 4 inputs and 4 outputs:
    /// per head, the query and key projections fold into one 4x4 map on the
    /// query token (`M_h = s W_k^h^T W_q^h`, `c_h = s W_k^h^T b_q^h`; the key
    /// bias drops out of the softmax) and the value and output projections
    /// into one after the weighted sum (`A_h = W_o^h W_v^h`, `b = W_o b_v +
    /// b_o`, as the weights sum to 1), so that [`crate::fused::TokenAttention`]
    /// runs over the 4 token features alone. Returns the layer's output with
    /// its residual, `y + attention(y)`, `[N, T, 4]`.
    pub fn forward_tokens(&self, y: &Tensor, pos: &Tensor, bias: &Tensor) -> Result<Tensor> {
        const F: usize = crate::fused::TOKEN_FEATURES;
        let (n, t, f) = y.dims3()?;
        let (h, c) = (self.heads, self.dim);
        let dh = c / h;
        if f != F || self.o.weight.dim(0)? != F {
            candle_core::bail!("forward_tokens takes {F} features in and out, got {f}");
        }
        let scale = 1.0 / (dh as f64).sqrt();
        let w = &self.kv.weight;
        let per_head = |m: &Tensor| m.reshape((h, dh, F));
        // [H, dh, F] each.
        let (wq, wk, wv) = (
            per_head(&self.q.weight)?,
            per_head(&w.narrow(0, 0, c)?)?,
            per_head(&w.narrow(0, c, c)?)?,
        );
        // M_h = s W_k^h^T W_q^h [H, F, F]; c_h = s W_k^h^T b_q^h [H, F, 1].
        let wk_t = wk.transpose(1, 2)?.contiguous()?;
        let m = (wk_t.matmul(&wq.contiguous()?)? * scale)?;
        let cq = match &self.q.bias {
            Some(bq) => (wk_t.matmul(&bq.reshape((h, dh, 1))?)? * scale)?,
            None => Tensor::zeros((h, F, 1), DType::F32, y.device())?,
        };
        let heads = Tensor::cat(&[&m, &cq.reshape((h, 1, F))?], 1)?.flatten_all()?;
        // A = [W_o^h W_v^h]_h [F, H F]; b = W_o b_v + b_o [F].
        let wo = self
            .o
            .weight
            .reshape((F, h, dh))?
            .transpose(0, 1)?
            .contiguous()?;
        let a = wo
            .matmul(&wv.contiguous()?)?
            .transpose(0, 1)?
            .reshape((F, h * F))?;
        let mut b = match &self.kv.bias {
            Some(bv) => self
                .o
                .weight
                .matmul(&bv.narrow(0, c, c)?.reshape((c, 1))?)?
                .reshape(F)?,
            None => Tensor::zeros(F, DType::F32, y.device())?,
        };
        if let Some(bo) = &self.o.bias {
            b = (b + bo)?;
        }
        let pos = pos.broadcast_as((1, t, F))?.flatten_all()?;
        let params = Tensor::cat(&[&heads, &a.flatten_all()?, &b, &pos], 0)?;
        count_matmul(2 * n * t * h, F, t);
        y.contiguous()?.apply_op3_no_bwd(
            &params,
            &bias.contiguous()?,
            &crate::fused::TokenAttention { heads: h },
        )
    }

    /// Projected queries `[B, Lq, C]` and keys/values `[B, Lk, 2C]` -> output.
    fn attend(&self, q: &Tensor, kv: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
        let (b, lq, c) = q.dims3()?;
        let (_, lk, _) = kv.dims3()?;
        // Scores and weighted values.
        count_matmul(2 * b * lq, c, lk);
        if !bias.is_some_and(|t| t.track_op()) {
            let bias3 = match bias {
                Some(t) => {
                    let dims = t.dims();
                    let (bb, lqb) = (dims[0], dims[dims.len() - 2]);
                    t.reshape((bb, lqb, lk))?.contiguous()?
                }
                None => Tensor::zeros((1, 1, lk), DType::F32, q.device())?,
            };
            let op = crate::fused::FusedAttention {
                heads: self.heads,
                scale: 1.0 / ((c / self.heads) as f32).sqrt(),
            };
            let out = q.contiguous()?.apply_op3(&kv.contiguous()?, &bias3, op)?;
            return self.o.forward(&out);
        }
        let out = self.attend_basic(q, kv, bias, b, lq, lk)?;
        self.o.forward(&out)
    }

    /// The same attention from basic ops (with a backward pass).
    fn attend_basic(
        &self,
        q: &Tensor,
        kv: &Tensor,
        bias: Option<&Tensor>,
        b: usize,
        lq: usize,
        lk: usize,
    ) -> Result<Tensor> {
        let h = self.heads;
        let c = self.dim;
        let dh = c / h;
        let scale = 1.0 / (dh as f64).sqrt();
        // [B, L, C] -> [B, H, L, dh]
        let split = |x: Tensor, l: usize| -> Result<Tensor> {
            x.reshape((b, l, h, dh))?.transpose(1, 2)?.contiguous()
        };
        let k = split(kv.narrow(D::Minus1, 0, c)?, lk)?;
        let v = split(kv.narrow(D::Minus1, c, c)?, lk)?;
        let q = split(q.clone(), lq)?;
        // [B, H, Lq, Lk]
        let mut scores = (q.matmul(&k.t()?)? * scale)?;
        if let Some(bias) = bias {
            scores = scores.broadcast_add(bias)?;
        }
        let w = softmax_last(&scores)?;
        // [B, H, Lq, dh] -> [B, Lq, C]
        w.matmul(&v)?.transpose(1, 2)?.reshape((b, lq, c))
    }

    /// The basic-op attention even for plain tensors (to test the fused op).
    pub fn forward_basic(
        &self,
        query: &Tensor,
        key: &Tensor,
        value: &Tensor,
        bias: Option<&Tensor>,
    ) -> Result<Tensor> {
        let (b, lq, _) = query.dims3()?;
        let (_, lk, _) = key.dims3()?;
        let c = self.dim;
        let q = self.q.forward(query)?;
        let k = self.kv.forward(key)?.narrow(D::Minus1, 0, c)?;
        let v = self.kv.forward(value)?.narrow(D::Minus1, c, c)?;
        let kv = Tensor::cat(&[&k, &v], D::Minus1)?;
        let out = self.attend_basic(&q, &kv, bias, b, lq, lk)?;
        self.o.forward(&out)
    }
}

/// A pre-norm transformer decoder layer (paper eq. 1): self-attention among
/// the queries, cross-attention to a memory, MLP; each with a residual.
#[derive(Debug, Clone)]
pub struct DecoderLayer {
    ln_self: LayerNorm,
    self_attn: MultiHeadAttention,
    ln_cross: LayerNorm,
    cross_attn: MultiHeadAttention,
    ln_ffn: LayerNorm,
    ffn: FeedForward,
}

impl DecoderLayer {
    pub fn new(dim: usize, heads: usize, ffn_dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            ln_self: LayerNorm::new(dim, vb.pp("ln_self"))?,
            self_attn: MultiHeadAttention::new(dim, heads, vb.pp("self_attn"))?,
            ln_cross: LayerNorm::new(dim, vb.pp("ln_cross"))?,
            cross_attn: MultiHeadAttention::new(dim, heads, vb.pp("cross_attn"))?,
            ln_ffn: LayerNorm::new(dim, vb.pp("ln_ffn"))?,
            ffn: FeedForward::new(dim, ffn_dim, vb.pp("ffn"))?,
        })
    }

    /// `q` `[B, Lq, C]` queries with position embedding `q_pos` (broadcast to
    /// q), `mem` `[B, Lm, C]` memory with `mem_pos`. Returns `[B, Lq, C]`.
    pub fn forward(
        &self,
        q: &Tensor,
        q_pos: &Tensor,
        mem: &Tensor,
        mem_pos: &Tensor,
    ) -> Result<Tensor> {
        let x = self.ln_self.forward(q)?;
        let q = (q + self
            .self_attn
            .forward_pos(&x, Some(q_pos), &x, Some(q_pos), None)?)?;
        let x = self.ln_cross.forward(&q)?;
        let q = (&q
            + self
                .cross_attn
                .forward_pos(&x, Some(q_pos), mem, Some(mem_pos), None)?)?;
        let x = self.ln_ffn.forward(&q)?;
        &q + self.ffn.forward(&x)?
    }
}

/// A pre-norm transformer encoder layer with an optional additive mask.
#[derive(Debug, Clone)]
pub struct EncoderLayer {
    ln_attn: LayerNorm,
    attn: MultiHeadAttention,
    ln_ffn: LayerNorm,
    ffn: FeedForward,
}

impl EncoderLayer {
    pub fn new(dim: usize, heads: usize, ffn_dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            ln_attn: LayerNorm::new(dim, vb.pp("ln_attn"))?,
            attn: MultiHeadAttention::new(dim, heads, vb.pp("attn"))?,
            ln_ffn: LayerNorm::new(dim, vb.pp("ln_ffn"))?,
            ffn: FeedForward::new(dim, ffn_dim, vb.pp("ffn"))?,
        })
    }

    /// `x` `[B, L, C]`, `bias` broadcastable to `[B, 1, L, L]`. Returns `[B, L, C]`.
    pub fn forward(&self, x: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
        let y = self.ln_attn.forward(x)?;
        let x = (x + self.attn.forward(&y, &y, &y, bias)?)?;
        let y = self.ln_ffn.forward(&x)?;
        &x + self.ffn.forward(&y)?
    }

    /// [`Self::forward`]'s output at the last position alone, `[B, 1, C]`:
    /// the last token attends over all L tokens as before, and no other
    /// query, residual or FFN row is computed (for a last layer whose only
    /// use is a class token at the end).
    pub fn forward_last(&self, x: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
        let l = x.dim(1)?;
        let y = self.ln_attn.forward(x)?;
        let last = |t: &Tensor| t.narrow(1, l - 1, 1);
        // A per-query bias keeps its last query row; a key mask stays as is.
        let bias = match bias {
            Some(b) if b.rank() >= 2 && b.dim(D::Minus2)? == l && l > 1 => {
                Some(b.narrow(D::Minus2, l - 1, 1)?)
            }
            other => other.cloned(),
        };
        let x = (last(x)? + self.attn.forward(&last(&y)?, &y, &y, bias.as_ref())?)?;
        let y = self.ln_ffn.forward(&x)?;
        &x + self.ffn.forward(&y)?
    }
}

/// The largest absolute value of `a - b` (shapes must match): for checks
/// of one computation against another.
pub fn max_abs_diff(a: &Tensor, b: &Tensor) -> Result<f32> {
    (a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()
}

/// Builds plain (non-variable) tensors from a var map, for a fast inference
/// copy of a model: layers built from them take the fused kernels.
pub fn frozen_tensors(varmap: &VarMap) -> Result<HashMap<String, Tensor>> {
    let data = varmap
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("var map lock poisoned".into()))?;
    data.iter()
        .map(|(k, v)| Ok((k.clone(), v.as_tensor().detach().copy()?)))
        .collect()
}
