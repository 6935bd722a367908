//! The sizes and per-scene settings of the Euclidean AgentFormer (euclidean-baselines.md §4.3–4.7).

use serde::{Deserialize, Serialize};

use super::{Error, Result};
use crate::AgentformerConfig;

/// Where the scene origin `o` comes from (§4.2 step 1). Both are past-only: the "†" fix (§4.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SceneOrigin {
    /// The mean of all past positions of all agents (`scene_orig_all_past: true`: eth, hotel,
    /// univ, zara2).
    AllPast,
    /// The mean of the agents' current (last observed) positions: zara1, whose config omits the
    /// key. Kept as HEAD's config has it: it uses no future position either.
    Current,
}

/// How the autoregressive future decoder runs (§4.3, §7 item 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Decoding {
    /// KV caching: each step runs only its N new tokens through the layers, attending to the
    /// cached keys of the earlier steps (12·N token passes instead of 78·N). Exactly the original
    /// whenever dropout is off (eval: test, validation, DLow). In VAE training each token's
    /// dropout is drawn once, where the original draws it anew at every later step and uses the
    /// last pass's 12 blocks as its output; this is the documented reduction of §7 item 1.
    Cached,
    /// The original: step i re-encodes all (i + 1)·N tokens under the block-causal mask; the
    /// output is the last pass's 12 blocks.
    Reencode,
}

/// A learning-rate schedule, per epoch, as the original's `get_scheduler`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum LrSchedule {
    /// StepLR: the rate times `gamma` every `step_epochs` epochs.
    Step {
        /// Epochs between two decays.
        step_epochs: usize,
        /// The decay factor.
        gamma: f64,
    },
    /// The default "linear" LambdaLR: constant for `constant_epochs`, then decaying linearly to
    /// zero over the remaining epochs.
    Linear {
        /// Epochs at the initial rate.
        constant_epochs: usize,
    },
}

impl LrSchedule {
    /// The factor on the initial rate while training epoch `epoch` (0-based) of `epochs`:
    /// `gamma^⌊epoch / step_epochs⌋`, or `1 − max(0, epoch − constant_epochs) /
    /// (epochs − constant_epochs + 1)` (the original's linear rule).
    pub fn factor(&self, epoch: usize, epochs: usize) -> f64 {
        match *self {
            Self::Step { step_epochs, gamma } => gamma.powi((epoch / step_epochs.max(1)) as i32),
            Self::Linear { constant_epochs } => {
                let decayed = epoch.saturating_sub(constant_epochs) as f64;
                1.0 - decayed / (epochs.saturating_sub(constant_epochs) + 1) as f64
            }
        }
    }
}

/// Stage 1, the VAE: its losses and recipe (§4.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VaeConfig {
    /// Latent width `nz` (32).
    pub nz: i64,
    /// Hidden widths of the `out_mlp` of the future encoder and the future decoder (ReLU):
    /// `[512, 256]` for eth, empty (no MLP) for the other scenes.
    pub out_mlp: Vec<i64>,
    /// The kld term is clamped below at this (free bits, `min_clip` 2.0).
    pub kld_min_clip: f64,
    /// Prior samples of the "sample" loss, decoded with gradients (k = 20; §7 item 3 allows 5).
    pub sample_k: i64,
    /// The decoder's implementation in training (test and validation always decode cached).
    pub decoding: Decoding,
    /// Adam's learning rate (1e-4).
    pub lr: f64,
    /// Epochs (100).
    pub epochs: usize,
    /// StepLR(10, 0.5).
    pub schedule: LrSchedule,
    /// Checkpoints every this many epochs (10).
    pub checkpoint_every: usize,
    /// The config's seed (1; zara2 10).
    pub seed: u64,
}

/// Stage 2, the DLow sampler: its sizes, losses and recipe (§4.5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DlowConfig {
    /// Samples `nk` (20): one latent `b_k` each.
    pub samples: i64,
    /// Hidden widths of the Q-net MLP (tanh), `[512, 256]`.
    pub q_mlp: Vec<i64>,
    /// Weight of the kld term (0.1).
    pub kld_weight: f64,
    /// The kld term is clamped below at this (10).
    pub kld_min_clip: f64,
    /// Weight of the diversity term: eth 20, univ 10, hotel / zara1 / zara2 5.
    pub diverse_weight: f64,
    /// `d_scale` of the diversity kernel: eth and univ 10, the others 5.
    pub d_scale: f64,
    /// Weight of the recon term (5).
    pub recon_weight: f64,
    /// Adam's learning rate (1e-4).
    pub lr: f64,
    /// Epochs (50).
    pub epochs: usize,
    /// StepLR(5, 0.5); zara1: the default linear schedule, constant for 10 epochs.
    pub schedule: LrSchedule,
    /// The VAE epoch the config loads (eth 30, hotel 50, univ 70, zara1 100, zara2 70; SDD, GCS 100); kept for
    /// reference: the fixed port chooses it on val (§4.6).
    pub pred_epoch: usize,
}

