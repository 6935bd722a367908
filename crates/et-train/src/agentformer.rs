//! The original AgentFormer in Euclidean space (`et_agentformer::euclidean`, euclidean-baselines.md
//! §4) as a model of the Euclidean trainer, both stages, with the §7 reductions as recorded config
//! keys.
//!
//! **Stages.** Two recipes, two runs: `agentformer` stage `vae` (stage 1: the VAE, Adam 1e-4,
//! StepLR(10, 0.5), 100 epochs) and stage `dlow` (stage 2: the DLow Q-net, Adam 1e-4,
//! StepLR(5, 0.5), 50 epochs; zara1 the linear rule, `lr_constant_epochs` 10). A stage-2 config
//! names the stage-1 snapshot folder (`vae_checkpoint`); its VAE is loaded into the run's weights
//! under `vae.` and frozen (no gradient, not in the optimizer, eval mode), so a stage-2 snapshot
//! holds VAE and Q-net and loads alone. The run record's `frozen` keeps where the VAE came from,
//! that run's epochs, best validation and reductions, and the FNV-1a checksum of its weights; a
//! resumed stage-2 run checks that the snapshot it resumes froze those same weights. Resume,
//! atomic snapshots and determinism are the trainer's, unchanged.
//!
//! **Data.** Both stages train and validate on AgentFormer's own samples (§4.1, one per recording
//! and current frame, [`et_agentformer::euclidean::load_samples`]), not on the Social-GAN windows,
//! one frame-scene per optimizer step (`batch_size` 1; a larger one averages that many scenes'
//! losses). Stage 1 prepares each sample with the random rotation and agent cap (§4.2, from the
//! learner's generator), stage 2 without (its VAE is in eval mode). Dropout (stage 1 only) draws
//! from libtorch's global generator, seeded at every step from the learner's generator under the
//! process-wide lock, so that concurrent runs draw what they would alone.
//!
//! **Validation** (both stages): the best-of-S ADE in the model's units (metres; pixels ÷ 20 on
//! SDD and GCS, docs/pixels.md) over the validation samples' agents
//! (stage 1: S prior samples of the VAE, drawn from the validation stream; stage 2: the S DLow
//! decodes), the metric by which `best/` is kept.
//!
//! **Test** on the Social-GAN windows (`Trained::test`): a window's observations alone make the
//! sample (its pedestrians as agents, the 8 observed positions as the past, a placeholder future
//! of the last observed position repeated: the scene origin is past-only, the "†" fix, and the
//! context encoder, the prior, the Q-net and the decoder never read the future), prepared without
//! augmentation; stage 2 forecasts the S DLow decodes, stage 1 S prior samples. AgentFormer's own
//! test set (§4.1 agent-windows) is not offered as a protocol of its own: `Forecast::protocol` is
//! per Social-GAN window, and the two test sets have different scenes.
//!
//! **Reductions** (§7, [`AgentformerRun`], defaults faithful except the KV-cached decoder, the
//! library's default): [`agentformer_reductions`] lists those a config applies, and
//! [`agentformer_label`] is "AgentFormer (reduced)" for any. Shortened schedules are the
//! trainer's own keys (`num_epochs`, `lr_schd_step`, …), compared with the recipe's.

use std::path::{Path, PathBuf};

use et_agentformer::euclidean::{self as af, Decoding, Dlow, EuclideanConfig, LrSchedule, Sample, SceneInput, Vae};
use et_data::Dataset;
use et_data::ndarray::Array3;
use rand::{RngCore, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use tch::nn::{self, VarStore};
use tch::{Device, Kind, Tensor};

use crate::checkpoint::{self, FNV_OFFSET, fnv1a};
use crate::config::{Space, TrainConfig};
use crate::error::{Error, Result};
use crate::euclidean::{BatchLoss, EuclideanModel, EuclideanScene, Forecast, recipe_of};
use crate::trainer::{data_root, read_record, seeded};

/// The run record's name of the validation metric.
pub(crate) const VAL_METRIC: &str = "min_ade";
/// The validation metric in words.
pub(crate) const VAL_LABEL: &str = "val min-ADE (m, or px ÷ 20 on SDD and GCS; AgentFormer samples)";
/// How a table names a run with any §7 reduction ([`agentformer_label`]).
pub const REDUCED_LABEL: &str = "AgentFormer (reduced)";

/// What the Euclidean AgentFormer's own test protocol is ([`EuclideanModel::own_test_protocol`]).
const OWN_TEST_PROTOCOL: &str = "AgentFormer's own test samples (euclidean-baselines.md §4.1, past-only origin): \
     best-of-20 ADE/FDE per agent and frame, the protocol of Table 2's AgentFormer† column";
/// Where the VAE's weights sit in both stages' variable stores.
const VAE_PREFIX: &str = "vae.";

/// Which stage an AgentFormer run trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AgentformerStage {
    /// Stage 1, the VAE (§4.4).
    #[default]
    Vae,
    /// Stage 2, the DLow sampler on the frozen stage-1 VAE (§4.5).
    Dlow,
}

