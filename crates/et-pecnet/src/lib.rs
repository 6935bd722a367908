//! PECNet (Mangalam et al., ECCV 2020) for EigenTrajectory: the ET-space bridge of the reference
//! (§3.4), an [`et_backbone::Backbone`], and the original model in coordinate space
//! ([`EuclideanPecnet`], euclidean-baselines.md §3), built from the same blocks.
//!
//! Only PECNet's deterministic `predict` path runs: the past encoder reads the k observed ET
//! coefficients, the destination encoder reads the batch-centred origin, three rounds of non-local
//! social pooling mix pedestrians of the same scene, and the predictor emits `k · S` values per
//! pedestrian, which become the anchor corrections `(k, N, S)`.
//!
//! Parity quirks kept on purpose:
//! - the centred origin `o` doubles as PECNet's "destination" *and* as its `initial_pos` (§8
//!   item 9), so it enters both through `encoder_dest` and raw into the 34-dimensional features;
//! - the pooling weights are `softmax(θ φᵀ)` over *all* N pedestrians of the batch, then multiplied
//!   by the block-diagonal scene mask, then L1-normalised per row (`max(‖row‖₁, 1e-12)`): in a
//!   collated batch the other scenes' logits still enter the softmax denominator before the mask
//!   removes them (mathematically a no-op, numerically not quite);
//! - the predictor's 120 outputs are read as `(k, S)`, i.e. column = coefficient · S + sample;
//! - `encoder_latent` and `decoder` (the CVAE path) are built with their official names and shapes
//!   but never called, so they never get a gradient;
//! - no dropout anywhere, so `train` changes nothing.
//!
//! (Compiled, not run, by `cargo test`: doctest binaries live outside the rpath that finds
//! libtorch; the crate's tests run the same calls.)
//!
//! ```no_run,standalone_crate
//! use et_backbone::{Backbone, EtInput};
//! use et_pecnet::{EtPecnet, PecnetConfig};
//! use tch::{Device, Kind, Tensor, nn::VarStore};
//!
//! let vs = VarStore::new(Device::Cpu);
//! let pecnet = EtPecnet::new(&vs.root(), 6, 20, &PecnetConfig::default());
//! let x = Tensor::randn([8, 5], (Kind::Float, Device::Cpu)); // 6 coefficients + 2 origin rows, 5 pedestrians
//! let input = EtInput { prepared: pecnet.prepare(&x, &[2, 3]), x, scene_sizes: vec![2, 3] };
//! assert_eq!(pecnet.forward(&input, true)?.size(), [6, 5, 20]);
//! # Ok::<(), et_backbone::Error>(())
//! ```

mod error;
mod euclidean;

pub use error::{Error, Result};
pub use euclidean::{
    DATA_SCALE_ETH_UCY, DATA_SCALE_SDD, EuclideanPecnet, PecnetInput, PecnetLoss, PecnetTrainOutput, ProtocolErrors,
    SIGMA, time_reversed,
};

use et_backbone::layers::{Mlp, Trace, record};
use et_backbone::{Backbone, EtInput};
use tch::{Tensor, nn};

/// The registry name of this backbone.
pub const NAME: &str = "pecnet";

/// Width of PECNet's destination (and `initial_pos`): the x and y rows of the origin.
const DEST_DIM: i64 = 2;

/// Floor of the L1 row norm in the pooling's normalisation (`F.normalize`'s default eps).
const NORMALIZE_EPS: f64 = 1e-12;

/// PECNet's own sizes; the defaults are the reference's `optimal.yaml`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PecnetConfig {
    /// Hidden widths of the past encoder (k coefficients → `fdim`).
    pub enc_past_size: Vec<i64>,
    /// Hidden widths of the destination encoder (2 origin values → `fdim`).
    pub enc_dest_size: Vec<i64>,
    /// Hidden widths of the latent encoder (`2·fdim → 2·zdim`; built, never called).
    pub enc_latent_size: Vec<i64>,
    /// Hidden widths of the destination decoder (`fdim + zdim → 2`; built, never called).
    pub dec_size: Vec<i64>,
    /// Hidden widths of the predictor (`2·fdim + 2 → k·S`).
    pub predictor_hidden_size: Vec<i64>,
    /// Hidden widths of the pooling's θ MLP.
    pub non_local_theta_size: Vec<i64>,
    /// Hidden widths of the pooling's φ MLP.
    pub non_local_phi_size: Vec<i64>,
    /// Hidden widths of the pooling's g MLP (its output is the feature width `2·fdim + 2`).
    pub non_local_g_size: Vec<i64>,
    /// Output width of θ and φ, the space of the pooling's similarity logits.
    pub non_local_dim: i64,
    /// Width of the past and destination features.
    pub fdim: i64,
    /// Width of the latent code (only sizes the unused CVAE modules).
    pub zdim: i64,
    /// Rounds of non-local social pooling.
    pub nonlocal_pools: usize,
}