/// Everything the Euclidean AgentFormer of one scene needs (§4.1–4.7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EuclideanConfig {
    /// The dataset: one of [`DATASETS`].
    pub dataset: String,
    /// The transformer's sizes (d 256, ff 512, 8 heads, dropout 0.1, 2 + 2 layers, PE 200).
    pub transformer: AgentformerConfig,
    /// Positions are divided by this (eth 2, otherwise 1); predictions are multiplied back.
    pub traj_scale: f64,
    /// How the scene origin is computed.
    pub origin: SceneOrigin,
    /// In training, a scene with more agents is cut to this many, drawn with replacement
    /// (eth 32, otherwise 100).
    pub max_train_agent: usize,
    /// Stage 1.
    pub vae: VaeConfig,
    /// Stage 2.
    pub dlow: DlowConfig,
}

/// The five ETH/UCY scenes, which have official configs, and SDD and GCS, which do not.
pub const DATASETS: [&str; 7] = ["eth", "hotel", "univ", "zara1", "zara2", "sdd", "gcs"];

impl EuclideanConfig {
    /// The official `<dataset>_agentformer_pre.yml` and `<dataset>_agentformer.yml` values.
    ///
    /// AgentFormer has no SDD or GCS config; for them this takes the values the official
    /// configs share outside eth (hotel's: no `out_mlp`, a cap of 100 agents, the origin from all
    /// past positions, diversity weight and `d_scale` 5, seed 1) and `pred_epoch` 100, the VAE's
    /// last epoch. `traj_scale` stays 1: on pixel data the trainer divides by the dataset's
    /// `model_scale` (20) before the model sees them, as for every other model.
    ///
    /// # Errors
    /// [`Error::Config`] for a name not in [`DATASETS`].
    pub fn for_dataset(name: &str) -> Result<Self> {
        if !DATASETS.contains(&name) {
            return Err(Error::Config(format!("no AgentFormer config for {name:?}; expected one of {DATASETS:?}")));
        }
        let eth = name == "eth";
        let (diverse_weight, d_scale) = match name {
            "eth" => (20.0, 10.0),
            "univ" => (10.0, 10.0),
            _ => (5.0, 5.0),
        };
        let pred_epoch = match name {
            "eth" => 30,
            "hotel" => 50,
            "zara1" | "sdd" | "gcs" => 100,
            _ => 70,
        };
        let dlow_schedule = if name == "zara1" {
            LrSchedule::Linear { constant_epochs: 10 }
        } else {
            LrSchedule::Step { step_epochs: 5, gamma: 0.5 }
        };
        Ok(Self {
            dataset: name.into(),
            transformer: AgentformerConfig::default(),
            traj_scale: if eth { 2.0 } else { 1.0 },
            origin: if name == "zara1" { SceneOrigin::Current } else { SceneOrigin::AllPast },
            max_train_agent: if eth { 32 } else { 100 },
            vae: VaeConfig {
                nz: 32,
                out_mlp: if eth { vec![512, 256] } else { Vec::new() },
                kld_min_clip: 2.0,
                sample_k: 20,
                decoding: Decoding::Cached,
                lr: 1e-4,
                epochs: 100,
                schedule: LrSchedule::Step { step_epochs: 10, gamma: 0.5 },
                checkpoint_every: 10,
                seed: if name == "zara2" { 10 } else { 1 },
            },
            dlow: DlowConfig {
                samples: 20,
                q_mlp: vec![512, 256],
                kld_weight: 0.1,
                kld_min_clip: 10.0,
                diverse_weight,
                d_scale,
                recon_weight: 5.0,
                lr: 1e-4,
                epochs: 50,
                schedule: dlow_schedule,
                pred_epoch,
            },
        })
    }

    /// Checks that a model can be built with these sizes.
    ///
    /// # Errors
    /// [`Error::Config`] naming the first offending value.
    pub fn validate(&self) -> Result<()> {
        self.transformer.validate(1).map_err(Error::Config)?;
        if self.transformer.max_t_len < super::FUTURE_FRAMES {
            return Err(Error::Config(format!(
                "max_t_len ({}) must cover the {} future steps",
                self.transformer.max_t_len,
                super::FUTURE_FRAMES
            )));
        }
        let widths = self.vae.out_mlp.iter().chain(&self.dlow.q_mlp);
        if let Some(width) = widths.into_iter().find(|&&w| w < 1) {
            return Err(Error::Config(format!("MLP widths must be positive, got {width}")));
        }
        let checks = [
            (self.vae.nz >= 1, "vae.nz must be positive"),
            (self.vae.sample_k >= 1, "vae.sample_k must be positive"),
            (self.dlow.samples >= 2, "dlow.samples must be at least 2 (the diversity term pairs them)"),
            (self.traj_scale > 0.0, "traj_scale must be positive"),
            (self.max_train_agent >= 1, "max_train_agent must be positive"),
            (self.dlow.d_scale > 0.0, "dlow.d_scale must be positive"),
        ];
        match checks.into_iter().find(|(ok, _)| !ok) {
            Some((_, message)) => Err(Error::Config(message.into())),
            None => Ok(()),
        }
    }
}
