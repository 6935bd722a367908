//! The trainers of the reference (§4.2) for ET-space models, sequenced and collated, and the epoch
//! loop the Euclidean baselines ([`crate::euclidean`]) share with them; resumable checkpoints; the
//! test pass.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use et_anchors::AnchorParams;
use et_data::{Scene, SequenceConfig, Split, SplitData, collated_batches};
use et_metrics::{COLLISION_DISTANCE, PedMetrics};
use et_model::{EigenTrajectory, EtState, PreparedBatch, to_array4};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_xoshiro::Xoshiro256PlusPlus;
use serde_json::Value;
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

use crate::checkpoint::{self, Snapshot, et_state_from_json, et_state_json};
use crate::config::{Anchoring, Batching, Space, TrainConfig};
use crate::error::{Error, Result};
use crate::euclidean::{EuclideanLearner, EuclideanModel, EuclideanScene, ProtocolMetrics, build_euclidean};
use crate::optim::{AdamW, Optimizer};
use crate::record::{EpochRecord, Invocation, RunRecord};
use crate::state_cache::StateCache;

/// Runs `f` right after seeding libtorch's global generator, holding a process-wide lock, so that
/// runs on several threads of one process (e.g. `--jobs`) draw the same numbers as alone.
pub(crate) fn seeded<T>(seed: i64, f: impl FnOnce() -> T) -> T {
    static GLOBAL_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = GLOBAL_RNG.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    tch::manual_seed(seed);
    f()
}

/// A fresh permutation of `n` items for one training epoch, drawn from libtorch's generator
/// seeded by (seed, epoch): shuffled every epoch like the originals, and the same after a resume.
pub(crate) fn epoch_permutation(seed: u64, epoch: usize, n: usize) -> Vec<usize> {
    let seed = (seed as i64).wrapping_mul(1_000_003).wrapping_add(epoch as i64);
    let order: Vec<i64> =
        seeded(seed, || Tensor::randperm(n as i64, (Kind::Int64, Device::Cpu))).try_into().expect("int64 permutation");
    order.into_iter().map(|i| i as usize).collect()
}

/// Options that do not change what is learned.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Use only the first scenes of train and val (quick checks).
    pub scene_limit: Option<usize>,
    /// Stop after this many epochs in this invocation (the run stays resumable).
    pub stop_after: Option<usize>,
    /// Report progress on stderr: a bar on a terminal; otherwise (a log file) one line per phase
    /// and per epoch.
    pub progress: bool,
    /// Also keep the weights of every epoch, as `dir/epochs/NNN` (for studying how test metrics
    /// move between epochs; they are never used for selection).
    pub keep_epochs: bool,
    /// Where to train (CPU unless a CUDA libtorch and a GPU are there; see [`device`]).
    pub device: Device,
    /// Who runs this invocation (commit, command…), appended with the first epoch it trains to
    /// the run's `invocations`, so a resumed run says which code trained which epochs.
    pub provenance: Value,
    /// A folder of fitted ET states to reuse ([`StateCache`]); `None` always fits.
    pub state_cache: Option<PathBuf>,
    /// Run CPU convolutions through oneDNN, libtorch's default. Off by default: libtorch's native
    /// kernels train SGCN 2.6×, Implicit 1.7× and LB-EBM 1.4× faster here, to float rounding
    /// ([`et_backbone::runtime`]). Recorded in the run's `invocations`.
    pub onednn: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            scene_limit: None,
            stop_after: None,
            progress: false,
            keep_epochs: false,
            device: Device::Cpu,
            provenance: Value::Null,
            state_cache: None,
            onednn: false,
        }
    }
}

/// `cpu` or `cuda`; CUDA only where this libtorch build has it and a GPU is present.
pub fn device(name: &str) -> Result<Device> {
    match name {
        "cpu" => Ok(Device::Cpu),
        "cuda" if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
        "cuda" => Err(Error::Config(
            "--device cuda: this libtorch has no CUDA support or no GPU is visible (scripts/setup installs the CPU \
             libraries only; point LIBTORCH at a CUDA libtorch to use a GPU)"
                .into(),
        )),
        other => Err(Error::Config(format!("--device {other:?}: expected cpu or cuda"))),
    }
}

/// How a training run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSummary {
    /// Epochs completed in total (over all invocations).
    pub epochs: usize,
    /// Best validation metric (min-FDE in ET space, the NLL-based metric for Euclidean).
    pub best_val: f64,
    /// Epoch of the best checkpoint.
    pub best_epoch: usize,
    /// Whether all `num_epochs` are done, or the run stopped early under its `patience`.
    pub finished: bool,
    /// Whether it stopped early under its `patience`.
    pub stopped_early: bool,
    /// Seconds of training per epoch in this invocation (mean), without validation.
    pub train_seconds_per_epoch: f64,
}

/// Loads a split under a config; `limit` keeps its first scenes. An empty result is an error.
pub fn load_split(config: &TrainConfig, split: Split, limit: Option<usize>) -> Result<SplitData> {
    load_split_with(config, split, limit, SequenceConfig::default().min_peds)
}

/// [`load_split`] keeping the windows of at least `min_peds` pedestrians (the reference's 2).
pub fn load_split_with(config: &TrainConfig, split: Split, limit: Option<usize>, min_peds: usize) -> Result<SplitData> {
    if limit == Some(0) {
        return Err(Error::Config("--scene-limit must be at least 1".into()));
    }
    if min_peds == 0 {
        return Err(Error::Config("a window needs at least 1 pedestrian (min_peds 0)".into()));
    }
    let root = data_root(config);
    let max_step = if split == Split::Test { None } else { config.train_max_step };
    let sequence = SequenceConfig {
        obs_len: config.obs_len,
        pred_len: config.pred_len,
        min_peds,
        max_step,
        ..SequenceConfig::default()
    };
    let mut data = config.dataset().load(&root, split, &sequence)?;
    if let Some(limit) = limit {
        data.scenes.truncate(limit);
    }
    if data.scenes.is_empty() {
        return Err(Error::Config(format!("{} {split:?}: no scenes to train or test on", config.dataset)));
    }
    Ok(data)
}

/// The data folder of a config: its `data_dir`, or the workspace's `data/`.
pub(crate) fn data_root(config: &TrainConfig) -> PathBuf {
    config.data_dir.as_ref().map(PathBuf::from).unwrap_or_else(et_data::default_data_root)
}

/// `data` in the model's units: every coordinate divided by `scale`, the dataset's
/// `model_scale` (20 on SDD and GCS, where the author trains on pixels ÷ 20; on ETH/UCY the
/// scale is 1 and the data are left exactly as they are).
pub fn to_model_units(mut data: SplitData, scale: f64) -> SplitData {
    if scale != 1.0 {
        for scene in &mut data.scenes {
            scene.obs /= scale;
            scene.fut /= scale;
        }
    }
    data
}

