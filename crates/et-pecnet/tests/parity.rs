//! ET-PECNet against the official code's tensors (`tests/fixtures/parity/pecnet`, README there).

use et_backbone::EtInput;
use et_parity::{Fixture, Report, check_backbone};
use et_pecnet::{EtPecnet, PecnetConfig};
use tch::Device;
use tch::nn::VarStore;

fn fixture() -> Fixture {
    Fixture::load("pecnet").expect("fixture")
}

/// The fixture's batch sizes: 3 scenes of [12, 13, 14] pedestrians, collated.
fn scene_sizes(fixture: &Fixture) -> Vec<i64> {
    Vec::try_from(fixture.io("in.scene_sizes").expect("scene sizes")).expect("int64 sizes")
}

#[test]
fn et_pecnet_matches_the_official_forward_loss_and_gradients() {
    let fixture = fixture();
    let mut vars = VarStore::new(Device::Cpu);
    let backbone = EtPecnet::new(&vars.root(), 6, 20, &PecnetConfig::default());
    // Every official parameter is built, the unused CVAE modules included.
    fixture.load_backbone_weights(&mut vars, &[]).expect("weights map 1:1");
    check_backbone(&fixture, Box::new(backbone), &vars).expect("parity run").assert_passed();
}

#[test]
fn every_sub_module_matches_the_official_hooks() {
    let fixture = fixture();
    let mut vars = VarStore::new(Device::Cpu);
    let backbone = EtPecnet::new(&vars.root(), 6, 20, &PecnetConfig::default());
    fixture.load_backbone_weights(&mut vars, &[]).expect("weights map 1:1");
    let x = fixture.io("hook.X").expect("X").shallow_clone();
    let input = EtInput { x, prepared: Vec::new(), scene_sizes: scene_sizes(&fixture) };
    let (out, trace) = tch::no_grad(|| backbone.forward_traced(&input)).expect("forward");
    let mut report = Report::default();
    report.extend([fixture.compare("hook.post_out", &out).expect("compare")]);
    let trace = trace.iter().map(|(name, tensor)| (format!("hook.{name}"), tensor));
    report.extend(fixture.compare_trace(trace, &["hook.bb.", "hook.pre."]).comparisons);
    report.assert_passed();
}
