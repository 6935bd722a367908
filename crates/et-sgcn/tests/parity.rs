//! ET-SGCN against the official code's tensors (`tests/fixtures/parity/sgcn`, README there).

use et_parity::{Fixture, Report, check_backbone};
use et_sgcn::{EtSgcn, SceneGraph, SgcnConfig};
use tch::nn::VarStore;

fn official_sgcn(fixture: &Fixture) -> (VarStore, EtSgcn) {
    // Every official module is called, so all are built.
    fixture.official_backbone(|path| EtSgcn::new(path, 6, 20, &SgcnConfig::default()), &[]).expect("weights map 1:1")
}

#[test]
fn et_sgcn_matches_the_official_forward_loss_and_gradients() {
    let fixture = Fixture::load("sgcn").expect("fixture");
    let (vars, backbone) = official_sgcn(&fixture);
    check_backbone(&fixture, Box::new(backbone), &vars).expect("parity run").assert_passed();
}

#[test]
fn every_sgcn_intermediate_matches_the_official_hooks() {
    let fixture = Fixture::load("sgcn").expect("fixture");
    let (_vars, backbone) = official_sgcn(&fixture);
    let x = fixture.io("hook.X").expect("X");
    let mut report = Report::default();

    let graph = SceneGraph::of(x);
    for (name, ours) in [
        ("hook.pre.v", &graph.v),
        ("hook.pre.identity0", &graph.identity_spatial),
        ("hook.pre.identity1", &graph.identity_temporal),
    ] {
        report.extend([fixture.compare(name, ours).expect("compare")]);
    }

    let (out, traced) = tch::no_grad(|| backbone.forward_traced(x)).expect("forward");
    report.extend([fixture.compare("hook.raw_out", &out).expect("compare")]);
    let traced = traced.iter().map(|(path, tensor)| (format!("hook.bb.{path}"), tensor));
    report.extend(fixture.compare_trace(traced, &["hook.bb."]).comparisons);
    report.assert_passed();
}