/// The model a config describes — the registry's backbone `config.baseline` with
/// `config.backbone_config()` sizes — with its weights in `vars`, initialised from the config's
/// seed (under the process-wide generator lock, so concurrent runs cannot disturb each other).
pub fn build_model(config: &TrainConfig, state: EtState, vars: &VarStore) -> Result<EigenTrajectory> {
    let device = vars.device();
    let sizes = config.backbone_config();
    let (k, pred_k, samples) = (config.k as i64, state.pred_k() as i64, config.num_samples as i64);
    let backbone = seeded(config.seed as i64, || sizes.build_predicting(&vars.root(), k, pred_k, samples))
        .map_err(|e| Error::Config(e.to_string()))?;
    Ok(EigenTrajectory { state, backbone, device })
}

/// One prepared batch per scene (the sequenced regime).
pub fn prepare_scenes(model: &EigenTrajectory, scenes: &[Scene], with_future: bool) -> Result<Vec<PreparedBatch>> {
    scenes
        .iter()
        .map(|s| Ok(model.prepare(s.obs.view(), with_future.then(|| s.fut.view()), vec![s.num_peds() as i64])?))
        .collect()
}

/// One batch per group of scenes (the collated regime), from the scenes' own prepared batches:
/// each group's pedestrians are concatenated and its origins centred over all of them.
pub fn prepare_collated(
    model: &EigenTrajectory,
    scenes: &[PreparedBatch],
    groups: &[Vec<usize>],
) -> Vec<PreparedBatch> {
    groups.iter().map(|group| model.collate(&group.iter().map(|&i| &scenes[i]).collect::<Vec<_>>())).collect()
}

/// Pedestrians per prepared scene.
fn peds_per_scene(scenes: &[PreparedBatch]) -> Vec<usize> {
    scenes.iter().map(|s| s.num_peds() as usize).collect()
}

/// Mean per-pedestrian min-over-S FDE of prepared batches (the reference's validation metric).
fn validate(model: &EigenTrajectory, batches: &[PreparedBatch]) -> Result<f64> {
    tch::no_grad(|| {
        let (mut sum, mut n) = (0.0, 0i64);
        for batch in batches {
            let loss = model.training_loss(batch, false)?;
            sum += loss.fde.double_value(&[]) * batch.num_peds() as f64;
            n += batch.num_peds();
        }
        Ok(sum / n.max(1) as f64)
    })
}

/// A model with its data and optimizer, as the epoch loop sees it.
pub(crate) trait Learner {
    /// One training epoch.
    /// One training epoch; `steps` counts its forwards (a bar on a terminal, hidden otherwise).
    fn train_epoch(&mut self, epoch: usize, lr: f64, steps: &ProgressBar) -> Result<EpochLoss>;
    /// The selection metric on the validation scenes (lower is better).
    fn validate(&self) -> Result<f64>;
    /// The weights.
    fn vars(&self) -> &VarStore;
    /// The optimizer.
    fn optimizer(&self) -> &dyn Optimizer;
    /// Model state stored beside the weights (the ET descriptor), or null.
    fn extra_state(&self) -> Value;
    /// What the run record keeps of a frozen, pre-trained part ([`RunRecord::frozen`]), or null.
    fn frozen(&self) -> Value {
        Value::Null
    }
}

/// What a training epoch reports.
pub(crate) struct EpochLoss {
    /// Mean loss per forward (scene or batch) in total and term by term; for display only, as in
    /// the reference.
    pub(crate) means: LossMeans,
    /// Optimizer steps taken.
    pub(crate) steps: usize,
}

/// Mean training loss of an epoch per forward: the total and each named term.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LossMeans {
    /// The loss that was optimised.
    pub total: f64,
    /// Its terms by name (ET: `coeff`, `ade`, `fde`; Euclidean: `nll`).
    pub terms: BTreeMap<String, f64>,
}

impl LossMeans {
    /// Sums of the ET terms of each forward, as means over `forwards`.
    fn of_et(sums: [f64; 4], forwards: usize) -> Self {
        let n = forwards.max(1) as f64;
        let terms = ["coeff", "ade", "fde"].iter().zip(&sums[1..]).map(|(name, sum)| (name.to_string(), sum / n));
        LossMeans { total: sums[0] / n, terms: terms.collect() }
    }
}

/// Adds an ET loss's total and terms to `sums` (total, coeff, ade, fde); false when the total is
/// NaN (the reference's guard: the forward then adds nothing).
fn add_et_loss(sums: &mut [f64; 4], loss: &et_loss::EtLoss) -> bool {
    let values = [&loss.total, &loss.coeff, &loss.ade, &loss.fde].map(|t| t.double_value(&[]));
    if values[0].is_nan() {
        return false;
    }
    sums.iter_mut().zip(values).for_each(|(sum, v)| *sum += v);
    true
}

struct EtLearner {
    model: EigenTrajectory,
    vars: VarStore,
    optimizer: AdamW,
    config: TrainConfig,
    /// One prepared batch per training scene, converted once; the collated regime regroups them.
    train: Vec<PreparedBatch>,
    val: Vec<PreparedBatch>,
}

impl Learner for EtLearner {
    fn train_epoch(&mut self, epoch: usize, lr: f64, progress: &ProgressBar) -> Result<EpochLoss> {
        let scenes = &self.train;
        match self.config.batching() {
            Batching::Sequenced => Ok(EpochLoss {
                means: train_epoch(&self.model, &mut self.optimizer, scenes, &self.config, lr, progress)?,
                steps: scenes.len().div_ceil(self.config.batch_size),
            }),
            Batching::Collated => {
                let sizes = peds_per_scene(scenes);
                let order = epoch_permutation(self.config.seed, epoch, scenes.len());
                let groups = collated_batches(&sizes, &order, self.config.batch_size, false);
                if groups.is_empty() {
                    return Err(Error::Config(format!(
                        "collated batching: the {} training pedestrians do not fill one batch of batch_size = {}",
                        sizes.iter().sum::<usize>(),
                        self.config.batch_size
                    )));
                }
                let batches = prepare_collated(&self.model, scenes, &groups);
                let means =
                    train_collated_epoch(&self.model, &mut self.optimizer, &batches, &self.config, lr, progress)?;
                Ok(EpochLoss { means, steps: batches.len() })
            }
        }
    }
    fn validate(&self) -> Result<f64> {
        validate(&self.model, &self.val)
    }
    fn vars(&self) -> &VarStore {
        &self.vars
    }
    fn optimizer(&self) -> &dyn Optimizer {
        &self.optimizer
    }
    fn extra_state(&self) -> Value {
        et_state_json(&self.model.state)
    }
}

pub(crate) fn load_resumable(snapshot: &Path, vars: &mut VarStore, optimizer: &mut dyn Optimizer) -> Result<()> {
    checkpoint::load_weights(snapshot, vars)?;
    let missing = optimizer.load_state(&checkpoint::load_optimizer(snapshot)?);
    if missing.is_empty() {
        Ok(())
    } else {
        Err(Error::Checkpoint { path: snapshot.to_path_buf(), message: format!("optimizer state lacks {missing:?}") })
    }
}

