//! The training configuration: the official JSON keys, checked.

use serde::{Deserialize, Serialize};

use crate::agentformer::AgentformerRun;
use crate::error::{Error, Result};

/// Which space the backbone works in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Space {
    /// EigenTrajectory: ET coefficients and anchors.
    Et,
    /// The backbone's original coordinate-space model.
    Euclidean,
}

pub use et_registry::Batching;

/// The most parameters (and buffer values) a configured model may hold: 2²⁷ ≈ 134 M, 512 MiB of
/// float32 (three times that while training with AdamW). The reference models hold at most a few
/// million.
const MAX_PARAMETERS: u64 = 1 << 27;

/// The most samples (S) per pedestrian (the paper uses 20).
const MAX_SAMPLES: usize = 10_000;

/// The most non-local pooling rounds of PECNet (the reference uses 3): each is a pass over all
/// pairs of pedestrians, so this bounds the time of a forward pass rather than its memory.
const MAX_POOLS: usize = 1024;

/// Values of a convolution or linear layer with bias: `c_in · c_out · kernel + c_out`.
fn layer(c_in: f64, c_out: f64, kernel: f64) -> f64 {
    c_in * c_out * kernel + c_out
}

/// Values of a ReLU MLP `input → hidden… → output` (`et_backbone::layers::Mlp`).
fn mlp(input: f64, hidden: &[i64], output: f64) -> f64 {
    let dims: Vec<f64> = std::iter::once(input).chain(hidden.iter().map(|&h| h as f64)).chain([output]).collect();
    dims.windows(2).map(|d| layer(d[0], d[1], 1.0)).sum()
}

/// Values of Social-STGCNN (`et_stgcnn::SocialStgcnn`): one ST-GCN block, the TXP-CNN input layer,
/// `residual` residual layers and the output layer (3×3 kernels), batch norms and PReLUs.
fn stgcnn_bound(c_in: f64, c_out: f64, seq_len: f64, pred_len: f64, gcn_channels: f64, residual: f64) -> f64 {
    let block =
        layer(c_in, gcn_channels, 1.0) + layer(c_out, c_out, 3.0) + layer(c_in, c_out, 1.0) + 3.0 * (4.0 * c_out + 1.0);
    let txp = layer(seq_len, pred_len, 9.0) + (residual + 1.0) * layer(pred_len, pred_len, 9.0);
    block + txp + residual + 4.0
}

/// Values of the original SGCN (`et_sgcn::EuclideanSgcn`) for `t_obs` → `t_pred` steps: the
/// two dense attentions (displacements 2 → d spatially, [t, rel] 3 → d temporally, query and key
/// d → d), the fusion, the interaction masks, the sparse GCN on the 2 displacement features, the
/// TCN and the Linear(g → 5) head.
fn sgcn_euclidean_bound(c: &et_sgcn::SgcnConfig, t_obs: f64, t_pred: f64) -> f64 {
    let (d, h, g) = (c.attention_dims as f64, c.heads as f64, c.gcn_dims as f64);
    let attention = layer(2.0, d, 1.0) + layer(3.0, d, 1.0) + 4.0 * layer(d, d, 1.0);
    let masks = 2.0 * c.asymmetric_layers as f64 * (2.0 * layer(h, h, 3.0) + 1.0);
    let gcn = 2.0 * (layer(2.0, g, 1.0) + layer(g, g, 1.0) + 2.0);
    let tcns = layer(t_obs, t_pred, 9.0)
        + (c.tcn_layers as f64 - 1.0).max(0.0) * layer(t_pred, t_pred, 9.0)
        + c.tcn_layers as f64;
    attention + layer(t_obs, t_obs, 1.0) + 1.0 + masks + gcn + layer(h, h, 1.0) + tcns + layer(g, 5.0, 1.0)
}

/// Values of PECNet (the ET bridge or the original) whose past encoder reads `past` values and
/// whose predictor emits `outputs`: its eight MLPs.
fn pecnet_bound(c: &et_pecnet::PecnetConfig, past: f64, outputs: f64) -> f64 {
    let (f, z, nl) = (c.fdim as f64, c.zdim as f64, c.non_local_dim as f64);
    let features = 2.0 * f + 2.0;
    mlp(past, &c.enc_past_size, f)
        + mlp(2.0, &c.enc_dest_size, f)
        + mlp(features, &c.non_local_theta_size, nl)
        + mlp(features, &c.non_local_phi_size, nl)
        + mlp(features, &c.non_local_g_size, features)
        + mlp(features, &c.predictor_hidden_size, outputs)
        + mlp(2.0 * f, &c.enc_latent_size, 2.0 * z)
        + mlp(f + z, &c.dec_size, 2.0)
}

