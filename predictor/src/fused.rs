//! Fused CPU kernels with their own backward passes: multi-head attention and
//! layer normalization. Each replaces a dozen candle ops (and as many
//! allocations) by one pass over contiguous f32 data, in training and in
//! inference alike; [`crate::nn`] keeps the basic-op versions to test them.

use std::ops::Range;

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// Biases at or below this mark a masked key (see [`crate::nn::MASK_BIAS`]).
const SKIP_BIAS: f32 = -1e8;

/// Defines each kernel `fn` inside it twice over: as written, and compiled
/// a second time for AVX2, the one run where the CPU has it. The kernels'
/// 8-lane accumulators then fill one 256-bit register instead of two SSE
/// ones. The results are bit for bit the same, since the lanes and the
/// order of every sum are fixed by the code and Rust never fuses a multiply
/// and an add on its own.
macro_rules! wide {
    ($($(#[$meta:meta])* fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $body:block)*) => {$(
        $(#[$meta])*
        #[allow(unsafe_code)]
        fn $name($($arg: $ty),*) {
            #[inline(always)]
            $(#[$meta])*
            fn kernel($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                $(#[$meta])*
                fn avx2($($arg: $ty),*) {
                    kernel($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has the one feature `avx2` is built for.
                    return unsafe { avx2($($arg),*) };
                }
            }
            kernel($($arg),*)
        }
    )*};
}

/// The contiguous f32 data of an argument.
fn slice<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&s.as_slice::<f32>()?[a..b]),
        None => candle_core::bail!("fused kernels need contiguous inputs"),
    }
}

/// `sum(a * b)` in 8 independent lanes (so that it vectorizes).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (xa, xb) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += xa[l] * xb[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `sum(a)` in 8 independent lanes (so that it vectorizes).
#[inline(always)]
fn sum8(a: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let chunks = a.chunks_exact(8);
    let tail: f32 = chunks.remainder().iter().sum();
    for x in chunks {
        for l in 0..8 {
            acc[l] += x[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `max(a)` (-inf when empty) in 8 independent lanes (so that it vectorizes).
#[inline(always)]
fn max8(a: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; 8];
    let chunks = a.chunks_exact(8);
    let tail = chunks
        .remainder()
        .iter()
        .fold(f32::NEG_INFINITY, |m, &v| m.max(v));
    for x in chunks {
        for l in 0..8 {
            acc[l] = acc[l].max(x[l]);
        }
    }
    acc.iter().fold(tail, |m, &v| m.max(v))
}

/// `out += sum_j p[j] v[j * stride..][..dh]` for `out` `[dh]`: the weighted
/// sum of value rows, 8 output lanes at a time with their sums held in
/// registers over j (an axpy per row would load and store `out` each time).
#[inline(always)]
fn weighted_sum(p: &[f32], v: &[f32], stride: usize, out: &mut [f32]) {
    let dh = out.len();
    let full = dh / 8 * 8;
    for d0 in (0..full).step_by(8) {
        let mut acc = [0f32; 8];
        for (j, &pj) in p.iter().enumerate() {
            let v8 = &v[j * stride + d0..][..8];
            for l in 0..8 {
                acc[l] += pj * v8[l];
            }
        }
        for l in 0..8 {
            out[d0 + l] += acc[l];
        }
    }
    for d in full..dh {
        out[d] += p
            .iter()
            .enumerate()
            .map(|(j, &pj)| pj * v[j * stride + d])
            .sum::<f32>();
    }
}

/// `o += w * v`
#[inline(always)]
fn axpy(w: f32, v: &[f32], o: &mut [f32]) {
    for (od, vd) in o.iter_mut().zip(v) {
        *od += w * vd;
    }
}

/// Runs a backward op over (x, y, grad) that returns the gradients of x and
/// y flattened one after the other (see [`flat_grads`]), and gives them
/// their shapes back.
fn two_grads(
    x: &Tensor,
    y: &Tensor,
    grad: &Tensor,
    op: &impl CustomOp3,
) -> Result<(Tensor, Tensor)> {
    let flat = x.apply_op3_no_bwd(y, &grad.contiguous()?, op)?;
    let n = x.elem_count();
    let dx = flat.narrow(0, 0, n)?.reshape(x.shape())?;
    let dy = flat.narrow(0, n, y.elem_count())?.reshape(y.shape())?;
    Ok((dx, dy))
}

/// Two gradients as one flat output of a backward op: `dx` then `dy`.
fn flat_grads(mut dx: Vec<f32>, dy: &[f32]) -> (CpuStorage, Shape) {
    dx.extend_from_slice(dy);
    let n = dx.len();
    (CpuStorage::F32(dx), Shape::from(n))
}

/// Attention sizes, checked once: q `[B, Lq, C]`, kv `[B, Lk, 2C]` (keys then
/// values), bias `[Bb, Lqb, Lk]` with `Bb` 1 or B and `Lqb` 1 or Lq.
#[derive(Debug, Clone, Copy)]
struct AttnDims {
    b: usize,
    lq: usize,
    lk: usize,
    c: usize,
    heads: usize,
    bias_b: usize,
    bias_q: usize,
}

impl AttnDims {
    fn new(q: &Shape, kv: &Shape, bias: &Shape, heads: usize) -> Result<Self> {
        let (b, lq, c) = q.dims3()?;
        let (b2, lk, c2) = kv.dims3()?;
        let (bb, lqb, lk3) = bias.dims3()?;
        if b2 != b
            || c2 != 2 * c
            || lk3 != lk
            || !(bb == 1 || bb == b)
            || !(lqb == 1 || lqb == lq)
            || heads == 0
            || c % heads != 0
        {
            candle_core::bail!(
                "fused attention shapes: q {q:?} kv {kv:?} bias {bias:?}, {heads} heads"
            );
        }
        Ok(Self {
            b,
            lq,
            lk,
            c,
            heads,
            bias_b: bb,
            bias_q: lqb,
        })
    }

    fn bias_row<'a>(&self, bias: &'a [f32], bi: usize, i: usize) -> &'a [f32] {
        let bb = if self.bias_b == 1 { 0 } else { bi };
        let ii = if self.bias_q == 1 { 0 } else { i };
        &bias[(bb * self.bias_q + ii) * self.lk..][..self.lk]
    }
}

/// `e^x` to ~2e-7 relative error, branch-free so that loops over slices
/// vectorize (libm's `expf` is a call per element): x = n ln2 + r with
/// |r| <= ln2 / 2, a degree-6 Taylor polynomial for e^r, 2^n from the bits.
#[inline(always)]
fn exp_approx(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // 1.5 * 2^23: adding and subtracting it rounds to the nearest integer.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let t = x * LOG2E + ROUND;
    let n = t - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let poly = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // t's low mantissa bits hold n: 2^n from integer ops alone (a float to
    // int cast would saturate and not vectorize).
    let n_bits = t.to_bits().wrapping_sub(ROUND.to_bits());
    let scale = f32::from_bits(n_bits.wrapping_add(127) << 23);
    poly * scale
}

/// One head's keys and values of one batch row, packed for the kernels:
/// keys transposed in chunks of 8 (`kt` `[Lkp / 8, dh, 8]`, so that scores
/// vectorize over keys and each chunk's loop over d reads on; `Lkp` is `Lk`
/// rounded up to 8 lanes, the padding keys masked) and values `[Lk, dh]`;
/// for the backward pass also values transposed the same way (`vt`, for
/// `g v^T` over keys).
struct HeadKv {
    dh: usize,
    lk: usize,
    lkp: usize,
    kt: Vec<f32>,
    v: Vec<f32>,
    vt: Vec<f32>,
}

impl HeadKv {
    /// `backward`: also pack `vt`.
    fn new(dh: usize, lk: usize, backward: bool) -> Self {
        let lkp = lk.div_ceil(8) * 8;
        Self {
            dh,
            lk,
            lkp,
            kt: vec![0.0; dh * lkp],
            v: vec![0.0; lk * dh],
            vt: vec![0.0; if backward { dh * lkp } else { 0 }],
        }
    }

    /// Packs head `hh` of `kv_b` `[Lk, 2C]` (keys then values).
    #[inline(always)]
    fn fill(&mut self, kv_b: &[f32], c: usize, hh: usize) {
        let (dh, lk) = (self.dh, self.lk);
        let backward = !self.vt.is_empty();
        for j in 0..lk {
            let k = &kv_b[j * 2 * c + hh * dh..][..dh];
            let v = &kv_b[j * 2 * c + c + hh * dh..][..dh];
            let at = (j / 8) * dh * 8 + j % 8;
            for (d, &kd) in k.iter().enumerate() {
                self.kt[at + d * 8] = kd;
            }
            self.v[j * dh..(j + 1) * dh].copy_from_slice(v);
            if backward {
                for (d, &vd) in v.iter().enumerate() {
                    self.vt[at + d * 8] = vd;
                }
            }
        }
    }

    /// `out[j] += scale sum_d w[d] rows[j / 8][d][j % 8]` for `rows`
    /// `[Lkp / 8, dh, 8]` and `out` `[Lkp]`, one 8-key chunk at a time (its
    /// sums held in registers over d).
    #[inline(always)]
    fn rows_dot(&self, rows: &[f32], w: &[f32], scale: f32, out: &mut [f32]) {
        for (o8, rows_c) in out.chunks_exact_mut(8).zip(rows.chunks_exact(self.dh * 8)) {
            let mut acc = [0f32; 8];
            for (r8, &wd) in rows_c.chunks_exact(8).zip(w) {
                for l in 0..8 {
                    acc[l] += wd * r8[l];
                }
            }
            for l in 0..8 {
                o8[l] += scale * acc[l];
            }
        }
    }

    /// Softmax weights `p` `[Lkp]` of query head `qh` `[dh]` under the
    /// additive `bias` `[Lk]` (masked keys, bias <= SKIP_BIAS, and the padding
    /// get exactly 0; a row with every key masked gets uniform weights over
    /// the Lk keys, as a softmax over equal biases does). Only the 8-key
    /// chunks `live` ([`live_chunks`]) are scored and written: the rest of
    /// `p` is left as it was and must be read as 0.
    #[inline(always)]
    fn weights(&self, qh: &[f32], bias: &[f32], scale: f32, live: Range<usize>, p: &mut [f32]) {
        let (k0, k1) = (live.start * 8, live.end * 8);
        let real = self.lk.min(k1) - k0;
        let p = &mut p[k0..k1];
        // Masked keys start at -inf and stay there (-inf + finite).
        for (pj, &bj) in p.iter_mut().zip(&bias[k0..k0 + real]) {
            *pj = if bj > SKIP_BIAS {
                bj
            } else {
                f32::NEG_INFINITY
            };
        }
        p[real..].fill(f32::NEG_INFINITY);
        let chunk = self.dh * 8;
        self.rows_dot(&self.kt[live.start * chunk..live.end * chunk], qh, scale, p);
        // A row with every key masked has every chunk live, so `real` is Lk.
        softmax_masked(p, real);
    }

    /// Every 8-key chunk of `[Lkp]`.
    fn all_chunks(&self) -> Range<usize> {
        0..self.lkp / 8
    }
}

/// The indices from the first to the last element of `xs` that is `live`
/// (`None` when none is).
#[inline(always)]
fn live_span(xs: &[f32], live: impl Fn(&f32) -> bool) -> Option<Range<usize>> {
    Some(xs.iter().position(&live)?..xs.iter().rposition(&live)? + 1)
}

/// The 8-key chunks that hold every unmasked key of `bias` `[Lk]` (a
/// window or causal mask leaves the rest out); every chunk when no key is
/// unmasked, so that the row gets its uniform weights. Scores and softmax
/// over these chunks alone equal those over all keys bit for bit: the
/// chunks start on 8-key boundaries, so each key keeps its lane in
/// [`sum8`] and [`max8`], and the chunks left out would add exact zeros.
#[inline(always)]
fn live_chunks(bias: &[f32]) -> Range<usize> {
    match live_span(bias, |b| *b > SKIP_BIAS) {
        Some(keys) => keys.start / 8..(keys.end - 1) / 8 + 1,
        None => 0..bias.len().div_ceil(8),
    }
}

/// Softmax in place over scores `p` in which masked keys are -inf: they get
/// exactly 0, and a row with every key masked gets uniform weights over its
/// first `lk` entries (the real keys; the rest is padding).
#[inline(always)]
fn softmax_masked(p: &mut [f32], lk: usize) {
    // Each loop below is one simple pass, so that it vectorizes.
    let max = max8(p);
    if max == f32::NEG_INFINITY {
        p.fill(0.0);
        p[..lk].fill(1.0 / lk as f32);
        return;
    }
    for pj in p.iter_mut() {
        // exp(-inf) would be clamped to a tiny positive weight: keep 0.
        let keep = *pj != f32::NEG_INFINITY;
        let e = exp_approx(*pj - max);
        *pj = if keep { e } else { 0.0 };
    }
    let sum = sum8(p);
    let inv = 1.0 / sum;
    p.iter_mut().for_each(|pj| *pj *= inv);
}

/// Softmax weights `p` `[M]` of query `q` `[d]` over the keys
/// `keys[j * stride..][..d]` under the additive `bias` `[M]`: masked keys
/// get exactly 0, a row with every key masked uniform weights (as in
/// [`HeadKv::weights`]).
#[inline(always)]
fn row_weights(q: &[f32], keys: &[f32], stride: usize, bias: &[f32], scale: f32, p: &mut [f32]) {
    let d = q.len();
    for (j, (pj, &bj)) in p.iter_mut().zip(bias).enumerate() {
        *pj = if bj > SKIP_BIAS {
            bj + scale * dot(q, &keys[j * stride..][..d])
        } else {
            f32::NEG_INFINITY
        };
    }
    softmax_masked(p, bias.len());
}

wide! {
    /// Attention of one query over one batch row, head by head, straight from
    /// the unpacked rows (packing the keys would cost more than one query's
    /// scores): q `[C]`, kv_b `[Lk, 2C]`, bias `[Lk]`, out `[C]`, p scratch
    /// `[Lk]`.
    fn attend_one_query(
        q: &[f32],
        kv_b: &[f32],
        bias: &[f32],
        heads: usize,
        scale: f32,
        p: &mut [f32],
        out: &mut [f32],
    ) {
        let c = q.len();
        let dh = c / heads;
        for hh in 0..heads {
            let qh = &q[hh * dh..][..dh];
            row_weights(qh, &kv_b[hh * dh..], 2 * c, bias, scale, p);
            // Keys outside the first..=last unmasked one add exact zeros.
            let keys = live_span(p, |w| *w != 0.0).unwrap_or(0..0);
            weighted_sum(
                &p[keys.clone()],
                &kv_b[keys.start * 2 * c + c + hh * dh..],
                2 * c,
                &mut out[hh * dh..][..dh],
            );
        }
    }
}

wide! {
    /// Attention of the Lq queries of batch row `bi`, head by head: q_b
    /// `[Lq, C]`, kv_b `[Lk, 2C]`, out_b `[Lq, C]` (zeroed); `head`, `p` and
    /// `live` (each query's [`live_chunks`], found once for all heads)
    /// scratch.
    #[allow(clippy::too_many_arguments)]
    fn attend_rows(
        q_b: &[f32],
        kv_b: &[f32],
        d: &AttnDims,
        bias: &[f32],
        bi: usize,
        scale: f32,
        head: &mut HeadKv,
        p: &mut [f32],
        live: &mut Vec<Range<usize>>,
        out_b: &mut [f32],
    ) {
        let (lq, lk, c) = (d.lq, d.lk, d.c);
        let dh = c / d.heads;
        live.clear();
        live.extend((0..lq).map(|i| live_chunks(d.bias_row(bias, bi, i))));
        for hh in 0..d.heads {
            head.fill(kv_b, c, hh);
            for (i, chunks) in live.iter().enumerate() {
                let qh = &q_b[i * c + hh * dh..][..dh];
                let keys = chunks.start * 8..lk.min(chunks.end * 8);
                head.weights(qh, d.bias_row(bias, bi, i), scale, chunks.clone(), p);
                weighted_sum(
                    &p[keys.clone()],
                    &head.v[keys.start * dh..],
                    dh,
                    &mut out_b[i * c + hh * dh..][..dh],
                );
            }
        }
    }
}

/// Per-thread scratch of [`attend_rows_bwd`]: the packed head, weights and
/// score gradients `[Lkp]`, a head's key and value gradients `[Lk, dh]`.
struct BwdScratch {
    head: HeadKv,
    p: Vec<f32>,
    ds: Vec<f32>,
    dk: Vec<f32>,
    dv: Vec<f32>,
}

impl BwdScratch {
    fn new(dh: usize, lk: usize) -> Self {
        let head = HeadKv::new(dh, lk, true);
        let lkp = head.lkp;
        Self {
            head,
            p: vec![0.0; lkp],
            ds: vec![0.0; lkp],
            dk: vec![0.0; lk * dh],
            dv: vec![0.0; lk * dh],
        }
    }
}

wide! {
    /// The backward pass of [`attend_rows`] for batch row `bi`: g_b `[Lq, C]`
    /// the output's gradient; writes dq_b `[Lq, C]` and dkv_b `[Lk, 2C]`.
    #[allow(clippy::too_many_arguments)]
    fn attend_rows_bwd(
        q_b: &[f32],
        g_b: &[f32],
        kv_b: &[f32],
        d: &AttnDims,
        bias: &[f32],
        bi: usize,
        scale: f32,
        scratch: &mut BwdScratch,
        dq_b: &mut [f32],
        dkv_b: &mut [f32],
    ) {
        let BwdScratch {
            head,
            p,
            ds,
            dk,
            dv,
        } = scratch;
        let (lq, lk, c) = (d.lq, d.lk, d.c);
        let dh = c / d.heads;
        for hh in 0..d.heads {
            head.fill(kv_b, c, hh);
            dk.fill(0.0);
            dv.fill(0.0);
            for i in 0..lq {
                let qh = &q_b[i * c + hh * dh..][..dh];
                let gh = &g_b[i * c + hh * dh..][..dh];
                head.weights(qh, d.bias_row(bias, bi, i), scale, head.all_chunks(), p);
                // dp_j = g . v_j (into ds), D = sum_j p_j dp_j,
                // ds_j = scale p_j (dp_j - D).
                ds.fill(0.0);
                head.rows_dot(&head.vt, gh, 1.0, ds);
                let dsum = dot(p, ds);
                ds.iter_mut()
                    .zip(p.iter())
                    .for_each(|(dsj, &pj)| *dsj = pj * (*dsj - dsum) * scale);
                // dv_j += p_j g; dq += ds_j k_j; dk_j += ds_j q.
                let dqh = &mut dq_b[i * c + hh * dh..][..dh];
                for j in 0..lk {
                    if p[j] == 0.0 {
                        continue;
                    }
                    axpy(p[j], gh, &mut dv[j * dh..(j + 1) * dh]);
                    axpy(ds[j], &kv_b[j * 2 * c + hh * dh..][..dh], dqh);
                    axpy(ds[j], qh, &mut dk[j * dh..(j + 1) * dh]);
                }
            }
            for j in 0..lk {
                let ko = j * 2 * c + hh * dh;
                dkv_b[ko..ko + dh].copy_from_slice(&dk[j * dh..(j + 1) * dh]);
                let vo = ko + c;
                dkv_b[vo..vo + dh].copy_from_slice(&dv[j * dh..(j + 1) * dh]);
            }
        }
    }
}

/// Fused multi-head attention: `softmax(q k^T / sqrt(dh) + bias) v` per head
/// over q `[B, Lq, H*dh]`, kv `[B, Lk, 2*H*dh]` (keys then values) and an
/// additive bias `[Bb, Lqb, Lk]` (not differentiated: a mask). Returns
/// `[B, Lq, H*dh]`; parallel over B. The backward pass recomputes the
/// weights instead of storing them.
pub struct FusedAttention {
    pub heads: usize,
    pub scale: f32,
}

impl CustomOp3 for FusedAttention {
    fn name(&self) -> &'static str {
        "destine-fused-attention"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (q, kv, bias) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let d = AttnDims::new(l1.shape(), l2.shape(), l3.shape(), self.heads)?;
        let (lq, lk, c) = (d.lq, d.lk, d.c);
        let dh = c / d.heads;
        let mut out = vec![0f32; d.b * lq * c];
        if lq == 1 {
            out.par_chunks_mut(c).enumerate().for_each_init(
                || vec![0f32; lk],
                |p, (bi, out_b)| {
                    let kv_b = &kv[bi * lk * 2 * c..][..lk * 2 * c];
                    let qb = &q[bi * c..][..c];
                    let bias_b = d.bias_row(bias, bi, 0);
                    attend_one_query(qb, kv_b, bias_b, d.heads, self.scale, p, out_b);
                },
            );
            return Ok((CpuStorage::F32(out), Shape::from((d.b, lq, c))));
        }
        out.par_chunks_mut(lq * c).enumerate().for_each_init(
            || {
                let head = HeadKv::new(dh, lk, false);
                let p = vec![0f32; head.lkp];
                (head, p, Vec::with_capacity(lq))
            },
            |(head, p, live), (bi, out_b)| {
                let kv_b = &kv[bi * lk * 2 * c..][..lk * 2 * c];
                let q_b = &q[bi * lq * c..][..lq * c];
                attend_rows(q_b, kv_b, &d, bias, bi, self.scale, head, p, live, out_b);
            },
        );
        Ok((CpuStorage::F32(out), Shape::from((d.b, lq, c))))
    }

    fn bwd(
        &self,
        q: &Tensor,
        kv: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let d = AttnDims::new(q.shape(), kv.shape(), bias.shape(), self.heads)?;
        let op = FusedAttentionBwd {
            dims: d,
            scale: self.scale,
            bias: bias.flatten_all()?.to_vec1::<f32>()?,
        };
        let (dq, dkv) = two_grads(q, kv, grad, &op)?;
        Ok((Some(dq), Some(dkv), None))
    }
}

/// The attention's backward pass over (q, kv, grad of the output): returns
/// `[B*Lq*C + B*Lk*2C]`, the gradients of q then of kv, flattened.
struct FusedAttentionBwd {
    dims: AttnDims,
    scale: f32,
    bias: Vec<f32>,
}

impl CustomOp3 for FusedAttentionBwd {
    fn name(&self) -> &'static str {
        "destine-fused-attention-bwd"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (q, kv, g) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let d = self.dims;
        let (lq, lk, c) = (d.lq, d.lk, d.c);
        let dh = c / d.heads;
        if q.len() != d.b * lq * c || kv.len() != d.b * lk * 2 * c || g.len() != q.len() {
            candle_core::bail!("fused attention backward: sizes changed");
        }
        let mut dq = vec![0f32; d.b * lq * c];
        let mut dkv = vec![0f32; d.b * lk * 2 * c];
        dq.par_chunks_mut(lq * c)
            .zip(dkv.par_chunks_mut(lk * 2 * c))
            .enumerate()
            .for_each_init(
                || BwdScratch::new(dh, lk),
                |scratch, (bi, (dq_b, dkv_b))| {
                    let kv_b = &kv[bi * lk * 2 * c..][..lk * 2 * c];
                    let q_b = &q[bi * lq * c..][..lq * c];
                    let g_b = &g[bi * lq * c..][..lq * c];
                    let (bias, scale) = (&self.bias[..], self.scale);
                    attend_rows_bwd(q_b, g_b, kv_b, &d, bias, bi, scale, scratch, dq_b, dkv_b);
                },
            );
        Ok(flat_grads(dq, &dkv))
    }
}

/// Sizes of a shared-key attention, checked once: q `[B, H, C]`, keys `[B,
/// M, C]`, bias `[Bb, 1, M]` with `Bb` 1 or B.
#[derive(Debug, Clone, Copy)]
struct SharedDims {
    b: usize,
    h: usize,
    m: usize,
    c: usize,
    bias_b: usize,
}

impl SharedDims {
    fn new(q: &Shape, keys: &Shape, bias: &Shape) -> Result<Self> {
        let (b, h, c) = q.dims3()?;
        let (b2, m, c2) = keys.dims3()?;
        let (bb, one, m3) = bias.dims3()?;
        if b2 != b || c2 != c || m3 != m || one != 1 || !(bb == 1 || bb == b) || m == 0 {
            candle_core::bail!("shared-key attention shapes: q {q:?} keys {keys:?} bias {bias:?}");
        }
        Ok(Self {
            b,
            h,
            m,
            c,
            bias_b: bb,
        })
    }

    fn bias_row<'a>(&self, bias: &'a [f32], bi: usize) -> &'a [f32] {
        let bb = if self.bias_b == 1 { 0 } else { bi };
        &bias[bb * self.m..][..self.m]
    }
}