impl AgentformerStage {
    /// `vae` or `dlow`, as the recipes and configs name it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Vae => "vae",
            Self::Dlow => "dlow",
        }
    }
}

/// The config section `agentformer`: the stage, the stage-1 snapshot a stage-2 run freezes, and
/// the §7 reductions, each named by its key. Missing keys take the defaults, which are the
/// original's except `decoding` (KV caching, the library's default, §7 item 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentformerRun {
    /// Which stage this run trains (`vae`).
    pub stage: AgentformerStage,
    /// Stage 2 only, required there: the stage-1 run's snapshot folder to load frozen (its
    /// `best/`, or an `epochs/NNN/` of a run kept with `--keep-epochs`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vae_checkpoint: Option<String>,
    /// §7 item 1: the stage-1 training decoder (`cached`; `reencode` is the original's, 6×
    /// dearer). Evaluation and stage 2 always decode cached, which is exact there.
    pub decoding: Decoding,
    /// §7 item 2: train on every n-th sample of each recording (1: all frames). Validation keeps
    /// every sample.
    pub train_frame_stride: usize,
    /// §7 item 3: prior samples of stage 1's sample loss (20).
    pub sample_k: i64,
    /// §7 item 4: stage-1 training scenes with more agents are cut to this many (unset: the
    /// scene's own, eth 32, otherwise 100).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_train_agents: Option<usize>,
    /// §7 item 6: choose on validation. Unset (the original): stage 2 requires the VAE of the
    /// config's `pred_epoch` (eth 30, hotel 50, univ 70, zara1 100, zara2 70 epochs done), and the
    /// DLow test takes the last epoch (`latest/`). Set: any stage-1 snapshot (its `best/`, chosen
    /// on val) and the DLow `best/`.
    pub select_on_val: bool,
}

impl Default for AgentformerRun {
    fn default() -> Self {
        Self {
            stage: AgentformerStage::Vae,
            vae_checkpoint: None,
            decoding: Decoding::Cached,
            train_frame_stride: 1,
            sample_k: 20,
            max_train_agents: None,
            select_on_val: false,
        }
    }
}

impl AgentformerRun {
    /// Checks the section against the rest of `config` (baseline agentformer, Euclidean).
    pub(crate) fn validate(&self, config: &TrainConfig) -> Result<()> {
        let bad = |message: String| Err(Error::Config(format!("agentformer: {message}")));
        if (config.obs_len, config.pred_len) != (af::PAST_FRAMES as usize, af::FUTURE_FRAMES as usize) {
            return bad(format!(
                "its samples are {} + {} frames (obs_len, pred_len)",
                af::PAST_FRAMES,
                af::FUTURE_FRAMES
            ));
        }
        if self.train_frame_stride == 0 || self.sample_k < 1 || self.max_train_agents == Some(0) {
            return bad("train_frame_stride, sample_k and max_train_agents must be positive".into());
        }
        match (self.stage, &self.vae_checkpoint) {
            (AgentformerStage::Vae, Some(_)) => return bad("vae_checkpoint is for stage dlow".into()),
            (AgentformerStage::Dlow, None) => {
                return bad("stage dlow needs vae_checkpoint (the stage-1 snapshot)".into());
            }
            _ => {}
        }
        model_config(config).map(|_| ())
    }
}

