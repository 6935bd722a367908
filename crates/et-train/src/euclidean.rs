//! The original baselines in coordinate space (Table 2's "Euclidean" columns;
//! `shared/docs/euclidean-baselines.md`), behind one trait, [`EuclideanModel`]: each model
//! supplies its batching, its loss and the terms it logs, its validation metric and its test
//! protocol, so that one training loop ([`EuclideanLearner`]) and one test path
//! (`Trained::test`) serve them all.
//!
//! The trait's provided methods are the bivariate-Gaussian baselines' (Social-STGCNN, SGCN, §0):
//! observed displacements in, a Gaussian over every future displacement out
//! ([`EuclideanModel::forward`]), the original's scene accumulation (§0.4), the NLL, best-of-S
//! samples of those Gaussians (§0.2–0.3). PECNet (§3, NPSN's "†" port) overrides them: batches of
//! whole scenes of at least `batch_size` pedestrians, p = 0.5 time reversal, RCL + KLD + ADL, the
//! §3.4 protocol ADE on validation, and S trajectories through S sampled destinations at test.
//!
//! Every model comes with its [`EuclideanRecipe`]: the optimizer, learning rate, weight decay,
//! schedule, epochs, clipping and batch size of its authors' training script, as data.
//! [`EUCLIDEAN_RECIPES`] lists them; a config names one with `baseline` (the registry name) and
//! `space: euclidean`, and the keys it leaves out take the recipe's values
//! ([`TrainConfig::from_json`], [`TrainConfig::euclidean`]).
//!
//! Random numbers: libtorch's global generator shuffles the scenes (seeded per epoch) and draws
//! the test-time samples (seeded once per test pass, as for every model); what a model draws
//! while training or validating (PECNet's ε, its augmentation coin, its validation z) comes from
//! a generator of the learner's own, seeded by (seed, epoch), so that a resumed run draws what
//! an uninterrupted one does and concurrent runs cannot disturb each other.

use std::collections::BTreeMap;
use std::fmt;
use std::ops::Range;
use std::path::Path;

use et_data::{Dataset, Scene, Split, SplitData, collated_batches};
use et_descriptor::NormParams;
use et_model::EtState;
use et_pecnet::EuclideanPecnet;
use et_sgcn::EuclideanSgcn;
use et_stgcnn::EuclideanStgcnn;
use indicatif::ProgressBar;
use rand::{Rng, RngCore, SeedableRng};
use rand_distr::StandardNormal;
use rand_xoshiro::Xoshiro256PlusPlus;
use serde_json::Value;
use tch::nn::{self, VarStore};
use tch::{Device, Kind, Tensor};

use crate::config::{Space, TrainConfig};
use crate::error::{Error, Result};
use crate::optim::{Adam, Optimizer, Sgd};
use crate::trainer::{EpochLoss, Learner, LossMeans, epoch_permutation, load_resumable, restart, seeded};

/// The loss of one optimizer step and its terms.
pub struct BatchLoss {
    /// What is back-propagated.
    pub total: Tensor,
    /// Its terms by name (`nll`; PECNet's `rcl`, `kld`, `adl`), scalars; the epoch history logs
    /// their means per step.
    pub terms: Vec<(&'static str, Tensor)>,
}

/// What a model forecasts for one scene at test time.
pub struct Forecast {
    /// S futures of every pedestrian, in world coordinates.
    ///
    /// # Shapes
    /// `(S, N, T_pred, 2)`
    pub futures: Tensor,
    /// The errors of the model's own test protocol, where it has one and the scene has its future.
    pub protocol: Option<ProtocolMetrics>,
}

/// A model's own test protocol, per pedestrian, beside the project's best-of-S metrics (PECNet:
/// §3.4, which ADE/FDE Table 2's PECNet† column reports).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ProtocolMetrics {
    /// Which protocol, in words.
    pub protocol: &'static str,
    /// ADE per pedestrian, in the data's unit.
    pub ade: Vec<f64>,
    /// FDE per pedestrian, in the data's unit.
    pub fde: Vec<f64>,
}

impl ProtocolMetrics {
    /// Appends another scene's pedestrians.
    pub fn extend(&mut self, other: ProtocolMetrics) {
        self.protocol = other.protocol;
        self.ade.extend(other.ade);
        self.fde.extend(other.fde);
    }

    /// Mean ADE and FDE over the pedestrians (NaN for none).
    pub fn mean(&self) -> (f64, f64) {
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        (mean(&self.ade), mean(&self.fde))
    }
}

/// A Euclidean baseline, as the training loop and the test path see it. The provided methods are
/// the bivariate-Gaussian baselines' (§0), built on [`forward`](Self::forward); a model with
/// another head overrides [`train_batches`](Self::train_batches),
/// [`batch_loss`](Self::batch_loss), [`validate`](Self::validate) and
/// [`forecast`](Self::forecast) (PECNet).
pub trait EuclideanModel {
    /// Its registry name (`stgcnn`, `sgcn`, `pecnet`).
    fn name(&self) -> &'static str;

    /// What the model derives from a scene's observed displacements alone, without its weights,
    /// computed once per scene and kept in its [`EuclideanScene`] (Social-STGCNN: the normalised
    /// Laplacian of the displacements, §1.1); `None` (the default) where the model needs nothing
    /// beyond the displacements (SGCN learns its graphs).
    ///
    /// # Shapes
    /// `rel_obs`: `(T_obs, N, 2)`.
    fn scene_graph(&self, rel_obs: &Tensor) -> Option<Tensor> {
        let _ = rel_obs;
        None
    }

    /// For a model that observes each pedestrian in its normalised frame (Table 4's "+ Observed
    /// trajectory": the ET input), its per-scene input and those frames, computed once per scene
    /// and kept in its [`EuclideanScene`]; the scene's future displacements are then taken in
    /// those frames, and the default [`forecast`](Self::forecast) maps the sampled paths back.
    /// `None` (the default): the model sees world coordinates.
    ///
    /// # Errors
    /// What normalising the observation fails with.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)`.
    fn normalised_observation(&self, obs: ndarray::ArrayView3<f64>) -> Result<Option<NormalisedObservation>> {
        let _ = obs;
        Ok(None)
    }

    /// The fitted ET state the model observes through, stored in its checkpoints; `None` (the
    /// default) for the originals.
    fn et_state(&self) -> Option<&EtState> {
        None
    }

    /// Raw `(μx, μy, log σx, log σy, atanh ρ)` of every future displacement (§0.2), for
    /// `et_loss::bivariate_nll` and [`sample_paths`]. `train` selects the training behaviour
    /// (batch statistics, dropout). The default is an error: the model has no such head.
    ///
    /// # Shapes
    /// `scene.rel_obs()`: `(T_obs, N, 2)` → `(T_pred, N, 5)`.
    fn forward(&self, scene: &EuclideanScene, train: bool) -> Result<Tensor> {
        let _ = (scene, train);
        Err(Error::Config(format!("the Euclidean {} has no bivariate-Gaussian head", self.name())))
    }