/// Trains (or resumes) a model in `dir`, holding `dir/lock` meanwhile (a second process into the
/// same folder is an error): `dir/latest` is the resumable snapshot after every epoch, `dir/best`
/// the weights with the strictly lowest validation metric (min-FDE in ET space, the original's
/// NLL-based metric for the Euclidean baseline).
pub fn train(config: &TrainConfig, dir: &Path, options: &RunOptions) -> Result<TrainSummary> {
    tch::set_num_threads(1);
    et_backbone::runtime::set_onednn(options.onednn);
    let _lock = crate::lock::RunLock::acquire(dir)?;
    let phase = |what: String| {
        if options.progress {
            eprintln!("{what}");
        }
    };
    let resumed = checkpoint::existing(&dir.join("latest"));
    let record = resumed.as_deref().map(read_record).transpose()?;
    if let (Some(record), Some(snapshot)) = (&record, &resumed) {
        check_same_run(config, record.config.as_ref(), snapshot)?;
        if record.scene_limit != options.scene_limit {
            return Err(Error::Checkpoint {
                path: snapshot.join("state.json"),
                message: format!(
                    "this run was started with scene limit {:?}, not {:?}; resume it with the same limit or use a new folder",
                    record.scene_limit, options.scene_limit
                ),
            });
        }
        // A finished run (e.g. the first stage of a resumed chain) needs neither data nor model.
        let summary = summary_of(record, config, 0, 0.0);
        if summary.finished {
            phase(format!("{}: already finished after {} epochs", dir.display(), summary.epochs));
            return Ok(summary);
        }
    }
    let started = Instant::now();
    let scale = config.model_scale();
    let train_data = to_model_units(load_split(config, Split::Train, options.scene_limit)?, scale);
    let val_data = to_model_units(load_split(config, Split::Val, options.scene_limit)?, scale);
    phase(format!(
        "loaded {} train and {} val scenes of {} in {:.1} s",
        train_data.scenes.len(),
        val_data.scenes.len(),
        config.dataset,
        started.elapsed().as_secs_f64()
    ));
    let mut vars = VarStore::new(options.device);
    let data = [&train_data, &val_data];
    match config.space {
        Space::Et => {
            let (state, record) = run_state(config, record, resumed.as_deref(), data, options, &phase)?;
            let model = build_model(config, state, &vars)?;
            let mut optimizer = AdamW::new(vars.variables().into_iter().collect(), config.weight_decay);
            if let Some(snapshot) = &resumed {
                load_resumable(snapshot, &mut vars, &mut optimizer)?;
            }
            let train = prepare_scenes(&model, &train_data.scenes, true)?;
            let mut val = prepare_scenes(&model, &val_data.scenes, true)?;
            if config.batching() == Batching::Collated {
                let in_order: Vec<usize> = (0..val.len()).collect();
                let groups = collated_batches(&peds_per_scene(&val), &in_order, config.batch_size, true);
                val = prepare_collated(&model, &val, &groups);
            }
            let mut learner = EtLearner { model, vars, optimizer, config: config.clone(), train, val };
            run_epochs(&mut learner, config, dir, record, options)
        }
        Space::Euclidean if config.et_input() => {
            let (state, record) = run_state(config, record, resumed.as_deref(), data, options, &phase)?;
            let mut learner =
                EuclideanLearner::new(config, vars, resumed.as_deref(), data, options.scene_limit, Some(state))?;
            let record = RunRecord { val_metric: learner.val_metric().into(), ..record };
            run_epochs(&mut learner, config, dir, record, options)
        }
        Space::Euclidean => {
            let mut learner = EuclideanLearner::new(config, vars, resumed.as_deref(), data, options.scene_limit, None)?;
            let record = record.unwrap_or_else(|| RunRecord::fresh(0.0, learner.val_metric()));
            run_epochs(&mut learner, config, dir, record, options)
        }
    }
}

/// The ET state of a run and its record: the resumed run's own, checked against the config, or
/// else read from the config's `et_state_file` or fitted on train + val, in a fresh record that
/// keeps the time it took.
fn run_state(
    config: &TrainConfig,
    record: Option<RunRecord>,
    resumed: Option<&Path>,
    [train, val]: [&SplitData; 2],
    options: &RunOptions,
    phase: &dyn Fn(String),
) -> Result<(EtState, RunRecord)> {
    if let (Some(record), Some(snapshot)) = (record, resumed) {
        let state = et_state_from_json(&record.et_state, snapshot)?;
        check_state(&state, config, &snapshot.join("state.json"))?;
        return Ok((state, record));
    }
    let started = Instant::now();
    let state = match &config.et_state_file {
        Some(file) => {
            let state = EtState::read_official(Path::new(file), config.static_dist())?;
            phase(format!("ET descriptor and anchors read from {file}, not fitted"));
            state
        }
        None => fit_state(config, [train, val], options, phase)?,
    };
    let state = match config.anchors.unwrap_or_default() {
        Anchoring::Kmeans => state,
        Anchoring::None => without_anchors(state),
    };
    let state = if config.pred_svd { state } else { state.without_future_basis() };
    if let Some(file) = &config.et_state_file {
        check_state(&state, config, Path::new(file))?;
    }
    Ok((state, RunRecord::fresh(started.elapsed().as_secs_f64(), "min_fde")))
}

/// The ET state fitted on train + val, through the options' state cache where they name one.
fn fit_state(
    config: &TrainConfig,
    [train, val]: [&SplitData; 2],
    options: &RunOptions,
    phase: &dyn Fn(String),
) -> Result<EtState> {
    let started = Instant::now();
    let (obs, fut) = et_data::stack_splits(&[train, val]);
    let anchors = AnchorParams::new(config.num_samples).seed(config.seed).algorithm(config.kmeans.unwrap_or_default());
    let (k, static_dist) = (config.k, config.static_dist());
    let (state, how) = match &options.state_cache {
        Some(dir) => {
            let (state, outcome) = StateCache::new(dir).fit(obs.view(), fut.view(), k, static_dist, &anchors)?;
            (state, format!("{outcome:?} in {}", dir.display()).to_lowercase())
        }
        None => (EtState::fit(obs.view(), fut.view(), k, static_dist, &anchors)?, "no cache".into()),
    };
    phase(format!(
        "ET descriptor and anchors of {} trajectories in {:.1} s ({how})",
        obs.shape()[0],
        started.elapsed().as_secs_f64()
    ));
    Ok(state)
}

/// The state with every anchor zero (config `"anchors": "none"`), stored so in the checkpoint.
fn without_anchors(mut state: EtState) -> EtState {
    for anchors in [&mut state.anchors.moving, &mut state.anchors.stationary] {
        *anchors = et_anchors::Anchors::from_centers(ndarray::Array2::zeros(anchors.centers().dim()));
    }
    state
}

