//! SGCN (Shi et al., CVPR 2021) for EigenTrajectory: the ET-space bridge of the reference (§3.3),
//! [`EtSgcn`], an [`et_backbone::Backbone`] registered as `"sgcn"`.
//! [`EuclideanSgcn`] is the original model in coordinate space (bivariate-Gaussian head over
//! displacements; euclidean-baselines.md §2), built from the same blocks.
//!
//! The rows of `X = [C_obs ; o]` play SGCN's time steps (T = k + 2) and each value is a
//! one-dimensional node feature. Dense spatial and temporal self-attention give weighted graphs,
//! asymmetric convolutions turn them into hard masks, a two-branch sparse GCN runs on the masked
//! graphs, and a TCN over the branch output maps the T rows to k, one output channel per anchor.
//!
//! Parity quirks kept on purpose, each named in the code:
//! - the temporal "identity" of the pre-hook is an all-ones `(N, 1, 1)` tensor, so it adds 1 to
//!   *every* entry of the temporal mask (the original SGCN added `eye(T)`); §8 item 7;
//! - attention logits are divided by √64 (the whole embedding width), not √16 (the head depth);
//! - no spatial mask is passed to the spatial attention;
//! - the Conv2d + PReLU fusion of the spatial attention maps feeds only the spatial interaction
//!   mask; the ZeroSoftmax weights the *unfused* attention (the fixture's tensors show it
//!   exactly; §3.3's "A ⊙ mask" leaves it open);
//! - the interaction masks are hard thresholds, `sigmoid(.)` where it exceeds ½, else 0: a
//!   discrete decision (the fixture's smallest margin is 7e-4);
//! - the attention embeddings that the official `SparseWeightedAdjacency` returns are unused
//!   (only traced here);
//! - dropout is 0 in the reference (the official `F.dropout` calls run with their default
//!   `training=True`, a no-op at p = 0); a non-zero [`SgcnConfig::dropout`] applies in train mode
//!   only.
//!
//! (Ours) SGCN is trained sequenced, one scene per forward. A batch of several scenes (collated)
//! is run scene by scene and concatenated, so it gives exactly the per-scene results: the
//! asymmetric convolutions slide over pedestrian pairs and the GCN mixes all pedestrians, so a
//! joint pass would couple scenes.
//!
//! (Compiled, not run, by `cargo test`: doctest binaries live outside the rpath that finds
//! libtorch; the crate's tests run the same calls.)
//!
//! ```no_run,standalone_crate
//! use et_backbone::{Backbone, EtInput};
//! use et_sgcn::{EtSgcn, SgcnConfig};
//! use tch::{Device, Kind, Tensor, nn::VarStore};
//!
//! let vs = VarStore::new(Device::Cpu);
//! let sgcn = EtSgcn::new(&vs.root(), 6, 20, &SgcnConfig::default());
//! let x = Tensor::randn([8, 4], (Kind::Float, Device::Cpu)); // 6 coefficients + 2 origin rows, 4 pedestrians
//! let input = EtInput { prepared: sgcn.prepare(&x, &[4]), x, scene_sizes: vec![4] };
//! assert_eq!(sgcn.forward(&input, false)?.size(), [6, 4, 20]);
//! # Ok::<(), et_backbone::Error>(())
//! ```

mod euclidean;
mod network;

use std::collections::BTreeMap;

pub use euclidean::{EuclideanGraph, EuclideanSgcn};
pub use network::zero_softmax;

use et_backbone::{Backbone, EtInput};
use network::{Head, SparseGcn, SparseWeightedAdjacency, Trace};
use tch::{Kind, Tensor, nn};

/// The SGCN's own sizes (the time steps, k + 2 → k, and the S output channels come from the ET
/// model). Defaults are the reference's.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SgcnConfig {
    /// Asymmetric convolution layers in each of the spatial and temporal interaction-mask paths.
    pub asymmetric_layers: usize,
    /// Width of the self-attention embedding, query and key; the logits are divided by its square
    /// root (quirk).
    pub attention_dims: i64,
    /// Attention heads (each of depth `attention_dims / heads`); also the channels of the
    /// interaction masks and of the GCN branches.
    pub heads: i64,
    /// Feature width of the sparse graph convolutions and of the TCN's feature axis.
    pub gcn_dims: i64,
    /// TCN layers: one convolution from k + 2 to k channels, then `tcn_layers − 1` residual ones
    /// (≥ 1).
    pub tcn_layers: usize,
    /// Dropout probability after every graph convolution and residual TCN layer (train mode only).
    pub dropout: f64,
}

