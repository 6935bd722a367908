//! ET-AgentFormer against the official code's tensors (`tests/fixtures/parity/agentformer`,
//! README there): a collated batch of 3 zara1 scenes, N = 39.

use et_agentformer::{AgentformerConfig, EtAgentformer};
use et_parity::{Fixture, check_backbone};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

fn loaded(fixture: &Fixture) -> (VarStore, EtAgentformer) {
    // Every official parameter and both `pe` buffers are built: nothing is left out.
    fixture
        .official_backbone(|path| EtAgentformer::new(path, 6, 20, &AgentformerConfig::default()), &[])
        .expect("weights map 1:1")
}

#[test]
fn et_agentformer_matches_the_official_forward_loss_and_gradients() {
    let fixture = Fixture::load("agentformer").expect("fixture");
    let (vars, backbone) = loaded(&fixture);
    check_backbone(&fixture, Box::new(backbone), &vars).expect("parity run").assert_passed();
}

#[test]
fn every_recorded_intermediate_matches_the_official_one() {
    let fixture = Fixture::load("agentformer").expect("fixture");
    let (_vars, backbone) = loaded(&fixture);
    let input = fixture.backbone_input(&backbone).expect("input");
    let traced = backbone.forward_traced(&input).expect("traced forward");
    // The fixture does not record the decoder's attention weights.
    let recorded = traced
        .iter()
        .filter(|(name, _)| !(name.starts_with("hook.bb.future_decoder") && name.contains(".out1@")))
        .map(|(name, tensor)| (name.clone(), tensor));
    fixture.compare_trace(recorded, &["hook.bb."]).assert_passed();
}

/// Both sides compute `sin(t · ω)` in float32, and libtorch's vectorised `exp` and `sin` differ
/// by an ulp or so between CPUs (this test failed at 7.6e-6 on an AMD EPYC, passed at 1e-6
/// elsewhere). An ulp of `ω` or of the angle moves the result by about `t · ε`, so row `t` of
/// the table may differ by a few `t · ε` and no more.
#[test]
fn the_positional_tables_are_the_official_buffers() {
    let fixture = Fixture::load("agentformer").expect("fixture");
    let vars = VarStore::new(Device::Cpu);
    let config = AgentformerConfig::default();
    let _backbone = EtAgentformer::new(&vars.root(), 6, 20, &config);
    let rows = Tensor::arange(config.max_t_len, (Kind::Double, Device::Cpu)).view([-1, 1, 1]);
    let allowed = rows * (4.0 * f64::from(f32::EPSILON)) + 1e-6;
    for module in ["context_encoder", "future_decoder"] {
        let name = format!("{module}.pos_encoder.pe");
        let ours = vars.variables()[&name].to_kind(Kind::Double);
        let official = fixture.weight(&format!("baseline_model.{name}")).expect("pe").to_kind(Kind::Double);
        assert_eq!(ours.size(), official.size(), "{name}");
        let excess = ((&ours - &official).abs() - &allowed).max().double_value(&[]);
        let diff = (&ours - &official).abs().max().double_value(&[]);
        assert!(excess <= 0.0, "{name}: max |Δ| {diff:e}, beyond 4·t·ε + 1e-6 by {excess:e}");
    }
}
