//! The SGCN modules under the official module paths, shared by the ET bridge (reference §3.3,
//! one scalar feature per node) and the original Euclidean model (euclidean-baselines.md §2,
//! displacements and a time index per node): only the input widths differ.

use std::collections::BTreeMap;

use et_backbone::layers::{self, PRelu};
use tch::Tensor;
use tch::nn::{self, Module};

use crate::SgcnConfig;

/// Intermediates of a traced forward by official module path (the fixture's `hook.bb.` names
/// without that prefix); records nothing when off, so the plain forward pays nothing but the check.
pub(crate) struct Trace(Option<BTreeMap<String, Tensor>>);

impl Trace {
    pub(crate) fn off() -> Self {
        Self(None)
    }

    pub(crate) fn on() -> Self {
        Self(Some(BTreeMap::new()))
    }

    fn record(&mut self, name: impl FnOnce() -> String, tensor: &Tensor) {
        if let Some(tensors) = &mut self.0 {
            tensors.insert(name(), tensor.shallow_clone());
        }
    }

    pub(crate) fn into_tensors(self) -> BTreeMap<String, Tensor> {
        self.0.unwrap_or_default()
    }
}

/// SGCN's "ZeroSoftmax" over the last axis: `(eˣ − 1)² / (Σ (eˣ − 1)² + 1e-5)`, so that a zero
/// (masked-out) entry gets zero weight and an all-zero row stays all-zero.
///
/// # Shapes
/// Any shape → the same shape.
pub fn zero_softmax(x: &Tensor) -> Tensor {
    let e = (x.exp() - 1.0).square();
    let sum = e.sum_dim_intlist(-1, true, e.kind());
    e / (sum + 1e-5)
}

/// Multi-head self-attention weights without a value projection (`SelfAttention`).
#[derive(Debug)]
struct SelfAttention {
    name: String,
    embedding: nn::Linear,
    query: nn::Linear,
    key: nn::Linear,
    heads: i64,
    /// Quirk kept (§8 item 7): √(whole width), not √(head depth).
    scale: f64,
}

impl SelfAttention {
    fn new(path: nn::Path, name: String, in_dims: i64, dims: i64, heads: i64) -> Self {
        Self {
            name,
            embedding: layers::linear(&path / "embedding", in_dims, dims, true),
            query: layers::linear(&path / "query", dims, dims, true),
            key: layers::linear(&path / "key", dims, dims, true),
            heads,
            scale: (dims as f64).sqrt(),
        }
    }

    /// Attention weights per head, and the embeddings.
    ///
    /// `x`: `(B, L, in_dims)` → `(B, heads, L, L)`, `(B, L, dims)`.
    fn forward(&self, x: &Tensor, trace: &mut Trace) -> (Tensor, Tensor) {
        let embeddings = self.embedding.forward(x);
        let query = self.query.forward(&embeddings);
        let key = self.key.forward(&embeddings);
        let logits = self.split_heads(&query).matmul(&self.split_heads(&key).transpose(-2, -1)) / self.scale;
        let attention = logits.softmax(-1, logits.kind());
        trace.record(|| format!("{}.embedding", self.name), &embeddings);
        trace.record(|| format!("{}.query", self.name), &query);
        trace.record(|| format!("{}.key", self.name), &key);
        trace.record(|| format!("{}.softmax", self.name), &attention);
        trace.record(|| format!("{}.out0", self.name), &attention);
        trace.record(|| format!("{}.out1", self.name), &embeddings);
        (attention, embeddings)
    }

    /// `(B, L, D)` → `(B, heads, L, D / heads)`: head h holds features `h·D/heads ..`.
    fn split_heads(&self, x: &Tensor) -> Tensor {
        let size = x.size();
        x.view([size[0], size[1], self.heads, size[2] / self.heads]).permute([0, 2, 1, 3])
    }
}

/// `PReLU(conv (3,1) + conv (1,3)) + x` on a `(B, heads, L, L)` attention map.
#[derive(Debug)]
struct AsymmetricConvolution {
    name: String,
    conv1: nn::Conv2D,
    conv2: nn::Conv2D,
    activation: PRelu,
}

impl AsymmetricConvolution {
    fn new(path: nn::Path, name: String, channels: i64) -> Self {
        Self {
            name,
            conv1: layers::conv2d(&path / "conv1", channels, channels, [3, 1], [1, 0], false),
            conv2: layers::conv2d(&path / "conv2", channels, channels, [1, 3], [0, 1], true),
            activation: PRelu::new(&path / "activation"),
        }
    }

