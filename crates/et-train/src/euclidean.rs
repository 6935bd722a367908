//! The original baselines in coordinate space (Table 2's "Euclidean" columns;
//! `shared/docs/euclidean-baselines.md` §0): observed displacements in, a bivariate Gaussian over
//! every future displacement out, trained with the original's scene accumulation (§0.4) and
//! tested best-of-20 on samples of those Gaussians (§0.2–0.3).
//!
//! Every model is an [`EuclideanModel`] and comes with its [`EuclideanRecipe`]: the optimizer,
//! learning rate, weight decay, schedule, epochs and clipping of its authors' training script, as
//! data. [`EUCLIDEAN_RECIPES`] lists them; a config names one with `baseline` (the registry name)
//! and `space: euclidean`, and the keys it leaves out take the recipe's values
//! ([`TrainConfig::from_json`], [`TrainConfig::euclidean`]).

use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use et_data::{Scene, SplitData};
use et_sgcn::EuclideanSgcn;
use et_stgcnn::EuclideanStgcnn;
use indicatif::ProgressBar;
use serde_json::Value;
use tch::nn::{self, VarStore};
use tch::{Device, Tensor};

use crate::config::{Space, TrainConfig};
use crate::error::{Error, Result};
use crate::optim::{Adam, Optimizer, Sgd};
use crate::trainer::{EpochLoss, Learner, LossMeans, epoch_permutation, load_resumable, restart, seeded};

/// A Euclidean baseline: the Gaussian parameters of a scene's future displacements from its
/// observed ones.
pub trait EuclideanModel {
    /// Its registry name (`stgcnn`, `sgcn`).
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

    /// Raw `(μx, μy, log σx, log σy, atanh ρ)` of every future displacement (§0.2), for
    /// `et_loss::bivariate_nll` and [`sample_paths`]. `train` selects the training behaviour
    /// (batch statistics, dropout).
    ///
    /// # Shapes
    /// `scene.rel_obs()`: `(T_obs, N, 2)` → `(T_pred, N, 5)`.
    fn forward(&self, scene: &EuclideanScene, train: bool) -> Result<Tensor>;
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
}

/// How the authors train one Euclidean baseline, and how to build it.
pub struct EuclideanRecipe {
    /// The registry name (`config.baseline`).
    pub name: &'static str,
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
    /// Scenes per optimizer step of the §0.4 accumulation (127 of every 128 scene losses, ÷ 128).
    pub batch_size: usize,
    /// The network under `path`, for a validated config (windows and sizes).
    build: fn(&nn::Path, &TrainConfig) -> Box<dyn EuclideanModel>,
}

impl fmt::Debug for EuclideanRecipe {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("EuclideanRecipe")
            .field("name", &self.name)
            .field("source", &self.source)
            .field("optimizer", &self.optimizer)
            .field("lr", &self.lr)
            .field("weight_decay", &self.weight_decay)
            .field("schedule", &self.schedule)
            .field("num_epochs", &self.num_epochs)
            .field("clip_grad", &self.clip_grad)
            .field("batch_size", &self.batch_size)
            .finish_non_exhaustive()
    }
}

fn build_stgcnn(path: &nn::Path, config: &TrainConfig) -> Box<dyn EuclideanModel> {
    Box::new(EuclideanStgcnn::new(path, config.obs_len as i64, config.pred_len as i64))
}

fn build_sgcn(path: &nn::Path, config: &TrainConfig) -> Box<dyn EuclideanModel> {
    let sizes = match config.backbone_config() {
        et_registry::BackboneConfig::Sgcn(sizes) => sizes,
        other => unreachable!("validated: sgcn sizes, not {}", other.name()),
    };
    Box::new(EuclideanSgcn::new(path, config.obs_len as i64, config.pred_len as i64, &sizes))
}

