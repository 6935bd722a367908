//! CI smoke regression of the training engine: ET-STGCNN for 2 epochs on a small fixed subset.

use std::path::Path;

use et_data::Split;
use et_train::{RunOptions, TrainConfig, load_split, load_trained, train};
use serde_json::Value;

const SCENES: usize = 60;

fn config() -> TrainConfig {
    TrainConfig { dataset: "zara1".into(), num_epochs: 2, seed: 7, batch_size: 16, ..TrainConfig::default() }
}

fn options(stop_after: Option<usize>) -> RunOptions {
    RunOptions { scene_limit: Some(SCENES), stop_after, ..RunOptions::default() }
}

/// Mean final displacement error of constant-velocity extrapolation on the same validation scenes.
fn constant_velocity_fde(config: &TrainConfig) -> f64 {
    let val = load_split(config, Split::Val, Some(SCENES)).expect("val loads");
    let (obs, fut) = et_data::stack_splits(&[&val]);
    let (n, t_obs, _) = obs.dim();
    let t_pred = fut.shape()[1] as f64;
    (0..n)
        .map(|p| {
            let v = [obs[[p, t_obs - 1, 0]] - obs[[p, t_obs - 2, 0]], obs[[p, t_obs - 1, 1]] - obs[[p, t_obs - 2, 1]]];
            let end = [obs[[p, t_obs - 1, 0]] + t_pred * v[0], obs[[p, t_obs - 1, 1]] + t_pred * v[1]];
            (end[0] - fut[[p, fut.shape()[1] - 1, 0]]).hypot(end[1] - fut[[p, fut.shape()[1] - 1, 1]])
        })
        .sum::<f64>()
        / n as f64
}

fn history(dir: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(dir.join("latest/state.json")).expect("state written");
    let state: Value = serde_json::from_str(&text).expect("json");
    state["history"].as_array().expect("history").iter().map(|h| h["val"].clone()).collect()
}

#[test]
fn two_epochs_beat_constant_velocity_deterministically_and_resume_exactly() {
    let config = config();
    let root = tempfile::tempdir().expect("tempdir");
    let (a, b, c) = (root.path().join("a"), root.path().join("b"), root.path().join("c"));

    let first = train(&config, &a, &options(None)).expect("trains");
    assert!(first.finished && first.epochs == 2);
    let cv = constant_velocity_fde(&config);
    assert!(first.best_val < cv, "val min-FDE {} is not below constant velocity {cv}", first.best_val);

    // Same seed, same numbers.
    let second = train(&config, &b, &options(None)).expect("trains");
    assert_eq!((second.best_val, second.best_epoch), (first.best_val, first.best_epoch));
    assert_eq!(history(&a), history(&b));

    // Stopped after one epoch (as a kill would leave it), then resumed: the same run.
    let part = train(&config, &c, &options(Some(1))).expect("first epoch");
    assert!(!part.finished && part.epochs == 1);
    let resumed = train(&config, &c, &options(None)).expect("resumes");
    assert_eq!(resumed.epochs, 2);
    assert_eq!(history(&a), history(&c));
    assert_eq!(resumed.best_val, first.best_val);

    // The best checkpoint loads and tests.
    let trained = load_trained(&a.join("best"), tch::Device::Cpu).expect("loads");
    let metrics = trained.test(Some(5)).expect("tests").mean();
    assert!(metrics.ade.is_finite() && metrics.fde >= metrics.ade * 0.5);
}

#[test]
fn euclidean_stgcnn_trains_deterministically_and_resumes_exactly() {
    let config = TrainConfig { num_epochs: 2, batch_size: 16, seed: 3, ..TrainConfig::euclidean_stgcnn("zara1") };
    let root = tempfile::tempdir().expect("tempdir");
    let (a, c) = (root.path().join("a"), root.path().join("c"));
    let keep = RunOptions { keep_epochs: true, ..options(None) };
    let full = train(&config, &a, &keep).expect("trains");
    assert!(full.finished && full.best_val.is_finite());
    // Kept epochs are loadable snapshots; the last one is the final weights.
    let kept = load_trained(&a.join("epochs/001"), tch::Device::Cpu).expect("epoch 1 loads");
    let last = load_trained(&a.join("latest"), tch::Device::Cpu).expect("latest loads");
    assert_eq!(kept.test(Some(5)).expect("tests").mean(), last.test(Some(5)).expect("tests").mean());
    assert!(a.join("epochs/000/weights.safetensors").exists() && !a.join("epochs/002").exists());
    train(&config, &c, &options(Some(1))).expect("first epoch");
    train(&config, &c, &options(None)).expect("resumes");
    assert_eq!(history(&a), history(&c));
    // Sampling is seeded: two test passes agree.
    let trained = load_trained(&a.join("best"), tch::Device::Cpu).expect("loads");
    let (m1, m2) = (trained.test(Some(5)).expect("tests").mean(), trained.test(Some(5)).expect("tests").mean());
    assert_eq!(m1, m2);
    assert!(m1.ade.is_finite());
}

#[test]
fn the_normalised_frame_loss_equals_the_world_frame_loss() {
    use et_model::EtState;
    let config = config();
    let data = load_split(&config, Split::Train, Some(SCENES)).expect("loads");
    let (obs, fut) = et_data::stack_splits(&[&data]);
    let state = EtState::fit(obs.view(), fut.view(), 6, config.static_dist(), &et_anchors::AnchorParams::new(20))
        .expect("fits");
    let vars = tch::nn::VarStore::new(tch::Device::Cpu);
    let model = et_train::build_model(&config, state, &vars).expect("model");
    for batch in et_train::prepare_scenes(&model, &data.scenes, true).expect("prepares") {
        let world = model.loss(&batch, &model.forward(&batch, false).expect("forward")).expect("targets");
        let fast = model.training_loss(&batch, false).expect("targets");
        for (a, b) in [(&world.coeff, &fast.coeff), (&world.ade, &fast.ade), (&world.fde, &fast.fde)] {
            let (a, b) = (a.double_value(&[]), b.double_value(&[]));
            assert!((a - b).abs() <= 1e-4 * a.abs().max(1.0), "{a} vs {b}");
        }
    }
}

