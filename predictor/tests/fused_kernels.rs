//! The fused attention and layer-norm kernels against candle's basic ops:
//! same outputs and same gradients (for inputs and weights), with masked
//! keys and a row whose keys are all masked.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use destine_predictor::nn::{EncoderLayer, LayerNorm, MultiHeadAttention, SeededInit, MASK_BIAS};

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    destine_predictor::nn::max_abs_diff(a, b).unwrap()
}

fn max_abs(a: &Tensor) -> f32 {
    max_abs_diff(a, &a.zeros_like().unwrap())
}

/// Each fused gradient equals its basic-op twin (relative 1e-4) and is not zero.
fn assert_grads_match(fused: &[Tensor], basic: &[Tensor], what: &str) {
    for (i, (a, e)) in fused.iter().zip(basic).enumerate() {
        assert_eq!(a.dims(), e.dims());
        let tol = 1e-4 * (1.0 + max_abs(e));
        let d = max_abs_diff(a, e);
        assert!(d < tol, "{what}: gradient {i} is {d} off");
        assert!(max_abs(a) > 0.0, "{what}: gradient {i} is zero");
    }
}

/// Gradients of `sum(out * r)` with respect to `vars`, computed through `f`.
fn grads(out: &Tensor, r: &Tensor, vars: &[&Tensor]) -> Vec<Tensor> {
    let loss = (out * r).unwrap().sum_all().unwrap();
    let g = loss.backward().unwrap();
    vars.iter()
        .map(|v| g.get(v).expect("a gradient").clone())
        .collect()
}

#[test]
fn fused_attention_gradients_match_basic_ops() {
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let attn = MultiHeadAttention::new(16, 4, SeededInit::var_builder(&vm, 5, &dev)).unwrap();
    let weights: Vec<Var> = vm.all_vars();
    for (lq, lk, bias_q) in [(1usize, 7usize, 1usize), (5, 9, 5)] {
        let q = Var::randn(0f32, 1.0, (3, lq, 16), &dev).unwrap();
        let kv_in = Var::randn(0f32, 1.0, (3, lk, 16), &dev).unwrap();
        let r = Tensor::randn(0f32, 1.0, (3, lq, 16), &dev).unwrap();
        // Batch 0: two keys masked; batch 1: every key masked (for the first
        // query row when the mask is per query); batch 2: none.
        let mut mask = vec![0f32; 3 * bias_q * lk];
        mask[1] = MASK_BIAS as f32;
        mask[3] = MASK_BIAS as f32;
        for j in 0..lk {
            mask[bias_q * lk + j] = MASK_BIAS as f32;
        }
        let bias = Tensor::from_vec(mask, (3, 1, bias_q, lk), &dev).unwrap();
        for b in [None, Some(&bias)] {
            let fused = attn.forward(&q, &kv_in, &kv_in, b).unwrap();
            let basic = attn.forward_basic(&q, &kv_in, &kv_in, b).unwrap();
            assert!(max_abs_diff(&fused, &basic) < 1e-5);
            let mut wrt: Vec<&Tensor> = weights.iter().map(|v| v.as_tensor()).collect();
            wrt.push(q.as_tensor());
            wrt.push(kv_in.as_tensor());
            let what = format!("lq {lq}, lk {lk}, mask {}", b.is_some());
            assert_grads_match(&grads(&fused, &r, &wrt), &grads(&basic, &r, &wrt), &what);
        }
    }
}

