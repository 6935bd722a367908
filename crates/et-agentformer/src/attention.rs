//! AgentFormer's agent-aware attention (reference §3.5), batched over heads, on a token grid.
//!
//! Tokens are laid out time-major on a `(T, N)` grid: token `t·N + n` is agent `n` at step `t`.
//! The official logits are `(q kᵀ)·(1 − M) + (q_self k_selfᵀ)·M` with `M[i, j] = 1` iff tokens `i`
//! and `j` belong to the same agent. On the grid, viewed as `(H, Tq, N, Tk, N)`, `M` is the
//! diagonal over the two agent axes, so the port computes the same-agent term only per agent
//! (`(H, N, Tq, Tk)`, N times fewer products than the dense `q_self k_selfᵀ`) and writes it onto
//! that diagonal of the dense `q kᵀ`. Selecting by `M` gives the same values as the official
//! blend (`x·1 + y·0 = x` for finite logits) and the same gradients.
//!
//! Every call carries a leading batch axis B (the original's: the samples of one scene; 1 in the
//! ET bridge), and keys of batch 1 broadcast over it, so one memory serves all samples. For
//! incremental decoding the keys can be computed once ([`AgentAwareAttention::keys`]) and grown
//! step by step ([`AgentAwareAttention::step`]).

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::Pass;
use crate::dropout::drop_unscaled;

/// `AgentAwareAttention(d_model, nhead, dropout)` with `sep_attn` and without the Gaussian kernel.
#[derive(Debug)]
pub(crate) struct AgentAwareAttention {
    /// Packed q, k, v projection `(3D, D)`.
    in_proj_weight: Tensor,
    /// `(3D)`.
    in_proj_bias: Tensor,
    /// Packed q_self, k_self projection `(2D, D)`.
    in_proj_weight_self: Tensor,
    /// `(2D)`.
    in_proj_bias_self: Tensor,
    out_proj: nn::Linear,
    heads: i64,
    dropout: f64,
}

/// `xavier_uniform_` of a `(fan_out, fan_in)` weight: U(±√(6 / (fan_in + fan_out))).
fn xavier_uniform(fan_out: i64, fan_in: i64) -> nn::Init {
    let bound = (6.0 / (fan_in + fan_out) as f64).sqrt();
    nn::Init::Uniform { lo: -bound, up: bound }
}

impl AgentAwareAttention {
    /// The official initialisation: xavier-uniform in-projections (both packs), zero in-projection
    /// biases, `out_proj` with `Linear`'s default weight and a zero bias.
    pub(crate) fn new(path: nn::Path, dim: i64, heads: i64, dropout: f64) -> Self {
        let zero = nn::Init::Const(0.0);
        let out_proj = nn::linear(
            &path / "out_proj",
            dim,
            dim,
            nn::LinearConfig { ws_init: et_backbone::layers::default_init(dim), bs_init: Some(zero), bias: true },
        );
        Self {
            in_proj_weight: path.var("in_proj_weight", &[3 * dim, dim], xavier_uniform(3 * dim, dim)),
            in_proj_bias: path.var("in_proj_bias", &[3 * dim], zero),
            in_proj_weight_self: path.var("in_proj_weight_self", &[2 * dim, dim], xavier_uniform(2 * dim, dim)),
            in_proj_bias_self: path.var("in_proj_bias_self", &[2 * dim], zero),
            out_proj,
            heads,
            dropout,
        }
    }

    /// Every parameter, in a fixed order (to clone a layer's initial values).
    pub(crate) fn parameters(&self) -> Vec<&Tensor> {
        let mut out =
            vec![&self.in_proj_weight, &self.in_proj_bias, &self.in_proj_weight_self, &self.in_proj_bias_self];
        out.push(&self.out_proj.ws);
        out.extend(self.out_proj.bs.as_ref());
        out
    }

    /// Rows `[start, start + len)` of a packed projection applied to `x`.
    fn project(x: &Tensor, weight: &Tensor, bias: &Tensor, start: i64, len: i64) -> Tensor {
        x.linear(&weight.narrow(0, start, len), Some(bias.narrow(0, start, len)))
    }

    /// `(B, L, D)` → `(B, H, L, d)`: one batched product over the heads.
    fn split(&self, x: &Tensor) -> Tensor {
        let size = x.size();
        x.view([size[0], size[1], self.heads, size[2] / self.heads]).transpose(1, 2)
    }

    /// q and q_self of `query`, scaled by 1/√d, split into heads.
    fn queries(&self, query: &Tensor) -> (Tensor, Tensor) {
        let dim = query.size()[2];
        let scaling = ((dim / self.heads) as f64).powf(-0.5);
        let q = Self::project(query, &self.in_proj_weight, &self.in_proj_bias, 0, dim);
        let q_self = Self::project(query, &self.in_proj_weight_self, &self.in_proj_bias_self, 0, dim);
        (self.split(&(q * scaling)), self.split(&(q_self * scaling)))
    }

