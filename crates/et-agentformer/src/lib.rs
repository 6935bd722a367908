//! AgentFormer for EigenTrajectory: the ET-space bridge "AgentFormerLight" (reference §3.5), and
//! in [`euclidean`] the original two-stage model in coordinate space (Table 2's "AgentFormer†":
//! its loader, the VAE, the DLow sampler, with KV-cached decoding), built from the same layers.
//!
//! [`EtAgentformer`] reads `X = [C_obs ; o]` `(k + 2, N)` as `(k + 2)·N` scalar tokens, time-major
//! (token `t·N + n`), encodes them with a 2-layer agent-aware transformer and decodes k tokens per
//! agent into S values each: the correction `(k, N, S)`.
//!
//! Parity quirks kept on purpose (reference §8 item 8), each named in the code:
//! - the decoder is seeded only by the **last row of X**, the batch-centred y-origin: every one of
//!   the k decoder tokens of an agent carries that one value, told apart by the time PE alone;
//! - `agent_mask` is all zeros, so every agent attends to every agent of the batch, **across the
//!   scenes of a collated batch** (the scene sizes are ignored), unless the non-reference option
//!   [`AgentformerConfig::scene_attention`] asks for attention within each scene;
//! - the official k-step decoding loop (nz = 0, nothing fed back) is **one pass** over k identical
//!   input tokens per agent under a block-causal mask, exactly the official loop's last pass (the
//!   argument is on [`EtAgentformer::decode_pass`]; `tests/agentformer.rs` checks that every
//!   shorter pass gives the same leading blocks);
//! - agent-aware attention: a second packed projection gives q_self, k_self, used for pairs of
//!   tokens of the same agent (mask M), q kᵀ for all others; both q's scaled by 1/√head_dim;
//! - the sinusoidal time PE is concatenated to the token, then projected (`pos_concat`), with no
//!   time offset in the decoder and no agent encoding; post-norm layers;
//! - initialisation as the official code: xavier-uniform in-projections with zero biases,
//!   `out_proj` with Linear's default weight and a zero bias, `out_fc` N(0, 0.01) with a zero bias,
//!   Linear's default elsewhere, and the layers of each stack start as copies of one another
//!   (the original's `_get_clones` deep-copies one initialised layer).
//!
//! Dropout (0.1 on the PE output, the attention weights, the residual branches and inside the
//! FFN) is active in train mode only. It draws from libtorch's global generator, as
//! `Tensor::dropout` would, but through 32-bit integer draws at about a third of the cost of
//! libtorch's serial Bernoulli kernel (the `dropout` module says how; its drop probability is
//! `p` to within 1.2e-10). Runs that must be reproducible have to own that generator: the
//! trainer runs each cell in its own process and seeds it; this crate never seeds it. The masks
//! for a given seed differ from the official code's anyway: its first k − 1 decoding passes,
//! which this port does not run, consumed draws too. Eval mode is deterministic and uses no
//! random numbers.
//!
//! Speed (the backbone dominates the project's training cost): heads are one batched product;
//! the same-agent logits are computed per agent (N times fewer products than the dense
//! `q_self k_selfᵀ`) and written in place onto the diagonal of the dense logits; the decoder's
//! block-causal self-attention attends each step to its visible keys only instead of masking
//! 15 of 36 blocks with −∞; the same input of the decoder's k tokens goes through `input_fc`
//! once per agent. No mask tensor is ever built (the same-agent mask is the diagonal of the
//! `(T, N) × (T, N)` grid, the causal mask is the loop over steps), so [`Backbone::prepare`] has
//! nothing to do.
//!
//! (Compiled, not run, by `cargo test`: doctest binaries live outside the rpath that finds
//! libtorch; the crate's tests run the same calls.)
//!
//! ```no_run,standalone_crate
//! use et_agentformer::{AgentformerConfig, EtAgentformer};
//! use et_backbone::{Backbone, EtInput};
//! use tch::{Device, Kind, Tensor, nn::VarStore};
//!
//! let vs = VarStore::new(Device::Cpu);
//! let agentformer = EtAgentformer::new(&vs.root(), 6, 20, &AgentformerConfig::default());
//! let x = Tensor::randn([8, 4], (Kind::Float, Device::Cpu)); // 6 coefficients + 2 origin rows, 4 pedestrians
//! let input = EtInput { prepared: agentformer.prepare(&x, &[4]), x, scene_sizes: vec![4] };
//! assert_eq!(agentformer.forward(&input, false)?.size(), [6, 4, 20]);
//! # Ok::<(), et_backbone::Error>(())
//! ```

