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
//!
//! With a [`ScenePacking`] (the ET bridge's `scene_attention`), each scene of a collated batch
//! attends only within itself: the projections still run on the whole batch at once, and only
//! the attention proper runs on groups of scenes packed side by side along the batch axis.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::rc::Rc;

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
        self.output(&self.attend(&heads, agents, None, train).0)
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
        self.out_proj.forward(&merge_heads(heads))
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
        let (q, q_self) = (q * scaling, q_self * scaling);
        let Some(scenes) = pass.scenes.clone() else {
            let heads = Heads {
                q: self.split(&q),
                k: self.split(&k),
                v: self.split(&v),
                q_self: self.split(&q_self),
                k_self: self.split(&k_self),
            };
            let (out, weights) = self.attend_grid(&heads, agents, causal, pass.train);
            if let Some(weights) = weights {
                pass.record(|| format!("{name}.out1"), || weights.mean_dim(1, false, Kind::Float));
            }
            return self.output(&out);
        };
        // Within each scene: the attention proper on each group of packed scenes.
        let (query_steps, key_steps) = (tokens / agents, key.size()[1] / agents);
        let [q, q_self] = [q, q_self].map(|x| scenes.pack(&x, query_steps));
        let [k, v, k_self] = [k, v, k_self].map(|x| scenes.pack(&x, key_steps));
        let keys_grid = scenes.grid(key_steps);
        let parts: Vec<Tensor> = (0..scenes.groups.len())
            .map(|g| {
                let heads = Heads {
                    q: self.split(&q[g]),
                    k: self.split(&k[g]),
                    v: self.split(&v[g]),
                    q_self: self.split(&q_self[g]),
                    k_self: self.split(&k_self[g]),
                };
                // Causal: one call with the later steps masked. On packed scenes the logits are
                // few and the calls' overhead dominates, unlike the whole batch's blocks.
                let hidden = if causal { Some(&keys_grid.causal[g]) } else { keys_grid.padding[g].as_ref() };
                merge_heads(&self.attend(&heads, scenes.groups[g].widest, hidden, pass.train).0)
            })
            .collect();
        self.out_proj.forward(&scenes.unpack(&parts, query_steps))
    }

    /// [`attend`](Self::attend) on the whole batch's `(T, N)` grid, block-causal or not; the
    /// weights only when not causal.
    ///
    /// # Shapes
    /// As [`attend`](Self::attend), `Tq = Tk` when causal.
    fn attend_grid(&self, heads: &Heads, agents: i64, causal: bool, train: bool) -> (Tensor, Option<Tensor>) {
        if !causal {
            let (out, weights) = self.attend(heads, agents, None, train);
            return (out, Some(weights));
        }
        let blocks: Vec<Tensor> = (0..heads.q.size()[2] / agents)
            .map(|t| self.attend(&heads.causal_block(t, agents), agents, None, train).0)
            .collect();
        (Tensor::cat(&blocks, 2), None)
    }

    /// Agent-aware attention of every query of `heads` on every key not marked in `hidden`:
    /// the output before `out_proj`, and the attention weights (after dropout).
    ///
    /// Keys of batch 1 serve every query batch without being expanded to it: the `r = B / B_k`
    /// query batches that share a batch of keys become the rows of one product per head (the
    /// logits live as `(B_k, H, r, Lq, Lk)`), where a broadcasting `matmul` would copy the keys
    /// and values `r` times in every call. Dropout draws its mask in the `(B, H, Lq, Lk)` order
    /// all the same, so the draws do not depend on the layout.
    ///
    /// # Shapes
    /// `heads`: queries `(B, H, Tq·N, d)`, keys and values `(B or 1, H, Tk·N, d)`, `hidden`
    /// broadcasting to `(B, H, Tq·N, Tk·N)` → `(B, H, Tq·N, d)`, `(B, H, Tq·N, Tk·N)`.
    fn attend(&self, heads: &Heads, agents: i64, hidden: Option<&Tensor>, train: bool) -> (Tensor, Tensor) {
        let size = heads.q.size();
        let (b, h, lq, head_dim, lk) = (size[0], size[1], size[2], size[3], heads.k.size()[2]);
        let (bk, tq, tk) = (heads.k.size()[0], lq / agents, lk / agents);
        let r = b / bk;
        // (B, H, Lq, d) → (B_k, H, r·Lq, d); a view when r = 1.
        let rows = heads.q.view([bk, r, h, lq, head_dim]).transpose(1, 2).reshape([bk, h, r * lq, head_dim]);
        let others = rows.matmul(&heads.k.transpose(2, 3)); // (B_k, H, r·Lq, Lk)
        // Each agent's own tokens: q_self (B, H, Tq·N, d) → (B_k, H, N, r·Tq, d), k_self → (B_k, H, N, Tk, d).
        let own_rows = heads.q_self.view([bk, r, h, tq, agents, head_dim]).permute([0, 2, 4, 1, 3, 5]).reshape([
            bk,
            h,
            agents,
            r * tq,
            head_dim,
        ]);
        let own_keys = heads.k_self.view([bk, h, tk, agents, head_dim]).permute([0, 1, 3, 2, 4]);
        let own = own_rows.matmul(&own_keys.transpose(3, 4)).view([bk, h, agents, r, tq, tk]);
        // M selects the same-agent pairs: the diagonal of the two agent axes. Written in place,
        // so no logits-sized copy is made in the forward pass.
        let logits = others.view(&[bk, h, r, tq, agents, tk, agents][..]);
        logits.diagonal(0, 4, 6).copy_(&own.permute([0, 1, 3, 4, 5, 2]));
        let logits = logits.view([bk, h, r, lq, lk]);
        // Every scene has a real agent at step 0, so no query loses all its keys (no 0/0 in
        // the softmax).
        let logits = match hidden {
            Some(hidden) => {
                let s = hidden.size();
                let hidden = if s[0] == 1 {
                    hidden.unsqueeze(2)
                } else {
                    hidden.view([bk, r, s[1], s[2], s[3]]).transpose(1, 2)
                };
                logits.masked_fill(&hidden, f64::NEG_INFINITY)
            }
            None => logits,
        };
        let probs = logits.softmax(-1, Kind::Float);
        // The mask in the (B_k, r, H, …) order, i.e. (B, H, …); the product keeps probs' layout.
        let (weights, scale) = drop_unscaled(&probs.transpose(1, 2), self.dropout, train);
        let out = weights.transpose(1, 2).reshape([bk, h, r * lq, lk]).matmul(&heads.v); // (B_k, H, r·Lq, d)
        let out = out.view([bk, h, r, lq, head_dim]).transpose(1, 2).reshape([b, h, lq, head_dim]);
        // Dropout's 1/(1 − p) applied to the (B, H, Lq, d) output instead of the weights. B_k = 1
        // whenever r > 1, so the weights' reshape is a view.
        (if scale == 1.0 { out } else { out * scale }, weights.reshape([b, h, lq, lk]))
    }
}

