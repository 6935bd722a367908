//! Zones, shapes, errors and initialisation of the ET bridge.

use et_backbone::layers::check_default_init;
use et_backbone::{Backbone, EtInput};
use et_implicit::{EtImplicit, ImplicitConfig};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

fn bridge() -> (VarStore, EtImplicit) {
    let vs = VarStore::new(Device::Cpu);
    let model = EtImplicit::new(&vs.root(), 6, 20, &ImplicitConfig::default());
    (vs, model)
}

fn input(x: Tensor, scene_sizes: Vec<i64>) -> EtInput {
    EtInput { prepared: Vec::new(), x, scene_sizes }
}

/// Sets both stream weights of every cell, so that the output is not identically 0.
fn set_stream_weights(vs: &VarStore, global: f64, local: f64) {
    for (name, var) in vs.variables() {
        if name.ends_with(".global_w") {
            let _ = tch::no_grad(|| var.shallow_clone().fill_(global));
        } else if name.ends_with(".local_w") {
            let _ = tch::no_grad(|| var.shallow_clone().fill_(local));
        }
    }
}

/// `X` whose first row is `first` and whose other rows are random.
fn x_with_first_row(first: &[f32]) -> Tensor {
    let x = Tensor::randn([8, first.len() as i64], (Kind::Float, Device::Cpu));
    x.get(0).copy_(&Tensor::from_slice(first));
    x
}

#[test]
fn zones_follow_bucketize_right_on_the_absolute_first_coefficient() {
    let (_vs, model) = bridge();
    // Edges are closed on the left; the sign does not matter; only row 0 decides.
    let first = [0.0f32, 0.005, -0.01, 0.01, 0.0999, 0.1, -1.1999, 1.2, -7.0];
    let x = x_with_first_row(&first);
    let zones: Vec<i64> = Vec::try_from(model.zones(&x)).expect("zones");
    assert_eq!(zones, [0, 0, 1, 1, 1, 2, 2, 3, 3]);
    let bins = Tensor::from_slice(&[0.0f32, 0.01, 0.1, 1.2]);
    let torch: Vec<i64> = Vec::try_from(x.get(0).abs().bucketize(&bins, false, true) - 1).expect("zones");
    assert_eq!(zones, torch, "same as torch.bucketize(right=True) - 1");
}

#[test]
fn et_implicit_maps_k_plus_2_rows_to_k_by_n_by_s() {
    let (vs, model) = bridge();
    set_stream_weights(&vs, 0.5, 0.5);
    for n in [1, 7] {
        let x = Tensor::randn([8, n], (Kind::Float, Device::Cpu));
        let input = input(x, vec![n]);
        assert_eq!(model.forward(&input, false).expect("forward").size(), [6, n, 20]);
        assert_eq!(model.forward(&input, true).expect("train forward").size(), [6, n, 20]);
    }
}

#[test]
fn the_untrained_bridge_predicts_the_anchors() {
    let (_vs, model) = bridge();
    let x = x_with_first_row(&[0.001, 0.05, 0.5, 5.0, 9.0]);
    let f = model.forward(&input(x, vec![5]), true).expect("forward");
    assert_eq!(f.abs().max().double_value(&[]), 0.0);
}

#[test]
fn a_collated_batch_runs_and_keeps_pedestrian_order() {
    // The bridge does not use the scene mask (Implicit trains one scene per batch): a collated
    // batch is one row of pedestrians, zones interleaved, each result back in its own column.
    let (vs, model) = bridge();
    set_stream_weights(&vs, 0.0, 1.0); // the local stream sees each pedestrian alone
    let x = x_with_first_row(&[5.0, 0.05, 3.0, 0.5, 0.001, 2.0]);
    let f = model.forward(&input(x.shallow_clone(), vec![2, 3, 1]), false).expect("forward");
    assert_eq!(f.size(), [6, 6, 20]);
    for ped in 0..6 {
        let alone = model.forward(&input(x.narrow(1, ped, 1), vec![1]), false).expect("forward");
        assert!(f.narrow(1, ped, 1).allclose(&alone, 1e-6, 1e-6, false), "pedestrian {ped}");
    }
}

#[test]
fn the_global_stream_mixes_neighbouring_pedestrians_of_a_zone() {
    let (vs, model) = bridge();
    set_stream_weights(&vs, 1.0, 0.0);
    let x = x_with_first_row(&[5.0, 3.0, 2.0]);
    let together = model.forward(&input(x.shallow_clone(), vec![3]), false).expect("forward");
    let alone = model.forward(&input(x.narrow(1, 1, 1), vec![1]), false).expect("forward");
    assert!(!together.narrow(1, 1, 1).allclose(&alone, 1e-6, 1e-6, false));
}

#[test]
fn cells_of_empty_zones_do_not_run() {
    let (vs, model) = bridge();
    set_stream_weights(&vs, 0.5, 0.5);
    let x = x_with_first_row(&[5.0, 0.5, 3.0]); // zones 3, 2, 3
    let f = model.forward(&input(x, vec![3]), true).expect("forward");
    f.sum(Kind::Float).backward();
    for (name, var) in vs.variables() {
        let used = name.starts_with("implicit_cells.2.") || name.starts_with("implicit_cells.3.");
        let has_grad = var.grad().defined() && var.grad().abs().max().double_value(&[]) > 0.0;
        if name.ends_with("noise_w") {
            assert!(!has_grad, "{name}: the noise is zero");
        } else {
            assert_eq!(has_grad, used, "{name}");
        }
    }
}

#[test]
fn a_wrong_input_shape_is_an_error() {
    let (_vs, model) = bridge();
    for x in [Tensor::zeros([7, 4], (Kind::Float, Device::Cpu)), Tensor::zeros([8], (Kind::Float, Device::Cpu))] {
        let err = model.forward(&input(x, vec![4]), false).expect_err("wrong shape");
        assert!(matches!(err, et_backbone::Error::Shape { .. }), "{err}");
    }
}

#[test]
fn every_official_parameter_is_built_with_its_initialisation() {
    let (vs, model) = bridge();
    assert_eq!(model.name(), "implicit");
    let vars = vs.variables();
    assert_eq!(vars.len(), 4 * 19, "19 tensors per cell, 4 cells");
    for z in 0..4 {
        for scalar in ["noise_w", "global_w", "local_w"] {
            let var = &vars[&format!("implicit_cells.{z}.{scalar}")];
            assert_eq!(var.size(), [1]);
            assert_eq!(var.double_value(&[0]), 0.0, "{scalar} starts at 0");
        }
    }
}

#[test]
fn convolutions_use_pytorch_default_initialisation() {
    let (vs, _model) = bridge();
    let vars = vs.variables();
    let mut checked = 0;
    for (name, weight) in &vars {
        if !name.ends_with(".weight") {
            continue;
        }
        check_default_init(name, weight, Some(&vars[&name.replace(".weight", ".bias")]))
            .unwrap_or_else(|e| panic!("{e}"));
        checked += 1;
    }
    assert_eq!(checked, 4 * 8, "8 convolutions per cell");
}

#[test]
fn the_config_defaults_to_the_reference_bins() {
    let config: ImplicitConfig = serde_json::from_str("{}").expect("empty config");
    assert_eq!(config, ImplicitConfig::default());
    assert_eq!(config.bins, [0.0, 0.01, 0.1, 1.2]);
    assert!(serde_json::from_str::<ImplicitConfig>(r#"{"bin": []}"#).is_err(), "unknown fields are rejected");
}
