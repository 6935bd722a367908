//! The original (Euclidean) SGCN: shapes, size, identities, errors, determinism, initialisation
//! and that it learns one real scene.

use std::time::Instant;

use et_backbone::layers::check_default_init;
use et_data::{Dataset, SequenceConfig, Split, default_data_root};
use et_sgcn::{EuclideanGraph, EuclideanSgcn, SgcnConfig};
use tch::nn::{self, OptimizerConfig, VarStore};
use tch::{Device, Kind, Tensor};

const OPTIONS: (Kind, Device) = (Kind::Float, Device::Cpu);

fn sgcn(vs: &VarStore) -> EuclideanSgcn {
    EuclideanSgcn::new(&vs.root(), 8, 12, &SgcnConfig::default())
}

/// Random displacements with the original loader's first one at 0.
fn rel_obs(n: i64) -> Tensor {
    let rel = Tensor::randn([8, n, 2], OPTIONS) * 0.3;
    let _ = rel.get(0).zero_();
    rel
}

#[test]
fn the_output_is_t_pred_by_n_by_5_for_any_n() {
    tch::manual_seed(0);
    let vs = VarStore::new(Device::Cpu);
    let model = sgcn(&vs);
    for n in [1, 2, 5, 13] {
        let rel = rel_obs(n);
        let eval = model.forward(&rel, false).expect("eval forward");
        assert_eq!(eval.size(), [12, n, 5], "N = {n}");
        assert!(eval.isfinite().all().int64_value(&[]) == 1, "N = {n}: finite");
        let train = model.forward(&rel, true).expect("train forward");
        assert!(train.allclose(&eval, 0.0, 0.0, false), "N = {n}: dropout is 0, so train = eval");
    }
    assert_eq!((model.obs_len(), model.pred_len()), (8, 12));
}

#[test]
fn it_has_the_originals_25369_parameters_all_trained() {
    tch::manual_seed(1);
    let vs = VarStore::new(Device::Cpu);
    let model = sgcn(&vs);
    let vars = vs.variables();
    let count: i64 = vars.values().map(Tensor::numel).map(|n| n as i64).sum();
    assert_eq!(count, 25_369, "euclidean-baselines.md §2.5 (verified on the released checkpoints)");
    let attention: i64 =
        vars.iter().filter(|(name, _)| name.contains("_attention.")).map(|(_, v)| v.numel() as i64).sum();
    assert_eq!(attention, 17_088, "dense attention alone");
    // The original's module names, so that an official state_dict maps 1:1.
    for name in [
        "sparse_weighted_adjacency_matrices.spatial_attention.embedding.weight",
        "sparse_weighted_adjacency_matrices.temporal_attention.embedding.weight",
        "sparse_weighted_adjacency_matrices.spa_fusion.conv.0.weight",
        "sparse_weighted_adjacency_matrices.interaction_mask.temporal_asymmetric_convolutions.6.conv2.bias",
        "stsgcn.temporal_spatial_sparse_gcn.1.embedding.weight",
        "fusion_.weight",
        "tcns.4.0.weight",
        "output.bias",
    ] {
        assert!(vars.contains_key(name), "{name}");
    }
    let shape = |name: &str| vars[name].size();
    assert_eq!(shape("sparse_weighted_adjacency_matrices.spatial_attention.embedding.weight"), [64, 2]);
    assert_eq!(shape("sparse_weighted_adjacency_matrices.temporal_attention.embedding.weight"), [64, 3]);
    assert_eq!(shape("stsgcn.spatial_temporal_sparse_gcn.0.embedding.weight"), [16, 2]);
    assert_eq!(shape("tcns.0.0.weight"), [12, 8, 3, 3]);
    assert_eq!(shape("output.weight"), [5, 16]);

    // Every parameter gets a gradient from the NLL (unlike Social-STGCNN's unused last TXP layer).
    let rel = rel_obs(6);
    let target = Tensor::randn([12, 6, 2], OPTIONS) * 0.3;
    et_loss::bivariate_nll(&model.forward(&rel, true).expect("forward"), &target).backward();
    for (name, var) in &vars {
        let grad = var.grad();
        assert!(grad.defined() && grad.abs().max().double_value(&[]) > 0.0, "{name} gets no gradient");
    }
}

