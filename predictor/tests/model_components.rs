//! Shapes of every component, the TTA mask, probabilities, and gradients of
//! every trainable variable for every ablation variant.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use destine_predictor::config::{PredictorConfig, TtaMode};
use destine_predictor::decoder::{CoarseDecoder, FineCondition, FineDecoder};
use destine_predictor::encoder::Encoder;
use destine_predictor::features::build_features;
use destine_predictor::goal::GoalPredictor;
use destine_predictor::loss::destine_loss;
use destine_predictor::model::Destine;
use destine_predictor::nn::SeededInit;
use destine_predictor::sample::{motion_zoo, synthetic_sample};
use destine_predictor::train::{batch_inputs, TrainConfig, Trainer};
use destine_predictor::tta::{tta_allowed, tta_bias, Tta};
use destine_predictor::{Predictor, T_OBS, T_PRED};

fn vb(seed: u64) -> (VarMap, VarBuilder<'static>) {
    let vm = VarMap::new();
    let vb = SeededInit::var_builder(&vm, seed, &Device::Cpu);
    (vm, vb)
}

#[test]
fn component_shapes() {
    let cfg = PredictorConfig::cpu();
    let (c, k) = (cfg.hidden_dim, cfg.num_modes);
    let sample = synthetic_sample(3, 10);
    let fb = build_features(&cfg, &[&sample.scene], &Device::Cpu).unwrap();
    let a = fb.num_agents();
    assert_eq!(a, 10);
    // M and Ml are the most neighbours and lane vectors any agent has, within
    // the config's caps: some agent fills every slot.
    let (m, ml) = (fb.glob_bias.dim(3).unwrap(), fb.lane_bias.dim(3).unwrap());
    assert!((1..=cfg.max_neighbors).contains(&m), "M = {m}");
    assert!((1..=cfg.max_lane_segments).contains(&ml), "Ml = {ml}");
    for (bias, slots) in [(&fb.glob_bias, m), (&fb.lane_bias, ml)] {
        let v: Vec<f32> = bias.flatten_all().unwrap().to_vec1().unwrap();
        assert!(v.chunks(slots).any(|r| r.iter().all(|&b| b == 0.0)));
    }
    assert_eq!(fb.agent_steps.dims(), &[a, T_OBS, 7]);
    assert_eq!(fb.nbr_feat.dims(), &[a * T_OBS, m, 13]);
    assert_eq!(fb.lane_feat.dims(), &[a, ml, 6]);
    let (_vm, vb) = vb(1);
    let enc = Encoder::new(&cfg, vb.pp("enc"))
        .unwrap()
        .forward(&fb)
        .unwrap();
    assert_eq!(enc.local.dims(), &[a, c]);
    assert_eq!(enc.global.dims(), &[a, c]);
    let h = Tensor::randn(0f32, 1.0, (a, k, c), &Device::Cpu).unwrap();
    let goal = GoalPredictor::new(&cfg, vb.pp("goal")).unwrap().unwrap();
    let g = goal.forward(&h, &enc).unwrap();
    assert_eq!(g.mean_m.dims(), &[a, k, 2]);
    assert_eq!(g.scale_m.dims(), &[a, k, 2]);
    assert_eq!(g.logit.dims(), &[a, k]);
    let coarse = CoarseDecoder::new(&cfg, true, vb.pp("coarse")).unwrap();
    let wp = coarse.forward(&h, Some(&g.mean_m)).unwrap();
    assert_eq!(wp.dims(), &[a, k, 3, 2]);
    let fine = FineDecoder::new(&cfg, FineCondition::Waypoints(3), vb.pp("fine")).unwrap();
    let f = fine
        .forward(&h, Some(&wp.flatten_from(2).unwrap()), None)
        .unwrap();
    assert_eq!(f.raw.dims(), &[a, k, T_PRED, 4]);
    assert_eq!(f.logit.dims(), &[a, k]);
    for mode in [TtaMode::NoMask, TtaMode::Masked, TtaMode::MaskedWithHistory] {
        let mut c2 = cfg.clone();
        c2.tta.mode = mode;
        let tta = Tta::new(&c2, vb.pp(format!("tta{mode:?}")))
            .unwrap()
            .unwrap();
        let y = tta
            .forward(&f.raw, &fb.history_m, &fb.history_valid)
            .unwrap();
        assert_eq!(y.dims(), &[a, k, T_PRED, 4]);
    }
    // The whole model, with waypoint rates 0..3.
    for rate in 0..=3 {
        let mut c2 = cfg.clone();
        c2.waypoint_rate_hz = rate;
        let model = Destine::new(&c2, 0, &Device::Cpu).unwrap();
        let (_, out) = model.forward_scenes(&[&sample.scene]).unwrap();
        assert_eq!(out.traj_m.dims(), &[a, k, T_PRED, 2]);
        assert_eq!(out.traj_scale_m.dims(), &[a, k, T_PRED, 2]);
        assert_eq!(out.logits.dims(), &[a, k]);
        match &out.waypoints_m {
            Some(w) => assert_eq!(w.dims(), &[a, k, 3 * rate, 2]),
            None => assert_eq!(rate, 0),
        }
    }
}