/// Checks a stored descriptor state against the config it is used with: k coefficients and S
/// anchors in both groups, bases of `2·T × k` for the configured windows, finite values; the error
/// names the file.
fn check_state(state: &EtState, config: &TrainConfig, path: &Path) -> Result<()> {
    let (k, s) = (config.k, config.num_samples);
    let pred_k = config.pred_k();
    let groups = [
        ("moving", &state.space.moving, &state.anchors.moving),
        ("static", &state.space.stationary, &state.anchors.stationary),
    ];
    for (name, descriptor, anchors) in groups {
        let checks = [
            ("u_obs", descriptor.obs.vectors().dim(), (2 * config.obs_len, k)),
            ("u_pred", descriptor.pred.vectors().dim(), (2 * config.pred_len, pred_k)),
            ("anchors", anchors.centers().dim(), (pred_k, s)),
        ];
        for (what, got, expected) in checks {
            if got != expected {
                return Err(Error::Checkpoint {
                    path: path.to_path_buf(),
                    message: format!("et_state.{name}.{what} is {got:?}, expected {expected:?} for k = {k}, S = {s}"),
                });
            }
        }
        let finite = descriptor
            .obs
            .vectors()
            .iter()
            .chain(descriptor.pred.vectors().iter())
            .chain(anchors.centers().iter())
            .all(|v| v.is_finite());
        if !finite {
            return Err(Error::Checkpoint {
                path: path.to_path_buf(),
                message: format!("et_state.{name} holds non-finite values"),
            });
        }
    }
    Ok(())
}

/// The run record of a snapshot folder.
pub(crate) fn read_record(dir: &Path) -> Result<RunRecord> {
    RunRecord::from_json(checkpoint::read_state(dir)?, &dir.join("state.json"))
}

/// A run resumes only under the config it was started with (the epoch count may grow).
fn check_same_run(config: &TrainConfig, stored: Option<&TrainConfig>, snapshot: &Path) -> Result<()> {
    let path = snapshot.join("state.json");
    let stored = stored
        .ok_or_else(|| Error::Checkpoint { path: path.clone(), message: "the run record has no config".into() })?;
    let ignoring_epochs = |c: &TrainConfig| TrainConfig { num_epochs: 0, ..c.clone() };
    if ignoring_epochs(stored) == ignoring_epochs(config) {
        return Ok(());
    }
    Err(Error::Checkpoint {
        path,
        message: format!(
            "this run was started with another config; resume it with that one or use a new folder \
             (stored: {})",
            serde_json::to_string(stored).expect("config serialises")
        ),
    })
}

fn run_epochs(
    learner: &mut dyn Learner,
    config: &TrainConfig,
    dir: &Path,
    mut record: RunRecord,
    options: &RunOptions,
) -> Result<TrainSummary> {
    let start_epoch = record.epochs_done;
    let mut best = record.best_val.unwrap_or(f64::INFINITY);
    if start_epoch < config.num_epochs && !config.stops_early(start_epoch, record.best_epoch) {
        // MKL's code paths (and the vector extensions they use) round differently, so each
        // invocation says which one it took; the allocator's setting, made here for the epochs,
        // changes their speed only.
        let kernels = serde_json::json!({
            "onednn": options.onednn,
            "mkl_intel_kernels": et_backbone::runtime::mkl_intel_kernels(),
            "vector_extensions": et_backbone::runtime::vector_extensions(),
            "keeps_freed_memory": et_backbone::runtime::keep_freed_memory(),
        });
        let by = match (options.provenance.clone(), kernels) {
            (Value::Object(mut by), Value::Object(kernels)) => {
                by.extend(kernels);
                Value::Object(by)
            }
            (caller, mut kernels) => {
                kernels["caller"] = caller;
                kernels
            }
        };
        record.invocations.push(Invocation { first_epoch: start_epoch, by });
    }
    let last_epoch = options.stop_after.map_or(config.num_epochs, |n| config.num_epochs.min(start_epoch + n));
    let (bar, steps_bar) = progress_bars(options.progress, config.num_epochs, start_epoch);
    let mut train_seconds = 0.0;
    for epoch in start_epoch..last_epoch {
        if config.stops_early(epoch, record.best_epoch) {
            break;
        }
        let started = Instant::now();
        let lr = config.lr_at(epoch);
        let EpochLoss { means, steps } = learner.train_epoch(epoch, lr, &steps_bar)?;
        let loss = means.total;
        let seconds = started.elapsed().as_secs_f64();
        train_seconds += seconds;
        let val_started = Instant::now();
        let val = learner.validate()?;
        let val_seconds = val_started.elapsed().as_secs_f64();
        // The reference saves on a strict new minimum only, so a non-finite metric (a saturated
        // correlation in a Gaussian head, say) is never selected and its training goes on;
        // weights that are no longer finite cannot recover.
        if !val.is_finite() && !weights_finite(learner.vars()) {
            return Err(Error::Diverged { epoch, loss });
        }
        let improved = val < best;
        if improved {
            best = val;
            record.best_val = Some(val);
            record.best_epoch = Some(epoch);
        }
        record.epochs_done = epoch + 1;
        record.history.push(EpochRecord {
            epoch,
            lr,
            train_loss: loss,
            train_terms: means.terms.clone(),
            steps: Some(steps),
            val,
            train_seconds: seconds,
            val_seconds: Some(val_seconds),
        });
        record.config = Some(config.clone());
        record.scene_limit = options.scene_limit;
        // The backbone and its sizes, so that loading builds the backbone this run trained.
        record.backbone = (config.space == Space::Et).then(|| config.backbone_config());
        record.et_state = learner.extra_state();
        record.frozen = learner.frozen();
        let state = record.to_json();
        if improved {
            let snapshot = Snapshot { vars: learner.vars(), optimizer: None, state: state.clone() };
            checkpoint::save(&dir.join("best"), &snapshot)?;
        }
        if options.keep_epochs {
            // Weights and what loading needs; the history stays in `latest/`.
            let state = RunRecord { history: Vec::new(), ..record.clone() }.to_json();
            let snapshot = Snapshot { vars: learner.vars(), optimizer: None, state };
            checkpoint::save(&dir.join("epochs").join(format!("{epoch:03}")), &snapshot)?;
        }
        let snapshot = Snapshot { vars: learner.vars(), optimizer: Some(learner.optimizer().state()), state };
        checkpoint::save(&dir.join("latest"), &snapshot)?;
        let metric = match config.space {
            Space::Et => "val min-FDE",
            Space::Euclidean => crate::euclidean::recipe_of(config).map_or("val", |r| r.val_label),
        };
        let terms: Vec<String> = means.terms.iter().map(|(name, value)| format!("{name} {value:.4}")).collect();
        let line = format!(
            "loss {loss:.4} ({})  {metric} {val:.4}{}  best {best:.4} (epoch {})  {seconds:.1} s + {val_seconds:.1} s",
            match config.loss_weights.filter(|w| *w != et_loss::LossWeights::default()) {
                // The terms stay unweighted in the log, so they no longer add up to the loss.
                Some(w) => format!("weights coeff {} ade {} fde {}: {}", w.coeff, w.ade, w.fde, terms.join(", ")),
                None => terms.join(" + "),
            },
            match (config.space, config.dataset()) {
                (Space::Et, d) if config.model_scale() == 1.0 => format!(" {}", d.unit()),
                (Space::Et, d) => format!(" {} ÷ {}", d.unit(), config.model_scale()),
                (Space::Euclidean, _) => String::new(),
            },
            record.best_epoch.unwrap_or(epoch),
        );
        if bar.is_hidden() && options.progress {
            eprintln!("epoch {}/{}  {line}", epoch + 1, config.num_epochs);
        }
        bar.set_message(line);
        bar.inc(1);
    }
    steps_bar.finish_and_clear();
    bar.finish_and_clear();
    Ok(summary_of(&record, config, start_epoch, train_seconds))
}

