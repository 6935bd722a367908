//! `"pred_svd": false` (Table 4's "+ Observed trajectory" read as the official config's flag,
//! docs/ablations.md): ET-SGCN observing ET coefficients and predicting each future in its
//! normalised frame coordinate by coordinate. It is refused where it is not built, it trains
//! deterministically and resumes exactly with an identity future basis and zero anchors in its
//! checkpoint, and an overfitted model predicts in world coordinates better than constant velocity.

use et_train::{Anchoring, Space, TrainConfig, load_trained, train};
use serde_json::Value;

#[allow(dead_code)] // `workspace` and `check_parameter_bound` are for the other models' tests.
mod common;
use common::{assert_overfits_better_than_constant_velocity, finish_repeat_and_resume, options};

fn coordinates_sgcn(num_epochs: usize) -> TrainConfig {
    TrainConfig {
        dataset: "zara1".into(),
        baseline: "sgcn".into(),
        anchors: Some(Anchoring::None),
        pred_svd: false,
        num_epochs,
        batch_size: 8,
        seed: 3,
        ..TrainConfig::default()
    }
}

#[test]
fn the_future_in_coordinates_is_refused_where_it_is_not_built() {
    let message = |config: TrainConfig| config.validated().expect_err("not built").to_string();
    let with_anchors = message(TrainConfig { anchors: None, ..coordinates_sgcn(1) });
    assert!(with_anchors.contains("pred_svd false") && with_anchors.contains("anchors kmeans"), "{with_anchors}");
    let stgcnn = message(TrainConfig { baseline: "stgcnn".into(), ..coordinates_sgcn(1) });
    assert!(stgcnn.contains("not stgcnn in ET space"), "{stgcnn}");
    let euclidean = TrainConfig { pred_svd: false, ..TrainConfig::euclidean("zara1", "sgcn").expect("recipe") };
    assert!(message(euclidean).contains("in Euclidean space"));
    let observation = message(TrainConfig { obs_svd: false, ..TrainConfig::default() });
    assert!(observation.contains("obs_svd false"), "{observation}");
}

#[test]
fn it_trains_deterministically_resumes_exactly_and_keeps_an_identity_future_basis() {
    let config = coordinates_sgcn(2).validated().expect("valid");
    let root = tempfile::tempdir().expect("tempdir");
    let (a, b, c) = (root.path().join("a"), root.path().join("b"), root.path().join("c"));
    train(&config, &a, &options(Some(1))).expect("one epoch");
    finish_repeat_and_resume(&config, [&a, &b, &c]);

    let text = std::fs::read_to_string(a.join("best/state.json")).expect("state");
    let record: Value = serde_json::from_str(&text).expect("json");
    for group in ["moving", "static"] {
        let u_pred = record["et_state"][group]["u_pred"].as_array().expect("rows");
        assert_eq!(u_pred.len(), 24, "{group}: 2·T_pred rows");
        for (i, row) in u_pred.iter().enumerate() {
            let row: Vec<f64> = row.as_array().expect("a row").iter().map(|v| v.as_f64().expect("number")).collect();
            let expected: Vec<f64> = (0..24).map(|j| f64::from(u8::from(i == j))).collect();
            assert_eq!(row, expected, "{group}: u_pred row {i} is the identity's");
        }
        let anchors = record["et_state"][group]["anchors"].as_array().expect("rows");
        assert_eq!(anchors.len(), 24);
        assert!(anchors.iter().flat_map(|r| r.as_array().expect("a row")).all(|v| v.as_f64() == Some(0.0)));
        let u_obs = record["et_state"][group]["u_obs"].as_array().expect("rows");
        assert_eq!((u_obs.len(), u_obs[0].as_array().expect("a row").len()), (16, 6), "the input keeps its SVD");
    }
    let trained = load_trained(&a.join("best"), tch::Device::Cpu).expect("loads");
    assert_eq!((trained.config.space, trained.config.pred_svd), (Space::Et, false));
    let metrics = trained.test(Some(5)).expect("tests").mean();
    assert!(metrics.ade.is_finite() && metrics.ade > 0.0, "{metrics:?}");
}

#[test]
fn an_overfitted_model_predicts_in_world_coordinates_better_than_constant_velocity() {
    let config = TrainConfig { lr: 0.003, lr_schd: false, batch_size: 1, ..coordinates_sgcn(200) };
    let losses = assert_overfits_better_than_constant_velocity(&config, 4);
    assert!(losses[losses.len() - 1] < 0.5 * losses[0], "the loss falls: {losses:?}");
}
