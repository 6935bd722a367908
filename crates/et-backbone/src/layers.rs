//! Layers with PyTorch's default initialisation, for ports of PyTorch models.
//!
//! tch's defaults differ: its Kaiming-uniform uses the ReLU gain (weights √6 times wider than
//! PyTorch's `kaiming_uniform_(a = √5)`) and zero biases. A port trained from its own
//! initialisation must draw from PyTorch's ranges, or it trains a different model (a 250-epoch
//! STGCNN run diverged this way). Parameter paths are those of the PyTorch module (`weight`,
//! `bias`), so official `state_dict` names map 1:1.

use tch::Tensor;
use tch::nn::{self, Module};

/// PyTorch's default range for a layer with `fan_in` inputs: weights and bias in ±1/√fan_in.
pub fn default_init(fan_in: i64) -> nn::Init {
    let bound = 1.0 / (fan_in as f64).sqrt();
    nn::Init::Uniform { lo: -bound, up: bound }
}

/// Checks that a layer's parameters look drawn from PyTorch's default initialisation of `Linear`
/// and `ConvNd` ([`default_init`]: weights and bias in ±1/√fan_in, fan_in the product of the
/// weight's dimensions after the first): nothing beyond the bound, a bias that is not all zero,
/// and, with 100 weights or more, a draw that reaches 80 % of the bound (tch's default, with the
/// ReLU gain, is √6 times wider; a narrower draw is another init). The error names `name`.
///
/// # Shapes
/// `weight`: `(c_out, c_in, kernel…)`, `bias`: `(c_out)`.
pub fn check_default_init(name: &str, weight: &Tensor, bias: Option<&Tensor>) -> Result<(), String> {
    let fan_in: i64 = weight.size().iter().skip(1).product();
    let bound = 1.0 / (fan_in as f64).sqrt();
    let max = |t: &Tensor| t.abs().max().double_value(&[]);
    let weight_max = max(weight);
    if weight_max > bound + 1e-6 {
        return Err(format!("{name}: |weight| reaches {weight_max:.4}, beyond PyTorch's ±1/√fan_in = {bound:.4}"));
    }
    if weight.numel() >= 100 && weight_max <= 0.8 * bound {
        return Err(format!("{name}: |weight| reaches only {weight_max:.4}, narrower than PyTorch's ±{bound:.4}"));
    }
    if let Some(bias) = bias {
        let bias_max = max(bias);
        if bias_max == 0.0 || bias_max > bound + 1e-6 {
            return Err(format!("{name}: |bias| reaches {bias_max:.4}, expected within (0, {bound:.4}]"));
        }
    }
    Ok(())
}

/// `torch.nn.Linear(c_in, c_out, bias)`.
pub fn linear(path: nn::Path, c_in: i64, c_out: i64, bias: bool) -> nn::Linear {
    let init = default_init(c_in);
    nn::linear(path, c_in, c_out, nn::LinearConfig { ws_init: init, bs_init: bias.then_some(init), bias })
}

/// `torch.nn.Conv2d(c_in, c_out, kernel, padding=padding, bias=bias)`.
pub fn conv2d(path: nn::Path, c_in: i64, c_out: i64, kernel: [i64; 2], padding: [i64; 2], bias: bool) -> nn::Conv2D {
    let init = default_init(c_in * kernel[0] * kernel[1]);
    nn::conv(
        path,
        c_in,
        c_out,
        kernel,
        nn::ConvConfigND { padding, ws_init: init, bs_init: init, bias, ..Default::default() },
    )
}

/// `torch.nn.Conv1d(c_in, c_out, kernel, padding=padding, bias=bias)`.
pub fn conv1d(path: nn::Path, c_in: i64, c_out: i64, kernel: i64, padding: i64, bias: bool) -> nn::Conv1D {
    let init = default_init(c_in * kernel);
    nn::conv1d(
        path,
        c_in,
        c_out,
        kernel,
        nn::ConvConfig { padding, ws_init: init, bs_init: init, bias, ..Default::default() },
    )
}