    /// A scene's negative log-likelihood under the model's Gaussians ([`gaussian_group_loss`]'s
    /// term). The default is the original's per-element bivariate NLL of the future displacements
    /// under [`forward`](Self::forward)'s Gaussians.
    ///
    /// # Errors
    /// The forward error, or [`et_model::Error::NoFutures`] for a scene without its future.
    fn scene_nll(&self, scene: &EuclideanScene, train: bool) -> Result<Tensor> {
        let params = self.forward(scene, train)?;
        let rel_fut = scene.rel_fut.as_ref().ok_or(Error::Model(et_model::Error::NoFutures))?;
        Ok(et_loss::bivariate_nll(&params, rel_fut))
    }

    /// The batches of one training epoch, as indices into `scenes`, from the epoch's shuffled
    /// `order`; each gives at most one optimizer step. The default is the §0.4 accumulation's
    /// groups ([`accumulation_groups`] of `config.batch_size` scenes).
    fn train_batches(&self, scenes: &[EuclideanScene], order: &[usize], config: &TrainConfig) -> Vec<Vec<usize>> {
        let _ = scenes;
        accumulation_groups(order.len(), config.batch_size).map(|group| order[group].to_vec()).collect()
    }

    /// The loss of one training batch and its named terms; `None` when the batch takes no step.
    /// `rng` is the epoch's generator for what the model draws. The default is the §0.4 group
    /// ([`gaussian_group_loss`]) with its one term, `nll`.
    fn batch_loss(
        &self,
        batch: &[&EuclideanScene],
        config: &TrainConfig,
        rng: &mut dyn RngCore,
    ) -> Result<Option<BatchLoss>> {
        let _ = rng;
        let group = gaussian_group_loss(self, batch, config.batch_size, true)?;
        Ok(group.map(|nll| BatchLoss { terms: vec![("nll", nll.shallow_clone())], total: nll }))
    }

    /// The selection metric on the validation scenes, in order (lower is better; the learner
    /// runs it without gradients). The default is the original's: the §0.4 groups' mean NLLs,
    /// summed and divided by the number of scenes.
    fn validate(&self, scenes: &[EuclideanScene], config: &TrainConfig, rng: &mut dyn RngCore) -> Result<f64> {
        let _ = rng;
        let scenes: Vec<&EuclideanScene> = scenes.iter().collect();
        let (mean, groups) = euclidean_accumulate(self, config.batch_size, &scenes, false, |_| {})?;
        Ok(mean * groups as f64 / scenes.len().max(1) as f64)
    }

    /// The model's own training or validation items, where it does not train on the Social-GAN
    /// windows (AgentFormer: its §4.1 samples, one per recording and frame), `limit` keeping the
    /// first ones; `None` (the default) trains on the windows the trainer loaded.
    ///
    /// # Errors
    /// What loading the model's data fails with.
    fn own_scenes(
        &self,
        split: Split,
        config: &TrainConfig,
        limit: Option<usize>,
        device: Device,
    ) -> Result<Option<Vec<EuclideanScene>>> {
        let _ = (split, config, limit, device);
        Ok(None)
    }

    /// The protocol of the model's own test items ([`own_scenes`](Self::own_scenes) of the test
    /// split), in words, for a model whose authors report on them (AgentFormer: its §4.1
    /// samples); `None` (the default) for a model tested on the project's windows alone.
    fn own_test_protocol(&self) -> Option<&'static str> {
        None
    }

    /// Loads the pre-trained part the model keeps frozen into `vars` and stops its gradients
    /// (AgentFormer's stage 2: the stage-1 VAE), before the optimizer is built over the trainable
    /// rest; `resumed` is the run's resumable snapshot, whose frozen weights must be the same.
    /// Returns what the run record keeps of it (`RunRecord::frozen`: where it came from, its
    /// checksum); null (the default) for a model with nothing frozen.
    ///
    /// # Errors
    /// [`Error::Checkpoint`] for a missing, mismatched or changed pre-trained snapshot.
    fn load_frozen(&self, vars: &mut VarStore, resumed: Option<&Path>) -> Result<Value> {
        let _ = (vars, resumed);
        Ok(Value::Null)
    }

    /// `samples` futures of every pedestrian of a scene in world coordinates, drawn from
    /// libtorch's global generator, and the model's own protocol where it has one (the test path
    /// runs it without gradients). The default samples the Gaussians ([`sample_paths`]) from the
    /// last observed position, or, in a scene with normalised frames, from each frame's origin and
    /// maps the paths back to world coordinates; it has no protocol of its own.
    ///
    /// # Shapes
    /// `scene.obs()`: `(N, T_obs, 2)` → `futures` `(S, N, T_pred, 2)`.
    fn forecast(&self, scene: &EuclideanScene, samples: i64) -> Result<Forecast> {
        forecast_gaussian_displacements(self, scene, samples)
    }

    /// The forward passes of a test, as indices into its scenes (`peds[i]` pedestrians in scene
    /// `i`), in order: each scene alone (the default), or batched as the model's authors test it
    /// where that changes what the model computes (PECNet).
    fn test_batches(&self, peds: &[usize]) -> Vec<Vec<usize>> {
        (0..peds.len()).map(|i| vec![i]).collect()
    }

    /// [`forecast`](Self::forecast) for the scenes of one of [`test_batches`](Self::test_batches),
    /// one forecast per scene, drawing in one pass; the default forecasts each scene alone.
    fn forecast_batch(&self, scenes: &[&EuclideanScene], samples: i64) -> Result<Vec<Forecast>> {
        scenes.iter().map(|scene| self.forecast(scene, samples)).collect()
    }
}

/// [`EuclideanModel::forecast`]'s default, for a model that overrides it for another head.
///
/// # Shapes
/// `scene.obs()`: `(N, T_obs, 2)` → `futures` `(S, N, T_pred, 2)`.
pub(crate) fn forecast_gaussian_displacements<M: EuclideanModel + ?Sized>(
    model: &M,
    scene: &EuclideanScene,
    samples: i64,
) -> Result<Forecast> {
    let params = model.forward(scene, false)?;
    let futures = match &scene.frame {
        Some(frame) => frame.to_world(&sample_paths(&params, &frame.origin.zeros_like().squeeze_dim(1), samples)),
        None => sample_paths(&params, &scene.obs.select(1, scene.obs.size()[1] - 1), samples),
    };
    Ok(Forecast { futures, protocol: None })
}

