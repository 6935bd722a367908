//! Shapes, errors, the decoder's single pass, cross-scene attention and the initialisation.

use et_agentformer::{AgentformerConfig, EtAgentformer};
use et_backbone::{Backbone, EtInput};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

fn model() -> (VarStore, EtAgentformer) {
    let vars = VarStore::new(Device::Cpu);
    let model = EtAgentformer::new(&vars.root(), 6, 20, &AgentformerConfig::default());
    (vars, model)
}

fn input(model: &EtAgentformer, x: Tensor, scene_sizes: Vec<i64>) -> EtInput {
    EtInput { prepared: model.prepare(&x, &scene_sizes), x, scene_sizes }
}

fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

#[test]
fn maps_k_plus_2_rows_to_k_by_n_by_s_for_one_and_several_pedestrians() {
    let (_vars, model) = model();
    for n in [1, 5] {
        let batch = input(&model, Tensor::randn([8, n], (Kind::Float, Device::Cpu)), vec![n]);
        assert_eq!(model.forward(&batch, false).expect("eval forward").size(), [6, n, 20]);
        assert_eq!(model.forward(&batch, true).expect("train forward").size(), [6, n, 20]);
    }
}

#[test]
fn train_mode_applies_dropout_and_eval_mode_is_deterministic() {
    let (vars, model) = model();
    let batch = input(&model, Tensor::randn([8, 7], (Kind::Float, Device::Cpu)), vec![7]);
    let eval = [model.forward(&batch, false).expect("eval"), model.forward(&batch, false).expect("eval")];
    assert_eq!(max_diff(&eval[0], &eval[1]), 0.0);
    let train = model.forward(&batch, true).expect("train");
    assert!(max_diff(&train, &eval[0]) > 0.0, "dropout changes the output");
    // Gradients reach every parameter (in the official model all 82 get one); the PE tables are
    // buffers.
    train.square().sum(Kind::Float).backward();
    for (name, var) in vars.variables() {
        let grad = var.grad();
        if name.ends_with(".pe") {
            assert!(!grad.defined(), "{name} is a buffer");
        } else {
            assert!(grad.defined() && grad.abs().max().double_value(&[]) > 0.0, "{name} got no gradient");
        }
    }
}

#[test]
fn wrong_inputs_are_errors_not_panics() {
    let (_vars, model) = model();
    let f32 = (Kind::Float, Device::Cpu);
    for x in
        [Tensor::zeros([7, 4], f32), Tensor::zeros([8], f32), Tensor::zeros([8, 4, 1], f32), Tensor::zeros([8, 0], f32)]
    {
        let shape = x.size();
        let batch = EtInput { prepared: Vec::new(), x, scene_sizes: vec![shape.last().copied().unwrap_or(0)] };
        assert!(model.forward(&batch, false).is_err(), "{shape:?} accepted");
    }
    let double =
        EtInput { prepared: Vec::new(), x: Tensor::zeros([8, 4], (Kind::Double, Device::Cpu)), scene_sizes: vec![4] };
    assert!(model.forward(&double, false).is_err(), "float64 X accepted");
    let batch = input(&model, Tensor::zeros([8, 4], f32), vec![4]);
    assert!(model.decode_pass(&batch, 0).is_err() && model.decode_pass(&batch, 7).is_err());
}

#[test]
fn the_single_decoder_pass_is_the_official_loops_last_pass() {
    // The official loop runs passes of 1..=k blocks and keeps the last. Each shorter pass must
    // reproduce the leading blocks of the full one (block-causal mask, per-token layers), and the
    // pass of k blocks is the backbone's output.
    let (_vars, model) = model();
    let batch = input(&model, Tensor::randn([8, 9], (Kind::Float, Device::Cpu)), vec![4, 5]);
    let full = model.forward(&batch, false).expect("forward");
    for steps in 1..=6 {
        let pass = model.decode_pass(&batch, steps).expect("pass");
        assert_eq!(pass.size(), [steps, 9, 20]);
        let diff = max_diff(&pass, &full.narrow(0, 0, steps));
        assert!(diff < 1e-5, "pass of {steps} blocks differs by {diff:e}");
    }
    assert_eq!(max_diff(&model.decode_pass(&batch, 6).expect("pass"), &full), 0.0);
}

