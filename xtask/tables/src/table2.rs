//! Table 2: each backbone in Euclidean and in ET space on ETH/UCY. Every (backbone, space,
//! dataset, seed) is a cell under `results/cells/`, trained resumably; finished cells are skipped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, Result, bail};
use et_train::{RunOptions, Space, TrainConfig, load_trained, train};
use serde_json::{Value, json};

use crate::provenance::provenance;
use et_train::write_file_atomic;

/// Options of `cargo xtask reproduce table2`.
#[derive(clap::Args)]
pub struct Args {
    /// Backbone.
    #[arg(long, default_value = "stgcnn")]
    backbone: String,
    /// Scenes, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "eth,hotel,univ,zara1,zara2")]
    datasets: Vec<String>,
    /// et, euclidean or both.
    #[arg(long, default_value = "both")]
    space: String,
    /// Epochs per cell (default: the recipe's, 256 in ET space and 250 for Euclidean STGCNN).
    #[arg(long)]
    epochs: Option<usize>,
    /// Seeds, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0")]
    seeds: Vec<u64>,
    /// Cells trained at once (each on one thread).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// cpu, or cuda where a CUDA libtorch and a GPU exist.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Only print the table from the finished cells.
    #[arg(long)]
    report_only: bool,
    /// Where cells and the table go.
    #[arg(long, default_value = "results")]
    out_dir: PathBuf,
}

/// One row of the paper's Table 2, STGCNN columns: Euclidean and ET [ADE, FDE, TCC, COL] and the
/// printed Gain (in %, as printed: it was computed from unrounded FDEs).
struct PaperRow {
    scene: &'static str,
    euclidean: [f64; 4],
    et: [f64; 4],
    gain: f64,
}

const PAPER_STGCNN: [PaperRow; 6] = [
    PaperRow { scene: "eth", euclidean: [0.650, 1.097, 0.510, 1.804], et: [0.365, 0.582, 0.471, 1.050], gain: 46.9 },
    PaperRow { scene: "hotel", euclidean: [0.496, 0.858, 0.270, 3.936], et: [0.147, 0.220, 0.272, 1.700], gain: 74.3 },
    PaperRow { scene: "univ", euclidean: [0.441, 0.798, 0.637, 9.691], et: [0.246, 0.427, 0.751, 8.548], gain: 46.5 },
    PaperRow { scene: "zara1", euclidean: [0.341, 0.532, 0.710, 2.528], et: [0.217, 0.393, 0.808, 1.396], gain: 26.1 },
    PaperRow { scene: "zara2", euclidean: [0.305, 0.482, 0.394, 7.150], et: [0.168, 0.290, 0.645, 6.212], gain: 39.7 },
    PaperRow { scene: "avg", euclidean: [0.447, 0.753, 0.504, 5.022], et: [0.229, 0.383, 0.589, 3.781], gain: 49.2 },
];

/// How far our ADE and FDE may be from the paper's (metres): the acceptance band of the STGCNN
/// reproduction in each space.
fn tolerance(space: &str) -> f64 {
    if space == "et" { 0.02 } else { 0.05 }
}

#[derive(Clone)]
struct Cell {
    backbone: String,
    space: Space,
    dataset: String,
    seed: u64,
}

impl Cell {
    fn name(&self) -> String {
        let space = match self.space {
            Space::Et => "et",
            Space::Euclidean => "euclidean",
        };
        format!("{}-{space}-{}-s{}", self.backbone, self.dataset, self.seed)
    }

    fn config(&self, epochs: Option<usize>) -> TrainConfig {
        let mut config = match self.space {
            Space::Et => TrainConfig { dataset: self.dataset.clone(), ..TrainConfig::default() },
            Space::Euclidean => TrainConfig::euclidean_stgcnn(&self.dataset),
        };
        config.baseline = self.backbone.clone();
        config.seed = self.seed;
        if let Some(epochs) = epochs {
            config.num_epochs = epochs;
        }
        config
    }
}