impl EuclideanModel for EuclideanStgcnn {
    fn name(&self) -> &'static str {
        "stgcnn"
    }

    fn scene_graph(&self, rel_obs: &Tensor) -> Option<Tensor> {
        Some(EuclideanStgcnn::adjacency(rel_obs))
    }

    /// Social-STGCNN on the scene's graph (computed here if the scene has none).
    fn forward(&self, scene: &EuclideanScene, train: bool) -> Result<Tensor> {
        Ok(match &scene.graph {
            Some(graph) => EuclideanStgcnn::forward(self, &scene.rel_obs, graph, train),
            None => EuclideanStgcnn::forward(self, &scene.rel_obs, &EuclideanStgcnn::adjacency(&scene.rel_obs), train),
        })
    }
}

impl EuclideanModel for EuclideanSgcn {
    fn name(&self) -> &'static str {
        "sgcn"
    }

    fn forward(&self, scene: &EuclideanScene, train: bool) -> Result<Tensor> {
        EuclideanSgcn::forward(self, &scene.rel_obs, train).map_err(|e| Error::Model(e.into()))
    }
}

/// The least pedestrians per validation batch of the fixed PECNet (`test_b_size`, §3.5).
pub const PECNET_VAL_PEDS: usize = 4096;

/// What [`ProtocolMetrics::protocol`] says of PECNet's.
const PECNET_PROTOCOL: &str = "PECNet protocol, what Table 2's PECNet† reports (§3.4: ADE of the one trajectory \
     through the destination closest to the true endpoint, FDE = that destination's distance)";

/// The fixed PECNet (§3.5): batches of whole shuffled scenes of at least `batch_size` pedestrians
/// (the last, shorter one kept), each time-reversed with probability ½, one Adam step on
/// RCL + KLD + ADL; validation is the §3.4 protocol ADE over batches of at least
/// [`PECNET_VAL_PEDS`] pedestrians with `num_samples` destinations; the test takes the same
/// batches of its scenes in order, with one trajectory per sampled destination (one `predict`
/// each) and the §3.4 protocol beside them.
///
/// The test batches matter: the pooling takes the softmax over the whole batch before the
/// same-scene mask (§3.1), and with this model's large logits the softmax underflows to 0 on
/// every entry of a row's own scene whenever another scene holds the row's maximum, so a
/// pedestrian in a batch often pools nothing, while alone in its scene it always pools its
/// scene's best match. Training and validation see the former, so the test must too.
impl EuclideanModel for EuclideanPecnet {
    fn name(&self) -> &'static str {
        "pecnet"
    }

    fn train_batches(&self, scenes: &[EuclideanScene], order: &[usize], config: &TrainConfig) -> Vec<Vec<usize>> {
        collated_batches(&peds_per_scene(scenes), order, config.batch_size, true)
    }

    fn batch_loss(
        &self,
        batch: &[&EuclideanScene],
        _config: &TrainConfig,
        rng: &mut dyn RngCore,
    ) -> Result<Option<BatchLoss>> {
        let (obs, fut, sizes) = stack_scenes(batch)?;
        // NPSN: `if torch.rand(1) > 0.5`, the whole batch at once.
        let (obs, fut) = if rng.gen_bool(0.5) { et_pecnet::time_reversed(&obs, &fut) } else { (obs, fut) };
        let input = pecnet(self.input(&obs, Some(&fut), &sizes))?;
        let eps = standard_normal(rng, &[input.num_peds(), self.zdim()], obs.device());
        let loss = pecnet(self.forward_train(&input, &eps).and_then(|out| self.loss(&input, &out)))?;
        Ok(Some(BatchLoss { total: loss.total, terms: vec![("rcl", loss.rcl), ("kld", loss.kld), ("adl", loss.adl)] }))
    }

    fn validate(&self, scenes: &[EuclideanScene], config: &TrainConfig, rng: &mut dyn RngCore) -> Result<f64> {
        let in_order: Vec<usize> = (0..scenes.len()).collect();
        let (mut sum, mut peds) = (0.0, 0i64);
        for batch in collated_batches(&peds_per_scene(scenes), &in_order, PECNET_VAL_PEDS, true) {
            let batch: Vec<&EuclideanScene> = batch.iter().map(|&i| &scenes[i]).collect();
            let (obs, fut, sizes) = stack_scenes(&batch)?;
            let input = pecnet(self.input(&obs, Some(&fut), &sizes))?;
            let z = standard_normal(rng, &[config.num_samples as i64, input.num_peds(), self.zdim()], obs.device());
            let errors = pecnet(self.destinations(&input, &z).and_then(|d| self.protocol(&input, &d)))?;
            sum += errors.ade.sum(Kind::Double).double_value(&[]);
            peds += input.num_peds();
        }
        Ok(sum / peds.max(1) as f64)
    }

    fn forecast(&self, scene: &EuclideanScene, samples: i64) -> Result<Forecast> {
        let mut forecasts = self.forecast_batch(&[scene], samples)?;
        Ok(forecasts.remove(0))
    }

    fn test_batches(&self, peds: &[usize]) -> Vec<Vec<usize>> {
        let in_order: Vec<usize> = (0..peds.len()).collect();
        collated_batches(peds, &in_order, PECNET_VAL_PEDS, true)
    }

    /// The scenes as one batch (block-diagonal mask), S destinations per pedestrian from
    /// libtorch's generator, split back into one forecast per scene; the protocol where every
    /// scene has its future.
    fn forecast_batch(&self, scenes: &[&EuclideanScene], samples: i64) -> Result<Vec<Forecast>> {
        let sizes: Vec<i64> = scenes.iter().map(|s| s.num_peds() as i64).collect();
        let observed: Vec<&Tensor> = scenes.iter().map(|s| &s.obs).collect();
        let futures: Option<Vec<&Tensor>> = scenes.iter().map(|s| s.fut.as_ref()).collect();
        let (obs, fut) = (Tensor::cat(&observed, 0), futures.map(|f| Tensor::cat(&f, 0)));
        let input = pecnet(self.input(&obs, fut.as_ref(), &sizes))?;
        let z = Tensor::randn([samples, input.num_peds(), self.zdim()], (Kind::Float, obs.device()));
        let destinations = pecnet(self.destinations(&input, &z))?;
        let paths = self.to_world(&input, &pecnet(self.trajectories(&input, &destinations))?);
        let errors = match fut {
            Some(_) => {
                let errors = pecnet(self.protocol(&input, &destinations))?;
                let values = |t: &Tensor| Vec::<f64>::try_from(t.to_kind(Kind::Double)).map_err(Error::Torch);
                Some((values(&errors.ade)?, values(&errors.fde)?))
            }
            None => None,
        };
        let mut start = 0;
        Ok(sizes
            .iter()
            .map(|&n| {
                let range = start as usize..(start + n) as usize;
                let protocol = errors.as_ref().map(|(ade, fde)| ProtocolMetrics {
                    protocol: PECNET_PROTOCOL,
                    ade: ade[range.clone()].to_vec(),
                    fde: fde[range].to_vec(),
                });
                let futures = paths.narrow(1, start, n);
                start += n;
                Forecast { futures, protocol }
            })
            .collect())
    }
}