    fn forward(&self, x: &Tensor, trace: &mut Trace) -> Tensor {
        let conv1 = self.conv1.forward(x);
        let conv2 = self.conv2.forward(x);
        let activation = self.activation.forward(&(&conv1 + &conv2));
        let out = &activation + x;
        trace.record(|| format!("{}.conv1", self.name), &conv1);
        trace.record(|| format!("{}.conv2", self.name), &conv2);
        trace.record(|| format!("{}.activation", self.name), &activation);
        trace.record(|| self.name.clone(), &out);
        out
    }
}

/// The stacked asymmetric convolutions of one path, then the hard-thresholded sigmoid.
#[derive(Debug)]
struct MaskPath {
    /// `…interaction_mask.spatial` or `…temporal` (the official names add
    /// `_asymmetric_convolutions` and `_output`).
    name: String,
    layers: Vec<AsymmetricConvolution>,
}

impl MaskPath {
    fn new(path: &nn::Path, name: String, branch: &str, depth: usize, channels: i64) -> Self {
        let convs = path / format!("{branch}_asymmetric_convolutions");
        let layers = (0..depth)
            .map(|j| {
                AsymmetricConvolution::new(&convs / j, format!("{name}.{branch}_asymmetric_convolutions.{j}"), channels)
            })
            .collect();
        Self { name: format!("{name}.{branch}"), layers }
    }

    /// `(B, heads, L, L)` → the mask, same shape: `sigmoid(.)` where it is above ½, else 0.
    fn forward(&self, x: &Tensor, trace: &mut Trace) -> Tensor {
        let mut x = x.shallow_clone();
        for layer in &self.layers {
            x = layer.forward(&x, trace);
        }
        let sigmoid = x.sigmoid();
        trace.record(|| format!("{}_output", self.name), &sigmoid);
        // A hard threshold (a discrete decision, margin in the fixture README); the kept entries
        // stay differentiable.
        sigmoid.where_scalarother(&sigmoid.gt(0.5), 0.0)
    }
}

/// Sparse spatial `(T, heads, N, N)` and temporal `(N, heads, T, T)` adjacencies from the graph
/// (`SparseWeightedAdjacency`).
#[derive(Debug)]
pub(crate) struct SparseWeightedAdjacency {
    name: String,
    spatial_attention: SelfAttention,
    temporal_attention: SelfAttention,
    spa_fusion_conv: nn::Conv2D,
    spa_fusion_activation: PRelu,
    spatial_mask: MaskPath,
    temporal_mask: MaskPath,
}

impl SparseWeightedAdjacency {
    /// `seq_len` time steps (the fusion's channels); node features of `spatial_in` and
    /// `temporal_in` widths for the two attentions.
    pub(crate) fn new(path: nn::Path, seq_len: i64, spatial_in: i64, temporal_in: i64, config: &SgcnConfig) -> Self {
        let SgcnConfig { attention_dims: dims, heads, asymmetric_layers, .. } = *config;
        let name = "sparse_weighted_adjacency_matrices".to_string();
        let masks = &path / "interaction_mask";
        let mask_name = format!("{name}.interaction_mask");
        Self {
            spatial_attention: SelfAttention::new(
                &path / "spatial_attention",
                format!("{name}.spatial_attention"),
                spatial_in,
                dims,
                heads,
            ),
            temporal_attention: SelfAttention::new(
                &path / "temporal_attention",
                format!("{name}.temporal_attention"),
                temporal_in,
                dims,
                heads,
            ),
            spa_fusion_conv: layers::conv2d(&path / "spa_fusion" / "conv" / 0, seq_len, seq_len, [1, 1], [0, 0], true),
            spa_fusion_activation: PRelu::new(&path / "spa_fusion" / "conv" / 1),
            spatial_mask: MaskPath::new(&masks, mask_name.clone(), "spatial", asymmetric_layers, heads),
            temporal_mask: MaskPath::new(&masks, mask_name, "temporal", asymmetric_layers, heads),
            name,
        }
    }