wide! {
    /// [`SharedKeyAttention`] for one batch row: q_b `[H, C]`, e_b `[M, C]`,
    /// bias_b `[M]`, out_b `[H, C]` (zeroed), p scratch `[M]`.
    fn shared_rows(
        q_b: &[f32],
        e_b: &[f32],
        bias_b: &[f32],
        scale: f32,
        p: &mut [f32],
        out_b: &mut [f32],
    ) {
        let c = e_b.len() / bias_b.len().max(1);
        for (qh, o) in q_b.chunks_exact(c).zip(out_b.chunks_exact_mut(c)) {
            row_weights(qh, e_b, c, bias_b, scale, p);
            for (j, &pj) in p.iter().enumerate() {
                if pj != 0.0 {
                    axpy(pj, &e_b[j * c..][..c], o);
                }
            }
        }
    }
}

wide! {
    /// The backward pass of [`shared_rows`]: g_b `[H, C]` the output's
    /// gradient; adds into dq_b `[H, C]` and de_b `[M, C]` (zeroed); p and ds
    /// scratch `[M]`.
    #[allow(clippy::too_many_arguments)]
    fn shared_rows_bwd(
        q_b: &[f32],
        g_b: &[f32],
        e_b: &[f32],
        bias_b: &[f32],
        scale: f32,
        p: &mut [f32],
        ds: &mut [f32],
        dq_b: &mut [f32],
        de_b: &mut [f32],
    ) {
        let m = bias_b.len();
        let c = e_b.len() / m.max(1);
        for ((qh, gh), dqh) in q_b
            .chunks_exact(c)
            .zip(g_b.chunks_exact(c))
            .zip(dq_b.chunks_exact_mut(c))
        {
            row_weights(qh, e_b, c, bias_b, scale, p);
            // dp_j = g . e_j, D = sum_j p_j dp_j, ds_j = scale p_j (dp_j - D).
            for (j, dsj) in ds.iter_mut().enumerate() {
                *dsj = if p[j] != 0.0 {
                    dot(gh, &e_b[j * c..][..c])
                } else {
                    0.0
                };
            }
            let dsum = dot(p, ds);
            ds.iter_mut()
                .zip(p.iter())
                .for_each(|(dsj, &pj)| *dsj = pj * (*dsj - dsum) * scale);
            // dq += ds_j e_j; de_j += p_j g + ds_j q.
            for j in 0..m {
                if p[j] == 0.0 {
                    continue;
                }
                axpy(ds[j], &e_b[j * c..][..c], dqh);
                let dej = &mut de_b[j * c..][..c];
                axpy(p[j], gh, dej);
                axpy(ds[j], qh, dej);
            }
        }
    }
}