/// `torch.nn.PReLU()`: one learnable slope, initialised to 0.25.
#[derive(Debug)]
pub struct PRelu(Tensor);

impl PRelu {
    /// The slope lives at `path.weight`.
    pub fn new(path: nn::Path) -> Self {
        PRelu(path.var("weight", &[1], nn::Init::Const(0.25)))
    }
}

impl Module for PRelu {
    fn forward(&self, x: &Tensor) -> Tensor {
        x.prelu(&self.0)
    }
}

/// Named intermediates of one pass, collected only when tracing.
pub type Trace<'a> = Option<&'a mut Vec<(String, Tensor)>>;

/// Appends `tensor` under the name `name()` when tracing (the name is only formatted then).
pub fn record(trace: &mut Trace, name: impl FnOnce() -> String, tensor: &Tensor) {
    if let Some(trace) = trace {
        trace.push((name(), tensor.shallow_clone()));
    }
}

/// A ReLU multi-layer perceptron `input → hidden… → output`, as PECNet's and LB-EBM's `MLP`:
/// Linear layers under `<path>.layers.<i>`, ReLU between them, nothing after the last (their
/// references build every MLP without dropout and without the final sigmoid).
#[derive(Debug)]
pub struct Mlp {
    layers: Vec<nn::Linear>,
}

impl Mlp {
    /// Builds the layers with PyTorch's default initialisation.
    ///
    /// # Shapes
    /// `(N, input)` → `(N, output)`.
    pub fn new(path: nn::Path, input: i64, hidden: &[i64], output: i64) -> Self {
        let layers_path = path / "layers";
        let dims: Vec<i64> = std::iter::once(input).chain(hidden.iter().copied()).chain([output]).collect();
        let layers = dims.windows(2).enumerate().map(|(i, d)| linear(&layers_path / i, d[0], d[1], true)).collect();
        Self { layers }
    }

    /// The MLP, recording each Linear's output (before its ReLU) as `<module>.layers.<i><suffix>`
    /// and the result as `<module><suffix>`, as the fixture's forward hooks name them.
    ///
    /// # Shapes
    /// `(N, input)` → `(N, output)`.
    pub fn forward_traced(&self, x: &Tensor, trace: &mut Trace, module: &str, suffix: &str) -> Tensor {
        let last = self.layers.len().saturating_sub(1);
        let mut h = x.shallow_clone();
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h);
            record(trace, || format!("bb.{module}.layers.{i}{suffix}"), &h);
            if i != last {
                h = h.relu();
            }
        }
        record(trace, || format!("bb.{module}{suffix}"), &h);
        h
    }
}

/// The MLP untraced, on the last axis of any `(…, input)` tensor.
impl Module for Mlp {
    fn forward(&self, x: &Tensor) -> Tensor {
        self.forward_traced(x, &mut None, "", "")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn the_init_check_passes_these_layers_and_refuses_tch_defaults() {
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let ours = linear(vs.root() / "ours", 64, 32, true);
        check_default_init("ours", &ours.ws, ours.bs.as_ref()).expect("PyTorch's default");
        let conv = conv2d(vs.root() / "conv", 5, 8, [3, 1], [1, 0], true);
        check_default_init("conv", &conv.ws, conv.bs.as_ref()).expect("fan_in over every kernel dimension");

        let tch_default = nn::linear(vs.root() / "tch", 64, 32, Default::default());
        let error = check_default_init("tch", &tch_default.ws, None).expect_err("√6 times wider");
        assert!(error.starts_with("tch: |weight| reaches") && error.contains("beyond"), "{error}");
        let zero_bias = Tensor::zeros([32], (tch::Kind::Float, Device::Cpu));
        let error = check_default_init("zero", &ours.ws, Some(&zero_bias)).expect_err("a zero bias");
        assert!(error.contains("|bias|"), "{error}");
        let narrow = &ours.ws * 0.5;
        assert!(check_default_init("narrow", &narrow, None).expect_err("half the range").contains("narrower"));
    }
}