    /// `spatial_graph`: `(T, N, spatial_in)`; `temporal_graph`: `(N, T, temporal_in)`;
    /// `identity_spatial`: `(T or 1, N, N)`; `identity_temporal`: `(N, T, T)` or the ET bridge's
    /// `(N, 1, 1)` (both broadcast over the heads) → `(T, heads, N, N)`, `(N, heads, T, T)`.
    pub(crate) fn forward(
        &self,
        spatial_graph: &Tensor,
        temporal_graph: &Tensor,
        identity_spatial: &Tensor,
        identity_temporal: &Tensor,
        trace: &mut Trace,
    ) -> (Tensor, Tensor) {
        let name = &self.name;
        let (dense_spatial, spatial_embeddings) = self.spatial_attention.forward(spatial_graph, trace);
        let (dense_temporal, temporal_embeddings) = self.temporal_attention.forward(temporal_graph, trace);

        // Fusion across the T spatial maps: the time steps are the channels.
        let by_head = dense_spatial.permute([1, 0, 2, 3]);
        let conv = self.spa_fusion_conv.forward(&by_head);
        let activation = self.spa_fusion_activation.forward(&conv);
        let fused = &activation + &by_head;
        trace.record(|| format!("{name}.spa_fusion.conv.0"), &conv);
        trace.record(|| format!("{name}.spa_fusion.conv.1"), &activation);
        trace.record(|| format!("{name}.spa_fusion.conv"), &activation);
        trace.record(|| format!("{name}.spa_fusion"), &fused);

        // The fused maps only feed the mask; the adjacency weights the unfused attention
        // (the fixture's zero_softmax input, exactly).
        let spatial_mask = self.spatial_mask.forward(&fused.permute([1, 0, 2, 3]), trace);
        let temporal_mask = self.temporal_mask.forward(&dense_temporal, trace);
        trace.record(|| format!("{name}.interaction_mask.out0"), &spatial_mask);
        trace.record(|| format!("{name}.interaction_mask.out1"), &temporal_mask);
        let spatial_mask = spatial_mask + identity_spatial.unsqueeze(1);
        // The ET bridge's quirk (§8 item 7): its temporal "identity" is all ones `(N, 1, 1)`, so
        // this adds 1 everywhere; the Euclidean model passes `eye(T)` per pedestrian.
        let temporal_mask = temporal_mask + identity_temporal.unsqueeze(1);

        let spatial = zero_softmax(&(dense_spatial * spatial_mask));
        let temporal = zero_softmax(&(dense_temporal * temporal_mask));
        trace.record(|| format!("{name}.zero_softmax@0"), &spatial);
        trace.record(|| format!("{name}.zero_softmax@1"), &temporal);
        trace.record(|| format!("{name}.out0"), &spatial);
        trace.record(|| format!("{name}.out1"), &temporal);
        // The official module also returns the embeddings; its caller drops them.
        trace.record(|| format!("{name}.out2"), &spatial_embeddings);
        trace.record(|| format!("{name}.out3"), &temporal_embeddings);
        (spatial, temporal)
    }
}

/// `PReLU(Linear(A @ H))`, then dropout (`GraphConvolution`).
#[derive(Debug)]
struct GraphConv {
    name: String,
    embedding: nn::Linear,
    activation: PRelu,
}

impl GraphConv {
    fn new(path: nn::Path, name: String, c_in: i64, c_out: i64) -> Self {
        Self {
            name,
            embedding: layers::linear(&path / "embedding", c_in, c_out, false),
            activation: PRelu::new(&path / "activation"),
        }
    }

    /// `h`: `(B, 1 or heads, L, C_in)`, `adjacency`: `(B, heads, L, L)` → `(B, heads, L, C_out)`.
    fn forward(&self, h: &Tensor, adjacency: &Tensor, dropout: f64, train: bool, trace: &mut Trace) -> Tensor {
        let embedding = self.embedding.forward(&adjacency.matmul(h));
        let activation = self.activation.forward(&embedding);
        trace.record(|| format!("{}.embedding", self.name), &embedding);
        trace.record(|| format!("{}.activation", self.name), &activation);
        let out = activation.dropout(dropout, train);
        trace.record(|| self.name.clone(), &out);
        out
    }
}

/// The two branches of graph convolutions, spatial → temporal and temporal → spatial
/// (`SparseGraphConvolution`).
#[derive(Debug)]
pub(crate) struct SparseGcn {
    spatial_temporal: [GraphConv; 2],
    temporal_spatial: [GraphConv; 2],
    dropout: f64,
}

impl SparseGcn {
    /// `in_dims` node features (1 in the ET bridge, the 2 displacement components in the
    /// Euclidean model).
    pub(crate) fn new(path: nn::Path, in_dims: i64, config: &SgcnConfig) -> Self {
        let SgcnConfig { gcn_dims: dims, dropout, .. } = *config;
        let branch = |field: &str| {
            let layer = |i: i64, c_in| GraphConv::new(&path / field / i, format!("stsgcn.{field}.{i}"), c_in, dims);
            [layer(0, in_dims), layer(1, dims)]
        };
        Self {
            spatial_temporal: branch("spatial_temporal_sparse_gcn"),
            temporal_spatial: branch("temporal_spatial_sparse_gcn"),
            dropout,
        }
    }