/// Attention of H queries over one shared set of M keys that are also the
/// values: per batch row and query, `z_h = softmax(scale q_h E^T + bias) E`
/// over q `[B, H, C]`, E `[B, M, C]` and bias `[Bb, 1, M]` (a mask, not
/// differentiated). Returns `[B, H, C]`; parallel over B.
///
/// This is multi-head attention over a set with the key and value
/// projections moved off the M keys: `q_h . (W_k,h e + b_k,h)` is
/// `(W_k,h^T q_h) . e` plus a term the same for every key (which the
/// softmax drops), and `sum_j p_j (W_v,h e_j + b_v,h)` is
/// `W_v,h (sum_j p_j e_j) + b_v,h` (see
/// [`crate::nn::MultiHeadAttention::forward_set`]).
pub struct SharedKeyAttention {
    pub scale: f32,
}

impl CustomOp3 for SharedKeyAttention {
    fn name(&self) -> &'static str {
        "destine-shared-key-attention"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (q, e, bias) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let d = SharedDims::new(l1.shape(), l2.shape(), l3.shape())?;
        let (h, m, c) = (d.h, d.m, d.c);
        let mut out = vec![0f32; d.b * h * c];
        out.par_chunks_mut(h * c).enumerate().for_each_init(
            || vec![0f32; m],
            |p, (bi, out_b)| {
                let e_b = &e[bi * m * c..][..m * c];
                let q_b = &q[bi * h * c..][..h * c];
                shared_rows(q_b, e_b, d.bias_row(bias, bi), self.scale, p, out_b);
            },
        );
        Ok((CpuStorage::F32(out), Shape::from((d.b, h, c))))
    }

    fn bwd(
        &self,
        q: &Tensor,
        e: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let d = SharedDims::new(q.shape(), e.shape(), bias.shape())?;
        let op = SharedKeyAttentionBwd {
            dims: d,
            scale: self.scale,
            bias: bias.flatten_all()?.to_vec1::<f32>()?,
        };
        let (dq, de) = two_grads(q, e, grad, &op)?;
        Ok((Some(dq), Some(de), None))
    }
}

