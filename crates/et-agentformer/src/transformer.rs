//! AgentFormer's context encoder and future decoder (reference §3.5), on the `(T, N)` token grid
//! of [`crate::attention`], and the layers the Euclidean model ([`crate::euclidean`]) builds its
//! own encoders and decoder from.
//!
//! Every layer works on `(B, T·N, D)`: B is the original's batch axis, which holds the samples
//! of one scene (the ET bridge runs with B = 1; the official `(T·N, B, D)` layout is the
//! transpose, which is what traced records show).

use et_backbone::layers::linear;
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::attention::{AgentAwareAttention, Keys};
use crate::dropout::dropout;
use crate::{AgentformerConfig, At, Pass};

/// `nn.LayerNorm(dim)`: weight 1, bias 0, ε = 1e-5.
fn layer_norm(at: &At, name: &str, dim: i64) -> nn::LayerNorm {
    nn::layer_norm(&at.path / name, vec![dim], Default::default())
}

fn linear_parameters(layer: &nn::Linear) -> impl Iterator<Item = &Tensor> {
    std::iter::once(&layer.ws).chain(layer.bs.as_ref())
}

fn norm_parameters(norm: &nn::LayerNorm) -> impl Iterator<Item = &Tensor> {
    norm.ws.iter().chain(norm.bs.as_ref())
}

/// The official stacks are `_get_clones(layer, n)`: deep copies of one freshly initialised layer,
/// so every layer of a stack starts with the same values. Copies layer 0 into the others.
fn clone_first_layer<L>(layers: &[L], parameters: impl Fn(&L) -> Vec<&Tensor>) {
    let Some((first, rest)) = layers.split_first() else { return };
    tch::no_grad(|| {
        for layer in rest {
            for (to, from) in parameters(layer).into_iter().zip(parameters(first)) {
                to.shallow_clone().copy_(from);
            }
        }
    });
}

/// The sinusoidal table of `PositionalAgentEncoding.build_pos_enc`, in float32 as the original:
/// `pe[t, 2i] = sin(t·e^{−2i·ln(10⁴)/D})`, `pe[t, 2i+1] = cos(…)`.
///
/// # Shapes
/// → `(max_len, 1, D)`.
fn sinusoid_table(max_len: i64, dim: i64, device: tch::Device) -> Tensor {
    let position = Tensor::arange(max_len, (Kind::Float, device)).unsqueeze(1);
    let div_term =
        (Tensor::arange_start_step(0, dim, 2, (Kind::Float, device)) * (-(10000f64.ln()) / dim as f64)).exp();
    let angle = position * div_term; // (max_len, D/2)
    Tensor::stack(&[angle.sin(), angle.cos()], 2).view([max_len, 1, dim])
}

/// `PositionalAgentEncoding` with `concat = true` and no agent encoding: `[x ; PE(t)]`, then
/// `fc` (512 → 256), then dropout.
#[derive(Debug)]
pub(crate) struct PositionalEncoding {
    fc: nn::Linear,
    /// The `pe` buffer `(max_t_len, 1, D)`, not trained.
    pe: Tensor,
    dim: i64,
    dropout: f64,
}

impl PositionalEncoding {
    pub(crate) fn new(at: &At, config: &AgentformerConfig) -> Self {
        let dim = config.model_dim;
        let pe = at.path.add("pe", sinusoid_table(config.max_t_len, dim, at.path.device()), false);
        Self { fc: linear(&at.path / "fc", 2 * dim, dim, true), pe, dim, dropout: config.dropout }
    }

    /// `fc([x ; PE(t)])` for `t = start..start + steps`, computed as `W_x·x + (W_pe·PE(t) + b)`,
    /// which is the same map: the PE half is projected once per step instead of once per token,
    /// and `x` may be given once for all steps (the ET decoder's identical inputs) and is
    /// broadcast. `start > 0` is one step of incremental decoding.
    ///
    /// # Shapes
    /// `x`: `(B, steps or 1, N, D)` → `(B, steps·N, D)`.
    pub(crate) fn forward(&self, x: &Tensor, start: i64, steps: i64, train: bool) -> Tensor {
        let (weight_x, weight_pe) = (self.fc.ws.narrow(1, 0, self.dim), self.fc.ws.narrow(1, self.dim, self.dim));
        let pe = self.pe.narrow(0, start, steps).squeeze_dim(1).linear(&weight_pe, self.fc.bs.as_ref()); // (steps, D)
        let (batch, agents) = (x.size()[0], x.size()[2]);
        dropout(
            &(x.linear::<Tensor>(&weight_x, None) + pe.unsqueeze(1)).reshape([batch, steps * agents, self.dim]),
            self.dropout,
            train,
        )
    }
}