mod attention;
mod dropout;
pub mod euclidean;
mod transformer;

/// Held by the unit tests that seed libtorch's global generator and then draw from it, so that
/// concurrent tests do not take each other's draws.
#[cfg(test)]
static GENERATOR_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

use et_backbone::{Backbone, EtInput};
use tch::{Tensor, nn};

use attention::ScenePacking;
pub use euclidean::{Dlow as EuclideanDlow, EuclideanConfig, Vae as EuclideanVae};
use transformer::{ContextEncoder, FutureDecoder};

/// The bridge's sizes: `agentformer_pre.yml` as EigenTrajectory overrides it (reference §3.5).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentformerConfig {
    /// Token width, `tf_model_dim` (256).
    pub model_dim: i64,
    /// Hidden width of every feed-forward block, `tf_ff_dim` (512).
    pub ff_dim: i64,
    /// Attention heads, `tf_nhead` (8); must divide `model_dim`.
    pub heads: i64,
    /// Dropout probability, `tf_dropout` (0.1), in train mode only.
    pub dropout: f64,
    /// Context-encoder layers, `context_encoder.nlayer` (2).
    pub encoder_layers: i64,
    /// Future-decoder layers, `future_decoder.nlayer` (2).
    pub decoder_layers: i64,
    /// Rows of the sinusoidal PE table, `max_t_len` (200); at least k + 2.
    pub max_t_len: i64,
    /// **Not the reference** (false there): attend within each scene of a collated batch instead
    /// of across the whole batch (the official `agent_mask` is all zeros). The model run on each
    /// scene alone (to rounding): every layer but attention acts per token and runs on the whole
    /// batch; attention runs on groups of similar-sized scenes packed side by side, costing at
    /// most 4·Σ (8·nᵢ)² logits instead of (8·Σ nᵢ)² (`attention::ScenePacking`). A named, recorded
    /// option for cells that could not afford the reference's cost (docs/table3.md).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub scene_attention: bool,
}

impl Default for AgentformerConfig {
    fn default() -> Self {
        Self {
            model_dim: 256,
            ff_dim: 512,
            heads: 8,
            dropout: 0.1,
            encoder_layers: 2,
            decoder_layers: 2,
            max_t_len: 200,
            scene_attention: false,
        }
    }
}

impl AgentformerConfig {
    /// Checks that a bridge for `k` coefficients can be built with these sizes.
    pub fn validate(&self, k: i64) -> Result<(), String> {
        if self.model_dim < 2 || self.model_dim % 2 != 0 {
            return Err(format!("model_dim must be even and positive (sin/cos PE pairs), got {}", self.model_dim));
        }
        if self.heads < 1 || self.model_dim % self.heads != 0 {
            return Err(format!("heads ({}) must divide model_dim ({})", self.heads, self.model_dim));
        }
        if self.ff_dim < 1 || self.encoder_layers < 1 || self.decoder_layers < 1 {
            return Err("ff_dim, encoder_layers and decoder_layers must be positive".into());
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(format!("dropout must be in [0, 1), got {}", self.dropout));
        }
        if k < 1 || self.max_t_len < k + 2 {
            return Err(format!("max_t_len ({}) must cover the k + 2 = {} input steps", self.max_t_len, k + 2));
        }
        Ok(())
    }
}

/// A module's place: its path in the VarStore and its name relative to the backbone (the
/// fixture's `hook.bb.<name>`).
pub(crate) struct At<'a> {
    pub(crate) path: nn::Path<'a>,
    pub(crate) name: String,
}