/// The shared-key attention's backward pass over (q, E, grad of the
/// output): returns `[B*H*C + B*M*C]`, the gradients of q then of E.
struct SharedKeyAttentionBwd {
    dims: SharedDims,
    scale: f32,
    bias: Vec<f32>,
}

impl CustomOp3 for SharedKeyAttentionBwd {
    fn name(&self) -> &'static str {
        "destine-shared-key-attention-bwd"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (q, e, g) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let d = self.dims;
        let (h, m, c) = (d.h, d.m, d.c);
        if q.len() != d.b * h * c || e.len() != d.b * m * c || g.len() != q.len() {
            candle_core::bail!("shared-key attention backward: sizes changed");
        }
        let mut dq = vec![0f32; d.b * h * c];
        let mut de = vec![0f32; d.b * m * c];
        dq.par_chunks_mut(h * c)
            .zip(de.par_chunks_mut(m * c))
            .enumerate()
            .for_each_init(
                || (vec![0f32; m], vec![0f32; m]),
                |(p, ds), (bi, (dq_b, de_b))| {
                    let e_b = &e[bi * m * c..][..m * c];
                    let q_b = &q[bi * h * c..][..h * c];
                    let g_b = &g[bi * h * c..][..h * c];
                    let bias_b = d.bias_row(&self.bias, bi);
                    shared_rows_bwd(q_b, g_b, e_b, bias_b, self.scale, p, ds, dq_b, de_b);
                },
            );
        Ok(flat_grads(dq, &de))
    }
}