/// True where a query of step t meets a key of a later step, on a `(steps, agents)` grid.
///
/// # Shapes
/// → `(1, 1, steps·agents, steps·agents)`, boolean.
fn causal_mask(steps: i64, agents: i64, device: tch::Device) -> Tensor {
    let step = Tensor::arange(steps, (Kind::Int64, device)).repeat_interleave_self_int(agents, 0, None);
    step.unsqueeze(0).gt_tensor(&step.unsqueeze(1)).view([1, 1, steps * agents, steps * agents])
}

/// `(B, H, L, d)` → the heads concatenated, `(B, L, H·d)`.
fn merge_heads(heads: &Tensor) -> Tensor {
    let size = heads.size();
    heads.transpose(1, 2).reshape([size[0], size[2], size[1] * size[3]])
}

/// The scenes of a collated batch packed side by side for attention within each scene.
///
/// Scenes go into groups by size (1, 2, 3–4, 5–8, …: each power-of-two bucket), and on a group's
/// packed grid `(S, T, W)` scene `s` holds its `nₛ` agents in the first slots and repeats its
/// last agent in the other `W − nₛ` (W = the group's widest scene), whose keys are masked out.
/// Every scene of a group has more than W/2 agents, so padding at most doubles its tokens and
/// quadruples its logits, however unequal the batch's scenes are (one pack of all scenes would
/// cost S·(8·W)² logits, more than the reference's (8·Σnᵢ)² when one scene is large).
///
/// Packing gathers tokens from the batch's `(1, T·N, D)` grid and unpacking gathers the real
/// slots back, so a padded slot gets no gradient: its key has zero weight and its query's output
/// is dropped.
#[derive(Debug)]
pub(crate) struct ScenePacking {
    groups: Vec<SceneGroup>,
    /// N, the batch's agents.
    agents: i64,
    device: tch::Device,
    /// The index and mask tensors by step count, built on first use: every attention layer of a
    /// pass asks for the same one or two.
    grids: RefCell<BTreeMap<i64, Rc<Grid>>>,
}