impl At<'_> {
    pub(crate) fn sub(&self, part: impl ToString) -> Self {
        let part = part.to_string();
        let name = if self.name.is_empty() { part.clone() } else { format!("{}.{part}", self.name) };
        At { path: &self.path / part, name }
    }
}

/// One forward pass: its mode and, when traced, the intermediates recorded under the fixture's
/// names.
pub(crate) struct Pass {
    pub(crate) train: bool,
    records: Option<Vec<(String, Tensor)>>,
    /// Appended to recorded names (the decoder's `@<call>`).
    pub(crate) suffix: String,
    /// Attention within each of these scenes (`scene_attention`); across the whole batch when
    /// `None`.
    pub(crate) scenes: Option<std::rc::Rc<ScenePacking>>,
}

impl Pass {
    /// A pass that records nothing.
    pub(crate) fn untraced(train: bool) -> Self {
        Self { train, records: None, suffix: String::new(), scenes: None }
    }

    /// Records `hook.bb.<name><suffix>`; the closures run only when tracing.
    pub(crate) fn record(&mut self, name: impl FnOnce() -> String, tensor: impl FnOnce() -> Tensor) {
        if let Some(records) = &mut self.records {
            records.push((format!("hook.bb.{}{}", name(), self.suffix), tensor()));
        }
    }

    /// Records under a full fixture name.
    fn record_as(&mut self, name: &str, tensor: impl FnOnce() -> Tensor) {
        if let Some(records) = &mut self.records {
            records.push((name.into(), tensor()));
        }
    }
}

/// The ET bridge: `X` `(k + 2, N)` → context encoder → one block-causal decoder pass → `(k, N, S)`.
#[derive(Debug)]
pub struct EtAgentformer {
    encoder: ContextEncoder,
    decoder: FutureDecoder,
    k: i64,
    samples: i64,
    scene_attention: bool,
}

impl EtAgentformer {
    /// `k` ET coefficients, `samples` anchors (S), sizes `config`; parameters under `path` with
    /// the official names (`context_encoder.…`, `future_decoder.…`), drawn from libtorch's global
    /// generator.
    ///
    /// # Panics
    /// If `config` fails [`AgentformerConfig::validate`] for `k` (the registry checks it first).
    pub fn new(path: &nn::Path, k: i64, samples: i64, config: &AgentformerConfig) -> Self {
        if let Err(message) = config.validate(k) {
            panic!("invalid AgentFormer sizes: {message}");
        }
        let root = At { path: path.clone(), name: String::new() };
        Self {
            encoder: ContextEncoder::new(&root.sub("context_encoder"), config, 1),
            decoder: FutureDecoder::new(&root.sub("future_decoder"), config, samples),
            k,
            samples,
            scene_attention: config.scene_attention,
        }
    }

    /// The forward pass in eval mode, returning the output and the intermediates under the
    /// fixture's names: `hook.pre.pre_motion`, `hook.af.{cur_motion, context_enc, agent_context,
    /// _seq_out, _dec_motion}`, `hook.raw_out`, `hook.post_out` and the `hook.bb.*` sub-module
    /// outputs (decoder ones with `@<k − 1>`, the last official pass). Runs without gradients.
    ///
    /// # Shapes
    /// `input.x`: `(k + 2, N)` → tensors as listed in the fixture's README.
    pub fn forward_traced(&self, input: &EtInput) -> et_backbone::Result<Vec<(String, Tensor)>> {
        let mut pass = Pass { records: Some(Vec::new()), ..Pass::untraced(false) };
        // The output itself is recorded as hook.post_out.
        let _output = tch::no_grad(|| self.run(input, self.k, &mut pass))?;
        Ok(pass.records.unwrap_or_default())
    }