/// The §7 reductions a config applies, by key: `decoding` (KV caching in stage-1 training),
/// `train_frame_stride`, `sample_k`, `max_train_agents` (stage 1 only), `schedule` (epochs,
/// learning rate, schedule or batch other than the stage's recipe) and `select_on_val`. A stage-2
/// run also stands on its VAE's, which its record keeps (`frozen.vae_reductions`).
pub fn agentformer_reductions(config: &TrainConfig) -> Vec<&'static str> {
    let run = config.agentformer_run();
    let stage1 = run.stage == AgentformerStage::Vae;
    let faithful = AgentformerRun::default();
    let default_cap = EuclideanConfig::for_dataset(&config.dataset).map(|c| c.max_train_agent).ok();
    let schedule = recipe_of(config).is_ok_and(|recipe| {
        let recipe = recipe.config(&config.dataset);
        let key = |c: &TrainConfig| {
            (c.num_epochs, c.lr, c.lr_schd, c.lr_schd_step, c.lr_schd_gamma, c.batch_size, c.weight_decay, c.clip_grad)
        };
        key(&recipe) != key(config)
            || (recipe.lr_milestones.as_ref(), recipe.lr_constant_epochs)
                != (config.lr_milestones.as_ref(), config.lr_constant_epochs)
    });
    [
        ("decoding", stage1 && run.decoding == Decoding::Cached),
        ("train_frame_stride", run.train_frame_stride != faithful.train_frame_stride),
        ("sample_k", stage1 && run.sample_k != faithful.sample_k),
        ("max_train_agents", stage1 && run.max_train_agents.is_some_and(|cap| Some(cap) != default_cap)),
        ("schedule", schedule),
        ("select_on_val", run.select_on_val),
    ]
    .into_iter()
    .filter_map(|(key, applied)| applied.then_some(key))
    .collect()
}

/// "AgentFormer" for a config without reductions, [`REDUCED_LABEL`] otherwise.
pub fn agentformer_label(config: &TrainConfig) -> &'static str {
    if agentformer_reductions(config).is_empty() { "AgentFormer" } else { REDUCED_LABEL }
}

/// The recipe's settings for stage 1: the section, stage `vae`, no reductions.
pub(crate) fn tailor_vae(config: &mut TrainConfig) {
    config.agentformer = Some(AgentformerRun::default());
}

/// The recipe's settings for stage 2: the section, stage `dlow` (its `vae_checkpoint` is the
/// caller's), and zara1's linear schedule.
pub(crate) fn tailor_dlow(config: &mut TrainConfig) {
    config.agentformer = Some(AgentformerRun { stage: AgentformerStage::Dlow, ..AgentformerRun::default() });
    if let Ok(EuclideanConfig {
        dlow: af::DlowConfig { schedule: LrSchedule::Linear { constant_epochs }, .. }, ..
    }) = EuclideanConfig::for_dataset(&config.dataset)
    {
        config.lr_constant_epochs = Some(constant_epochs);
    }
}

/// The library's config of a validated `config`: the dataset's official values, the transformer
/// sizes of `backbone`, the section's reductions, `num_samples` DLow samples.
fn model_config(config: &TrainConfig) -> Result<EuclideanConfig> {
    let mut model = EuclideanConfig::for_dataset(&config.dataset)?;
    match config.backbone_config() {
        et_registry::BackboneConfig::Agentformer(sizes) => model.transformer = sizes,
        other => return Err(Error::Config(format!("agentformer needs agentformer sizes, not {}", other.name()))),
    }
    let run = config.agentformer_run();
    model.vae.sample_k = run.sample_k;
    model.vae.decoding = run.decoding;
    model.max_train_agent = run.max_train_agents.unwrap_or(model.max_train_agent);
    model.dlow.samples = config.num_samples as i64;
    model.validate()?;
    Ok(model)
}

/// An upper bound of the values of both stages' networks (VAE and Q-net, §4.7), from the sizes;
/// `None` for a config the model cannot be built with.
pub(crate) fn parameter_bound(config: &TrainConfig) -> Option<f64> {
    let c = model_config(config).ok()?;
    let layer = |i: f64, o: f64| i * o + o;
    // Linear layers through `widths` from `input`, and the width they end at.
    let mlp = |input: f64, widths: &[i64]| {
        widths.iter().fold((0.0, input), |(sum, i), &w| (sum + layer(i, w as f64), w as f64))
    };
    let tf = &c.transformer;
    let (d, ff, nz) = (tf.model_dim as f64, tf.ff_dim as f64, c.vae.nz as f64);
    let attention = 6.0 * d * d + 6.0 * d;
    let feed_forward = layer(d, ff) + layer(ff, d);
    let encoder_layer = attention + feed_forward + 4.0 * d;
    let decoder_layer = 2.0 * attention + feed_forward + 6.0 * d;
    let positional = tf.max_t_len as f64 * d + layer(2.0 * d, d);
    let (out_mlp, out_width) = mlp(d, &c.vae.out_mlp);
    let decoders = 2.0 * (positional + tf.decoder_layers as f64 * decoder_layer + out_mlp);
    let vae = layer(4.0, d)
        + positional
        + tf.encoder_layers as f64 * encoder_layer
        + layer(4.0, d)
        + layer(out_width, 2.0 * nz)
        + layer(2.0 + nz, d)
        + layer(out_width, 2.0)
        + decoders
        + layer(d, 2.0 * nz);
    let (q_mlp, q_width) = mlp(d, &c.dlow.q_mlp);
    Some(vae + q_mlp + 2.0 * layer(q_width, c.dlow.samples as f64 * nz))
}