impl Default for SgcnConfig {
    fn default() -> Self {
        Self { asymmetric_layers: 7, attention_dims: 64, heads: 4, gcn_dims: 16, tcn_layers: 5, dropout: 0.0 }
    }
}

impl SgcnConfig {
    /// Checks the sizes can build a network: positive widths, `heads` dividing `attention_dims`,
    /// at least the first TCN layer, a dropout probability in [0, 1).
    pub fn validate(&self) -> Result<(), String> {
        let widths = [("attention_dims", self.attention_dims), ("heads", self.heads), ("gcn_dims", self.gcn_dims)];
        if let Some((name, value)) = widths.iter().find(|(_, value)| *value <= 0) {
            return Err(format!("{name} must be positive, got {value}"));
        }
        if self.attention_dims % self.heads != 0 {
            return Err(format!(
                "attention_dims ({}) must be a multiple of heads ({})",
                self.attention_dims, self.heads
            ));
        }
        if self.tcn_layers == 0 {
            return Err("tcn_layers must be at least 1 (the k + 2 → k layer)".into());
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(format!("dropout must be in [0, 1), got {}", self.dropout));
        }
        Ok(())
    }
}

/// The pre-hook's inputs of one scene.
#[derive(Debug)]
pub struct SceneGraph {
    /// The graph `X` as `(1, T = k + 2, N, 1)`: T "time steps" of one scalar feature per node.
    pub v: Tensor,
    /// The spatial self-connection `eye(N)` as `(1, N, N)`.
    pub identity_spatial: Tensor,
    /// The temporal "self-connection", all ones `(N, 1, 1)`: it adds 1 to every entry of the
    /// temporal mask (quirk).
    pub identity_temporal: Tensor,
}

impl SceneGraph {
    /// The pre-hook of §3.3 for one scene.
    ///
    /// # Shapes
    /// `x`: `(k + 2, N)` → `v` `(1, k + 2, N, 1)`, `(1, N, N)`, `(N, 1, 1)`.
    pub fn of(x: &Tensor) -> Self {
        let n = x.size()[1];
        let options = (x.kind(), x.device());
        Self {
            v: x.unsqueeze(0).unsqueeze(-1),
            identity_spatial: Tensor::eye(n, options).unsqueeze(0),
            identity_temporal: Tensor::ones([n, 1, 1], options),
        }
    }
}

/// The ET bridge: input `(k + 2, N)`, output `(k, N, S)`. Parameter paths are the official
/// module names under `baseline_model`.
///
/// [`with_head`](Self::with_head) builds the same network on the same input with another output
/// (Table 4's "+ Observed trajectory": the original's `(T_pred, N, 5)` Gaussian head).
#[derive(Debug)]
pub struct EtSgcn {
    adjacency: SparseWeightedAdjacency,
    gcn: SparseGcn,
    head: Head,
    k: i64,
    /// Output rows and channels: `(k, S)` for the bridge.
    output: (i64, i64),
}

impl EtSgcn {
    /// `k` ET coefficients, `samples` anchors (S), with PyTorch's default initialisation
    /// throughout (PReLU slopes 0.25).
    ///
    /// # Panics
    /// If `k` or `samples` is not positive or [`SgcnConfig::validate`] rejects `config` (the
    /// registry validates first).
    pub fn new(path: &nn::Path, k: i64, samples: i64, config: &SgcnConfig) -> Self {
        Self::with_head(path, k, k, samples, config)
    }

    /// The network on the ET input `(k + 2, N)` with an output of `rows` × N × `channels`: the
    /// TCN maps the k + 2 input rows to `rows` and the output layer gives `channels` values
    /// (the bridge: k rows, S channels).
    ///
    /// # Panics
    /// If a size is not positive or [`SgcnConfig::validate`] rejects `config`.
    pub fn with_head(path: &nn::Path, k: i64, rows: i64, channels: i64, config: &SgcnConfig) -> Self {
        assert!(
            k > 0 && rows > 0 && channels > 0,
            "SGCN needs positive sizes, got k = {k}, {rows} output rows of {channels} channels"
        );
        if let Err(message) = config.validate() {
            panic!("invalid SGCN sizes {config:?}: {message}");
        }
        let seq_len = k + 2;
        Self {
            adjacency: SparseWeightedAdjacency::new(path / "sparse_weighted_adjacency_matrices", seq_len, 1, 1, config),
            gcn: SparseGcn::new(path / "stsgcn", 1, config),
            head: Head::new(path, config, seq_len, rows, channels),
            k,
            output: (rows, channels),
        }
    }

