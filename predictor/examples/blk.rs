use candle_core::{Device, Tensor};
use candle_nn::{Optimizer, VarMap};
use destine_predictor::nn::{EncoderLayer, SeededInit};
fn main() {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = SeededInit::var_builder(&varmap, 7, &dev);
    let block = EncoderLayer::new(128, 8, 512, vb).unwrap();
    let x = Tensor::randn(0f32, 1.0, (64, 30, 128), &dev).unwrap();
    let target = Tensor::randn(0f32, 1.0, (64, 30, 128), &dev).unwrap();
    let mut opt = candle_nn::AdamW::new(
        varmap.all_vars(),
        candle_nn::ParamsAdamW {
            lr: 5e-4,
            weight_decay: 1e-4,
            ..Default::default()
        },
    )
    .unwrap();
    let (mut tf, mut tb, mut to) = (0.0, 0.0, 0.0);
    let n = 20;
    for i in 0..n + 2 {
        let t0 = std::time::Instant::now();
        let y = block.forward(&x, None).unwrap();
        let loss = (y - &target).unwrap().sqr().unwrap().mean_all().unwrap();
        let t1 = std::time::Instant::now();
        let g = loss.backward().unwrap();
        let t2 = std::time::Instant::now();
        opt.step(&g).unwrap();
        let t3 = std::time::Instant::now();
        if i >= 2 {
            tf += (t1 - t0).as_secs_f64();
            tb += (t2 - t1).as_secs_f64();
            to += (t3 - t2).as_secs_f64();
        }
    }
    println!(
        "fwd {:.1} ms, bwd {:.1} ms, opt {:.1} ms",
        tf * 1e3 / n as f64,
        tb * 1e3 / n as f64,
        to * 1e3 / n as f64
    );
}
