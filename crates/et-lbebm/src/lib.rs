//! LB-EBM (Pang et al., CVPR 2021) for EigenTrajectory: the ET-space bridge of the reference
//! (§3.6), an [`et_backbone::Backbone`].
//!
//! Only LB-EBM's `predict` path runs, and in the ET bridge it is a deterministic MLP: the past
//! encoder reads the k observed ET coefficients, the destination encoder reads the batch-centred
//! origin, and the predictor maps both feature vectors to `k · S` values per pedestrian, which
//! become the anchor corrections `(k, N, S)`. Pedestrians do not interact.
//!
//! Parity quirks kept on purpose:
//! - the centred origin `o` plays LB-EBM's (single sub-goal) "destination" (§8 item 9);
//! - no social pooling, no Langevin sampling, no latent code: the non-local θ/φ/g MLPs, the latent
//!   encoder, the decoder and the energy-based model are built with their official names and
//!   shapes (so the official state_dict maps 1:1) but never called, so they never get a gradient;
//! - the predictor's 120 outputs are read as `(k, S)`, i.e. column = coefficient · S + sample;
//! - no dropout anywhere, so `train` changes nothing.
//!
//! (Compiled, not run, by `cargo test`: doctest binaries live outside the rpath that finds
//! libtorch; the crate's tests run the same calls.)
//!
//! ```no_run,standalone_crate
//! use et_backbone::{Backbone, EtInput};
//! use et_lbebm::{EtLbebm, LbebmConfig};
//! use tch::{Device, Kind, Tensor, nn::VarStore};
//!
//! let vs = VarStore::new(Device::Cpu);
//! let lbebm = EtLbebm::new(&vs.root(), 6, 20, &LbebmConfig::default());
//! let x = Tensor::randn([8, 5], (Kind::Float, Device::Cpu)); // 6 coefficients + 2 origin rows, 5 pedestrians
//! let input = EtInput { prepared: lbebm.prepare(&x, &[5]), x, scene_sizes: vec![5] };
//! assert_eq!(lbebm.forward(&input, true)?.size(), [6, 5, 20]);
//! # Ok::<(), et_backbone::Error>(())
//! ```

use et_backbone::layers::{Mlp, Trace, record};
use et_backbone::{Backbone, EtInput};
use tch::{Tensor, nn};

/// The registry name of this backbone.
pub const NAME: &str = "lbebm";

/// Width of LB-EBM's destination: 2 coordinates of its one sub-goal, here the origin's x and y.
const DEST_DIM: i64 = 2;

/// LB-EBM's own sizes; the defaults are the reference's.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LbebmConfig {
    /// Hidden widths of the past encoder (k coefficients → `fdim`).
    pub enc_past_size: Vec<i64>,
    /// Hidden widths of the destination encoder (2 origin values → `fdim`).
    pub enc_dest_size: Vec<i64>,
    /// Hidden widths of the latent encoder (`2·fdim → 2·zdim`; built, never called).
    pub enc_latent_size: Vec<i64>,
    /// Hidden widths of the destination decoder (`fdim + zdim → 2`; built, never called).
    pub dec_size: Vec<i64>,
    /// Hidden widths of the predictor (`2·fdim → k·S`).
    pub predictor_hidden_size: Vec<i64>,
    /// Hidden widths of the social pooling's θ MLP (`fdim → non_local_dim`; built, never called).
    pub non_local_theta_size: Vec<i64>,
    /// Hidden widths of the social pooling's φ MLP (`fdim → non_local_dim`; built, never called).
    pub non_local_phi_size: Vec<i64>,
    /// Hidden widths of the social pooling's g MLP (`fdim → fdim`; built, never called).
    pub non_local_g_size: Vec<i64>,
    /// Output width of θ and φ.
    pub non_local_dim: i64,
    /// Width of the past and destination features.
    pub fdim: i64,
    /// Width of the latent code (only sizes the unused modules).
    pub zdim: i64,
    /// Width of the energy-based model's two hidden layers (built, never called).
    pub ebm_hidden_dim: i64,
    /// Outputs of the energy-based model (built, never called).
    pub ebm_outputs: i64,
}

impl LbebmConfig {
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
            ("ebm_hidden_dim", &[self.ebm_hidden_dim]),
            ("ebm_outputs", &[self.ebm_outputs]),
        ])
    }
}