/// Runs every missing cell, then prints and writes the table.
pub fn run(args: &Args) -> Result<()> {
    let spaces = match args.space.as_str() {
        "et" => vec![Space::Et],
        "euclidean" => vec![Space::Euclidean],
        "both" => vec![Space::Euclidean, Space::Et],
        other => bail!("--space {other:?}: expected et, euclidean or both"),
    };
    let mut cells = Vec::new();
    for dataset in &args.datasets {
        for &space in &spaces {
            for &seed in &args.seeds {
                cells.push(Cell { backbone: args.backbone.clone(), space, dataset: dataset.clone(), seed });
            }
        }
    }
    let cells_dir = args.out_dir.join("cells");
    if !args.report_only {
        let queue = Mutex::new(cells.clone().into_iter());
        let failures = Mutex::new(Vec::new());
        std::thread::scope(|scope| {
            for _ in 0..args.jobs.max(1) {
                scope.spawn(|| {
                    loop {
                        // Bound first: a guard in the `while let` scrutinee would live through the
                        // whole cell and serialise the jobs.
                        let next = queue.lock().expect("queue").next();
                        let Some(cell) = next else { break };
                        if let Err(e) = run_cell(&cell, &cells_dir, args.epochs, &args.device) {
                            eprintln!("{}: {e:#}", cell.name());
                            failures.lock().expect("failures").push(cell.name());
                        }
                    }
                });
            }
        });
        let failures = failures.into_inner().expect("failures");
        if !failures.is_empty() {
            eprintln!("cells that failed: {failures:?}");
        }
    }
    report(&cells, &cells_dir, &args.out_dir)
}

fn run_cell(cell: &Cell, cells_dir: &Path, epochs: Option<usize>, device: &str) -> Result<()> {
    let device = et_train::device(device)?;
    let dir = cells_dir.join(cell.name());
    let result = dir.join("cell.json");
    let config = cell.config(epochs);
    if let Ok(text) = std::fs::read_to_string(&result) {
        let done: Value = serde_json::from_str(&text).with_context(|| format!("{}", result.display()))?;
        if done["epochs"].as_u64() == Some(config.num_epochs as u64) {
            eprintln!("{}: finished earlier, skipped", cell.name());
            return Ok(());
        }
    }
    eprintln!("{}: training ({} epochs, resumes if interrupted)", cell.name(), config.num_epochs);
    let options = RunOptions { device, provenance: provenance(0.0, json!({})), ..RunOptions::default() };
    let summary = train(&config, &dir.join("run"), &options)?;
    let trained = load_trained(&dir.join("run/best"), device)?;
    let metrics = trained.test(None)?.mean();
    let record: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("run/latest/state.json"))?)?;
    let history = record["history"].as_array().cloned().unwrap_or_default();
    let seconds = |key: &str| history.iter().filter_map(|h| h[key].as_f64()).sum::<f64>();
    let wall_s = seconds("train_seconds") + seconds("val_seconds") + record["init_seconds"].as_f64().unwrap_or(0.0);
    let value = json!({
        "backbone": cell.backbone, "space": if cell.space == Space::Et { "et" } else { "euclidean" },
        "dataset": cell.dataset, "seed": cell.seed, "epochs": summary.epochs,
        "best_epoch": summary.best_epoch, "best_val": summary.best_val,
        "ade": metrics.ade, "fde": metrics.fde, "tcc": metrics.tcc, "col": metrics.col,
        "jade": metrics.jade, "jfde": metrics.jfde,
        "train_seconds_per_epoch": seconds("train_seconds") / history.len().max(1) as f64,
        "wall_s": wall_s,
        "invocations": record["invocations"],
        "config": serde_json::to_value(&config)?,
        "provenance": provenance(wall_s, json!({})),
    });
    let commit = value["provenance"]["commit"].clone();
    let mut value = value;
    value["commit"] = commit;
    write_file_atomic(&dir.join("cell.json"), serde_json::to_string_pretty(&value)?.as_bytes())?;
    eprintln!(
        "{}: ADE {:.3} FDE {:.3} TCC {:.3} COL {:.3}",
        cell.name(),
        metrics.ade,
        metrics.fde,
        metrics.tcc,
        metrics.col
    );
    Ok(())
}

fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}

