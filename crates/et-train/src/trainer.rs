//! The sequenced trainer of the reference (§4.2) for ET-space models, with resumable checkpoints,
//! and the test pass.

use std::path::{Path, PathBuf};
use std::time::Instant;

use et_anchors::AnchorParams;
use et_data::{Scene, SequenceConfig, Split, SplitData};
use et_metrics::{COLLISION_DISTANCE, PedMetrics};
use et_model::{EigenTrajectory, EtState, PreparedBatch, to_array4};
use et_stgcnn::EtStgcnn;
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::{Value, json};
use tch::nn::VarStore;
use tch::{Device, Kind};

use crate::checkpoint::{self, Snapshot, et_state_from_json, et_state_json};
use crate::config::{Space, TrainConfig};
use crate::error::{Error, Result};
use crate::optim::AdamW;

/// Options that do not change what is learned.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Use only the first scenes of train and val (quick checks).
    pub scene_limit: Option<usize>,
    /// Stop after this many epochs in this invocation (the run stays resumable).
    pub stop_after: Option<usize>,
    /// Show a progress bar.
    pub progress: bool,
}

/// How a training run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSummary {
    /// Epochs completed in total (over all invocations).
    pub epochs: usize,
    /// Best validation min-FDE and its epoch.
    pub best_val_fde: f64,
    /// Epoch of the best checkpoint.
    pub best_epoch: usize,
    /// Whether all `num_epochs` are done.
    pub finished: bool,
    /// Seconds of training per epoch in this invocation (mean), without validation.
    pub train_seconds_per_epoch: f64,
}

/// Loads a split under a config.
pub fn load_split(config: &TrainConfig, split: Split, limit: Option<usize>) -> Result<SplitData> {
    let root = config.data_dir.as_ref().map(PathBuf::from).unwrap_or_else(et_data::default_data_root);
    let sequence = SequenceConfig { obs_len: config.obs_len, pred_len: config.pred_len, ..SequenceConfig::default() };
    let mut data = config.dataset().load(&root, split, &sequence)?;
    if let Some(limit) = limit {
        data.scenes.truncate(limit);
    }
    Ok(data)
}

/// The model a config describes, with its weights in `vars`.
pub fn build_model(config: &TrainConfig, state: EtState, vars: &VarStore) -> EigenTrajectory {
    let backbone = EtStgcnn::new(&vars.root(), config.k as i64, config.num_samples as i64);
    EigenTrajectory { state, backbone: Box::new(backbone) }
}

/// One prepared batch per scene (the sequenced regime).
pub fn prepare_scenes(model: &EigenTrajectory, scenes: &[Scene], with_future: bool) -> Result<Vec<PreparedBatch>> {
    scenes
        .iter()
        .map(|s| Ok(model.prepare(s.obs.view(), with_future.then(|| s.fut.view()), vec![s.num_peds() as i64])?))
        .collect()
}

/// Mean per-pedestrian min-over-S FDE of prepared batches (the reference's validation metric).
fn validate(model: &EigenTrajectory, batches: &[PreparedBatch]) -> f64 {
    tch::no_grad(|| {
        let (mut sum, mut n) = (0.0, 0i64);
        for batch in batches {
            let out = model.forward(batch, false);
            let loss = model.loss(batch, &out).expect("validation batches have futures");
            sum += loss.fde.double_value(&[]) * batch.num_peds() as f64;
            n += batch.num_peds();
        }
        sum / n.max(1) as f64
    })
}

