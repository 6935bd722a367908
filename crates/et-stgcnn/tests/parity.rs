//! ET-STGCNN against the official code's tensors (`tests/fixtures/parity/stgcnn`, README there).

use et_parity::{Fixture, check_backbone};
use et_stgcnn::EtStgcnn;
use tch::nn::VarStore;

/// The bridge with the official weights. The official model builds a fifth TXP layer that its
/// loop never calls (reference §3.2), which the port leaves out.
fn official_stgcnn(fixture: &Fixture) -> (VarStore, EtStgcnn) {
    fixture
        .official_backbone(|path| EtStgcnn::new(path, 6, 20, &Default::default()), &["tpcnns.4", "prelus.4"])
        .expect("weights map 1:1")
}

#[test]
fn et_stgcnn_matches_the_official_forward_loss_and_gradients() {
    let fixture = Fixture::load("stgcnn").expect("fixture");
    let (vars, backbone) = official_stgcnn(&fixture);
    check_backbone(&fixture, Box::new(backbone), &vars).expect("parity run").assert_passed();
}

#[test]
fn the_bridge_graph_is_the_official_laplacian() {
    let fixture = Fixture::load("stgcnn").expect("fixture");
    let (_vars, backbone) = official_stgcnn(&fixture);
    let input = fixture.backbone_input(&backbone).expect("input");
    let comparison = fixture.compare("hook.pre.a", &input.prepared[0]).expect("compare");
    assert!(comparison.passed(), "{comparison}");
}

#[test]
fn a_port_that_differs_slightly_fails_parity() {
    let fixture = Fixture::load("stgcnn").expect("fixture");
    let (vars, backbone) = official_stgcnn(&fixture);
    // One output bias off by 1e-3: far below what training notices, far above the tolerance.
    let bias = &vars.variables()["tpcnn_ouput.bias"];
    tch::no_grad(|| {
        let _ = bias.shallow_clone().g_add_scalar_(1e-3);
    });
    let report = check_backbone(&fixture, Box::new(backbone), &vars).expect("parity run");
    assert!(!report.passed(), "a perturbed port passed:\n{report}");
    let failed: Vec<&str> = report.comparisons.iter().filter(|c| !c.passed()).map(|c| c.name.as_str()).collect();
    assert!(failed.contains(&"hook.post_out") && failed.contains(&"out.recon_traj"), "{failed:?}");
}

#[test]
fn weights_that_do_not_map_one_to_one_are_refused() {
    let fixture = Fixture::load("stgcnn").expect("fixture");
    let built = fixture.official_backbone(|path| EtStgcnn::new(path, 6, 20, &Default::default()), &[]);
    let error = built.expect_err("tpcnns.4 is not built");
    assert!(error.to_string().contains("tpcnns.4"), "{error}");
}
