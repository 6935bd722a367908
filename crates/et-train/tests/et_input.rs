//! Table 4's "+ Observed trajectory" (`"input": "et"`, docs/ablations.md): the original SGCN's
//! Gaussian output on the ET input. It trains deterministically and resumes exactly through the
//! Euclidean trainer with the ET state fitted as an ET cell's, its scenes' targets are the future
//! displacements in each pedestrian's output frame (normalised, rotated or world), its samples come back to world
//! coordinates (an overfitted model beats constant velocity on its scenes), and the key is
//! refused where it is not built.

use et_anchors::AnchorParams;
use et_data::Split;
use et_model::EtState;
use et_train::{
    EuclideanScene, GaussianOutput, InputSpace, OutputFrame, Space, TrainConfig, build_euclidean, et_state_json,
    load_split, load_trained, train,
};
use serde_json::Value;
use tch::{Device, Kind, Tensor};

#[allow(dead_code)] // `workspace` and `check_parameter_bound` are for the other models' tests.
mod common;
use common::{SCENES, assert_overfits_better_than_constant_velocity, finish_repeat_and_resume, history, options};

fn et_input_sgcn(num_epochs: usize) -> TrainConfig {
    TrainConfig {
        num_epochs,
        batch_size: 8,
        seed: 3,
        input: Some(InputSpace::Et),
        ..TrainConfig::euclidean("zara1", "sgcn").expect("the Euclidean SGCN exists")
    }
}

/// The ET state an ET cell fits on these train and val scenes.
fn fitted_state(config: &TrainConfig, scenes: usize) -> EtState {
    let train = load_split(config, Split::Train, Some(scenes)).expect("train loads");
    let val = load_split(config, Split::Val, Some(scenes)).expect("val loads");
    let (obs, fut) = et_data::stack_splits(&[&train, &val]);
    let anchors = AnchorParams::new(config.num_samples).seed(config.seed);
    EtState::fit(obs.view(), fut.view(), config.k, config.static_dist(), &anchors).expect("fits")
}

#[test]
fn the_et_input_sgcn_trains_deterministically_resumes_exactly_and_keeps_the_et_cells_state() {
    let config = et_input_sgcn(2).validated().expect("valid");
    let root = tempfile::tempdir().expect("tempdir");
    let (a, b, c) = (root.path().join("a"), root.path().join("b"), root.path().join("c"));

    let one = train(&config, &a, &options(Some(1))).expect("one epoch");
    assert!(!one.finished && one.best_val.is_finite(), "{one:?}");
    let first = history(&a);
    assert!(first[0]["train_terms"]["nll"].as_f64().is_some_and(f64::is_finite), "{first:?}");
    assert_eq!(first[0]["steps"].as_u64(), Some(3));
    finish_repeat_and_resume(&config, [&a, &b, &c]);

    let text = std::fs::read_to_string(a.join("best/state.json")).expect("state");
    let record: Value = serde_json::from_str(&text).expect("json");
    assert_eq!(record["val_metric"], "nll");
    assert_eq!(record["et_state"], et_state_json(&fitted_state(&config, SCENES)));

    let trained = load_trained(&a.join("best"), Device::Cpu).expect("loads");
    assert_eq!((trained.config.space, trained.config.input), (Space::Euclidean, Some(InputSpace::Et)));
    let (m1, m2) = (trained.test(Some(5)).expect("tests").mean(), trained.test(Some(5)).expect("tests").mean());
    assert_eq!(m1, m2);
    assert!(m1.ade.is_finite() && m1.ade > 0.0, "{m1:?}");
}

#[test]
fn its_targets_are_the_future_displacements_in_each_pedestrians_output_frame() {
    let data = load_split(&et_input_sgcn(1), Split::Train, Some(6)).expect("loads");
    let baseline = TrainConfig::euclidean("zara1", "sgcn").expect("recipe").validated().expect("valid");
    let baseline_vars = tch::nn::VarStore::new(Device::Cpu);
    let baseline_model = build_euclidean(&baseline, &baseline_vars, None).expect("builds");
    for frame in [None, Some(OutputFrame::Descriptor), Some(OutputFrame::Heading), Some(OutputFrame::World)] {
        let config = TrainConfig { output_frame: frame, ..et_input_sgcn(1) }.validated().expect("valid");
        let state = fitted_state(&config, 6);
        let vars = tch::nn::VarStore::new(Device::Cpu);
        let model = build_euclidean(&config, &vars, Some(state.clone())).expect("builds");
        let mut turned: f64 = 0.0;
        for scene in &data.scenes {
            let converted = EuclideanScene::new(scene, model.as_ref(), Device::Cpu).expect("converts");
            let (n, t) = (scene.num_peds() as i64, config.pred_len as i64);
            let rel = converted.rel_fut().expect("future").to_kind(Kind::Double);
            let world = EuclideanScene::new(scene, baseline_model.as_ref(), Device::Cpu).expect("converts");
            let world_rel = world.rel_fut().expect("future").to_kind(Kind::Double);
            let largest = |a: Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]);
            match frame {
                None | Some(OutputFrame::Descriptor) => {
                    // Accumulated from each frame's origin, the displacements are the normalised future.
                    let observed = state.observe(scene.obs.view()).expect("observes");
                    let expected = et_descriptor::normalize(scene.fut.view(), &observed.params).expect("normalises");
                    let expected = Tensor::from_slice(expected.as_slice().expect("contiguous")).view([n, t, 2]);
                    let error = largest(rel.cumsum(0, Kind::Double).permute([1, 0, 2]), &expected);
                    assert!(error < 1e-4, "largest deviation {error}");
                }
                // A rotation: each step as long as in the world.
                Some(OutputFrame::Heading) => {
                    let norms = |r: &Tensor| r.square().sum_dim_intlist(-1, false, Kind::Double).sqrt();
                    let error = largest(norms(&rel), &norms(&world_rel));
                    assert!(error < 1e-4, "step lengths differ by {error}");
                    turned = turned.max(largest(rel.shallow_clone(), &world_rel));
                }
                // The original's own targets.
                Some(OutputFrame::World) => {
                    let error = largest(rel.shallow_clone(), &world_rel);
                    assert!(error < 1e-5, "largest deviation from the baseline's targets {error}");
                }
            }
            assert_eq!(converted.graph().expect("the ET input").size(), [config.k as i64 + 2, n]);
        }
        // Most of zara1 walks along the world's x axis, but not all of it.
        if frame == Some(OutputFrame::Heading) {
            assert!(turned > 0.1, "no step turned by the heading: {turned}");
        }
    }
}

