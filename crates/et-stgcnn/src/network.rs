//! Social-STGCNN (Mohamed et al., CVPR 2020): one ST-GCN block and a TXP-CNN, in the two variants
//! the paper's experiments use.

use et_backbone::layers::PRelu;
use tch::nn::{self, Module, ModuleT};
use tch::{Kind, Tensor};

/// How the graph convolution combines the adjacency matrices.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GraphConv {
    /// The original repository's current version: time step t uses only `A[t]`.
    PerStep,
    /// The CVPR version (kept by the ET bridge): a 1×1 convolution to `C_out · T` channels, viewed
    /// as T kernels, every output step summing over all T adjacency matrices (ST-GCN einsum).
    AllKernels,
}

/// Sizes of a Social-STGCNN.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StgcnnConfig {
    /// Node feature channels (2 displacements, or 1 ET value).
    pub in_channels: i64,
    /// ST-GCN output channels (5 Gaussian parameters, or S = 20 samples).
    pub out_channels: i64,
    /// Input steps (8, or k + 2 ET rows).
    pub seq_len: i64,
    /// Output steps (12, or k).
    pub pred_len: i64,
    /// Graph convolution variant.
    pub graph: GraphConv,
    /// TXP-CNN residual layers that run: the original's `n_txpcnn − 2` (it builds `n_txpcnn − 1`
    /// but its loop stops one short, so the last one never receives a gradient; we do not build
    /// it).
    pub txp_residual_layers: usize,
}

/// A convolution with PyTorch's default initialisation (see [`et_backbone::layers`]): tch's own
/// default draws weights √6 times wider, which on large scenes drove the Gaussian head's ρ to ±1
/// and the NLL to NaN.
fn conv(path: nn::Path, c_in: i64, c_out: i64, kernel: [i64; 2], padding: [i64; 2]) -> nn::Conv2D {
    et_backbone::layers::conv2d(path, c_in, c_out, kernel, padding, true)
}

/// The network. Parameter paths follow the original module names (`st_gcns.0.gcn.conv`, …).
#[derive(Debug)]
pub struct SocialStgcnn {
    config: StgcnnConfig,
    gcn: nn::Conv2D,
    tcn_bn_in: nn::BatchNorm,
    tcn_prelu: PRelu,
    tcn_conv: nn::Conv2D,
    tcn_bn_out: nn::BatchNorm,
    residual_conv: nn::Conv2D,
    residual_bn: nn::BatchNorm,
    block_prelu: PRelu,
    txp_in: nn::Conv2D,
    txp_in_prelu: PRelu,
    txp_residual: Vec<(nn::Conv2D, PRelu)>,
    txp_out: nn::Conv2D,
}

impl SocialStgcnn {
    /// Builds the network under `path` with PyTorch's default initialisation.
    pub fn new(path: &nn::Path, config: StgcnnConfig) -> Self {
        let StgcnnConfig { in_channels, out_channels, seq_len, pred_len, graph, txp_residual_layers } = config;
        let block = path / "st_gcns" / "0";
        let gcn_channels = match graph {
            GraphConv::PerStep => out_channels,
            GraphConv::AllKernels => out_channels * seq_len,
        };
        let tcn = &block / "tcn";
        let residual = &block / "residual";
        let bn = |p: nn::Path| nn::batch_norm2d(p, out_channels, Default::default());
        Self {
            config,
            gcn: conv(&block / "gcn" / "conv", in_channels, gcn_channels, [1, 1], [0, 0]),
            tcn_bn_in: bn(&tcn / "0"),
            tcn_prelu: PRelu::new(&tcn / "1"),
            tcn_conv: conv(&tcn / "2", out_channels, out_channels, [3, 1], [1, 0]),
            tcn_bn_out: bn(&tcn / "3"),
            residual_conv: conv(&residual / "0", in_channels, out_channels, [1, 1], [0, 0]),
            residual_bn: bn(&residual / "1"),
            block_prelu: PRelu::new(&block / "prelu"),
            txp_in: conv(path / "tpcnns" / "0", seq_len, pred_len, [3, 3], [1, 1]),
            txp_in_prelu: PRelu::new(path / "prelus" / "0"),
            txp_residual: (1..=txp_residual_layers)
                .map(|i| {
                    let i = i.to_string();
                    (conv(path / "tpcnns" / &i, pred_len, pred_len, [3, 3], [1, 1]), PRelu::new(path / "prelus" / &i))
                })
                .collect(),
            txp_out: conv(path / "tpcnn_ouput", pred_len, pred_len, [3, 3], [1, 1]),
        }
    }

    /// # Shapes
    /// `v`: `(1, C_in, T, N)`, `a`: `(T, N, N)` → `(1, C_out, T_pred, N)`.
    pub fn forward(&self, v: &Tensor, a: &Tensor, train: bool) -> Tensor {
        let StgcnnConfig { out_channels, seq_len, pred_len, graph, .. } = self.config;
        let n = v.size()[3];
        let g = graph_conv(&self.gcn.forward(v), a, graph, out_channels);
        let t = self.tcn_bn_in.forward_t(&g, train);
        let t = self.tcn_conv.forward(&self.tcn_prelu.forward(&t));
        let t = self.tcn_bn_out.forward_t(&t, train);
        let r = self.residual_bn.forward_t(&self.residual_conv.forward(v), train);
        let x = self.block_prelu.forward(&(t + r));
        // The original *views* (1, C, T, N) memory as (1, T, C, N): not a transpose. `reshape`
        // is that view wherever one exists; with N = 1 the strides of size-1 axes can rule a
        // view out, and it copies in the same order instead.
        let x = x.reshape([1, seq_len, out_channels, n]);
        let mut x = self.txp_in_prelu.forward(&self.txp_in.forward(&x));
        for (layer, prelu) in &self.txp_residual {
            x = prelu.forward(&layer.forward(&x)) + x;
        }
        self.txp_out.forward(&x).reshape([1, out_channels, pred_len, n])
    }
}