    /// `graph`: `(1, T, N, in_dims)`, `spatial`: `(T, heads, N, N)`, `temporal`:
    /// `(N, heads, T, T)` → the ST and TS branches, each `(N, heads, T, dims)`.
    pub(crate) fn forward(
        &self,
        graph: &Tensor,
        spatial: &Tensor,
        temporal: &Tensor,
        train: bool,
        trace: &mut Trace,
    ) -> (Tensor, Tensor) {
        let p = self.dropout;
        // (T, H, N, C) ↔ (N, H, T, C).
        let swap = |x: &Tensor| x.permute([2, 1, 0, 3]);
        let [st_spatial, st_temporal] = &self.spatial_temporal;
        let h = st_spatial.forward(&graph.permute([1, 0, 2, 3]), spatial, p, train, trace);
        let st = st_temporal.forward(&swap(&h), temporal, p, train, trace);
        let [ts_temporal, ts_spatial] = &self.temporal_spatial;
        let h = ts_temporal.forward(&graph.permute([2, 0, 1, 3]), temporal, p, train, trace);
        let ts = swap(&ts_spatial.forward(&swap(&h), spatial, p, train, trace));
        trace.record(|| "stsgcn.out0".into(), &st);
        trace.record(|| "stsgcn.out1".into(), &ts);
        (st, ts)
    }
}

/// Branch fusion, TCN and output head: `(N, heads, T, dims)` twice → `(N, T_pred, out_dims)`
/// (the S anchors of the ET bridge, the 5 Gaussian parameters of the Euclidean model).
#[derive(Debug)]
pub(crate) struct Head {
    fusion: nn::Conv2D,
    tcns: Vec<(nn::Conv2D, PRelu)>,
    output: nn::Linear,
    dropout: f64,
}

impl Head {
    pub(crate) fn new(path: &nn::Path, config: &SgcnConfig, seq_len: i64, pred_len: i64, out_dims: i64) -> Self {
        let SgcnConfig { heads, gcn_dims: dims, tcn_layers, dropout, .. } = *config;
        let tcns = (0..tcn_layers)
            .map(|i: usize| {
                let c_in = if i == 0 { seq_len } else { pred_len };
                let tcn = path / "tcns" / i;
                (layers::conv2d(&tcn / 0, c_in, pred_len, [3, 3], [1, 1], true), PRelu::new(&tcn / 1))
            })
            .collect();
        Self {
            fusion: layers::conv2d(path / "fusion_", heads, heads, [1, 1], [0, 0], false),
            tcns,
            output: layers::linear(path / "output", dims, out_dims, true),
            dropout,
        }
    }

    pub(crate) fn forward(&self, st: &Tensor, ts: &Tensor, train: bool, trace: &mut Trace) -> Tensor {
        let fused = self.fusion.forward(st);
        trace.record(|| "fusion_".into(), &fused);
        // (N, H, T, C) → (N, T, H, C): the time steps become the TCN's channels, so its 3×3
        // kernels slide over the (head × feature) plane.
        let mut x = (fused + ts).permute([0, 2, 1, 3]);
        for (i, (conv, activation)) in self.tcns.iter().enumerate() {
            let c = conv.forward(&x);
            let a = activation.forward(&c);
            trace.record(|| format!("tcns.{i}.0"), &c);
            trace.record(|| format!("tcns.{i}.1"), &a);
            trace.record(|| format!("tcns.{i}"), &a);
            // The first layer changes the channel count (T → T_pred), so it has no residual.
            x = if i == 0 { a } else { (a + x).dropout(self.dropout, train) };
        }
        let out = self.output.forward(&x);
        trace.record(|| "output".into(), &out);
        out.mean_dim(2, false, out.kind())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    #[test]
    fn zero_softmax_gives_zero_weight_to_zero_entries() {
        let x = Tensor::from_slice(&[0.0f32, 1.0, 2.0]);
        let w = zero_softmax(&x);
        let (a, b) = ((1f64.exp() - 1.0).powi(2), (2f64.exp() - 1.0).powi(2));
        let expected = [0.0, a / (a + b + 1e-5), b / (a + b + 1e-5)];
        for (i, e) in expected.iter().enumerate() {
            assert!((w.double_value(&[i as i64]) - e).abs() < 1e-6, "{w}");
        }
        assert_eq!(
            zero_softmax(&Tensor::zeros([4], (Kind::Float, tch::Device::Cpu))).abs().sum(Kind::Float).double_value(&[]),
            0.0
        );
    }
}