    /// The official decoder loop's pass `steps − 1` (eval mode): it decodes `steps` tokens per
    /// agent; [`Backbone::forward`] is the pass `steps = k`.
    ///
    /// With nz = 0 the official loop's pass `i` decodes `(i + 1)·N` tokens that all carry the
    /// same input (the y-origin row of `X`), told apart only by their time PE `t = 0..=i`, and
    /// its outputs are never fed back: each pass overwrites the previous one's result, so the
    /// output is the last pass alone and the earlier ones need not run (in train mode they only
    /// consume dropout draws). The block-causal self-attention keeps block `t` from seeing later
    /// blocks and everything else acts per token on the same memory, so block `t` is also the
    /// same in every pass `i ≥ t`, which is what this function lets a test check.
    ///
    /// # Shapes
    /// `input.x`: `(k + 2, N)`, `1 ≤ steps ≤ k` → `(steps, N, S)`.
    pub fn decode_pass(&self, input: &EtInput, steps: i64) -> et_backbone::Result<Tensor> {
        if !(1..=self.k).contains(&steps) {
            return Err(et_backbone::Error::Shape {
                backbone: self.name(),
                tensor: "decoder steps",
                got: vec![steps],
                expected: format!("1 ≤ steps ≤ k = {}", self.k),
            });
        }
        self.run(input, steps, &mut Pass::untraced(false))
    }

    fn check_input(&self, input: &EtInput) -> et_backbone::Result<i64> {
        let x = &input.x;
        let n = x.size().get(1).copied().unwrap_or(0);
        if n == 0 {
            return Err(et_backbone::Error::Shape {
                backbone: self.name(),
                tensor: "X",
                got: x.size(),
                expected: format!("[{}, N] with N ≥ 1", self.k + 2),
            });
        }
        et_backbone::check_shape(self.name(), "X", x, &[self.k + 2, n])?;
        if x.kind() != self.encoder.kind() {
            return Err(et_backbone::Error::Torch {
                backbone: self.name(),
                message: format!("X is {:?}, the weights are {:?}", x.kind(), self.encoder.kind()),
            });
        }
        Ok(n)
    }

    fn run(&self, input: &EtInput, steps: i64, pass: &mut Pass) -> et_backbone::Result<Tensor> {
        let n = self.check_input(input)?;
        let x = &input.x;
        pass.record_as("hook.pre.pre_motion", || x.unsqueeze(2));
        let memory = self.encoder.forward(&x.unsqueeze(2), pass);
        pass.record_as("hook.af.context_enc", || memory.transpose(0, 1));
        pass.record_as("hook.af.agent_context", || {
            memory.view([self.k + 2, n, -1]).mean_dim(0, false, tch::Kind::Float)
        });
        // The decoder's only input: pre_motion[-1], the y-origin row (§8 item 8).
        let dec_in = x.select(0, self.k + 1);
        pass.record_as("hook.af.cur_motion", || dec_in.view([1, n, 1]));
        let out = self.decoder.forward(&dec_in, &memory, steps, pass);
        debug_assert_eq!(out.size(), [steps, n, self.samples]);
        pass.record_as("hook.af._seq_out", || out.shallow_clone());
        pass.record_as("hook.af._dec_motion", || out.transpose(0, 1));
        pass.record_as("hook.raw_out", || out.transpose(0, 1));
        pass.record_as("hook.post_out", || out.shallow_clone());
        Ok(out)
    }
}

impl Backbone for EtAgentformer {
    fn name(&self) -> &'static str {
        "agentformer"
    }

    /// Ignores the scene sizes, as the official bridge, which attends across the scenes of a
    /// batch; with [`AgentformerConfig::scene_attention`], attends within each scene (the model
    /// run on each scene alone; every other layer acts per token).
    fn forward(&self, input: &EtInput, train: bool) -> et_backbone::Result<Tensor> {
        let mut pass = Pass::untraced(train);
        if self.scene_attention {
            input.check_scene_sizes(self.name())?;
            pass.scenes = ScenePacking::new(&input.scene_sizes, input.x.device()).map(std::rc::Rc::new);
        }
        self.run(input, self.k, &mut pass)
    }
}
