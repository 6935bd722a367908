//! `eigentraj train`, `test` and `predict`.

use std::path::PathBuf;

use std::collections::{BTreeMap, BTreeSet};

use anyhow::{Context, Result, bail};
use et_data::{SequenceConfig, TIME_STEP_S, cut_sequences, read_rows};
use et_metrics::PedMetrics;
use et_train::{ProtocolMetrics, RunOptions, ScenePrediction, TrainConfig, load_trained, train};
use serde_json::json;

use crate::export::{SceneRecord, integer_id, write_metrics, write_predictions};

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
    /// Run CPU convolutions through oneDNN (libtorch's default); without it, libtorch's native
    /// kernels, 1.4–2.6× faster for SGCN, Implicit and LB-EBM here (equal to float rounding).
    #[arg(long)]
    onednn: bool,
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
    /// Also write the metrics per pedestrian, with scene and pedestrian ids, and their means:
    /// .json (as `evaluate` writes), .csv or .npz.
    #[arg(long, visible_alias = "json")]
    metrics: Option<PathBuf>,
    /// Also write every test scene's predictions: .json in `evaluate`'s input schema (with the
    /// recording, frame ids and pedestrian ids), .csv (one row per point) or .npz.
    #[arg(long)]
    save_predictions: Option<PathBuf>,
    /// Seed of the Euclidean baseline's sampling (default: the training seed).
    #[arg(long)]
    sampling_seed: Option<u64>,
    #[command(flatten)]
    device: DeviceArg,
}

/// What `predict` writes, shown by `eigentraj predict --help`.
const PREDICT_SCHEMA: &str = "\
Input: a text file with 4 whitespace-separated columns per row, `frame ped x y` (the ETH/UCY
format; integer frame and pedestrian ids; x, y in the unit the checkpoint was trained in). The
last `obs_len` (8) frames of the file that hold at least one pedestrian present in all of them
are the observation; consecutive frames of the file are consecutive 0.4 s steps.
A warning on stderr names every pedestrian left out (not present in all observed frames), every
frame after the observation, and every gap between observed frames.
Output (JSON):
  {
    \"unit\": \"m\",               coordinates' unit (the training data's)
    \"time_step_s\": 0.4,          seconds between steps
    \"frame_step\": 10,            frame ids per step (the file's most common spacing)
    \"obs_frames\": [T_obs],       frame ids of the observed steps
    \"future_frames\": [T],        frame ids of the predicted steps (extrapolated by frame_step)
    \"peds\": [N],                 pedestrian ids, in the arrays' order
    \"obs\": [N][T_obs][2],        observed positions
    \"pred\": [S][N][T][2]         S futures of each pedestrian
  }";

/// Options of `predict`.
#[derive(clap::Args)]
#[command(after_long_help = PREDICT_SCHEMA)]
pub struct PredictArgs {
    /// Snapshot folder (`<run>/best`).
    #[arg(long)]
    checkpoint: PathBuf,
    /// A scene in the 4-column `frame ped x y` format (see `--help`).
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
        onednn: args.onednn,
    };
    let summary = train(&config, &args.dir, &options)?;
    let metric = match config.space {
        et_train::Space::Et => "validation min-FDE (m)",
        et_train::Space::Euclidean => et_train::euclidean_recipe(&config.baseline)?.val_label,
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
    let seed = args.sampling_seed.unwrap_or(trained.config.seed);
    let mut metrics = PedMetrics::default();
    let mut protocol: Option<ProtocolMetrics> = None;
    let mut scenes = Vec::new();
    for mut scene in trained.test_predictions(None, seed)? {
        metrics.extend(scene.metrics()?);
        if let Some(own) = scene.protocol.take() {
            protocol.get_or_insert_with(ProtocolMetrics::default).extend(own);
        }
        scenes.push(scene_record(scene)?);
    }
    let unit = trained.config.dataset().unit();
    let m = metrics.mean();
    println!(
        "ADE {:.4} {unit}  FDE {:.4} {unit}  TCC {:.4}  COL {:.3} %  ({} pedestrians, best of {})",
        m.ade,
        m.fde,
        m.tcc,
        m.col,
        metrics.len(),
        trained.config.num_samples
    );
    if let Some(protocol) = &protocol {
        // Table 2's PECNet† numbers follow the original protocol, not the best-of-S line above.
        let (ade, fde) = protocol.mean();
        println!("ADE {ade:.4} {unit}  FDE {fde:.4} {unit}  ({})", protocol.protocol);
    }
    if let Some(out) = &args.metrics {
        write_metrics(out, &metrics, &scenes)?;
    }
    if let Some(out) = &args.save_predictions {
        write_predictions(out, &scenes, unit, TIME_STEP_S)?;
    }
    Ok(())
}

/// A test scene as the exporters take it, with integer ids.
fn scene_record(scene: ScenePrediction) -> Result<SceneRecord> {
    let file = scene.file.display().to_string();
    let ids = |values: &[f64], what: &str| -> Result<Vec<i64>> {
        values.iter().map(|&v| integer_id(v, what)).collect::<Result<_>>().with_context(|| file.clone())
    };
    Ok(SceneRecord {
        frames: Some(ids(&scene.frames, "frame")?),
        peds: Some(ids(&scene.ped_ids, "pedestrian")?),
        file: scene.file.file_name().map(|f| f.to_string_lossy().into_owned()),
        obs: Some(scene.obs),
        gt: scene.fut,
        pred: scene.pred,
    })
}