/// Layer normalization over the last dimension, `y = (x - mean) / sqrt(var +
/// eps) * w + b` for x `[R, C]` (any leading dimensions) and w, b `[C]`.
pub struct FusedLayerNorm {
    pub eps: f32,
}

/// Mean and reciprocal standard deviation of one row.
#[inline(always)]
fn moments(row: &[f32], eps: f32) -> (f32, f32) {
    let n = row.len().max(1) as f32;
    let mean = sum8(row) / n;
    let mut acc = [0f32; 8];
    let chunks = row.chunks_exact(8);
    let tail: f32 = chunks
        .remainder()
        .iter()
        .map(|v| (v - mean) * (v - mean))
        .sum();
    for x in chunks {
        for l in 0..8 {
            acc[l] += (x[l] - mean) * (x[l] - mean);
        }
    }
    let var = (acc.iter().sum::<f32>() + tail) / n;
    (mean, 1.0 / (var + eps).sqrt())
}

/// Layer norm of the rows of xc `[R, C]` into yc.
fn ln_rows(xc: &[f32], w: &[f32], b: &[f32], eps: f32, yc: &mut [f32]) {
    let c = w.len();
    for (yr, xr) in yc.chunks_exact_mut(c).zip(xc.chunks_exact(c)) {
        let (mean, rstd) = moments(xr, eps);
        for j in 0..c {
            yr[j] = (xr[j] - mean) * rstd * w[j] + b[j];
        }
    }
}

/// The backward pass of [`ln_rows`] over rows xc with gradients gc: writes
/// dxc and adds into dw and db `[C]`; xhat scratch `[C]`.
#[allow(clippy::too_many_arguments)]
fn ln_rows_bwd(
    xc: &[f32],
    gc: &[f32],
    w: &[f32],
    eps: f32,
    xhat: &mut [f32],
    dxc: &mut [f32],
    dw: &mut [f32],
    db: &mut [f32],
) {
    let c = w.len();
    for ((dxr, xr), gr) in dxc
        .chunks_exact_mut(c)
        .zip(xc.chunks_exact(c))
        .zip(gc.chunks_exact(c))
    {
        let (mean, rstd) = moments(xr, eps);
        let (mut mg, mut mgx) = (0f32, 0f32);
        for j in 0..c {
            xhat[j] = (xr[j] - mean) * rstd;
            let gw = gr[j] * w[j];
            mg += gw;
            mgx += gw * xhat[j];
            dw[j] += gr[j] * xhat[j];
            db[j] += gr[j];
        }
        mg /= c as f32;
        mgx /= c as f32;
        for j in 0..c {
            dxr[j] = rstd * (gr[j] * w[j] - mg - xhat[j] * mgx);
        }
    }
}

/// `relu(ln(y))` in place for the rows of yc `[R, C]`; params `[2, C]`: the
/// norm's gain and its bias.
fn ln_relu_rows(yc: &mut [f32], params: &[f32], eps: f32) {
    let c = params.len() / 2;
    let (w, wb) = params.split_at(c);
    for yr in yc.chunks_exact_mut(c) {
        let (mean, rstd) = moments(yr, eps);
        for j in 0..c {
            yr[j] = ((yr[j] - mean) * rstd * w[j] + wb[j]).max(0.0);
        }
    }
}

/// `relu(layer_norm(y))` over the last dimension, in place, for inference
/// (no backward pass): y `[R, C]`, params `[2, C]` (the norm's gain and
/// bias). After a linear layer's fused product and bias ([`LinearBias`]),
/// what a layer norm and a ReLU give in two passes and two new tensors.
pub struct LayerNormReluInPlace {
    pub eps: f32,
}

impl candle_core::InplaceOp2 for LayerNormReluInPlace {
    fn name(&self) -> &'static str {
        "destine-layer-norm-relu-in-place"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<()> {
        let params = slice(s2, l2)?;
        let c = params.len() / 2;
        let Some((a, b)) = l1.contiguous_offsets() else {
            candle_core::bail!("layer norm relu in place needs a contiguous input");
        };
        if c == 0 || params.len() != 2 * c || l1.shape().dims().last() != Some(&c) {
            candle_core::bail!(
                "layer norm relu shapes: y {:?} params {:?}",
                l1.shape(),
                l2.shape()
            );
        }
        let y = match s1 {
            CpuStorage::F32(v) => &mut v[a..b],
            _ => candle_core::bail!("layer norm relu in place takes f32"),
        };
        y.par_chunks_mut(c * LN_ROWS)
            .for_each(|yc| ln_relu_rows(yc, params, self.eps));
        Ok(())
    }
}

/// Rows per parallel task in the layer-norm kernels.
const LN_ROWS: usize = 64;

impl CustomOp3 for FusedLayerNorm {
    fn name(&self) -> &'static str {
        "destine-fused-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, w, b) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let c = w.len();
        if c == 0 || b.len() != c || l1.shape().dims().last() != Some(&c) {
            candle_core::bail!("fused layer norm shapes: x {:?} w [{c}]", l1.shape());
        }
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(c * LN_ROWS)
            .zip(x.par_chunks(c * LN_ROWS))
            .for_each(|(yc, xc)| ln_rows(xc, w, b, self.eps, yc));
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let c = w.elem_count();
        let flat =
            x.apply_op3_no_bwd(w, &grad.contiguous()?, &FusedLayerNormBwd { eps: self.eps })?;
        let n = x.elem_count();
        let dx = flat.narrow(0, 0, n)?.reshape(x.shape())?;
        let dw = flat.narrow(0, n, c)?;
        let db = flat.narrow(0, n + c, c)?;
        Ok((Some(dx), Some(dw), Some(db)))
    }
}

