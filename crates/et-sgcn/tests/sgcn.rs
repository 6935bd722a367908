//! Shapes, scenes, errors, configuration and initialisation of the ET-SGCN bridge.

use et_backbone::layers::check_default_init;
use et_backbone::{Backbone, EtInput};
use et_sgcn::{EtSgcn, SceneGraph, SgcnConfig};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

fn sgcn(vs: &VarStore) -> EtSgcn {
    EtSgcn::new(&vs.root(), 6, 20, &SgcnConfig::default())
}

fn input(model: &EtSgcn, x: Tensor, scene_sizes: Vec<i64>) -> EtInput {
    EtInput { prepared: model.prepare(&x, &scene_sizes), x, scene_sizes }
}

#[test]
fn et_sgcn_maps_k_plus_2_rows_to_k_by_n_by_s() {
    tch::manual_seed(0);
    let vs = VarStore::new(Device::Cpu);
    let model = sgcn(&vs);
    for n in [1, 7] {
        let batch = input(&model, Tensor::randn([8, n], (Kind::Float, Device::Cpu)), vec![n]);
        assert_eq!(model.forward(&batch, false).expect("eval forward").size(), [6, n, 20]);
        assert_eq!(model.forward(&batch, true).expect("train forward").size(), [6, n, 20]);
    }
}

#[test]
fn train_mode_forward_is_differentiable_and_equal_to_eval_at_zero_dropout() {
    tch::manual_seed(1);
    let vs = VarStore::new(Device::Cpu);
    let model = sgcn(&vs);
    let batch = input(&model, Tensor::randn([8, 4], (Kind::Float, Device::Cpu)), vec![4]);
    let train = model.forward(&batch, true).expect("train forward");
    let eval = model.forward(&batch, false).expect("eval forward");
    assert!(train.allclose(&eval, 0.0, 0.0, false), "dropout is 0 by default");
    train.square().sum(Kind::Float).backward();
    let output_grad = vs.variables()["output.weight"].grad();
    assert!(output_grad.defined() && output_grad.abs().max().double_value(&[]) > 0.0);
}

#[test]
fn a_collated_batch_is_run_scene_by_scene() {
    tch::manual_seed(2);
    let vs = VarStore::new(Device::Cpu);
    let model = sgcn(&vs);
    let sizes = [3, 1, 4];
    let x = Tensor::randn([8, 8], (Kind::Float, Device::Cpu));
    let joint = model.forward(&input(&model, x.shallow_clone(), sizes.to_vec()), false).expect("collated forward");
    assert_eq!(joint.size(), [6, 8, 20]);
    let mut start = 0;
    for size in sizes {
        let alone = model.forward(&input(&model, x.narrow(1, start, size), vec![size]), false).expect("scene forward");
        assert!(joint.narrow(1, start, size).allclose(&alone, 1e-6, 1e-6, false), "scene at {start}");
        start += size;
    }
    // Without the split, the first scene would see the others' pedestrians.
    let unsplit = model.forward(&input(&model, x, vec![8]), false).expect("one-scene forward");
    assert!(!unsplit.narrow(1, 0, 3).allclose(&joint.narrow(1, 0, 3), 1e-6, 1e-6, false));
}

#[test]
fn wrong_inputs_are_errors_not_panics() {
    let vs = VarStore::new(Device::Cpu);
    let model = sgcn(&vs);
    let cases = [
        (Tensor::zeros([7, 3], (Kind::Float, Device::Cpu)), vec![3]),
        (Tensor::zeros([8, 3, 1], (Kind::Float, Device::Cpu)), vec![3]),
        (Tensor::zeros([8], (Kind::Float, Device::Cpu)), vec![8]),
        (Tensor::zeros([8, 3], (Kind::Double, Device::Cpu)), vec![3]),
        (Tensor::zeros([8, 3], (Kind::Float, Device::Cpu)), vec![2]),
        (Tensor::zeros([8, 3], (Kind::Float, Device::Cpu)), vec![3, 0]),
        (Tensor::zeros([8, 0], (Kind::Float, Device::Cpu)), vec![]),
    ];
    for (x, sizes) in cases {
        let shape = x.size();
        let batch = EtInput { x, prepared: Vec::new(), scene_sizes: sizes.clone() };
        let err = model.forward(&batch, false).expect_err("a wrong input");
        assert!(err.to_string().starts_with("sgcn: "), "{shape:?} {sizes:?}: {err}");
    }
    assert!(model.forward_traced(&Tensor::zeros([6, 3], (Kind::Float, Device::Cpu))).is_err());
}

#[test]
fn the_temporal_identity_is_all_ones() {
    let x = Tensor::randn([8, 3], (Kind::Float, Device::Cpu));
    let graph = SceneGraph::of(&x);
    assert_eq!(graph.v.size(), [1, 8, 3, 1]);
    assert!(graph.identity_spatial.squeeze_dim(0).equal(&Tensor::eye(3, (Kind::Float, Device::Cpu))));
    assert!(graph.identity_temporal.equal(&Tensor::ones([3, 1, 1], (Kind::Float, Device::Cpu))));
}

#[test]
fn the_config_defaults_to_the_reference_and_rejects_unknown_fields() {
    let config = SgcnConfig::default();
    assert_eq!(
        (
            config.asymmetric_layers,
            config.attention_dims,
            config.heads,
            config.gcn_dims,
            config.tcn_layers,
            config.dropout
        ),
        (7, 64, 4, 16, 5, 0.0)
    );
    let partial: SgcnConfig = serde_json::from_str(r#"{"heads": 2}"#).expect("partial config");
    assert_eq!(partial, SgcnConfig { heads: 2, ..SgcnConfig::default() });
    assert!(serde_json::from_str::<SgcnConfig>(r#"{"head": 2}"#).is_err());
    assert_eq!(config.validate(), Ok(()));
    for bad in [
        SgcnConfig { heads: 3, ..SgcnConfig::default() },
        SgcnConfig { gcn_dims: 0, ..SgcnConfig::default() },
        SgcnConfig { tcn_layers: 0, ..SgcnConfig::default() },
        SgcnConfig { dropout: 1.0, ..SgcnConfig::default() },
    ] {
        assert!(bad.validate().is_err(), "{bad:?}");
    }
    let vs = VarStore::new(Device::Cpu);
    let small = EtSgcn::new(
        &vs.root(),
        6,
        20,
        &SgcnConfig { attention_dims: 8, heads: 2, asymmetric_layers: 1, tcn_layers: 2, ..partial },
    );
    let x = Tensor::randn([8, 3], (Kind::Float, Device::Cpu));
    assert_eq!(small.forward(&input(&small, x, vec![3]), false).expect("forward").size(), [6, 3, 20]);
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
            // PReLU slopes.
            assert!(weight.equal(&Tensor::from_slice(&[0.25f32])), "{name}");
            prelus += 1;
            continue;
        }
        check_default_init(name, weight, vars.get(&name.replace(".weight", ".bias"))).unwrap_or_else(|e| panic!("{e}"));
        layers += 1;
    }
    // 6 attention + 4 GCN + 1 output linears; 28 asymmetric + 2 fusion + 5 TCN convolutions.
    assert_eq!((layers, prelus), (46, 24), "every layer was checked");
}
