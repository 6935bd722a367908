//! `et_state_file`: a run that starts from the official code's descriptor bases and anchors (a
//! parity fixture's weights) instead of fitting its own. The run keeps exactly the values read;
//! the option is refused where there is no ET state to replace; a missing file or tensor is an
//! error naming it.

use std::path::PathBuf;

use et_model::{EtState, OFFICIAL_STATE_NAMES};
use et_train::{TrainConfig, et_state_json, train};
use serde_json::Value;

#[allow(dead_code)] // Only `options` is used here.
mod common;
use common::options;

fn fixture_weights() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/fixtures/parity/sgcn/weights.safetensors"))
}

fn from_file(file: &std::path::Path) -> TrainConfig {
    TrainConfig {
        dataset: "zara1".into(),
        et_state_file: Some(file.display().to_string()),
        num_epochs: 1,
        batch_size: 8,
        ..TrainConfig::default()
    }
}

#[test]
fn a_run_keeps_the_official_state_it_read_not_a_fitted_one() {
    let config = from_file(&fixture_weights()).validated().expect("valid");
    let dir = tempfile::tempdir().expect("tempdir");
    train(&config, dir.path(), &options(None)).expect("one epoch");
    let text = std::fs::read_to_string(dir.path().join("best/state.json")).expect("state");
    let record: Value = serde_json::from_str(&text).expect("json");
    let official = EtState::read_official(&fixture_weights(), et_data::Dataset::Zara1.static_dist()).expect("reads");
    assert_eq!(record["et_state"], et_state_json(&official), "the checkpoint holds the official state");

    // Fitting here gives other signs and another k-means optimum, so the check above can fail.
    let fitted = tempfile::tempdir().expect("tempdir");
    train(&TrainConfig { et_state_file: None, ..config }, fitted.path(), &options(None)).expect("one epoch");
    let text = std::fs::read_to_string(fitted.path().join("best/state.json")).expect("state");
    let record: Value = serde_json::from_str(&text).expect("json");
    assert_ne!(record["et_state"], et_state_json(&official), "a fitted state differs from the official one");
}

#[test]
fn it_is_refused_without_an_et_state_and_beside_kmeans() {
    let message = |config: TrainConfig| config.validated().expect_err("refused").to_string();
    let euclidean = TrainConfig {
        et_state_file: Some(fixture_weights().display().to_string()),
        ..TrainConfig::euclidean("zara1", "sgcn").expect("recipe")
    };
    assert!(message(euclidean).contains("needs ET space"));
    let kmeans = TrainConfig { kmeans: Some(et_anchors::KMeansAlgorithm::Sklearn), ..from_file(&fixture_weights()) };
    assert!(message(kmeans).contains("leave kmeans unset"));
}

#[test]
fn a_missing_file_or_tensor_is_an_error_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("nowhere.safetensors");
    let error = train(&from_file(&missing).validated().expect("valid"), &dir.path().join("a"), &options(None))
        .expect_err("no file")
        .to_string();
    assert!(error.contains("nowhere.safetensors"), "{error}");

    let mut tensors = tch::Tensor::read_safetensors(fixture_weights()).expect("reads");
    tensors.retain(|(name, _)| name != OFFICIAL_STATE_NAMES[5]);
    let partial = dir.path().join("partial.safetensors");
    tch::Tensor::write_safetensors(&tensors, &partial).expect("writes");
    let error = train(&from_file(&partial).validated().expect("valid"), &dir.path().join("b"), &options(None))
        .expect_err("no static anchors")
        .to_string();
    assert!(error.contains("partial.safetensors") && error.contains(OFFICIAL_STATE_NAMES[5]), "{error}");
}
