//! The original PECNet through the generic Euclidean trainer (euclidean-baselines.md §3, NPSN's
//! "†" port): its recipe and batching rule, training that is deterministic and resumes exactly,
//! and the test path with both protocols. A binary of its own: its test passes draw from
//! libtorch's global generator, which the other Euclidean tests also use.

use et_data::Split;
use et_train::{
    EuclideanScene, OptimizerKind, Schedule, Space, TrainConfig, build_euclidean, euclidean_recipe, load_split,
    load_trained, train,
};
use serde_json::Value;

mod common;
use common::{SCENES, check_parameter_bound, finish_repeat_and_resume, history, options, workspace};

fn pecnet(num_epochs: usize) -> TrainConfig {
    // 16 pedestrians per batch, so that the 20 scenes make several steps.
    TrainConfig {
        num_epochs,
        batch_size: 16,
        seed: 3,
        ..TrainConfig::euclidean("zara1", "pecnet").expect("the Euclidean PECNet exists")
    }
}

/// The batching rule of §3.5 (`TrajBatchSampler`), checked on `batches` of a walk `order` over
/// scenes of `sizes`: whole scenes in the walk's order, each exactly once; a batch closes at the
/// first scene that brings it to at least `min_peds`; the last, shorter batch is kept.
fn assert_the_batching_rule(batches: &[Vec<usize>], order: &[usize], sizes: &[usize], min_peds: usize) {
    assert_eq!(batches.concat(), order, "whole scenes, in order, each once");
    let peds = |b: &[usize]| b.iter().map(|&s| sizes[s]).sum::<usize>();
    for (i, batch) in batches.iter().enumerate() {
        let without_last = peds(&batch[..batch.len() - 1]);
        assert!(without_last < min_peds, "batch {i} went on past {min_peds}");
        if i + 1 < batches.len() {
            assert!(peds(batch) >= min_peds, "batch {i} closed at {} < {min_peds}", peds(batch));
        }
    }
}