/// What packing a `(steps, N)` grid takes, as tensors on the batch's device.
#[derive(Debug)]
struct Grid {
    /// [`ScenePacking::gather_index`].
    gather: Tensor,
    /// [`ScenePacking::scatter_index`].
    scatter: Tensor,
    /// Per group, its [padded keys](ScenePacking::padding_mask).
    padding: Vec<Option<Tensor>>,
    /// Per group, the keys a causal query may not see: padded, or of a later step.
    ///
    /// # Shapes
    /// Each `(S or 1, 1, steps·W, steps·W)`, boolean.
    causal: Vec<Tensor>,
}

/// Scenes packed together: where each starts in the batch, its agents, and W.
#[derive(Debug)]
pub(crate) struct SceneGroup {
    firsts: Vec<i64>,
    sizes: Vec<i64>,
    widest: i64,
}

impl ScenePacking {
    /// The packing of scenes of `sizes` agents (empty scenes are skipped); `None` when fewer
    /// than two scenes have agents, where attention over the whole batch is already within the
    /// scene.
    pub(crate) fn new(sizes: &[i64], device: tch::Device) -> Option<Self> {
        let mut by_bucket = BTreeMap::<u64, SceneGroup>::new();
        let (mut first, mut scenes) = (0, 0);
        for &size in sizes {
            if size > 0 {
                let group = by_bucket.entry((size as u64).next_power_of_two()).or_insert(SceneGroup {
                    firsts: Vec::new(),
                    sizes: Vec::new(),
                    widest: 0,
                });
                group.firsts.push(first);
                group.sizes.push(size);
                group.widest = group.widest.max(size);
                scenes += 1;
            }
            first += size.max(0);
        }
        (scenes >= 2).then(|| Self {
            groups: by_bucket.into_values().collect(),
            agents: first,
            device,
            grids: RefCell::default(),
        })
    }

    /// The tensors of a `(steps, N)` grid (cached).
    fn grid(&self, steps: i64) -> Rc<Grid> {
        let build = || {
            let index = |values: Vec<i64>| Tensor::from_slice(&values).to_device(self.device);
            let padding: Vec<Option<Tensor>> = self.groups.iter().map(|g| self.padding_mask(g, steps)).collect();
            let causal = self
                .groups
                .iter()
                .zip(&padding)
                .map(|(group, padded)| {
                    let later = causal_mask(steps, group.widest, self.device);
                    padded.as_ref().map_or_else(|| later.shallow_clone(), |padded| padded.logical_or(&later))
                })
                .collect();
            Rc::new(Grid {
                gather: index(self.gather_index(steps)),
                scatter: index(self.scatter_index(steps)),
                padding,
                causal,
            })
        };
        self.grids.borrow_mut().entry(steps).or_insert_with(build).clone()
    }

    /// For each slot of every group's packed grid `(S, steps, W)`, group after group, its token
    /// in the batch's `(steps, N)` grid.
    fn gather_index(&self, steps: i64) -> Vec<i64> {
        let mut index = Vec::new();
        for group in &self.groups {
            for (&first, &size) in group.firsts.iter().zip(&group.sizes) {
                for t in 0..steps {
                    index.extend((0..group.widest).map(|slot| t * self.agents + first + slot.min(size - 1)));
                }
            }
        }
        index
    }