/// Whether every trainable and frozen tensor of `vars` is finite.
fn weights_finite(vars: &VarStore) -> bool {
    vars.variables().values().all(|t| t.isfinite().all().int64_value(&[]) == 1)
}

/// Where the run of `record` stands, `train_seconds` having been spent on its epochs from
/// `start_epoch` on in this invocation.
fn summary_of(record: &RunRecord, config: &TrainConfig, start_epoch: usize, train_seconds: f64) -> TrainSummary {
    let epochs = record.epochs_done;
    let trained = epochs.saturating_sub(start_epoch);
    let stopped_early = epochs < config.num_epochs && config.stops_early(epochs, record.best_epoch);
    TrainSummary {
        epochs,
        best_val: record.best_val.unwrap_or(f64::INFINITY),
        best_epoch: record.best_epoch.unwrap_or(0),
        finished: epochs >= config.num_epochs || stopped_early,
        stopped_early,
        train_seconds_per_epoch: train_seconds / trained.max(1) as f64,
    }
}

/// One epoch of the sequenced regime: one scene per forward, in fixed order; the scene losses of
/// each group of `batch_size` scenes (and of the final, shorter group) are summed, divided by
/// `batch_size`, and give one clipped AdamW step on the config's loss weights. Returns the mean
/// scene loss and terms.
pub fn train_epoch(
    model: &EigenTrajectory,
    optimizer: &mut dyn Optimizer,
    batches: &[PreparedBatch],
    config: &TrainConfig,
    lr: f64,
    progress: &ProgressBar,
) -> Result<LossMeans> {
    let mut sums = [0.0; 4];
    let mut group: Option<Tensor> = None;
    restart(progress, batches.len());
    optimizer.zero_grad();
    let weights = config.loss_weights.unwrap_or_default();
    for (i, batch) in batches.iter().enumerate() {
        progress.inc(1);
        let loss = model.training_loss(batch, true)?.weighted(&weights);
        // The reference's NaN guard: a NaN scene loss counts as 0, i.e. adds no gradient.
        if add_et_loss(&mut sums, &loss) {
            group = Some(match group.take() {
                Some(sum) => sum + loss.total,
                None => loss.total,
            });
        }
        if (i + 1) % config.batch_size == 0 || i + 1 == batches.len() {
            // One backward through the group's summed graph: far fewer autograd passes than one per scene.
            if let Some(sum) = group.take() {
                (sum / config.batch_size as f64).backward();
            }
            if let Some(max_norm) = config.clip_grad {
                optimizer.clip_grad_norm(max_norm);
            }
            optimizer.step(lr);
            optimizer.zero_grad();
        }
    }
    Ok(LossMeans::of_et(sums, batches.len()))
}

/// One epoch of the collated regime: one forward and one clipped AdamW step per batch of whole
/// scenes, on the batch's mean pedestrian loss (with the config's loss weights and clipping). A
/// NaN batch loss adds no gradient (the
/// reference's guard replaces it by 0), and the step is still taken, as in [`train_epoch`].
/// Returns the mean batch loss and terms.
pub fn train_collated_epoch(
    model: &EigenTrajectory,
    optimizer: &mut dyn Optimizer,
    batches: &[PreparedBatch],
    config: &TrainConfig,
    lr: f64,
    progress: &ProgressBar,
) -> Result<LossMeans> {
    let mut sums = [0.0; 4];
    let weights = config.loss_weights.unwrap_or_default();
    restart(progress, batches.len());
    for batch in batches {
        progress.inc(1);
        optimizer.zero_grad();
        let loss = model.training_loss(batch, true)?.weighted(&weights);
        if add_et_loss(&mut sums, &loss) {
            loss.total.backward();
        }
        if let Some(max_norm) = config.clip_grad {
            optimizer.clip_grad_norm(max_norm);
        }
        optimizer.step(lr);
    }
    Ok(LossMeans::of_et(sums, batches.len()))
}

/// Two bars when `show` and stderr is a terminal — epochs, and the forwards of the epoch in
/// progress — hidden otherwise (the epoch loop then prints one line per epoch).
fn progress_bars(show: bool, total: usize, done: usize) -> (ProgressBar, ProgressBar) {
    if !show || !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        return (ProgressBar::hidden(), ProgressBar::hidden());
    }
    let style = |template: &str| ProgressStyle::with_template(template).expect("valid template").progress_chars("=> ");
    let bars = MultiProgress::new();
    let epochs = bars.add(ProgressBar::new(total as u64).with_position(done as u64));
    epochs.set_style(style("epoch {pos}/{len} [{bar:30}] {msg}  ETA {eta}"));
    let steps = bars.add(ProgressBar::new(0));
    steps.set_style(style("  this epoch {pos}/{len} forwards [{bar:30}] {per_sec}  ETA {eta}"));
    (epochs, steps)
}

/// Starts `progress` over for an epoch of `forwards` forwards.
pub(crate) fn restart(progress: &ProgressBar, forwards: usize) {
    progress.set_length(forwards as u64);
    progress.reset();
}

/// One test scene: where it comes from, what was observed, what happened and what was predicted.
#[derive(Debug, Clone)]
pub struct ScenePrediction {
    /// The recording the scene was cut from.
    pub file: PathBuf,
    /// Frame ids of the window: `obs_len` observed steps, then `pred_len` future steps.
    pub frames: Vec<f64>,
    /// Pedestrian ids, in the order of the arrays' pedestrian axis.
    pub ped_ids: Vec<f64>,
    /// Observed positions.
    ///
    /// # Shapes
    /// `(N, T_obs, 2)`
    pub obs: ndarray::Array3<f64>,
    /// Ground-truth future positions.
    ///
    /// # Shapes
    /// `(N, T_pred, 2)`
    pub fut: ndarray::Array3<f64>,
    /// Predicted futures.
    ///
    /// # Shapes
    /// `(S, N, T_pred, 2)`
    pub pred: ndarray::Array4<f64>,
    /// The loader's non-linear flag per pedestrian (the reference's quadratic-fit rule on the
    /// future: Table 5's "NL" pedestrians).
    pub nonlinear: Vec<bool>,
    /// What the model was given instead of `obs` when test-time noise was added
    /// ([`ObsNoise`]); `None` when it saw `obs` itself.
    ///
    /// # Shapes
    /// `(N, T_obs, 2)`
    pub noisy_obs: Option<ndarray::Array3<f64>>,
    /// The errors of the model's own test protocol, for a model that has one (the Euclidean
    /// PECNet's §3.4 ADE/FDE, which Table 2's PECNet† column reports); `pred` and [`metrics`]
    /// are the project's best-of-S either way.
    ///
    /// [`metrics`]: ScenePrediction::metrics
    pub protocol: Option<ProtocolMetrics>,
    /// The collision distance in the data's unit: the reference's 0.2 in the model's units
    /// (0.2 m on ETH/UCY; 4 px on SDD and GCS, whose models see pixels ÷ 20).
    pub collision_distance: f64,
}