/// The config's `kmeans` picks the anchors' implementation: a 1-epoch run with `"sklearn"` stores
/// the anchors that implementation fits on the same trajectories, which differ from linfa's.
#[test]
fn the_kmeans_key_selects_the_anchor_implementation() {
    let config: TrainConfig = serde_json::from_value(serde_json::json!({
        "dataset": "zara1", "num_epochs": 1, "seed": 7, "batch_size": 16, "kmeans": "sklearn"
    }))
    .expect("a valid config");
    let err = serde_json::from_value::<TrainConfig>(serde_json::json!({"kmeans": "elkan"})).expect_err("unknown");
    assert!(err.to_string().contains("linfa") && err.to_string().contains("sklearn"), "{err}");
    let dir = tempfile::tempdir().expect("tempdir");
    train(&config, dir.path(), &options(None)).expect("trains");
    let text = std::fs::read_to_string(dir.path().join("latest/state.json")).expect("state written");
    let record: Value = serde_json::from_str(&text).expect("json");
    assert_eq!(record["config"]["kmeans"], "sklearn");
    let stored = et_train::et_state_from_json(&record["et_state"], dir.path()).expect("state");

    let train_data = load_split(&config, Split::Train, Some(SCENES)).expect("train loads");
    let val_data = load_split(&config, Split::Val, Some(SCENES)).expect("val loads");
    let (obs, fut) = et_data::stack_splits(&[&train_data, &val_data]);
    let fit = |algorithm| {
        let params = et_anchors::AnchorParams::new(20).seed(7).algorithm(algorithm);
        et_model::EtState::fit(obs.view(), fut.view(), 6, config.static_dist(), &params).expect("fits").anchors
    };
    assert_eq!(stored.anchors, fit(et_anchors::KMeansAlgorithm::Sklearn));
    assert_ne!(stored.anchors, fit(et_anchors::KMeansAlgorithm::Linfa));
}

/// `"anchors": "none"` (Table 4's ET output without anchors) trains from zero anchors, records
/// them in the checkpoint, and its 20 predictions still come out distinct.
#[test]
fn without_anchors_every_prediction_starts_from_zero() {
    let config: TrainConfig = serde_json::from_value(serde_json::json!({
        "dataset": "zara1", "num_epochs": 1, "seed": 7, "batch_size": 16, "anchors": "none"
    }))
    .expect("a valid config");
    let dir = tempfile::tempdir().expect("tempdir");
    train(&config, dir.path(), &options(None)).expect("trains");
    let trained = load_trained(&dir.path().join("best"), tch::Device::Cpu).expect("loads");
    assert_eq!(trained.config.anchors, Some(et_train::Anchoring::None));
    let record: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("latest/state.json")).expect("state"))
            .expect("json");
    let state = et_train::et_state_from_json(&record["et_state"], dir.path()).expect("state");
    for anchors in [&state.anchors.moving, &state.anchors.stationary] {
        assert!(anchors.centers().iter().all(|&v| v == 0.0), "anchors are not zero");
    }
    let scene = &trained.test_predictions(Some(1), 0).expect("predicts")[0];
    let first = scene.pred.index_axis(ndarray::Axis(0), 0);
    assert!((1..20).all(|s| scene.pred.index_axis(ndarray::Axis(0), s) != first), "samples collapsed");
}

/// The first epoch's logged loss and terms of a run in `dir`.
fn first_epoch(dir: &Path) -> (f64, [f64; 3]) {
    let text = std::fs::read_to_string(dir.join("latest/state.json")).expect("state written");
    let state: Value = serde_json::from_str(&text).expect("json");
    let epoch = &state["history"][0];
    let term = |name: &str| epoch["train_terms"][name].as_f64().expect("a term");
    (epoch["train_loss"].as_f64().expect("a loss"), [term("coeff"), term("ade"), term("fde")])
}

#[test]
fn loss_weights_reach_the_gradient_and_the_log_keeps_every_term() {
    let root = tempfile::tempdir().expect("tempdir");
    let weights = et_loss::LossWeights { coeff: 0.0, ade: 1.0, fde: 2.0 };
    let runs = [(None, "reference"), (Some(weights), "weighted")].map(|(loss_weights, name)| {
        let config = TrainConfig { num_epochs: 1, loss_weights, ..config() };
        let dir = root.path().join(name);
        train(&config, &dir, &options(None)).expect("trains");
        (first_epoch(&dir), std::fs::read(dir.join("latest/weights.safetensors")).expect("weights"))
    });
    let [((reference, terms), reference_weights), ((weighted, weighted_terms), trained_weights)] = runs;
    assert!((reference - terms.iter().sum::<f64>()).abs() < 1e-6 * reference, "{reference} vs {terms:?}");
    let expected = weighted_terms[1] + 2.0 * weighted_terms[2];
    assert!((weighted - expected).abs() < 1e-6 * expected, "{weighted} vs {weighted_terms:?}");
    assert!(weighted_terms[0] > 0.0, "the unweighted coefficient term is still logged");
    assert_ne!(reference_weights, trained_weights, "the weights changed the training");
    let euclidean = TrainConfig { space: et_train::Space::Euclidean, loss_weights: Some(weights), ..config() };
    let error = euclidean.validated().expect_err("the Euclidean models have their own losses").to_string();
    assert!(error.contains("loss_weights"), "{error}");
}