#[test]
fn the_graph_has_a_time_index_and_true_identities() {
    let rel = rel_obs(3);
    let graph = EuclideanGraph::of(&rel);
    assert_eq!(graph.v.size(), [8, 3, 3]);
    for t in 0..8 {
        let time = graph.v.get(t).select(1, 0);
        assert!(time.equal(&Tensor::full([3], (t + 1) as f64, OPTIONS)), "1-based time index at step {t}");
    }
    assert!(graph.v.narrow(2, 1, 2).equal(&rel), "then the displacements");
    assert!(graph.identity_spatial.equal(&Tensor::eye(3, OPTIONS).expand([8, 3, 3], false)), "eye(N) per step");
    // Not the ET bridge's all-ones temporal "identity".
    assert!(graph.identity_temporal.equal(&Tensor::eye(8, OPTIONS).expand([3, 8, 8], false)), "eye(8) per ped");
}

/// Pushes the last asymmetric convolution of both mask paths far negative, so that every sigmoid
/// is below ½ and both interaction masks are exactly 0: the adjacency is then `ZeroSoftmax(A ⊙ I)`.
fn switch_the_masks_off(vs: &VarStore) {
    let vars = vs.variables();
    tch::no_grad(|| {
        for path in ["spatial", "temporal"] {
            let name = format!(
                "sparse_weighted_adjacency_matrices.interaction_mask.{path}_asymmetric_convolutions.6.conv2.bias"
            );
            let _ = vars[&name].shallow_clone().fill_(-1e3);
        }
    });
}

/// `(eᵃ − 1)² / ((eᵃ − 1)² + 1e-5)`: the ZeroSoftmax of a row whose only non-zero entry is `a`.
fn lone_weight(a: f64) -> f64 {
    let e = (a.exp() - 1.0).powi(2);
    e / (e + 1e-5)
}

#[test]
fn without_interaction_masks_each_node_keeps_only_its_own_diagonal() {
    tch::manual_seed(2);
    let vs = VarStore::new(Device::Cpu);
    let model = sgcn(&vs);
    switch_the_masks_off(&vs);

    // A pedestrian alone: its spatial attention is softmax over one entry = 1, so every step and
    // head gets exactly the lone-entry weight of 1 (the identity adds 1 to a zero mask).
    let (spatial, temporal) = model.adjacency(&rel_obs(1)).expect("adjacency");
    assert_eq!(spatial.size(), [8, 4, 1, 1]);
    let expected = lone_weight(1.0);
    let max_err = (spatial - expected).abs().max().double_value(&[]);
    assert!(max_err < 1e-6, "spatial self-weight off by {max_err}");
    // Temporally, eye(8) keeps the diagonal only: off-diagonal entries are exactly 0 (the ET
    // bridge's all-ones "identity" would keep all 64).
    assert_eq!(temporal.size(), [1, 4, 8, 8]);
    assert_diagonal(&temporal, "temporal, N = 1");

    // Several pedestrians: both adjacencies are diagonal, spatially too (eye(N) per step).
    let (spatial, temporal) = model.adjacency(&rel_obs(4)).expect("adjacency");
    assert_eq!((spatial.size(), temporal.size()), (vec![8, 4, 4, 4], vec![4, 4, 8, 8]));
    assert_diagonal(&spatial, "spatial, N = 4");
    assert_diagonal(&temporal, "temporal, N = 4");
}

/// Off-diagonal entries exactly 0, the diagonal the lone-entry weight of a positive attention
/// value (the softmax of an 8- or 4-token row stays well above 0, so the weight is near 1).
fn assert_diagonal(adjacency: &Tensor, what: &str) {
    let l = adjacency.size()[3];
    let eye = Tensor::eye(l, OPTIONS);
    let off = (adjacency * (-&eye + 1.0)).abs().max().double_value(&[]);
    assert_eq!(off, 0.0, "{what}: off-diagonal weight");
    let diagonal = adjacency.diagonal(0, -2, -1);
    assert!(diagonal.min().double_value(&[]) > 0.99, "{what}: diagonal {diagonal}");
    assert!(diagonal.max().double_value(&[]) < 1.0, "{what}: diagonal {diagonal}");
}

