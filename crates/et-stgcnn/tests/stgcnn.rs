//! The normalised Laplacian on hand-computed graphs, and shapes throughout.

use et_backbone::layers::check_default_init;
use et_backbone::{Backbone, EtInput};
use et_stgcnn::{EtStgcnn, EuclideanStgcnn, normalized_laplacian};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

#[test]
fn laplacian_of_two_nodes_two_apart() {
    // a_12 = 1/2; Â = [[1, ½], [½, 1]]; D = 1.5; L = I − Â / 1.5 = [[⅓, −⅓], [−⅓, ⅓]].
    let f = Tensor::from_slice(&[0.0f32, 2.0]).view([1, 2, 1]);
    let l = normalized_laplacian(&f);
    let expected = Tensor::from_slice(&[1.0f32 / 3.0, -1.0 / 3.0, -1.0 / 3.0, 1.0 / 3.0]).view([1, 2, 2]);
    assert!(l.allclose(&expected, 1e-6, 1e-6, false), "{l}");
}

#[test]
fn identical_features_give_an_empty_graph() {
    // Everybody at the same value (e.g. the first displacement, always 0): Â = I, L = 0.
    let f = Tensor::zeros([2, 4, 2], (Kind::Float, Device::Cpu));
    assert_eq!(normalized_laplacian(&f).abs().sum(Kind::Float).double_value(&[]), 0.0);
}

#[test]
fn laplacian_uses_vector_distances() {
    // Displacements (0,0) and (3,4): distance 5, a = 0.2, d = 1.2.
    let f = Tensor::from_slice(&[0.0f32, 0.0, 3.0, 4.0]).view([1, 2, 2]);
    let l = normalized_laplacian(&f);
    assert!((l.double_value(&[0, 0, 1]) + 0.2 / 1.2).abs() < 1e-6);
    assert!((l.double_value(&[0, 1, 1]) - (1.0 - 1.0 / 1.2)).abs() < 1e-6);
}

#[test]
fn et_stgcnn_maps_k_plus_2_rows_to_k_by_n_by_s() {
    let vs = VarStore::new(Device::Cpu);
    let model = EtStgcnn::new(&vs.root(), 6, 20, &Default::default());
    let x = Tensor::randn([8, 5], (Kind::Float, Device::Cpu));
    let input = EtInput { prepared: model.prepare(&x, &[5]), x, scene_sizes: vec![5] };
    assert_eq!(input.prepared[0].size(), [8, 5, 5]);
    assert_eq!(model.forward(&input, true).expect("forward").size(), [6, 5, 20]);
    assert_eq!(model.forward(&input, false).expect("forward").size(), [6, 5, 20]);
}

#[test]
fn euclidean_stgcnn_outputs_gaussians_and_samples_paths() {
    let vs = VarStore::new(Device::Cpu);
    let model = EuclideanStgcnn::new(&vs.root(), 8, 12);
    let rel = Tensor::randn([8, 3, 2], (Kind::Float, Device::Cpu));
    let a = EuclideanStgcnn::adjacency(&rel);
    let params = model.forward(&rel, &a, false);
    assert_eq!(params.size(), [12, 3, 5]);
    let last = Tensor::ones([3, 2], (Kind::Float, Device::Cpu));
    let paths = EuclideanStgcnn::sample_paths(&params, &last, 20);
    assert_eq!(paths.size(), [20, 3, 12, 2]);
}

#[test]
fn a_scene_of_one_pedestrian_is_forecast_too() {
    // SDD's test windows of one pedestrian (`cargo xtask study sdd-tracks`): the reinterpreting
    // views of the network met strides they could not view.
    let vs = VarStore::new(Device::Cpu);
    let model = EuclideanStgcnn::new(&vs.root(), 8, 12);
    let rel = Tensor::randn([8, 1, 2], (Kind::Float, Device::Cpu));
    let params = model.forward(&rel, &EuclideanStgcnn::adjacency(&rel), false);
    assert_eq!(params.size(), [12, 1, 5]);
}

#[test]
fn convolutions_use_pytorch_default_initialisation() {
    let vs = VarStore::new(Device::Cpu);
    let _model = EuclideanStgcnn::new(&vs.root(), 8, 12);
    let vars = vs.variables();
    let mut checked = 0;
    for (name, weight) in &vars {
        if !name.ends_with(".weight") || weight.dim() != 4 {
            continue;
        }
        check_default_init(name, weight, Some(&vars[&name.replace(".weight", ".bias")]))
            .unwrap_or_else(|e| panic!("{e}"));
        checked += 1;
    }
    assert_eq!(checked, 8, "every convolution was checked");
}
