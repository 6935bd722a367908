//! ET-LB-EBM against the official code's tensors (`tests/fixtures/parity/lbebm`, README there).

use et_backbone::EtInput;
use et_lbebm::{EtLbebm, LbebmConfig};
use et_parity::{Fixture, check_backbone};
use tch::Device;
use tch::nn::VarStore;

fn fixture() -> Fixture {
    Fixture::load("lbebm").expect("fixture")
}

/// The fixture's batch sizes: 3 scenes of [12, 13, 14] pedestrians, collated.
fn scene_sizes(fixture: &Fixture) -> Vec<i64> {
    Vec::try_from(fixture.io("in.scene_sizes").expect("scene sizes")).expect("int64 sizes")
}

#[test]
fn et_lbebm_matches_the_official_forward_loss_and_gradients() {
    let fixture = fixture();
    let mut vars = VarStore::new(Device::Cpu);
    let backbone = EtLbebm::new(&vars.root(), 6, 20, &LbebmConfig::default());
    // Every official parameter is built, the unused pooling, CVAE and EBM modules included.
    fixture.load_backbone_weights(&mut vars, &[]).expect("weights map 1:1");
    check_backbone(&fixture, Box::new(backbone), &vars).expect("parity run").assert_passed();
}

#[test]
fn every_sub_module_matches_the_official_hooks() {
    let fixture = fixture();
    let mut vars = VarStore::new(Device::Cpu);
    let backbone = EtLbebm::new(&vars.root(), 6, 20, &LbebmConfig::default());
    fixture.load_backbone_weights(&mut vars, &[]).expect("weights map 1:1");
    let x = fixture.io("hook.X").expect("X").shallow_clone();
    let input = EtInput { x, prepared: Vec::new(), scene_sizes: scene_sizes(&fixture) };
    let (out, trace) = tch::no_grad(|| backbone.forward_traced(&input)).expect("forward");
    let mut comparisons = vec![fixture.compare("hook.post_out", &out).expect("compare")];
    for (name, tensor) in &trace {
        comparisons.push(fixture.compare(&format!("hook.{name}"), tensor).expect("a fixture tensor of that name"));
    }
    // Every backbone hook of the fixture is covered by the trace.
    for name in fixture.io_names().filter(|n| n.starts_with("hook.bb.") || n.starts_with("hook.pre.")) {
        assert!(trace.iter().any(|(ours, _)| format!("hook.{ours}") == name), "{name} is not traced");
    }
    let failed: Vec<String> = comparisons.iter().filter(|c| !c.passed()).map(ToString::to_string).collect();
    for c in &comparisons {
        println!("{c}");
    }
    assert!(failed.is_empty(), "intermediates differ:\n{}", failed.join("\n"));
}
