//! Shapes, independence of pedestrians, errors and initialisation of the ET-LB-EBM bridge.

use et_backbone::layers::check_default_init;
use et_backbone::{Backbone, EtInput};
use et_lbebm::{EtLbebm, LbebmConfig};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

const K: i64 = 6;
const S: i64 = 20;

fn model(vs: &VarStore) -> EtLbebm {
    EtLbebm::new(&vs.root(), K, S, &LbebmConfig::default())
}

fn input(x: Tensor, scene_sizes: Vec<i64>) -> EtInput {
    EtInput { x, prepared: Vec::new(), scene_sizes }
}

#[test]
fn maps_k_plus_2_rows_to_k_by_n_by_s_for_one_and_several_pedestrians() {
    let vs = VarStore::new(Device::Cpu);
    let lbebm = model(&vs);
    assert_eq!(lbebm.name(), "lbebm");
    for n in [1, 7] {
        let x = Tensor::randn([K + 2, n], (Kind::Float, Device::Cpu));
        for train in [false, true] {
            let f = lbebm.forward(&input(x.shallow_clone(), vec![n]), train).expect("forward");
            assert_eq!(f.size(), [K, n, S]);
            assert_eq!(f.isfinite().all().int64_value(&[]), 1);
        }
    }
}

#[test]
fn training_forward_back_propagates_into_the_used_modules_only() {
    let vs = VarStore::new(Device::Cpu);
    let lbebm = model(&vs);
    let x = Tensor::randn([K + 2, 9], (Kind::Float, Device::Cpu));
    let f = lbebm.forward(&input(x, vec![4, 5]), true).expect("forward");
    f.square().sum(Kind::Float).backward();
    for (name, var) in vs.variables() {
        let used = ["encoder_past.", "encoder_dest.", "predictor."].iter().any(|p| name.starts_with(p));
        assert_eq!(var.grad().defined(), used, "{name}");
    }
}

#[test]
fn pedestrians_of_a_collated_batch_do_not_interact() {
    let vs = VarStore::new(Device::Cpu);
    let lbebm = model(&vs);
    let sizes = [3i64, 1, 4];
    let x = Tensor::randn([K + 2, 8], (Kind::Float, Device::Cpu));
    let together = lbebm.forward(&input(x.shallow_clone(), sizes.to_vec()), false).expect("collated");
    for ped in 0..8 {
        let alone = lbebm.forward(&input(x.narrow(1, ped, 1), vec![1]), false).expect("one pedestrian");
        assert!(together.narrow(1, ped, 1).allclose(&alone, 1e-5, 1e-5, false), "pedestrian {ped}");
    }
}

#[test]
fn a_wrong_input_shape_is_an_error_not_a_panic() {
    let vs = VarStore::new(Device::Cpu);
    let lbebm = model(&vs);
    let wrong_rows = Tensor::zeros([K, 4], (Kind::Float, Device::Cpu));
    assert!(lbebm.forward(&input(wrong_rows, vec![4]), false).is_err());
    let flat = Tensor::zeros([(K + 2) * 4], (Kind::Float, Device::Cpu));
    assert!(lbebm.forward(&input(flat, vec![4]), false).is_err());
}

#[test]
fn the_config_defaults_to_the_reference_and_rejects_unknown_keys() {
    let vs = VarStore::new(Device::Cpu);
    let _lbebm = model(&vs);
    let parameters: i64 = vs.variables().values().map(Tensor::numel).map(|n| n as i64).sum();
    assert_eq!(parameters, 2_339_107, "the official model's parameter count");
    let partial: LbebmConfig = serde_json::from_str(r#"{"fdim": 8}"#).expect("a partial config");
    assert_eq!(partial, LbebmConfig { fdim: 8, ..LbebmConfig::default() });
    assert!(serde_json::from_str::<LbebmConfig>(r#"{"sub_goal_indexes": [11]}"#).is_err());
}

#[test]
fn linear_layers_use_pytorch_default_initialisation() {
    let vs = VarStore::new(Device::Cpu);
    let _lbebm = model(&vs);
    let vars = vs.variables();
    let mut checked = 0;
    for (name, weight) in &vars {
        let Some(layer) = name.strip_suffix(".weight") else { continue };
        check_default_init(name, weight, Some(&vars[&format!("{layer}.bias")])).unwrap_or_else(|e| panic!("{e}"));
        checked += 1;
    }
    assert_eq!(checked, 32, "every Linear was checked");
}