/// Masks that leave whole 8-key chunks out (a sliding window over many
/// keys, as TTA's; live keys only in the middle chunks; a query row with
/// no live key): the fused attention scores only the chunks that hold live
/// keys, and still equals the basic ops, outputs and gradients.
#[test]
fn fused_attention_skips_masked_chunks_exactly() {
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let attn = MultiHeadAttention::new(16, 2, SeededInit::var_builder(&vm, 11, &dev)).unwrap();
    let weights: Vec<Var> = vm.all_vars();
    let (b, lq, lk) = (2usize, 30usize, 40usize);
    let q = Var::randn(0f32, 1.0, (b, lq, 16), &dev).unwrap();
    let kv_in = Var::randn(0f32, 1.0, (b, lk, 16), &dev).unwrap();
    let r = Tensor::randn(0f32, 1.0, (b, lq, 16), &dev).unwrap();
    let masked = MASK_BIAS as f32;
    let mut mask = vec![masked; b * lq * lk];
    for i in 0..lq {
        // Batch 0: query i sees keys i..=i + 5 (a window).
        for j in i..=i + 5 {
            mask[i * lk + j] = 0.0;
        }
        // Batch 1: keys 17..=25 only, but query 3 sees none.
        if i != 3 {
            mask[(lq + i) * lk + 17..(lq + i) * lk + 26].fill(0.0);
        }
    }
    let bias = Tensor::from_vec(mask, (b, 1, lq, lk), &dev).unwrap();
    let fused = attn.forward(&q, &kv_in, &kv_in, Some(&bias)).unwrap();
    let basic = attn.forward_basic(&q, &kv_in, &kv_in, Some(&bias)).unwrap();
    let d = max_abs_diff(&fused, &basic);
    assert!(d < 1e-5, "outputs {d} apart");
    let mut wrt: Vec<&Tensor> = weights.iter().map(|v| v.as_tensor()).collect();
    wrt.push(q.as_tensor());
    wrt.push(kv_in.as_tensor());
    assert_grads_match(
        &grads(&fused, &r, &wrt),
        &grads(&basic, &r, &wrt),
        "chunked masks",
    );
}

/// One query over a set that gives keys and values, with the projections
/// moved off the set (`forward_set`), equals plain multi-head attention over
/// that set: outputs and gradients, with masked members and a row whose
/// members are all masked (uniform weights, as the basic softmax gives).
#[test]
fn set_attention_matches_basic_ops() {
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let attn = MultiHeadAttention::new(16, 4, SeededInit::var_builder(&vm, 9, &dev)).unwrap();
    let weights: Vec<Var> = vm.all_vars();
    let (b, m) = (3usize, 6usize);
    let q = Var::randn(0f32, 1.0, (b, 1, 16), &dev).unwrap();
    let set = Var::randn(0f32, 1.0, (b, m, 16), &dev).unwrap();
    let r = Tensor::randn(0f32, 1.0, (b, 1, 16), &dev).unwrap();
    let mut mask = vec![0f32; b * m];
    mask[1] = MASK_BIAS as f32;
    mask[4] = MASK_BIAS as f32;
    mask[m..2 * m].fill(MASK_BIAS as f32);
    let bias = Tensor::from_vec(mask, (b, 1, 1, m), &dev).unwrap();
    let zero = bias.zeros_like().unwrap();
    for (label, bias) in [("no mask", &zero), ("mask", &bias)] {
        let fused = attn.forward_set(&q, &set, bias).unwrap();
        let basic = attn.forward_basic(&q, &set, &set, Some(bias)).unwrap();
        assert_eq!(fused.dims(), &[b, 1, 16]);
        let d = max_abs_diff(&fused, &basic);
        assert!(d < 1e-5, "{label}: outputs {d} apart");
        let mut wrt: Vec<&Tensor> = weights.iter().map(|v| v.as_tensor()).collect();
        wrt.push(q.as_tensor());
        wrt.push(set.as_tensor());
        assert_grads_match(&grads(&fused, &r, &wrt), &grads(&basic, &r, &wrt), label);
    }
}

/// An encoder layer's output at the last position alone (`forward_last`, the
/// class token of the temporal encoder) equals that row of the full layer:
/// outputs and gradients, under a key mask (padded history steps) and under
/// a per-query mask.
#[test]
fn encoder_layer_last_row_matches_the_full_layer() {
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let layer = EncoderLayer::new(16, 4, 32, SeededInit::var_builder(&vm, 5, &dev)).unwrap();
    let weights: Vec<Var> = vm.all_vars();
    let (b, l) = (3usize, 7usize);
    let x = Var::randn(0f32, 1.0, (b, l, 16), &dev).unwrap();
    let r = Tensor::randn(0f32, 1.0, (b, 1, 16), &dev).unwrap();
    let mut keys = vec![0f32; b * l];
    keys[..2].fill(MASK_BIAS as f32);
    keys[l + 3] = MASK_BIAS as f32;
    let key_mask = Tensor::from_vec(keys, (b, 1, 1, l), &dev).unwrap();
    let mut causal = vec![0f32; l * l];
    for i in 0..l {
        for j in (i + 1)..l {
            causal[i * l + j] = MASK_BIAS as f32;
        }
    }
    causal[(l - 1) * l + 1] = MASK_BIAS as f32;
    let per_query = Tensor::from_vec(causal, (1, 1, l, l), &dev).unwrap();
    for (label, bias) in [("key mask", &key_mask), ("per-query mask", &per_query)] {
        let full = layer
            .forward(x.as_tensor(), Some(bias))
            .unwrap()
            .narrow(1, l - 1, 1)
            .unwrap();
        let last = layer.forward_last(x.as_tensor(), Some(bias)).unwrap();
        assert_eq!(last.dims(), &[b, 1, 16]);
        let d = max_abs_diff(&full, &last);
        assert!(d < 1e-5, "{label}: outputs {d} apart");
        assert!(max_abs(&full) > 0.1, "{label}: a trivial output");
        let mut wrt: Vec<&Tensor> = weights.iter().map(|v| v.as_tensor()).collect();
        wrt.push(x.as_tensor());
        assert_grads_match(&grads(&last, &r, &wrt), &grads(&full, &r, &wrt), label);
    }
}

