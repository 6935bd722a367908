//! The Euclidean baselines behind one trait (euclidean-baselines.md §0): the original SGCN trains,
//! resumes, tests and predicts with its own recipe (§2.3), Adam is PyTorch's coupled-L2 Adam, and
//! the Euclidean Social-STGCNN is unchanged (its committed cell tests to its recorded metrics).

use std::path::PathBuf;

use et_data::Split;
use et_train::{
    Adam, AdamW, EUCLIDEAN_RECIPES, EuclideanScene, OptimizerKind, RunOptions, Schedule, Space, TrainConfig,
    build_euclidean, euclidean_accumulate, euclidean_recipe, load_split, load_trained, train,
};
use serde_json::Value;
use tch::{Kind, Tensor};

mod common;
use common::{SCENES, check_parameter_bound, finish_repeat_and_resume, history, options, workspace};

fn sgcn(num_epochs: usize) -> TrainConfig {
    TrainConfig {
        num_epochs,
        batch_size: 8,
        seed: 3,
        ..TrainConfig::euclidean("zara1", "sgcn").expect("the Euclidean SGCN exists")
    }
}

#[test]
fn euclidean_sgcn_trains_deterministically_resumes_exactly_and_predicts() {
    let config = sgcn(2);
    let root = tempfile::tempdir().expect("tempdir");
    let (a, b, c) = (root.path().join("a"), root.path().join("b"), root.path().join("c"));

    // One epoch: finite loss and val NLL, the recipe's learning rate, 3 optimizer steps.
    let one = train(&config, &a, &options(Some(1))).expect("one epoch");
    assert!(!one.finished && one.epochs == 1 && one.best_val.is_finite(), "{one:?}");
    let first = history(&a);
    assert_eq!(first.len(), 1);
    assert!(first[0]["train_loss"].as_f64().is_some_and(f64::is_finite), "{first:?}");
    assert!(first[0]["train_terms"]["nll"].as_f64().is_some_and(f64::is_finite), "{first:?}");
    assert!(first[0]["val"].as_f64().is_some_and(f64::is_finite), "{first:?}");
    assert_eq!((first[0]["lr"].as_f64(), first[0]["steps"].as_u64()), (Some(0.01), Some(3)));
    finish_repeat_and_resume(&config, [&a, &b, &c]);

    // The checkpoint tests (seeded sampling: twice the same) and predicts 20 finite futures.
    let trained = load_trained(&a.join("best"), tch::Device::Cpu).expect("loads");
    assert_eq!((trained.config.baseline.as_str(), trained.config.space), ("sgcn", Space::Euclidean));
    let (m1, m2) = (trained.test(Some(5)).expect("tests").mean(), trained.test(Some(5)).expect("tests").mean());
    assert_eq!(m1, m2);
    assert!(m1.ade.is_finite() && m1.fde.is_finite() && m1.ade > 0.0, "{m1:?}");
    assert!(trained.test_own_items(Some(2), 0).expect("tests").is_none(), "SGCN has no test items of its own");
    let test = load_split(&trained.config, Split::Test, Some(3)).expect("test loads");
    for scene in &test.scenes {
        let futures = trained.predict(scene.obs.view()).expect("predicts");
        assert_eq!(futures.shape(), [20, scene.num_peds(), 12, 2]);
        assert!(futures.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn the_sgcn_recipe_is_adam_with_l2_multistep_300_epochs_and_clipping() {
    let recipe = euclidean_recipe("sgcn").expect("sgcn");
    assert_eq!(recipe.optimizer, OptimizerKind::Adam);
    assert_eq!(recipe.schedule, Schedule::MultiStep { milestones: &[50, 100], gamma: 0.5 });
    let config = TrainConfig::euclidean("eth", "sgcn").expect("recipe");
    assert_eq!(
        (config.lr, config.weight_decay, config.num_epochs, config.clip_grad, config.batch_size),
        (0.01, 1e-4, 300, Some(10.0), 128)
    );
    for (epoch, lr) in [(0, 0.01), (49, 0.01), (50, 0.005), (99, 0.005), (100, 0.0025), (299, 0.0025)] {
        assert!((config.lr_at(epoch) - lr).abs() < 1e-15, "epoch {epoch}: {} not {lr}", config.lr_at(epoch));
    }
    // A JSON config that names the model alone is its recipe; the keys it gives override it.
    let text = r#"{"dataset": "zara1", "baseline": "sgcn", "space": "euclidean"}"#;
    let parsed = TrainConfig::from_json(text, "sgcn.json").expect("valid");
    assert_eq!(parsed, TrainConfig::euclidean("zara1", "sgcn").expect("recipe"));
    let text = r#"{"dataset": "zara1", "baseline": "sgcn", "space": "euclidean", "lr": 0.001, "lr_milestones": [3]}"#;
    let tuned = TrainConfig::from_json(text, "tuned.json").expect("valid");
    assert_eq!((tuned.lr, tuned.num_epochs, tuned.lr_milestones.as_deref()), (0.001, 300, Some(&[3][..])));
    assert_eq!((tuned.lr_at(2), tuned.lr_at(3)), (0.001, 0.0005));
    // Written and read back, it is the same config (as every snapshot is).
    for config in [parsed, tuned] {
        let written = serde_json::to_string(&config).expect("serialises");
        assert_eq!(TrainConfig::from_json(&written, "written.json").expect("reads"), config, "{written}");
    }
    let error = TrainConfig::from_json(r#"{"lr_milestones": [100, 50]}"#, "m.json").expect_err("decreasing");
    assert!(error.to_string().contains("lr_milestones"), "{error}");
}

#[test]
fn the_stgcnn_recipe_is_the_one_its_committed_cells_and_configs_use() {
    let recipe = euclidean_recipe("stgcnn").expect("stgcnn");
    assert_eq!((recipe.optimizer, recipe.clip_grad), (OptimizerKind::Sgd, None));
    for scene in ["eth", "hotel", "univ", "zara1", "zara2"] {
        let config = TrainConfig::euclidean(scene, "stgcnn").expect("recipe");
        assert_eq!(config, TrainConfig::euclidean_stgcnn(scene), "{scene}");
        // Serialised exactly as before (no new key): committed cells and configs stay byte-identical.
        let written = serde_json::to_value(&config).expect("serialises");
        assert!(written.get("lr_milestones").is_none(), "{written}");
        let cell = workspace().join(format!("results/cells/stgcnn-euclidean-{scene}-s0/cell.json"));
        let cell: Value = serde_json::from_str(&std::fs::read_to_string(&cell).expect("committed")).expect("json");
        assert_eq!(cell["config"], written, "{scene}");
    }
    // A config that only says "euclidean" is the Social-STGCNN recipe, not the ET defaults.
    let parsed = TrainConfig::from_json(r#"{"dataset": "hotel", "space": "euclidean"}"#, "e.json").expect("valid");
    assert_eq!(parsed, TrainConfig::euclidean_stgcnn("hotel"));
}

#[test]
fn an_unavailable_euclidean_model_is_an_error_listing_the_available_ones() {
    let recipes: Vec<_> = EUCLIDEAN_RECIPES.iter().map(|r| (r.name, r.stage)).collect();
    assert_eq!(
        recipes,
        [
            ("stgcnn", None),
            ("sgcn", None),
            ("pecnet", None),
            ("agentformer", Some("vae")),
            ("agentformer", Some("dlow"))
        ]
    );
    for baseline in ["lbebm", "implicit"] {
        let text = format!(r#"{{"baseline": "{baseline}", "space": "euclidean"}}"#);
        let message = TrainConfig::from_json(&text, "e.json").expect_err("no such model").to_string();
        assert!(
            message.contains("e.json") && message.contains(baseline) && message.contains("stgcnn, sgcn"),
            "{message}"
        );
        assert!(TrainConfig::euclidean("eth", baseline).is_err());
    }
}

/// §0.4: with a 1-based counter b, the scenes at multiples of the batch and the last one close a
/// group (and are not in it); a last scene right after a step closes nothing.
#[test]
fn the_scene_accumulation_steps_where_section_0_4_says() {
    let config = sgcn(1);
    let data = load_split(&config, Split::Train, Some(SCENES)).expect("loads");
    let vars = tch::nn::VarStore::new(tch::Device::Cpu);
    let model = build_euclidean(&config, &vars, None).expect("builds");
    let scenes: Vec<EuclideanScene> =
        data.scenes.iter().map(|s| EuclideanScene::new(s, model.as_ref(), tch::Device::Cpu).expect("scene")).collect();
    assert!(scenes.iter().all(|s| s.graph().is_none() && s.rel_fut().is_some()));
    for (n, batch, expected) in [(20, 8, 3), (17, 8, 2), (16, 8, 2), (9, 8, 1), (8, 8, 1), (20, 128, 1), (1, 8, 0)] {
        let refs: Vec<&EuclideanScene> = scenes[..n].iter().collect();
        let mut groups = Vec::new();
        let (mean, count) = tch::no_grad(|| {
            euclidean_accumulate(model.as_ref(), batch, &refs, false, |g| groups.push(g.double_value(&[])))
        })
        .expect("forwards");
        assert_eq!((count, groups.len()), (expected, expected), "{n} scenes in groups of {batch}");
        if expected > 0 {
            assert!((mean - groups.iter().sum::<f64>() / expected as f64).abs() < 1e-12);
        }
    }
    // Each group is the sum of its 7 (of 8) scene losses divided by 8.
    let refs: Vec<&EuclideanScene> = scenes[..8].iter().collect();
    let (mean, _) = tch::no_grad(|| euclidean_accumulate(model.as_ref(), 8, &refs, false, |_| {})).expect("forwards");
    let single = |s: &EuclideanScene| {
        let params = tch::no_grad(|| model.forward(s, false)).expect("forward");
        et_loss::bivariate_nll(&params, s.rel_fut().expect("future")).double_value(&[])
    };
    let expected = scenes[..7].iter().map(single).sum::<f64>() / 8.0;
    assert!((mean - expected).abs() < 1e-5 * expected.abs().max(1.0), "{mean} vs {expected}");
}

/// A float64 parameter `[1, −2]` under the loss `0.5·θ₀ − 3·θ₁` (gradient `[0.5, −3]`).
fn parameter() -> (Vec<(String, Tensor)>, Tensor) {
    let p = Tensor::from_slice(&[1.0f64, -2.0]).set_requires_grad(true);
    (vec![("w".to_string(), p.shallow_clone())], p)
}

fn backward(p: &Tensor) {
    (p * Tensor::from_slice(&[0.5f64, -3.0])).sum(Kind::Double).backward();
}

fn values(p: &Tensor) -> Vec<f64> {
    p.detach().try_into().expect("f64 values")
}

/// `torch.optim.Adam(lr 0.1, weight_decay 0.5)`, by hand: g = [0.5, −3] + 0.5·θ; step 1 is
/// θ − 0.1·g/(|g| + 1e-8) (bias-corrected moments g and g²), i.e. 1 − 0.1/(1 + 1e-8) and
/// −2 + 0.4·0.1/(4 + 1e-8); steps 2 and 3 follow the moments
/// m = 0.9·m + 0.1·g, v = 0.999·v + 0.001·g², θ −= 0.1/(1 − 0.9ᵗ)·m/(√v/√(1 − 0.999ᵗ) + 1e-8).
#[test]
fn adam_is_pytorchs_adam_with_coupled_l2() {
    let expected = [
        [1.0 - 0.1 / (1.0 + 1e-8), -2.0 + 0.1 * 4.0 / (4.0 + 1e-8)],
        [0.8001664876318763, -1.8000347646785102],
        [0.7006233943434114, -1.7001279875323703],
    ];
    let (params, p) = parameter();
    let mut adam = Adam::new(params, 0.5);
    for (t, expected) in expected.iter().enumerate() {
        et_train::Optimizer::zero_grad(&mut adam);
        backward(&p);
        et_train::Optimizer::step(&mut adam, 0.1);
        for (got, want) in values(&p).iter().zip(expected) {
            assert!((got - want).abs() < 1e-12, "step {}: {got} vs {want}", t + 1);
        }
        // The stored gradient is left as the backward made it (PyTorch adds the decay out of place).
        assert_eq!(values(&p.grad()), [0.5, -3.0]);
    }
    assert_eq!(adam.steps(), 3);

    // Decoupled decay (AdamW) gives other weights after the first step.
    let (params, q) = parameter();
    let mut adamw = AdamW::new(params, 0.5);
    for _ in 0..2 {
        et_train::Optimizer::zero_grad(&mut adamw);
        backward(&q);
        et_train::Optimizer::step(&mut adamw, 0.1);
    }
    assert!((values(&q)[0] - expected[1][0]).abs() > 1e-4, "{:?}", values(&q));

    // Without decay it is AdamW without decay, bit for bit.
    let ((pa, a), (pb, b)) = (parameter(), parameter());
    let (mut adam, mut adamw) = (Adam::new(pa, 0.0), AdamW::new(pb, 0.0));
    for _ in 0..3 {
        let pairs: [(&mut dyn et_train::Optimizer, &Tensor); 2] = [(&mut adam, &a), (&mut adamw, &b)];
        for (optimizer, p) in pairs {
            optimizer.zero_grad();
            backward(p);
            optimizer.step(0.1);
        }
    }
    assert_eq!(values(&a), values(&b));
}

#[test]
fn adams_state_restores_a_run_exactly() {
    use et_train::Optimizer;
    let ((pa, a), (pb, b)) = (parameter(), parameter());
    let mut straight = Adam::new(pa, 0.5);
    let mut first = Adam::new(pb, 0.5);
    for (optimizer, p) in [(&mut straight, &a), (&mut first, &b)] {
        optimizer.zero_grad();
        backward(p);
        optimizer.step(0.1);
    }
    let state: Vec<(String, Tensor)> = first.state().into_iter().map(|(n, t)| (n, t.copy())).collect();
    let names: Vec<&str> = state.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["step", "exp_avg.w", "exp_avg_sq.w"]);
    // A fresh optimizer over the same weights, its state loaded, continues as the uninterrupted one.
    let (pc, c) = parameter();
    tch::no_grad(|| c.detach().copy_(&b));
    let mut resumed = Adam::new(pc, 0.5);
    assert!(resumed.load_state(&state).is_empty());
    assert_eq!(resumed.load_state(&state[1..]), ["step"]);
    assert!(resumed.load_state(&state).is_empty());
    for _ in 0..2 {
        for (optimizer, p) in [(&mut straight, &a), (&mut resumed, &c)] {
            optimizer.zero_grad();
            backward(p);
            optimizer.step(0.1);
        }
    }
    assert_eq!(values(&a), values(&c));
}

/// The committed Euclidean Social-STGCNN cell loads through the trait and tests to the metrics
/// its `cell.json` recorded (the same seeded samples): the refactor changed nothing it computes.
#[test]
fn the_committed_stgcnn_euclidean_zara1_cell_tests_to_its_recorded_metrics() {
    let cell = workspace().join("results/cells/stgcnn-euclidean-zara1-s0");
    let record: Value =
        serde_json::from_str(&std::fs::read_to_string(cell.join("cell.json")).expect("committed")).expect("json");
    let trained = load_trained(&cell.join("run/best"), tch::Device::Cpu).expect("loads");
    assert_eq!((trained.config.baseline.as_str(), trained.config.space), ("stgcnn", Space::Euclidean));
    let metrics = trained.test(None).expect("tests").mean();
    for (name, value) in [("ade", metrics.ade), ("fde", metrics.fde), ("tcc", metrics.tcc), ("col", metrics.col)] {
        let recorded = record[name].as_f64().expect("recorded");
        assert!((value - recorded).abs() <= 1e-6, "{name}: {value} vs recorded {recorded}");
    }
}

/// The first epoch of the committed Euclidean Social-STGCNN zara1 cell, retrained from its
/// recorded config through the trait and the recipe's optimizer, has the recorded learning rate
/// exactly and the recorded training loss and validation NLL to float rounding (same
/// initialisation, shuffle, accumulation and SGD steps). Not bit for bit: MKL picks its GEMM
/// kernels by CPU, and on an AMD EPYC the loss differed from the recording machine's by 1e-8
/// (relative); another seed, shuffle or step count moves it by 1e-3 or more.
#[test]
fn the_committed_stgcnn_euclidean_zara1_cell_retrains_its_first_epoch_to_rounding() {
    let cell = workspace().join("results/cells/stgcnn-euclidean-zara1-s0");
    let read = |path: PathBuf| -> Value {
        serde_json::from_str(&std::fs::read_to_string(&path).expect("committed")).expect("json")
    };
    let config: TrainConfig = serde_json::from_value(read(cell.join("cell.json"))["config"].clone()).expect("config");
    assert_eq!(config, TrainConfig::euclidean("zara1", "stgcnn").expect("recipe"));
    let recorded = read(cell.join("run/latest/state.json"))["history"][0].clone();
    let root = tempfile::tempdir().expect("tempdir");
    let options = RunOptions { stop_after: Some(1), ..RunOptions::default() };
    train(&config, root.path(), &options).expect("one epoch");
    let epoch = history(root.path())[0].clone();
    assert_eq!(epoch["lr"].as_f64(), recorded["lr"].as_f64(), "lr");
    assert!(epoch["lr"].as_f64().is_some());
    for key in ["train_loss", "val"] {
        let (ours, recorded) = (epoch[key].as_f64().expect(key), recorded[key].as_f64().expect(key));
        assert!((ours - recorded).abs() <= 1e-6 * recorded.abs(), "{key}: {ours} vs recorded {recorded}");
    }
}

/// The parameter bound that keeps absurd sizes out holds for the Euclidean SGCN (25,369 values
/// with the original sizes) and for other sizes and windows, and is not far above.
#[test]
fn the_parameter_bound_bounds_the_euclidean_sgcn() {
    let other = et_sgcn::SgcnConfig { attention_dims: 32, heads: 2, gcn_dims: 8, tcn_layers: 3, ..Default::default() };
    check_parameter_bound(
        "sgcn",
        [et_sgcn::SgcnConfig::default(), other].map(et_registry::BackboneConfig::Sgcn),
        25_369,
    );
}