#[test]
fn with_the_trained_masks_pedestrians_interact() {
    // The counterpart of the test above: at PyTorch's initialisation the masks keep off-diagonal
    // entries, so the adjacencies are not diagonal and one pedestrian's output depends on others.
    tch::manual_seed(3);
    let vs = VarStore::new(Device::Cpu);
    let model = sgcn(&vs);
    let rel = rel_obs(4);
    let (spatial, temporal) = model.adjacency(&rel).expect("adjacency");
    for (adjacency, what) in [(&spatial, "spatial"), (&temporal, "temporal")] {
        let eye = Tensor::eye(adjacency.size()[3], OPTIONS);
        let off = (adjacency * (-&eye + 1.0)).abs().max().double_value(&[]);
        assert!(off > 0.01, "{what}: off-diagonal weight {off}");
    }
    let moved = rel.copy();
    let _ = moved.get(5).get(3).fill_(2.0);
    let (a, b) = (model.forward(&rel, false).expect("forward"), model.forward(&moved, false).expect("forward"));
    let change = (a.narrow(1, 0, 3) - b.narrow(1, 0, 3)).abs().max().double_value(&[]);
    assert!(change > 1e-4, "the others' predictions change by {change}");
}

#[test]
fn wrong_inputs_are_errors_not_panics() {
    let vs = VarStore::new(Device::Cpu);
    let model = sgcn(&vs);
    for rel in [
        Tensor::zeros([7, 3, 2], OPTIONS),
        Tensor::zeros([12, 3, 2], OPTIONS),
        Tensor::zeros([8, 3, 3], OPTIONS),
        Tensor::zeros([8, 3], OPTIONS),
        Tensor::zeros([1, 8, 3, 2], OPTIONS),
        Tensor::zeros([8, 0, 2], OPTIONS),
        Tensor::zeros([8, 3, 2], (Kind::Double, Device::Cpu)),
    ] {
        let shape = rel.size();
        let err = model.forward(&rel, false).expect_err("a wrong input");
        assert!(matches!(err, et_backbone::Error::Shape { .. }), "{shape:?}: {err}");
        assert!(err.to_string().starts_with("sgcn (Euclidean): rel_obs"), "{shape:?}: {err}");
        assert!(model.adjacency(&rel).is_err(), "{shape:?}");
    }
}

#[test]
fn the_same_seed_gives_the_same_model_and_output() {
    let rel = {
        tch::manual_seed(10);
        rel_obs(5)
    };
    let output = |seed| {
        tch::manual_seed(seed);
        let vs = VarStore::new(Device::Cpu);
        sgcn(&vs).forward(&rel, false).expect("forward")
    };
    assert!(output(4).equal(&output(4)), "same seed, same output");
    assert!(!output(4).allclose(&output(5), 1e-4, 1e-4, false), "another seed, another model");
}

#[test]
fn layers_use_pytorch_default_initialisation() {
    let vs = VarStore::new(Device::Cpu);
    let _model = sgcn(&vs);
    let vars = vs.variables();
    let (mut layers, mut prelus) = (0, 0);
    for (name, weight) in &vars {
        if !name.ends_with(".weight") {
            continue;
        }
        if weight.dim() == 1 {
            assert!(weight.equal(&Tensor::from_slice(&[0.25f32])), "{name}: PReLU slope");
            prelus += 1;
            continue;
        }
        check_default_init(name, weight, vars.get(&name.replace(".weight", ".bias"))).unwrap_or_else(|e| panic!("{e}"));
        layers += 1;
    }
    // 6 attention + 4 GCN + 1 output linears; 28 asymmetric + 1 fusion + 1 branch fusion + 5 TCN
    // convolutions; PReLUs: 14 asymmetric + 1 fusion + 4 GCN + 5 TCN.
    assert_eq!((layers, prelus), (46, 24), "every layer was checked");
}

/// Observed and future displacements of one scene, as the original loader builds them
/// (euclidean-baselines.md §0.1): `(8, N, 2)` with the first 0, and `(12, N, 2)` from the last
/// observed point. Also the last observed positions `(N, 2)`.
fn displacements(scene: &et_data::Scene) -> (Tensor, Tensor, Tensor) {
    let positions = |a: &et_data::ndarray::Array3<f64>| {
        let (n, t, _) = a.dim();
        let values: Vec<f32> = a.iter().map(|&v| v as f32).collect();
        Tensor::from_slice(&values).view([n as i64, t as i64, 2]).permute([1, 0, 2])
    };
    let (obs, fut) = (positions(&scene.obs), positions(&scene.fut));
    let rel_obs =
        Tensor::cat(&[obs.get(0).zeros_like().unsqueeze(0), obs.diff(1, 0, None::<Tensor>, None::<Tensor>)], 0);
    let rel_fut =
        Tensor::cat(&[obs.narrow(0, 7, 1), fut.shallow_clone()], 0).diff(1, 0, None::<Tensor>, None::<Tensor>);
    (rel_obs, rel_fut, obs.get(7))
}

