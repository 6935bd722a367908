//! `eigentraj evaluate`: our metrics on anyone's predictions.
//!
//! Input: `{"scenes":[{"obs":[N][8][2] (optional),"gt":[N][T][2],"pred":[S][N][T][2]}]}`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use et_metrics::{COLLISION_DISTANCE, PedMetrics};
use ndarray::{Array3, Array4};
use serde::Deserialize;
use serde_json::json;

/// Options of `evaluate`.
#[derive(clap::Args)]
pub struct Args {
    /// Predictions file (JSON, see `eigentraj evaluate --help`).
    #[arg(long)]
    predictions: PathBuf,
    /// Also write the per-pedestrian values and means to this JSON file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Collision distance in the data's units (the reference's 0.2 m).
    #[arg(long, default_value_t = COLLISION_DISTANCE)]
    collision_distance: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Input {
    scenes: Vec<SceneInput>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneInput {
    #[serde(default)]
    obs: Option<Vec<Vec<Vec<f64>>>>,
    gt: Vec<Vec<Vec<f64>>>,
    pred: Vec<Vec<Vec<Vec<f64>>>>,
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

fn scene_arrays(scene: &SceneInput, index: usize) -> Result<(Array4<f64>, Array3<f64>)> {
    let n = scene.gt.len();
    let t = scene.gt.first().map_or(0, Vec::len);
    if n == 0 || t == 0 {
        bail!("scene {index}: gt must be [N][T][2] with N ≥ 1 and T ≥ 1");
    }
    let gt = flatten_checked(&scene.gt, n, t, "gt", index)?;
    if let Some(obs) = &scene.obs {
        flatten_checked(obs, n, obs.first().map_or(0, Vec::len), "obs", index)?;
    }
    if scene.pred.is_empty() {
        bail!("scene {index}: pred must be [S][N][T][2] with S ≥ 1, got no samples");
    }
    let mut pred = Vec::with_capacity(scene.pred.len() * n * t * 2);
    for (k, sample) in scene.pred.iter().enumerate() {
        pred.extend(flatten_checked(sample, n, t, &format!("pred sample {k}"), index)?);
    }
    Ok((
        Array4::from_shape_vec((scene.pred.len(), n, t, 2), pred).expect("checked shape"),
        Array3::from_shape_vec((n, t, 2), gt).expect("checked shape"),
    ))
}

/// Scores every scene of a predictions file.
pub fn evaluate_file(path: &Path, collision_distance: f64) -> Result<PedMetrics> {
    if !(collision_distance > 0.0 && collision_distance.is_finite()) {
        bail!("--collision-distance {collision_distance}: must be a positive, finite distance");
    }
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let input: Input = serde_json::from_str(&text).with_context(|| {
        format!("{}: expected {{\"scenes\":[{{\"obs\"?,\"gt\":[N][T][2],\"pred\":[S][N][T][2]}}]}}", path.display())
    })?;
    if input.scenes.is_empty() {
        bail!("{}: \"scenes\" is empty", path.display());
    }
    let mut all = PedMetrics::default();
    for (index, scene) in input.scenes.iter().enumerate() {
        let (pred, gt) = scene_arrays(scene, index).with_context(|| path.display().to_string())?;
        let metrics = PedMetrics::of_scene(pred.view(), gt.view(), collision_distance)?;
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
    Ok(all)
}

/// The JSON report: per-pedestrian values in input order and their means.
pub fn report(metrics: &PedMetrics) -> serde_json::Value {
    let mean = metrics.mean();
    json!({
        "per_ped": {
            "ade": metrics.ade, "fde": metrics.fde, "tcc": metrics.tcc, "col": metrics.col,
            "jade": metrics.jade, "jfde": metrics.jfde, "ade_of_best_fde": metrics.ade_of_best_fde,
        },
        "mean": {
            "ade": mean.ade, "fde": mean.fde, "tcc": mean.tcc, "col": mean.col,
            "jade": mean.jade, "jfde": mean.jfde, "ade_of_best_fde": mean.ade_of_best_fde,
        },
        "pedestrians": metrics.len(),
    })
}

/// Runs `evaluate`.
pub fn run(args: &Args) -> Result<()> {
    let metrics = evaluate_file(&args.predictions, args.collision_distance)?;
    let m = metrics.mean();
    println!("pedestrians       {}", metrics.len());
    println!("ADE (best of S)   {:.4}", m.ade);
    println!("FDE (best of S)   {:.4}", m.fde);
    println!("TCC               {:.4}", m.tcc);
    println!("COL (%)           {:.3}", m.col);
    println!("joint ADE / FDE   {:.4} / {:.4}   (one sample chosen per scene)", m.jade, m.jfde);
    println!("ADE of best-FDE   {:.4}   (the sample that minimises FDE)", m.ade_of_best_fde);
    if let Some(out) = &args.json {
        et_train::write_file_atomic(out, serde_json::to_string_pretty(&report(&metrics))?.as_bytes())?;
    }
    Ok(())
}