/// The Euclidean baselines there are, by registry name.
pub static EUCLIDEAN_RECIPES: [EuclideanRecipe; 2] = [
    EuclideanRecipe {
        name: "stgcnn",
        source: "euclidean-baselines.md §1.3 (Social-STGCNN train.sh / args.pkl)",
        optimizer: OptimizerKind::Sgd,
        lr: 0.01,
        weight_decay: 0.0,
        schedule: Schedule::Step { step: 150, gamma: 0.2 },
        num_epochs: 250,
        clip_grad: None,
        batch_size: 128,
        build: build_stgcnn,
    },
    EuclideanRecipe {
        name: "sgcn",
        source: "euclidean-baselines.md §2.3 (SGCN train.py; its --lr is ignored)",
        optimizer: OptimizerKind::Adam,
        lr: 0.01,
        weight_decay: 1e-4,
        schedule: Schedule::MultiStep { milestones: &[50, 100], gamma: 0.5 },
        num_epochs: 300,
        clip_grad: Some(10.0),
        batch_size: 128,
        build: build_sgcn,
    },
];

/// The recipe of the Euclidean baseline `name`; an error listing the available ones otherwise.
pub fn recipe(name: &str) -> Result<&'static EuclideanRecipe> {
    EUCLIDEAN_RECIPES.iter().find(|r| r.name == name).ok_or_else(|| {
        let names: Vec<&str> = EUCLIDEAN_RECIPES.iter().map(|r| r.name).collect();
        Error::Config(format!(
            "space euclidean: there is no original {name:?} model (yet); the Euclidean models are {}",
            names.join(", ")
        ))
    })
}

impl EuclideanRecipe {
    /// The recipe as a config on `dataset` (seed 0, the default windows and samples).
    pub fn config(&self, dataset: &str) -> TrainConfig {
        let defaults = TrainConfig::default();
        let (lr_schd_step, lr_schd_gamma, lr_milestones) = match self.schedule {
            Schedule::Step { step, gamma } => (step, gamma, None),
            Schedule::MultiStep { milestones, gamma } => (defaults.lr_schd_step, gamma, Some(milestones.to_vec())),
        };
        TrainConfig {
            dataset: dataset.into(),
            baseline: self.name.into(),
            space: Space::Euclidean,
            num_epochs: self.num_epochs,
            lr: self.lr,
            weight_decay: self.weight_decay,
            clip_grad: self.clip_grad,
            batch_size: self.batch_size,
            lr_schd: true,
            lr_schd_step,
            lr_schd_gamma,
            lr_milestones,
            ..defaults
        }
    }

    /// The recipe's optimizer over `vars`, with the config's weight decay.
    pub fn optimizer(&self, vars: &VarStore, config: &TrainConfig) -> Box<dyn Optimizer> {
        let params = vars.variables().into_iter().collect();
        match self.optimizer {
            OptimizerKind::Sgd => Box::new(Sgd::new(params)),
            OptimizerKind::Adam => Box::new(Adam::new(params, config.weight_decay)),
        }
    }

    /// The network of a validated `config`, its weights in `vars` initialised from the config's
    /// seed (under the process-wide generator lock, as `build_model` does).
    pub fn build(&self, config: &TrainConfig, vars: &VarStore) -> Box<dyn EuclideanModel> {
        seeded(config.seed as i64, || (self.build)(&vars.root(), config))
    }
}

/// The Euclidean baseline a validated config names ([`EuclideanRecipe::build`]).
pub fn build_euclidean(config: &TrainConfig, vars: &VarStore) -> Result<Box<dyn EuclideanModel>> {
    Ok(recipe(&config.baseline)?.build(config, vars))
}

/// The shared sampler (§0.2): `samples` independent draws of every displacement from libtorch's
/// generator, accumulated from the last observed position into absolute paths.
///
/// # Shapes
/// `params`: `(T_pred, N, 5)`, `last_obs`: `(N, 2)` → `(S, N, T_pred, 2)`.
pub fn sample_paths(params: &Tensor, last_obs: &Tensor, samples: i64) -> Tensor {
    EuclideanStgcnn::sample_paths(params, last_obs, samples)
}