/// `linear2(dropout(relu(linear1(x))))`, the feed-forward block of both layer types.
#[derive(Debug)]
struct FeedForward {
    linear1: nn::Linear,
    linear2: nn::Linear,
    dropout: f64,
}

impl FeedForward {
    fn new(at: &At, config: &AgentformerConfig) -> Self {
        Self {
            linear1: linear(&at.path / "linear1", config.model_dim, config.ff_dim, true),
            linear2: linear(&at.path / "linear2", config.ff_dim, config.model_dim, true),
            dropout: config.dropout,
        }
    }

    fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        self.linear2.forward(&dropout(&self.linear1.forward(x).relu(), self.dropout, train))
    }

    fn parameters(&self) -> impl Iterator<Item = &Tensor> {
        linear_parameters(&self.linear1).chain(linear_parameters(&self.linear2))
    }
}

/// `AgentFormerEncoderLayer`, post-norm: `x = LN(x + Drop(Attn(x))); x = LN(x + Drop(FF(x)))`.
#[derive(Debug)]
struct EncoderLayer {
    self_attn: AgentAwareAttention,
    feed_forward: FeedForward,
    norm1: nn::LayerNorm,
    norm2: nn::LayerNorm,
    dropout: f64,
    name: String,
}

impl EncoderLayer {
    fn new(at: &At, config: &AgentformerConfig) -> Self {
        Self {
            self_attn: AgentAwareAttention::new(&at.path / "self_attn", config.model_dim, config.heads, config.dropout),
            feed_forward: FeedForward::new(at, config),
            norm1: layer_norm(at, "norm1", config.model_dim),
            norm2: layer_norm(at, "norm2", config.model_dim),
            dropout: config.dropout,
            name: at.name.clone(),
        }
    }

    fn parameters(&self) -> Vec<&Tensor> {
        let mut out = self.self_attn.parameters();
        out.extend(
            self.feed_forward.parameters().chain(norm_parameters(&self.norm1)).chain(norm_parameters(&self.norm2)),
        );
        out
    }

    /// # Shapes
    /// `x`: `(B, T·N, D)` → `(B, T·N, D)`.
    fn forward(&self, x: &Tensor, agents: i64, pass: &mut Pass) -> Tensor {
        let name = &self.name;
        let attended = self.self_attn.forward(x, None, agents, false, pass, &format!("{name}.self_attn"));
        pass.record(|| format!("{name}.self_attn.out0"), || attended.transpose(0, 1));
        let x = self.norm1.forward(&(x + dropout(&attended, self.dropout, pass.train)));
        let x =
            self.norm2.forward(&(&x + dropout(&self.feed_forward.forward(&x, pass.train), self.dropout, pass.train)));
        pass.record(|| name.clone(), || x.transpose(0, 1));
        x
    }
}

/// `AgentFormerDecoderLayer`, post-norm: self-attention (block-causal, `generate_ar_mask`, in the
/// decoders; unmasked in the Euclidean future encoder), cross-attention on the memory (its mask
/// is the all-zero `agent_mask`, i.e. none), FFN, each followed by dropout, the residual and a
/// LayerNorm.
#[derive(Debug)]
pub(crate) struct DecoderLayer {
    self_attn: AgentAwareAttention,
    multihead_attn: AgentAwareAttention,
    feed_forward: FeedForward,
    norm1: nn::LayerNorm,
    norm2: nn::LayerNorm,
    norm3: nn::LayerNorm,
    dropout: f64,
    name: String,
}

impl DecoderLayer {
    fn new(at: &At, config: &AgentformerConfig) -> Self {
        let attention =
            |name: &str| AgentAwareAttention::new(&at.path / name, config.model_dim, config.heads, config.dropout);
        Self {
            self_attn: attention("self_attn"),
            multihead_attn: attention("multihead_attn"),
            feed_forward: FeedForward::new(at, config),
            norm1: layer_norm(at, "norm1", config.model_dim),
            norm2: layer_norm(at, "norm2", config.model_dim),
            norm3: layer_norm(at, "norm3", config.model_dim),
            dropout: config.dropout,
            name: at.name.clone(),
        }
    }

