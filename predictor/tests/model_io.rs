//! Save, load, predict: identical outputs; truncated or mismatched weights
//! files give clear errors.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use candle_core::Device;
use destine_predictor::config::PredictorConfig;
use destine_predictor::model::{Destine, ModelError};
use destine_predictor::sample::synthetic_sample;
use destine_predictor::Predictor;

#[test]
fn save_load_predict_is_identical() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.safetensors");
    let cfg = PredictorConfig::cpu();
    let model = Destine::new(&cfg, 17, &Device::Cpu).unwrap();
    model.save(&path).unwrap();
    assert!(Destine::config_path(&path).exists());
    let loaded = Destine::load(&path, &Device::Cpu).unwrap();
    assert_eq!(loaded.config(), &cfg);
    let scene = synthetic_sample(5, 9).scene;
    assert_eq!(
        model.predict(&scene).unwrap(),
        loaded.predict(&scene).unwrap()
    );
    // Config read from the file's metadata when the JSON beside is gone.
    std::fs::remove_file(Destine::config_path(&path)).unwrap();
    let again = Destine::load(&path, &Device::Cpu).unwrap();
    assert_eq!(
        model.predict(&scene).unwrap(),
        again.predict(&scene).unwrap()
    );
    // A different seed gives a different model (the check can fail).
    let other = Destine::new(&cfg, 18, &Device::Cpu).unwrap();
    assert_ne!(
        model.predict(&scene).unwrap(),
        other.predict(&scene).unwrap()
    );
}

#[test]
fn truncated_file_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.safetensors");
    Destine::new(&PredictorConfig::cpu(), 1, &Device::Cpu)
        .unwrap()
        .save(&path)
        .unwrap();
    let bytes = std::fs::read(&path).unwrap();
    for keep in [bytes.len() / 2, bytes.len() - 1, 10, 0] {
        std::fs::write(&path, &bytes[..keep]).unwrap();
        let err = Destine::load(&path, &Device::Cpu).unwrap_err();
        assert!(
            matches!(err, ModelError::CorruptWeights { .. }),
            "{keep}: {err}"
        );
        assert!(err.to_string().contains("truncated or corrupt"), "{err}");
    }
    let err = Destine::load(&dir.path().join("missing.safetensors"), &Device::Cpu).unwrap_err();
    assert!(matches!(err, ModelError::Io { .. }), "{err}");
}

#[test]
fn weights_under_another_config_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.safetensors");
    let cpu = PredictorConfig::cpu();
    Destine::new(&cpu, 1, &Device::Cpu)
        .unwrap()
        .save(&path)
        .unwrap();
    // Asking for another config.
    let err =
        Destine::load_with_config(&path, &PredictorConfig::paper(), &Device::Cpu).unwrap_err();
    match &err {
        ModelError::ConfigMismatch { differences } => {
            assert!(differences.contains("hidden_dim"), "{differences}")
        }
        other => panic!("expected ConfigMismatch, got {other}"),
    }
    // A config JSON beside the weights that disagrees with the file.
    let mut edited = cpu.clone();
    edited.waypoint_rate_hz = 2;
    std::fs::write(
        Destine::config_path(&path),
        serde_json::to_string(&edited).unwrap(),
    )
    .unwrap();
    let err = Destine::load(&path, &Device::Cpu).unwrap_err();
    assert!(matches!(err, ModelError::ConfigMismatch { .. }), "{err}");
}

#[test]
fn tensors_that_do_not_fit_are_rejected() {
    let cpu = PredictorConfig::cpu();
    let mut model = Destine::new(&cpu, 1, &Device::Cpu).unwrap();
    let mut tensors: std::collections::HashMap<_, _> =
        model.named_tensors().unwrap().into_iter().collect();
    let name = tensors.keys().next().unwrap().clone();
    let t = tensors.remove(&name).unwrap();
    let err = model.assign(&tensors).unwrap_err();
    assert!(matches!(err, ModelError::MissingTensor { .. }), "{err}");
    tensors.insert(
        name.clone(),
        t.flatten_all().unwrap().narrow(0, 0, 1).unwrap(),
    );
    let err = model.assign(&tensors).unwrap_err();
    assert!(
        matches!(err, ModelError::ShapeMismatch { .. })
            || matches!(err, ModelError::MissingTensor { .. }),
        "{err}"
    );
    tensors.insert(name, t);
    tensors.insert(
        "extra.weight".into(),
        candle_core::Tensor::zeros(3, candle_core::DType::F32, &Device::Cpu).unwrap(),
    );
    let err = model.assign(&tensors).unwrap_err();
    assert!(matches!(err, ModelError::UnexpectedTensor { .. }), "{err}");
}