/// One scene in the Euclidean baselines' terms: displacements, and what the model derives from
/// them ([`EuclideanModel::scene_graph`]).
pub struct EuclideanScene {
    /// `(T_obs, N, 2)`; the first observed displacement is 0, as in the original loader.
    rel_obs: Tensor,
    /// The model's per-scene input, e.g. `(T_obs, N, N)` for Social-STGCNN.
    graph: Option<Tensor>,
    /// `(T_pred, N, 2)`; the first is the first future point minus the last observed one.
    rel_fut: Option<Tensor>,
}

impl EuclideanScene {
    /// Converts a scene with its future for `model` (once; reused every epoch).
    pub fn new(scene: &Scene, model: &dyn EuclideanModel, device: Device) -> Self {
        let (rel_obs, rel_fut) = displacements(scene.obs.view(), Some(scene.fut.view()));
        Self::of(rel_obs, rel_fut, model, device)
    }

    /// An observation alone (`(N, T_obs, 2)` positions), to predict from.
    pub fn observed(obs: ndarray::ArrayView3<f64>, model: &dyn EuclideanModel, device: Device) -> Self {
        let (rel_obs, _) = displacements(obs, None);
        Self::of(rel_obs, None, model, device)
    }

    fn of(rel_obs: Tensor, rel_fut: Option<Tensor>, model: &dyn EuclideanModel, device: Device) -> Self {
        let rel_obs = rel_obs.to_device(device);
        let graph = model.scene_graph(&rel_obs);
        Self { rel_obs, graph, rel_fut: rel_fut.map(|f| f.to_device(device)) }
    }

    /// Observed displacements, `(T_obs, N, 2)`.
    pub fn rel_obs(&self) -> &Tensor {
        &self.rel_obs
    }

    /// The model's per-scene input (Social-STGCNN's graph, `(T_obs, N, N)`), if it has one.
    pub fn graph(&self) -> Option<&Tensor> {
        self.graph.as_ref()
    }

    /// Future displacements, `(T_pred, N, 2)`, unless the scene is an observation alone.
    pub fn rel_fut(&self) -> Option<&Tensor> {
        self.rel_fut.as_ref()
    }
}

/// Displacements `p_t − p_{t−1}` over the window, `rel_0 = 0`, as `(T, N, 2)` tensors.
fn displacements(obs: ndarray::ArrayView3<f64>, fut: Option<ndarray::ArrayView3<f64>>) -> (Tensor, Option<Tensor>) {
    let (n, t_obs, _) = obs.dim();
    let rel = |traj: &dyn Fn(usize, usize, usize) -> f64, steps: usize, first_prev: &dyn Fn(usize, usize) -> f64| {
        let mut out = vec![0f32; steps * n * 2];
        for t in 0..steps {
            for p in 0..n {
                for d in 0..2 {
                    let prev = if t == 0 { first_prev(p, d) } else { traj(p, t - 1, d) };
                    out[(t * n + p) * 2 + d] = (traj(p, t, d) - prev) as f32;
                }
            }
        }
        Tensor::from_slice(&out).view([steps as i64, n as i64, 2])
    };
    let rel_obs = rel(&|p, t, d| obs[[p, t, d]], t_obs, &|p, d| obs[[p, 0, d]]);
    let rel_fut = fut.map(|f| rel(&|p, t, d| f[[p, t, d]], f.shape()[1], &|p, d| obs[[p, t_obs - 1, d]]));
    (rel_obs, rel_fut)
}