/// The PECNet error as this crate's.
fn pecnet<T>(result: et_pecnet::Result<T>) -> Result<T> {
    result.map_err(|e| match e {
        et_pecnet::Error::Config(message) => Error::Config(message),
        et_pecnet::Error::Shape(e) => Error::Model(e.into()),
        et_pecnet::Error::NoFuture(_) => Error::Model(et_model::Error::NoFutures),
    })
}

/// Pedestrians per scene.
fn peds_per_scene(scenes: &[EuclideanScene]) -> Vec<usize> {
    scenes.iter().map(EuclideanScene::num_peds).collect()
}

/// The absolute positions of a batch of whole scenes, concatenated, and its scene sizes.
///
/// # Errors
/// [`et_model::Error::NoFutures`] for a scene without its future.
///
/// # Shapes
/// → `(N, T_obs, 2)`, `(N, T_pred, 2)`, sizes summing to N.
fn stack_scenes(batch: &[&EuclideanScene]) -> Result<(Tensor, Tensor, Vec<i64>)> {
    let futures: Vec<&Tensor> =
        batch.iter().map(|s| s.fut.as_ref().ok_or(Error::Model(et_model::Error::NoFutures))).collect::<Result<_>>()?;
    let observed: Vec<&Tensor> = batch.iter().map(|s| &s.obs).collect();
    let sizes = batch.iter().map(|s| s.num_peds() as i64).collect();
    Ok((Tensor::cat(&observed, 0), Tensor::cat(&futures, 0), sizes))
}

/// Standard normal draws of `rng`, float32, in row-major order of `shape`.
fn standard_normal(rng: &mut dyn RngCore, shape: &[i64], device: Device) -> Tensor {
    let count = shape.iter().product::<i64>().max(0) as usize;
    let values: Vec<f32> = (0..count).map(|_| rng.sample(StandardNormal)).collect();
    Tensor::from_slice(&values).view(shape).to_device(device)
}

/// The generator of what a model draws in one training epoch (`stream` = the epoch) or in
/// validation ([`VALIDATION_STREAM`]), from the run's seed.
fn noise_rng(seed: u64, stream: u64) -> Xoshiro256PlusPlus {
    Xoshiro256PlusPlus::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(stream))
}

/// The stream of validation: the same draws at every epoch, so the metric is a function of the
/// weights alone.
const VALIDATION_STREAM: u64 = u64::MAX;

/// The optimizer of a recipe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OptimizerKind {
    /// Plain SGD ([`Sgd`]): no momentum, no weight decay (`weight_decay` is not used).
    Sgd,
    /// `torch.optim.Adam` with coupled L2 decay `weight_decay` ([`Adam`]; not AdamW).
    Adam,
}

/// The learning-rate schedule of a recipe (per epoch, from the configured `lr`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Schedule {
    /// PyTorch's `StepLR`: × `gamma` every `step` epochs (`lr_schd_step`, `lr_schd_gamma`).
    Step {
        /// Epochs per step.
        step: usize,
        /// Factor.
        gamma: f64,
    },
    /// PyTorch's `MultiStepLR`: × `gamma` at each milestone epoch (`lr_milestones`,
    /// `lr_schd_gamma`).
    MultiStep {
        /// Epochs (0-based) from which one more factor applies.
        milestones: &'static [usize],
        /// Factor.
        gamma: f64,
    },
    /// No schedule: the configured `lr` throughout (`lr_schd: false`).
    Constant,
}

/// How the authors train one Euclidean baseline, and how to build it.
pub struct EuclideanRecipe {
    /// The registry name (`config.baseline`).
    pub name: &'static str,
    /// The training stage of a model trained in several (`config.stage()`: AgentFormer's `vae`
    /// and `dlow`), none for the others.
    pub stage: Option<&'static str>,
    /// Where the recipe is specified.
    pub source: &'static str,
    /// Optimizer.
    pub optimizer: OptimizerKind,
    /// Initial learning rate.
    pub lr: f64,
    /// Weight decay (L2, for [`OptimizerKind::Adam`]).
    pub weight_decay: f64,
    /// Learning-rate schedule.
    pub schedule: Schedule,
    /// Epochs.
    pub num_epochs: usize,
    /// Global gradient-norm clip, after the accumulated backward.
    pub clip_grad: Option<f64>,
    /// The config's `batch_size`: scenes per optimizer step of the §0.4 accumulation (127 of
    /// every 128 scene losses, ÷ 128) for the Gaussian baselines, the least pedestrians per batch
    /// of whole scenes for PECNet.
    pub batch_size: usize,
    /// The run record's name of the validation metric ([`EuclideanModel::validate`]).
    pub val_metric: &'static str,
    /// The validation metric in words, for logs.
    pub val_label: &'static str,
    /// What the recipe sets beyond these fields, per dataset (AgentFormer: its config section,
    /// zara1's linear DLow schedule); none for the others.
    tailor: Option<fn(&mut TrainConfig)>,
    /// The network under `path`, for a validated config (windows and sizes).
    build: fn(&nn::Path, &TrainConfig) -> Result<Box<dyn EuclideanModel>>,
    /// The same model's output on the ET input of a fitted state (`"input": "et"`), where it is
    /// built (SGCN, Table 4's "+ Observed trajectory").
    build_et_input: Option<EtInputBuilder>,
}

/// Builds a model that observes through a fitted ET state ([`EuclideanRecipe::build`]).
type EtInputBuilder = fn(&nn::Path, &TrainConfig, EtState) -> Result<Box<dyn EuclideanModel>>;

impl fmt::Debug for EuclideanRecipe {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("EuclideanRecipe")
            .field("name", &self.name)
            .field("stage", &self.stage)
            .field("source", &self.source)
            .field("optimizer", &self.optimizer)
            .field("lr", &self.lr)
            .field("weight_decay", &self.weight_decay)
            .field("schedule", &self.schedule)
            .field("num_epochs", &self.num_epochs)
            .field("clip_grad", &self.clip_grad)
            .field("batch_size", &self.batch_size)
            .field("val_metric", &self.val_metric)
            .finish_non_exhaustive()
    }
}

fn build_stgcnn(path: &nn::Path, config: &TrainConfig) -> Result<Box<dyn EuclideanModel>> {
    Ok(Box::new(EuclideanStgcnn::new(path, config.obs_len as i64, config.pred_len as i64)))
}

