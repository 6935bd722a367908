//! ET-LB-EBM against the official code's tensors (`tests/fixtures/parity/lbebm`, README there).

use et_lbebm::{EtLbebm, LbebmConfig};
use et_parity::{Fixture, check_backbone};
use tch::nn::VarStore;

/// The fixture and the bridge with its official weights: every official parameter is built, the
/// unused pooling, CVAE and EBM modules included.
fn official() -> (Fixture, VarStore, EtLbebm) {
    let fixture = Fixture::load("lbebm").expect("fixture");
    let (vars, backbone) = fixture
        .official_backbone(|path| EtLbebm::new(path, 6, 20, &LbebmConfig::default()), &[])
        .expect("weights map 1:1");
    (fixture, vars, backbone)
}

#[test]
fn et_lbebm_matches_the_official_forward_loss_and_gradients() {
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