/// Values of an ET backbone for `k` coefficients (inputs `k + 2` rows) and `s` anchors.
fn backbone_bound(sizes: &et_registry::BackboneConfig, k: f64, s: f64) -> f64 {
    use et_registry::BackboneConfig as B;
    let t = k + 2.0;
    match sizes {
        B::Stgcnn(c) => stgcnn_bound(1.0, s, t, k, s * t, (c.n_txpcnn as f64 - 2.0).max(0.0)),
        B::Sgcn(c) => {
            let (d, h, g) = (c.attention_dims as f64, c.heads as f64, c.gcn_dims as f64);
            let attention = layer(1.0, d, 1.0) + 2.0 * layer(d, d, 1.0);
            let masks = 2.0 * c.asymmetric_layers as f64 * (2.0 * layer(h, h, 3.0) + 1.0);
            let gcn = 2.0 * (layer(1.0, g, 1.0) + layer(g, g, 1.0) + 2.0);
            let tcns = layer(t, k, 9.0) + (c.tcn_layers as f64 - 1.0).max(0.0) * layer(k, k, 9.0) + c.tcn_layers as f64;
            2.0 * attention + layer(t, t, 1.0) + 1.0 + masks + gcn + layer(h, h, 1.0) + tcns + layer(g, s, 1.0)
        }
        B::Pecnet(c) => pecnet_bound(c, k, k * s),
        B::Lbebm(c) => {
            let (f, z, nl, hidden) = (c.fdim as f64, c.zdim as f64, c.non_local_dim as f64, c.ebm_hidden_dim as f64);
            mlp(k, &c.enc_past_size, f)
                + mlp(2.0, &c.enc_dest_size, f)
                + mlp(2.0 * f, &c.predictor_hidden_size, k * s)
                + mlp(2.0 * f, &c.enc_latent_size, 2.0 * z)
                + mlp(f + z, &c.dec_size, 2.0)
                + mlp(f, &c.non_local_theta_size, nl)
                + mlp(f, &c.non_local_phi_size, nl)
                + mlp(f, &c.non_local_g_size, f)
                + layer(z + f, hidden, 1.0)
                + layer(hidden, hidden, 1.0)
                + layer(hidden, c.ebm_outputs as f64, 1.0)
        }
        B::Agentformer(c) => {
            let (d, ff) = (c.model_dim as f64, c.ff_dim as f64);
            let attention = 6.0 * d * d + 6.0 * d;
            let feed_forward = layer(d, ff, 1.0) + layer(ff, d, 1.0);
            // The sinusoid table is a buffer of max_t_len · d values, in each of the two modules.
            let positional = c.max_t_len as f64 * d + layer(2.0 * d, d, 1.0);
            let encoder =
                layer(1.0, d, 1.0) + positional + c.encoder_layers as f64 * (attention + feed_forward + 4.0 * d);
            let decoder =
                layer(1.0, d, 1.0) + positional + c.decoder_layers as f64 * (2.0 * attention + feed_forward + 6.0 * d);
            encoder + decoder + layer(d, s, 1.0)
        }
        B::Implicit(c) => {
            let stream =
                |kernel: f64| layer(1.0, s, kernel) + layer(1.0, s, 1.0) + layer(t, k, kernel) + layer(t, k, 1.0) + 2.0;
            c.bins.len() as f64 * (stream(9.0) + stream(3.0) + 3.0)
        }
    }
}

/// The starting point of the S predictions in ET space ([`TrainConfig::anchors`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Anchoring {
    /// The k-means anchors (the method).
    #[default]
    Kmeans,
    /// All zero: no anchors (Table 4's ablation).
    None,
}

/// What a Euclidean model observes ([`TrainConfig::input`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputSpace {
    /// The original's observed displacements.
    #[default]
    Euclidean,
    /// The ET input `X = [C_obs ; o]` of the method, with the original's output (Table 4's
    /// "+ Observed trajectory"; SGCN only).
    Et,
}

/// The frame of the ET-input model's Gaussian head ([`TrainConfig::output_frame`]): what its
/// future displacements are measured in. Each frame has its origin at the last observed point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OutputFrame {
    /// The descriptor's own normalisation per group: heading on +x, the moving group scaled by
    /// 1 / speed — the frame the ET input is computed in.
    #[default]
    Descriptor,
    /// Heading on +x, in metres: the NLL is the world NLL of the rotated Gaussian.
    Heading,
    /// World axes, in metres: the original's output, with no heading in the input to place it.
    World,
}

impl OutputFrame {
    /// Each pedestrian's frame of this kind, from the descriptor's normalisation of it.
    pub fn of_descriptor(self, params: &mut [et_descriptor::NormParams]) {
        for p in params {
            match self {
                Self::Descriptor => {}
                Self::Heading => p.scale = 1.0,
                Self::World => (p.cos, p.sin, p.scale) = (1.0, 0.0, 1.0),
            }
        }
    }
}

/// What the ET-input model's Gaussian head is over ([`TrainConfig::gaussian_output`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GaussianOutput {
    /// A bivariate Gaussian per future displacement (the original's output; Table 4's
    /// "+ Observed trajectory"), in the [`OutputFrame`].
    #[default]
    Displacements,
    /// A Gaussian per future ET coefficient (k per pedestrian, in its group's basis), sampled and
    /// reconstructed through the descriptor: the original's stochastic output moved into ET space
    /// (a reading of Table 4's "+ Predicted trajectory", docs/ablations.md).
    Coefficients,
}

