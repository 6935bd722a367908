//! The original SGCN (Shi et al., CVPR 2021) in coordinate space (euclidean-baselines.md §2):
//! observed displacements in, bivariate Gaussians over the future displacements out (§0.2).
//!
//! The blocks are the ET bridge's ([`EtSgcn`](crate::EtSgcn)), under the same official module paths, so
//! an official `state_dict` maps 1:1. What differs from the bridge (§2.1–2.2):
//! - the graph is `(T_obs, N, 3)` = [1-based time index, rel_x, rel_y];
//! - the spatial attention sees the displacements only (2 features), the temporal attention all
//!   3; the sparse GCN runs on the displacements (2 features);
//! - the self-connections are real identities: `eye(N)` per step and `eye(T_obs)` per pedestrian
//!   (the bridge adds an all-ones temporal "identity");
//! - the output head is Linear(16 → 5), averaged over the heads: `(T_pred, N, 5)`.
//!
//! Kept from the original as in the bridge: logits scaled by √64 (the whole attention width), no
//! value projection, the fused spatial maps feeding only the spatial mask while the ZeroSoftmax
//! weights the *unfused* attention, hard ½ thresholds on the masks, dropout 0.

use et_backbone::{Error, Result};
use tch::{Kind, Tensor, nn};

use crate::SgcnConfig;
use crate::network::{Head, SparseGcn, SparseWeightedAdjacency, Trace};

/// The model's name in its errors.
const NAME: &str = "sgcn (Euclidean)";

/// Raw head outputs per step and pedestrian: `(μx, μy, log σx, log σy, atanh ρ)`.
const GAUSSIAN_PARAMS: i64 = 5;

/// Node features of the spatial attention and of the GCN: the displacement (rel_x, rel_y).
const REL_FEATURES: i64 = 2;

/// Node features of the temporal attention: the time index and the displacement.
const GRAPH_FEATURES: i64 = 3;

/// The original's inputs of one scene (its `V_obs` and `identity`, §2.1).
#[derive(Debug)]
pub struct EuclideanGraph {
    /// `[t, rel_x, rel_y]` per step and pedestrian, with the 1-based time index `t = 1 … T_obs`.
    ///
    /// # Shapes
    /// `(T_obs, N, 3)`
    pub v: Tensor,
    /// The spatial self-connections, `eye(N)` for every step.
    ///
    /// # Shapes
    /// `(T_obs, N, N)`
    pub identity_spatial: Tensor,
    /// The temporal self-connections, `eye(T_obs)` for every pedestrian.
    ///
    /// # Shapes
    /// `(N, T_obs, T_obs)`
    pub identity_temporal: Tensor,
}

impl EuclideanGraph {
    /// The graph and identities of one scene's observed displacements (the first is 0 in the
    /// original loader; any values are taken as given).
    ///
    /// # Shapes
    /// `rel_obs`: `(T_obs, N, 2)` → `v` `(T_obs, N, 3)`, `(T_obs, N, N)`, `(N, T_obs, T_obs)`.
    pub fn of(rel_obs: &Tensor) -> Self {
        let size = rel_obs.size();
        let (t, n) = (size[0], size[1]);
        let options = (rel_obs.kind(), rel_obs.device());
        let time = Tensor::arange_start(1, t + 1, options).view([t, 1, 1]).expand([t, n, 1], false);
        Self {
            v: Tensor::cat(&[time, rel_obs.shallow_clone()], 2),
            identity_spatial: Tensor::eye(n, options).expand([t, n, n], false),
            identity_temporal: Tensor::eye(t, options).expand([n, t, t], false),
        }
    }
}

/// The original SGCN (`TrajectoryModel(7, 64, 1, 0, 8, 12, 5, 5, 4)` with the defaults):
/// 25,369 parameters. Parameter paths are the official module names (`sparse_weighted_adjacency_matrices.…`,
/// `stsgcn.…`, `fusion_`, `tcns.…`, `output`).
#[derive(Debug)]
pub struct EuclideanSgcn {
    adjacency: SparseWeightedAdjacency,
    gcn: SparseGcn,
    head: Head,
    obs_len: i64,
    pred_len: i64,
}