/// The TTA's attention over its 4-feature tokens with the projections
/// absorbed (`forward_tokens`, inference, with its residual) equals the plain one
/// (`forward_pos` with positions on queries and keys), for one head and
/// for two, under TTA's windowed mask and with a query whose keys are all
/// masked.
#[test]
fn token_attention_matches_the_plain_attention() {
    use destine_predictor::config::TtaMode;
    use destine_predictor::tta::tta_bias;
    let dev = Device::Cpu;
    let (n, t, f) = (5usize, 30usize, 4usize);
    let y = Tensor::randn(0f32, 1.0, (n, t, f), &dev).unwrap();
    let pos = Tensor::randn(0f32, 0.5, (1, t, f), &dev).unwrap();
    let window = tta_bias(TtaMode::Masked, 20, &dev).unwrap();
    let mut rows = window.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    rows[..t].fill(MASK_BIAS as f32);
    let blind = Tensor::from_vec(rows, (t, t), &dev).unwrap();
    for (inner, heads) in [(16usize, 1usize), (16, 2), (64, 8)] {
        let vm = VarMap::new();
        let attn = MultiHeadAttention::with_dims(
            f,
            inner,
            f,
            heads,
            SeededInit::var_builder(&vm, 3, &dev),
        )
        .unwrap();
        for (label, bias) in [("window", &window), ("a blind query", &blind)] {
            let bias4 = bias.reshape((1, 1, t, t)).unwrap();
            let delta = attn
                .forward_pos(&y, Some(&pos), &y, Some(&pos), Some(&bias4))
                .unwrap();
            assert!(max_abs(&delta) > 0.05, "{label}: a trivial attention");
            let plain = (&y + &delta).unwrap();
            let tokens = attn.forward_tokens(&y, &pos, bias).unwrap();
            assert_eq!(tokens.dims(), &[n, t, f]);
            let d = max_abs_diff(&plain, &tokens);
            assert!(d < 1e-5, "{inner}/{heads} {label}: outputs {d} apart");
        }
    }
}

#[test]
fn fused_layer_norm_matches_basic_ops() {
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let ln = LayerNorm::new(24, SeededInit::var_builder(&vm, 9, &dev)).unwrap();
    // Non-trivial gain and bias, so that their gradients are tested too.
    for v in vm.all_vars() {
        v.set(&Tensor::randn(0.5f32, 1.0, 24, &dev).unwrap())
            .unwrap();
    }
    let weights = vm.all_vars();
    // 200 rows: more than one parallel chunk, and a ragged last one.
    let x = Var::randn(3f32, 2.0, (8, 25, 24), &dev).unwrap();
    let r = Tensor::randn(0f32, 1.0, (8, 25, 24), &dev).unwrap();
    let fused = ln.forward(&x).unwrap();
    let basic = ln.forward_basic(&x).unwrap();
    assert!(max_abs_diff(&fused, &basic) < 1e-4);
    let mut wrt: Vec<&Tensor> = weights.iter().map(|v| v.as_tensor()).collect();
    wrt.push(x.as_tensor());
    let gf = grads(&fused, &r, &wrt);
    let gb = grads(&basic, &r, &wrt);
    for (i, (a, e)) in gf.iter().zip(&gb).enumerate() {
        assert_eq!(a.dims(), e.dims());
        let tol = 1e-4 * (1.0 + max_abs(e));
        assert!(
            max_abs_diff(a, e) < tol,
            "gradient {i}: {} off",
            max_abs_diff(a, e)
        );
        assert!(max_abs(a) > 0.0, "gradient {i} is zero");
    }
}