/// Every key of the official configs (`eigentrajectory-<baseline>-<scene>.json`), plus `seed`,
/// `space`, `batching`, `backbone` (the backbone's typed sizes) and `data_dir`. Unknown keys are an error; missing keys take the official defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// eth, hotel, univ, zara1, zara2, sdd, gcs.
    pub dataset: String,
    /// Ignored: the data comes from `data_dir` (kept so official configs load).
    pub dataset_dir: Option<String>,
    /// Ignored (kept so official configs load).
    pub checkpoint_dir: Option<String>,
    /// Observed steps.
    pub obs_len: usize,
    /// Predicted steps.
    pub pred_len: usize,
    /// Unused by the reference (it never subsamples frames).
    pub obs_step: usize,
    /// Unused by the reference.
    pub pred_step: usize,
    /// Unused by the reference (the window stride is always 1).
    pub skip: usize,
    /// Coordinate dimension (2).
    pub traj_dim: usize,
    /// ET rank.
    pub k: usize,
    /// Moving/static threshold per step, in the model's units (the data's ÷
    /// `Dataset::model_scale`); `None` takes the dataset's.
    pub static_dist: Option<f64>,
    /// Unused by the reference, which always observes through the SVD; only `true` is built.
    pub obs_svd: bool,
    /// Unused by the reference, which always predicts ET coefficients. `false` predicts each
    /// pedestrian's future in its normalised frame coordinate by coordinate (the future basis is
    /// the identity, `EtState::without_future_basis`): Table 4's "+ Observed trajectory" read as
    /// this flag; ET space, SGCN and `"anchors": "none"` only (docs/ablations.md).
    pub pred_svd: bool,
    /// Number of samples / anchors (S).
    pub num_samples: usize,
    /// Backbone name, one of the registry's (`stgcnn`, `sgcn`, …).
    pub baseline: String,
    /// Scenes per optimizer step (sequenced regime) or pedestrians per batch (collated); in
    /// Euclidean space the recipe's (§0.4 scenes per group; PECNet: the least pedestrians per
    /// batch of whole scenes).
    pub batch_size: usize,
    /// Epochs.
    pub num_epochs: usize,
    /// Learning rate.
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Global gradient-norm clip.
    pub clip_grad: Option<f64>,
    /// Use the step schedule.
    pub lr_schd: bool,
    /// Epochs per schedule step.
    pub lr_schd_step: usize,
    /// Schedule factor.
    pub lr_schd_gamma: f64,
    /// Not an official key: epochs at which the learning rate is multiplied by `lr_schd_gamma`
    /// (PyTorch's `MultiStepLR`), in place of the step every `lr_schd_step` epochs; `[]` keeps
    /// it constant. Unset (or `null` in a JSON config) takes the model's recipe: none (the step
    /// schedule) except for the Euclidean SGCN, `[50, 100]` (euclidean-baselines.md §2.3).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lr_milestones: Option<Vec<usize>>,
    /// Not an official key: AgentFormer's default "linear" `LambdaLR` in place of the step
    /// schedule: the rate is constant for this many epochs, then decays linearly,
    /// `1 − (epoch − c) / (num_epochs − c + 1)` (the Euclidean AgentFormer's DLow on zara1,
    /// euclidean-baselines.md §4.5). Unset: the step (or milestone) schedule.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lr_constant_epochs: Option<usize>,
    /// Seed of weight initialisation, anchors and sampling.
    pub seed: u64,
    /// ET or Euclidean.
    pub space: Space,
    /// The data folder (default: the workspace's `data/`).
    pub data_dir: Option<String>,
    /// The batching regime of ET-space training; unset takes the backbone's (reference §4.2).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub batching: Option<Batching>,
    /// Early stopping (not in the reference, which always trains `num_epochs`): stop once this
    /// many epochs have passed without a strict improvement of the validation metric. Unset
    /// trains every epoch.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub patience: Option<usize>,
    /// What the models see is the data divided by this; `None` takes the dataset's
    /// (`Dataset::model_scale`: 20 on SDD and GCS, the author's setting, 1 on ETH/UCY). Another
    /// value is a study of the unit (docs/pixels.md), not the reproduction.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model_scale: Option<f64>,
    /// The backbone's own sizes, tagged by its name (`{"sgcn": {...}}`); unset takes the
    /// reference sizes of `baseline`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub backbone: Option<et_registry::BackboneConfig>,
    /// Where the S predictions start from (`"kmeans"`, unset: the clustered anchors of the method;
    /// `"none"`: every anchor is zero, so the backbone predicts the S coefficient vectors itself —
    /// Table 4's "+ Predicted trajectory", ET output without anchors).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub anchors: Option<Anchoring>,
    /// Euclidean space only: what the original model observes (`"euclidean"`, unset: its own
    /// input; `"et"`: the ET input with the original's Gaussian output, Table 4's "+ Observed
    /// trajectory", built for `baseline: sgcn`; docs/ablations.md).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub input: Option<InputSpace>,
    /// With `"input": "et"` only: the frame of the Gaussian head's displacements
    /// ([`OutputFrame`]; unset: `"descriptor"`, with which the Table 4 cells were trained).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub output_frame: Option<OutputFrame>,
    /// With `"input": "et"` only: what the Gaussian head is over ([`GaussianOutput`]; unset:
    /// `"displacements"`, the Table 4 cells').
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gaussian_output: Option<GaussianOutput>,
    /// The Euclidean AgentFormer's stage and its §7 reductions ([`AgentformerRun`]); only with
    /// `baseline: agentformer` in Euclidean space, where unset is stage 1 without reductions.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub agentformer: Option<AgentformerRun>,
    /// The anchors' k-means implementation (`"linfa"` or `"sklearn"`, `et_anchors::KMeansAlgorithm`);
    /// unset is linfa's, with which every committed cell was fitted.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kmeans: Option<et_anchors::KMeansAlgorithm>,
    /// The descriptor bases and anchors read from an official EigenTrajectory `state_dict` in
    /// safetensors (such as `tests/fixtures/parity/sgcn/weights.safetensors`, zara1's) instead of
    /// fitted, so that a run starts from exactly the official code's ET state
    /// (`EtState::read_official`); the checkpoints store the values read, as they store a fitted
    /// state. Unset fits them on train + val, as every cell. A study option (docs/table3.md), not
    /// the method's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub et_state_file: Option<String>,
    /// ET space only: the weights of the loss's three terms (`{"coeff": w, "ade": α, "fde": β}`);
    /// unset is the reference's, all 1. A study option (docs/ablations.md), not the method's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub loss_weights: Option<et_loss::LossWeights>,
    /// Not the reference's: the training and validation pedestrians that step farther than this
    /// (the data's units, px or m, per 0.4 s step; `et_data::SequenceConfig::max_step`) are left
    /// out of those splits, the ET fit included; the test split keeps every pedestrian, so the
    /// test figures stay comparable. Unset keeps everyone. For GCS's annotation jumps, which
    /// diverge the Euclidean SGCN (docs/pixels.md).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub train_max_step: Option<f64>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            dataset: "eth".into(),
            dataset_dir: None,
            checkpoint_dir: None,
            obs_len: 8,
            pred_len: 12,
            obs_step: 10,
            pred_step: 10,
            skip: 1,
            traj_dim: 2,
            k: 6,
            static_dist: None,
            obs_svd: true,
            pred_svd: true,
            num_samples: 20,
            baseline: "stgcnn".into(),
            batch_size: 128,
            num_epochs: 256,
            lr: 1e-3,
            weight_decay: 1e-4,
            clip_grad: Some(10.0),
            lr_schd: true,
            lr_schd_step: 64,
            lr_schd_gamma: 0.5,
            lr_milestones: None,
            lr_constant_epochs: None,
            seed: 0,
            space: Space::Et,
            data_dir: None,
            batching: None,
            backbone: None,
            anchors: None,
            input: None,
            output_frame: None,
            gaussian_output: None,
            agentformer: None,
            kmeans: None,
            et_state_file: None,
            loss_weights: None,
            train_max_step: None,
            patience: None,
            model_scale: None,
        }
    }
}

