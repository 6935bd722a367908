//! Social-STGCNN for EigenTrajectory.
//!
//! - [`EtStgcnn`]: the ET-space bridge of the reference (§3.2), an [`et_backbone::Backbone`].
//! - [`EuclideanStgcnn`]: the original model in coordinate space (bivariate-Gaussian head over
//!   displacements, sampled at test time), with its own interface.
//!
//! Parity quirks kept on purpose, each named in the code:
//! - the ET graph is built from the *scalar* rows of `X` (coefficients and origins), one
//!   normalised Laplacian per row; the graph convolution is the CVPR "all kernels" einsum;
//! - the ST-GCN output is *viewed*, not transposed, before the TXP-CNN, so its 3×3 kernels slide
//!   over the (sample channel × pedestrian) plane and pedestrian order matters;
//! - only 3 of the 4 TXP-CNN residual layers run (the unused fourth is not built);
//! - (ours) in a batch of several scenes the ET graph is block-diagonal over the scenes; the
//!   3×3 TXP-CNN kernels still see neighbouring pedestrians across a scene boundary;
//! - the Euclidean graph comes from displacement vectors, so the first graph is empty.
//!
//! (Compiled, not run, by `cargo test`: doctest binaries live outside the rpath that finds
//! libtorch; the crate's tests run the same calls.)
//!
//! ```no_run,standalone_crate
//! use et_backbone::{Backbone, EtInput};
//! use et_stgcnn::EtStgcnn;
//! use tch::{Device, Kind, Tensor, nn::VarStore};
//!
//! let vs = VarStore::new(Device::Cpu);
//! let stgcnn = EtStgcnn::new(&vs.root(), 6, 20, &Default::default());
//! let x = Tensor::randn([8, 4], (Kind::Float, Device::Cpu)); // 6 coefficients + 2 origin rows, 4 pedestrians
//! let input = EtInput { prepared: stgcnn.prepare(&x, &[4]), x, scene_sizes: vec![4] };
//! assert_eq!(stgcnn.forward(&input, false)?.size(), [6, 4, 20]);
//! # Ok::<(), et_backbone::Error>(())
//! ```

mod network;

pub use network::{GraphConv, SocialStgcnn, StgcnnConfig, normalized_laplacian, normalized_laplacian_within};

use et_backbone::{Backbone, EtInput};
use tch::{Kind, Tensor, nn};

/// The ET bridge's sizes (reference §3.2: `n_stgcnn = 1`, `n_txpcnn = 5`, kernel 3).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EtStgcnnConfig {
    /// The original's `n_txpcnn`: the TXP-CNN runs an input layer and `n_txpcnn − 2` residual
    /// layers (≥ 2).
    pub n_txpcnn: usize,
}

impl EtStgcnnConfig {
    /// Checks the sizes; the error names the offending field.
    pub fn validate(&self) -> Result<(), String> {
        if self.n_txpcnn < 2 {
            return Err(format!("n_txpcnn = {}: at least 2 (the input and output layers)", self.n_txpcnn));
        }
        Ok(())
    }
}

impl Default for EtStgcnnConfig {
    fn default() -> Self {
        Self { n_txpcnn: 5 }
    }
}

/// The TXP-CNN layers of the original Social-STGCNN (`n_txpcnn = 5`, so 3 residual layers run).
const ORIGINAL_TXP_RESIDUAL_LAYERS: usize = 3;

/// The ET bridge: input `(k + 2, N)` viewed as `(1, 1, k + 2, N)`, output `(k, N, S)`.
#[derive(Debug)]
pub struct EtStgcnn {
    net: SocialStgcnn,
    k: i64,
    samples: i64,
}

impl EtStgcnn {
    /// `k` ET coefficients, `samples` anchors (S). `n_txpcnn` below 2 counts as 2 (no residual
    /// layer); the registry rejects it before.
    pub fn new(path: &nn::Path, k: i64, samples: i64, sizes: &EtStgcnnConfig) -> Self {
        let config = StgcnnConfig {
            in_channels: 1,
            out_channels: samples,
            seq_len: k + 2,
            pred_len: k,
            graph: GraphConv::AllKernels,
            txp_residual_layers: sizes.n_txpcnn.saturating_sub(2),
        };
        Self { net: SocialStgcnn::new(path, config), k, samples }
    }
}