/// The network of a validated config's stage.
pub(crate) fn build(path: &nn::Path, config: &TrainConfig) -> Result<Box<dyn EuclideanModel>> {
    Ok(Box::new(EuclideanAgentformer::new(path, config)?))
}

/// The Euclidean AgentFormer of one stage: the VAE under `vae`, in stage 2 also the Q-net under
/// `dlow`.
#[derive(Debug)]
pub struct EuclideanAgentformer {
    model: EuclideanConfig,
    run: AgentformerRun,
    vae: Vae,
    dlow: Option<Dlow>,
    dataset: Dataset,
    data_root: PathBuf,
    device: Device,
    /// The config whose stage-1 snapshot a stage-2 run checks against.
    backbone: et_registry::BackboneConfig,
}

impl EuclideanAgentformer {
    /// Builds the stage of a validated `config` under `path`, from libtorch's global generator.
    ///
    /// # Errors
    /// [`Error::Config`] or [`Error::Agentformer`] for sizes the model cannot be built with.
    pub fn new(path: &nn::Path, config: &TrainConfig) -> Result<Self> {
        let model = model_config(config)?;
        let run = config.agentformer_run();
        let vae = Vae::new(&(path / "vae"), &model)?;
        let dlow = match run.stage {
            AgentformerStage::Vae => None,
            AgentformerStage::Dlow => Some(Dlow::new(&(path / "dlow"), &model)?),
        };
        Ok(Self {
            model,
            run,
            vae,
            dlow,
            dataset: config.dataset(),
            data_root: data_root(config),
            device: path.device(),
            backbone: config.backbone_config(),
        })
    }

    /// A scene as the model reads it: prepared (§4.2) with `augment`'s rotation and agent cap,
    /// or without them, on the model's device.
    fn input(&self, scene: &EuclideanScene, augment: Option<&mut dyn RngCore>) -> Result<SceneInput> {
        Ok(af::prepare(&sample_of(scene)?, &self.model, augment)?.to_device(self.device))
    }

    /// `samples` futures in metres: the S DLow decodes in stage 2, S prior samples of the VAE (ε
    /// from `rng`) in stage 1.
    ///
    /// # Shapes
    /// → `(S, N, 12, 2)`.
    fn futures(&self, input: &SceneInput, samples: i64, rng: &mut dyn RngCore) -> Result<Tensor> {
        Ok(match &self.dlow {
            Some(dlow) if samples == self.model.dlow.samples => dlow.forecast(&self.vae, input)?,
            Some(_) => {
                return Err(Error::Config(format!(
                    "this DLow draws its {} samples, not {samples}",
                    self.model.dlow.samples
                )));
            }
            None => self.vae.sample(input, samples, rng)?,
        })
    }
}

/// A scene's positions as an AgentFormer sample; without a future, the last observed position
/// repeated stands in for it (nothing that forecasts reads it).
///
/// # Shapes
/// `scene.obs()`: `(N, 8, 2)`, `scene.fut()`: `(N, 12, 2)`.
fn sample_of(scene: &EuclideanScene) -> Result<Sample> {
    let array = |t: &Tensor| -> Result<Array3<f64>> {
        let size: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
        let values = Vec::<f32>::try_from(t.to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1))?;
        let values = values.into_iter().map(f64::from).collect();
        match size[..] {
            [n, t, d] => Array3::from_shape_vec((n, t, d), values).map_err(|e| Error::Config(e.to_string())),
            _ => Err(Error::Config(format!("a scene of positions has shape (N, T, 2), not {size:?}"))),
        }
    };
    let past = array(scene.obs())?;
    let (n, steps, _) = past.dim();
    let future = match scene.fut() {
        Some(fut) => array(fut)?,
        None => Array3::from_shape_fn((n, af::FUTURE_FRAMES as usize, 2), |(i, _, c)| past[[i, steps - 1, c]]),
    };
    Ok(Sample { sequence: String::new(), frame: 0, agents: (0..n).map(|i| i as f64).collect(), past, future })
}