fn build_sgcn(path: &nn::Path, config: &TrainConfig) -> Result<Box<dyn EuclideanModel>> {
    let sizes = match config.backbone_config() {
        et_registry::BackboneConfig::Sgcn(sizes) => sizes,
        other => return Err(Error::Config(format!("sgcn needs sgcn sizes, not {}", other.name()))),
    };
    Ok(Box::new(EuclideanSgcn::new(path, config.obs_len as i64, config.pred_len as i64, &sizes)))
}

fn build_pecnet(path: &nn::Path, config: &TrainConfig) -> Result<Box<dyn EuclideanModel>> {
    let sizes = match config.backbone_config() {
        et_registry::BackboneConfig::Pecnet(sizes) => sizes,
        other => return Err(Error::Config(format!("pecnet needs pecnet sizes, not {}", other.name()))),
    };
    let (obs_len, pred_len) = (config.obs_len as i64, config.pred_len as i64);
    Ok(Box::new(pecnet(EuclideanPecnet::new(path, obs_len, pred_len, &sizes, pecnet_data_scale(config)))?))
}

/// PECNet's `data_scale` under a config, for the model's units: NPSN's 170 on ETH/UCY (metres);
/// on the pixel datasets the original's SDD value for pixels, 1.86, times the `model_scale` that
/// divided them (the network sees the values of the original's pixel inputs; GCS, in pixels like
/// SDD, was never run by PECNet's authors).
pub fn pecnet_data_scale(config: &TrainConfig) -> f64 {
    match config.dataset() {
        Dataset::Sdd | Dataset::Gcs => et_pecnet::DATA_SCALE_SDD * config.model_scale(),
        Dataset::Eth | Dataset::Hotel | Dataset::Univ | Dataset::Zara1 | Dataset::Zara2 => {
            et_pecnet::DATA_SCALE_ETH_UCY
        }
    }
}

/// The Euclidean baselines there are, by registry name.
pub static EUCLIDEAN_RECIPES: [EuclideanRecipe; 5] = [
    EuclideanRecipe {
        name: "stgcnn",
        stage: None,
        source: "euclidean-baselines.md §1.3 (Social-STGCNN train.sh / args.pkl)",
        optimizer: OptimizerKind::Sgd,
        lr: 0.01,
        weight_decay: 0.0,
        schedule: Schedule::Step { step: 150, gamma: 0.2 },
        num_epochs: 250,
        clip_grad: None,
        batch_size: 128,
        val_metric: "nll",
        val_label: "val NLL",
        tailor: None,
        build: build_stgcnn,
        build_et_input: None,
    },
    EuclideanRecipe {
        name: "sgcn",
        stage: None,
        source: "euclidean-baselines.md §2.3 (SGCN train.py; its --lr is ignored)",
        optimizer: OptimizerKind::Adam,
        lr: 0.01,
        weight_decay: 1e-4,
        schedule: Schedule::MultiStep { milestones: &[50, 100], gamma: 0.5 },
        num_epochs: 300,
        clip_grad: Some(10.0),
        batch_size: 128,
        val_metric: "nll",
        val_label: "val NLL",
        tailor: None,
        build: build_sgcn,
        build_et_input: Some(crate::et_input::build),
    },
    EuclideanRecipe {
        name: "pecnet",
        stage: None,
        source: "euclidean-baselines.md §3.3 and §3.5 (NPSN's train_pecnet_ethucy.py, optimal_ethucy.yaml)",
        optimizer: OptimizerKind::Adam,
        lr: 3e-4,
        weight_decay: 0.0,
        schedule: Schedule::Constant,
        num_epochs: 650,
        clip_grad: None,
        batch_size: 512,
        val_metric: "pecnet_ade",
        val_label: "val ADE (PECNet protocol)",
        tailor: None,
        build: build_pecnet,
        build_et_input: None,
    },
    EuclideanRecipe {
        name: "agentformer",
        stage: Some("vae"),
        source: "euclidean-baselines.md §4.4 (*_agentformer_pre.yml: one frame-scene per step)",
        optimizer: OptimizerKind::Adam,
        lr: 1e-4,
        weight_decay: 0.0,
        schedule: Schedule::Step { step: 10, gamma: 0.5 },
        num_epochs: 100,
        clip_grad: None,
        batch_size: 1,
        val_metric: crate::agentformer::VAL_METRIC,
        val_label: crate::agentformer::VAL_LABEL,
        tailor: Some(crate::agentformer::tailor_vae),
        build: crate::agentformer::build,
        build_et_input: None,
    },
    EuclideanRecipe {
        name: "agentformer",
        stage: Some("dlow"),
        source: "euclidean-baselines.md §4.5 (*_agentformer.yml; zara1: the linear schedule, 10 epochs constant)",
        optimizer: OptimizerKind::Adam,
        lr: 1e-4,
        weight_decay: 0.0,
        schedule: Schedule::Step { step: 5, gamma: 0.5 },
        num_epochs: 50,
        clip_grad: None,
        batch_size: 1,
        val_metric: crate::agentformer::VAL_METRIC,
        val_label: crate::agentformer::VAL_LABEL,
        tailor: Some(crate::agentformer::tailor_dlow),
        build: crate::agentformer::build,
        build_et_input: None,
    },
];

/// The recipe of the Euclidean baseline `name` (its first stage); an error listing the available
/// ones otherwise.
pub fn recipe(name: &str) -> Result<&'static EuclideanRecipe> {
    find_recipe(name, None)
}

/// The recipe a config trains: its baseline's, of its [`stage`](TrainConfig::stage).
pub fn recipe_of(config: &TrainConfig) -> Result<&'static EuclideanRecipe> {
    find_recipe(&config.baseline, config.stage())
}

/// The recipe of `name` at `stage` (none: its first).
fn find_recipe(name: &str, stage: Option<&str>) -> Result<&'static EuclideanRecipe> {
    EUCLIDEAN_RECIPES.iter().find(|r| r.name == name && (stage.is_none() || r.stage == stage)).ok_or_else(|| {
        let mut names: Vec<&str> = EUCLIDEAN_RECIPES.iter().map(|r| r.name).collect();
        names.dedup();
        let what = match stage {
            Some(stage) => format!("{name:?} stage {stage:?}"),
            None => format!("{name:?}"),
        };
        Error::Config(format!(
            "space euclidean: there is no original {what} model (yet); the Euclidean models are {}",
            names.join(", ")
        ))
    })
}