    /// k, v and k_self of `source`, split into heads: what a later query attends to, computed
    /// once (the cross-attention memory of a whole decode, or one decoder step's new tokens).
    ///
    /// # Shapes
    /// `source`: `(B, Lk, D)` → each `(B, H, Lk, d)`.
    pub(crate) fn keys(&self, source: &Tensor) -> Keys {
        let dim = source.size()[2];
        let kv = Self::project(source, &self.in_proj_weight, &self.in_proj_bias, dim, 2 * dim).chunk(2, -1);
        let k_self = Self::project(source, &self.in_proj_weight_self, &self.in_proj_bias_self, dim, dim);
        Keys { k: self.split(&kv[0]), v: self.split(&kv[1]), k_self: self.split(&k_self) }
    }

    /// Attention of every query of `query` on all of `keys`, then `out_proj`. `keys` of batch 1
    /// broadcast over the queries' batch (one memory for all samples).
    ///
    /// # Shapes
    /// `query`: `(B, Tq·N, D)`, `keys`: `(B or 1, H, Tk·N, d)` → `(B, Tq·N, D)`.
    pub(crate) fn attend_keys(&self, query: &Tensor, keys: &Keys, agents: i64, train: bool) -> Tensor {
        let (q, q_self) = self.queries(query);
        let heads = Heads {
            q,
            k: keys.k.shallow_clone(),
            v: keys.v.shallow_clone(),
            q_self,
            k_self: keys.k_self.shallow_clone(),
        };
        self.output(&self.attend(&heads, agents, train).0)
    }

    /// One incremental step of the decoder's block-causal self-attention (KV caching): the new
    /// step's N tokens attend to the cached keys of the earlier steps and to their own, and their
    /// keys join the cache. Block-causal attention lets no earlier token see a later one, so
    /// this equals the new block of a full re-encoding whenever the earlier blocks' inputs are
    /// unchanged and dropout is off.
    ///
    /// # Shapes
    /// `x`: `(B, N, D)`, `cache`: `(B, H, t·N, d)` each (`None` at t = 0) → `(B, N, D)`.
    pub(crate) fn step(&self, x: &Tensor, cache: &mut Option<Keys>, agents: i64, train: bool) -> Tensor {
        let new = self.keys(x);
        let all = match cache.take() {
            None => new,
            Some(old) => Keys {
                k: Tensor::cat(&[old.k, new.k], 2),
                v: Tensor::cat(&[old.v, new.v], 2),
                k_self: Tensor::cat(&[old.k_self, new.k_self], 2),
            },
        };
        let out = self.attend_keys(x, &all, agents, train);
        *cache = Some(all);
        out
    }

    /// `(B, H, Lq, d)` → `out_proj` of the heads concatenated, `(B, Lq, D)`.
    fn output(&self, heads: &Tensor) -> Tensor {
        let size = heads.size();
        self.out_proj.forward(&heads.transpose(1, 2).reshape([size[0], size[2], size[1] * size[3]]))
    }