/// The graph convolution after the 1×1 convolution, as one matrix product (cheaper to
/// differentiate than the equivalent einsum, which the tests compare it with).
///
/// # Shapes
/// `g`: `(1, C·T, T, N)` (all kernels) or `(1, C, T, N)` (per step), `a`: `(T, N, N)` → `(1, C, T, N)`.
fn graph_conv(g: &Tensor, a: &Tensor, graph: GraphConv, channels: i64) -> Tensor {
    let (t, n) = (a.size()[0], a.size()[1]);
    match graph {
        // y[c, t, w] = Σ_v x[c, t, v] · A[t, v, w]
        GraphConv::PerStep => g.squeeze_dim(0).permute([1, 0, 2]).bmm(a).permute([1, 0, 2]).unsqueeze(0),
        // y[c, t, w] = Σ_k Σ_v x[k, c, t, v] · A[k, v, w]
        GraphConv::AllKernels => g
            .view([t, channels, t, n])
            .permute([1, 2, 0, 3])
            .reshape([channels * t, t * n])
            .mm(&a.reshape([t * n, n]))
            .view([1, channels, t, n]),
    }
}

/// The graph of each time step: `a_ij = 1 / ‖f_i − f_j‖` (0 where the features coincide, including
/// the diagonal), plus the identity, then the normalised Laplacian `I − D^{-1/2} Â D^{-1/2}` with
/// D the row sums of Â (networkx's `normalized_laplacian_matrix`, as the original).
///
/// # Shapes
/// `features`: `(T, N, D)` → `(T, N, N)`.
pub fn normalized_laplacian(features: &Tensor) -> Tensor {
    laplacian_of(inverse_distances(features))
}

/// [`normalized_laplacian`] with the edges restricted to `connected` pairs (e.g. a scene mask):
/// each block of a block-diagonal mask gets the graph it would have alone.
///
/// # Shapes
/// `features`: `(T, N, D)`, `connected`: `(N, N)` bool → `(T, N, N)`.
pub fn normalized_laplacian_within(features: &Tensor, connected: &Tensor) -> Tensor {
    let inverse = inverse_distances(features);
    laplacian_of(inverse.where_self(connected, &inverse.zeros_like()))
}

/// `1 / ‖f_i − f_j‖`, 0 where the distance is 0: `(T, N, D)` → `(T, N, N)`.
fn inverse_distances(features: &Tensor) -> Tensor {
    let dist = (features.unsqueeze(2) - features.unsqueeze(1)).norm_scalaropt_dim(2, [3], false);
    dist.zeros_like().where_self(&dist.eq(0.0), &dist.reciprocal())
}

/// `I − D^{-1/2} (A + I) D^{-1/2}` for a batch of weighted adjacencies `(T, N, N)`.
fn laplacian_of(inverse: Tensor) -> Tensor {
    let (t, n) = (inverse.size()[0], inverse.size()[1]);
    let eye = Tensor::eye(n, (Kind::Float, inverse.device())).expand([t, n, n], false);
    let a_hat = inverse + &eye;
    let d = a_hat.sum_dim_intlist(&[2i64][..], false, Kind::Float).pow_tensor_scalar(-0.5);
    eye - d.unsqueeze(2) * a_hat * d.unsqueeze(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_masked_laplacian_gives_each_scene_its_own_graph() {
        let features = Tensor::randn([3, 5, 1], (Kind::Float, tch::Device::Cpu));
        let scene = [0i64, 0, 1, 1, 1];
        let ids = Tensor::from_slice(&scene);
        let mask = ids.unsqueeze(1).eq_tensor(&ids.unsqueeze(0));
        let joint = normalized_laplacian_within(&features, &mask);
        let first = normalized_laplacian(&features.narrow(1, 0, 2));
        let second = normalized_laplacian(&features.narrow(1, 2, 3));
        assert!(joint.narrow(1, 0, 2).narrow(2, 0, 2).allclose(&first, 1e-6, 1e-6, false));
        assert!(joint.narrow(1, 2, 3).narrow(2, 2, 3).allclose(&second, 1e-6, 1e-6, false));
        assert_eq!(joint.narrow(1, 0, 2).narrow(2, 2, 3).abs().sum(Kind::Double).double_value(&[]), 0.0);
        // Without the mask the scenes are connected.
        let all = normalized_laplacian(&features);
        assert!(all.narrow(1, 0, 2).narrow(2, 2, 3).abs().sum(Kind::Double).double_value(&[]) > 0.0);
    }

    #[test]
    fn graph_conv_equals_the_einsum_of_the_original() {
        let (c, t, n) = (5, 8, 4);
        let a = Tensor::randn([t, n, n], (Kind::Float, tch::Device::Cpu));
        let per_step = Tensor::randn([1, c, t, n], (Kind::Float, tch::Device::Cpu));
        let expected = Tensor::einsum("nctv,tvw->nctw", &[&per_step, &a], None::<i64>);
        assert!(graph_conv(&per_step, &a, GraphConv::PerStep, c).allclose(&expected, 1e-5, 1e-5, false));
        let all = Tensor::randn([1, c * t, t, n], (Kind::Float, tch::Device::Cpu));
        let expected = Tensor::einsum("nkctv,kvw->nctw", &[&all.view([1, t, c, t, n]), &a], None::<i64>);
        assert!(graph_conv(&all, &a, GraphConv::AllKernels, c).allclose(&expected, 1e-5, 1e-5, false));
    }
}
