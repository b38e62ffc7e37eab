//! Training: overfitting a handful of synthetic scenes, determinism for a
//! seed, checkpoints that resume, best-epoch selection and curves.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use destine_predictor::config::PredictorConfig;
use destine_predictor::sample::{motion_zoo, synthetic_sample};
use destine_predictor::train::{
    train, TrainConfig, Trainer, BEST_FILE, CHECKPOINT_FILE, CURVES_FILE,
};

#[test]
fn overfits_straight_turning_braking_scenes() {
    let samples = motion_zoo();
    let batch: Vec<_> = samples.iter().collect();
    let cfg = PredictorConfig::cpu();
    let steps = 300;
    let tc = TrainConfig {
        epochs: steps,
        batch_size: samples.len(),
        learning_rate: 3e-3,
        min_learning_rate: 1e-4,
        progress: false,
        seed: 1,
        ..TrainConfig::default()
    };
    let mut trainer = Trainer::new(&cfg, &tc, samples.len()).unwrap();
    let first = trainer.loss(&batch, false).unwrap();
    let l0 = first.total.to_scalar::<f32>().unwrap() as f64;
    for _ in 0..steps {
        trainer.train_step(&batch, false).unwrap();
    }
    let eval = trainer.evaluate(&samples).unwrap();
    eprintln!(
        "loss {l0:.3} -> {:.3}, minADE {:.3} m, minFDE {:.3} m",
        eval.loss, eval.min_ade_m, eval.min_fde_m
    );
    assert!(l0 > 0.0);
    assert!(eval.loss <= 0.1 * l0, "loss {l0} -> {}", eval.loss);
    assert!(eval.min_fde_m < 0.5, "minFDE {} m", eval.min_fde_m);
}

fn small_run_config(epochs: usize) -> TrainConfig {
    TrainConfig {
        epochs,
        batch_size: 2,
        progress: false,
        seed: 5,
        ..TrainConfig::default()
    }
}

#[test]
fn same_seed_same_run_and_resume_continues_it() {
    let train_set: Vec<_> = (0..4).map(|i| synthetic_sample(100 + i, 6)).collect();
    let val_set: Vec<_> = (0..2).map(|i| synthetic_sample(200 + i, 6)).collect();
    let cfg = PredictorConfig::cpu();
    let tc = small_run_config(4);
    // Straight through.
    let dir_a = tempfile::tempdir().unwrap();
    let a = train(
        &cfg,
        &tc,
        &train_set,
        &val_set,
        dir_a.path(),
        false,
        None,
        &mut |_| {},
    )
    .unwrap();
    // Same again: identical.
    let dir_b = tempfile::tempdir().unwrap();
    let b = train(
        &cfg,
        &tc,
        &train_set,
        &val_set,
        dir_b.path(),
        false,
        None,
        &mut |_| {},
    )
    .unwrap();
    let losses = |h: &[destine_predictor::train::EpochStats]| -> Vec<(f64, Option<f64>)> {
        h.iter().map(|e| (e.train_loss, e.val_loss)).collect()
    };
    assert_eq!(losses(&a.history), losses(&b.history));
    assert_eq!(a.history.len(), 4);
    // Teacher forcing for the first 3/4 of the epochs.
    let tf: Vec<bool> = a.history.iter().map(|e| e.teacher_forcing).collect();
    assert_eq!(tf, vec![true, true, true, false]);
    // Interrupted after 2 epochs, then resumed.
    let dir_c = tempfile::tempdir().unwrap();
    let mut seen = Vec::new();
    let mut trainer = Trainer::new(&cfg, &tc, train_set.len()).unwrap();
    for _ in 0..2 {
        trainer
            .run_epoch(&train_set, &val_set, Some(dir_c.path()))
            .unwrap();
    }
    drop(trainer);
    assert!(dir_c.path().join(CHECKPOINT_FILE).exists());
    // A checkpoint given where weights are wanted says what it is.
    let err = destine_predictor::model::Destine::load(
        &dir_c.path().join(CHECKPOINT_FILE),
        &candle_core::Device::Cpu,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        err.contains("training checkpoint") && err.contains("best.safetensors"),
        "{err}"
    );
    let c = train(
        &cfg,
        &tc,
        &train_set,
        &val_set,
        dir_c.path(),
        true,
        None,
        &mut |e| seen.push(e.epoch),
    )
    .unwrap();
    assert_eq!(seen, vec![2, 3]);
    assert_eq!(losses(&a.history), losses(&c.history));
    let scene = &val_set[0].scene;
    use destine_predictor::Predictor;
    assert_eq!(
        a.model.predict(scene).unwrap(),
        c.model.predict(scene).unwrap()
    );
    // Best epoch, best weights and curves.
    let best = a.best_epoch.unwrap();
    let best_val = a.history[best].val_loss.unwrap();
    assert!(a.history.iter().all(|e| e.val_loss.unwrap() >= best_val));
    assert!(dir_a.path().join(BEST_FILE).exists());
    let csv = std::fs::read_to_string(dir_a.path().join(CURVES_FILE)).unwrap();
    assert_eq!(csv.lines().count(), 5);
    assert!(csv.starts_with("epoch,train_loss,val_loss"));
    // A checkpoint of another config is refused.
    let err = Trainer::resume(dir_a.path(), &PredictorConfig::paper(), &tc, 4)
        .err()
        .unwrap();
    assert!(err.to_string().contains("different config"), "{err}");
}