impl TrainConfig {
    /// The Euclidean Social-STGCNN recipe (euclidean-baselines.md §1.3): SGD 0.01, StepLR(150, 0.2),
    /// 250 epochs, no clipping, no weight decay.
    pub fn euclidean_stgcnn(dataset: &str) -> Self {
        Self {
            dataset: dataset.into(),
            space: Space::Euclidean,
            num_epochs: 250,
            lr: 0.01,
            weight_decay: 0.0,
            clip_grad: None,
            lr_schd_step: 150,
            lr_schd_gamma: 0.2,
            ..Self::default()
        }
    }

    /// The recipe of the original `baseline` model in Euclidean space on `dataset`
    /// ([`EuclideanRecipe::config`](crate::EuclideanRecipe::config)); a backbone without one is an
    /// error listing the Euclidean models there are.
    pub fn euclidean(dataset: &str, baseline: &str) -> Result<Self> {
        Ok(crate::euclidean::recipe(baseline)?.config(dataset))
    }

    /// A Euclidean config parsed from `text` with the keys `text` leaves out (and a `null`
    /// `lr_milestones`) taken from the model's recipe rather than from the ET defaults; other
    /// configs as they are.
    fn with_recipe_defaults(self, text: &str) -> Result<Self> {
        let recipe = match (self.space, crate::euclidean::recipe_of(&self)) {
            (Space::Euclidean, Ok(recipe)) => recipe,
            // ET space, or no such Euclidean model (`validated` says so).
            _ => return Ok(self),
        };
        let given: serde_json::Map<String, serde_json::Value> =
            serde_json::from_str(text).map_err(|e| Error::Config(e.to_string()))?;
        let serde_json::Value::Object(mut merged) =
            serde_json::to_value(recipe.config(&self.dataset)).map_err(|e| Error::Config(e.to_string()))?
        else {
            unreachable!("a config serialises to an object")
        };
        for (key, value) in given {
            if !(key == "lr_milestones" && value.is_null()) {
                merged.insert(key, value);
            }
        }
        serde_json::from_value(serde_json::Value::Object(merged)).map_err(|e| Error::Config(e.to_string()))
    }

    /// Parses a JSON config; unknown keys and wrong types are errors naming the file. In
    /// Euclidean space, missing keys take the model's recipe (`TrainConfig::euclidean`), not the
    /// ET defaults.
    pub fn from_json(text: &str, origin: &str) -> Result<Self> {
        let config: Self = serde_json::from_str(text).map_err(|e| Error::Config(format!("{origin}: {e}")))?;
        let config = config.with_recipe_defaults(text).map_err(|e| Error::Config(format!("{origin}: {e}")))?;
        config.validated().map_err(|e| match e {
            Error::Config(message) => Error::Config(format!("{origin}: {message}")),
            other => other,
        })
    }