fn report(cells: &[Cell], cells_dir: &Path, out_dir: &Path) -> Result<()> {
    let mut finished = Vec::new();
    for cell in cells {
        if let Ok(text) = std::fs::read_to_string(cells_dir.join(cell.name()).join("cell.json")) {
            finished.push(serde_json::from_str::<Value>(&text)?);
        }
    }
    // (dataset, space) → metric → values over seeds.
    let mut groups: BTreeMap<(String, String), Vec<&Value>> = BTreeMap::new();
    for c in &finished {
        let key = (c["dataset"].as_str().unwrap_or("").to_string(), c["space"].as_str().unwrap_or("").to_string());
        groups.entry(key).or_default().push(c);
    }
    let scenes: Vec<&str> = PAPER_STGCNN.iter().map(|r| r.scene).filter(|s| *s != "avg").collect();
    // Mean and std over seeds; "avg" is the mean of the five scenes' means, once all five exist.
    let metric = |ds: &str, space: &str, m: &str| -> Option<(f64, f64, usize)> {
        if ds == "avg" {
            let means: Option<Vec<f64>> = scenes
                .iter()
                .map(|s| groups.get(&(s.to_string(), space.to_string())))
                .map(|cs| {
                    let values: Vec<f64> = cs?.iter().filter_map(|c| c[m].as_f64()).collect();
                    (!values.is_empty()).then(|| mean_std(&values).0)
                })
                .collect();
            return means.map(|v| (v.iter().sum::<f64>() / v.len() as f64, 0.0, 1));
        }
        let cs = groups.get(&(ds.to_string(), space.to_string()))?;
        let values: Vec<f64> = cs.iter().filter_map(|c| c[m].as_f64()).collect();
        (!values.is_empty()).then(|| {
            let (mean, std) = mean_std(&values);
            (mean, std, values.len())
        })
    };
    let mut md = String::from(
        "# Table 2 (STGCNN): ours beside the paper's\n\nEach cell: ours (± std over seeds when several) / paper. \
         Gain = FDE improvement of ET over Euclidean. Δ = ours − paper for ADE and FDE; ✓ within the \
         acceptance band (±0.02 m in ET space, ±0.05 m in Euclidean space). AVG = mean of the five \
         scenes, shown once all five are finished.\n\n\
         | scene | space | ADE | FDE | TCC | COL | Gain | Δ ADE, Δ FDE |\n|---|---|---|---|---|---|---|---|\n",
    );
    for row in &PAPER_STGCNN {
        let ds = row.scene;
        for (space, paper) in [("euclidean", row.euclidean), ("et", row.et)] {
            let mut line = format!("| {} | {space} |", ds.to_uppercase());
            for (i, m) in ["ade", "fde", "tcc", "col"].iter().enumerate() {
                line += &match metric(ds, space, m) {
                    Some((mean, std, n)) if n > 1 => format!(" {mean:.3} ± {std:.3} / {:.3} |", paper[i]),
                    Some((mean, _, _)) => format!(" {mean:.3} / {:.3} |", paper[i]),
                    None => format!(" — / {:.3} |", paper[i]),
                };
            }
            line += &if space == "et" {
                match (metric(ds, "euclidean", "fde"), metric(ds, "et", "fde")) {
                    (Some(e), Some(t)) => format!(" {:.1}% / {:.1}% |", 100.0 * (e.0 - t.0) / e.0, row.gain),
                    _ => format!(" — / {:.1}% |", row.gain),
                }
            } else {
                " |".to_string()
            };
            let band = tolerance(space);
            line += &match (metric(ds, space, "ade"), metric(ds, space, "fde")) {
                (Some(a), Some(f)) => {
                    let (da, df) = (a.0 - paper[0], f.0 - paper[1]);
                    let mark = |d: f64| if d.abs() <= band { "✓" } else { "✗" };
                    format!(" {da:+.3} {}, {df:+.3} {} |", mark(da), mark(df))
                }
                _ => " |".to_string(),
            };
            md += &line;
            md += "\n";
        }
    }
    md += &format!("\n{} of {} cells finished.\n", finished.len(), cells.len());
    if !finished.is_empty() {
        md +=
            "\n| cell | epochs | best epoch | s per training epoch | wall (h) | commit |\n|---|---|---|---|---|---|\n";
        let mut hours = 0.0;
        for c in &finished {
            let wall = c["wall_s"].as_f64().unwrap_or(0.0) / 3600.0;
            hours += wall;
            md += &format!(
                "| {}-{}-{}-s{} | {} | {} | {:.2} | {:.2} | {} |\n",
                c["backbone"].as_str().unwrap_or(""),
                c["space"].as_str().unwrap_or(""),
                c["dataset"].as_str().unwrap_or(""),
                c["seed"],
                c["epochs"],
                c["best_epoch"],
                c["train_seconds_per_epoch"].as_f64().unwrap_or(0.0),
                wall,
                c["commit"].as_str().unwrap_or("").get(..10).unwrap_or(""),
            );
        }
        md += &format!("\nCPU time of the finished cells: {hours:.2} h (one thread each).\n");
    }
    println!("{md}");
    let value = json!({"cells": finished, "provenance": provenance(0.0, json!({}))});
    write_file_atomic(&out_dir.join("table2.json"), serde_json::to_string_pretty(&value)?.as_bytes())?;
    Ok(write_file_atomic(&out_dir.join("table2.md"), md.as_bytes())?)
}