impl ScenePrediction {
    /// Its test metrics per pedestrian, in the data's unit (collisions within
    /// [`collision_distance`](Self::collision_distance)).
    pub fn metrics(&self) -> Result<PedMetrics> {
        Ok(PedMetrics::of_scene(self.pred.view(), self.fut.view(), self.collision_distance)?)
    }

    /// The metrics of its non-linear pedestrians only (Table 5's NL), as the reference
    /// accumulates them: every metric is computed on the whole scene (collisions with every other
    /// pedestrian count, the joint metrics pick their sample over the whole scene), then only the
    /// flagged pedestrians are kept.
    pub fn nonlinear_metrics(&self) -> Result<PedMetrics> {
        Ok(select_pedestrians(self.metrics()?, &self.nonlinear))
    }
}

/// The pedestrians of `metrics` where `keep` is true, in order.
///
/// # Panics
/// If `keep` has not one entry per pedestrian.
pub fn select_pedestrians(metrics: PedMetrics, keep: &[bool]) -> PedMetrics {
    assert_eq!(metrics.len(), keep.len(), "one flag per pedestrian");
    let pick = |values: Vec<f64>| values.into_iter().zip(keep).filter(|(_, k)| **k).map(|(v, _)| v).collect();
    PedMetrics {
        ade: pick(metrics.ade),
        fde: pick(metrics.fde),
        tcc: pick(metrics.tcc),
        col: pick(metrics.col),
        jade: pick(metrics.jade),
        jfde: pick(metrics.jfde),
        ade_of_best_fde: pick(metrics.ade_of_best_fde),
    }
}

/// Test-time observation noise (the paper's Table 6): i.i.d. zero-mean Gaussian noise of standard
/// deviation `sigma` added, before the forward pass, to what [`NoiseTarget`] names (by default
/// every observed absolute coordinate: x and y of all `obs_len` steps). The ground truth is left
/// as it is and nothing is retrained.
///
/// The noise has a generator of its own (xoshiro256++ seeded with `seed`), independent of
/// libtorch's generator that the Euclidean baseline samples its futures from: one stream per
/// test pass, drawn scene by scene in test order and, within a scene, pedestrian by pedestrian,
/// step by step, x before y. The draws are standard normals scaled by `sigma`, so passes with the
/// same seed and different `sigma` move each coordinate in the same direction (and `sigma` = 0
/// leaves the observation exactly as it is).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObsNoise {
    /// Standard deviation, in the data's unit (metres on ETH/UCY).
    pub sigma: f64,
    /// Seed of the noise generator.
    pub seed: u64,
    /// What the noise is added to.
    pub target: NoiseTarget,
}

/// What [`ObsNoise`] perturbs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseTarget {
    /// Every observed absolute coordinate, `obs_len` draws per axis: the reference's Table 6
    /// (reference §7). A model that reads displacements sees noise of σ√2 on each, and its
    /// sampled futures start from a perturbed last position.
    #[default]
    Positions,
    /// Each of the `obs_len − 1` observed displacements, `obs_len − 1` draws per axis, with the
    /// last observed position kept: a model that reads displacements (the Euclidean originals)
    /// sees noise of σ on each, and its futures start from the true position. The earlier
    /// positions move by the accumulated draws, so the ET descriptor sees the same perturbed path.
    Displacements,
}

impl ObsNoise {
    /// The generator of one test pass.
    fn generator(&self) -> Xoshiro256PlusPlus {
        Xoshiro256PlusPlus::seed_from_u64(self.seed)
    }

    /// `obs` with the next draws of `rng` added.
    fn perturb(&self, obs: &ndarray::Array3<f64>, rng: &mut Xoshiro256PlusPlus) -> ndarray::Array3<f64> {
        let mut noisy = obs.clone();
        let (n, t, d) = obs.dim();
        for p in 0..n {
            match self.target {
                NoiseTarget::Positions => {
                    for s in 0..t {
                        for c in 0..d {
                            let z: f64 = rng.sample(StandardNormal);
                            noisy[[p, s, c]] += self.sigma * z;
                        }
                    }
                }
                NoiseTarget::Displacements => {
                    // Draw ε_s for the displacement into step s (s = 1 … t−1), then walk back from
                    // the kept last position: offset_{s−1} = offset_s − ε_s.
                    let draws: Vec<Vec<f64>> = (1..t)
                        .map(|_| (0..d).map(|_| self.sigma * rng.sample::<f64, _>(StandardNormal)).collect())
                        .collect();
                    let mut offset = vec![0.0; d];
                    for s in (1..t).rev() {
                        for c in 0..d {
                            offset[c] -= draws[s - 1][c];
                            noisy[[p, s - 1, c]] += offset[c];
                        }
                    }
                }
            }
        }
        noisy
    }
}

/// The learned model of a snapshot.
enum TrainedModel {
    Et(Box<EigenTrajectory>),
    Euclidean(Box<dyn EuclideanModel>),
}

/// A trained model loaded from a snapshot folder (`…/best` or `…/latest`).
pub struct Trained {
    /// Its configuration.
    pub config: TrainConfig,
    model: TrainedModel,
    _vars: VarStore,
}

/// Loads a snapshot, and sets the process up to test it as it was trained: one libtorch
/// intra-op thread (reductions split by thread count round differently, so a test on the
/// machine's default could miss the metrics its cell recorded) and native convolution kernels
/// (see `RunOptions::onednn`).
pub fn load_trained(dir: &Path, device: Device) -> Result<Trained> {
    tch::set_num_threads(1);
    et_backbone::runtime::set_onednn(false);
    let dir = checkpoint::existing(dir).ok_or_else(|| Error::Checkpoint {
        path: dir.join("state.json"),
        message: "no checkpoint here (expected a folder with state.json and weights.safetensors)".into(),
    })?;
    let record = read_record(&dir)?;
    let bad = |message: String| Error::Checkpoint { path: dir.join("state.json"), message };
    let mut config = record.config.clone().ok_or_else(|| bad("the run record has no config".into()))?;
    if record.backbone.is_some() {
        config.backbone = record.backbone.clone();
    }
    let config = config.validated().map_err(|e| bad(e.to_string()))?;
    let mut vars = VarStore::new(device);
    let state = if config.space == Space::Et || config.et_input() {
        let state = et_state_from_json(&record.et_state, &dir)?;
        check_state(&state, &config, &dir.join("state.json"))?;
        Some(state)
    } else {
        None
    };
    // The initial weights are overwritten below; both builders draw them under the generator
    // lock, so loading cannot disturb seeded work on other threads.
    let model = match (config.space, state) {
        (Space::Et, Some(state)) => TrainedModel::Et(Box::new(build_model(&config, state, &vars)?)),
        (_, state) => TrainedModel::Euclidean(build_euclidean(&config, &vars, state)?),
    };
    checkpoint::load_weights(&dir, &mut vars)?;
    Ok(Trained { config, model, _vars: vars })
}

