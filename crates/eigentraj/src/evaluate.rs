//! `eigentraj evaluate`: our metrics on anyone's predictions.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use et_metrics::{COLLISION_DISTANCE, PedMetrics};
use ndarray::{Array3, Array4};
use serde::Deserialize;

use crate::export::{SceneRecord, write_metrics};

/// The input schema, shown by `eigentraj evaluate --help`.
const SCHEMA: &str = "\
Input schema (JSON; `eigentraj test --save-predictions FILE.json` writes it):
  {
    \"unit\": \"m\",            optional: the coordinates' unit, echoed in the output
    \"time_step_s\": 0.4,       optional: seconds between steps
    \"scenes\": [{
      \"gt\":   [N][T][2],      ground-truth futures of the N pedestrians
      \"pred\": [S][N][T][2],   S predicted futures of each (best-of-S metrics)
      \"obs\":  [N][T_obs][2],  optional: observed paths (shape-checked)
      \"file\": \"name.txt\",    optional: the recording
      \"frames\": [T_obs + T],  optional: integer frame ids (observed, then future steps)
      \"peds\": [N]             optional: integer pedestrian ids
    }]
  }
Unknown keys are an error. Metrics: ADE/FDE (best of S), TCC, collision rate within
--collision-distance, joint ADE/FDE and the ADE of the best-FDE sample.
Outputs (--metrics): .json (per pedestrian with scene and ped ids, and means), .csv (one row
per pedestrian) or .npz (one array per column).";

