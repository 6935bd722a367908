//! Shapes, the scene mask, errors and initialisation of the ET-PECNet bridge.

use et_backbone::layers::check_default_init;
use et_backbone::{Backbone, EtInput};
use et_pecnet::{EtPecnet, PecnetConfig};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

const K: i64 = 6;
const S: i64 = 20;

fn model(vs: &VarStore) -> EtPecnet {
    EtPecnet::new(&vs.root(), K, S, &PecnetConfig::default())
}

fn input(x: Tensor, scene_sizes: Vec<i64>) -> EtInput {
    EtInput { x, prepared: Vec::new(), scene_sizes }
}

#[test]
fn maps_k_plus_2_rows_to_k_by_n_by_s_for_one_and_several_pedestrians() {
    let vs = VarStore::new(Device::Cpu);
    let pecnet = model(&vs);
    assert_eq!(pecnet.name(), "pecnet");
    for n in [1, 7] {
        let x = Tensor::randn([K + 2, n], (Kind::Float, Device::Cpu));
        for train in [false, true] {
            let f = pecnet.forward(&input(x.shallow_clone(), vec![n]), train).expect("forward");
            assert_eq!(f.size(), [K, n, S]);
            assert_eq!(f.isfinite().all().int64_value(&[]), 1);
        }
    }
}

#[test]
fn training_forward_back_propagates_into_the_used_modules_only() {
    let vs = VarStore::new(Device::Cpu);
    let pecnet = model(&vs);
    let x = Tensor::randn([K + 2, 9], (Kind::Float, Device::Cpu));
    let f = pecnet.forward(&input(x, vec![4, 5]), true).expect("forward");
    f.square().sum(Kind::Float).backward();
    for (name, var) in vs.variables() {
        let unused = name.starts_with("encoder_latent.") || name.starts_with("decoder.");
        assert_eq!(!var.grad().defined(), unused, "{name}");
    }
}

#[test]
fn pooling_stays_within_each_scene_of_a_collated_batch() {
    let vs = VarStore::new(Device::Cpu);
    let pecnet = model(&vs);
    let sizes = [3i64, 1, 4];
    let x = Tensor::randn([K + 2, 8], (Kind::Float, Device::Cpu));
    let together = pecnet.forward(&input(x.shallow_clone(), sizes.to_vec()), false).expect("collated");
    let mut start = 0;
    for &n in &sizes {
        let alone = pecnet.forward(&input(x.narrow(1, start, n), vec![n]), false).expect("one scene");
        let part = together.narrow(1, start, n);
        assert!(part.allclose(&alone, 1e-5, 1e-5, false), "scene at {start} sees other scenes");
        start += n;
    }
    // Without the mask (one scene of all 8) the pedestrians do interact.
    let mixed = pecnet.forward(&input(x, vec![8]), false).expect("one scene of 8");
    assert!(!mixed.allclose(&together, 1e-5, 1e-5, false), "pooling has no effect");
}

#[test]
fn a_wrong_input_shape_is_an_error_not_a_panic() {
    let vs = VarStore::new(Device::Cpu);
    let pecnet = model(&vs);
    let wrong_rows = Tensor::zeros([K, 4], (Kind::Float, Device::Cpu));
    assert!(pecnet.forward(&input(wrong_rows, vec![4]), false).is_err());
    let flat = Tensor::zeros([(K + 2) * 4], (Kind::Float, Device::Cpu));
    assert!(pecnet.forward(&input(flat, vec![4]), false).is_err());
    let x = Tensor::zeros([K + 2, 4], (Kind::Float, Device::Cpu));
    assert!(pecnet.forward(&input(x.shallow_clone(), vec![2, 3]), false).is_err(), "sizes that do not sum to N");
    assert!(pecnet.forward(&input(x, vec![5, -1]), false).is_err(), "a negative scene size");
}

#[test]
fn the_config_defaults_to_the_reference_and_rejects_unknown_keys() {
    let config = PecnetConfig::default();
    assert_eq!((config.fdim, config.zdim, config.non_local_dim, config.nonlocal_pools), (16, 16, 128, 3));
    let vs = VarStore::new(Device::Cpu);
    let _pecnet = model(&vs);
    let parameters: i64 = vs.variables().values().map(Tensor::numel).map(|n| n as i64).sum();
    assert_eq!(parameters, 2_119_758, "the official model's parameter count");
    let partial: PecnetConfig = serde_json::from_str(r#"{"nonlocal_pools": 1}"#).expect("a partial config");
    assert_eq!(partial, PecnetConfig { nonlocal_pools: 1, ..PecnetConfig::default() });
    assert!(serde_json::from_str::<PecnetConfig>(r#"{"sigma": 1.3}"#).is_err(), "sigma plays no part here");
}

#[test]
fn linear_layers_use_pytorch_default_initialisation() {
    let vs = VarStore::new(Device::Cpu);
    let _pecnet = model(&vs);
    let vars = vs.variables();
    let mut checked = 0;
    for (name, weight) in &vars {
        let Some(layer) = name.strip_suffix(".weight") else { continue };
        check_default_init(name, weight, Some(&vars[&format!("{layer}.bias")])).unwrap_or_else(|e| panic!("{e}"));
        checked += 1;
    }
    assert_eq!(checked, 29, "every Linear was checked");
}