    /// Checks ranges and combinations.
    pub fn validated(self) -> Result<Self> {
        let bad = |msg: String| Err(Error::Config(msg));
        if self.dataset.parse::<et_data::Dataset>().is_err() {
            return bad(format!("dataset {:?} is not one of eth, hotel, univ, zara1, zara2, sdd, gcs", self.dataset));
        }
        let entry = et_registry::entry(&self.baseline).map_err(|e| Error::Config(format!("baseline: {e}")))?;
        if let Some(backbone) = &self.backbone {
            if backbone.name() != entry.name {
                return bad(format!("backbone sizes are for {:?} but baseline is {:?}", backbone.name(), entry.name));
            }
            backbone.validate(self.k as i64).map_err(|e| Error::Config(e.to_string()))?;
        }
        if !self.obs_svd {
            return bad("obs_svd false (observing without the SVD) is not built; the reference ignores the flag".into());
        }
        if !self.pred_svd {
            let built = self.space == Space::Et && entry.name == "sgcn" && self.anchors == Some(Anchoring::None);
            if !built {
                return bad(format!(
                    "pred_svd false (the future predicted in coordinates, Table 4's + Observed trajectory) is built \
                     for ET-space sgcn with \"anchors\": \"none\" only, not {} in {} space with anchors {}",
                    entry.name,
                    if self.space == Space::Et { "ET" } else { "Euclidean" },
                    if self.anchors == Some(Anchoring::None) { "none" } else { "kmeans" }
                ));
            }
        }
        if let Some(weights) = &self.loss_weights {
            if self.space != Space::Et {
                return bad("loss_weights weigh the ET loss's terms; the Euclidean models have their own losses".into());
            }
            if let Some(problem) = weights.problem() {
                return bad(problem);
            }
        }
        if self.space == Space::Euclidean {
            crate::euclidean::recipe_of(&self)?;
            if let Some(et_registry::BackboneConfig::Agentformer(sizes)) = &self.backbone
                && sizes.scene_attention
            {
                return bad("scene_attention is an option of the ET bridge; the Euclidean AgentFormer sees one \
                            scene at a time"
                    .into());
            }
        }
        match (self.space, self.baseline.as_str(), &self.agentformer) {
            (Space::Euclidean, "agentformer", _) => self.agentformer_run().validate(&self)?,
            (_, _, Some(_)) => {
                return bad("the agentformer section is for baseline agentformer in Euclidean space".into());
            }
            _ => {}
        }
        if self.output_frame.is_some() && !self.et_input() {
            return bad("output_frame is the frame of the ET-input model's output: it needs \"input\": \"et\"".into());
        }
        if self.gaussian_output.is_some() && !self.et_input() {
            return bad("gaussian_output is the ET-input model's head: it needs \"input\": \"et\"".into());
        }
        if self.gaussian_output == Some(GaussianOutput::Coefficients)
            && self.output_frame.is_some_and(|frame| frame != OutputFrame::Descriptor)
        {
            return bad(
                "gaussian_output \"coefficients\" lives in the descriptor's frame: leave output_frame unset".into()
            );
        }
        if self.et_input() {
            let built = self.space == Space::Euclidean
                && crate::euclidean::recipe_of(&self).is_ok_and(crate::euclidean::EuclideanRecipe::has_et_input);
            if !built {
                let mut names: Vec<&str> =
                    crate::euclidean::EUCLIDEAN_RECIPES.iter().filter(|r| r.has_et_input()).map(|r| r.name).collect();
                names.dedup();
                return bad(format!(
                    "input \"et\" (the ET input with the original's output) is built for the Euclidean {} only, \
                     not for {} in {} space",
                    names.join(", "),
                    self.baseline,
                    match self.space {
                        Space::Et => "ET",
                        Space::Euclidean => "Euclidean",
                    }
                ));
            }
        }
        if self.et_state_file.is_some() {
            if self.space != Space::Et && !self.et_input() {
                return bad("et_state_file holds an ET state: it needs ET space or \"input\": \"et\"".into());
            }
            if self.kmeans.is_some() {
                return bad("et_state_file brings its own anchors: leave kmeans unset".into());
            }
        }
        if let Some(limit) = self.train_max_step {
            if !(limit.is_finite() && limit > 0.0) {
                return bad(format!("train_max_step {limit}: must be a positive, finite number"));
            }
            if self.space == Space::Euclidean && entry.name == "agentformer" {
                return bad("train_max_step filters the windows' loader; the Euclidean AgentFormer reads the \
                            recordings with its own"
                    .into());
            }
        }
        if self.model_scale.is_some_and(|scale| !(scale.is_finite() && scale > 0.0)) {
            return bad(format!("model_scale {:?}: must be a positive, finite number", self.model_scale));
        }
        if self.obs_len < 3 || self.pred_len < 2 || self.traj_dim != 2 {
            return bad("obs_len ≥ 3, pred_len ≥ 2 and traj_dim = 2 are required".into());
        }
        if self.k == 0 || self.k > 2 * self.obs_len.min(self.pred_len) {
            return bad(format!("k = {} must be in 1..={}", self.k, 2 * self.obs_len.min(self.pred_len)));
        }
        if self.num_samples == 0 || self.batch_size == 0 || self.num_epochs == 0 || self.lr_schd_step == 0 {
            return bad("num_samples, batch_size, num_epochs and lr_schd_step must be positive".into());
        }
        if self.lr_constant_epochs.is_some() && self.lr_milestones.is_some() {
            return bad("lr_constant_epochs (the linear schedule) and lr_milestones exclude each other".into());
        }
        if self.patience == Some(0) {
            return bad("patience must be positive (unset trains every epoch)".into());
        }
        if !(self.lr > 0.0 && self.weight_decay >= 0.0 && self.clip_grad.is_none_or(|c| c > 0.0)) {
            return bad("lr must be positive, weight_decay non-negative, clip_grad positive".into());
        }
        if !(self.lr_schd_gamma > 0.0 && self.lr_schd_gamma.is_finite()) {
            return bad(format!("lr_schd_gamma = {}: must be positive and finite", self.lr_schd_gamma));
        }
        if let Some(milestones) = &self.lr_milestones
            && !milestones.windows(2).all(|w| w[0] < w[1])
        {
            return bad(format!("lr_milestones = {milestones:?}: must be strictly increasing"));
        }
        if self.num_samples > MAX_SAMPLES {
            // The Euclidean baseline draws S futures per pedestrian at prediction time.
            return bad(format!("num_samples = {}: at most {MAX_SAMPLES}", self.num_samples));
        }
        let parameters = self.parameter_bound();
        if parameters.is_nan() || parameters > MAX_PARAMETERS as f64 {
            return bad(format!(
                "the model would hold about {parameters:.3e} parameters, more than the {MAX_PARAMETERS} allowed \
                 (check obs_len, pred_len, k, num_samples and the backbone sizes)"
            ));
        }
        if let et_registry::BackboneConfig::Pecnet(c) = &self.backbone_config()
            && c.nonlocal_pools > MAX_POOLS
        {
            return bad(format!("nonlocal_pools = {}: at most {MAX_POOLS}", c.nonlocal_pools));
        }
        if self.space == Space::Euclidean && self.batching.is_some() {
            return bad(
                "batching applies to ET-space training; the Euclidean baseline keeps its original recipe".into()
            );
        }
        Ok(self)
    }

