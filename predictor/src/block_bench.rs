//! A standard transformer block timed on its own, to compare candle with
//! PyTorch side by side (`destine bench block`; `bench/torch_block.py` times
//! the same block in PyTorch): pre-norm self-attention and a ReLU FFN,
//! `[B, L, C]` in and out.

use candle_core::{DType, Device, Tensor};
use candle_nn::{Optimizer, VarMap};

use crate::nn::{frozen_tensors, EncoderLayer, SeededInit};

/// The block's size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BlockShape {
    pub batch: usize,
    pub seq: usize,
    pub dim: usize,
    pub heads: usize,
    pub ffn_dim: usize,
}

impl Default for BlockShape {
    /// The sizes of the PyTorch figures in issue #3: batch 64, sequence 30,
    /// width 128, 8 heads, FFN 512.
    fn default() -> Self {
        Self {
            batch: 64,
            seq: 30,
            dim: 128,
            heads: 8,
            ffn_dim: 512,
        }
    }
}

impl BlockShape {
    /// Multiply-adds x 2 of one forward pass: the four projections, the two
    /// attention products and the FFN (softmax, norms and biases left out).
    pub fn forward_flops(&self) -> f64 {
        let tokens = (self.batch * self.seq) as f64;
        let c = self.dim as f64;
        let proj = 4.0 * tokens * c * c;
        let attn = 2.0 * (self.batch * self.seq * self.seq) as f64 * c;
        let ffn = 2.0 * tokens * c * self.ffn_dim as f64;
        2.0 * (proj + attn + ffn)
    }
}

/// Median milliseconds of `(forward without gradients, training step)` over
/// `runs` runs after one warm-up each. A training step is forward, mean
/// squared error to a fixed target, backward and an AdamW update.
pub fn bench_block(shape: BlockShape, runs: usize) -> candle_core::Result<(f64, f64)> {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = SeededInit::var_builder(&varmap, 7, &dev);
    let block = EncoderLayer::new(shape.dim, shape.heads, shape.ffn_dim, vb)?;
    let dims = (shape.batch, shape.seq, shape.dim);
    let x = Tensor::randn(0f32, 1.0, dims, &dev)?;
    let target = Tensor::randn(0f32, 1.0, dims, &dev)?;

    // Inference copy: plain tensors take the fused kernels.
    let frozen = frozen_tensors(&varmap)?;
    let fvb = candle_nn::VarBuilder::from_tensors(frozen, DType::F32, &dev);
    let plain = EncoderLayer::new(shape.dim, shape.heads, shape.ffn_dim, fvb)?;
    // Called from rayon's pool, as the model calls its layers (crate::in_pool).
    let fwd_ms = median_ms(runs, || {
        crate::in_pool(|| plain.forward(&x, None).map(|_| ()))
    })?;

    let mut opt = candle_nn::AdamW::new(
        varmap.all_vars(),
        candle_nn::ParamsAdamW {
            lr: 5e-4,
            weight_decay: 1e-4,
            ..Default::default()
        },
    )?;
    let train_ms = median_ms(runs, || {
        crate::in_pool(|| {
            let y = block.forward(&x, None)?;
            let loss = (y - &target)?.sqr()?.mean_all()?;
            opt.backward_step(&loss)
        })
    })?;
    Ok((fwd_ms, train_ms))
}

/// Median milliseconds of `runs` timed calls of `f` after one warm-up call.
pub fn median_ms<E>(runs: usize, mut f: impl FnMut() -> Result<(), E>) -> Result<f64, E> {
    f()?;
    let mut times = Vec::with_capacity(runs.max(1));
    for _ in 0..runs.max(1) {
        let t0 = std::time::Instant::now();
        f()?;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

/// Median milliseconds of one `[m, k] x [k, n]` f32 product in candle (the
/// rate the model's FLOP counts are compared against).
pub fn bench_matmul(m: usize, k: usize, n: usize, runs: usize) -> candle_core::Result<f64> {
    let dev = candle_core::Device::Cpu;
    let a = candle_core::Tensor::randn(0f32, 1.0, (m, k), &dev)?;
    let b = candle_core::Tensor::randn(0f32, 1.0, (k, n), &dev)?;
    median_ms(runs, || a.matmul(&b).map(|_| ()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flops_of_the_issue_block() {
        // 1920 tokens: projections 4*1920*128^2, attention 2*64*30^2*128,
        // FFN 2*1920*128*512, times 2.
        let f = BlockShape::default().forward_flops();
        let expect = 2.0
            * (4.0 * 1920.0 * 16384.0 + 2.0 * 64.0 * 900.0 * 128.0 + 2.0 * 1920.0 * 128.0 * 512.0);
        assert!((f - expect).abs() < 1.0, "{f} vs {expect}");
    }

    #[test]
    fn a_small_block_times_both_passes() {
        let shape = BlockShape {
            batch: 2,
            seq: 5,
            dim: 16,
            heads: 2,
            ffn_dim: 32,
        };
        let (fwd, train) = bench_block(shape, 1).unwrap();
        assert!(fwd > 0.0 && train > 0.0 && train.is_finite());
    }
}