impl Trained {
    /// Test metrics: one scene per forward, every metric per pedestrian. Sampling (Euclidean
    /// baseline) is seeded with the config's seed.
    pub fn test(&self, limit: Option<usize>) -> Result<PedMetrics> {
        self.test_with_sampling_seed(limit, self.config.seed)
    }

    /// [`Trained::test`] with another sampling seed, to measure how much the sampled metrics of
    /// the Euclidean baseline vary (the ET model is deterministic and ignores it).
    pub fn test_with_sampling_seed(&self, limit: Option<usize>, seed: u64) -> Result<PedMetrics> {
        let mut all = PedMetrics::default();
        for scene in self.test_predictions(limit, seed)? {
            all.extend(scene.metrics()?);
        }
        Ok(all)
    }

    /// The predictions behind [`Trained::test_with_sampling_seed`], scene by scene, with the
    /// recording, frame ids and pedestrian ids each comes from.
    pub fn test_predictions(&self, limit: Option<usize>, seed: u64) -> Result<Vec<ScenePrediction>> {
        self.predictions_on(&self.test_split(limit)?, seed, None)
    }

    /// The model's own test protocol on its own test items, for a model that has them
    /// ([`EuclideanModel::own_test_protocol`]: the Euclidean AgentFormer's §4.1 samples):
    /// best-of-S ADE/FDE per agent of each item, sampling seeded once with `seed` as
    /// [`Trained::test_with_sampling_seed`] does, `limit` keeping the first items; `None` for
    /// every other model.
    pub fn test_own_items(&self, limit: Option<usize>, seed: u64) -> Result<Option<ProtocolMetrics>> {
        let TrainedModel::Euclidean(model) = &self.model else { return Ok(None) };
        let Some(protocol) = model.own_test_protocol() else { return Ok(None) };
        let device = self._vars.device();
        let Some(items) = model.own_scenes(Split::Test, &self.config, limit, device)? else { return Ok(None) };
        let scale = self.config.model_scale();
        seeded(seed as i64, || {
            let mut own = ProtocolMetrics { protocol, ..ProtocolMetrics::default() };
            for item in &items {
                let futures = tch::no_grad(|| model.forecast(item, self.config.num_samples as i64))?.futures;
                let truth = item.fut().ok_or(Error::Model(et_model::Error::NoFutures))?;
                let truth = to_array4(&truth.unsqueeze(0)).index_axis_move(ndarray::Axis(0), 0);
                let metrics = PedMetrics::of_scene(to_array4(&futures).view(), truth.view(), COLLISION_DISTANCE)?;
                // The items are in the model's units; the protocol reports the data's.
                own.ade.extend(metrics.ade.iter().map(|v| v * scale));
                own.fde.extend(metrics.fde.iter().map(|v| v * scale));
            }
            Ok(Some(own))
        })
    }

    /// The test split of the model's dataset, `limit` keeping its first scenes (load it once to
    /// test it several times with [`Trained::predictions_on`]).
    pub fn test_split(&self, limit: Option<usize>) -> Result<SplitData> {
        load_split(&self.config, Split::Test, limit)
    }

    /// [`Trained::test_split`] with the windows of at least `min_peds` pedestrians (the
    /// reference's 2; 1 keeps every pedestrian, as the SDD works that evaluate all TrajNet test
    /// tracks do).
    pub fn test_split_with(&self, limit: Option<usize>, min_peds: usize) -> Result<SplitData> {
        load_split_with(&self.config, Split::Test, limit, min_peds)
    }

    /// [`Trained::test_predictions`] on a loaded split, under a test-time condition: with
    /// `noise`, each scene's observation is perturbed ([`ObsNoise`]) before the forward pass and
    /// the perturbed one is kept as [`ScenePrediction::noisy_obs`]; `obs` and `fut` stay the
    /// recorded ones. `sampling_seed` seeds libtorch's generator once for the whole pass, as
    /// [`Trained::test_with_sampling_seed`] does (the Euclidean baseline's draws; the ET model
    /// ignores it); the noise comes from its own generator, so a pass with the cell's sampling
    /// seed and `sigma` = 0 is the clean test exactly.
    pub fn predictions_on(
        &self,
        test: &SplitData,
        sampling_seed: u64,
        noise: Option<ObsNoise>,
    ) -> Result<Vec<ScenePrediction>> {
        // The perturbed observations, scene by scene from the noise's own generator.
        let mut rng = noise.map(|n| n.generator());
        let mut noisy: Vec<Option<ndarray::Array3<f64>>> = test
            .scenes
            .iter()
            .map(|scene| match (&noise, rng.as_mut()) {
                (Some(noise), Some(rng)) => Some(noise.perturb(&scene.obs, rng)),
                _ => None,
            })
            .collect();
        let batches = match &self.model {
            TrainedModel::Euclidean(model) => {
                model.test_batches(&test.scenes.iter().map(|s| s.obs.shape()[0]).collect::<Vec<_>>())
            }
            TrainedModel::Et(_) => (0..test.scenes.len()).map(|i| vec![i]).collect(),
        };
        seeded(sampling_seed as i64, || {
            let mut predictions = Vec::with_capacity(test.scenes.len());
            for batch in batches {
                let inputs: Vec<_> = batch
                    .iter()
                    .map(|&i| {
                        (noisy[i].as_ref().unwrap_or(&test.scenes[i].obs).view(), Some(test.scenes[i].fut.view()))
                    })
                    .collect();
                let forecasts = self.forecast_batch(&inputs)?;
                for (&i, (pred, protocol)) in batch.iter().zip(forecasts) {
                    let scene = &test.scenes[i];
                    predictions.push(ScenePrediction {
                        pred,
                        protocol,
                        file: test.files[scene.source].clone(),
                        frames: scene.frames.clone(),
                        ped_ids: scene.ped_ids.clone(),
                        obs: scene.obs.clone(),
                        fut: scene.fut.clone(),
                        nonlinear: scene.nonlinear.clone(),
                        noisy_obs: noisy[i].take(),
                        collision_distance: COLLISION_DISTANCE * self.config.model_scale(),
                    });
                }
            }
            Ok(predictions)
        })
    }

