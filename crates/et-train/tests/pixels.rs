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
