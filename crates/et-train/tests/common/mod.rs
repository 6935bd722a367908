//! Helpers of the Euclidean trainer tests (`euclidean.rs`, `euclidean_pecnet.rs`).

use std::path::{Path, PathBuf};

use et_train::{RunOptions, TrainConfig, TrainSummary, train};
use serde_json::Value;

/// Train and val scenes of the quick runs: 20 scenes in groups of 8 are 3 optimizer steps (§0.4).
pub const SCENES: usize = 20;

/// The quick runs' options: [`SCENES`] train and val scenes.
pub fn options(stop_after: Option<usize>) -> RunOptions {
    RunOptions { scene_limit: Some(SCENES), stop_after, ..RunOptions::default() }
}

/// The epochs of a run's `latest/state.json` without their timings.
pub fn history(dir: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(dir.join("latest/state.json")).expect("state written");
    let state: Value = serde_json::from_str(&text).expect("json");
    let mut epochs = state["history"].as_array().expect("history").clone();
    for epoch in &mut epochs {
        let epoch = epoch.as_object_mut().expect("an epoch");
        epoch.remove("train_seconds");
        epoch.remove("val_seconds");
    }
    epochs
}

/// A file's bytes.
pub fn bytes(path: PathBuf) -> Vec<u8> {
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Completes the 2-epoch run begun in `a` (stopped after its first epoch), trains it again from
/// scratch in `b`, and in `c` stops it after one epoch and resumes it; asserts that the same seed
/// gives the same history and weights, and that the resumed run is the uninterrupted one, the
/// optimizer's moments included. Returns the completed run's summary.
pub fn finish_repeat_and_resume(config: &TrainConfig, [a, b, c]: [&Path; 3]) -> TrainSummary {
    let full = train(config, a, &options(None)).expect("second epoch");
    assert!(full.finished && full.epochs == 2);

    // Same seed, same numbers.
    let again = train(config, b, &options(None)).expect("trains");
    assert_eq!((again.best_val, again.best_epoch), (full.best_val, full.best_epoch));
    assert_eq!(history(a), history(b));
    assert_eq!(bytes(a.join("latest/weights.safetensors")), bytes(b.join("latest/weights.safetensors")));

    // Stopped after one epoch, then resumed: the uninterrupted run, Adam's moments included.
    train(config, c, &options(Some(1))).expect("first epoch");
    let resumed = train(config, c, &options(None)).expect("resumes");
    assert_eq!((resumed.epochs, resumed.best_val), (2, full.best_val));
    assert_eq!(history(b), history(c));
    for file in ["weights.safetensors", "optimizer.safetensors"] {
        assert_eq!(bytes(b.join("latest").join(file)), bytes(c.join("latest").join(file)), "{file}");
    }
    full
}

/// The config's parameter bound (which keeps absurd sizes out) holds for the Euclidean `model`
/// with each of `sizes` and two windows, and is within 20 % of the count; with the reference
/// sizes (the first) and window the model has `reference_count` parameters (the spec's).
pub fn check_parameter_bound(model: &str, sizes: [et_registry::BackboneConfig; 2], reference_count: i64) {
    for (i, sizes) in sizes.into_iter().enumerate() {
        for (obs_len, pred_len) in [(8, 12), (3, 30)] {
            let config = TrainConfig {
                obs_len,
                pred_len,
                backbone: Some(sizes.clone()),
                ..TrainConfig::euclidean("eth", model).expect("recipe")
            }
            .validated()
            .expect("valid");
            let vars = tch::nn::VarStore::new(tch::Device::Cpu);
            let _model = et_train::build_euclidean(&config, &vars, None).expect("builds");
            let actual: i64 = vars.variables().values().map(tch::Tensor::numel).map(|n| n as i64).sum();
            if i == 0 && (obs_len, pred_len) == (8, 12) {
                assert_eq!(actual, reference_count, "{model}: the spec's count");
            }
            let bound = config.parameter_bound();
            assert!(
                actual as f64 <= bound && bound <= 1.2 * actual as f64,
                "{sizes:?} {obs_len}→{pred_len}: {actual} vs {bound}"
            );
        }
    }
}

/// Trains `config` on the first `scenes` training scenes and asserts that its last epoch's
/// best-of-S ADE on them, in world coordinates, is under 0.6 × constant velocity's (the last
/// observed step repeated). Returns the training losses.
#[allow(dead_code)] // The overfitting tests' (et_input.rs, coordinates.rs).
pub fn assert_overfits_better_than_constant_velocity(config: &TrainConfig, scenes: usize) -> Vec<f64> {
    let root = tempfile::tempdir().expect("tempdir");
    let few = RunOptions { scene_limit: Some(scenes), ..RunOptions::default() };
    train(config, root.path(), &few).expect("trains");
    let losses = history(root.path()).iter().map(|e| e["train_loss"].as_f64().expect("loss")).collect();
    let trained = et_train::load_trained(&root.path().join("latest"), tch::Device::Cpu).expect("loads");
    let data = et_train::load_split(config, et_data::Split::Train, Some(scenes)).expect("loads");
    let (mut model_ade, mut peds) = (0.0, 0usize);
    for prediction in trained.predictions_on(&data, 0, None).expect("predicts") {
        let ade = prediction.metrics().expect("metrics").ade;
        model_ade += ade.iter().sum::<f64>();
        peds += ade.len();
    }
    let (model_ade, cv_ade) = (model_ade / peds as f64, constant_velocity_ade(&data.scenes));
    eprintln!("best-of-S ADE {model_ade} against constant velocity {cv_ade}");
    assert!(model_ade < 0.6 * cv_ade, "best-of-S ADE {model_ade} against constant velocity {cv_ade}");
    losses
}

/// The mean per-pedestrian ADE of constant velocity on `scenes`.
fn constant_velocity_ade(scenes: &[et_data::Scene]) -> f64 {
    let (mut sum, mut peds) = (0.0, 0usize);
    for scene in scenes {
        let (obs, fut) = (&scene.obs, &scene.fut);
        let t_obs = obs.shape()[1];
        for p in 0..scene.num_peds() {
            let last = [obs[[p, t_obs - 1, 0]], obs[[p, t_obs - 1, 1]]];
            let v = [last[0] - obs[[p, t_obs - 2, 0]], last[1] - obs[[p, t_obs - 2, 1]]];
            let error: f64 = (0..fut.shape()[1])
                .map(|t| {
                    let steps = (t + 1) as f64;
                    ((last[0] + steps * v[0] - fut[[p, t, 0]]).powi(2)
                        + (last[1] + steps * v[1] - fut[[p, t, 1]]).powi(2))
                    .sqrt()
                })
                .sum();
            sum += error / fut.shape()[1] as f64;
            peds += 1;
        }
    }
    sum / peds as f64
}