/// The layer norm's backward pass over (x, w, grad of y): returns
/// `[R*C + 2C]`, the gradients of x, w and b, flattened.
struct FusedLayerNormBwd {
    eps: f32,
}

impl CustomOp3 for FusedLayerNormBwd {
    fn name(&self) -> &'static str {
        "destine-fused-layer-norm-bwd"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, w, g) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let c = w.len();
        if c == 0 || g.len() != x.len() || x.len() % c != 0 {
            candle_core::bail!("fused layer norm backward shapes: x {:?}", l1.shape());
        }
        let mut dx = vec![0f32; x.len()];
        // Partial sums per fixed chunk of rows, added in order: the same
        // result whatever the thread count.
        let partials: Vec<(Vec<f32>, Vec<f32>)> = dx
            .par_chunks_mut(c * LN_ROWS)
            .zip(x.par_chunks(c * LN_ROWS).zip(g.par_chunks(c * LN_ROWS)))
            .map(|(dxc, (xc, gc))| {
                let mut dw = vec![0f32; c];
                let mut db = vec![0f32; c];
                let mut xhat = vec![0f32; c];
                ln_rows_bwd(xc, gc, w, self.eps, &mut xhat, dxc, &mut dw, &mut db);
                (dw, db)
            })
            .collect();
        let mut dw = vec![0f32; c];
        let mut db = vec![0f32; c];
        for (pw, pb) in &partials {
            dw.iter_mut().zip(pw).for_each(|(a, b)| *a += b);
            db.iter_mut().zip(pb).for_each(|(a, b)| *a += b);
        }
        dx.extend_from_slice(&dw);
        dx.extend_from_slice(&db);
        let n = dx.len();
        Ok((CpuStorage::F32(dx), Shape::from(n)))
    }
}

/// Appends the rows of x `[R, P]` plus p `[P]` to y.
fn add_rows(x: &[f32], p: &[f32], y: &mut Vec<f32>) {
    for xr in x.chunks_exact(p.len()) {
        y.extend(xr.iter().zip(p).map(|(a, b)| a + b));
    }
}

/// Appends `max(x, 0)` to y.
fn relu_into(x: &[f32], y: &mut Vec<f32>) {
    y.extend(x.iter().map(|v| v.max(0.0)));
}

/// `x W^T + b` for inference (no backward pass): x `[R, in]`, `W^T`
/// `[in, out]`, b `[out]`, all contiguous. The output starts as the bias
/// rows and the product accumulates into it, one pass fewer than a product
/// into zeros followed by a bias pass.
pub struct LinearBias;

impl CustomOp3 for LinearBias {
    fn name(&self) -> &'static str {
        "destine-linear-bias"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, w, b) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let (r, k) = l1.shape().dims2()?;
        let (k2, n) = l2.shape().dims2()?;
        if k2 != k || b.len() != n || n == 0 {
            candle_core::bail!(
                "linear shapes: x {:?} w^T {:?} b {:?}",
                l1.shape(),
                l2.shape(),
                l3.shape()
            );
        }
        let mut y = Vec::with_capacity(r * n);
        for _ in 0..r {
            y.extend_from_slice(b);
        }
        let threads = rayon::current_num_threads();
        let parallelism = if threads > 1 {
            gemm::Parallelism::Rayon(threads)
        } else {
            gemm::Parallelism::None
        };
        // SAFETY: y is [r, n], x [r, k] and w [k, n], all row-major and
        // exactly that long (checked above: slice() gives the contiguous
        // elements of each layout); gemm reads and writes only within them.
        #[allow(unsafe_code)]
        unsafe {
            gemm::gemm(
                r,
                n,
                k,
                y.as_mut_ptr(),
                1,
                n as isize,
                true,
                x.as_ptr(),
                1,
                k as isize,
                w.as_ptr(),
                1,
                n as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                parallelism,
            );
        }
        Ok((CpuStorage::F32(y), Shape::from((r, n))))
    }
}

/// `x + p` where `p` repeats over the leading dimensions of `x`: x viewed as
/// `[R, P]` with `P = p.elem_count()`, the trailing elements of x matching p
/// (a bias `[N]` over `[..., N]`, a position table `[1, L, C]` over
/// `[B, L, C]`). Its backward pass sums the rows of the gradient in one pass
/// (candle's reduction over a leading dimension is ~20x slower).
struct AddRows;

impl candle_core::CustomOp2 for AddRows {
    fn name(&self) -> &'static str {
        "destine-add-rows"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, p) = (slice(s1, l1)?, slice(s2, l2)?);
        if p.is_empty() || x.len() % p.len() != 0 {
            candle_core::bail!("add rows: x {:?} p {:?}", l1.shape(), l2.shape());
        }
        // Filled by extend, not zeroed first (zeroing costs a pass of its own).
        let mut y = Vec::with_capacity(x.len());
        add_rows(x, p, &mut y);
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        p: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let dp = grad
            .contiguous()?
            .apply_op1_no_bwd(&SumRows {
                width: p.elem_count(),
            })?
            .reshape(p.shape())?;
        Ok((Some(grad.clone()), Some(dp)))
    }
}

/// Sums the rows of x viewed as `[R, width]`: returns `[width]`.
struct SumRows {
    width: usize,
}

impl candle_core::CustomOp1 for SumRows {
    fn name(&self) -> &'static str {
        "destine-sum-rows"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = slice(s, l)?;
        let w = self.width;
        if w == 0 || x.len() % w != 0 {
            candle_core::bail!("sum rows: {:?} by {w}", l.shape());
        }
        let mut acc = vec![0f32; w];
        for row in x.chunks_exact(w) {
            acc.iter_mut().zip(row).for_each(|(a, b)| *a += b);
        }
        Ok((CpuStorage::F32(acc), Shape::from(w)))
    }
}

/// `x + p`, broadcast as candle does; through [`AddRows`] when p repeats
/// over leading dimensions only (x `[..., *p.dims()]`, p may carry leading
/// 1s), the common case of biases and position tables.
pub fn broadcast_add(x: &Tensor, p: &Tensor) -> Result<Tensor> {
    let pd: Vec<usize> = p.dims().iter().copied().skip_while(|&d| d == 1).collect();
    let xd = x.dims();
    let repeats_rows = !pd.is_empty()
        && pd.len() <= xd.len()
        && xd[xd.len() - pd.len()..] == pd[..]
        && x.dtype() == candle_core::DType::F32
        && p.dtype() == candle_core::DType::F32
        && x.device().is_cpu();
    if repeats_rows {
        x.contiguous()?.apply_op2(&p.contiguous()?, AddRows)
    } else {
        x.broadcast_add(p)
    }
}

/// Features per step of a mode's trajectory: mean x, y, then scale x, y.
const STEP_FEATURES: usize = 4;

/// `[mean * mul (+ add), scale]` of steps x `[..., 4]` (mean x, y, then
/// scale x, y), for inference, in one pass: what `cat([x[.., :2] * mul
/// (+ add), x[.., 2:]], -1)` gives in four, with candle's arithmetic step
/// for step (`x * c` is `x * c + 0`), so the same bit for bit. `add`, when
/// given, is `[..., 2]`.
struct ScaleMean {
    mul: f64,
}

