//! Stage 1: the AgentFormer VAE (euclidean-baselines.md §4.3–4.4).

use rand::RngCore;
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use super::config::{Decoding, EuclideanConfig, VaeConfig};
use super::data::SceneInput;
use super::{Activation, FUTURE_FRAMES, Mlp, PAST_FRAMES, Result, check, standard_normal};
use crate::transformer::{
    ContextEncoder, DecoderLayer, LayerCache, PositionalEncoding, decoder_stack, small_normal_linear,
};
use crate::{At, Pass};

/// Width of a position and of a velocity.
const XY: i64 = 2;

/// A diagonal Gaussian, AgentFormer's `Normal(params=…)`: the first half of the parameters is
/// μ, the second log σ².
#[derive(Debug)]
pub struct Gaussian {
    /// Mean.
    ///
    /// # Shapes
    /// `(…, nz)`
    pub mu: Tensor,
    /// Log-variance.
    ///
    /// # Shapes
    /// `(…, nz)`
    pub logvar: Tensor,
}

impl Gaussian {
    /// # Shapes
    /// `params`: `(…, 2·nz)` → `(…, nz)` each.
    fn from_params(params: &Tensor) -> Self {
        let halves = params.chunk(2, -1);
        Self { mu: halves[0].shallow_clone(), logvar: halves[1].shallow_clone() }
    }

    /// σ = exp(½ log σ²).
    pub fn sigma(&self) -> Tensor {
        (&self.logvar * 0.5).exp()
    }

    /// `samples` reparameterised draws μ + σ ε (gradients reach μ and σ), ε from `rng`.
    ///
    /// # Shapes
    /// `(…)` → `(samples, …)`.
    pub fn rsample(&self, samples: i64, rng: &mut dyn RngCore) -> Tensor {
        let shape: Vec<i64> = std::iter::once(samples).chain(self.mu.size()).collect();
        let eps = standard_normal(&shape, rng).to_device(self.mu.device());
        &self.mu + self.sigma() * eps
    }

    /// KL(self ‖ p) per element, as the original's `Normal.kl`: with σ_p + 1e-8 in both ratios,
    /// ½((μ − μ_p)² / σ_p² + σ² / σ_p²) − ½ − log(σ / σ_p). Broadcasts `p` over leading axes.
    pub fn kl(&self, p: &Gaussian) -> Tensor {
        let p_sigma = p.sigma() + 1e-8;
        let mean_term = (&self.mu - &p.mu) / &p_sigma;
        let ratio = self.sigma() / p_sigma;
        (mean_term.square() + ratio.square()) * 0.5 - 0.5 - ratio.log()
    }
}

/// The context encoder's output for one scene.
#[derive(Debug)]
pub struct Context {
    /// The encoded past tokens, time-major (token t·N + n), the decoders' memory.
    ///
    /// # Shapes
    /// `(1, 8·N, D)`
    pub memory: Tensor,
    /// Each agent's tokens averaged over time.
    ///
    /// # Shapes
    /// `(N, D)`
    pub agent_context: Tensor,
}

impl Context {
    fn agents(&self) -> i64 {
        self.agent_context.size()[0]
    }
}

/// The VAE's three loss terms and their sum (all weights 1), each a scalar.
#[derive(Debug)]
pub struct VaeLosses {
    /// Σ over (12, 2) of the posterior decode's squared error, summed over agents, ÷ N.
    pub mse: Tensor,
    /// Σ KL(q ‖ p) ÷ N, clamped below at `kld_min_clip`.
    pub kld: Tensor,
    /// The best of `sample_k` prior decodes' Σ squared error, averaged over agents.
    pub sample: Tensor,
    /// mse + kld + sample: what to backpropagate.
    pub total: Tensor,
}