    /// An upper bound of the number of values the configured model allocates for its parameters
    /// and buffers (the backbone in ET space, the original model in Euclidean space), from
    /// the sizes alone, before anything is allocated. [`validated`](Self::validated) refuses more
    /// than 2²⁷ (512 MiB of float32; the reference models hold a few million), so that a config or
    /// checkpoint with absurd sizes is an error rather than an allocation that aborts the process
    /// or exhausts the memory. It also refuses more than 10,000 samples and, for PECNet, more than
    /// 1,024 non-local pooling rounds.
    pub fn parameter_bound(&self) -> f64 {
        let (k, s) = (self.k as f64, self.num_samples as f64);
        match self.space {
            Space::Euclidean if self.baseline == "sgcn" => match self.backbone_config() {
                et_registry::BackboneConfig::Sgcn(c) => {
                    sgcn_euclidean_bound(&c, self.obs_len as f64, self.pred_len as f64)
                }
                _ => f64::NAN,
            },
            // The flattened past in, the intermediate points out (euclidean-baselines.md §3.1).
            Space::Euclidean if self.baseline == "pecnet" => match self.backbone_config() {
                et_registry::BackboneConfig::Pecnet(c) => {
                    pecnet_bound(&c, 2.0 * self.obs_len as f64, 2.0 * (self.pred_len as f64 - 1.0))
                }
                _ => f64::NAN,
            },
            Space::Euclidean if self.baseline == "agentformer" => {
                crate::agentformer::parameter_bound(self).unwrap_or(f64::NAN)
            }
            Space::Euclidean => stgcnn_bound(2.0, 5.0, self.obs_len as f64, self.pred_len as f64, 5.0, 3.0),
            Space::Et => backbone_bound(&self.backbone_config(), k, s),
        }
    }

    /// The batching regime: the configured one, or the backbone's in the reference (§4.2).
    pub fn batching(&self) -> Batching {
        self.batching.unwrap_or_else(|| self.entry().regime)
    }