/// Per agent, the best of S futures' mean displacement error.
///
/// # Shapes
/// `futures`: `(S, N, 12, 2)`, `truth`: `(N, 12, 2)` → `(N)`.
fn min_ade(futures: &Tensor, truth: &Tensor) -> Result<Tensor> {
    let errors = futures.f_sub(&truth.unsqueeze(0))?;
    let distances = errors.square().sum_dim_intlist(-1, false, Kind::Float).sqrt();
    Ok(distances.mean_dim(-1, false, Kind::Float).min_dim(0, false).0)
}

/// FNV-1a of named tensors, in name order: names and float32 values.
fn weights_checksum(mut tensors: Vec<(String, Tensor)>) -> Result<String> {
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    let mut hash = FNV_OFFSET;
    for (name, tensor) in tensors {
        let values = Vec::<f32>::try_from(tensor.to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1))?;
        hash = fnv1a(name.bytes().chain(values.iter().flat_map(|v| v.to_le_bytes())), hash);
    }
    Ok(format!("{hash:016x}"))
}

/// The tensors of `tensors` under [`VAE_PREFIX`].
fn vae_part(tensors: impl IntoIterator<Item = (String, Tensor)>) -> Vec<(String, Tensor)> {
    tensors.into_iter().filter(|(name, _)| name.starts_with(VAE_PREFIX)).collect()
}