impl VaeLosses {
    /// The terms by name, the total last.
    pub fn named(&self) -> [(&'static str, &Tensor); 4] {
        [("mse", &self.mse), ("kld", &self.kld), ("sample", &self.sample), ("total", &self.total)]
    }
}

/// The best of S decodes: per agent the smallest Σ over (12, 2) of the squared error, averaged
/// over agents (the VAE's sample loss, DLow's recon).
///
/// # Shapes
/// `decodes`: `(S, 12, N, 2)`, `target`: `(12, N, 2)` → scalar.
pub(crate) fn best_of_squared_error(decodes: &Tensor, target: &Tensor) -> Tensor {
    let errors = (decodes - target.unsqueeze(0)).square().sum_dim_intlist([1i64, 3].as_slice(), false, Kind::Float);
    errors.min_dim(0, false).0.mean(Kind::Float)
}

/// `FutureEncoder`: the future tokens `[p − o; v]`, decoder layers **without** a causal mask and
/// with cross-attention to the context, averaged over time, `out_mlp`, then `q_z_net` → q(z).
#[derive(Debug)]
struct FutureEncoder {
    input_fc: nn::Linear,
    pos_encoder: PositionalEncoding,
    layers: Vec<DecoderLayer>,
    out_mlp: Option<Mlp>,
    q_z_net: nn::Linear,
}

impl FutureEncoder {
    fn new(at: &At, config: &EuclideanConfig) -> Self {
        let (tf, vae) = (&config.transformer, &config.vae);
        let layers = decoder_stack(at, tf);
        let out_mlp = Mlp::new(&at.path / "out_mlp", tf.model_dim, &vae.out_mlp, Activation::Relu);
        let width = vae.out_mlp.last().copied().unwrap_or(tf.model_dim);
        Self {
            input_fc: et_backbone::layers::linear(&at.path / "input_fc", 2 * XY, tf.model_dim, true),
            pos_encoder: PositionalEncoding::new(&at.sub("pos_encoder"), tf),
            layers,
            out_mlp,
            q_z_net: small_normal_linear(&at.path / "q_z_net", width, 2 * vae.nz),
        }
    }

    /// # Shapes
    /// `future`: `(12, N, 4)`, `memory`: `(1, 8·N, D)` → q(z) `(N, nz)`.
    fn forward(&self, future: &Tensor, memory: &Tensor, train: bool) -> Gaussian {
        let size = future.size();
        let (steps, agents) = (size[0], size[1]);
        let tokens = self.input_fc.forward(future).unsqueeze(0); // (1, 12, N, D)
        let mut h = self.pos_encoder.forward(&tokens, 0, steps, train);
        let mut pass = Pass::untraced(train);
        for layer in &self.layers {
            h = layer.forward(&h, memory, agents, false, &mut pass);
        }
        let pooled = h.view([steps, agents, -1]).mean_dim(0, false, Kind::Float);
        let pooled = self.out_mlp.as_ref().map_or(pooled.shallow_clone(), |mlp| mlp.forward(&pooled));
        Gaussian::from_params(&self.q_z_net.forward(&pooled))
    }
}

/// `FutureDecoder`: autoregressive over the 12 steps. Step 0's token per agent is
/// `[last observed p − o; z]`, step i + 1's `[step i's prediction, detached; z]`; each output is
/// `out_fc(out_mlp(h))`, an offset from the last observed `p − o`.
#[derive(Debug)]
struct FutureDecoder {
    input_fc: nn::Linear,
    pos_encoder: PositionalEncoding,
    layers: Vec<DecoderLayer>,
    out_mlp: Option<Mlp>,
    out_fc: nn::Linear,
}

impl FutureDecoder {
    fn new(at: &At, config: &EuclideanConfig) -> Self {
        let (tf, vae) = (&config.transformer, &config.vae);
        let layers = decoder_stack(at, tf);
        let out_mlp = Mlp::new(&at.path / "out_mlp", tf.model_dim, &vae.out_mlp, Activation::Relu);
        let width = vae.out_mlp.last().copied().unwrap_or(tf.model_dim);
        Self {
            input_fc: et_backbone::layers::linear(&at.path / "input_fc", XY + vae.nz, tf.model_dim, true),
            pos_encoder: PositionalEncoding::new(&at.sub("pos_encoder"), tf),
            layers,
            out_mlp,
            out_fc: small_normal_linear(&at.path / "out_fc", width, XY),
        }
    }

    /// Predicted `p − o` from the decoder's tokens of `steps` steps.
    ///
    /// # Shapes
    /// `h`: `(S, steps·N, D)`, `last`: `(N, 2)` → `(S, steps, N, 2)`.
    fn head(&self, h: &Tensor, last: &Tensor, steps: i64) -> Tensor {
        let h = self.out_mlp.as_ref().map_or(h.shallow_clone(), |mlp| mlp.forward(h));
        let offsets = self.out_fc.forward(&h);
        offsets.view([offsets.size()[0], steps, -1, XY]) + last
    }