#[test]
fn tta_mask_is_windowed_square_subsequent() {
    let tw = 20;
    let bias = tta_bias(TtaMode::Masked, tw, &Device::Cpu).unwrap();
    assert_eq!(bias.dims(), &[T_PRED, T_PRED]);
    let b: Vec<Vec<f32>> = bias.to_vec2().unwrap();
    for t in 1..=T_PRED {
        for s in 1..=T_PRED {
            let allowed = b[t - 1][s - 1] == 0.0;
            let expect = s <= t && s + tw >= t;
            assert_eq!(allowed, expect, "t={t} s={s}");
        }
    }
    let hb: Vec<Vec<f32>> = tta_bias(TtaMode::MaskedWithHistory, tw, &Device::Cpu)
        .unwrap()
        .to_vec2()
        .unwrap();
    assert_eq!(hb[0].len(), T_OBS + T_PRED);
    // Step 1 sees history times -19..=0 (all within tw = 20) and itself.
    assert!(hb[0][..T_OBS + 1].iter().all(|v| *v == 0.0));
    assert!(hb[0][T_OBS + 1..].iter().all(|v| *v < -1e8));
    assert!(tta_allowed(TtaMode::NoMask, tw, 1, 30));
    let nb: Vec<Vec<f32>> = tta_bias(TtaMode::NoMask, tw, &Device::Cpu)
        .unwrap()
        .to_vec2()
        .unwrap();
    assert!(nb.iter().flatten().all(|v| *v == 0.0));
}

/// Perturbing the input at step s changes the output at step t exactly when
/// t - tw <= s <= t (one TTA layer; its MLP acts per step).
#[test]
fn tta_output_depends_exactly_on_window() {
    let mut cfg = PredictorConfig::cpu();
    cfg.tta.window_steps = 5;
    cfg.tta.layers = 1;
    let (_vm, vb) = vb(5);
    let tta = Tta::new(&cfg, vb).unwrap().unwrap();
    let dev = Device::Cpu;
    let raw = Tensor::randn(0f32, 1.0, (1, 1, T_PRED, 4), &dev).unwrap();
    let hist = Tensor::zeros((1, T_OBS, 2), DType::F32, &dev).unwrap();
    let hv = Tensor::ones((1, T_OBS), DType::F32, &dev).unwrap();
    let base: Vec<f32> = tta
        .forward(&raw, &hist, &hv)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    for s in [0usize, 7, 29] {
        let mut bump = vec![0f32; T_PRED * 4];
        bump[s * 4] = 1.0;
        let pert = (&raw + Tensor::from_vec(bump, (1, 1, T_PRED, 4), &dev).unwrap()).unwrap();
        let out: Vec<f32> = tta
            .forward(&pert, &hist, &hv)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        for t in 0..T_PRED {
            let changed = (0..4).any(|j| (out[t * 4 + j] - base[t * 4 + j]).abs() > 1e-6);
            let expect = s <= t && t <= s + 5;
            assert_eq!(changed, expect, "input step {s}, output step {t}");
        }
    }
}