impl EuclideanRecipe {
    /// The recipe as a config on `dataset` (seed 0, the default windows and samples).
    pub fn config(&self, dataset: &str) -> TrainConfig {
        let defaults = TrainConfig::default();
        let (lr_schd, lr_schd_step, lr_schd_gamma, lr_milestones) = match self.schedule {
            Schedule::Step { step, gamma } => (true, step, gamma, None),
            Schedule::MultiStep { milestones, gamma } => {
                (true, defaults.lr_schd_step, gamma, Some(milestones.to_vec()))
            }
            Schedule::Constant => (false, defaults.lr_schd_step, defaults.lr_schd_gamma, None),
        };
        let mut config = TrainConfig {
            dataset: dataset.into(),
            baseline: self.name.into(),
            space: Space::Euclidean,
            num_epochs: self.num_epochs,
            lr: self.lr,
            weight_decay: self.weight_decay,
            clip_grad: self.clip_grad,
            batch_size: self.batch_size,
            lr_schd,
            lr_schd_step,
            lr_schd_gamma,
            lr_milestones,
            ..defaults
        };
        if let Some(tailor) = self.tailor {
            tailor(&mut config);
        }
        config
    }

    /// The recipe's optimizer over the trainable variables of `vars` (not those a model keeps
    /// frozen, [`EuclideanModel::load_frozen`]), with the config's weight decay.
    pub fn optimizer(&self, vars: &VarStore, config: &TrainConfig) -> Box<dyn Optimizer> {
        let params = vars.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        match self.optimizer {
            OptimizerKind::Sgd => Box::new(Sgd::new(params)),
            OptimizerKind::Adam => Box::new(Adam::new(params, config.weight_decay)),
        }
    }

    /// Whether the model is also built on the ET input (`"input": "et"`).
    pub fn has_et_input(&self) -> bool {
        self.build_et_input.is_some()
    }

    /// The network of a validated `config`, its weights in `vars` initialised from the config's
    /// seed (under the process-wide generator lock, as `build_model` does); with `et_input`, the
    /// model observes through that fitted ET state (`"input": "et"`).
    ///
    /// # Errors
    /// [`Error::Config`] for sizes or windows the model cannot be built with, or for an ET state
    /// given to a model without an ET-input variant.
    pub fn build(
        &self,
        config: &TrainConfig,
        vars: &VarStore,
        et_input: Option<EtState>,
    ) -> Result<Box<dyn EuclideanModel>> {
        match (et_input, self.build_et_input) {
            (None, _) => seeded(config.seed as i64, || (self.build)(&vars.root(), config)),
            (Some(state), Some(build)) => seeded(config.seed as i64, || build(&vars.root(), config, state)),
            (Some(_), None) => Err(Error::Config(format!(
                "the Euclidean {} is not built on the ET input (\"input\": \"et\")",
                self.name
            ))),
        }
    }
}

/// The Euclidean baseline a validated config names ([`EuclideanRecipe::build`]), observing through
/// `et_input` where the config asks for the ET input.
pub fn build_euclidean(
    config: &TrainConfig,
    vars: &VarStore,
    et_input: Option<EtState>,
) -> Result<Box<dyn EuclideanModel>> {
    recipe_of(config)?.build(config, vars, et_input)
}

/// The shared sampler (§0.2): `samples` independent draws of every displacement from libtorch's
/// generator, accumulated from the last observed position into absolute paths.
///
/// # Shapes
/// `params`: `(T_pred, N, 5)`, `last_obs`: `(N, 2)` → `(S, N, T_pred, 2)`.
pub fn sample_paths(params: &Tensor, last_obs: &Tensor, samples: i64) -> Tensor {
    EuclideanStgcnn::sample_paths(params, last_obs, samples)
}

/// What a model that observes in normalised frames derives from a scene
/// ([`EuclideanModel::normalised_observation`]).
pub struct NormalisedObservation {
    /// The model's per-scene input (the ET input `X = [C_obs ; o]`, `(k + 2, N)`), float32.
    pub input: Tensor,
    /// Each pedestrian's normalisation: the frame its future displacements are predicted in.
    pub params: Vec<NormParams>,
    /// Each pedestrian's group basis of the future, `(N, 2·T_pred, k)` float32, for a model that
    /// predicts in ET coefficients; `None` for one that predicts displacements.
    pub future_basis: Option<Tensor>,
}

/// The pedestrians' normalised frames of a scene, as the way back to world coordinates.
struct Frames {
    /// `(N, 2, 2)`: `Rᵀ / s` per pedestrian.
    denorm: Tensor,
    /// `(N, 1, 2)`: each frame's origin, the last observed position.
    origin: Tensor,
    /// `(N, 2·T_pred, k)`: [`NormalisedObservation::future_basis`].
    future_basis: Option<Tensor>,
    /// `(k, N)`: the future's coefficients in that basis, where the future is known.
    future_coeffs: Option<Tensor>,
}

impl Frames {
    /// Paths in each pedestrian's frame, in world coordinates.
    ///
    /// # Shapes
    /// `(S, N, T, 2)` → `(S, N, T, 2)`.
    fn to_world(&self, paths: &Tensor) -> Tensor {
        let [s, n, t, _] = paths.size()[..] else { unreachable!("(S, N, T, 2) paths") };
        let per_ped = paths.permute([1, 0, 2, 3]).reshape([n, s * t, 2]);
        (per_ped.bmm(&self.denorm) + &self.origin).view([n, s, t, 2]).permute([1, 0, 2, 3])
    }
}

/// One scene in the Euclidean baselines' terms: positions, displacements, and what the model
/// derives from them ([`EuclideanModel::scene_graph`], [`EuclideanModel::normalised_observation`]),
/// float32 on the model's device.
pub struct EuclideanScene {
    /// `(N, T_obs, 2)`, absolute.
    obs: Tensor,
    /// `(N, T_pred, 2)`, absolute, unless the scene is an observation alone.
    fut: Option<Tensor>,
    /// `(T_obs, N, 2)`; the first observed displacement is 0, as in the original loader.
    rel_obs: Tensor,
    /// The model's per-scene input, e.g. `(T_obs, N, N)` for Social-STGCNN, `(k + 2, N)` for the
    /// ET input.
    graph: Option<Tensor>,
    /// `(T_pred, N, 2)`; the first is the first future point minus the last observed one; in
    /// each pedestrian's normalised frame where the scene has [`Frames`].
    rel_fut: Option<Tensor>,
    /// The frames the model predicts in, for a model that observes in them.
    frame: Option<Frames>,
}

impl EuclideanScene {
    /// Converts a scene with its future for `model` (once; reused every epoch).
    ///
    /// # Errors
    /// What the model's [`normalised_observation`](EuclideanModel::normalised_observation) fails
    /// with.
    pub fn new(scene: &Scene, model: &dyn EuclideanModel, device: Device) -> Result<Self> {
        Self::of_positions(scene.obs.view(), Some(scene.fut.view()), model, device)
    }

