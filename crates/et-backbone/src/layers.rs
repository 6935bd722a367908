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