#[test]
fn attention_spans_every_scene_of_a_collated_batch_and_commutes_with_agent_order() {
    let (_vars, model) = model();
    let x = Tensor::randn([8, 7], (Kind::Float, Device::Cpu));
    let collated = model.forward(&input(&model, x.shallow_clone(), vec![3, 4]), false).expect("collated");
    // agent_mask is all zeros: the scene split does not matter ...
    let one_scene = model.forward(&input(&model, x.shallow_clone(), vec![7]), false).expect("one scene");
    assert_eq!(max_diff(&collated, &one_scene), 0.0);
    // ... and a pedestrian of the second scene influences those of the first.
    let moved = x.copy();
    let _ = moved.get(0).get(5).fill_(10.0);
    let out = model.forward(&input(&model, moved, vec![3, 4]), false).expect("collated");
    assert!(max_diff(&out.narrow(1, 0, 3), &collated.narrow(1, 0, 3)) > 1e-6, "no cross-scene attention");
    // No agent encoding: permuting the pedestrians permutes the output.
    let order = Tensor::from_slice(&[6i64, 2, 4, 0, 1, 5, 3]);
    let permuted = model.forward(&input(&model, x.index_select(1, &order), vec![3, 4]), false).expect("permuted");
    assert!(max_diff(&permuted, &collated.index_select(1, &order)) < 1e-5);
}

#[test]
fn layers_use_the_official_initialisation() {
    let (vars, _model) = model();
    let variables = vars.variables();
    assert_eq!(variables.len(), 84, "82 parameters and 2 PE buffers");
    let max = |t: &Tensor| t.abs().max().double_value(&[]);
    let within = |name: &str, t: &Tensor, bound: f64| {
        assert!(max(t) <= bound + 1e-7, "{name}: {} exceeds {bound}", max(t));
        if t.numel() >= 100 {
            assert!(max(t) > 0.8 * bound, "{name}: {} is narrower than ±{bound}", max(t));
        }
    };
    let mut checked = 0;
    for (name, t) in &variables {
        let size = t.size();
        let leaf = name.rsplit('.').next().unwrap_or_default();
        if name.ends_with("pos_encoder.pe") {
            assert!(!t.requires_grad(), "{name} is a buffer");
        } else if leaf == "in_proj_weight" || leaf == "in_proj_weight_self" {
            within(name, t, (6.0 / (size[0] + size[1]) as f64).sqrt()); // xavier_uniform_
        } else if leaf.starts_with("in_proj_bias") || name.ends_with("out_proj.bias") || name.ends_with("out_fc.bias") {
            assert_eq!(max(t), 0.0, "{name} starts at zero");
        } else if name.contains(".norm") {
            let expected = if leaf == "weight" { 1.0 } else { 0.0 };
            assert_eq!(max(&(t - expected)), 0.0, "{name}");
        } else if name.ends_with("out_fc.weight") {
            let (mean, std) = (t.mean(Kind::Float).double_value(&[]), t.std(true).double_value(&[]));
            assert!(mean.abs() < 1e-3 && (std - 0.01).abs() < 5e-4, "{name}: N({mean}, {std}²), expected N(0, 0.01²)");
        } else {
            // Linear's default, weight and bias: ±1/√fan_in (out_proj.weight included).
            let fan_in =
                if leaf == "weight" { size[1] } else { variables[&name.replace(".bias", ".weight")].size()[1] };
            within(name, t, 1.0 / (fan_in as f64).sqrt());
        }
        checked += 1;
    }
    assert_eq!(checked, 84);
}

#[test]
fn the_layers_of_a_stack_start_as_copies() {
    let (vars, _model) = model();
    let variables = vars.variables();
    let mut pairs = 0;
    for (name, t) in &variables {
        if let Some(second) = name.contains(".layers.0.").then(|| name.replace(".layers.0.", ".layers.1.")) {
            assert_eq!(max_diff(t, &variables[&second]), 0.0, "{name}");
            pairs += 1;
        }
    }
    assert_eq!(pairs, 14 + 22, "every parameter of the first encoder and decoder layers");
}