/// The original's scene accumulation (euclidean-baselines.md §0.4): with a 1-based counter b, scene
/// b's loss is added unless b is a multiple of `batch` or the last scene; at those scenes the
/// sum / `batch` is one group (so each step sees 127 of 128 scene losses), handed to `step`.
/// Returns the mean group loss and the number of groups.
///
/// # Errors
/// The model's forward error, or [`et_model::Error::NoFutures`] for a scene without its future.
pub fn euclidean_accumulate(
    model: &dyn EuclideanModel,
    batch: usize,
    scenes: &[&EuclideanScene],
    train: bool,
    mut step: impl FnMut(Tensor),
) -> Result<(f64, usize)> {
    let mut sum: Option<Tensor> = None;
    let (mut total, mut groups) = (0.0, 0usize);
    for (b, scene) in scenes.iter().enumerate().map(|(b, s)| (b + 1, s)) {
        let params = model.forward(scene, train)?;
        let rel_fut = scene.rel_fut.as_ref().ok_or(Error::Model(et_model::Error::NoFutures))?;
        let loss = et_loss::bivariate_nll(&params, rel_fut);
        if b % batch != 0 && b != scenes.len() {
            sum = Some(match sum.take() {
                Some(s) => s + loss,
                None => loss,
            });
        } else if let Some(s) = sum.take() {
            let group = s / batch as f64;
            total += group.double_value(&[]);
            groups += 1;
            step(group);
        }
    }
    Ok((total / groups.max(1) as f64, groups))
}

/// A Euclidean baseline with its scenes and its recipe's optimizer, as the epoch loop sees it.
pub(crate) struct EuclideanLearner {
    model: Box<dyn EuclideanModel>,
    vars: VarStore,
    optimizer: Box<dyn Optimizer>,
    config: TrainConfig,
    train: Vec<EuclideanScene>,
    val: Vec<EuclideanScene>,
}

impl EuclideanLearner {
    /// The model a validated `config` names, initialised from its seed (or restored from the
    /// resumable snapshot `resumed`, weights and optimizer state), with its scenes converted once.
    pub(crate) fn new(
        config: &TrainConfig,
        mut vars: VarStore,
        resumed: Option<&Path>,
        train: &SplitData,
        val: &SplitData,
    ) -> Result<Self> {
        let recipe = recipe(&config.baseline)?;
        let model = recipe.build(config, &vars);
        let mut optimizer = recipe.optimizer(&vars, config);
        if let Some(snapshot) = resumed {
            load_resumable(snapshot, &mut vars, optimizer.as_mut())?;
        }
        let device = vars.device();
        let scenes =
            |data: &SplitData| data.scenes.iter().map(|s| EuclideanScene::new(s, model.as_ref(), device)).collect();
        let (train, val) = (scenes(train), scenes(val));
        Ok(Self { model, vars, optimizer, config: config.clone(), train, val })
    }
}

impl Learner for EuclideanLearner {
    fn train_epoch(&mut self, epoch: usize, lr: f64, progress: &ProgressBar) -> Result<EpochLoss> {
        let order = epoch_permutation(self.config.seed, epoch, self.train.len());
        let scenes: Vec<&EuclideanScene> = order.into_iter().map(|i| &self.train[i]).collect();
        let (optimizer, clip) = (&mut self.optimizer, self.config.clip_grad);
        // Counted per optimizer step: the forwards happen inside the accumulation.
        restart(progress, scenes.len().div_ceil(self.config.batch_size));
        let (mean, steps) =
            euclidean_accumulate(self.model.as_ref(), self.config.batch_size, &scenes, true, |group| {
                progress.inc(1);
                optimizer.zero_grad();
                group.backward();
                if let Some(max_norm) = clip {
                    optimizer.clip_grad_norm(max_norm);
                }
                optimizer.step(lr);
            })?;
        Ok(EpochLoss { means: LossMeans { total: mean, terms: BTreeMap::from([("nll".to_string(), mean)]) }, steps })
    }

    fn validate(&self) -> Result<f64> {
        let scenes: Vec<&EuclideanScene> = self.val.iter().collect();
        tch::no_grad(|| {
            let (mean, groups) =
                euclidean_accumulate(self.model.as_ref(), self.config.batch_size, &scenes, false, |_| {})?;
            // The original divides the summed group means by the number of scenes.
            Ok(mean * groups as f64 / scenes.len().max(1) as f64)
        })
    }

    fn vars(&self) -> &VarStore {
        &self.vars
    }

    fn optimizer(&self) -> &dyn Optimizer {
        self.optimizer.as_ref()
    }

    fn extra_state(&self) -> Value {
        Value::Null
    }
}