impl PecnetConfig {
    /// Checks the sizes; the error names the offending field.
    pub fn validate(&self) -> Result<(), String> {
        et_backbone::check_widths(&[
            ("enc_past_size", &self.enc_past_size),
            ("enc_dest_size", &self.enc_dest_size),
            ("enc_latent_size", &self.enc_latent_size),
            ("dec_size", &self.dec_size),
            ("predictor_hidden_size", &self.predictor_hidden_size),
            ("non_local_theta_size", &self.non_local_theta_size),
            ("non_local_phi_size", &self.non_local_phi_size),
            ("non_local_g_size", &self.non_local_g_size),
            ("non_local_dim", &[self.non_local_dim]),
            ("fdim", &[self.fdim]),
            ("zdim", &[self.zdim]),
        ])
    }
}

impl Default for PecnetConfig {
    fn default() -> Self {
        Self {
            enc_past_size: vec![512, 256],
            enc_dest_size: vec![8, 16],
            enc_latent_size: vec![8, 50],
            dec_size: vec![1024, 512, 1024],
            predictor_hidden_size: vec![1024, 512, 256],
            non_local_theta_size: vec![256, 128, 64],
            non_local_phi_size: vec![256, 128, 64],
            non_local_g_size: vec![256, 128, 64],
            non_local_dim: 128,
            fdim: 16,
            zdim: 16,
            nonlocal_pools: 3,
        }
    }
}

/// The ET bridge: `X = [C_obs ; o]` `(k + 2, N)` in, the correction `(k, N, S)` out. Parameter
/// paths are the official ones (`encoder_past.layers.0.weight`, …).
#[derive(Debug)]
pub struct EtPecnet {
    encoder_past: Mlp,
    encoder_dest: Mlp,
    pooling: SocialPooling,
    predictor: Mlp,
    k: i64,
    samples: i64,
}

impl EtPecnet {
    /// `k` ET coefficients, `samples` anchors (S), PyTorch's default initialisation throughout
    /// (the reference does no explicit initialisation).
    pub fn new(path: &nn::Path, k: i64, samples: i64, config: &PecnetConfig) -> Self {
        let c = config;
        let features = 2 * c.fdim + DEST_DIM;
        Self::build_unused(path, c);
        Self {
            encoder_past: Mlp::new(path / "encoder_past", k, &c.enc_past_size, c.fdim),
            encoder_dest: Mlp::new(path / "encoder_dest", DEST_DIM, &c.enc_dest_size, c.fdim),
            pooling: SocialPooling::new(path, c),
            predictor: Mlp::new(path / "predictor", features, &c.predictor_hidden_size, k * samples),
            k,
            samples,
        }
    }

    /// The CVAE modules of PECNet's training path, which `predict` never calls: built only so
    /// that every official parameter has its counterpart in the VarStore.
    fn build_unused(path: &nn::Path, c: &PecnetConfig) {
        let _ = Mlp::new(path / "encoder_latent", 2 * c.fdim, &c.enc_latent_size, 2 * c.zdim);
        let _ = Mlp::new(path / "decoder", c.fdim + c.zdim, &c.dec_size, DEST_DIM);
    }

    /// The forward pass with its intermediates, named as the parity fixture's tensors without
    /// their `hook.` prefix: `pre.past`, `pre.generated_dest`, `pre.initial_pos`, `pre.mask`,
    /// `bb.<module>[.layers.<i>][@<round>]` (each Linear's output before its ReLU, each MLP's
    /// output; `@<round>` for the pooling MLPs) and `raw_out`.
    ///
    /// # Shapes
    /// `input.x`: `(k + 2, N)` → `(k, N, S)` and the named tensors.
    pub fn forward_traced(&self, input: &EtInput) -> et_backbone::Result<(Tensor, Vec<(String, Tensor)>)> {
        let mut trace = Vec::new();
        let out = self.run(input, &mut Some(&mut trace))?;
        Ok((out, trace))
    }