    fn parameters(&self) -> Vec<&Tensor> {
        let mut out = self.self_attn.parameters();
        out.extend(self.multihead_attn.parameters());
        out.extend(self.feed_forward.parameters());
        out.extend([&self.norm1, &self.norm2, &self.norm3].into_iter().flat_map(norm_parameters));
        out
    }

    /// The layer on all `Tq` steps at once; `causal` masks block-causally.
    ///
    /// # Shapes
    /// `x`: `(B, Tq·N, D)`, `memory`: `(B or 1, Tk·N, D)` → `(B, Tq·N, D)`.
    pub(crate) fn forward(&self, x: &Tensor, memory: &Tensor, agents: i64, causal: bool, pass: &mut Pass) -> Tensor {
        let (name, p) = (&self.name, self.dropout);
        let attended = self.self_attn.forward(x, None, agents, causal, pass, &format!("{name}.self_attn"));
        pass.record(|| format!("{name}.self_attn.out0"), || attended.transpose(0, 1));
        let x = self.norm1.forward(&(x + dropout(&attended, p, pass.train)));
        let crossed =
            self.multihead_attn.forward(&x, Some(memory), agents, false, pass, &format!("{name}.multihead_attn"));
        pass.record(|| format!("{name}.multihead_attn.out0"), || crossed.transpose(0, 1));
        let x = self.finish(&x, &crossed, pass.train);
        pass.record(|| format!("{name}.out0"), || x.transpose(0, 1));
        x
    }

    /// The cache of one incremental decode: the memory's keys for the cross-attention (computed
    /// once) and, filled step by step, the self-attention keys of the steps so far.
    ///
    /// # Shapes
    /// `memory`: `(B or 1, Tk·N, D)`.
    pub(crate) fn cache(&self, memory: &Tensor) -> LayerCache {
        LayerCache { memory: self.multihead_attn.keys(memory), steps: None }
    }

    /// The layer on one new step (KV caching, block-causal): equal to that step's block of
    /// [`DecoderLayer::forward`] with `causal` over all steps so far, when the earlier steps'
    /// inputs are the same and dropout is off.
    ///
    /// # Shapes
    /// `x`: `(B, N, D)` → `(B, N, D)`.
    pub(crate) fn step(&self, x: &Tensor, cache: &mut LayerCache, agents: i64, train: bool) -> Tensor {
        let attended = self.self_attn.step(x, &mut cache.steps, agents, train);
        let x = self.norm1.forward(&(x + dropout(&attended, self.dropout, train)));
        let crossed = self.multihead_attn.attend_keys(&x, &cache.memory, agents, train);
        self.finish(&x, &crossed, train)
    }

    /// After the cross-attention: its residual and LayerNorm, then the FFN block.
    fn finish(&self, x: &Tensor, crossed: &Tensor, train: bool) -> Tensor {
        let p = self.dropout;
        let x = self.norm2.forward(&(x + dropout(crossed, p, train)));
        self.norm3.forward(&(&x + dropout(&self.feed_forward.forward(&x, train), p, train)))
    }
}

/// What [`DecoderLayer::step`] keeps between the steps of one decode.
#[derive(Debug)]
pub(crate) struct LayerCache {
    memory: Keys,
    steps: Option<Keys>,
}

/// `tf_encoder.layers.*` under `at`: `config.encoder_layers` encoder layers, starting as copies.
fn encoder_stack(at: &At, config: &AgentformerConfig) -> Vec<EncoderLayer> {
    let layers_at = at.sub("tf_encoder").sub("layers");
    let layers: Vec<EncoderLayer> =
        (0..config.encoder_layers).map(|i| EncoderLayer::new(&layers_at.sub(i), config)).collect();
    clone_first_layer(&layers, EncoderLayer::parameters);
    layers
}

/// `tf_decoder.layers.*` under `at`: `config.decoder_layers` decoder layers, starting as copies.
pub(crate) fn decoder_stack(at: &At, config: &AgentformerConfig) -> Vec<DecoderLayer> {
    let layers_at = at.sub("tf_decoder").sub("layers");
    let layers: Vec<DecoderLayer> =
        (0..config.decoder_layers).map(|i| DecoderLayer::new(&layers_at.sub(i), config)).collect();
    clone_first_layer(&layers, DecoderLayer::parameters);
    layers
}

/// `initialize_weights`: N(0, 0.01) weights, zero bias.
pub(crate) fn small_normal_linear(path: nn::Path, c_in: i64, c_out: i64) -> nn::Linear {
    let init = nn::LinearConfig {
        ws_init: nn::Init::Randn { mean: 0.0, stdev: 0.01 },
        bs_init: Some(nn::Init::Const(0.0)),
        bias: true,
    };
    nn::linear(path, c_in, c_out, init)
}