    /// One scene's output, checked: for the bridge, the corrections of [`Backbone::forward`].
    ///
    /// # Errors
    /// [`et_backbone::Error::Shape`] unless `x` is float32 `(k + 2, N)`.
    ///
    /// # Shapes
    /// `x`: `(k + 2, N)` → `(rows, N, channels)` ([`with_head`](Self::with_head)).
    pub fn forward_scene(&self, x: &Tensor, train: bool) -> et_backbone::Result<Tensor> {
        self.check_x(x)?;
        Ok(self.scene_forward(x, train, &mut Trace::off()))
    }

    /// Output rows and channels per pedestrian (`(k, S)` for the bridge).
    pub fn output_size(&self) -> (i64, i64) {
        self.output
    }

    /// One scene through the network.
    ///
    /// # Shapes
    /// `x`: `(k + 2, N)` → `(rows, N, channels)`: `(k, N, S)` for the bridge.
    fn scene_forward(&self, x: &Tensor, train: bool, trace: &mut Trace) -> Tensor {
        let graph = SceneGraph::of(x);
        let nodes = graph.v.squeeze_dim(0);
        let (spatial, temporal) = self.adjacency.forward(
            &nodes,
            &nodes.permute([1, 0, 2]),
            &graph.identity_spatial,
            &graph.identity_temporal,
            trace,
        );
        let (st, ts) = self.gcn.forward(&graph.v, &spatial, &temporal, train, trace);
        self.head.forward(&st, &ts, train, trace).permute([1, 0, 2])
    }

    /// The eval-mode forward of one scene, with every intermediate by official module path
    /// (the fixture's `hook.bb.<path>` names without `hook.bb.`).
    ///
    /// # Shapes
    /// `x`: `(k + 2, N)` → `(k, N, S)` and the intermediates.
    pub fn forward_traced(&self, x: &Tensor) -> et_backbone::Result<(Tensor, BTreeMap<String, Tensor>)> {
        let n = self.check_x(x)?;
        self.check_scenes(&[n], n)?;
        let mut trace = Trace::on();
        let out = self.scene_forward(x, false, &mut trace);
        Ok((out, trace.into_tensors()))
    }

    /// Checks `X` is `(k + 2, N)`, float32; returns N.
    fn check_x(&self, x: &Tensor) -> et_backbone::Result<i64> {
        let n = x.size().get(1).copied().unwrap_or(0);
        et_backbone::check_shape(self.name(), "X", x, &[self.k + 2, n])?;
        if x.kind() != Kind::Float {
            return Err(et_backbone::Error::Shape {
                backbone: self.name(),
                tensor: "X",
                got: x.size(),
                expected: format!("float32 (got {:?})", x.kind()),
            });
        }
        Ok(n)
    }

    /// Checks the scene sizes are positive and sum to N.
    fn check_scenes(&self, scene_sizes: &[i64], n: i64) -> et_backbone::Result<()> {
        if scene_sizes.is_empty() || scene_sizes.iter().any(|&s| s <= 0) || scene_sizes.iter().sum::<i64>() != n {
            return Err(et_backbone::Error::Shape {
                backbone: self.name(),
                tensor: "scene_sizes",
                got: scene_sizes.to_vec(),
                expected: format!("positive sizes summing to N = {n}"),
            });
        }
        Ok(())
    }
}

impl Backbone for EtSgcn {
    fn name(&self) -> &'static str {
        "sgcn"
    }

    /// Runs each scene of the batch on its own (see the crate docs) and concatenates the
    /// pedestrians in order.
    fn forward(&self, input: &EtInput, train: bool) -> et_backbone::Result<Tensor> {
        let n = self.check_x(&input.x)?;
        self.check_scenes(&input.scene_sizes, n)?;
        let mut start = 0;
        let mut outputs = Vec::with_capacity(input.scene_sizes.len());
        for &size in &input.scene_sizes {
            outputs.push(self.scene_forward(&input.x.narrow(1, start, size), train, &mut Trace::off()));
            start += size;
        }
        Ok(Tensor::cat(&outputs, 1))
    }
}