#[test]
fn probabilities_sum_to_one_and_outputs_are_finite() {
    let cfg = PredictorConfig::cpu();
    let model = Destine::new(&cfg, 1, &Device::Cpu).unwrap();
    let sample = synthetic_sample(11, 20);
    let pred = model.predict(&sample.scene).unwrap();
    assert_eq!(pred.agents.len(), 20);
    for (a, p) in sample.scene.agents.iter().zip(&pred.agents) {
        assert_eq!(a.id, p.id);
        assert_eq!(p.modes.len(), cfg.num_modes);
        assert_eq!(p.scales_m.len(), cfg.num_modes);
        assert_eq!(p.goals.len(), cfg.num_modes);
        assert_eq!(p.waypoints.len(), cfg.num_modes);
        let s: f64 = p.probabilities.iter().sum();
        assert!((s - 1.0).abs() < 1e-6, "sum {s}");
        assert!(p.probabilities.iter().all(|x| *x >= 0.0));
        for m in &p.modes {
            assert_eq!(m.len(), T_PRED);
            assert!(m.iter().all(|q| q[0].is_finite() && q[1].is_finite()));
        }
        assert!(p
            .scales_m
            .iter()
            .flatten()
            .all(|q| q[0] > 0.0 && q[1] > 0.0));
    }
    assert_eq!(model.name(), "destine");
    let empty = model.predict(&Default::default()).unwrap();
    assert!(empty.agents.is_empty());
}

/// Every trainable variable gets a finite, non-zero gradient from the full
/// loss, in every ablation variant; each variant then trains a few steps.
#[test]
fn every_variable_gets_gradient_in_every_variant() {
    let samples = motion_zoo();
    let batch: Vec<_> = samples.iter().collect();
    let base = PredictorConfig::cpu();
    let mut variants = base.ablation_variants();
    variants.insert(0, ("cpu".into(), base.clone()));
    for (label, cfg) in variants {
        let model = Destine::new(&cfg, 3, &Device::Cpu).unwrap();
        for teacher in [false, true] {
            let (fb, tgt) = batch_inputs(&cfg, &batch, &Device::Cpu).unwrap();
            let out = model
                .net()
                .forward(&fb, if teacher { Some(&tgt.goal_m) } else { None })
                .unwrap();
            let loss = destine_loss(&cfg, &out, &tgt).unwrap();
            let grads = loss.total.backward().unwrap();
            let data = model.varmap().data().lock().unwrap();
            let mut names: Vec<_> = data.keys().cloned().collect();
            names.sort();
            for name in names {
                let var = &data[&name];
                let g = grads
                    .get(var.as_tensor())
                    .unwrap_or_else(|| panic!("{label} teacher={teacher}: no gradient for {name}"));
                let v: Vec<f32> = g.flatten_all().unwrap().to_vec1().unwrap();
                assert!(
                    v.iter().all(|x| x.is_finite()),
                    "{label}: {name} non-finite"
                );
                // With teacher forcing the goal means do not feed the decoders,
                // but still get the goal loss; everything must stay non-zero.
                assert!(
                    v.iter().any(|x| *x != 0.0),
                    "{label} teacher={teacher}: zero gradient for {name}"
                );
            }
        }
        let tc = TrainConfig {
            progress: false,
            learning_rate: 1e-3,
            epochs: 1,
            ..TrainConfig::default()
        };
        let mut trainer = Trainer::from_model(model, &tc, samples.len()).unwrap();
        let first = trainer.train_step(&batch, false).unwrap().loss;
        let mut last = first;
        for _ in 0..4 {
            last = trainer.train_step(&batch, false).unwrap().loss;
        }
        assert!(
            last.is_finite() && last < first,
            "{label}: loss {first} -> {last}"
        );
    }
}

