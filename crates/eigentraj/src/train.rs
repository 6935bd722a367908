//! `eigentraj train`, `test` and `predict`.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use et_data::{SequenceConfig, cut_sequences, read_rows};
use et_train::{RunOptions, TrainConfig, load_trained, metrics_json, train};
use serde_json::json;

/// Options of `train`.
#[derive(clap::Args)]
pub struct TrainArgs {
    /// JSON config with the official keys (unknown keys are an error; missing ones take defaults).
    #[arg(long)]
    config: PathBuf,
    /// Run folder (checkpoints `latest/` and `best/`); rerunning resumes it.
    #[arg(long, default_value = "runs/train")]
    dir: PathBuf,
    /// Stop after this many epochs in this invocation (rerun to continue).
    #[arg(long)]
    stop_after: Option<usize>,
    /// Use only the first N scenes of train and val (quick checks).
    #[arg(long)]
    scene_limit: Option<usize>,
    /// Also keep every epoch's weights under `<dir>/epochs/NNN` (analysis only; selection is
    /// unchanged).
    #[arg(long)]
    keep_epochs: bool,
    /// Folder of fitted ET states reused by every run on the same split (refitted when stale or
    /// corrupt).
    #[arg(long, default_value = "runs/cache/et-state")]
    state_cache: PathBuf,
    /// Always fit the ET state afresh, neither reading nor writing the cache.
    #[arg(long)]
    no_state_cache: bool,
    #[command(flatten)]
    device: DeviceArg,
}

/// Where the model runs.
#[derive(clap::Args)]
pub struct DeviceArg {
    /// cpu, or cuda where a CUDA libtorch and a GPU exist.
    #[arg(long, default_value = "cpu")]
    device: String,
}

impl DeviceArg {
    fn get(&self) -> Result<tch::Device> {
        Ok(et_train::device(&self.device)?)
    }
}

/// Options of `test`.
#[derive(clap::Args)]
pub struct TestArgs {
    /// Snapshot folder (`<run>/best`).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Also write the metrics (same JSON as `evaluate`).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Seed of the Euclidean baseline's sampling (default: the training seed).
    #[arg(long)]
    sampling_seed: Option<u64>,
    #[command(flatten)]
    device: DeviceArg,
}

/// Options of `predict`.
#[derive(clap::Args)]
pub struct PredictArgs {
    /// Snapshot folder (`<run>/best`).
    #[arg(long)]
    checkpoint: PathBuf,
    /// A scene in the 4-column `frame ped x y` format.
    #[arg(long)]
    input: PathBuf,
    /// Write the futures as JSON here (default: stdout).
    #[arg(long)]
    json: Option<PathBuf>,
    #[command(flatten)]
    device: DeviceArg,
}

/// Runs `train`.
pub fn run_train(args: &TrainArgs) -> Result<()> {
    let text =
        std::fs::read_to_string(&args.config).with_context(|| format!("{}: cannot read", args.config.display()))?;
    let config = TrainConfig::from_json(&text, &args.config.display().to_string())?;
    eprintln!("config (defaults filled in):\n{}", serde_json::to_string_pretty(&config)?);
    let options = RunOptions {
        scene_limit: args.scene_limit,
        stop_after: args.stop_after,
        progress: true,
        keep_epochs: args.keep_epochs,
        device: args.device.get()?,
        provenance: json!({
            "command": std::env::args().collect::<Vec<_>>().join(" "),
            "eigentraj": env!("CARGO_PKG_VERSION"),
            "date_unix_s": std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs()),
        }),
        state_cache: (!args.no_state_cache).then(|| args.state_cache.clone()),
    };
    let summary = train(&config, &args.dir, &options)?;
    let metric = match config.space {
        et_train::Space::Et => "validation min-FDE (m)",
        et_train::Space::Euclidean => "validation NLL",
    };
    println!(
        "epochs {}{}  best {metric} {:.4} (epoch {})  {:.2} s per training epoch",
        summary.epochs,
        if summary.stopped_early {
            " (stopped early)"
        } else if summary.finished {
            " (finished)"
        } else {
            " (resumable)"
        },
        summary.best_val,
        summary.best_epoch,
        summary.train_seconds_per_epoch
    );
    Ok(())
}

/// Runs `test`.
pub fn run_test(args: &TestArgs) -> Result<()> {
    let trained = load_trained(&args.checkpoint, args.device.get()?)?;
    let metrics = trained.test_with_sampling_seed(None, args.sampling_seed.unwrap_or(trained.config.seed))?;
    let m = metrics.mean();
    println!(
        "ADE {:.4}  FDE {:.4}  TCC {:.4}  COL {:.3} %  ({} pedestrians)",
        m.ade,
        m.fde,
        m.tcc,
        m.col,
        metrics.len()
    );
    if let Some(out) = &args.json {
        et_train::write_file_atomic(out, serde_json::to_string_pretty(&metrics_json(&metrics))?.as_bytes())?;
    }
    Ok(())
}

/// Runs `predict`: every pedestrian present in all observed steps of the last window.
pub fn run_predict(args: &PredictArgs) -> Result<()> {
    let trained = load_trained(&args.checkpoint, args.device.get()?)?;
    let obs_len = trained.config.obs_len;
    let rows = read_rows(&args.input)?;
    // The last `obs_len` frames of the file, with everyone present in all of them.
    let sequence = SequenceConfig { obs_len, pred_len: 0, min_peds: 1, ..SequenceConfig::default() };
    let windows = cut_sequences(&rows, &args.input, 0, &sequence)?;
    let Some(last) = windows.last() else {
        bail!("{}: no pedestrian is present in {obs_len} consecutive frames", args.input.display());
    };
    let futures = trained.predict(last.obs.view())?;
    let value = json!({
        "start_frame": last.start_frame,
        "peds": last.ped_ids,
        "obs": last.obs.outer_iter().map(|p| p.outer_iter().map(|q| q.to_vec()).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "pred": futures.outer_iter().map(|s| s.outer_iter().map(|p| p.outer_iter().map(|q| q.to_vec()).collect::<Vec<_>>()).collect::<Vec<_>>()).collect::<Vec<_>>(),
    });
    let text = serde_json::to_string_pretty(&value)?;
    match &args.json {
        Some(out) => Ok(et_train::write_file_atomic(out, text.as_bytes())?),
        None => {
            println!("{text}");
            Ok(())
        }
    }
}