impl Default for LbebmConfig {
    fn default() -> Self {
        Self {
            enc_past_size: vec![512, 256],
            enc_dest_size: vec![256, 128],
            enc_latent_size: vec![256, 512],
            dec_size: vec![1024, 512, 1024],
            predictor_hidden_size: vec![1024, 512, 256],
            non_local_theta_size: vec![256, 128, 64],
            non_local_phi_size: vec![256, 128, 64],
            non_local_g_size: vec![256, 128, 64],
            non_local_dim: 128,
            fdim: 16,
            zdim: 16,
            ebm_hidden_dim: 200,
            ebm_outputs: 1,
        }
    }
}

/// The ET bridge: `X = [C_obs ; o]` `(k + 2, N)` in, the correction `(k, N, S)` out. Parameter
/// paths are the official ones (`encoder_past.layers.0.weight`, `EBM.0.weight`, …).
#[derive(Debug)]
pub struct EtLbebm {
    encoder_past: Mlp,
    encoder_dest: Mlp,
    predictor: Mlp,
    k: i64,
    samples: i64,
}

impl EtLbebm {
    /// `k` ET coefficients, `samples` anchors (S), PyTorch's default initialisation throughout
    /// (the reference does no explicit initialisation).
    pub fn new(path: &nn::Path, k: i64, samples: i64, config: &LbebmConfig) -> Self {
        let c = config;
        Self::build_unused(path, c);
        Self {
            encoder_past: Mlp::new(path / "encoder_past", k, &c.enc_past_size, c.fdim),
            encoder_dest: Mlp::new(path / "encoder_dest", DEST_DIM, &c.enc_dest_size, c.fdim),
            predictor: Mlp::new(path / "predictor", 2 * c.fdim, &c.predictor_hidden_size, k * samples),
            k,
            samples,
        }
    }

    /// The modules of LB-EBM's training and sampling paths, which `predict` never calls: built
    /// only so that every official parameter has its counterpart in the VarStore.
    fn build_unused(path: &nn::Path, c: &LbebmConfig) {
        let _ = Mlp::new(path / "encoder_latent", 2 * c.fdim, &c.enc_latent_size, 2 * c.zdim);
        let _ = Mlp::new(path / "decoder", c.fdim + c.zdim, &c.dec_size, DEST_DIM);
        let _ = Mlp::new(path / "non_local_theta", c.fdim, &c.non_local_theta_size, c.non_local_dim);
        let _ = Mlp::new(path / "non_local_phi", c.fdim, &c.non_local_phi_size, c.non_local_dim);
        let _ = Mlp::new(path / "non_local_g", c.fdim, &c.non_local_g_size, c.fdim);
        // `EBM = Sequential(Linear, GELU, Linear, GELU, Linear)`: its Linears sit at 0, 2 and 4.
        let ebm = path / "EBM";
        let dims = [c.zdim + c.fdim, c.ebm_hidden_dim, c.ebm_hidden_dim, c.ebm_outputs];
        for (i, d) in dims.windows(2).enumerate() {
            let _ = et_backbone::layers::linear(&ebm / (2 * i), d[0], d[1], true);
        }
    }

    /// The forward pass with its intermediates, named as the parity fixture's tensors without
    /// their `hook.` prefix: `pre.past`, `pre.generated_dest`, `bb.<module>[.layers.<i>]` (each
    /// Linear's output before its ReLU, each MLP's output) and `raw_out`.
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
        let past = input.x.narrow(0, 0, self.k).tr(); // (N, k)
        // The origin plays the destination (§8 item 9).
        let dest = input.x.narrow(0, self.k, DEST_DIM).tr(); // (N, 2)
        record(trace, || "pre.past".into(), &past);
        record(trace, || "pre.generated_dest".into(), &dest);

        let past_features = self.encoder_past.forward_traced(&past, trace, "encoder_past", "");
        let dest_features = self.encoder_dest.forward_traced(&dest, trace, "encoder_dest", "");
        let features = Tensor::cat(&[past_features, dest_features], 1); // (N, 2·fdim)
        let raw = self.predictor.forward_traced(&features, trace, "predictor", ""); // (N, k·S)
        record(trace, || "raw_out".into(), &raw);
        // Column = coefficient · S + sample.
        Ok(raw.view([n, self.k, self.samples]).permute([1, 0, 2]))
    }
}

impl Backbone for EtLbebm {
    fn name(&self) -> &'static str {
        NAME
    }

    /// Each pedestrian on its own (no scene mask needed); no dropout, so `train` changes nothing.
    fn forward(&self, input: &EtInput, _train: bool) -> et_backbone::Result<Tensor> {
        self.run(input, &mut None)
    }
}