impl ScaleMean {
    fn run(&self, x: &[f32], add: Option<&[f32]>) -> Vec<f32> {
        const F: usize = STEP_FEATURES;
        let mul = self.mul as f32;
        let mut y = x.to_vec();
        for (i, step) in y.chunks_exact_mut(F).enumerate() {
            for (d, v) in step[..2].iter_mut().enumerate() {
                let m = *v * mul + 0.0;
                *v = match add {
                    Some(a) => m + a[2 * i + d],
                    None => m,
                };
            }
        }
        y
    }

    fn check(&self, x: &Layout, add: Option<&Layout>) -> Result<()> {
        let n = x.shape().elem_count();
        if x.shape().dims().last() != Some(&STEP_FEATURES)
            || add.is_some_and(|a| a.shape().elem_count() * 2 != n)
        {
            candle_core::bail!(
                "scale mean shapes: x {:?} add {:?}",
                x.shape(),
                add.map(|a| a.shape())
            );
        }
        Ok(())
    }
}

impl candle_core::CustomOp1 for ScaleMean {
    fn name(&self) -> &'static str {
        "destine-scale-mean"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        self.check(l, None)?;
        Ok((
            CpuStorage::F32(self.run(slice(s, l)?, None)),
            l.shape().clone(),
        ))
    }
}

impl candle_core::CustomOp2 for ScaleMean {
    fn name(&self) -> &'static str {
        "destine-scale-mean-add"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        self.check(l1, Some(l2))?;
        let y = self.run(slice(s1, l1)?, Some(slice(s2, l2)?));
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }
}

/// Steps x `[..., 4]` (mean x, y, scale x, y) with the mean multiplied by
/// `mul` and, when given, `add` `[..., 2]` added to it: one pass for plain
/// f32 tensors on the CPU, candle's ops (with backward passes) otherwise.
pub fn scale_mean(x: &Tensor, mul: f64, add: Option<&Tensor>) -> Result<Tensor> {
    if crate::nn::plain_f32_cpu(&[x]) && add.is_none_or(|a| crate::nn::plain_f32_cpu(&[a])) {
        let op = ScaleMean { mul };
        let x = x.contiguous()?;
        return match add {
            Some(a) => x.apply_op2_no_bwd(&a.contiguous()?, &op),
            None => x.apply_op1_no_bwd(&op),
        };
    }
    let mut mean = x.narrow(candle_core::D::Minus1, 0, 2)?.affine(mul, 0.0)?;
    if let Some(a) = add {
        mean = (mean + a)?;
    }
    Tensor::cat(
        &[&mean, &x.narrow(candle_core::D::Minus1, 2, 2)?],
        candle_core::D::Minus1,
    )
}

/// [`crate::nn::positive_scale`], `softplus(x) + 1e-2`, in one pass for
/// inference (no backward pass), with the basic ops' arithmetic step for
/// step (candle's `x + c` is `x * 1 + c`), so the result is the same bit
/// for bit; the basic version takes eight passes over strided input.
struct PositiveScale;

impl candle_core::CustomOp1 for PositiveScale {
    fn name(&self) -> &'static str {
        "destine-positive-scale"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = slice(s, l)?;
        let floor = crate::nn::SCALE_FLOOR_M as f32;
        let y: Vec<f32> = x
            .par_iter()
            .with_min_len(4096)
            .map(|&v| {
                let tail = ((-v.abs()).exp() * 1.0 + 1.0).ln();
                (v.max(0.0) + tail) * 1.0 + floor
            })
            .collect();
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }
}

/// [`PositiveScale`] over a plain f32 tensor on the CPU.
pub fn positive_scale_plain(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1_no_bwd(&PositiveScale)
}

/// `max(x, 0)` with a one-pass backward (candle's takes four passes and as
/// many buffers: zeros, compare, cast, multiply).
struct Relu;

impl candle_core::CustomOp1 for Relu {
    fn name(&self) -> &'static str {
        "destine-relu"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = slice(s, l)?;
        let mut y = Vec::with_capacity(x.len());
        relu_into(x, &mut y);
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(res.apply_op2_no_bwd(&grad.contiguous()?, &ReluGrad)?))
    }
}

/// The gradient through a ReLU: `grad` where the output `res` is positive.
struct ReluGrad;

impl candle_core::CustomOp2 for ReluGrad {
    fn name(&self) -> &'static str {
        "destine-relu-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (res, g) = (slice(s1, l1)?, slice(s2, l2)?);
        if res.len() != g.len() {
            candle_core::bail!("relu grad: {:?} vs {:?}", l1.shape(), l2.shape());
        }
        let d: Vec<f32> = res
            .iter()
            .zip(g)
            .map(|(&r, &g)| if r > 0.0 { g } else { 0.0 })
            .collect();
        Ok((CpuStorage::F32(d), l1.shape().clone()))
    }
}

/// `max(x, 0)` (f32 on the CPU through [`Relu`], candle's op otherwise).
pub fn relu(x: &Tensor) -> Result<Tensor> {
    if x.dtype() == candle_core::DType::F32 && x.device().is_cpu() {
        x.contiguous()?.apply_op1(Relu)
    } else {
        x.relu()
    }
}

#[cfg(test)]
mod tests {
    use super::exp_approx;

    #[test]
    fn exp_approx_is_within_half_a_micro_of_libm() {
        let mut worst = 0f64;
        // Inputs beyond [-87, 88] are clamped.
        for i in 0..175_000 {
            let x = -87.0 + i as f32 * 0.001;
            let want = f64::from(x).exp();
            let got = f64::from(exp_approx(x));
            worst = worst.max(((got - want) / want).abs());
        }
        assert!(worst < 5e-7, "worst relative error {worst}");
        assert_eq!(exp_approx(0.0), 1.0);
        // Clamped, never inf or 0 for finite input.
        assert!(exp_approx(-1e9) > 0.0 && exp_approx(1e9).is_finite());
    }
}

/// Features of a TTA token (mean x, y; raw scale x, y).
pub const TOKEN_FEATURES: usize = 4;

/// A whole TTA attention layer over 4-feature tokens, every projection
/// folded into 4x4 maps (inference only): per head h, the score of query
/// i on key j is `(M_h y'_i + c_h) . y'_j` and the output
/// `out_i = sum_h A_h (sum_j p_ij^h y_j) + b`, so nothing runs at the
/// attention's inner width; the layer returns `y_i + out_i` (its residual).
/// y `[N, T, 4]` (the tokens; y' = y + P, their positions added), params
/// `[H * 20 + 4 * (H * 4) + 4 + T * 4]` (per head M_h `[4, 4]` row-major
/// then c_h `[4]`; then A `[4, H * 4]` row-major, then b `[4]`, then P
/// `[T, 4]`), bias `[T, T]` (shared by all N: 0 or
/// [`crate::nn::MASK_BIAS`]). Returns `[N, T, 4]`. A query whose keys are
/// all masked gets uniform weights, as the basic softmax gives.
pub struct TokenAttention {
    pub heads: usize,
}