    /// Self-attention (`memory = None`: q, k, v, q_self, k_self all from `query`, as the official
    /// `torch.equal(query, key)` branch) or cross-attention (q, q_self from `query`; k, v, k_self
    /// from `memory`). Which one is fixed by the caller's structure, so no `torch.equal` is needed:
    /// the decoder's 6·N queries can never equal the encoder's 8·N memory rows.
    ///
    /// `causal` is the decoder's `generate_ar_mask`: query step `t` sees key steps `0..=t` only.
    /// Rather than adding −∞ to the other logits (whose softmax weights are exactly 0, and whose
    /// dropout and products are wasted), each query step attends to its visible keys alone: the
    /// same weights on the visible keys, 15/36 fewer logits at k = 6. Non-causal attention
    /// records its head-averaged weights as `<name>.out1` in a traced `pass`.
    ///
    /// The batch axis B is the original's (samples of one scene); a `memory` of batch 1 is
    /// shared by every query batch.
    ///
    /// # Shapes
    /// `query`: `(B, Tq·N, D)`, `memory`: `(B or 1, Tk·N, D)` (`Tk = Tq` when causal) →
    /// `(B, Tq·N, D)`.
    pub(crate) fn forward(
        &self,
        query: &Tensor,
        memory: Option<&Tensor>,
        agents: i64,
        causal: bool,
        pass: &mut Pass,
        name: &str,
    ) -> Tensor {
        let (tokens, dim) = (query.size()[1], query.size()[2]);
        let head_dim = dim / self.heads;
        let key = memory.unwrap_or(query);
        let (q, k, v) = if memory.is_none() {
            let qkv = query.linear(&self.in_proj_weight, Some(&self.in_proj_bias)).chunk(3, -1);
            (qkv[0].shallow_clone(), qkv[1].shallow_clone(), qkv[2].shallow_clone())
        } else {
            let kv = Self::project(key, &self.in_proj_weight, &self.in_proj_bias, dim, 2 * dim).chunk(2, -1);
            (
                Self::project(query, &self.in_proj_weight, &self.in_proj_bias, 0, dim),
                kv[0].shallow_clone(),
                kv[1].shallow_clone(),
            )
        };
        let q_self = Self::project(query, &self.in_proj_weight_self, &self.in_proj_bias_self, 0, dim);
        let k_self = Self::project(key, &self.in_proj_weight_self, &self.in_proj_bias_self, dim, dim);
        let scaling = (head_dim as f64).powf(-0.5);
        let heads = Heads {
            q: self.split(&(q * scaling)),
            k: self.split(&k),
            v: self.split(&v),
            q_self: self.split(&(q_self * scaling)),
            k_self: self.split(&k_self),
        };
        let out = if causal {
            let blocks: Vec<Tensor> = (0..tokens / agents)
                .map(|t| self.attend(&heads.causal_block(t, agents), agents, pass.train).0)
                .collect();
            Tensor::cat(&blocks, 2)
        } else {
            let (out, weights) = self.attend(&heads, agents, pass.train);
            pass.record(|| format!("{name}.out1"), || weights.mean_dim(1, false, Kind::Float));
            out
        };
        self.output(&out)
    }

    /// Agent-aware attention of every query of `heads` on every key: the output before
    /// `out_proj`, and the attention weights (after dropout).
    ///
    /// # Shapes
    /// `heads`: queries `(B, H, Tq·N, d)`, keys and values `(B or 1, H, Tk·N, d)` →
    /// `(B, H, Tq·N, d)`, `(B, H, Tq·N, Tk·N)`.
    fn attend(&self, heads: &Heads, agents: i64, train: bool) -> (Tensor, Tensor) {
        let size = heads.q.size();
        let (b, h, lq, head_dim, lk) = (size[0], size[1], size[2], size[3], heads.k.size()[2]);
        let (tq, tk) = (lq / agents, lk / agents);
        let others = heads.q.matmul(&heads.k.transpose(2, 3)); // (B, H, Lq, Lk)
        // (B, H, T·N, d) → (B, H, N, T, d): each agent's own tokens.
        let per_agent =
            |t: &Tensor, steps: i64| t.view([t.size()[0], h, steps, agents, head_dim]).permute([0, 1, 3, 2, 4]);
        let own = per_agent(&heads.q_self, tq).matmul(&per_agent(&heads.k_self, tk).transpose(3, 4)); // (B, H, N, Tq, Tk)
        // M selects the same-agent pairs: the diagonal of the two agent axes. Written in place,
        // so no logits-sized copy is made in the forward pass.
        let logits = others.view([b, h, tq, agents, tk, agents]);
        logits.diagonal(0, 3, 5).copy_(&own.permute([0, 1, 3, 4, 2]));
        let probs = logits.view([b, h, lq, lk]).softmax(-1, Kind::Float);
        let (weights, scale) = drop_unscaled(&probs, self.dropout, train);
        // Dropout's 1/(1 − p) applied to the (B, H, Lq, d) output instead of the weights.
        let out = weights.matmul(&heads.v);
        (if scale == 1.0 { out } else { out * scale }, weights)
    }
}

/// The keys of one attention call, split into heads, each `(B, H, L, d)`, tokens time-major.
#[derive(Debug)]
pub(crate) struct Keys {
    k: Tensor,
    v: Tensor,
    k_self: Tensor,
}

/// The five projections of one attention call, split into heads, each `(B, H, L, d)`, tokens
/// time-major; q and q_self already scaled by 1/√d.
struct Heads {
    q: Tensor,
    k: Tensor,
    v: Tensor,
    q_self: Tensor,
    k_self: Tensor,
}

impl Heads {
    /// Query step `t` (its N tokens) with the key steps `0..=t`.
    fn causal_block(&self, t: i64, agents: i64) -> Self {
        let (query, keys) =
            (|x: &Tensor| x.narrow(2, t * agents, agents), |x: &Tensor| x.narrow(2, 0, (t + 1) * agents));
        Self {
            q: query(&self.q),
            k: keys(&self.k),
            v: keys(&self.v),
            q_self: query(&self.q_self),
            k_self: keys(&self.k_self),
        }
    }
}