/// The `cpu2` preset with its training recipe (scheduled teacher forcing,
/// cosine restart, goal WTA, label smoothing, mirroring, dropout, no decay
/// on norms, fully observed agents): same seed, same run, and a run
/// interrupted after 2 of 4 epochs resumes bit for bit.
#[test]
fn cpu2_recipe_repeats_and_resumes_bit_for_bit() {
    let train_set: Vec<_> = (0..4).map(|i| synthetic_sample(400 + i, 6)).collect();
    let val_set: Vec<_> = (0..2).map(|i| synthetic_sample(500 + i, 6)).collect();
    let cfg = PredictorConfig::cpu2();
    let tc = TrainConfig {
        epochs: 4,
        batch_size: 1,
        progress: false,
        seed: 11,
        ..TrainConfig::for_preset("cpu2")
    };
    let run = |dir: &std::path::Path, resume: bool| {
        train(
            &cfg,
            &tc,
            &train_set,
            &val_set,
            dir,
            resume,
            None,
            &mut |_| {},
        )
        .unwrap()
    };
    let dir_a = tempfile::tempdir().unwrap();
    let a = run(dir_a.path(), false);
    let dir_b = tempfile::tempdir().unwrap();
    let b = run(dir_b.path(), false);
    let key = |h: &[destine_predictor::train::EpochStats]| -> Vec<(f64, Option<f64>, f64, f64)> {
        h.iter()
            .map(|e| {
                (
                    e.train_loss,
                    e.val_loss,
                    e.learning_rate,
                    e.teacher_forced_share,
                )
            })
            .collect()
    };
    assert_eq!(key(&a.history), key(&b.history));
    // Teacher forcing decays over the first half of the 16 steps: most
    // batches of epoch 0 are forced (p = 1, 7/8, 6/8, 5/8), not all of
    // epoch 1 (p <= 1/2), none of epochs 2 and 3; the learning rate
    // restarts at step 8 (it is higher at the end of epoch 2 than at the
    // end of epoch 1).
    let share: Vec<f64> = a.history.iter().map(|e| e.teacher_forced_share).collect();
    assert!(share[0] >= 0.5 && share[1] < 1.0, "{share:?}");
    assert_eq!(&share[2..], &[0.0, 0.0]);
    assert!(a.history[2].learning_rate > a.history[1].learning_rate);
    assert!(a.history.iter().all(|e| e.val_diversity_m.unwrap() > 0.0));
    // Interrupted after 2 epochs, then resumed.
    let dir_c = tempfile::tempdir().unwrap();
    let mut trainer = Trainer::new(&cfg, &tc, train_set.len()).unwrap();
    for _ in 0..2 {
        trainer
            .run_epoch(&train_set, &val_set, Some(dir_c.path()))
            .unwrap();
    }
    drop(trainer);
    let c = run(dir_c.path(), true);
    assert_eq!(key(&a.history), key(&c.history));
    use destine_predictor::Predictor;
    let scene = &val_set[0].scene;
    assert_eq!(
        a.model.predict(scene).unwrap(),
        c.model.predict(scene).unwrap()
    );
    // The weights of cpu2 load back under cpu2, not under cpu.
    let best = dir_a.path().join(BEST_FILE);
    let m = destine_predictor::model::Destine::load(&best, &candle_core::Device::Cpu).unwrap();
    assert_eq!(m.config(), &cfg);
    assert!(destine_predictor::model::Destine::load_with_config(
        &best,
        &PredictorConfig::cpu(),
        &candle_core::Device::Cpu
    )
    .is_err());
}