#[test]
fn configs_default_to_the_reference_and_reject_bad_sizes() {
    let config = AgentformerConfig::default();
    assert!(config.validate(6).is_ok());
    assert!(AgentformerConfig { heads: 7, ..config.clone() }.validate(6).is_err());
    assert!(AgentformerConfig { max_t_len: 7, ..config.clone() }.validate(6).is_err());
    assert!(AgentformerConfig { dropout: 1.0, ..config.clone() }.validate(6).is_err());
    let small =
        AgentformerConfig { model_dim: 16, ff_dim: 8, heads: 2, encoder_layers: 1, decoder_layers: 3, ..config };
    let vars = VarStore::new(Device::Cpu);
    let model = EtAgentformer::new(&vars.root(), 4, 3, &small);
    let batch = input(&model, Tensor::randn([6, 2], (Kind::Float, Device::Cpu)), vec![2]);
    assert_eq!(model.forward(&batch, true).expect("forward").size(), [4, 2, 3]);
}

/// A `scene_attention` model with the parameters of `vars`.
fn scenewise_copy(vars: &VarStore) -> (VarStore, EtAgentformer) {
    let mut scene_vars = VarStore::new(Device::Cpu);
    let config = AgentformerConfig { scene_attention: true, ..AgentformerConfig::default() };
    let scenewise = EtAgentformer::new(&scene_vars.root(), 6, 20, &config);
    scene_vars.copy(vars).expect("the same parameters");
    (scene_vars, scenewise)
}

#[test]
fn scene_attention_is_each_scene_run_alone() {
    let (vars, reference) = model();
    let (_scene_vars, scenewise) = scenewise_copy(&vars);
    let x = Tensor::randn([8, 7], (Kind::Float, Device::Cpu));
    let out = scenewise.forward(&input(&scenewise, x.shallow_clone(), vec![3, 0, 4]), false).expect("scenewise");
    let alone: Vec<Tensor> = [(0, 3), (3, 4)]
        .into_iter()
        .map(|(start, n)| reference.forward(&input(&reference, x.narrow(1, start, n), vec![n]), false).expect("alone"))
        .collect();
    assert!(max_diff(&out, &Tensor::cat(&alone, 1)) < 1e-6);
    let across = reference.forward(&input(&reference, x.shallow_clone(), vec![3, 0, 4]), false).expect("reference");
    assert!(max_diff(&out, &across) > 1e-6, "the reference attends across scenes");
    assert!(scenewise.forward(&input(&scenewise, x.shallow_clone(), vec![3, 3]), false).is_err(), "sizes sum to 6 ≠ 7");
}

/// Scenes of unequal sizes are packed in groups and padded to each group's widest inside the
/// attention: the padded slots must change neither the output nor any parameter's gradient.
#[test]
fn scene_attention_on_padded_scenes_has_each_scene_s_output_and_gradients() {
    let (vars, reference) = model();
    let (scene_vars, scenewise) = scenewise_copy(&vars);
    // Groups by size: {1}, {2}, {3} and {5, 7}, the 5 padded to 7.
    let (sizes, n) = (vec![1, 5, 0, 2, 3, 7], 18);
    let x = Tensor::randn([8, n], (Kind::Float, Device::Cpu));
    let weights = Tensor::randn([6, n, 20], (Kind::Float, Device::Cpu));
    let out = scenewise.forward(&input(&scenewise, x.shallow_clone(), sizes), false).expect("scenewise");
    (&out * &weights).sum(Kind::Float).backward();
    let alone: Vec<Tensor> = [(0, 1), (1, 5), (6, 2), (8, 3), (11, 7)]
        .into_iter()
        .map(|(start, n)| reference.forward(&input(&reference, x.narrow(1, start, n), vec![n]), false).expect("alone"))
        .collect();
    let alone = Tensor::cat(&alone, 1);
    (&alone * &weights).sum(Kind::Float).backward();
    assert!(max_diff(&out, &alone) < 1e-5, "outputs differ by {}", max_diff(&out, &alone));
    let reference_grads = vars.variables();
    let mut compared = 0;
    for (name, parameter) in scene_vars.variables() {
        let (got, expected) = (parameter.grad(), reference_grads[&name].grad());
        if !expected.defined() {
            assert!(!got.defined(), "{name} has a gradient only when packed");
            continue;
        }
        let scale = expected.abs().max().double_value(&[]).max(1e-3);
        assert!(max_diff(&got, &expected) / scale < 1e-4, "{name}: gradients differ by {}", max_diff(&got, &expected));
        compared += 1;
    }
    assert!(compared > 50, "only {compared} parameters have gradients");
}