    /// An observation and, where known, its future (absolute positions): `fut = None` is an
    /// observation alone, to predict from.
    ///
    /// # Errors
    /// What the model's [`normalised_observation`](EuclideanModel::normalised_observation) fails
    /// with.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)`.
    pub fn of_positions(
        obs: ndarray::ArrayView3<f64>,
        fut: Option<ndarray::ArrayView3<f64>>,
        model: &dyn EuclideanModel,
        device: Device,
    ) -> Result<Self> {
        let rel_obs = observed_displacements(obs).to_device(device);
        let (graph, rel_fut, frame) = match model.normalised_observation(obs)? {
            Some(NormalisedObservation { input, params, future_basis }) => {
                let normalise = |trajs: ndarray::ArrayView3<'_, f64>| {
                    et_descriptor::normalize(trajs, &params).map_err(|e| Error::Model(e.into()))
                };
                let normalised_fut = fut.map(normalise).transpose()?;
                let rel_fut = match &normalised_fut {
                    // The last observed point is each frame's origin, so the first normalised
                    // displacement starts from 0.
                    Some(fut) => Some(future_displacements(normalise(obs)?.view(), fut.view())),
                    None => None,
                };
                // Cᵀ = Uᵀ y per pedestrian, y its normalised future flattened (x, y) step by step.
                let future_coeffs = match (&future_basis, &normalised_fut) {
                    (Some(basis), Some(fut)) => {
                        let flat = positions(fut.view()).view([fut.shape()[0] as i64, -1, 1]);
                        Some(basis.transpose(1, 2).bmm(&flat).squeeze_dim(2).tr().to_device(device))
                    }
                    _ => None,
                };
                let (denorm, origin) = et_model::frame_tensors(&params);
                let frame = Frames {
                    denorm: denorm.to_device(device),
                    origin: origin.to_device(device),
                    future_basis: future_basis.map(|basis| basis.to_device(device)),
                    future_coeffs,
                };
                (Some(input.to_device(device)), rel_fut, Some(frame))
            }
            None => (model.scene_graph(&rel_obs), fut.map(|fut| future_displacements(obs, fut)), None),
        };
        Ok(Self {
            obs: positions(obs).to_device(device),
            fut: fut.map(|f| positions(f).to_device(device)),
            rel_obs,
            graph,
            rel_fut: rel_fut.map(|f| f.to_device(device)),
            frame,
        })
    }

    /// Pedestrians.
    pub fn num_peds(&self) -> usize {
        self.obs.size()[0] as usize
    }

    /// Observed positions, `(N, T_obs, 2)`.
    pub fn obs(&self) -> &Tensor {
        &self.obs
    }

    /// Future positions, `(N, T_pred, 2)`, unless the scene is an observation alone.
    pub fn fut(&self) -> Option<&Tensor> {
        self.fut.as_ref()
    }

    /// Observed displacements, `(T_obs, N, 2)`.
    pub fn rel_obs(&self) -> &Tensor {
        &self.rel_obs
    }

    /// The model's per-scene input (Social-STGCNN's graph, `(T_obs, N, N)`), if it has one.
    pub fn graph(&self) -> Option<&Tensor> {
        self.graph.as_ref()
    }

    /// Future displacements, `(T_pred, N, 2)`, unless the scene is an observation alone; in each
    /// pedestrian's normalised frame for a model that observes in one.
    pub fn rel_fut(&self) -> Option<&Tensor> {
        self.rel_fut.as_ref()
    }

    /// Each pedestrian's group basis of the future, `(N, 2·T_pred, k)`, for a model that
    /// predicts ET coefficients ([`NormalisedObservation::future_basis`]).
    pub fn future_basis(&self) -> Option<&Tensor> {
        self.frame.as_ref()?.future_basis.as_ref()
    }

    /// The future's ET coefficients in [`future_basis`](Self::future_basis), `(k, N)`, unless the
    /// scene is an observation alone.
    pub fn future_coeffs(&self) -> Option<&Tensor> {
        self.frame.as_ref()?.future_coeffs.as_ref()
    }

    /// Paths in each pedestrian's frame, in world coordinates (unchanged in a scene without
    /// frames, whose paths already are).
    ///
    /// # Shapes
    /// `(S, N, T, 2)` → `(S, N, T, 2)`.
    pub(crate) fn frames_to_world(&self, paths: &Tensor) -> Tensor {
        match &self.frame {
            Some(frame) => frame.to_world(paths),
            None => paths.shallow_clone(),
        }
    }
}

/// Positions as a float32 tensor of the same shape.
///
/// # Shapes
/// `(N, T, 2)` → `(N, T, 2)`.
fn positions(points: ndarray::ArrayView3<f64>) -> Tensor {
    let (n, t, d) = points.dim();
    let values: Vec<f32> = points.iter().map(|&v| v as f32).collect();
    Tensor::from_slice(&values).view([n as i64, t as i64, d as i64])
}

/// Observed displacements `p_t − p_{t−1}`, `rel_0 = 0`.
///
/// # Shapes
/// `obs`: `(N, T_obs, 2)` → `(T_obs, N, 2)`.
fn observed_displacements(obs: ndarray::ArrayView3<f64>) -> Tensor {
    step_differences(obs, obs.slice(ndarray::s![.., 0, ..]))
}

/// Future displacements, the first from the last observed point.
///
/// # Shapes
/// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)` → `(T_pred, N, 2)`.
fn future_displacements(obs: ndarray::ArrayView3<f64>, fut: ndarray::ArrayView3<f64>) -> Tensor {
    step_differences(fut, obs.slice(ndarray::s![.., obs.shape()[1] - 1, ..]))
}

/// `traj_t − traj_{t−1}` with `traj_{−1} = before`, as a float32 `(T, N, 2)` tensor.
fn step_differences(traj: ndarray::ArrayView3<f64>, before: ndarray::ArrayView2<f64>) -> Tensor {
    let (n, steps, _) = traj.dim();
    let mut out = vec![0f32; steps * n * 2];
    for t in 0..steps {
        for p in 0..n {
            for d in 0..2 {
                let prev = if t == 0 { before[[p, d]] } else { traj[[p, t - 1, d]] };
                out[(t * n + p) * 2 + d] = (traj[[p, t, d]] - prev) as f32;
            }
        }
    }
    Tensor::from_slice(&out).view([steps as i64, n as i64, 2])
}

/// The groups of the original's scene accumulation (euclidean-baselines.md §0.4) over `n`
/// scenes, as positions in the walk: with a 1-based counter b, a group closes at every multiple of
/// `batch` and at the last scene, and its closing scene is forwarded but not counted
/// ([`gaussian_group_loss`]).
pub fn accumulation_groups(n: usize, batch: usize) -> impl Iterator<Item = Range<usize>> {
    let batch = batch.max(1);
    (0..n.div_ceil(batch)).map(move |g| g * batch..((g + 1) * batch).min(n))
}