    /// The 12-step autoregressive decode of S latents per agent.
    ///
    /// # Shapes
    /// `memory`: `(1, 8·N, D)`, `last`: `(N, 2)`, `z`: `(S, N, nz)` → `(S, 12, N, 2)` (`p − o`).
    fn decode(&self, memory: &Tensor, last: &Tensor, z: &Tensor, decoding: Decoding, train: bool) -> Tensor {
        let size = z.size();
        let (samples, agents) = (size[0], size[1]);
        let first = last.expand([samples, agents, XY], false);
        match decoding {
            Decoding::Cached => {
                let mut caches: Vec<LayerCache> = self.layers.iter().map(|layer| layer.cache(memory)).collect();
                let mut position = first;
                let mut outputs = Vec::with_capacity(FUTURE_FRAMES as usize);
                for t in 0..FUTURE_FRAMES {
                    let token = self.input_fc.forward(&Tensor::cat(&[&position, z], -1)).unsqueeze(1);
                    let mut h = self.pos_encoder.forward(&token, t, 1, train); // (S, N, D)
                    for (layer, cache) in self.layers.iter().zip(&mut caches) {
                        h = layer.step(&h, cache, agents, train);
                    }
                    let out = self.head(&h, last, 1).squeeze_dim(1);
                    position = out.detach(); // ar_detach
                    outputs.push(out);
                }
                Tensor::stack(&outputs, 1)
            }
            Decoding::Reencode => {
                let mut pass = Pass::untraced(train);
                let mut inputs = vec![first];
                loop {
                    let steps = inputs.len() as i64;
                    let positions = Tensor::stack(&inputs, 1); // (S, steps, N, 2)
                    let latents = z.unsqueeze(1).expand([samples, steps, agents, -1], false);
                    let tokens = self.input_fc.forward(&Tensor::cat(&[positions, latents], -1));
                    let mut h = self.pos_encoder.forward(&tokens, 0, steps, train);
                    for layer in &self.layers {
                        h = layer.forward(&h, memory, agents, true, &mut pass);
                    }
                    // The last pass's blocks are the output, all of them re-encoded.
                    let out = self.head(&h, last, steps);
                    if steps == FUTURE_FRAMES {
                        break out;
                    }
                    inputs.push(out.select(1, steps - 1).detach()); // ar_detach
                }
            }
        }
    }
}

/// Stage 1: the AgentFormer VAE. Parameters under `context_encoder.…`, `future_encoder.…`,
/// `p_z_net.…`, `future_decoder.…`.
#[derive(Debug)]
pub struct Vae {
    context_encoder: ContextEncoder,
    future_encoder: FutureEncoder,
    future_decoder: FutureDecoder,
    p_z_net: nn::Linear,
    config: VaeConfig,
    model_dim: i64,
}

impl Vae {
    /// Builds the model under `path`, initialised as the original (§4.3), from libtorch's global
    /// generator.
    ///
    /// # Errors
    /// [`super::Error::Config`] when `config` fails [`EuclideanConfig::validate`].
    pub fn new(path: &nn::Path, config: &EuclideanConfig) -> Result<Self> {
        config.validate()?;
        let root = At { path: path.clone(), name: String::new() };
        let tf = &config.transformer;
        Ok(Self {
            context_encoder: ContextEncoder::new(&root.sub("context_encoder"), tf, 2 * XY),
            future_encoder: FutureEncoder::new(&root.sub("future_encoder"), config),
            future_decoder: FutureDecoder::new(&root.sub("future_decoder"), config),
            p_z_net: small_normal_linear(path / "p_z_net", tf.model_dim, 2 * config.vae.nz),
            config: config.vae.clone(),
            model_dim: tf.model_dim,
        })
    }

    /// The latent width nz.
    pub fn nz(&self) -> i64 {
        self.config.nz
    }

    /// Checks the input's shapes and kinds against the model.
    fn check_input(&self, input: &SceneInput) -> Result<i64> {
        let n = input.num_agents();
        let kind = self.context_encoder.kind();
        check("input.past", &input.past, &[PAST_FRAMES, n, 2 * XY], kind)?;
        check("input.future", &input.future, &[FUTURE_FRAMES, n, 2 * XY], kind)?;
        check("input.future_norm", &input.future_norm, &[FUTURE_FRAMES, n, XY], kind)?;
        check("input.last", &input.last, &[n, XY], kind)?;
        check("input.origin", &input.origin, &[XY], kind)?;
        Ok(n)
    }

