//! Every registered backbone trains in its reference regime, and a checkpoint loads the backbone
//! (and sizes) it was trained with.

use et_registry::{BACKBONES, BackboneConfig};
use et_train::{RunOptions, TrainConfig, load_trained, train};

#[test]
fn every_backbone_trains_tests_and_reloads_what_it_trained() {
    let root = tempfile::tempdir().expect("tempdir");
    for entry in BACKBONES {
        let config = TrainConfig {
            dataset: "zara1".into(),
            baseline: entry.name.into(),
            num_epochs: 1,
            batch_size: 8,
            ..TrainConfig::default()
        };
        assert_eq!(config.batching(), entry.regime, "{}: the reference regime is the default", entry.name);
        let dir = root.path().join(entry.name);
        let options = RunOptions { scene_limit: Some(12), ..RunOptions::default() };
        let summary = train(&config, &dir, &options).unwrap_or_else(|e| panic!("{}: {e}", entry.name));
        assert!(summary.best_val.is_finite(), "{}", entry.name);
        let trained = load_trained(&dir.join("best"), tch::Device::Cpu).expect("loads");
        assert_eq!(trained.config.backbone, Some(entry.default_config()), "{}", entry.name);
        let metrics = trained.test(Some(3)).expect("tests").mean();
        assert!(metrics.ade.is_finite() && metrics.fde.is_finite(), "{}", entry.name);
    }
}

#[test]
fn a_checkpoint_rebuilds_non_default_sizes() {
    let root = tempfile::tempdir().expect("tempdir");
    let sizes = BackboneConfig::Stgcnn(et_stgcnn::EtStgcnnConfig { n_txpcnn: 3 });
    let config = TrainConfig {
        dataset: "zara1".into(),
        num_epochs: 1,
        batch_size: 8,
        backbone: Some(sizes.clone()),
        ..TrainConfig::default()
    };
    let options = RunOptions { scene_limit: Some(8), ..RunOptions::default() };
    train(&config, root.path(), &options).expect("trains");
    let trained = load_trained(&root.path().join("best"), tch::Device::Cpu).expect("loads: the weights fit");
    assert_eq!(trained.config.backbone, Some(sizes));
    // The same weights do not fit the reference sizes: loading checks the shapes.
    let state_path = root.path().join("best/state.json");
    let mut state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&state_path).expect("reads")).expect("json");
    state["backbone"] = serde_json::json!({"stgcnn": {"n_txpcnn": 5}});
    std::fs::write(&state_path, state.to_string()).expect("writes");
    assert!(load_trained(&root.path().join("best"), tch::Device::Cpu).is_err(), "reference sizes need tpcnns.3");
}

#[test]
fn a_cached_et_state_trains_the_same_run_as_a_fresh_fit() {
    let root = tempfile::tempdir().expect("tempdir");
    let config = TrainConfig { dataset: "zara1".into(), num_epochs: 2, batch_size: 8, ..TrainConfig::default() };
    let cache = root.path().join("cache");
    let run = |name: &str, state_cache: Option<std::path::PathBuf>| {
        let options = RunOptions { scene_limit: Some(12), state_cache, ..RunOptions::default() };
        let dir = root.path().join(name);
        train(&config, &dir, &options).expect("trains");
        let text = std::fs::read_to_string(dir.join("latest/state.json")).expect("state");
        let state: serde_json::Value = serde_json::from_str(&text).expect("json");
        let vals: Vec<f64> =
            state["history"].as_array().expect("history").iter().map(|h| h["val"].as_f64().expect("val")).collect();
        (vals, state["et_state"].clone())
    };
    let fresh = run("fresh", None);
    let filled = run("miss", Some(cache.clone()));
    assert_eq!(std::fs::read_dir(&cache).expect("cache written").count(), 1);
    let reused = run("hit", Some(cache));
    assert_eq!(fresh, filled);
    assert_eq!(fresh, reused);
}
