//! SDD and GCS: the models see pixels ÷ `model_scale` and everything reported is in pixels
//! (docs/pixels.md). The validation metric, computed inside training in the models' units, must
//! come back ×20 through the public test path, which works in pixels.

use et_data::{Dataset, Split};
use et_metrics::PedMetrics;
use et_train::{RunOptions, TrainConfig, load_split, load_trained, to_model_units, train};

const SCENES: usize = 30;

#[test]
fn sdd_models_train_on_pixels_over_twenty_and_report_pixels() {
    let config = TrainConfig { dataset: "sdd".into(), num_epochs: 1, seed: 3, ..TrainConfig::default() };
    let scale = Dataset::Sdd.model_scale();
    assert_eq!(scale, 20.0);
    assert!((config.static_dist() - 0.326).abs() < 1e-12, "the author's threshold in the models' units");
    assert_eq!(TrainConfig { dataset: "eth".into(), ..config.clone() }.static_dist(), Dataset::Eth.static_dist());
    let raw = TrainConfig { model_scale: Some(1.0), ..config.clone() };
    assert!((raw.static_dist() - 6.52).abs() < 1e-12, "a study on raw pixels keeps the threshold in pixels");
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(TrainConfig { model_scale: Some(bad), ..config.clone() }.validated().is_err(), "model_scale {bad}");
    }

    let val = load_split(&config, Split::Val, Some(SCENES)).expect("val loads");
    let scaled = to_model_units(val.clone(), scale);
    assert_eq!(scaled.scenes[0].obs.mapv(|v| v * scale), val.scenes[0].obs, "divided by exactly the scale");

    let dir = tempfile::tempdir().expect("tempdir");
    let summary =
        train(&config, dir.path(), &RunOptions { scene_limit: Some(SCENES), ..RunOptions::default() }).expect("trains");
    let trained = load_trained(&dir.path().join("best"), tch::Device::Cpu).expect("loads");
    let mut metrics = PedMetrics::default();
    for scene in trained.predictions_on(&val, config.seed, None).expect("predicts") {
        assert_eq!(scene.collision_distance, 4.0, "0.2 in the models' units");
        metrics.extend(scene.metrics().expect("metrics"));
    }
    let fde_px = metrics.mean().fde;
    // The same checkpoint on the same scenes: the training's min-FDE (px ÷ 20, float32) × 20.
    let relative = (fde_px - summary.best_val * scale).abs() / fde_px;
    assert!(relative < 1e-4, "test-path FDE {fde_px} px against validation {} × 20", summary.best_val);
}

#[test]
fn train_max_step_leaves_gcs_jumps_out_of_training_and_validation_but_not_the_test() {
    let all = TrainConfig {
        dataset: "gcs".into(),
        space: et_train::Space::Euclidean,
        baseline: "sgcn".into(),
        ..TrainConfig::default()
    };
    let limited = TrainConfig { train_max_step: Some(150.0), ..all.clone() };
    let peds = |config: &TrainConfig, split| load_split(config, split, None).expect("gcs loads").num_peds();
    let largest_step = |config: &TrainConfig, split| {
        let data = load_split(config, split, None).expect("gcs loads");
        data.scenes
            .iter()
            .map(|s| {
                let path =
                    ndarray::concatenate(ndarray::Axis(1), &[s.obs.view(), s.fut.view()]).expect("same pedestrians");
                let steps = &path.slice(ndarray::s![.., 1.., ..]) - &path.slice(ndarray::s![.., ..-1, ..]);
                steps
                    .outer_iter()
                    .flat_map(|p| p.outer_iter().map(|d| d[0].hypot(d[1])).collect::<Vec<_>>())
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max)
    };
    for split in [Split::Train, Split::Val] {
        assert!(largest_step(&all, split) > 150.0, "{split:?}: GCS as it is jumps over 150 px per step");
        assert!(largest_step(&limited, split) <= 150.0, "{split:?}: nobody left steps over the limit");
        let (before, after) = (peds(&all, split), peds(&limited, split));
        assert!(
            after < before && after * 100 > before * 99,
            "{split:?}: a few windows' pedestrians go, {before} → {after}"
        );
    }
    assert_eq!(peds(&limited, Split::Test), peds(&all, Split::Test), "the test split keeps every pedestrian");
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(TrainConfig { train_max_step: Some(bad), ..all.clone() }.validated().is_err(), "train_max_step {bad}");
    }
    let agentformer = TrainConfig { baseline: "agentformer".into(), ..limited.clone() };
    let error = agentformer.clone().validated().expect_err("the Euclidean AgentFormer's own loader does not filter");
    assert!(error.to_string().contains("train_max_step"), "{error}");
    TrainConfig { train_max_step: None, ..agentformer }.validated().expect("valid without the limit");
}