impl EuclideanModel for EuclideanAgentformer {
    fn name(&self) -> &'static str {
        "agentformer"
    }

    fn own_test_protocol(&self) -> Option<&'static str> {
        Some(OWN_TEST_PROTOCOL)
    }

    /// AgentFormer's §4.1 samples of the split, in its loader's order, in the model's units (÷
    /// `model_scale`, as the trainer's windows); training keeps every `train_frame_stride`-th
    /// sample of each recording.
    fn own_scenes(
        &self,
        split: et_data::Split,
        config: &TrainConfig,
        limit: Option<usize>,
        device: Device,
    ) -> Result<Option<Vec<EuclideanScene>>> {
        let samples = af::load_samples(&self.data_root, self.dataset, split)?;
        let stride = if split == et_data::Split::Train { self.run.train_frame_stride } else { 1 };
        let mut kept: Vec<Sample> = Vec::new();
        let mut index = 0;
        for (i, sample) in samples.iter().enumerate() {
            // The count restarts with every recording.
            if i == 0 || samples[i - 1].sequence != sample.sequence {
                index = 0;
            }
            if index % stride == 0 {
                kept.push(sample.clone());
            }
            index += 1;
        }
        kept.truncate(limit.unwrap_or(usize::MAX));
        if kept.is_empty() {
            return Err(Error::Config(format!("{} {split:?}: no AgentFormer samples", self.dataset)));
        }
        let scale = config.model_scale();
        let scenes = kept
            .iter()
            .map(|s| {
                let (past, future) = (s.past.mapv(|v| v / scale), s.future.mapv(|v| v / scale));
                EuclideanScene::of_positions(past.view(), Some(future.view()), self, device)
            })
            .collect::<Result<_>>()?;
        Ok(Some(scenes))
    }

    /// The batch's mean stage loss: stage 1 mse + kld + sample on each scene rotated and capped
    /// (§4.4), stage 2 kld + diverse + recon (§4.5).
    fn batch_loss(
        &self,
        batch: &[&EuclideanScene],
        _config: &TrainConfig,
        rng: &mut dyn RngCore,
    ) -> Result<Option<BatchLoss>> {
        let mut sums: Vec<(&'static str, Tensor)> = Vec::new();
        for scene in batch {
            let terms = match &self.dlow {
                None => {
                    let input = self.input(scene, Some(&mut *rng))?;
                    // Dropout draws from libtorch's generator: seeded from the epoch's stream,
                    // under the process-wide lock, so that concurrent runs cannot disturb it.
                    let seed = rng.next_u64() as i64;
                    let losses = seeded(seed, || self.vae.losses(&input, true, rng))?;
                    losses.named().map(|(name, t)| (name, t.shallow_clone()))
                }
                Some(dlow) => {
                    let losses = dlow.losses(&self.vae, &self.input(scene, None)?)?;
                    losses.named().map(|(name, t)| (name, t.shallow_clone()))
                }
            };
            if sums.is_empty() {
                sums = terms.into();
            } else {
                for ((_, sum), (_, term)) in sums.iter_mut().zip(terms) {
                    *sum = &*sum + term;
                }
            }
        }
        let scale = batch.len().max(1) as f64;
        let mut terms: Vec<(&'static str, Tensor)> = sums.into_iter().map(|(name, sum)| (name, sum / scale)).collect();
        Ok(terms.pop().map(|(_, total)| BatchLoss { total, terms }))
    }

    /// The best-of-S ADE in metres over the validation samples' agents.
    fn validate(&self, scenes: &[EuclideanScene], config: &TrainConfig, rng: &mut dyn RngCore) -> Result<f64> {
        let (mut sum, mut agents) = (0.0, 0usize);
        for scene in scenes {
            let truth = scene.fut().ok_or(Error::Model(et_model::Error::NoFutures))?;
            let futures = self.futures(&self.input(scene, None)?, config.num_samples as i64, rng)?;
            sum += min_ade(&futures, truth)?.sum(Kind::Double).double_value(&[]);
            agents += scene.num_peds();
        }
        Ok(sum / agents.max(1) as f64)
    }

    /// The S futures of a window's pedestrians from their observations alone; stage 1 draws its
    /// ε from a generator seeded by libtorch's.
    fn forecast(&self, scene: &EuclideanScene, samples: i64) -> Result<Forecast> {
        let input = self.input(scene, None)?;
        let seed = Tensor::randint(i64::MAX, [1], (Kind::Int64, Device::Cpu)).int64_value(&[0]);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed as u64);
        Ok(Forecast { futures: self.futures(&input, samples, &mut rng)?, protocol: None })
    }

    /// Stage 2: the stage-1 snapshot `vae_checkpoint` into `vae.`, checked (an AgentFormer stage-1
    /// run of this dataset and sizes; without `select_on_val`, the `pred_epoch` one), frozen.
    fn load_frozen(&self, vars: &mut VarStore, resumed: Option<&Path>) -> Result<Value> {
        let Some(named) = self.run.vae_checkpoint.as_deref().filter(|_| self.dlow.is_some()) else {
            return Ok(Value::Null);
        };
        let dir = Path::new(named);
        let snapshot = checkpoint::existing(dir).ok_or_else(|| Error::Checkpoint {
            path: dir.join("state.json"),
            message: "vae_checkpoint: no stage-1 snapshot here".into(),
        })?;
        let record = read_record(&snapshot)?;
        let bad = |message: String| Error::Checkpoint { path: snapshot.join("state.json"), message };
        let stage1 = record.config.as_ref().ok_or_else(|| bad("the run record has no config".into()))?;
        let expected = (Space::Euclidean, "agentformer", Some("vae"), self.dataset.name(), &self.backbone);
        let found = (
            stage1.space,
            stage1.baseline.as_str(),
            stage1.stage(),
            stage1.dataset.as_str(),
            &stage1.backbone_config(),
        );
        if found != expected {
            return Err(bad(format!(
                "vae_checkpoint: expected an AgentFormer stage-1 run of {} with these sizes, found {found:?}",
                self.dataset.name()
            )));
        }
        if !self.run.select_on_val && record.epochs_done != self.model.dlow.pred_epoch {
            return Err(bad(format!(
                "the original freezes the VAE after pred_epoch = {} epochs, this one has {}: name that epoch's \
                 snapshot (epochs/{:03} of a run kept with --keep-epochs) or set select_on_val",
                self.model.dlow.pred_epoch,
                record.epochs_done,
                self.model.dlow.pred_epoch.saturating_sub(1)
            )));
        }
        checkpoint::load_weights_under(&snapshot, vars, VAE_PREFIX)?;
        let checksum = weights_checksum(vae_part(vars.variables()))?;
        if let Some(latest) = resumed {
            let path = latest.join("weights.safetensors");
            if weights_checksum(vae_part(Tensor::read_safetensors(&path)?))? != checksum {
                return Err(Error::Checkpoint {
                    path,
                    message: format!("the VAE of this run differs from {}: it changed since the run began", named),
                });
            }
        }
        for (_, var) in vae_part(vars.variables()) {
            let _ = var.set_requires_grad(false);
        }
        Ok(json!({
            "vae_checkpoint": named,
            "vae_snapshot": snapshot,
            "vae_epochs_done": record.epochs_done,
            "vae_best_epoch": record.best_epoch,
            "vae_best_val": record.best_val,
            "vae_reductions": agentformer_reductions(stage1),
            "vae_weights_fnv1a": checksum,
        }))
    }
}
