//! ET-Implicit against the official code's tensors (`tests/fixtures/parity/implicit`, README there).
//!
//! At the official initialisation the stream weights are 0, so the backbone output is 0 and the
//! convolutions get no gradient: `check_model` alone would not see a wrong convolution. Hence the
//! stream internals (`hook.bb.*`) are compared one by one, and the mixing of the streams is checked
//! with nonzero stream weights against the fixture's own stream outputs.

use std::collections::BTreeMap;

use et_backbone::Backbone;
use et_implicit::{EtImplicit, ImplicitConfig};
use et_model::EigenTrajectory;
use et_parity::{Comparison, Fixture, Report, check_backbone};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

/// Zones of the fixture's pedestrians (its README: `[3, 3, 3, 3, 3, 3, 3, 3, 3, 2]`).
const FIXTURE_ZONES: [i64; 10] = [3, 3, 3, 3, 3, 3, 3, 3, 3, 2];

/// The zones that have pedestrians in the fixture's batch; cells 0 and 1 never run.
const USED_ZONES: [i64; 2] = [2, 3];

/// The bridge with the official weights, in its own store.
fn official_backbone(fixture: &Fixture) -> (VarStore, EtImplicit) {
    // Every official parameter is built, unused cells and `noise_w` included.
    fixture
        .official_backbone(|path| EtImplicit::new(path, 6, 20, &ImplicitConfig::default()), &[])
        .expect("weights map 1:1")
}

/// A zone's pedestrians, in pedestrian order.
fn peds_of(zone: i64) -> Tensor {
    let peds: Vec<i64> = (0..FIXTURE_ZONES.len() as i64).filter(|&i| FIXTURE_ZONES[i as usize] == zone).collect();
    Tensor::from_slice(&peds)
}

/// A zone's global and local stream outputs `(1, S, k, n)`, built from the fixture's own tensors:
/// global = permute(tpcnn + highway), local = the `ped` module's output.
fn fixture_streams(fixture: &Fixture, zone: i64) -> (Tensor, Tensor) {
    let bb = |name: &str| {
        fixture.io(&format!("hook.bb.implicit_cells.{zone}{name}")).expect("stream tensor").shallow_clone()
    };
    let global = (bb(".tpcnn") + bb(".highway")).permute([0, 2, 1, 3]);
    (global, bb(".ped"))
}

/// Sets both stream weights of every cell.
fn set_stream_weights(vars: &VarStore, global: f64, local: f64) {
    for (name, var) in vars.variables() {
        let value = if name.ends_with(".global_w") {
            global
        } else if name.ends_with(".local_w") {
            local
        } else {
            continue;
        };
        let _ = tch::no_grad(|| var.shallow_clone().fill_(value));
    }
}

#[test]
fn et_implicit_matches_the_official_forward_loss_and_gradients() {
    let fixture = Fixture::load("implicit").expect("fixture");
    let (vars, backbone) = official_backbone(&fixture);
    check_backbone(&fixture, Box::new(backbone), &vars).expect("parity run").assert_passed();
}

#[test]
fn every_stream_intermediate_matches_the_official_one() {
    let fixture = Fixture::load("implicit").expect("fixture");
    let (_vars, backbone) = official_backbone(&fixture);
    let input = fixture.backbone_input(&backbone).expect("input");
    let zones: Vec<i64> = Vec::try_from(backbone.zones(&input.x)).expect("zones");
    assert_eq!(zones, FIXTURE_ZONES);

    let (f, trace) = tch::no_grad(|| backbone.forward_traced(&input)).expect("forward");
    let mut report = Report::default();
    report.extend([
        fixture.compare("hook.pre.v", &input.x.view([1, 1, 8, 10])).expect("compare"),
        fixture.compare("hook.raw_out", &f.permute([2, 0, 1]).unsqueeze(0)).expect("compare"),
    ]);
    // Both ways: nothing traced that the official forward did not compute (cells 0 and 1 did not run).
    let traced = trace.iter().map(|(name, tensor)| (format!("hook.bb.{name}"), tensor));
    report.extend(fixture.compare_trace(traced, &["hook.bb."]).comparisons);
    report.assert_passed();
    let official = fixture.io_names().filter(|name| name.starts_with("hook.bb.")).count();
    assert_eq!(official, 24, "the fixture's hook.bb list: 12 tensors for each of 2 cells");
}