/// The `cpu2` model (its lane inputs, dropout 0.1 in every step, no decay
/// on norms, label smoothing, goal WTA by goal distance) fits the zoo as
/// the `cpu` one does.
#[test]
fn cpu2_overfits_straight_turning_braking_scenes() {
    let samples = motion_zoo();
    let batch: Vec<_> = samples.iter().collect();
    let steps = 300;
    let tc = TrainConfig {
        epochs: steps,
        batch_size: samples.len(),
        learning_rate: 3e-3,
        min_learning_rate: 1e-4,
        progress: false,
        seed: 1,
        ..TrainConfig::for_preset("cpu2")
    };
    let mut trainer = Trainer::new(&PredictorConfig::cpu2(), &tc, samples.len()).unwrap();
    let l0 = trainer
        .loss(&batch, false)
        .unwrap()
        .total
        .to_scalar::<f32>()
        .unwrap() as f64;
    for _ in 0..steps {
        trainer.train_step(&batch, false).unwrap();
    }
    let eval = trainer.evaluate(&samples).unwrap();
    eprintln!(
        "cpu2: loss {l0:.3} -> {:.3}, minADE {:.3} m, minFDE {:.3} m, diversity {:.2} m",
        eval.loss, eval.min_ade_m, eval.min_fde_m, eval.diversity_m
    );
    assert!(eval.loss <= 0.1 * l0, "loss {l0} -> {}", eval.loss);
    assert!(eval.min_fde_m < 0.5, "minFDE {} m", eval.min_fde_m);
}

/// `init` starts a run from given weights: its first epoch begins where
/// those weights are, not at a fresh initialization's loss.
#[test]
fn a_run_from_init_weights_starts_from_them() {
    use destine_predictor::model::Destine;
    let train_set: Vec<_> = (0..4).map(|i| synthetic_sample(300 + i, 6)).collect();
    let val_set: Vec<_> = (0..2).map(|i| synthetic_sample(400 + i, 6)).collect();
    let cfg = PredictorConfig::cpu();
    let dir_a = tempfile::tempdir().unwrap();
    let a = train(
        &cfg,
        &small_run_config(6),
        &train_set,
        &val_set,
        dir_a.path(),
        false,
        None,
        &mut |_| {},
    )
    .unwrap();
    let trained = a.history.last().unwrap().train_loss;
    let fresh_first = a.history[0].train_loss;
    let init = Destine::load(&a.best_path, &candle_core::Device::Cpu).unwrap();
    let dir_b = tempfile::tempdir().unwrap();
    let b = train(
        &cfg,
        &small_run_config(1),
        &train_set,
        &val_set,
        dir_b.path(),
        false,
        Some(init),
        &mut |_| {},
    )
    .unwrap();
    let first = b.history[0].train_loss;
    assert!(
        first < fresh_first,
        "from init {first} vs fresh {fresh_first} (trained to {trained})"
    );
}
