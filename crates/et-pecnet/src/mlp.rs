//! PECNet's `MLP`: Linear layers under `<path>.layers.<i>`, ReLU between them, nothing after the
//! last (the reference builds every PECNet MLP without dropout and without the final sigmoid).

use tch::Tensor;
use tch::nn::{self, Module};

/// Named intermediates of one pass, collected only when tracing.
pub(crate) type Trace<'a> = Option<&'a mut Vec<(String, Tensor)>>;

/// Appends `tensor` under the name `name()` when tracing (the name is only formatted then).
pub(crate) fn record(trace: &mut Trace, name: impl FnOnce() -> String, tensor: &Tensor) {
    if let Some(trace) = trace {
        trace.push((name(), tensor.shallow_clone()));
    }
}

/// A ReLU multi-layer perceptron `input → hidden… → output`.
#[derive(Debug)]
pub(crate) struct Mlp {
    layers: Vec<nn::Linear>,
}

impl Mlp {
    /// Builds the layers with PyTorch's default initialisation.
    pub(crate) fn new(path: nn::Path, input: i64, hidden: &[i64], output: i64) -> Self {
        let layers_path = path / "layers";
        let dims: Vec<i64> = std::iter::once(input).chain(hidden.iter().copied()).chain([output]).collect();
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(i, d)| et_backbone::layers::linear(&layers_path / i, d[0], d[1], true))
            .collect();
        Self { layers }
    }

    /// The MLP, recording each Linear's output (before its ReLU) as `<module>.layers.<i><suffix>`
    /// and the result as `<module><suffix>`, as the fixture's forward hooks name them.
    ///
    /// # Shapes
    /// `(N, input)` → `(N, output)`.
    pub(crate) fn forward_traced(&self, x: &Tensor, trace: &mut Trace, module: &str, suffix: &str) -> Tensor {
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