/// Trains (or resumes) an ET-space model in `dir`: `dir/latest` is the resumable snapshot after
/// every epoch, `dir/best` the weights with the strictly lowest validation min-FDE.
pub fn train(config: &TrainConfig, dir: &Path, options: &RunOptions) -> Result<TrainSummary> {
    if config.space != Space::Et {
        return Err(Error::Config("this trainer runs ET-space models; see `train_euclidean`".into()));
    }
    tch::manual_seed(config.seed as i64);
    tch::set_num_threads(1);
    let train_data = load_split(config, Split::Train, options.scene_limit)?;
    let val_data = load_split(config, Split::Val, options.scene_limit)?;
    let latest = dir.join("latest");
    let resumed = checkpoint::existing(&latest);

    let mut vars = VarStore::new(Device::Cpu);
    let (state, mut record) = match &resumed {
        Some(snapshot) => {
            let record = checkpoint::read_state(snapshot)?;
            (et_state_from_json(&record["et_state"], snapshot)?, record)
        }
        None => {
            let started = Instant::now();
            let (obs, fut) = et_data::stack_splits(&[&train_data, &val_data]);
            let anchors = AnchorParams::new(config.num_samples).seed(config.seed);
            let state = EtState::fit(obs.view(), fut.view(), config.k, config.static_dist(), &anchors)?;
            let record = json!({"epochs_done": 0, "best_val_fde": null, "best_epoch": null, "history": [],
                "init_seconds": started.elapsed().as_secs_f64()});
            (state, record)
        }
    };
    let model = build_model(config, state, &vars);
    let mut optimizer = AdamW::new(vars.variables().into_iter().collect(), config.weight_decay);
    if let Some(snapshot) = &resumed {
        checkpoint::load_weights(snapshot, &mut vars)?;
        let missing = optimizer.load_state(&checkpoint::load_optimizer(snapshot)?);
        if !missing.is_empty() {
            return Err(Error::Checkpoint {
                path: snapshot.clone(),
                message: format!("optimizer state lacks {missing:?}"),
            });
        }
    }
    let train_batches = prepare_scenes(&model, &train_data.scenes, true)?;
    let val_batches = prepare_scenes(&model, &val_data.scenes, true)?;

    let start_epoch = record["epochs_done"].as_u64().unwrap_or(0) as usize;
    let mut best = record["best_val_fde"].as_f64().unwrap_or(f64::INFINITY);
    let last_epoch = options.stop_after.map_or(config.num_epochs, |n| config.num_epochs.min(start_epoch + n));
    let bar = progress_bar(options.progress, config.num_epochs, start_epoch);
    let mut train_seconds = 0.0;
    for epoch in start_epoch..last_epoch {
        let started = Instant::now();
        let lr = config.lr_at(epoch);
        let loss = train_epoch(&model, &mut optimizer, &train_batches, config, lr);
        let seconds = started.elapsed().as_secs_f64();
        train_seconds += seconds;
        let val_started = Instant::now();
        let val_fde = validate(&model, &val_batches);
        let val_seconds = val_started.elapsed().as_secs_f64();
        let improved = val_fde < best;
        if improved {
            best = val_fde;
            record["best_val_fde"] = json!(val_fde);
            record["best_epoch"] = json!(epoch);
        }
        record["epochs_done"] = json!(epoch + 1);
        record["history"].as_array_mut().expect("history is a list").push(json!({
            "epoch": epoch, "lr": lr, "train_loss": loss, "val_fde": val_fde, "train_seconds": seconds, "val_seconds": val_seconds,
        }));
        record["config"] = serde_json::to_value(config).expect("config serialises");
        record["et_state"] = et_state_json(&model.state);
        if improved {
            checkpoint::save(&dir.join("best"), &Snapshot { vars: &vars, optimizer: None, state: record.clone() })?;
        }
        checkpoint::save(
            &latest,
            &Snapshot { vars: &vars, optimizer: Some(optimizer.state()), state: record.clone() },
        )?;
        bar.set_message(format!("loss {loss:.4}  val FDE {val_fde:.4}  best {best:.4}"));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let epochs = record["epochs_done"].as_u64().unwrap_or(0) as usize;
    Ok(TrainSummary {
        epochs,
        best_val_fde: best,
        best_epoch: record["best_epoch"].as_u64().unwrap_or(0) as usize,
        finished: epochs >= config.num_epochs,
        train_seconds_per_epoch: train_seconds / (last_epoch.saturating_sub(start_epoch)).max(1) as f64,
    })
}

/// One epoch of the sequenced regime: one scene per forward, in fixed order; the scene losses of
/// each group of `batch_size` scenes (and of the final, shorter group) are summed, divided by
/// `batch_size`, and give one clipped AdamW step. Returns the mean scene loss.
pub fn train_epoch(
    model: &EigenTrajectory,
    optimizer: &mut AdamW,
    batches: &[PreparedBatch],
    config: &TrainConfig,
    lr: f64,
) -> f64 {
    let mut total = 0.0;
    optimizer.zero_grad();
    for (i, batch) in batches.iter().enumerate() {
        let out = model.forward(batch, true);
        let loss = model.loss(batch, &out).expect("training batches have futures").total;
        total += loss.double_value(&[]);
        // Backpropagating each scene's share accumulates the same gradient as the sum, without
        // keeping 128 graphs alive.
        (loss / config.batch_size as f64).backward();
        if (i + 1) % config.batch_size == 0 || i + 1 == batches.len() {
            if let Some(max_norm) = config.clip_grad {
                optimizer.clip_grad_norm(max_norm);
            }
            optimizer.step(lr);
            optimizer.zero_grad();
        }
    }
    total / batches.len().max(1) as f64
}

fn progress_bar(show: bool, total: usize, done: usize) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total as u64).with_position(done as u64);
    bar.set_style(
        ProgressStyle::with_template("epoch {pos}/{len} [{bar:30}] {msg}  ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar
}

/// A trained model loaded from a snapshot folder (`…/best` or `…/latest`).
pub struct Trained {
    /// Its configuration.
    pub config: TrainConfig,
    /// The model.
    pub model: EigenTrajectory,
    _vars: VarStore,
}

/// Loads a snapshot.
pub fn load_trained(dir: &Path) -> Result<Trained> {
    let dir = checkpoint::existing(dir).ok_or_else(|| Error::Checkpoint {
        path: dir.join("state.json"),
        message: "no checkpoint here (expected a folder with state.json and weights.safetensors)".into(),
    })?;
    let record = checkpoint::read_state(&dir)?;
    let config: TrainConfig = serde_json::from_value(record["config"].clone())
        .map_err(|e| Error::Checkpoint { path: dir.join("state.json"), message: format!("config: {e}") })?;
    let state = et_state_from_json(&record["et_state"], &dir)?;
    let mut vars = VarStore::new(Device::Cpu);
    let model = build_model(&config, state, &vars);
    checkpoint::load_weights(&dir, &mut vars)?;
    Ok(Trained { config, model, _vars: vars })
}

impl Trained {
    /// Test metrics: one scene per forward, every metric per pedestrian.
    pub fn test(&self, limit: Option<usize>) -> Result<PedMetrics> {
        let test = load_split(&self.config, Split::Test, limit)?;
        let mut all = PedMetrics::default();
        for scene in &test.scenes {
            let futures = self.predict(scene.obs.view())?;
            all.extend(PedMetrics::of_scene(futures.view(), scene.fut.view(), COLLISION_DISTANCE)?);
        }
        Ok(all)
    }

    /// S futures of each pedestrian of one scene, in world coordinates.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)` → `(S, N, T_pred, 2)`.
    pub fn predict(&self, obs: ndarray::ArrayView3<f64>) -> Result<ndarray::Array4<f64>> {
        let batch = self.model.prepare(obs, None, vec![obs.shape()[0] as i64])?;
        let futures = tch::no_grad(|| self.model.forward(&batch, false).futures.to_kind(Kind::Float));
        Ok(to_array4(&futures))
    }
}

/// The metrics of a run as JSON, in `evaluate`'s shape.
pub fn metrics_json(metrics: &PedMetrics) -> Value {
    let m = metrics.mean();
    json!({
        "per_ped": {"ade": metrics.ade, "fde": metrics.fde, "tcc": metrics.tcc, "col": metrics.col},
        "mean": {"ade": m.ade, "fde": m.fde, "tcc": m.tcc, "col": m.col, "jade": m.jade, "jfde": m.jfde, "ade_of_best_fde": m.ade_of_best_fde},
        "pedestrians": metrics.len(),
    })
}