/// Runs `predict`: every pedestrian present in all observed steps of the file's last window.
pub fn run_predict(args: &PredictArgs) -> Result<()> {
    let trained = load_trained(&args.checkpoint, args.device.get()?)?;
    let (obs_len, pred_len) = (trained.config.obs_len, trained.config.pred_len);
    let input = args.input.display();
    let rows = read_rows(&args.input)?;
    for row in &rows {
        integer_id(row.frame, "frame").with_context(|| format!("{input}:{}", row.line))?;
        integer_id(row.ped, "pedestrian").with_context(|| format!("{input}:{}", row.line))?;
    }
    // The last `obs_len` frames of the file with someone present in all of them.
    let sequence = SequenceConfig { obs_len, pred_len: 0, min_peds: 1, ..SequenceConfig::default() };
    let windows = cut_sequences(&rows, &args.input, 0, &sequence)?;
    let Some(last) = windows.last() else {
        bail!("{input}: no pedestrian is present in {obs_len} consecutive frames");
    };
    let mut frames: Vec<f64> = rows.iter().map(|r| r.frame).collect();
    frames.sort_by(f64::total_cmp);
    frames.dedup();
    let frame_step = most_common_step(&frames);
    let (first_obs, last_obs) = (last.frames[0], last.frames[obs_len - 1]);
    let observed = format!("frames {first_obs}–{last_obs}");
    let later: Vec<f64> = frames.iter().copied().filter(|&f| f > last_obs).collect();
    if let (Some(from), Some(to)) = (later.first(), later.last()) {
        warn(&format!(
            "{input}: the last {} frames ({from}–{to}) are not used: nobody is present in {obs_len} consecutive frames there; observing {observed}",
            later.len()
        ));
    }
    for pair in last.frames.windows(2) {
        if pair[1] - pair[0] != frame_step {
            warn(&format!(
                "{input}: frames {} → {} are {} apart, not {frame_step}: taken as one 0.4 s step, as the reference does",
                pair[0],
                pair[1],
                pair[1] - pair[0]
            ));
        }
    }
    let in_window = |f: f64| f >= first_obs && f <= last_obs;
    let mut partial: BTreeMap<i64, usize> = BTreeMap::new();
    let mut everyone: BTreeSet<i64> = BTreeSet::new();
    for row in &rows {
        let ped = row.ped as i64;
        everyone.insert(ped);
        if in_window(row.frame) && !last.ped_ids.contains(&row.ped) {
            *partial.entry(ped).or_default() += 1;
        }
    }
    for (ped, count) in &partial {
        warn(&format!(
            "{input}: pedestrian {ped} is in {count} of the {obs_len} observed frames ({observed}): not predicted"
        ));
    }
    let absent: Vec<String> = everyone
        .iter()
        .filter(|p| !partial.contains_key(p) && !last.ped_ids.contains(&(**p as f64)))
        .map(i64::to_string)
        .collect();
    if !absent.is_empty() {
        warn(&format!(
            "{input}: {} pedestrians are not in the observed {observed} and are not predicted: {}",
            absent.len(),
            absent.join(", ")
        ));
    }
    let futures = trained.predict(last.obs.view())?;
    let value = json!({
        "unit": trained.config.dataset().unit(),
        "time_step_s": TIME_STEP_S,
        "frame_step": frame_step as i64,
        "obs_frames": last.frames.iter().map(|&f| f as i64).collect::<Vec<_>>(),
        "future_frames": (1..=pred_len).map(|t| (last_obs + frame_step * t as f64) as i64).collect::<Vec<_>>(),
        "peds": last.ped_ids.iter().map(|&p| p as i64).collect::<Vec<_>>(),
        "obs": last.obs.outer_iter().map(|p| p.outer_iter().map(|q| q.to_vec()).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "pred": futures.outer_iter().map(|s| s.outer_iter().map(|p| p.outer_iter().map(|q| q.to_vec()).collect::<Vec<_>>()).collect::<Vec<_>>()).collect::<Vec<_>>(),
    });
    let text = serde_json::to_string_pretty(&value)?;
    match &args.json {
        Some(out) => Ok(et_fs::write_file_atomic(out, text.as_bytes())?),
        None => print_stdout(&text),
    }
}

/// The most common difference between consecutive frame ids (1 when there is none).
fn most_common_step(frames: &[f64]) -> f64 {
    let mut counts: BTreeMap<u64, usize> = BTreeMap::new();
    for pair in frames.windows(2) {
        *counts.entry((pair[1] - pair[0]).to_bits()).or_default() += 1;
    }
    counts
        .into_iter()
        .max_by_key(|&(step, count)| (count, std::cmp::Reverse(step)))
        .map_or(1.0, |(s, _)| f64::from_bits(s))
}

fn warn(message: &str) {
    eprintln!("warning: {message}");
}

/// Prints `text` on stdout; a reader that stops early (`| head`) is not an error.
pub fn print_stdout(text: &str) -> Result<()> {
    use std::io::Write;
    match writeln!(std::io::stdout().lock(), "{text}") {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => Ok(other.context("cannot write to stdout")?),
    }
}