#[test]
fn the_coefficient_heads_targets_are_each_groups_projection_of_the_future() {
    let config = TrainConfig { gaussian_output: Some(GaussianOutput::Coefficients), ..et_input_sgcn(1) }
        .validated()
        .expect("valid");
    let state = fitted_state(&config, 6);
    let vars = tch::nn::VarStore::new(Device::Cpu);
    let model = build_euclidean(&config, &vars, Some(state.clone())).expect("builds");
    let data = load_split(&config, Split::Train, Some(6)).expect("loads");
    let mut groups_seen = [false; 2];
    for scene in &data.scenes {
        let converted = EuclideanScene::new(scene, model.as_ref(), Device::Cpu).expect("converts");
        let coeffs = converted.future_coeffs().expect("the future's coefficients").to_kind(Kind::Double);
        assert_eq!(coeffs.size(), [config.k as i64, scene.num_peds() as i64]);
        let observed = state.observe(scene.obs.view()).expect("observes");
        for (i, &moving) in observed.moving.iter().enumerate() {
            groups_seen[usize::from(moving)] = true;
            let fut = scene.fut.slice(ndarray::s![i..i + 1, .., ..]);
            let group = state.space.group_of(moving);
            let expected = group.project_future(fut, &observed.params[i..i + 1]).expect("projects");
            for j in 0..config.k {
                let got = coeffs.double_value(&[j as i64, i as i64]);
                assert!(
                    (got - expected[[j, 0]]).abs() < 1e-4,
                    "pedestrian {i}, coefficient {j}: {got} against {}",
                    expected[[j, 0]]
                );
            }
        }
    }
    assert_eq!(groups_seen, [true, true], "both groups' bases are checked");
}

#[test]
fn an_overfitted_et_input_sgcn_predicts_in_world_coordinates_better_than_constant_velocity() {
    overfit_beats_constant_velocity(GaussianOutput::Displacements);
}

#[test]
fn an_overfitted_coefficient_head_predicts_in_world_coordinates_better_than_constant_velocity() {
    overfit_beats_constant_velocity(GaussianOutput::Coefficients);
}

fn overfit_beats_constant_velocity(output: GaussianOutput) {
    // Groups of 2 scenes count their first (§0.4): each of the 4 scenes is fitted in turn. The
    // coefficients' means are tens of normalised units, so that head needs larger steps to reach them.
    let (epochs, lr) = match output {
        GaussianOutput::Displacements => (150, 0.01),
        GaussianOutput::Coefficients => (300, 0.03),
    };
    let config = TrainConfig {
        lr,
        lr_milestones: Some(vec![]),
        batch_size: 2,
        gaussian_output: Some(output),
        ..et_input_sgcn(epochs)
    };
    let nll = assert_overfits_better_than_constant_velocity(&config, 4);
    assert!(nll[nll.len() - 1] < nll[0] - 0.5, "the NLL falls: {} → {}", nll[0], nll[nll.len() - 1]);
}

#[test]
fn the_et_input_is_refused_where_it_is_not_built() {
    let stgcnn =
        TrainConfig { input: Some(InputSpace::Et), ..TrainConfig::euclidean("zara1", "stgcnn").expect("recipe") };
    let message = stgcnn.validated().expect_err("no ET-input STGCNN").to_string();
    assert!(message.contains("Euclidean sgcn only") && message.contains("stgcnn"), "{message}");
    let et_space = TrainConfig { input: Some(InputSpace::Et), baseline: "sgcn".into(), ..TrainConfig::default() };
    let message = et_space.validated().expect_err("ET space has its own input").to_string();
    assert!(message.contains("in ET space"), "{message}");
    let frame_alone = TrainConfig {
        output_frame: Some(OutputFrame::World),
        ..TrainConfig::euclidean("zara1", "sgcn").expect("recipe")
    };
    let message = frame_alone.validated().expect_err("a frame for an output that is not there").to_string();
    assert!(message.contains("output_frame") && message.contains("\"input\": \"et\""), "{message}");
    let head_alone = TrainConfig {
        gaussian_output: Some(GaussianOutput::Coefficients),
        ..TrainConfig::euclidean("zara1", "sgcn").expect("recipe")
    };
    let message = head_alone.validated().expect_err("a head for an input that is not there").to_string();
    assert!(message.contains("gaussian_output") && message.contains("\"input\": \"et\""), "{message}");
    let rotated_coefficients = TrainConfig {
        gaussian_output: Some(GaussianOutput::Coefficients),
        output_frame: Some(OutputFrame::Heading),
        ..et_input_sgcn(1)
    };
    let message = rotated_coefficients.validated().expect_err("coefficients have one frame").to_string();
    assert!(message.contains("descriptor's frame"), "{message}");
    let json = r#"{"dataset": "zara1", "baseline": "sgcn", "space": "euclidean", "input": "coefficients"}"#;
    assert!(TrainConfig::from_json(json, "test.json").is_err());
}