#[test]
fn the_pecnet_recipe_is_adam_3e_4_constant_650_epochs_on_batches_of_512_pedestrians() {
    let recipe = euclidean_recipe("pecnet").expect("pecnet");
    assert_eq!((recipe.optimizer, recipe.schedule, recipe.clip_grad), (OptimizerKind::Adam, Schedule::Constant, None));
    assert_eq!(recipe.val_metric, "pecnet_ade");
    let config = TrainConfig::euclidean("zara1", "pecnet").expect("recipe");
    assert_eq!(
        (config.lr, config.weight_decay, config.num_epochs, config.clip_grad, config.batch_size),
        (3e-4, 0.0, 650, None, 512)
    );
    assert_eq!((config.space, config.num_samples, config.obs_len, config.pred_len), (Space::Euclidean, 20, 8, 12));
    for epoch in [0, 1, 149, 150, 300, 649] {
        assert_eq!(config.lr_at(epoch), 3e-4, "no schedule (epoch {epoch})");
    }
    let parsed =
        TrainConfig::from_json(r#"{"dataset": "zara1", "baseline": "pecnet", "space": "euclidean"}"#, "p.json")
            .expect("valid");
    assert_eq!(parsed, config);
    let written = serde_json::to_string(&parsed).expect("serialises");
    assert_eq!(TrainConfig::from_json(&written, "written.json").expect("reads"), parsed, "{written}");
    // data_scale 170 on ETH/UCY (NPSN's optimal_ethucy.yaml); on SDD the original's 1.86 for
    // pixels, times the 20 that the models' inputs are divided by (docs/pixels.md).
    assert_eq!(et_train::pecnet_data_scale(&config), 170.0);
    let sdd = TrainConfig::euclidean("sdd", "pecnet").expect("recipe");
    assert!((et_train::pecnet_data_scale(&sdd) - 1.86 * 20.0).abs() < 1e-12);
    let raw = TrainConfig { model_scale: Some(1.0), ..sdd };
    assert!((et_train::pecnet_data_scale(&raw) - 1.86).abs() < 1e-12, "the original's, on raw pixels");

    // One epoch's optimizer steps are the batches of the rule: whole shuffled scenes until ≥ 512
    // pedestrians, the last batch kept.
    let data = load_split(&config, Split::Train, None).expect("zara1 train");
    let vars = tch::nn::VarStore::new(tch::Device::Cpu);
    let model = build_euclidean(&config, &vars, None).expect("builds");
    let scenes: Vec<EuclideanScene> =
        data.scenes.iter().map(|s| EuclideanScene::new(s, model.as_ref(), tch::Device::Cpu).expect("scene")).collect();
    let sizes: Vec<usize> = data.scenes.iter().map(|s| s.num_peds()).collect();
    let (peds, largest) = (sizes.iter().sum::<usize>(), *sizes.iter().max().expect("scenes"));
    let reversed: Vec<usize> = (0..scenes.len()).rev().collect();
    let batches = model.train_batches(&scenes, &reversed, &config);
    assert_the_batching_rule(&batches, &reversed, &sizes, 512);
    // Order-free bounds: every closed batch holds 512 … 512 + largest − 1 pedestrians.
    assert!(batches.len() >= peds.div_ceil(512 + largest - 1) && batches.len() <= peds / 512 + 1, "{}", batches.len());
    println!("zara1 train: {} scenes, {peds} pedestrians → {} steps per epoch", scenes.len(), batches.len());

    // The test forwards take the validation's batches of the test scenes, in order: the pooling's
    // softmax spans its batch, so testing scene by scene would change what the model computes.
    let test = load_split(&config, Split::Test, None).expect("zara1 test");
    let test_sizes: Vec<usize> = test.scenes.iter().map(|s| s.num_peds()).collect();
    let in_order: Vec<usize> = (0..test_sizes.len()).collect();
    assert_the_batching_rule(&model.test_batches(&test_sizes), &in_order, &test_sizes, et_train::PECNET_VAL_PEDS);
    let twice: Vec<usize> = test_sizes.repeat(2);
    let batches = model.test_batches(&twice);
    assert_the_batching_rule(&batches, &(0..twice.len()).collect::<Vec<_>>(), &twice, et_train::PECNET_VAL_PEDS);
    assert_eq!(batches.len(), 2, "{} pedestrians in batches of at least 4096", twice.iter().sum::<usize>());
}

#[test]
fn euclidean_pecnet_trains_deterministically_resumes_exactly_and_tests_by_both_protocols() {
    let config = pecnet(2);
    let root = tempfile::tempdir().expect("tempdir");
    let (a, b, c) = (root.path().join("a"), root.path().join("b"), root.path().join("c"));

    // One epoch: RCL, KLD and ADL logged, their sum the loss; the steps are the batching rule's.
    let one = train(&config, &a, &options(Some(1))).expect("one epoch");
    assert!(!one.finished && one.epochs == 1 && one.best_val.is_finite() && one.best_val > 0.0, "{one:?}");
    let first = history(&a);
    let term = |name: &str| first[0]["train_terms"][name].as_f64().expect(name);
    let loss = first[0]["train_loss"].as_f64().expect("loss");
    // (Summed in float32 by the model, in float64 here.)
    assert!((term("rcl") + term("kld") + term("adl") - loss).abs() <= 1e-6 * loss.abs(), "{first:?}");
    assert!(["rcl", "kld", "adl"].iter().all(|t| term(t) > 0.0), "{first:?}");
    assert_eq!(first[0]["lr"].as_f64(), Some(3e-4));
    let data = load_split(&config, Split::Train, Some(SCENES)).expect("loads");
    let sizes: Vec<usize> = data.scenes.iter().map(|s| s.num_peds()).collect();
    let (peds, largest) = (sizes.iter().sum::<usize>(), *sizes.iter().max().expect("scenes"));
    let steps = first[0]["steps"].as_u64().expect("steps") as usize;
    assert!(steps >= peds.div_ceil(16 + largest - 1) && steps <= peds / 16 + 1 && steps >= 2, "{steps} for {peds}");
    let state: Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("latest/state.json")).expect("state")).expect("json");
    assert_eq!(state["val_metric"], "pecnet_ade");
    finish_repeat_and_resume(&config, [&a, &b, &c]);

    // The checkpoint tests twice the same (seeded z), with 20 futures through 20 destinations
    // and the §3.4 protocol beside them: its FDE is the best-of-20 FDE of those futures, whose
    // endpoints are the destinations.
    let trained = load_trained(&a.join("best"), tch::Device::Cpu).expect("loads");
    assert_eq!((trained.config.baseline.as_str(), trained.config.space), ("pecnet", Space::Euclidean));
    let (m1, m2) = (trained.test(Some(5)).expect("tests").mean(), trained.test(Some(5)).expect("tests").mean());
    assert_eq!(m1, m2);
    assert!(m1.ade.is_finite() && m1.fde.is_finite() && m1.ade > 0.0 && m1.tcc.is_finite(), "{m1:?}");
    for scene in trained.test_predictions(Some(5), 11).expect("predicts") {
        assert_eq!(scene.pred.shape(), [20, scene.fut.shape()[0], 12, 2]);
        let protocol = scene.protocol.as_ref().expect("PECNet has its own protocol");
        let best_of_20 = et_metrics::fde(scene.pred.view(), scene.fut.view()).expect("fde");
        for (own, best) in protocol.fde.iter().zip(&best_of_20) {
            assert!((own - best).abs() < 1e-4, "protocol FDE {own} vs best-of-20 {best}");
        }
        assert_eq!(protocol.ade.len(), best_of_20.len());
        assert!(protocol.ade.iter().all(|v| v.is_finite() && *v > 0.0));
    }
    let test = load_split(&trained.config, Split::Test, Some(3)).expect("test loads");
    for scene in &test.scenes {
        let futures = trained.predict(scene.obs.view()).expect("predicts");
        assert_eq!(futures.shape(), [20, scene.num_peds(), 12, 2]);
        assert!(futures.iter().all(|v| v.is_finite()));
    }
    // The Gaussian baselines have no protocol of their own.
    let stgcnn = load_trained(&workspace().join("results/cells/stgcnn-euclidean-zara1-s0/run/best"), tch::Device::Cpu)
        .expect("the committed cell loads");
    assert!(stgcnn.test_predictions(Some(1), 0).expect("predicts").iter().all(|s| s.protocol.is_none()));
}

/// The parameter bound holds for the Euclidean PECNet (2,099,692 values with the original sizes,
/// §3.6) and for other sizes and windows, and is not far above.
#[test]
fn the_parameter_bound_bounds_the_euclidean_pecnet() {
    let other =
        et_pecnet::PecnetConfig { dec_size: vec![64, 32], predictor_hidden_size: vec![128], ..Default::default() };
    check_parameter_bound(
        "pecnet",
        [et_pecnet::PecnetConfig::default(), other].map(et_registry::BackboneConfig::Pecnet),
        2_099_692,
    );
}