/// One real zara1 validation scene (the first with at least 4 pedestrians).
fn zara1_scene() -> et_data::Scene {
    let data =
        Dataset::Zara1.load(&default_data_root(), Split::Val, &SequenceConfig::default()).expect("zara1 val loads");
    data.scenes.into_iter().find(|s| s.num_peds() >= 4).expect("a scene with 4 pedestrians")
}

#[test]
fn it_overfits_one_real_scene_with_the_originals_optimizer() {
    let scene = zara1_scene();
    let (rel_obs, rel_fut, last_obs) = displacements(&scene);
    let n = scene.num_peds() as i64;
    assert_eq!((rel_obs.size(), rel_fut.size()), (vec![8, n, 2], vec![12, n, 2]));
    assert_eq!(rel_obs.get(0).abs().max().double_value(&[]), 0.0, "the first displacement is 0");

    // One thread: fast beside background jobs, and one reduction order (the spiky run is
    // sensitive to it).
    tch::set_num_threads(1);
    tch::manual_seed(20);
    let vs = VarStore::new(Device::Cpu);
    let model = sgcn(&vs);
    // §2.3: Adam(lr 0.01, weight_decay 1e-4), libtorch's coupled L2; gradient norm clipped at 10.
    let mut optimizer = nn::Adam { wd: 1e-4, ..Default::default() }.build(&vs, 0.01).expect("Adam");
    let nll = || et_loss::bivariate_nll(&model.forward(&rel_obs, true).expect("forward"), &rel_fut);
    let mut losses = Vec::with_capacity(200);
    for _ in 0..200 {
        optimizer.zero_grad();
        let loss = nll();
        losses.push(loss.double_value(&[]));
        loss.backward();
        optimizer.clip_grad_norm(10.0);
        optimizer.step();
    }
    // At lr 0.01, one scene per step, the Gaussians get sharp and single steps spike (by several
    // nats, an element can hit the 46.05 cap for a step), so judge the median of the last 50
    // steps, and the best step.
    let start = losses[0];
    let mut last: Vec<f64> = losses[150..].to_vec();
    last.sort_by(f64::total_cmp);
    let (end, best) = ((last[24] + last[25]) / 2.0, last[0]);
    println!("zara1 val scene, N = {n}: NLL {start:.3} → median {end:.3} over steps 150..200, best {best:.3}");
    assert!(end < start - 3.0 && best < start - 5.0, "NLL {start:.3} → {end:.3} (best {best:.3}): {losses:?}");

    // Its parameters feed the shared bivariate sampler.
    let params = tch::no_grad(|| model.forward(&rel_obs, false)).expect("forward");
    let paths = et_stgcnn::EuclideanStgcnn::sample_paths(&params, &last_obs, 20);
    assert_eq!(paths.size(), [20, n, 12, 2]);
    assert!(paths.isfinite().all().int64_value(&[]) == 1);
}

/// Forward + backward of one N = 10 scene at one thread (the trainer's unit of work); prints the
/// median. `cargo test --release -p et-sgcn --test euclidean -- --ignored --nocapture`.
#[test]
#[ignore = "a timing, not a check; run on a quiet machine"]
fn forward_backward_time_per_scene() {
    tch::set_num_threads(1);
    tch::manual_seed(30);
    let vs = VarStore::new(Device::Cpu);
    let model = sgcn(&vs);
    let (rel, target) = (rel_obs(10), Tensor::randn([12, 10, 2], OPTIONS) * 0.3);
    let mut times: Vec<f64> = (0..60)
        .map(|_| {
            let start = Instant::now();
            et_loss::bivariate_nll(&model.forward(&rel, true).expect("forward"), &target).backward();
            start.elapsed().as_secs_f64()
        })
        .skip(10)
        .collect();
    times.sort_by(f64::total_cmp);
    let eval = {
        let start = Instant::now();
        for _ in 0..50 {
            let _ = tch::no_grad(|| model.forward(&rel, false)).expect("forward");
        }
        start.elapsed().as_secs_f64() / 50.0
    };
    println!(
        "N = 10, 1 thread: forward + backward {:.2} ms (median), eval forward {:.2} ms",
        times[25] * 1e3,
        eval * 1e3
    );
    assert!(times[25] < 1.0, "a scene takes under a second");
}
