//! Stage timings of one forward pass; run with
//! `cargo test -p destine-predictor --test model_profile -- --ignored --nocapture`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Instant;

use candle_core::Device;
use destine_predictor::config::PredictorConfig;
use destine_predictor::features::build_features;
use destine_predictor::model::Destine;
use destine_predictor::sample::synthetic_sample;
use destine_predictor::Predictor;

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

#[test]
#[ignore = "timing, not a check"]
fn profile_forward() {
    for preset in ["cpu", "paper"] {
        let cfg = PredictorConfig::preset(preset).unwrap();
        let model = Destine::new(&cfg, 0, &Device::Cpu).unwrap();
        for n in [64usize, 256] {
            let s = synthetic_sample(7, n);
            let _ = model.predict(&s.scene).unwrap();
            let t = Instant::now();
            let fb = build_features(&cfg, &[&s.scene], &Device::Cpu).unwrap();
            let t_feat = ms(t);
            let t = Instant::now();
            let (_, _out) = model.forward_scenes(&[&s.scene]).unwrap();
            let t_fwd = ms(t);
            let t = Instant::now();
            let _ = model.predict(&s.scene).unwrap();
            let t_pred = ms(t);
            println!(
                "{preset} n={n}: features {t_feat:.2} ms, features+forward {t_fwd:.2} ms, predict {t_pred:.2} ms, nbr rows {}",
                fb.nbr_feat.dims()[0] * fb.nbr_feat.dims()[1]
            );
        }
    }
}

#[test]
#[ignore = "timing, not a check"]
fn profile_ops() {
    use candle_core::{Tensor, D};
    let dev = Device::Cpu;
    let time = |name: &str, f: &dyn Fn() -> Tensor| {
        let _ = f();
        let t = Instant::now();
        for _ in 0..10 {
            let _ = f();
        }
        println!("{name}: {:.3} ms", ms(t) / 10.0);
    };
    let x = Tensor::randn(0f32, 1.0, (10240, 32), &dev).unwrap();
    let w = Tensor::randn(0f32, 1.0, (32, 32), &dev).unwrap();
    let b = Tensor::randn(0f32, 1.0, 32, &dev).unwrap();
    time("matmul [10240,32]x[32,32]^T", &|| {
        x.matmul(&w.t().unwrap()).unwrap()
    });
    time("matmul [10240,32]x[32,32]", &|| x.matmul(&w).unwrap());
    time("broadcast_add bias", &|| x.broadcast_add(&b).unwrap());
    time("relu", &|| x.relu().unwrap());
    time("add", &|| (&x + &x).unwrap());
    time("mul scalar", &|| (&x * 0.5).unwrap());
    time("layer_norm fused", &|| {
        candle_nn::ops::layer_norm(&x, &b, &b, 1e-5).unwrap()
    });
    let x4 = x.reshape((1280, 8, 4, 8)).unwrap();
    time("transpose(1,2).contiguous", &|| {
        x4.transpose(1, 2).unwrap().contiguous().unwrap()
    });
    let q = Tensor::randn(0f32, 1.0, (1280, 4, 1, 8), &dev).unwrap();
    let k = x4.transpose(1, 2).unwrap().contiguous().unwrap();
    time("broadcast_mul q*k", &|| k.broadcast_mul(&q).unwrap());
    let p = k.broadcast_mul(&q).unwrap();
    time("sum last", &|| p.sum(D::Minus1).unwrap());
    let s = p.sum(D::Minus1).unwrap();
    time("softmax_last_dim", &|| {
        candle_nn::ops::softmax_last_dim(&s).unwrap()
    });
    time("sum dim2", &|| k.sum(2).unwrap());
    let a = Tensor::randn(0f32, 1.0, (256, 21, 8), &dev).unwrap();
    let bb = Tensor::randn(0f32, 1.0, (256, 8, 21), &dev).unwrap();
    time("bmm [256,21,8]x[256,8,21]", &|| a.matmul(&bb).unwrap());
    let big = Tensor::randn(0f32, 1.0, (40960, 128), &dev).unwrap();
    let wb = Tensor::randn(0f32, 1.0, (128, 128), &dev).unwrap();
    time("matmul [40960,128]x[128,128]^T", &|| {
        big.matmul(&wb.t().unwrap()).unwrap()
    });
    time("add big", &|| (&big + &big).unwrap());
}

#[test]
#[ignore = "timing, not a check"]
fn profile_bmm() {
    use candle_core::Tensor;
    let dev = Device::Cpu;
    let time = |name: &str, f: &dyn Fn() -> Tensor| {
        let _ = f();
        let t = Instant::now();
        for _ in 0..10 {
            let _ = f();
        }
        println!("{name}: {:.3} ms", ms(t) / 10.0);
    };
    let q = Tensor::randn(0f32, 1.0, (384, 4, 30, 8), &dev).unwrap();
    let k = Tensor::randn(0f32, 1.0, (384, 4, 30, 8), &dev).unwrap();
    let kt = k.t().unwrap().contiguous().unwrap();
    time("bmm q k^T (view)", &|| q.matmul(&k.t().unwrap()).unwrap());
    time("bmm q kt (contig)", &|| q.matmul(&kt).unwrap());
    let w = Tensor::randn(0f32, 1.0, (384, 4, 30, 30), &dev).unwrap();
    time("bmm w v", &|| w.matmul(&k).unwrap());
    let x = Tensor::randn(0f32, 1.0, (11520, 32), &dev).unwrap();
    let wt = Tensor::randn(0f32, 1.0, (32, 64), &dev).unwrap();
    time("linear 11520x32x64", &|| x.matmul(&wt).unwrap());
    let bias = Tensor::randn(0f32, 1.0, (1, 1, 30, 30), &dev).unwrap();
    time("broadcast_add bias", &|| w.broadcast_add(&bias).unwrap());
    time("softmax_last_dim", &|| {
        candle_nn::ops::softmax_last_dim(&w).unwrap()
    });
}
