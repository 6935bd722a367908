//! The one interface every EigenTrajectory backbone implements (reference §3.1).
//!
//! A backbone receives the ET input `X = [C_obs ; o]` of one batch — the k observed ET coefficients
//! and the 2 rows of batch-centred origins, `(k + 2, N)` — and returns a correction of every anchor
//! for every pedestrian, `(k, N, S)`. It never sees coordinates, descriptors or anchors, and no
//! backbone depends on another.
//!
//! (Not run by `cargo test`: doctest binaries live outside the rpath that finds libtorch; the
//! same code runs in this crate's tests.)
//!
//! ```no_run,standalone_crate
//! use et_backbone::{Backbone, EtInput};
//! use tch::Tensor;
//!
//! /// The trivial backbone: no correction, so the prediction is the anchors themselves.
//! struct Zero { k: i64, samples: i64 }
//! impl Backbone for Zero {
//!     fn name(&self) -> &'static str { "zero" }
//!     fn forward(&self, input: &EtInput, _train: bool) -> et_backbone::Result<Tensor> {
//!         Ok(Tensor::zeros([self.k, input.x.size()[1], self.samples], (tch::Kind::Float, input.x.device())))
//!     }
//! }
//! let x = Tensor::zeros([8, 5], (tch::Kind::Float, tch::Device::Cpu));
//! let zero = Zero { k: 6, samples: 20 };
//! let input = EtInput { prepared: zero.prepare(&x, &[5]), x, scene_sizes: vec![5] };
//! assert_eq!(zero.forward(&input, false)?.size(), [6, 5, 20]);
//! # Ok::<(), et_backbone::Error>(())
//! ```

pub mod layers;
pub mod runtime;

use tch::Tensor;

/// What can go wrong in a backbone's forward pass.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor does not have the shape the backbone needs.
    #[error("{backbone}: {tensor} has shape {got:?}, expected {expected}")]
    Shape {
        /// The backbone's name.
        backbone: &'static str,
        /// Which tensor.
        tensor: &'static str,
        /// Its shape.
        got: Vec<i64>,
        /// The expected shape, in words.
        expected: String,
    },
    /// A libtorch operation failed (its message, without the C++ frames).
    #[error("{backbone}: {message}")]
    Torch {
        /// The backbone's name.
        backbone: &'static str,
        /// libtorch's message.
        message: String,
    },
}

impl Error {
    /// A libtorch error of `backbone`, keeping only the first line of its message (the rest is a
    /// C++ backtrace).
    pub fn torch(backbone: &'static str, error: tch::TchError) -> Self {
        let message = error.to_string();
        let message = message.lines().next().unwrap_or_default().to_string();
        Self::Torch { backbone, message }
    }
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Checks that `tensor` has exactly `expected` as its shape.
pub fn check_shape(backbone: &'static str, name: &'static str, tensor: &Tensor, expected: &[i64]) -> Result<()> {
    let got = tensor.size();
    if got == expected {
        Ok(())
    } else {
        Err(Error::Shape { backbone, tensor: name, got, expected: format!("{expected:?}") })
    }
}

/// Checks a backbone config's layer widths: every one must be positive. The error names the
/// first that is not, as `field[i] = value`.
pub fn check_widths(widths: &[(&str, &[i64])]) -> std::result::Result<(), String> {
    for (field, values) in widths {
        if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| **v <= 0) {
            return Err(format!("{field}[{i}] = {v}: layer widths must be positive"));
        }
    }
    Ok(())
}

/// The input of one forward pass.
pub struct EtInput {
    /// `[C_obs ; o]`: k coefficient rows, then the x and y rows of the origins minus their mean
    /// over the batch.
    ///
    /// # Shapes
    /// `(k + 2, N)`, float32.
    pub x: Tensor,
    /// Whatever [`Backbone::prepare`] derived from `x` (e.g. a graph). Computed once per scene and
    /// cached by the caller, since `x` does not change between epochs.
    pub prepared: Vec<Tensor>,
    /// Pedestrians per scene, in order; sums to N. A sequenced batch has one scene.
    pub scene_sizes: Vec<i64>,
}

impl EtInput {
    /// Checks that `scene_sizes` are non-negative and sum to N, the columns of `x`; the error
    /// names `backbone`.
    pub fn check_scene_sizes(&self, backbone: &'static str) -> Result<()> {
        let n = self.x.size().get(1).copied().unwrap_or(0);
        if self.scene_sizes.iter().any(|&s| s < 0) || self.scene_sizes.iter().sum::<i64>() != n {
            return Err(Error::Shape {
                backbone,
                tensor: "scene_sizes",
                got: self.scene_sizes.clone(),
                expected: format!("non-negative sizes summing to N = {n}"),
            });
        }
        Ok(())
    }

    /// The reference's `scene_mask` of this batch; see [`scene_mask`].
    pub fn scene_mask(&self) -> Tensor {
        scene_mask(&self.scene_sizes, self.x.device())
    }
}

/// The reference's `scene_mask`: true for pairs of pedestrians in the same scene, so that a
/// backbone can keep interactions within the scenes of a collated batch.
///
/// # Shapes
/// `scene_sizes` sums to N → `(N, N)`, bool, block-diagonal.
pub fn scene_mask(scene_sizes: &[i64], device: tch::Device) -> Tensor {
    let scene_of: Vec<i64> =
        scene_sizes.iter().enumerate().flat_map(|(scene, &n)| std::iter::repeat_n(scene as i64, n as usize)).collect();
    let scene_of = Tensor::from_slice(&scene_of).to_device(device);
    scene_of.unsqueeze(1).eq_tensor(&scene_of.unsqueeze(0))
}

/// An ET-space backbone.
pub trait Backbone {
    /// Short name used in configs and result files (`stgcnn`, …).
    fn name(&self) -> &'static str;

    /// Per-batch preprocessing of `x` that does not depend on the weights (the reference's
    /// "pre-hook" work, such as an adjacency), given the batch's pedestrians per scene. The
    /// default prepares nothing.
    ///
    /// # Shapes
    /// `x`: `(k + 2, N)`; `scene_sizes` sums to N.
    fn prepare(&self, x: &Tensor, scene_sizes: &[i64]) -> Vec<Tensor> {
        let _ = (x, scene_sizes);
        Vec::new()
    }

    /// The correction of each anchor for each pedestrian. `train` switches dropout and batch
    /// statistics on, as PyTorch's `model.train()`.
    ///
    /// # Shapes
    /// → `(k, N, S)`.
    fn forward(&self, input: &EtInput, train: bool) -> Result<Tensor>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scene_mask_is_block_diagonal_over_the_scenes() {
        let x = Tensor::zeros([8, 5], (tch::Kind::Float, tch::Device::Cpu));
        let input = EtInput { x, prepared: Vec::new(), scene_sizes: vec![2, 1, 2] };
        let mask: Vec<Vec<bool>> = (0..5).map(|i| Vec::try_from(input.scene_mask().get(i)).expect("bools")).collect();
        let scene = [0, 0, 1, 2, 2];
        for i in 0..5 {
            for j in 0..5 {
                assert_eq!(mask[i][j], scene[i] == scene[j], "({i}, {j})");
            }
        }
    }
}