    /// For each token of the batch's `(steps, N)` grid, its slot in the groups' packed grids laid
    /// end to end.
    fn scatter_index(&self, steps: i64) -> Vec<i64> {
        let mut index = vec![0; (steps * self.agents) as usize];
        let mut packed = 0;
        for group in &self.groups {
            for (&first, &size) in group.firsts.iter().zip(&group.sizes) {
                for t in 0..steps {
                    for slot in 0..size {
                        index[(t * self.agents + first + slot) as usize] = packed + t * group.widest + slot;
                    }
                }
                packed += steps * group.widest;
            }
        }
        index
    }

    /// True at the padded keys of `group`'s packed grid; `None` when none of its scenes is padded.
    ///
    /// # Shapes
    /// → `(S, 1, 1, steps·W)`, boolean.
    fn padding_mask(&self, group: &SceneGroup, steps: i64) -> Option<Tensor> {
        if group.sizes.iter().all(|&size| size == group.widest) {
            return None;
        }
        let padded: Vec<bool> = group
            .sizes
            .iter()
            .flat_map(|&size| (0..steps).flat_map(move |_| (0..group.widest).map(move |slot| slot >= size)))
            .collect();
        let scenes = group.sizes.len() as i64;
        Some(Tensor::from_slice(&padded).to_device(self.device).view([scenes, 1, 1, steps * group.widest]))
    }

    /// One tensor per group.
    ///
    /// # Shapes
    /// `(1, steps·N, D)` → each `(S, steps·W, D)`.
    fn pack(&self, x: &Tensor, steps: i64) -> Vec<Tensor> {
        let dim = x.size()[2];
        let packed = x.index_select(1, &self.grid(steps).gather);
        let mut start = 0;
        self.groups
            .iter()
            .map(|group| {
                let (scenes, len) = (group.sizes.len() as i64, steps * group.widest);
                let part = packed.narrow(1, start, scenes * len).view([scenes, len, dim]);
                start += scenes * len;
                part
            })
            .collect()
    }