#[test]
fn nonzero_stream_weights_mix_the_official_streams() {
    let fixture = Fixture::load("implicit").expect("fixture");
    let (vars, backbone) = official_backbone(&fixture);
    let input = fixture.backbone_input(&backbone).expect("input");
    let tol = |name: &str| {
        fixture.tolerance(&format!("hook.bb.implicit_cells.{name}")).expect("tolerance").expect("a float tensor")
    };
    for (a, b) in [(1.0, 0.0), (0.0, 1.0), (0.75, -1.5), (-2.0, 0.3)] {
        set_stream_weights(&vars, a, b);
        let ours = tch::no_grad(|| backbone.forward(&input, false)).expect("forward");
        let mut expected = Tensor::zeros([1, 20, 6, 10], (Kind::Float, Device::Cpu));
        let mut tolerance: f64 = 0.0;
        for zone in USED_ZONES {
            let (global, local) = fixture_streams(&fixture, zone);
            let _ = expected.index_copy_(3, &peds_of(zone), &(global * a + local * b));
            let global_tol = tol(&format!("{zone}.tpcnn")) + tol(&format!("{zone}.highway"));
            tolerance = tolerance.max(a.abs() * global_tol + b.abs() * tol(&format!("{zone}.ped")));
        }
        let expected = expected.squeeze_dim(0).permute([1, 2, 0]); // (k, N, S)
        assert!(expected.abs().max().double_value(&[]) > 0.1, "the check must see a nonzero output");
        let c = Comparison::of(&format!("f with w_g = {a}, w_l = {b}"), &ours, &expected, Some(tolerance));
        println!("{c}");
        assert!(c.passed(), "{c}");
    }
}

#[test]
fn stream_weight_gradients_are_the_official_ones_and_follow_the_chain_rule() {
    let fixture = Fixture::load("implicit").expect("fixture");
    let (vars, backbone) = official_backbone(&fixture);
    let model = EigenTrajectory {
        state: fixture.et_state().expect("state"),
        backbone: Box::new(backbone),
        device: Device::Cpu,
    };
    let (obs, fut, sizes) = fixture.batch().expect("batch");
    let batch = model.prepare(obs.view(), Some(fut.view()), sizes).expect("prepare");
    let output = model.forward(&batch, false).expect("forward");
    model.loss(&batch, &output).expect("futures given").total.backward();

    let official = Tensor::read_safetensors(fixture.dir.join("grads.safetensors")).expect("grads");
    let official: BTreeMap<String, Tensor> = official.into_iter().collect();
    // d loss / d w_g = Σ d loss / d raw_out · global over the zone's columns (same for w_l, local).
    let raw_grad = fixture.io("loss.grad.raw_out").expect("raw_out gradient");
    let ours = vars.variables();
    for zone in USED_ZONES {
        let (global, local) = fixture_streams(&fixture, zone);
        let upstream = raw_grad.index_select(3, &peds_of(zone));
        for (weight, stream) in [("global_w", global), ("local_w", local)] {
            let name = format!("implicit_cells.{zone}.{weight}");
            let expected = &official[&format!("grad.baseline_model.{name}")];
            let scale = expected.abs().double_value(&[0]);
            assert!(scale > 1e-3, "{name}: the official gradient is nonzero");
            let chain = (&upstream * stream).sum(Kind::Double).view([1]);
            let grad = ours[&name].grad();
            // README: official float32-vs-float64 gradients differ by ≤ 1.9e-5 of each tensor's max.
            let tolerance = et_parity::FACTOR * 1.9e-5 * scale;
            let chained = format!("{name} (chain rule from the fixture's streams)");
            for c in [
                Comparison::of(&name, &grad, expected, Some(tolerance)),
                Comparison::of(&chained, &chain, expected, Some(tolerance)),
            ] {
                println!("{c}");
                assert!(c.passed(), "{c}");
            }
        }
    }
}