impl Backbone for EtStgcnn {
    fn name(&self) -> &'static str {
        "stgcnn"
    }

    /// One normalised Laplacian per row of `X`, from its scalar values. In a batch of several
    /// scenes (the collated regime) pedestrians of different scenes are not connected, so each
    /// scene's block is its own graph.
    fn prepare(&self, x: &Tensor, scene_sizes: &[i64]) -> Vec<Tensor> {
        let features = x.unsqueeze(2);
        let graph = if scene_sizes.len() > 1 {
            normalized_laplacian_within(&features, &et_backbone::scene_mask(scene_sizes, x.device()))
        } else {
            normalized_laplacian(&features)
        };
        vec![graph]
    }

    fn forward(&self, input: &EtInput, train: bool) -> et_backbone::Result<Tensor> {
        let n = input.x.size().get(1).copied().unwrap_or(0);
        et_backbone::check_shape(self.name(), "X", &input.x, &[self.k + 2, n])?;
        let graph = input.prepared.first().ok_or_else(|| et_backbone::Error::Shape {
            backbone: self.name(),
            tensor: "prepared graph",
            got: Vec::new(),
            expected: "one (k + 2, N, N) Laplacian from prepare()".into(),
        })?;
        et_backbone::check_shape(self.name(), "prepared graph", graph, &[self.k + 2, n, n])?;
        let v = input.x.view([1, 1, self.k + 2, n]);
        let out = self.net.forward(&v, graph, train); // (1, S, k, N)
        debug_assert_eq!(out.size(), [1, self.samples, self.k, n]);
        Ok(out.squeeze_dim(0).permute([1, 2, 0]))
    }
}

/// The original Social-STGCNN: observed displacements in, bivariate Gaussians over the 12 future
/// displacements out.
#[derive(Debug)]
pub struct EuclideanStgcnn {
    net: SocialStgcnn,
}

/// Raw head outputs per step and pedestrian: `(μx, μy, log σx, log σy, atanh ρ)`.
pub const GAUSSIAN_PARAMS: i64 = 5;

impl EuclideanStgcnn {
    /// `obs_len` observed and `pred_len` predicted steps (8 and 12).
    pub fn new(path: &nn::Path, obs_len: i64, pred_len: i64) -> Self {
        let config = StgcnnConfig {
            in_channels: 2,
            out_channels: GAUSSIAN_PARAMS,
            seq_len: obs_len,
            pred_len,
            graph: GraphConv::PerStep,
            txp_residual_layers: ORIGINAL_TXP_RESIDUAL_LAYERS,
        };
        Self { net: SocialStgcnn::new(path, config) }
    }

    /// The graph of the observed displacements.
    ///
    /// # Shapes
    /// `rel_obs`: `(T_obs, N, 2)` → `(T_obs, N, N)`.
    pub fn adjacency(rel_obs: &Tensor) -> Tensor {
        normalized_laplacian(rel_obs)
    }

    /// Gaussian parameters of the future displacements.
    ///
    /// # Shapes
    /// `rel_obs`: `(T_obs, N, 2)`, `adjacency`: `(T_obs, N, N)` → `(T_pred, N, 5)`.
    pub fn forward(&self, rel_obs: &Tensor, adjacency: &Tensor, train: bool) -> Tensor {
        let v = rel_obs.permute([2, 0, 1]).unsqueeze(0); // (1, 2, T, N)
        let out = self.net.forward(&v, adjacency, train); // (1, 5, T_pred, N)
        out.squeeze_dim(0).permute([1, 2, 0])
    }

    /// `samples` independent draws of every displacement (no temporal correlation), as
    /// `MultivariateNormal(μ, Σ).sample()` with `L = [[σx, 0], [ρσy, σy√(1−ρ²)]]`, accumulated from
    /// the last observed position into absolute paths.
    ///
    /// # Shapes
    /// `params`: `(T_pred, N, 5)`, `last_obs`: `(N, 2)` → `(S, N, T_pred, 2)`.
    pub fn sample_paths(params: &Tensor, last_obs: &Tensor, samples: i64) -> Tensor {
        let (t, n) = (params.size()[0], params.size()[1]);
        let (sx, sy, rho) = (params.select(2, 2).exp(), params.select(2, 3).exp(), params.select(2, 4).tanh());
        let eps = Tensor::randn([samples, t, n, 2], (Kind::Float, params.device()));
        let (e0, e1) = (eps.select(3, 0), eps.select(3, 1));
        let dx = params.select(2, 0) + &sx * &e0;
        let dy = params.select(2, 1) + &rho * &sy * &e0 + &sy * (-rho.square() + 1.0).sqrt() * e1;
        let rel = Tensor::stack(&[dx, dy], 3); // (S, T, N, 2)
        (rel.cumsum(1, Kind::Float) + last_obs.view([1, 1, n, 2])).permute([0, 2, 1, 3])
    }
}