/// `ContextEncoder`: each input vector of width `input_dim` is a token (the ET bridge's scalars,
/// `input_dim = 1`; the Euclidean model's `[p − o; v]`, 4).
#[derive(Debug)]
pub(crate) struct ContextEncoder {
    input_fc: nn::Linear,
    pos_encoder: PositionalEncoding,
    layers: Vec<EncoderLayer>,
}

impl ContextEncoder {
    pub(crate) fn new(at: &At, config: &AgentformerConfig, input_dim: i64) -> Self {
        let layers = encoder_stack(at, config);
        Self {
            input_fc: linear(&at.path / "input_fc", input_dim, config.model_dim, true),
            pos_encoder: PositionalEncoding::new(&at.sub("pos_encoder"), config),
            layers,
        }
    }

    /// The weights' kind (what the input must have).
    pub(crate) fn kind(&self) -> Kind {
        self.input_fc.ws.kind()
    }

    /// The official `context_enc`. No mask: the official one is `agent_mask` (all zeros) tiled,
    /// and adding zeros changes nothing.
    ///
    /// # Shapes
    /// `x`: `(T, N, input_dim)` → `(1, T·N, D)`, token `t·N + n`.
    pub(crate) fn forward(&self, x: &Tensor, pass: &mut Pass) -> Tensor {
        let size = x.size();
        let (steps, agents) = (size[0], size[1]);
        let tokens = self.input_fc.forward(&x.reshape([steps * agents, size[2]]));
        pass.record(|| "context_encoder.input_fc".into(), || tokens.shallow_clone());
        let mut h = self.pos_encoder.forward(&tokens.view([1, steps, agents, -1]), 0, steps, pass.train);
        pass.record(|| "context_encoder.pos_encoder".into(), || h.transpose(0, 1));
        for layer in &self.layers {
            h = layer.forward(&h, agents, pass);
        }
        pass.record(|| "context_encoder.tf_encoder".into(), || h.transpose(0, 1));
        h
    }
}

/// `FutureDecoder` in batch mode with `nz = 0`, as one pass over `steps` tokens per agent.
#[derive(Debug)]
pub(crate) struct FutureDecoder {
    input_fc: nn::Linear,
    pos_encoder: PositionalEncoding,
    layers: Vec<DecoderLayer>,
    out_fc: nn::Linear,
}

impl FutureDecoder {
    /// `forecast` = S outputs per token.
    pub(crate) fn new(at: &At, config: &AgentformerConfig, forecast: i64) -> Self {
        let layers = decoder_stack(at, config);
        Self {
            input_fc: linear(&at.path / "input_fc", 1, config.model_dim, true),
            pos_encoder: PositionalEncoding::new(&at.sub("pos_encoder"), config),
            layers,
            out_fc: small_normal_linear(&at.path / "out_fc", config.model_dim, forecast),
        }
    }

    /// The official decoding pass that decodes `steps` tokens per agent, all with the input
    /// `dec_in` (`steps = k` is the output; why one pass suffices: `EtAgentformer::decode_pass`).
    /// `input_fc(dec_in)` is computed once per agent and broadcast over the steps.
    ///
    /// # Shapes
    /// `dec_in`: `(N)`, `memory`: `(1, T·N, D)` → `(steps, N, S)`.
    pub(crate) fn forward(&self, dec_in: &Tensor, memory: &Tensor, steps: i64, pass: &mut Pass) -> Tensor {
        let agents = dec_in.size()[0];
        pass.suffix = format!("@{}", steps - 1);
        let x = self.input_fc.forward(&dec_in.view([1, 1, agents, 1])); // (1, 1, N, D)
        pass.record(
            || "future_decoder.input_fc".into(),
            || x.expand([1, steps, agents, -1], false).reshape([steps * agents, -1]),
        );
        let mut h = self.pos_encoder.forward(&x, 0, steps, pass.train);
        pass.record(|| "future_decoder.pos_encoder".into(), || h.transpose(0, 1));
        for layer in &self.layers {
            h = layer.forward(&h, memory, agents, true, pass);
        }
        pass.record(|| "future_decoder.tf_decoder.out0".into(), || h.transpose(0, 1));
        let out = self.out_fc.forward(&h.squeeze_dim(0));
        pass.record(|| "future_decoder.out_fc".into(), || out.shallow_clone());
        pass.suffix.clear();
        out.view([steps, agents, -1])
    }
}