/// The fused inference attention equals the basic-op attention, with and
/// without masks, for one and for many queries.
#[test]
fn fused_attention_matches_basic_ops() {
    use destine_predictor::nn::{MultiHeadAttention, MASK_BIAS};
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let _ = MultiHeadAttention::new(16, 4, SeededInit::var_builder(&vm, 3, &dev).pp("a")).unwrap();
    let frozen = destine_predictor::nn::frozen_tensors(&vm).unwrap();
    let attn = MultiHeadAttention::new(
        16,
        4,
        VarBuilder::from_tensors(frozen, DType::F32, &dev).pp("a"),
    )
    .unwrap();
    for (lq, lk) in [(1usize, 7usize), (5, 9)] {
        let q = Tensor::randn(0f32, 1.0, (3, lq, 16), &dev).unwrap();
        let k = Tensor::randn(0f32, 1.0, (3, lk, 16), &dev).unwrap();
        let v = Tensor::randn(0f32, 1.0, (3, lk, 16), &dev).unwrap();
        let mut mask = vec![0f32; 3 * lk];
        mask[1] = MASK_BIAS as f32;
        mask[lk + 2] = MASK_BIAS as f32;
        let bias = Tensor::from_vec(mask, (3, 1, 1, lk), &dev).unwrap();
        for b in [None, Some(&bias)] {
            let fused = attn.forward(&q, &k, &v, b).unwrap();
            let basic = attn.forward_basic(&q, &k, &v, b).unwrap();
            let d = destine_predictor::nn::max_abs_diff(&fused, &basic).unwrap();
            assert!(d < 1e-5, "{d}");
        }
    }
}

/// The `cpu2` preset: every variable gets a finite, non-zero gradient from
/// its training loss (goal WTA by goal distance, label smoothing, dropout),
/// with and without teacher forcing; its lane embedding takes the topology
/// features.
#[test]
fn cpu2_every_variable_gets_gradient() {
    use destine_predictor::loss::{destine_loss_with, GoalWta, LossOptions};
    use destine_predictor::model::ForwardOptions;
    let samples = motion_zoo();
    let batch: Vec<_> = samples.iter().collect();
    let cfg = PredictorConfig::cpu2();
    let model = Destine::new(&cfg, 3, &Device::Cpu).unwrap();
    let (fb, tgt) = batch_inputs(&cfg, &batch, &Device::Cpu).unwrap();
    assert_eq!(
        fb.lane_feat.dim(2).unwrap(),
        destine_predictor::features::lane_feature_dim(&cfg)
    );
    for teacher in [false, true] {
        let opts = ForwardOptions {
            teacher_goal_m: teacher.then_some(&tgt.goal_m),
            dropout_seed: Some(5),
        };
        let out = model.net().forward_with(&fb, &opts).unwrap();
        let loss = destine_loss_with(
            &cfg,
            &out,
            &tgt,
            &LossOptions {
                goal_wta: GoalWta::Goal,
                label_smoothing: 0.1,
                teacher_forced: teacher,
            },
        )
        .unwrap();
        let grads = loss.total.backward().unwrap();
        let data = model.varmap().data().lock().unwrap();
        let mut names: Vec<_> = data.keys().cloned().collect();
        names.sort();
        for name in names {
            let g = grads
                .get(data[&name].as_tensor())
                .unwrap_or_else(|| panic!("teacher={teacher}: no gradient for {name}"));
            let v: Vec<f32> = g.flatten_all().unwrap().to_vec1().unwrap();
            assert!(v.iter().all(|x| x.is_finite()), "{name} non-finite");
            assert!(
                v.iter().any(|x| *x != 0.0),
                "teacher={teacher}: zero gradient for {name}"
            );
        }
    }
}
