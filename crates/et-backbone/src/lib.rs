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
//!     fn forward(&self, input: &EtInput, _train: bool) -> Tensor {
//!         Tensor::zeros([self.k, input.x.size()[1], self.samples], (tch::Kind::Float, input.x.device()))
//!     }
//! }
//! let x = Tensor::zeros([8, 5], (tch::Kind::Float, tch::Device::Cpu));
//! let zero = Zero { k: 6, samples: 20 };
//! let input = EtInput { prepared: zero.prepare(&x, &[5]), x, scene_sizes: vec![5] };
//! assert_eq!(zero.forward(&input, false).size(), [6, 5, 20]);
//! ```

use tch::Tensor;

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

    /// The correction of each anchor for each pedestrian.
    ///
    /// # Shapes
    /// → `(k, N, S)`.
    fn forward(&self, input: &EtInput, train: bool) -> Tensor;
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
