//! The original AgentFormer (Yuan et al., ICCV 2021) in Euclidean space, with the "†" fix:
//! Table 2's "AgentFormer†" column (euclidean-baselines.md §4, §7).
//!
//! Two stages, as the original trains them:
//! - [`Vae`] (stage 1, `*_agentformer_pre.yml`): a context encoder over the 8·N past tokens
//!   `[p − o; v]`, a future encoder (posterior q(z | past, future), nz = 32), a learned prior
//!   p(z | past) and an autoregressive future decoder fed back with its own detached outputs;
//!   losses mse + kld (clamped ≥ 2) + sample (best of k = 20 prior decodes, with gradients);
//! - [`Dlow`] (stage 2, `*_agentformer.yml`): a Q-net on the frozen VAE's agent context that
//!   emits 20 latents `z_k = b_k` (`train_w_mean`: deterministic), trained with kld (≥ 10) +
//!   diversity + recon; its 20 decodes are the forecast.
//!
//! Data: [`load_samples`] is AgentFormer's own loader (a sample per recording and current frame,
//! agents present at all 20 frames) and [`prepare`] its `set_data` (origin, rotation, agent cap,
//! velocities). All randomness of data and latents comes from an explicit `RngCore`; dropout (p
//! 0.1, train mode only) draws from libtorch's global generator, as in the ET bridge.
//!
//! Blocks: the ET bridge's agent-aware attention (`sep_attn`, q_self/k_self for same-agent
//! pairs, all agents see all agents), post-norm encoder and decoder layers, the concatenated
//! sinusoidal PE (t offset 0) and its initialisation; MLPs and the q_z / p_z / output heads draw
//! N(0, 0.01) weights and zero biases. Parameters sit under the official module names
//! (`context_encoder.tf_encoder.layers.0.self_attn.in_proj_weight`,
//! `future_encoder.q_z_net.weight`, `p_z_net.bias`, `future_decoder.out_fc.weight`;
//! DLow's `q_mlp.affine_layers.0.weight`, `q_A.weight`, `q_b.weight`).
//!
//! Decoding uses KV caching (§7 item 1, [`Decoding::Cached`]): each of the 12 steps runs only its
//! N new tokens through the decoder layers, against the cached keys of the earlier steps, where
//! the original re-encodes all earlier blocks (78·N token passes per decode instead of 12·N).
//! With the block-causal mask and detached feedback this is exact whenever dropout is off (test,
//! validation, DLow training, whose VAE is in eval mode); `tests/euclidean.rs` checks it against
//! [`Decoding::Reencode`]. In VAE training it changes one thing: each token's dropout masks are
//! drawn once, where the original draws new masks for every earlier block at every step and
//! keeps the last pass's outputs. [`VaeConfig::decoding`] chooses the training decoder
//! (`reencode` is the faithful, 6× dearer one).

mod config;
mod data;
mod dlow;
mod vae;

use tch::Tensor;
use tch::nn::{self, Module};

pub use config::{DATASETS, Decoding, DlowConfig, EuclideanConfig, LrSchedule, SceneOrigin, VaeConfig};
pub use data::{Sample, SceneInput, load_samples, prepare, samples_from_rows};
pub use dlow::{Dlow, DlowLosses};
pub use vae::{Context, Gaussian, Vae, VaeLosses};

/// Observed frames per sample (t − 7 … t).
pub const PAST_FRAMES: i64 = 8;
/// Predicted frames per sample (t + 1 … t + 12).
pub const FUTURE_FRAMES: i64 = 12;

/// What can go wrong loading data for, building or running the Euclidean AgentFormer.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Sizes or names that cannot make a model.
    #[error("agentformer (Euclidean): {0}")]
    Config(String),
    /// The data could not be read.
    #[error(transparent)]
    Data(#[from] et_data::Error),
    /// A tensor or array of the wrong shape or kind.
    #[error("agentformer (Euclidean): {what} has shape {got:?}, expected {expected}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// Its shape.
        got: Vec<i64>,
        /// The expected shape (or kind), in words.
        expected: String,
    },
    /// A libtorch operation failed.
    #[error("agentformer (Euclidean): {0}")]
    Torch(#[from] tch::TchError),
}

/// `Result` with this module's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Checks that `tensor` has the shape `expected` and the kind `kind`.
fn check(what: &'static str, tensor: &Tensor, expected: &[i64], kind: tch::Kind) -> Result<()> {
    if tensor.size() != expected || tensor.kind() != kind {
        return Err(Error::Shape {
            what,
            got: tensor.size(),
            expected: format!("{expected:?} of {kind:?} (it is {:?})", tensor.kind()),
        });
    }
    Ok(())
}

/// The activation of an [`Mlp`].
#[derive(Debug, Clone, Copy)]
enum Activation {
    Relu,
    Tanh,
}

/// AgentFormer's `MLP`: Linear layers under `<path>.affine_layers.<i>`, the activation after
/// **every** layer (the last included), weights N(0, 0.01) and zero biases (`initialize_weights`).
#[derive(Debug)]
struct Mlp {
    layers: Vec<nn::Linear>,
    activation: Activation,
}

impl Mlp {
    /// `None` for no hidden widths (the configs without `out_mlp_dim`).
    fn new(path: nn::Path, input: i64, hidden: &[i64], activation: Activation) -> Option<Self> {
        let layers_path = path / "affine_layers";
        let dims: Vec<i64> = std::iter::once(input).chain(hidden.iter().copied()).collect();
        let layers: Vec<nn::Linear> = dims
            .windows(2)
            .enumerate()
            .map(|(i, d)| crate::transformer::small_normal_linear(&layers_path / i, d[0], d[1]))
            .collect();
        (!layers.is_empty()).then_some(Self { layers, activation })
    }
}

impl Module for Mlp {
    /// # Shapes
    /// `(…, input)` → `(…, hidden.last())`.
    fn forward(&self, x: &Tensor) -> Tensor {
        self.layers.iter().fold(x.shallow_clone(), |h, layer| {
            let h = layer.forward(&h);
            match self.activation {
                Activation::Relu => h.relu(),
                Activation::Tanh => h.tanh(),
            }
        })
    }
}

/// Draws standard-normal values from `rng` as a float32 tensor (the latents' ε).
fn standard_normal(shape: &[i64], rng: &mut dyn rand::RngCore) -> Tensor {
    use rand::Rng;
    let count = shape.iter().product::<i64>().max(0) as usize;
    let values: Vec<f32> = (0..count).map(|_| rng.sample(rand_distr::StandardNormal)).collect();
    Tensor::from_slice(&values).view(shape)
}
