//! Stage 2: the DLow sampler on the frozen VAE (euclidean-baselines.md §4.5).

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use super::config::{Decoding, DlowConfig, EuclideanConfig};
use super::data::SceneInput;
use super::vae::{Context, Gaussian, Vae, best_of_squared_error};
use super::{Activation, Mlp, Result};

/// DLow's three loss terms, weighted, and their sum, each a scalar.
#[derive(Debug)]
pub struct DlowLosses {
    /// `kld_weight` × (Σ KL(N(b, A²) ‖ prior) ÷ N, clamped below at `kld_min_clip`).
    pub kld: Tensor,
    /// `diverse_weight` × Σ over agents of the mean over sample pairs of exp(−‖Δ‖² / d_scale),
    /// ÷ N.
    pub diverse: Tensor,
    /// `recon_weight` × the best of the S decodes' Σ squared error, averaged over agents.
    pub recon: Tensor,
    /// kld + diverse + recon: what to backpropagate.
    pub total: Tensor,
}

impl DlowLosses {
    /// The terms by name, the total last.
    pub fn named(&self) -> [(&'static str, &Tensor); 4] {
        [("kld", &self.kld), ("diverse", &self.diverse), ("recon", &self.recon), ("total", &self.total)]
    }
}

/// The DLow Q-net: `q_mlp` (tanh) on the VAE's agent context, then `q_A` and `q_b`, each
/// `S·nz` values per agent. With `train_w_mean` the latents are `z_k = b_k` in training and at
/// test (deterministic); `A` enters only the KL term, through log σ² = log(A² + 1e-8). Parameters
/// under `q_mlp.affine_layers.<i>`, `q_A`, `q_b`; the MLP draws N(0, 0.01) weights as every
/// AgentFormer MLP, `q_A` and `q_b` keep Linear's default (the specification names no other).
///
/// The VAE it reads is frozen and in eval mode (the original keeps it outside its modules): no
/// dropout, and its inputs come from [`super::prepare`] without augmentation (no rotation, no
/// agent cap). Freeze the VAE's `VarStore` (`VarStore::freeze`) so that backpropagating the DLow
/// loss does not compute its weights' gradients.
#[derive(Debug)]
pub struct Dlow {
    q_mlp: Mlp,
    q_a: nn::Linear,
    q_b: nn::Linear,
    config: DlowConfig,
    nz: i64,
}

impl Dlow {
    /// Builds the Q-net under `path` from libtorch's global generator.
    ///
    /// # Errors
    /// [`super::Error::Config`] when `config` fails [`EuclideanConfig::validate`] or has no
    /// Q-net MLP.
    pub fn new(path: &nn::Path, config: &EuclideanConfig) -> Result<Self> {
        config.validate()?;
        let (dlow, nz) = (&config.dlow, config.vae.nz);
        let q_mlp = Mlp::new(path / "q_mlp", config.transformer.model_dim, &dlow.q_mlp, Activation::Tanh)
            .ok_or_else(|| super::Error::Config("dlow.q_mlp needs at least one width".into()))?;
        let width = dlow.q_mlp.last().copied().unwrap_or(config.transformer.model_dim);
        let linear = |name: &str| et_backbone::layers::linear(path / name, width, dlow.samples * nz, true);
        Ok(Self { q_mlp, q_a: linear("q_A"), q_b: linear("q_b"), config: dlow.clone(), nz })
    }

    /// The S latents per agent, `z_k = b_k`, and the distribution N(b, A²) of the KL term.
    ///
    /// # Shapes
    /// `context.agent_context`: `(N, D)` → `(S, N, nz)`, and `(S, N, nz)` each.
    pub fn latents(&self, context: &Context) -> (Tensor, Gaussian) {
        let h = self.q_mlp.forward(&context.agent_context);
        let per_sample = |t: Tensor| t.view([-1, self.config.samples, self.nz]).transpose(0, 1);
        let (a, b) = (per_sample(self.q_a.forward(&h)), per_sample(self.q_b.forward(&h)));
        let q = Gaussian { mu: b.shallow_clone(), logvar: (a.square() + 1e-8).log() };
        (b, q)
    }

    /// The frozen VAE's context, prior and the S decodes of the latents (eval mode; gradients
    /// reach the Q-net through the decoder).
    fn run(&self, vae: &Vae, input: &SceneInput) -> Result<(Tensor, Gaussian, Gaussian)> {
        let (context, prior) = tch::no_grad(|| -> Result<_> {
            let context = vae.encode(input, false)?;
            let prior = vae.prior(&context);
            Ok((context, prior))
        })?;
        let (z, q) = self.latents(&context);
        let decodes = vae.decode(input, &context, &z, Decoding::Cached, false)?;
        Ok((decodes, q, prior))
    }

    /// The stage-2 losses of one scene (§4.5), in ÷ `traj_scale` units.
    ///
    /// # Errors
    /// [`super::Error::Shape`] when the input disagrees with the VAE, or the VAE's latent width
    /// with this Q-net's.
    pub fn losses(&self, vae: &Vae, input: &SceneInput) -> Result<DlowLosses> {
        let (decodes, q, prior) = self.run(vae, input)?;
        let config = &self.config;
        let agents = input.num_agents() as f64;
        let kld = (q.kl(&prior).sum(Kind::Float) / agents).clamp_min(config.kld_min_clip) * config.kld_weight;
        // Per agent: the S flattened (12 × 2) futures, their 190 pairwise squared distances.
        let samples = config.samples;
        let motions = decodes.permute([2, 0, 1, 3]).reshape([input.num_agents(), samples, -1]);
        let distances = (motions.unsqueeze(2) - motions.unsqueeze(1)).square().sum_dim_intlist(-1, false, Kind::Float);
        let pairs = Tensor::triu_indices(samples, samples, 1, (Kind::Int64, decodes.device()));
        let pairwise = distances.index(&[None, Some(pairs.get(0)), Some(pairs.get(1))]); // (N, pairs)
        let diverse = (pairwise / -config.d_scale).exp().mean_dim(-1, false, Kind::Float).sum(Kind::Float) / agents
            * config.diverse_weight;
        let recon = best_of_squared_error(&decodes, &input.future_norm) * config.recon_weight;
        let total = &kld + &diverse + &recon;
        Ok(DlowLosses { kld, diverse, recon, total })
    }

    /// The S forecasts (one decode per `b_k`), in eval mode without gradients, as absolute
    /// positions in metres (× `traj_scale`, + o).
    ///
    /// # Shapes
    /// → `(S, N, 12, 2)`.
    ///
    /// # Errors
    /// As [`Dlow::losses`].
    pub fn forecast(&self, vae: &Vae, input: &SceneInput) -> Result<Tensor> {
        tch::no_grad(|| Ok(input.to_metres(&self.run(vae, input)?.0)))
    }
}
