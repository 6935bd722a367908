//! ET-STGCNN against the official code's tensors (`tests/fixtures/parity/stgcnn`, README there).

use et_backbone::Backbone;
use et_parity::{Fixture, check_backbone};
use et_stgcnn::EtStgcnn;
use tch::Device;
use tch::nn::VarStore;

#[test]
fn et_stgcnn_matches_the_official_forward_loss_and_gradients() {
    let fixture = Fixture::load("stgcnn").expect("fixture");
    let mut vars = VarStore::new(Device::Cpu);
    let backbone = EtStgcnn::new(&vars.root(), 6, 20, &Default::default());
    // The official model builds a fifth TXP layer that its loop never calls (reference §3.2).
    fixture.load_backbone_weights(&mut vars, &["tpcnns.4", "prelus.4"]).expect("weights map 1:1");
    check_backbone(&fixture, Box::new(backbone), &vars).expect("parity run").assert_passed();
}

#[test]
fn the_bridge_graph_is_the_official_laplacian() {
    let fixture = Fixture::load("stgcnn").expect("fixture");
    let vars = VarStore::new(Device::Cpu);
    let backbone = EtStgcnn::new(&vars.root(), 6, 20, &Default::default());
    let x = fixture.io("hook.X").expect("X").shallow_clone();
    let prepared = backbone.prepare(&x, &[x.size()[1]]);
    let comparison = fixture.compare("hook.pre.a", &prepared[0]).expect("compare");
    assert!(comparison.passed(), "{comparison}");
}

#[test]
fn a_port_that_differs_slightly_fails_parity() {
    let fixture = Fixture::load("stgcnn").expect("fixture");
    let mut vars = VarStore::new(Device::Cpu);
    let backbone = EtStgcnn::new(&vars.root(), 6, 20, &Default::default());
    fixture.load_backbone_weights(&mut vars, &["tpcnns.4", "prelus.4"]).expect("weights map 1:1");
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
    let mut vars = VarStore::new(Device::Cpu);
    let _backbone = EtStgcnn::new(&vars.root(), 6, 20, &Default::default());
    let error = fixture.load_backbone_weights(&mut vars, &[]).expect_err("tpcnns.4 is not built");
    assert!(error.to_string().contains("tpcnns.4"), "{error}");
}