    /// # Shapes
    /// each `(S, steps·W, D)` → `(1, steps·N, D)`.
    fn unpack(&self, parts: &[Tensor], steps: i64) -> Tensor {
        let flat: Vec<Tensor> = parts.iter().map(|part| part.reshape([1, -1, part.size()[2]])).collect();
        Tensor::cat(&flat, 1).index_select(1, &self.grid(steps).scatter)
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

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn scenes_are_grouped_by_power_of_two_size_and_unpacking_undoes_packing() {
        let packing = ScenePacking::new(&[1, 5, 0, 2, 3, 8, 4], Device::Cpu).expect("several scenes");
        let groups: Vec<(Vec<i64>, Vec<i64>, i64)> =
            packing.groups.iter().map(|g| (g.firsts.clone(), g.sizes.clone(), g.widest)).collect();
        let expected =
            [(vec![0], vec![1], 1), (vec![6], vec![2], 2), (vec![8, 19], vec![3, 4], 4), (vec![1, 11], vec![5, 8], 8)];
        assert_eq!(groups, expected.to_vec());
        assert_eq!(packing.agents, 23);
        let steps = 3;
        let x = Tensor::randn([1, steps * 23, 4], (Kind::Float, Device::Cpu));
        let parts = packing.pack(&x, steps);
        let shapes: Vec<Vec<i64>> = parts.iter().map(Tensor::size).collect();
        assert_eq!(shapes, [vec![1, 3, 4], vec![1, 6, 4], vec![2, 12, 4], vec![2, 24, 4]]);
        // Scene 4 (3 agents, first at 8) in the third group: step 1, slot 2 is agent 10; slot 3 repeats it.
        let token = |t: i64, agent: i64| x.select(1, t * 23 + agent);
        assert!(parts[2].get(0).select(0, 4 + 2).equal(&token(1, 10).squeeze()));
        assert!(parts[2].get(0).select(0, 4 + 3).equal(&token(1, 10).squeeze()));
        assert!(packing.unpack(&parts, steps).equal(&x));
        let mask = packing.padding_mask(&packing.groups[2], steps).expect("padded");
        assert_eq!(mask.size(), [2, 1, 1, 12]);
        assert_eq!(mask.sum(Kind::Int64).int64_value(&[]), 3, "one padded slot of scene 4 per step");
        assert!(packing.padding_mask(&packing.groups[0], steps).is_none());
        // Built once per step count; a causal query sees neither a padded key nor a later step.
        let grid = packing.grid(steps);
        assert!(Rc::ptr_eq(&grid, &packing.grid(steps)));
        let causal = &grid.causal[2];
        assert_eq!(causal.size(), [2, 1, 12, 12]);
        let later = causal_mask(steps, 4, Device::Cpu);
        assert!(causal.equal(&mask.logical_or(&later)));
        assert!(grid.causal[0].equal(&causal_mask(steps, 1, Device::Cpu)), "unpadded: only the later steps");
        assert!(ScenePacking::new(&[0, 4, 0], Device::Cpu).is_none(), "one scene needs no packing");
    }

    /// Keys of batch 1 against the same keys copied to the queries' batch (the layout a
    /// broadcasting product would make): the same outputs, the same dropout draws, the same
    /// gradients, with and without hidden keys.
    #[test]
    fn keys_of_batch_one_serve_every_query_batch_as_copies_of_them_would() {
        let _generator = crate::GENERATOR_LOCK.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        tch::manual_seed(3);
        let (batch, agents, dim) = (3, 5, 16);
        let vars = nn::VarStore::new(Device::Cpu);
        let attention = AgentAwareAttention::new(vars.root(), dim, 4, 0.25);
        let query = Tensor::randn([batch, 2 * agents, dim], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let memory = Tensor::randn([1, 4 * agents, dim], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let heads_on = |memory: &Tensor| {
            let keys = attention.keys(memory);
            let (q, q_self) = attention.queries(&query);
            Heads { q, k: keys.k, v: keys.v, q_self, k_self: keys.k_self }
        };
        // Each query batch hides other keys of the later steps; no query loses step 0.
        let hidden = Tensor::rand([batch, 1, 2 * agents, 4 * agents], (Kind::Float, Device::Cpu))
            .gt(0.6)
            .logical_and(&Tensor::arange(4 * agents, (Kind::Int64, Device::Cpu)).ge(agents).view([1, 1, 1, -1]));
        for (train, hidden) in [(false, None), (true, None), (false, Some(&hidden)), (true, Some(&hidden))] {
            let run = |memory: &Tensor| {
                tch::manual_seed(11);
                let (out, weights) = attention.attend(&heads_on(memory), agents, hidden, train);
                let grads = Tensor::run_backward(&[out.square().sum(Kind::Float)], &[&query, memory], false, false);
                (out, weights, grads)
            };
            let (shared, shared_weights, shared_grads) = run(&memory);
            let copied = memory.expand([batch, 4 * agents, dim], false).contiguous();
            let (copies, copies_weights, copies_grads) = run(&copied);
            let gap = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]);
            assert_eq!(shared.size(), [batch, 4, 2 * agents, dim / 4]);
            assert!(gap(&shared, &copies) < 1e-6, "outputs, train {train}, hidden {}", hidden.is_some());
            assert!(gap(&shared_weights, &copies_weights) < 1e-6, "weights, train {train}");
            assert!(shared_weights.eq(0.0).equal(&copies_weights.eq(0.0)), "the same keys dropped or hidden");
            assert!(gap(&shared_grads[0], &copies_grads[0]) < 1e-5, "query gradients, train {train}");
            // The copies' gradients are the shared memory's, once per query batch.
            assert!(gap(&shared_grads[1], &copies_grads[1].sum_dim_intlist(0, true, Kind::Float)) < 1e-5);
        }
    }
}