    /// The context encoder on the past.
    ///
    /// # Shapes
    /// `input.past`: `(8, N, 4)` → memory `(1, 8·N, D)`, agent context `(N, D)`.
    ///
    /// # Errors
    /// [`super::Error::Shape`] when the input's tensors disagree with each other or the model.
    pub fn encode(&self, input: &SceneInput, train: bool) -> Result<Context> {
        let n = self.check_input(input)?;
        let memory = self.context_encoder.forward(&input.past, &mut Pass::untraced(train));
        let agent_context = memory.view([PAST_FRAMES, n, self.model_dim]).mean_dim(0, false, Kind::Float);
        Ok(Context { memory, agent_context })
    }

    /// The posterior q(z | past, future) of the future encoder.
    ///
    /// # Shapes
    /// → `(N, nz)`.
    pub fn posterior(&self, input: &SceneInput, context: &Context, train: bool) -> Gaussian {
        self.future_encoder.forward(&input.future, &context.memory, train)
    }

    /// The learned prior p(z | past).
    ///
    /// # Shapes
    /// → `(N, nz)`.
    pub fn prior(&self, context: &Context) -> Gaussian {
        Gaussian::from_params(&self.p_z_net.forward(&context.agent_context))
    }

    /// Decodes S latents per agent autoregressively; scene-norm (`p − o`, ÷ `traj_scale`).
    /// [`SceneInput::to_metres`] turns the result into absolute metres.
    ///
    /// # Shapes
    /// `z`: `(S, N, nz)` → `(S, 12, N, 2)`.
    ///
    /// # Errors
    /// [`super::Error::Shape`] when `z` is not `(S, N, nz)`.
    pub fn decode(
        &self,
        input: &SceneInput,
        context: &Context,
        z: &Tensor,
        decoding: Decoding,
        train: bool,
    ) -> Result<Tensor> {
        let samples = z.size().first().copied().unwrap_or(0);
        check("z", z, &[samples, context.agents(), self.config.nz], self.context_encoder.kind())?;
        Ok(self.future_decoder.decode(&context.memory, &input.last, z, decoding, train))
    }

    /// The stage-1 losses of one scene (§4.4), in ÷ `traj_scale` units: the posterior decode
    /// (z ~ q) for mse, KL(q ‖ p) for kld, and `sample_k` prior decodes (z ~ p, with gradients)
    /// for sample. `train` turns dropout on (`false`: a validation loss); the decoder is
    /// [`VaeConfig::decoding`]. The latents' ε come from `rng`.
    ///
    /// # Errors
    /// [`super::Error::Shape`] when the input's tensors disagree with each other or the model.
    pub fn losses(&self, input: &SceneInput, train: bool, rng: &mut dyn RngCore) -> Result<VaeLosses> {
        let context = self.encode(input, train)?;
        let agents = context.agents() as f64;
        let q = self.posterior(input, &context, train);
        let p = self.prior(&context);
        let decoding = self.config.decoding;
        let recon = self.decode(input, &context, &q.rsample(1, rng), decoding, train)?;
        let mse = (recon.squeeze_dim(0) - &input.future_norm).square().sum(Kind::Float) / agents;
        let kld = (q.kl(&p).sum(Kind::Float) / agents).clamp_min(self.config.kld_min_clip);
        let samples = self.decode(input, &context, &p.rsample(self.config.sample_k, rng), decoding, train)?;
        let sample = best_of_squared_error(&samples, &input.future_norm);
        let total = &mse + &kld + &sample;
        Ok(VaeLosses { mse, kld, sample, total })
    }

    /// `samples` futures from the learned prior, in eval mode without gradients (the VAE's own
    /// test and validation), as absolute positions in metres.
    ///
    /// # Shapes
    /// → `(S, N, 12, 2)`.
    ///
    /// # Errors
    /// [`super::Error::Shape`] when the input's tensors disagree with each other or the model.
    pub fn sample(&self, input: &SceneInput, samples: i64, rng: &mut dyn RngCore) -> Result<Tensor> {
        tch::no_grad(|| {
            let context = self.encode(input, false)?;
            let z = self.prior(&context).rsample(samples, rng);
            Ok(input.to_metres(&self.decode(input, &context, &z, Decoding::Cached, false)?))
        })
    }
}