impl CustomOp3 for TokenAttention {
    fn name(&self) -> &'static str {
        "destine-token-attention"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        const F: usize = TOKEN_FEATURES;
        let (y, params, bias) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let (n, t, f) = l1.shape().dims3()?;
        let (tq, tk) = l3.shape().dims2()?;
        let h = self.heads.max(1);
        let expected = h * (F * F + F) + F * h * F + F + t * F;
        if f != F || tq != t || tk != t || params.len() != expected {
            candle_core::bail!(
                "token attention shapes: y {:?} params {:?} bias {:?} with {h} heads",
                l1.shape(),
                l2.shape(),
                l3.shape()
            );
        }
        let (heads_p, out_p) = params.split_at(h * (F * F + F));
        let (a, rest) = out_p.split_at(F * h * F);
        let (b, pos) = rest.split_at(F);
        let proj = TokenProj { heads_p, a, b, pos };
        let queries = TokenQueries::new(bias, t);
        let mut out = vec![0f32; n * t * F];
        out.par_chunks_mut(t * F).enumerate().for_each_init(
            || {
                let chunks = queries.tp / 8;
                (
                    vec![0f32; 2 * F * queries.tp],
                    vec![[0f32; 8]; chunks],
                    vec![0f32; h * F],
                )
            },
            |(cols, p, z), (bi, out_b)| {
                let y_b = &y[bi * t * F..][..t * F];
                token_rows(y_b, &proj, &queries, cols, p, z, out_b);
            },
        );
        Ok((CpuStorage::F32(out), Shape::from((n, t, F))))
    }
}

/// [`TokenAttention`]'s folded projections: per head M_h and c_h
/// (`heads_p` `[H * 20]`), A (`a` `[4, H * 4]`) and b (`b` `[4]`); and the
/// positions P (`pos` `[T, 4]`).
struct TokenProj<'a> {
    heads_p: &'a [f32],
    a: &'a [f32],
    b: &'a [f32],
    pos: &'a [f32],
}

/// [`TokenAttention`]'s mask, prepared once for every sequence: per query
/// its 8-key chunks that hold an allowed key ([`live_chunks`]), the bias
/// padded to `Tp` (T rounded up to 8) with masked keys and the padding at
/// -inf, and whether the scores count (a query with no allowed key gets
/// uniform weights over the T keys, as the basic softmax gives: bias 0 and
/// no scores).
struct TokenQueries {
    tp: usize,
    live: Vec<Range<usize>>,
    /// `[T, Tp]`
    bias: Vec<f32>,
    /// `[T]`: 1 or 0.
    score: Vec<f32>,
}

impl TokenQueries {
    fn new(bias: &[f32], t: usize) -> Self {
        let tp = t.div_ceil(8) * 8;
        let mut padded = vec![f32::NEG_INFINITY; t * tp];
        let mut score = vec![1f32; t];
        let mut live = Vec::with_capacity(t);
        for (i, (row, out)) in bias
            .chunks_exact(t)
            .zip(padded.chunks_exact_mut(tp))
            .enumerate()
        {
            let blind = !row.iter().any(|b| *b > SKIP_BIAS);
            score[i] = if blind { 0.0 } else { 1.0 };
            for (o, &b) in out.iter_mut().zip(row) {
                if blind {
                    *o = 0.0;
                } else if b > SKIP_BIAS {
                    *o = b;
                }
            }
            live.push(live_chunks(row));
        }
        Self {
            tp,
            live,
            bias: padded,
            score,
        }
    }
}

wide! {
    /// [`TokenAttention`] over one sequence: y_b `[T, 4]`, out_b `[T, 4]`;
    /// scratch `cols` `[Tp / 8, 8, 8]` (the tokens transposed in chunks of 8
    /// keys, as in [`HeadKv`], so that scores and weighted sums run over 8
    /// keys at a time in registers; the padding is never weighted), `p`
    /// `[Tp / 8]` (a query's scores, then weights) and `z` `[H * 4]`.
    #[allow(clippy::too_many_arguments)]
    fn token_rows(
        y_b: &[f32],
        proj: &TokenProj<'_>,
        q: &TokenQueries,
        cols: &mut [f32],
        p: &mut [[f32; 8]],
        z: &mut [f32],
        out_b: &mut [f32],
    ) {
        const F: usize = TOKEN_FEATURES;
        const BLOCK: usize = 2 * F * 8;
        let tp = q.tp;
        // The keys y' = y + P, then the values y.
        for (j, (row, pj)) in y_b.chunks_exact(F).zip(proj.pos.chunks_exact(F)).enumerate() {
            let at = (j / 8) * BLOCK + j % 8;
            for (f, (&x, &pf)) in row.iter().zip(pj).enumerate() {
                cols[at + f * 8] = x + pf;
                cols[at + (F + f) * 8] = x;
            }
        }
        for (i, (chunks, o)) in q.live.iter().zip(out_b.chunks_exact_mut(F)).enumerate() {
            let (yi, pi) = (&y_b[i * F..][..F], &proj.pos[i * F..][..F]);
            let yq = [yi[0] + pi[0], yi[1] + pi[1], yi[2] + pi[2], yi[3] + pi[3]];
            let nc = chunks.len();
            let blocks = &cols[chunks.start * BLOCK..][..nc * BLOCK];
            let bias = &q.bias[i * tp + chunks.start * 8..][..nc * 8];
            let score = q.score[i];
            for (hp, zh) in proj.heads_p.chunks_exact(F * F + F).zip(z.chunks_exact_mut(F)) {
                let (m, c) = hp.split_at(F * F);
                // u = M_h y_i + c_h; key j scores u . y'_j.
                let mut u = [0f32; F];
                for ((uf, mr), cr) in u.iter_mut().zip(m.chunks_exact(F)).zip(c) {
                    let my = mr[0] * yq[0] + mr[1] * yq[1] + mr[2] * yq[2] + mr[3] * yq[3];
                    *uf = score * (cr + my);
                }
                let mut max = [f32::NEG_INFINITY; 8];
                let keys = blocks.chunks_exact(BLOCK).zip(bias.chunks_exact(8));
                for (p8, (blk, b8)) in p.iter_mut().zip(keys) {
                    // A fixed-size block, so that the lanes below vectorize
                    // (`chunks_exact` makes it always full).
                    let blk: &[f32; BLOCK] = blk.try_into().unwrap_or(&[0.0; BLOCK]);
                    for l in 0..8 {
                        let s = u[0] * blk[l]
                            + u[1] * blk[8 + l]
                            + u[2] * blk[16 + l]
                            + u[3] * blk[24 + l];
                        // -inf (masked, padding) + finite stays -inf.
                        p8[l] = b8[l] + s;
                        max[l] = max[l].max(p8[l]);
                    }
                }
                let max = max.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
                let mut sum = [0f32; 8];
                let mut acc = [[0f32; 8]; F];
                for (p8, blk) in p.iter().zip(blocks.chunks_exact(BLOCK)) {
                    let mut w = [0f32; 8];
                    for l in 0..8 {
                        // exp(-inf) would be clamped to a tiny positive
                        // weight: keep 0.
                        let keep = p8[l] != f32::NEG_INFINITY;
                        let e = exp_approx(p8[l] - max);
                        w[l] = if keep { e } else { 0.0 };
                        sum[l] += w[l];
                    }
                    for (f, af) in acc.iter_mut().enumerate() {
                        let v8 = &blk[(F + f) * 8..][..8];
                        for l in 0..8 {
                            af[l] += w[l] * v8[l];
                        }
                    }
                }
                let inv = 1.0 / sum.iter().sum::<f32>();
                for (zc, af) in zh.iter_mut().zip(&acc) {
                    *zc = af.iter().sum::<f32>() * inv;
                }
            }
            let out = o.iter_mut().zip(yi).zip(proj.a.chunks_exact(z.len())).zip(proj.b);
            for (((or, &y), ar), br) in out {
                *or = y + (br + dot(ar, z));
            }
        }
    }
}