    fn run(&self, input: &EtInput, trace: &mut Trace) -> et_backbone::Result<Tensor> {
        let n = input.x.size().get(1).copied().unwrap_or(0);
        et_backbone::check_shape(NAME, "X", &input.x, &[self.k + 2, n])?;
        // Checked before building the mask, which would try to allocate for a negative size.
        input.check_scene_sizes(NAME)?;
        let mask = input.scene_mask();
        let past = input.x.narrow(0, 0, self.k).tr(); // (N, k)
        // The origin is both the "destination" and `initial_pos` (§8 item 9).
        let dest = input.x.narrow(0, self.k, DEST_DIM).tr(); // (N, 2)
        record(trace, || "pre.past".into(), &past);
        record(trace, || "pre.generated_dest".into(), &dest);
        record(trace, || "pre.initial_pos".into(), &dest);
        record(trace, || "pre.mask".into(), &mask);

        let past_features = self.encoder_past.forward_traced(&past, trace, "encoder_past", "");
        let dest_features = self.encoder_dest.forward_traced(&dest, trace, "encoder_dest", "");
        let h = Tensor::cat(&[past_features, dest_features, dest], 1); // (N, 2·fdim + 2)
        let h = self.pooling.forward_traced(&h, &mask.to_kind(h.kind()), trace);
        let raw = self.predictor.forward_traced(&h, trace, "predictor", ""); // (N, k·S)
        record(trace, || "raw_out".into(), &raw);
        // Column = coefficient · S + sample.
        Ok(raw.view([n, self.k, self.samples]).permute([1, 0, 2]))
    }
}

impl Backbone for EtPecnet {
    fn name(&self) -> &'static str {
        NAME
    }

    /// Pools within each scene of the batch (the scene mask of `input.scene_sizes`); no dropout,
    /// so `train` changes nothing.
    fn forward(&self, input: &EtInput, _train: bool) -> et_backbone::Result<Tensor> {
        self.run(input, &mut None)
    }
}

/// PECNet's non-local social pooling, shared by the ET bridge and the original model: the θ, φ
/// and g MLPs (official paths `non_local_theta`, `non_local_phi`, `non_local_g`), applied
/// `nonlocal_pools` times with the same weights.
#[derive(Debug)]
pub(crate) struct SocialPooling {
    theta: Mlp,
    phi: Mlp,
    g: Mlp,
    rounds: usize,
}

impl SocialPooling {
    /// The three MLPs on the `2·fdim + 2` features, in the order θ, φ, g.
    pub(crate) fn new(path: &nn::Path, c: &PecnetConfig) -> Self {
        let features = 2 * c.fdim + DEST_DIM;
        Self {
            theta: Mlp::new(path / "non_local_theta", features, &c.non_local_theta_size, c.non_local_dim),
            phi: Mlp::new(path / "non_local_phi", features, &c.non_local_phi_size, c.non_local_dim),
            g: Mlp::new(path / "non_local_g", features, &c.non_local_g_size, features),
            rounds: c.nonlocal_pools,
        }
    }

    /// Every round, each traced with the suffix `@<round>`.
    ///
    /// # Shapes
    /// `h`: `(N, F)`, `mask`: `(N, N)` float → `(N, F)`.
    pub(crate) fn forward_traced(&self, h: &Tensor, mask: &Tensor, trace: &mut Trace) -> Tensor {
        (0..self.rounds).fold(h.shallow_clone(), |h, round| self.round(&h, mask, trace, &format!("@{round}")))
    }

    /// One round: `h + normalize₁(softmax(θ(h) φ(h)ᵀ) ⊙ mask) · g(h)`.
    ///
    /// # Shapes
    /// `h`: `(N, F)`, `mask`: `(N, N)` float → `(N, F)`.
    fn round(&self, h: &Tensor, mask: &Tensor, trace: &mut Trace, suffix: &str) -> Tensor {
        let theta = self.theta.forward_traced(h, trace, "non_local_theta", suffix);
        let phi = self.phi.forward_traced(h, trace, "non_local_phi", suffix);
        // Softmax over the whole batch, then the scene mask, then L1 row normalisation.
        let weights = theta.matmul(&phi.tr()).softmax(-1, h.kind()) * mask;
        let norm = weights.norm_scalaropt_dim(1, [1i64].as_slice(), true).clamp_min(NORMALIZE_EPS);
        let weights = weights / norm;
        let g = self.g.forward_traced(h, trace, "non_local_g", suffix);
        weights.matmul(&g) + h
    }
}