/// A non-contiguous input (a transpose) is normalized like its copy.
#[test]
fn fused_layer_norm_takes_strided_input() {
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let ln = LayerNorm::new(6, SeededInit::var_builder(&vm, 1, &dev)).unwrap();
    let x = Tensor::randn(0f32, 1.0, (6, 4), &dev).unwrap().t().unwrap();
    let a = ln.forward(&x).unwrap();
    let b = ln.forward(&x.contiguous().unwrap()).unwrap();
    assert!(max_abs_diff(&a, &b) < 1e-6);
}

/// The one-pass bias + layer norm + ReLU of inference copies equals the
/// three tracked ops of the same weights (a key embedding and an embedding
/// MLP), on rows of mixed scale.
#[test]
fn inference_embeddings_match_training_ops() {
    use candle_core::DType;
    use candle_nn::VarBuilder;
    use destine_predictor::nn::{EmbedMlp, KeyEmbed};
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let vb = SeededInit::var_builder(&vm, 4, &dev);
    let key = KeyEmbed::new(5, 24, vb.pp("key")).unwrap();
    let mlp = EmbedMlp::new(5, 24, 8, vb.pp("mlp")).unwrap();
    let frozen = destine_predictor::nn::frozen_tensors(&vm).unwrap();
    let fvb = VarBuilder::from_tensors(frozen, DType::F32, &dev);
    let key_f = KeyEmbed::new(5, 24, fvb.pp("key")).unwrap();
    let mlp_f = EmbedMlp::new(5, 24, 8, fvb.pp("mlp")).unwrap();
    let x = (Tensor::randn(0f32, 1.0, (7, 130, 5), &dev).unwrap() * 3.0).unwrap();
    let (a, b) = (key.forward(&x).unwrap(), key_f.forward(&x).unwrap());
    assert_eq!(b.dims(), &[7, 130, 24]);
    assert!(max_abs(&a) > 0.1);
    assert!(
        max_abs_diff(&a, &b) < 1e-5,
        "key embedding {}",
        max_abs_diff(&a, &b)
    );
    let (a, b) = (mlp.forward(&x).unwrap(), mlp_f.forward(&x).unwrap());
    assert!(
        max_abs_diff(&a, &b) < 1e-5,
        "embedding MLP {}",
        max_abs_diff(&a, &b)
    );
}

/// A key embedding with plain (inference) weights runs the fused product
/// and the layer norm and ReLU in place over its output; it equals the
/// basic ops and leaves its input as it was.
#[test]
fn key_embed_in_place_matches_basic_ops() {
    use candle_nn::VarBuilder;
    use destine_predictor::nn::KeyEmbed;
    let dev = Device::Cpu;
    let (rows, inp, out) = (200usize, 7usize, 20usize);
    let w = Tensor::randn(0f32, 0.5, (out, inp), &dev).unwrap();
    let b = Tensor::randn(0f32, 0.5, out, &dev).unwrap();
    let g = Tensor::randn(1f32, 0.3, out, &dev).unwrap();
    let gb = Tensor::randn(0f32, 0.3, out, &dev).unwrap();
    let tensors = std::collections::HashMap::from([
        ("l1.weight".to_string(), w.clone()),
        ("l1.bias".to_string(), b.clone()),
        ("ln.weight".to_string(), g.clone()),
        ("ln.bias".to_string(), gb.clone()),
    ]);
    let vb = VarBuilder::from_tensors(tensors, candle_core::DType::F32, &dev);
    let embed = KeyEmbed::new(inp, out, vb).unwrap();
    let x = Tensor::randn(0f32, 1.0, (4, rows / 4, inp), &dev).unwrap();
    let x_before = x.copy().unwrap();
    let got = embed.forward(&x).unwrap();
    // Basic ops: x W^T + b, then layer norm over the last dimension, ReLU.
    let y = x
        .reshape((rows, inp))
        .unwrap()
        .matmul(&w.t().unwrap())
        .unwrap()
        .broadcast_add(&b)
        .unwrap();
    let mean = y.mean_keepdim(1).unwrap();
    let yc = y.broadcast_sub(&mean).unwrap();
    let var = yc.sqr().unwrap().mean_keepdim(1).unwrap();
    let norm = yc
        .broadcast_div(&(var + 1e-5).unwrap().sqrt().unwrap())
        .unwrap()
        .broadcast_mul(&g)
        .unwrap()
        .broadcast_add(&gb)
        .unwrap();
    let want = norm.relu().unwrap().reshape((4, rows / 4, out)).unwrap();
    assert_eq!(got.dims(), want.dims());
    let d = max_abs_diff(&got, &want);
    assert!(d < 1e-5, "outputs {d} apart");
    assert!(max_abs(&want) > 0.5, "a trivial output");
    assert_eq!(max_abs_diff(&x, &x_before), 0.0, "the input changed");
}