    /// S futures of each pedestrian of one scene, in world coordinates (the data's unit). The Euclidean baselines
    /// sample from libtorch's global generator (seed it with `tch::manual_seed` to repeat a draw).
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)` → `(S, N, T_pred, 2)`.
    pub fn predict(&self, obs: ndarray::ArrayView3<f64>) -> Result<ndarray::Array4<f64>> {
        Ok(self.forecast(obs, None)?.0)
    }

    /// [`predict`](Self::predict), and with the true future `fut` the errors of the model's own
    /// test protocol, where it has one (the same samples: PECNet's destinations serve both).
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)` → `(S, N, T_pred, 2)`.
    fn forecast(
        &self,
        obs: ndarray::ArrayView3<f64>,
        fut: Option<ndarray::ArrayView3<f64>>,
    ) -> Result<(ndarray::Array4<f64>, Option<ProtocolMetrics>)> {
        Ok(self.forecast_batch(&[(obs, fut)])?.remove(0))
    }

    /// [`forecast`](Self::forecast) for the scenes of one test batch
    /// ([`EuclideanModel::test_batches`]), one result per scene; the ET model takes each alone.
    ///
    /// # Shapes
    /// each `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)` → `(S, N, T_pred, 2)`.
    #[allow(clippy::type_complexity)]
    fn forecast_batch(
        &self,
        inputs: &[(ndarray::ArrayView3<f64>, Option<ndarray::ArrayView3<f64>>)],
    ) -> Result<Vec<(ndarray::Array4<f64>, Option<ProtocolMetrics>)>> {
        let scale = self.config.model_scale();
        let scaled: Vec<_> =
            inputs.iter().map(|(obs, fut)| (obs.mapv(|v| v / scale), fut.map(|f| f.mapv(|v| v / scale)))).collect();
        let forecasts: Vec<(Tensor, Option<ProtocolMetrics>)> = match &self.model {
            TrainedModel::Et(model) => scaled
                .iter()
                .map(|(obs, _)| {
                    let batch = model.prepare(obs.view(), None, vec![obs.shape()[0] as i64])?;
                    Ok((tch::no_grad(|| model.forward(&batch, false))?.futures, None))
                })
                .collect::<Result<_>>()?,
            TrainedModel::Euclidean(model) => {
                let scenes = scaled
                    .iter()
                    .map(|(obs, fut)| {
                        EuclideanScene::of_positions(
                            obs.view(),
                            fut.as_ref().map(|f| f.view()),
                            model.as_ref(),
                            self._vars.device(),
                        )
                    })
                    .collect::<Result<Vec<_>>>()?;
                let scenes: Vec<&EuclideanScene> = scenes.iter().collect();
                let forecasts = tch::no_grad(|| model.forecast_batch(&scenes, self.config.num_samples as i64))?;
                forecasts.into_iter().map(|f| (f.futures, f.protocol)).collect()
            }
        };
        forecasts
            .into_iter()
            .zip(&scaled)
            .map(|((futures, protocol), (obs, _))| {
                let futures = to_array4(&futures.to_kind(Kind::Float)) * scale;
                let protocol = protocol.map(|p| ProtocolMetrics {
                    ade: p.ade.iter().map(|v| v * scale).collect(),
                    fde: p.fde.iter().map(|v| v * scale).collect(),
                    ..p
                });
                if futures.iter().any(|v| !v.is_finite()) {
                    let largest = obs.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                    return Err(Error::Config(format!(
                        "the prediction is not finite: {}",
                        if !largest.is_finite() || largest > f64::from(f32::MAX) / 1e6 {
                            format!(
                                "an observed coordinate ({largest:e}) is outside what the float32 model can represent"
                            )
                        } else {
                            "the checkpoint's weights are not finite (a diverged or corrupt model)".to_string()
                        }
                    )));
                }
                Ok((futures, protocol))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use std::cell::Cell;

    use super::*;
    use crate::optim::Sgd;

    /// A learner whose validation metrics are scripted, one per epoch, and whose one weight
    /// becomes NaN in the epoch `poison_at`.
    struct Scripted {
        vals: Vec<f64>,
        poison_at: Option<usize>,
        epoch: Cell<usize>,
        vars: VarStore,
        optimizer: Sgd,
    }

    impl Scripted {
        fn new(vals: &[f64], poison_at: Option<usize>) -> Self {
            let vars = VarStore::new(Device::Cpu);
            let _ = vars.root().zeros("w", &[2]);
            let optimizer = Sgd::new(vars.variables().into_iter().collect());
            Self { vals: vals.to_vec(), poison_at, epoch: Cell::new(0), vars, optimizer }
        }
    }

    impl Learner for Scripted {
        fn train_epoch(&mut self, epoch: usize, _lr: f64, _steps: &ProgressBar) -> Result<EpochLoss> {
            self.epoch.set(epoch);
            if self.poison_at == Some(epoch) {
                let _ = self.vars.variables()["w"].detach().fill_(f64::NAN);
            }
            Ok(EpochLoss { means: LossMeans { total: 1.0, terms: BTreeMap::new() }, steps: 1 })
        }
        fn validate(&self) -> Result<f64> {
            Ok(self.vals[self.epoch.get()])
        }
        fn vars(&self) -> &VarStore {
            &self.vars
        }
        fn optimizer(&self) -> &dyn Optimizer {
            &self.optimizer
        }
        fn extra_state(&self) -> Value {
            Value::Null
        }
    }

    fn run(learner: &mut Scripted, dir: &Path) -> Result<TrainSummary> {
        let config = TrainConfig { num_epochs: learner.vals.len(), ..TrainConfig::default() };
        run_epochs(learner, &config, dir, RunRecord::fresh(0.0, "nll"), &RunOptions::default())
    }

    #[test]
    fn a_non_finite_validation_metric_is_never_selected_and_training_goes_on() {
        let dir = tempfile::tempdir().expect("temp dir");
        let summary = run(&mut Scripted::new(&[3.0, 2.0, f64::NAN, f64::INFINITY, 1.5], None), dir.path())
            .expect("finite weights train on");
        assert_eq!((summary.epochs, summary.best_epoch, summary.best_val), (5, 4, 1.5));
        let record = read_record(&dir.path().join("latest")).expect("the record reads back");
        let vals: Vec<f64> = record.history.iter().map(|e| e.val).collect();
        assert_eq!(&vals[..2], &[3.0, 2.0]);
        assert!(vals[2].is_nan() && vals[3].is_nan() && vals[4] == 1.5, "{vals:?}");
        assert_eq!(read_record(&dir.path().join("best")).expect("best").best_epoch, Some(4));
    }

    #[test]
    fn non_finite_weights_stop_the_run_and_keep_the_last_good_snapshot() {
        let dir = tempfile::tempdir().expect("temp dir");
        let error = run(&mut Scripted::new(&[3.0, 2.0, f64::NAN, 1.0], Some(2)), dir.path()).expect_err("diverged");
        assert!(matches!(error, Error::Diverged { epoch: 2, .. }), "{error}");
        assert!(error.to_string().contains("the weights are not finite"), "{error}");
        let record = read_record(&dir.path().join("latest")).expect("the last good snapshot");
        assert_eq!((record.epochs_done, record.best_epoch), (2, Some(1)));
    }
}