    /// The backbone's registry entry.
    pub fn entry(&self) -> &'static et_registry::Entry {
        et_registry::entry(&self.baseline).expect("validated")
    }

    /// The backbone's sizes: the configured ones, or the reference's.
    pub fn backbone_config(&self) -> et_registry::BackboneConfig {
        self.backbone.clone().unwrap_or_else(|| self.entry().default_config())
    }

    /// The dataset.
    pub fn dataset(&self) -> et_data::Dataset {
        self.dataset.parse().expect("validated")
    }

    /// Coefficients the backbone predicts per sample: k, or 2·T_pred without the future's SVD
    /// ([`pred_svd`](Self::pred_svd)).
    pub fn pred_k(&self) -> usize {
        if self.pred_svd { self.k } else { 2 * self.pred_len }
    }

    /// Whether a Euclidean model observes the ET input (`"input": "et"`).
    pub fn et_input(&self) -> bool {
        self.input == Some(InputSpace::Et)
    }

    /// `model_scale`, or the dataset's.
    pub fn model_scale(&self) -> f64 {
        self.model_scale.unwrap_or_else(|| self.dataset().model_scale())
    }

    /// `static_dist`, or the dataset's official value, in the model's units (the data's divided
    /// by `Dataset::model_scale`: 0.326 on SDD and GCS, as the author's loader has it).
    pub fn static_dist(&self) -> f64 {
        self.static_dist.unwrap_or_else(|| self.dataset().static_dist() / self.model_scale())
    }

    /// Whether a run with `epochs_done` epochs whose best was `best_epoch` stops here under
    /// [`patience`](Self::patience): that many epochs since the best. A function of the record
    /// alone, so a resumed run stops where an uninterrupted one would.
    pub fn stops_early(&self, epochs_done: usize, best_epoch: Option<usize>) -> bool {
        match (self.patience, best_epoch) {
            // Saturating: `best + 1 + patience` wrapped for a huge patience (`u64::MAX` as "never")
            // and stopped the run at once (release) or panicked (debug).
            (Some(patience), Some(best)) => epochs_done >= best.saturating_add(1).saturating_add(patience),
            _ => false,
        }
    }

    /// Learning rate of an epoch under the step schedule.
    pub fn lr_at(&self, epoch: usize) -> f64 {
        // The step count saturates: `as i32` alone wrapped past 2³¹ steps (a negative power).
        let steps = i32::try_from(epoch / self.lr_schd_step).unwrap_or(i32::MAX);
        // MultiStepLR: one factor per milestone reached.
        let steps = self.lr_milestones.as_ref().map_or(steps, |milestones| {
            i32::try_from(milestones.iter().filter(|&&m| m <= epoch).count()).unwrap_or(i32::MAX)
        });
        match (self.lr_schd, self.lr_constant_epochs) {
            (false, _) => self.lr,
            (true, Some(constant)) => {
                let decayed = epoch.saturating_sub(constant) as f64;
                self.lr * (1.0 - decayed / (self.num_epochs.saturating_sub(constant) + 1) as f64)
            }
            (true, None) => self.lr * self.lr_schd_gamma.powi(steps),
        }
    }

    /// The Euclidean AgentFormer's section: the configured one, or stage 1 without reductions.
    pub fn agentformer_run(&self) -> AgentformerRun {
        self.agentformer.clone().unwrap_or_default()
    }

    /// The training stage a Euclidean recipe is for: `vae` or `dlow` for AgentFormer, none for the
    /// single-stage models and for every ET-space run (ET-AgentFormer trains in one stage).
    pub fn stage(&self) -> Option<&'static str> {
        (self.space == Space::Euclidean && self.baseline == "agentformer").then(|| self.agentformer_run().stage.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batching_defaults_to_the_backbones_regime_and_can_be_chosen() {
        let default = TrainConfig::from_json(r#"{"dataset": "zara1"}"#, "default.json").expect("valid");
        assert_eq!(default.batching(), Batching::Sequenced);
        let collated =
            TrainConfig::from_json(r#"{"dataset": "zara1", "batching": "collated"}"#, "collated.json").expect("valid");
        assert_eq!(collated.batching(), Batching::Collated);
        let error = TrainConfig::from_json(r#"{"batching": "shuffled"}"#, "bad.json").expect_err("unknown regime");
        assert!(error.to_string().contains("bad.json") && error.to_string().contains("shuffled"), "{error}");
    }

    #[test]
    fn an_unset_regime_is_not_written_so_earlier_configs_stay_byte_identical() {
        let written = serde_json::to_value(TrainConfig::default()).expect("serialises");
        assert!(written.get("batching").is_none());
        let chosen = TrainConfig { batching: Some(Batching::Collated), ..TrainConfig::default() };
        assert_eq!(serde_json::to_value(chosen).expect("serialises")["batching"], "collated");
    }

    #[test]
    fn unknown_backbones_are_errors_that_list_the_registered_ones() {
        let error = TrainConfig::from_json(r#"{"baseline": "sgcnn"}"#, "typo.json").expect_err("unknown");
        let message = error.to_string();
        assert!(message.contains("sgcnn") && message.contains("stgcnn"), "{message}");
    }

    #[test]
    fn backbone_sizes_must_belong_to_the_baseline_and_be_valid() {
        let config =
            TrainConfig::from_json(r#"{"backbone": {"stgcnn": {"n_txpcnn": 4}}}"#, "sizes.json").expect("valid");
        assert_eq!(config.backbone_config(), et_registry::BackboneConfig::Stgcnn(et_stgcnn_sizes(4)));
        let error = TrainConfig::from_json(r#"{"backbone": {"stgcnn": {"n_txpcnn": 1}}}"#, "small.json")
            .expect_err("too few layers");
        assert!(error.to_string().contains("n_txpcnn"), "{error}");
    }

    /// The values every backbone (and the Euclidean baseline) really allocates, for the reference
    /// sizes and for larger and smaller ones, are at most `parameter_bound` and not far below:
    /// the bound that keeps absurd sizes out must stay an upper bound when a backbone changes.
    #[test]
    fn the_parameter_bound_bounds_what_every_backbone_allocates() {
        let scaled = |name: &str, factor: f64| {
            let mut sizes = serde_json::to_value(et_registry::entry(name).expect("registered").default_config())
                .expect("serialises");
            fn scale(v: &mut serde_json::Value, factor: f64) {
                match v {
                    serde_json::Value::Array(items) => items.iter_mut().for_each(|i| scale(i, factor)),
                    serde_json::Value::Object(map) => map.values_mut().for_each(|i| scale(i, factor)),
                    serde_json::Value::Number(n) if n.is_u64() => {
                        let value = n.as_u64().expect("u64") as f64;
                        *v = serde_json::json!(((value * factor).round() as u64).max(1));
                    }
                    _ => {}
                }
            }
            if name != "implicit" {
                scale(&mut sizes, factor);
            }
            if let Some(heads) = sizes.pointer_mut(&format!("/{name}/heads")) {
                *heads = serde_json::json!(1);
            }
            serde_json::from_value::<et_registry::BackboneConfig>(sizes).expect("sizes")
        };
        let mut checked = 0;
        for entry in et_registry::BACKBONES {
            for (factor, k, s) in [(1.0, 6, 20), (2.0, 4, 3), (0.5, 12, 40)] {
                let sizes = scaled(entry.name, factor);
                if sizes.validate(k).is_err() {
                    continue;
                }
                let config = TrainConfig {
                    baseline: entry.name.into(),
                    backbone: Some(sizes.clone()),
                    k: k as usize,
                    num_samples: s as usize,
                    ..TrainConfig::default()
                };
                let vars = tch::nn::VarStore::new(tch::Device::Cpu);
                let _backbone = sizes.build(&vars.root(), k, s).expect("builds");
                let actual: i64 = vars.variables().values().map(tch::Tensor::numel).map(|n| n as i64).sum();
                let bound = config.parameter_bound();
                assert!(
                    actual as f64 <= bound && bound <= 3.0 * actual as f64 + 1000.0,
                    "{} ×{factor}: {actual} values, bound {bound}",
                    entry.name
                );
                checked += 1;
            }
        }
        assert!(checked >= et_registry::BACKBONES.len(), "{checked} configurations checked");
        for (obs_len, pred_len) in [(8, 12), (3, 30)] {
            let config = TrainConfig { obs_len, pred_len, ..TrainConfig::euclidean_stgcnn("eth") };
            let vars = tch::nn::VarStore::new(tch::Device::Cpu);
            let _net = et_stgcnn::EuclideanStgcnn::new(&vars.root(), obs_len as i64, pred_len as i64);
            let actual: i64 = vars.variables().values().map(tch::Tensor::numel).map(|n| n as i64).sum();
            let bound = config.parameter_bound();
            assert!(
                actual as f64 <= bound && bound <= 3.0 * actual as f64 + 1000.0,
                "euclidean: {actual} values, bound {bound}"
            );
        }
    }

    #[test]
    fn absurd_sizes_are_refused_before_anything_is_allocated() {
        for json in [
            r#"{"backbone": {"stgcnn": {"n_txpcnn": 2147483648}}}"#,
            r#"{"baseline": "pecnet", "backbone": {"pecnet": {"dec_size": [1099511627776]}}}"#,
            r#"{"num_samples": 1000000000}"#,
            r#"{"space": "euclidean", "num_samples": 18446744073709551615}"#,
            r#"{"space": "euclidean", "obs_len": 100000000, "pred_len": 100000000}"#,
            r#"{"baseline": "agentformer", "backbone": {"agentformer": {"max_t_len": 4611686018427387904}}}"#,
            r#"{"baseline": "pecnet", "backbone": {"pecnet": {"nonlocal_pools": 1000000000}}}"#,
        ] {
            let error = TrainConfig::from_json(json, "huge.json").expect_err(json).to_string();
            assert!(
                error.contains("huge.json") && (error.contains("parameters") || error.contains("at most")),
                "{error}"
            );
        }
        for entry in et_registry::BACKBONES {
            let config = TrainConfig { baseline: entry.name.into(), ..TrainConfig::default() };
            assert!(config.parameter_bound() < MAX_PARAMETERS as f64 / 8.0, "{}", entry.name);
        }
    }

    fn et_stgcnn_sizes(n_txpcnn: usize) -> et_stgcnn::EtStgcnnConfig {
        et_stgcnn::EtStgcnnConfig { n_txpcnn }
    }

    #[test]
    fn range_errors_name_the_file_and_a_non_positive_gamma_is_refused() {
        for (json, field) in [(r#"{"lr_schd_gamma": 0}"#, "lr_schd_gamma"), (r#"{"lr": -1}"#, "lr")] {
            let error = TrainConfig::from_json(json, "configs/bad.json").expect_err("out of range").to_string();
            assert!(error.contains("configs/bad.json") && error.contains(field), "{error}");
        }
    }

    #[test]
    fn patience_stops_that_many_epochs_after_the_best() {
        let config = TrainConfig { patience: Some(3), ..TrainConfig::default() };
        // Best at epoch 4: epochs 5, 6, 7 bring no improvement, so the run stops after 8 epochs.
        assert!(!config.stops_early(7, Some(4)));
        assert!(config.stops_early(8, Some(4)));
        assert!(!TrainConfig::default().stops_early(200, Some(4)));
        assert!(TrainConfig { patience: Some(0), ..TrainConfig::default() }.validated().is_err());
    }

    #[test]
    fn the_euclidean_baseline_refuses_a_batching_regime() {
        let config = TrainConfig { batching: Some(Batching::Sequenced), ..TrainConfig::euclidean_stgcnn("eth") };
        let error = config.validated().expect_err("euclidean has its own recipe");
        assert!(error.to_string().contains("batching"), "{error}");
    }

    #[test]
    fn scene_attention_is_refused_outside_the_et_bridge() {
        let sizes = || {
            Some(et_registry::BackboneConfig::Agentformer(et_registry::AgentformerConfig {
                scene_attention: true,
                ..Default::default()
            }))
        };
        let et = TrainConfig { baseline: "agentformer".into(), backbone: sizes(), ..TrainConfig::default() };
        et.validated().expect("the ET bridge's option");
        let euclidean =
            TrainConfig { backbone: sizes(), ..TrainConfig::euclidean("eth", "agentformer").expect("recipe") };
        let error = euclidean.validated().expect_err("not the original's").to_string();
        assert!(error.contains("scene_attention"), "{error}");
    }
}