/// The fused positive scale (plain tensors) is the basic ops' `softplus(x)
/// + 1e-2` bit for bit, on a strided view and at extreme values.
#[test]
fn positive_scale_in_one_pass_equals_basic_ops_exactly() {
    use destine_predictor::nn::{positive_scale, softplus, SCALE_FLOOR_M};
    let dev = Device::Cpu;
    let mut v = Tensor::randn(0f32, 3.0, (50, 6, 30, 4), &dev)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    v[..6].copy_from_slice(&[-100.0, -20.0, 0.0, 1e-7, 20.0, 100.0]);
    let raw = Tensor::from_vec(v, (50, 6, 30, 4), &dev).unwrap();
    let x = raw.narrow(3, 2, 2).unwrap();
    let got = positive_scale(&x).unwrap();
    let want = (softplus(&x).unwrap() + SCALE_FLOOR_M).unwrap();
    assert_eq!(got.dims(), want.dims());
    assert_eq!(max_abs_diff(&got, &want), 0.0);
    let min = got
        .flatten_all()
        .unwrap()
        .min(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(min >= SCALE_FLOOR_M as f32 && max_abs(&got) > 1.0);
}

/// `scale_mean` on plain tensors (one pass) is candle's ops bit for bit,
/// with and without the addend; on tracked tensors it keeps the gradient.
#[test]
fn scale_mean_in_one_pass_equals_basic_ops_exactly() {
    use candle_core::D;
    use destine_predictor::fused::scale_mean;
    let dev = Device::Cpu;
    let x = Tensor::randn(0f32, 2.0, (3, 6, 30, 4), &dev).unwrap();
    let add = Tensor::randn(0f32, 5.0, (3, 6, 30, 2), &dev).unwrap();
    let mean = (x.narrow(D::Minus1, 0, 2).unwrap() * 10.0).unwrap();
    let scale = x.narrow(D::Minus1, 2, 2).unwrap();
    let want = Tensor::cat(&[&(&mean + &add).unwrap(), &scale], D::Minus1).unwrap();
    let got = scale_mean(&x, 10.0, Some(&add)).unwrap();
    assert_eq!(got.dims(), want.dims());
    assert_eq!(max_abs_diff(&got, &want), 0.0);
    let want = Tensor::cat(
        &[
            &(x.narrow(D::Minus1, 0, 2).unwrap() / 10.0).unwrap(),
            &scale,
        ],
        D::Minus1,
    )
    .unwrap();
    assert_eq!(
        max_abs_diff(&scale_mean(&x, 0.1, None).unwrap(), &want),
        0.0
    );
    assert!(max_abs_diff(&got, &x) > 1.0, "the mean was not scaled");
    let v = Var::from_tensor(&x).unwrap();
    let tracked = scale_mean(v.as_tensor(), 10.0, Some(&add)).unwrap();
    assert_eq!(max_abs_diff(&tracked, &got), 0.0);
    let g = tracked.sum_all().unwrap().backward().unwrap();
    let gx = g.get(v.as_tensor()).expect("a gradient");
    let total = gx.sum_all().unwrap().to_scalar::<f32>().unwrap();
    // d/dx of sum: 10 for each mean entry, 1 for each scale entry.
    assert!(
        (total - 3.0 * 6.0 * 30.0 * 22.0).abs() < 1e-2,
        "gradient sum {total}"
    );
}
