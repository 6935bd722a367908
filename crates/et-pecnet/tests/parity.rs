//! ET-PECNet against the official code's tensors (`tests/fixtures/parity/pecnet`, README there).

use et_parity::{Fixture, check_backbone};
use et_pecnet::{EtPecnet, PecnetConfig};
use tch::nn::VarStore;

/// The fixture and the bridge with its official weights: every official parameter is built, the
/// unused CVAE modules included.
fn official() -> (Fixture, VarStore, EtPecnet) {
    let fixture = Fixture::load("pecnet").expect("fixture");
    let (vars, backbone) = fixture
        .official_backbone(|path| EtPecnet::new(path, 6, 20, &PecnetConfig::default()), &[])
        .expect("weights map 1:1");
    (fixture, vars, backbone)
}

#[test]
fn et_pecnet_matches_the_official_forward_loss_and_gradients() {
    let (fixture, vars, backbone) = official();
    check_backbone(&fixture, Box::new(backbone), &vars).expect("parity run").assert_passed();
}

#[test]
fn every_sub_module_matches_the_official_hooks() {
    let (fixture, _vars, backbone) = official();
    // The fixture's batch: 3 scenes of [12, 13, 14] pedestrians, collated.
    let input = fixture.backbone_input(&backbone).expect("input");
    let (out, trace) = tch::no_grad(|| backbone.forward_traced(&input)).expect("forward");
    let report = fixture.compare_forward("hook.post_out", &out, &trace, &["hook.bb.", "hook.pre."]);
    report.expect("compare").assert_passed();
}