impl EuclideanSgcn {
    /// `obs_len` observed and `pred_len` predicted steps (8 and 12), with PyTorch's default
    /// initialisation throughout (PReLU slopes 0.25). [`SgcnConfig::default`] is the original's
    /// configuration (`gcn_dims` = `attention_dims / heads` = 16 there).
    ///
    /// # Panics
    /// If `obs_len` or `pred_len` is not positive or [`SgcnConfig::validate`] rejects `config`.
    pub fn new(path: &nn::Path, obs_len: i64, pred_len: i64, config: &SgcnConfig) -> Self {
        assert!(obs_len > 0 && pred_len > 0, "SGCN needs positive windows, got {obs_len} → {pred_len}");
        if let Err(message) = config.validate() {
            panic!("invalid SGCN sizes {config:?}: {message}");
        }
        Self {
            adjacency: SparseWeightedAdjacency::new(
                path / "sparse_weighted_adjacency_matrices",
                obs_len,
                REL_FEATURES,
                GRAPH_FEATURES,
                config,
            ),
            gcn: SparseGcn::new(path / "stsgcn", REL_FEATURES, config),
            head: Head::new(path, config, obs_len, pred_len, GAUSSIAN_PARAMS),
            obs_len,
            pred_len,
        }
    }

    /// Observed steps (T_obs).
    pub fn obs_len(&self) -> i64 {
        self.obs_len
    }

    /// Predicted steps (T_pred).
    pub fn pred_len(&self) -> i64 {
        self.pred_len
    }

    /// Gaussian parameters of the future displacements of one scene: raw
    /// `(μx, μy, log σx, log σy, atanh ρ)`, for `et_loss::bivariate_nll` and for sampling as
    /// `et_stgcnn::EuclideanStgcnn::sample_paths` does. `train` only switches dropout (0 in the
    /// original, so both modes agree there).
    ///
    /// # Errors
    /// [`Error::Shape`] unless `rel_obs` is float32 `(T_obs, N, 2)` with N ≥ 1.
    ///
    /// # Shapes
    /// `rel_obs`: `(T_obs, N, 2)` → `(T_pred, N, 5)`.
    pub fn forward(&self, rel_obs: &Tensor, train: bool) -> Result<Tensor> {
        self.check(rel_obs)?;
        let graph = EuclideanGraph::of(rel_obs);
        let (spatial, temporal) = self.sparse_adjacency(&graph);
        let (st, ts) = self.gcn.forward(&rel_obs.unsqueeze(0), &spatial, &temporal, train, &mut Trace::off());
        let out = self.head.forward(&st, &ts, train, &mut Trace::off()); // (N, T_pred, 5)
        Ok(out.permute([1, 0, 2]))
    }

    /// The normalised sparse adjacencies the GCN runs on: `ZeroSoftmax(A ⊙ (M + I))` over the
    /// last axis, per step (spatial) and per pedestrian (temporal), one per head.
    ///
    /// # Errors
    /// [`Error::Shape`] unless `rel_obs` is float32 `(T_obs, N, 2)` with N ≥ 1.
    ///
    /// # Shapes
    /// `rel_obs`: `(T_obs, N, 2)` → `(T_obs, heads, N, N)`, `(N, heads, T_obs, T_obs)`.
    pub fn adjacency(&self, rel_obs: &Tensor) -> Result<(Tensor, Tensor)> {
        self.check(rel_obs)?;
        Ok(self.sparse_adjacency(&EuclideanGraph::of(rel_obs)))
    }

    /// Spatial attention on the displacements, temporal attention on the whole graph.
    fn sparse_adjacency(&self, graph: &EuclideanGraph) -> (Tensor, Tensor) {
        self.adjacency.forward(
            &graph.v.narrow(2, 1, REL_FEATURES),
            &graph.v.permute([1, 0, 2]),
            &graph.identity_spatial,
            &graph.identity_temporal,
            &mut Trace::off(),
        )
    }

    /// Checks `rel_obs` is float32 `(T_obs, N, 2)` with N ≥ 1.
    fn check(&self, rel_obs: &Tensor) -> Result<()> {
        let n = rel_obs.size().get(1).copied().unwrap_or(0);
        et_backbone::check_shape(NAME, "rel_obs", rel_obs, &[self.obs_len, n, 2])?;
        if n == 0 {
            return Err(Error::Shape {
                backbone: NAME,
                tensor: "rel_obs",
                got: rel_obs.size(),
                expected: format!("[{}, N ≥ 1, 2]", self.obs_len),
            });
        }
        if rel_obs.kind() != Kind::Float {
            return Err(Error::Shape {
                backbone: NAME,
                tensor: "rel_obs",
                got: rel_obs.size(),
                expected: format!("float32 (got {:?})", rel_obs.kind()),
            });
        }
        Ok(())
    }
}