/// The loss of one §0.4 group: every scene is forwarded (`train` selects the training behaviour)
/// and scored by its [`EuclideanModel::scene_nll`] (the bivariate NLL by default), the sum over
/// all but the closing (last) scene is divided by `batch` (so a step sees 127 of 128 scene
/// losses); `None` for a group of one scene, which takes no step.
///
/// # Errors
/// The model's forward error, or [`et_model::Error::NoFutures`] for a scene without its future.
pub fn gaussian_group_loss<M: EuclideanModel + ?Sized>(
    model: &M,
    group: &[&EuclideanScene],
    batch: usize,
    train: bool,
) -> Result<Option<Tensor>> {
    let mut sum: Option<Tensor> = None;
    for (i, scene) in group.iter().enumerate() {
        let loss = model.scene_nll(scene, train)?;
        if i + 1 != group.len() {
            sum = Some(match sum.take() {
                Some(s) => s + loss,
                None => loss,
            });
        }
    }
    Ok(sum.map(|s| s / batch as f64))
}

/// The original's scene accumulation (euclidean-baselines.md §0.4) over `scenes` in order: each
/// [`accumulation_groups`] group's [`gaussian_group_loss`] is handed to `step`. Returns the mean
/// group loss and the number of groups.
///
/// # Errors
/// The model's forward error, or [`et_model::Error::NoFutures`] for a scene without its future.
pub fn euclidean_accumulate<M: EuclideanModel + ?Sized>(
    model: &M,
    batch: usize,
    scenes: &[&EuclideanScene],
    train: bool,
    mut step: impl FnMut(Tensor),
) -> Result<(f64, usize)> {
    let (mut total, mut groups) = (0.0, 0usize);
    for group in accumulation_groups(scenes.len(), batch) {
        if let Some(loss) = gaussian_group_loss(model, &scenes[group], batch, train)? {
            total += loss.double_value(&[]);
            groups += 1;
            step(loss);
        }
    }
    Ok((total / groups.max(1) as f64, groups))
}

/// A Euclidean baseline with its scenes and its recipe's optimizer: the one training loop of
/// every Euclidean model.
pub(crate) struct EuclideanLearner {
    model: Box<dyn EuclideanModel>,
    recipe: &'static EuclideanRecipe,
    vars: VarStore,
    optimizer: Box<dyn Optimizer>,
    config: TrainConfig,
    train: Vec<EuclideanScene>,
    val: Vec<EuclideanScene>,
    /// What the run record keeps of the model's frozen part ([`EuclideanModel::load_frozen`]).
    frozen: Value,
}

impl EuclideanLearner {
    /// The model a validated `config` names, initialised from its seed (or restored from the
    /// resumable snapshot `resumed`, weights and optimizer state), observing through `et_input`
    /// where the config asks for the ET input, its frozen part loaded, with its scenes converted
    /// once: the model's own items ([`EuclideanModel::own_scenes`], `limit` keeping the first) or
    /// else the loaded windows.
    pub(crate) fn new(
        config: &TrainConfig,
        mut vars: VarStore,
        resumed: Option<&Path>,
        [train, val]: [&SplitData; 2],
        limit: Option<usize>,
        et_input: Option<EtState>,
    ) -> Result<Self> {
        let recipe = recipe_of(config)?;
        let model = recipe.build(config, &vars, et_input)?;
        let frozen = model.load_frozen(&mut vars, resumed)?;
        let mut optimizer = recipe.optimizer(&vars, config);
        if let Some(snapshot) = resumed {
            load_resumable(snapshot, &mut vars, optimizer.as_mut())?;
        }
        let device = vars.device();
        let scenes = |split: Split, data: &SplitData| -> Result<Vec<EuclideanScene>> {
            Ok(match model.own_scenes(split, config, limit, device)? {
                Some(own) => own,
                None => {
                    data.scenes.iter().map(|s| EuclideanScene::new(s, model.as_ref(), device)).collect::<Result<_>>()?
                }
            })
        };
        let (train, val) = (scenes(Split::Train, train)?, scenes(Split::Val, val)?);
        Ok(Self { model, recipe, vars, optimizer, config: config.clone(), train, val, frozen })
    }

    /// The run record's name of its validation metric ([`EuclideanRecipe::val_metric`]).
    pub(crate) fn val_metric(&self) -> &'static str {
        self.recipe.val_metric
    }
}

impl Learner for EuclideanLearner {
    /// The model's batches of the epoch's shuffle, one step each on the model's loss; the total
    /// and every term are logged as means per step.
    fn train_epoch(&mut self, epoch: usize, lr: f64, progress: &ProgressBar) -> Result<EpochLoss> {
        let order = epoch_permutation(self.config.seed, epoch, self.train.len());
        let batches = self.model.train_batches(&self.train, &order, &self.config);
        let mut rng = noise_rng(self.config.seed, epoch as u64);
        restart(progress, batches.len());
        let (mut total, mut terms, mut steps) = (0.0, BTreeMap::<String, f64>::new(), 0usize);
        for batch in &batches {
            let scenes: Vec<&EuclideanScene> = batch.iter().map(|&i| &self.train[i]).collect();
            let Some(loss) = self.model.batch_loss(&scenes, &self.config, &mut rng)? else { continue };
            progress.inc(1);
            total += loss.total.double_value(&[]);
            for (name, value) in &loss.terms {
                *terms.entry((*name).to_string()).or_default() += value.double_value(&[]);
            }
            self.optimizer.zero_grad();
            loss.total.backward();
            if let Some(max_norm) = self.config.clip_grad {
                self.optimizer.clip_grad_norm(max_norm);
            }
            self.optimizer.step(lr);
            steps += 1;
        }
        let per_step = steps.max(1) as f64;
        let terms = terms.into_iter().map(|(name, sum)| (name, sum / per_step)).collect();
        Ok(EpochLoss { means: LossMeans { total: total / per_step, terms }, steps })
    }

    fn validate(&self) -> Result<f64> {
        let mut rng = noise_rng(self.config.seed, VALIDATION_STREAM);
        tch::no_grad(|| self.model.validate(&self.val, &self.config, &mut rng))
    }

    fn vars(&self) -> &VarStore {
        &self.vars
    }

    fn optimizer(&self) -> &dyn Optimizer {
        self.optimizer.as_ref()
    }

    fn extra_state(&self) -> Value {
        self.model.et_state().map_or(Value::Null, crate::checkpoint::et_state_json)
    }

    fn frozen(&self) -> Value {
        self.frozen.clone()
    }
}