/// Options of `evaluate`.
#[derive(clap::Args)]
#[command(after_long_help = SCHEMA)]
pub struct Args {
    /// Predictions file (JSON; the schema is in `eigentraj evaluate --help`).
    #[arg(long)]
    predictions: PathBuf,
    /// Also write the per-pedestrian values and means here (.json, .csv or .npz).
    #[arg(long, visible_alias = "json")]
    metrics: Option<PathBuf>,
    /// Collision distance in the data's units (the reference's 0.2 m).
    #[arg(long, default_value_t = COLLISION_DISTANCE)]
    collision_distance: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Input {
    #[serde(default)]
    unit: Option<String>,
    #[serde(default)]
    time_step_s: Option<f64>,
    scenes: Vec<SceneInput>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneInput {
    #[serde(default)]
    obs: Option<Vec<Vec<Vec<f64>>>>,
    gt: Vec<Vec<Vec<f64>>>,
    pred: Vec<Vec<Vec<Vec<f64>>>>,
    #[serde(default)]
    file: Option<String>,
    #[serde(default)]
    frames: Option<Vec<i64>>,
    #[serde(default)]
    peds: Option<Vec<i64>>,
}

/// A predictions file, checked.
pub struct Predictions {
    /// The coordinates' unit, when the file names it.
    pub unit: Option<String>,
    /// Its scenes.
    pub scenes: Vec<SceneRecord>,
}

/// Flattens `[N][T][2]` nested lists after checking their lengths and values; the error names the
/// scene, the array and the first place that is off.
fn flatten_checked(v: &[Vec<Vec<f64>>], n: usize, t: usize, what: &str, scene: usize) -> Result<Vec<f64>> {
    if v.len() != n {
        bail!("scene {scene}: {what} has {} pedestrians, expected {n} (as in gt)", v.len());
    }
    for (p, ped) in v.iter().enumerate() {
        if ped.len() != t {
            bail!("scene {scene}: {what} pedestrian {p} has {} steps, expected {t}", ped.len());
        }
        for (k, point) in ped.iter().enumerate() {
            if point.len() != 2 {
                bail!("scene {scene}: {what} pedestrian {p} step {k} has {} coordinates, expected 2", point.len());
            }
            if point.iter().any(|c| !c.is_finite()) {
                bail!("scene {scene}: {what} pedestrian {p} step {k} is not finite: {point:?}");
            }
        }
    }
    Ok(v.iter().flatten().flatten().copied().collect())
}

fn scene_record(scene: SceneInput, index: usize) -> Result<SceneRecord> {
    let n = scene.gt.len();
    let t = scene.gt.first().map_or(0, Vec::len);
    if n == 0 || t == 0 {
        bail!("scene {index}: gt must be [N][T][2] with N ≥ 1 and T ≥ 1");
    }
    let gt = flatten_checked(&scene.gt, n, t, "gt", index)?;
    let obs = match &scene.obs {
        Some(obs) => {
            let t_obs = obs.first().map_or(0, Vec::len);
            let values = flatten_checked(obs, n, t_obs, "obs", index)?;
            Some(Array3::from_shape_vec((n, t_obs, 2), values).expect("checked shape"))
        }
        None => None,
    };
    if scene.pred.is_empty() {
        bail!("scene {index}: pred must be [S][N][T][2] with S ≥ 1, got no samples");
    }
    let mut pred = Vec::with_capacity(scene.pred.len() * n * t * 2);
    for (k, sample) in scene.pred.iter().enumerate() {
        pred.extend(flatten_checked(sample, n, t, &format!("pred sample {k}"), index)?);
    }
    let steps = obs.as_ref().map_or(0, |o| o.shape()[1]) + t;
    if let Some(frames) = &scene.frames
        && frames.len() != steps
    {
        bail!("scene {index}: frames has {} ids, expected {steps} (the observed then the future steps)", frames.len());
    }
    if let Some(peds) = &scene.peds
        && peds.len() != n
    {
        bail!("scene {index}: peds has {} ids, expected {n} (as in gt)", peds.len());
    }
    Ok(SceneRecord {
        pred: Array4::from_shape_vec((scene.pred.len(), n, t, 2), pred).expect("checked shape"),
        gt: Array3::from_shape_vec((n, t, 2), gt).expect("checked shape"),
        obs,
        file: scene.file,
        frames: scene.frames,
        peds: scene.peds,
    })
}

/// Reads and checks a predictions file; errors name the file, the scene and the array.
fn read_predictions(path: &Path) -> Result<Predictions> {
    // Parsed from the file as it is read: a GCS test split's predictions are gigabytes of text.
    let file = std::fs::File::open(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let input: Input = serde_json::from_reader(std::io::BufReader::new(file)).with_context(|| {
        format!("{}: not a predictions file (the schema is in `eigentraj evaluate --help`)", path.display())
    })?;
    if input.scenes.is_empty() {
        bail!("{}: \"scenes\" is empty", path.display());
    }
    if let Some(dt) = input.time_step_s
        && !(dt > 0.0 && dt.is_finite())
    {
        bail!("{}: time_step_s {dt} must be a positive number of seconds", path.display());
    }
    let scenes = input
        .scenes
        .into_iter()
        .enumerate()
        .map(|(index, scene)| scene_record(scene, index))
        .collect::<Result<Vec<_>>>()
        .with_context(|| path.display().to_string())?;
    Ok(Predictions { unit: input.unit, scenes })
}

/// Reads, checks and scores every scene of a predictions file; errors name the file.
pub fn evaluate_file(path: &Path, collision_distance: f64) -> Result<(Predictions, PedMetrics)> {
    if !(collision_distance > 0.0 && collision_distance.is_finite()) {
        bail!("--collision-distance {collision_distance}: must be a positive, finite distance");
    }
    let predictions = read_predictions(path)?;
    let mut all = PedMetrics::default();
    for (index, scene) in predictions.scenes.iter().enumerate() {
        let metrics = PedMetrics::of_scene(scene.pred.view(), scene.gt.view(), collision_distance)?;
        let values = [&metrics.ade, &metrics.fde, &metrics.tcc, &metrics.col];
        if let Some(ped) = (0..metrics.len()).find(|&i| values.iter().any(|v| !v[i].is_finite())) {
            bail!(
                "{}: scene {index}, pedestrian {ped}: a metric is not finite (coordinates too large, or NaN)",
                path.display()
            );
        }
        all.extend(metrics);
    }
    let mean = all.mean();
    let means = [mean.ade, mean.fde, mean.tcc, mean.col, mean.jade, mean.jfde, mean.ade_of_best_fde];
    if means.iter().any(|v| !v.is_finite()) {
        bail!("{}: a mean metric is not finite (coordinates too large, or NaN)", path.display());
    }
    Ok((predictions, all))
}

/// Runs `evaluate`.
pub fn run(args: &Args) -> Result<()> {
    let (predictions, metrics) = evaluate_file(&args.predictions, args.collision_distance)?;
    let unit = predictions.unit.as_deref().map_or(String::new(), |u| format!(" {u}"));
    let m = metrics.mean();
    println!("pedestrians       {}", metrics.len());
    println!("ADE (best of S)   {:.4}{unit}", m.ade);
    println!("FDE (best of S)   {:.4}{unit}", m.fde);
    println!("TCC               {:.4}", m.tcc);
    println!("COL (%)           {:.3}", m.col);
    println!("joint ADE / FDE   {:.4} / {:.4}{unit}   (one sample chosen per scene)", m.jade, m.jfde);
    println!("ADE of best-FDE   {:.4}{unit}   (the sample that minimises FDE)", m.ade_of_best_fde);
    if let Some(out) = &args.metrics {
        write_metrics(out, &metrics, &predictions.scenes)?;
    }
    Ok(())
}
