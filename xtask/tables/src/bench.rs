//! `cargo xtask bench epochs`: what a user waits for, per backbone — the ET-state fit, one whole
//! real training epoch (every scene of the split, in the backbone's regime or the one asked for)
//! and one validation pass — measured through the trainer itself, one thread, with the machine's
//! load recorded before and after. Written to `results/bench/epochs-<dataset>.{md,json}`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use et_anchors::KMeansAlgorithm;
use et_train::{Batching, RunOptions, Space, TrainConfig, train};
use serde_json::{Value, json};

use crate::cells::{check_backbones, parse_kmeans, parse_spaces, space_name};
use crate::provenance::{elapsed_s, provenance};
use et_fs::write_file_atomic;

/// Options of `cargo xtask bench epochs`.
#[derive(clap::Args)]
pub struct Args {
    /// Backbones, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "stgcnn,sgcn,pecnet,agentformer,lbebm,implicit")]
    backbone: Vec<String>,
    /// The dataset whose training split is timed.
    #[arg(long, default_value = "eth")]
    dataset: String,
    /// `et` (the ET bridges) or `euclidean` (the original models, by their recipes; each has one
    /// batching of its own, so `--both-regimes` applies to ET only).
    #[arg(long, default_value = "et")]
    space: String,
    /// Time both batching regimes, not only each backbone's reference one.
    #[arg(long)]
    both_regimes: bool,
    /// The anchors' k-means implementation (`linfa`, the cells' so far, or `sklearn`); other than
    /// linfa, the files are named `epochs-<dataset>-kmeans-<name>`.
    #[arg(long, default_value = "linfa", value_parser = parse_kmeans)]
    kmeans: KMeansAlgorithm,
    /// Run CPU convolutions through oneDNN, libtorch's default (the trainer's default is its native
    /// kernels); the files are then named `…-onednn`.
    #[arg(long)]
    onednn: bool,
    /// Time ET-AgentFormer attending within each scene (the cells `agentformer-et-sceneattn-…`),
    /// not across the batch; `--backbone agentformer --space et` only; the files are then named
    /// `…-sceneattn`.
    #[arg(long)]
    scene_attention: bool,
    /// Where the table goes (`<out_dir>/bench/epochs-<dataset>.{md,json}`).
    #[arg(long, default_value = "results")]
    out_dir: PathBuf,
}

/// The 1-, 5- and 15-minute load averages (Linux), or null.
fn load_average() -> Value {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .map(|s| s.split_whitespace().take(3).filter_map(|v| v.parse::<f64>().ok()).collect::<Vec<_>>())
        .map_or(Value::Null, |v| json!(v))
}

/// Times each backbone and writes the table.
pub fn run(args: &Args) -> Result<()> {
    check_backbones(&args.backbone)?;
    let space = match parse_spaces(&args.space)?[..] {
        [space] => space,
        _ => anyhow::bail!("--space {:?}: bench one space at a time (et or euclidean)", args.space),
    };
    if args.scene_attention && (args.backbone != ["agentformer"] || space != Space::Et) {
        anyhow::bail!(
            "--scene-attention is an option of ET-AgentFormer: use it with --backbone agentformer --space et"
        );
    }
    let backbone_sizes = args.scene_attention.then(|| {
        et_registry::BackboneConfig::Agentformer(et_registry::AgentformerConfig {
            scene_attention: true,
            ..Default::default()
        })
    });
    let mut rows = Vec::new();
    for backbone in &args.backbone {
        let reference = et_registry::entry(backbone)?.regime;
        let regimes: Vec<Option<Batching>> = match space {
            Space::Euclidean => vec![None],
            Space::Et if args.both_regimes => vec![Some(Batching::Sequenced), Some(Batching::Collated)],
            Space::Et => vec![Some(reference)],
        };
        for batching in regimes {
            let config = match space {
                Space::Et => TrainConfig {
                    dataset: args.dataset.clone(),
                    batching,
                    kmeans: Some(args.kmeans),
                    backbone: backbone_sizes.clone(),
                    ..TrainConfig::default()
                },
                Space::Euclidean => TrainConfig::euclidean(&args.dataset, backbone)?,
            };
            let config = TrainConfig { baseline: backbone.clone(), num_epochs: 1, ..config }.validated()?;
            let dir = tempfile::tempdir()?;
            let load_before = load_average();
            let started = Instant::now();
            let options = RunOptions { onednn: args.onednn, ..RunOptions::default() };
            let mut row = json!({
                "backbone": backbone, "space": space_name(space), "batching": batching,
                "scene_attention": args.scene_attention,
                "reference_regime": batching.is_none_or(|b| b == reference),
            });
            // A run that fails (a diverged epoch is a finding too) becomes a row of its own, and
            // the backbones after it are still timed.
            match train(&config, dir.path(), &options) {
                Ok(_) => {
                    let record: Value =
                        serde_json::from_str(&std::fs::read_to_string(dir.path().join("latest/state.json"))?)?;
                    let epoch = &record["history"][0];
                    for (key, value) in [
                        ("init_seconds", &record["init_seconds"]),
                        ("train_seconds", &epoch["train_seconds"]),
                        ("val_seconds", &epoch["val_seconds"]),
                        ("steps", &epoch["steps"]),
                    ] {
                        row[key] = value.clone();
                    }
                }
                Err(error) => row["failed"] = json!(format!("{error:#}")),
            }
            row["wall_seconds"] = json!(started.elapsed().as_secs_f64());
            row["load_before"] = load_before;
            row["load_after"] = load_average();
            eprintln!("{row}");
            rows.push(row);
        }
    }
    let mkl_intel_kernels = et_backbone::runtime::mkl_intel_kernels();
    let mut md = format!(
        "# One real epoch per backbone ({}, {} space, every training scene, 1 thread, {} k-means, oneDNN {}, {}, {}, {})\n\nProduced by \
         `cargo xtask bench epochs`. init = ET descriptor fit and k-means anchors on train+val; epoch = one training epoch \
         in the given regime (Euclidean: the original's own batching and recipe); validation = one pass over the val split; wall = the whole `train` call \
         (data loading, init, preparation, epoch, validation, checkpoints). Load averages (1, 5, 15 min) \
         before and after each run.\n\n\
         | backbone | regime | steps | init (s) | epoch (s) | validation (s) | wall (s) | load before → after |\n\
         |---|---|---|---|---|---|---|---|\n",
        args.dataset,
        space_name(space),
        args.kmeans.name(),
        if args.onednn { "on" } else { "off" },
        match mkl_intel_kernels {
            Some(true) => "MKL's Intel-path kernels",
            Some(false) => "MKL's generic kernels",
            None => "no MKL",
        },
        match et_backbone::runtime::vector_extensions() {
            Some("avx512") => "AVX-512",
            Some("avx2") => "AVX2",
            Some(_) => "SSE only",
            None => "not x86-64",
        },
        match et_backbone::runtime::keep_freed_memory() {
            Some(true) => "freed memory kept by malloc",
            Some(false) => "glibc malloc's defaults",
            None => "the platform's malloc",
        }
    );
    for r in &rows {
        md += &table_row(r);
    }
    let failures: Vec<String> = rows
        .iter()
        .filter_map(|r| Some(format!("- {}: {}\n", r["backbone"].as_str()?, r["failed"].as_str()?)))
        .collect();
    if !failures.is_empty() {
        md += &format!("\nFailed runs (their row shows the seconds until the failure):\n\n{}", failures.concat());
    }
    println!("{md}");
    let dir = args.out_dir.join("bench");
    let value = json!({"rows": rows, "dataset": args.dataset, "space": space_name(space), "kmeans": args.kmeans, "onednn": args.onednn,
        "provenance": provenance(elapsed_s(), json!({}))});
    let mut name = match args.kmeans {
        KMeansAlgorithm::Linfa => format!("epochs-{}", args.dataset),
        other => format!("epochs-{}-kmeans-{}", args.dataset, other.name()),
    };
    if space == Space::Euclidean {
        name += "-euclidean";
    }
    if args.onednn {
        name += "-onednn";
    }
    if args.scene_attention {
        name += "-sceneattn";
    }
    write_file_atomic(&dir.join(format!("{name}.json")), serde_json::to_string_pretty(&value)?.as_bytes())?;
    write_file_atomic(&dir.join(format!("{name}.md")), md.as_bytes())?;
    if !failures.is_empty() {
        anyhow::bail!(
            "{} of {} runs failed (recorded in {}):\n{}",
            failures.len(),
            rows.len(),
            dir.join(format!("{name}.md")).display(),
            failures.concat()
        );
    }
    Ok(())
}

/// One row of the markdown table; a failed run shows "failed" for its epoch and validation.
fn table_row(r: &Value) -> String {
    let failed = r.get("failed").is_some();
    let seconds = |k: &str| match r[k].as_f64() {
        Some(v) => format!("{v:.2}"),
        None if failed && k != "init_seconds" => "failed".into(),
        None => "—".into(),
    };
    format!(
        "| {}{} | {}{} | {} | {} | {} | {} | {} | {} → {} |\n",
        r["backbone"].as_str().unwrap_or(""),
        if r["scene_attention"] == true { " (attention within each scene)" } else { "" },
        r["batching"].as_str().unwrap_or("original's"),
        if r["reference_regime"] == true { " (reference)" } else { "" },
        r.get("steps").map_or("—".into(), Value::to_string),
        seconds("init_seconds"),
        seconds("train_seconds"),
        seconds("val_seconds"),
        seconds("wall_seconds"),
        r["load_before"],
        r["load_after"],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_run_is_a_row_that_says_so() {
        let measured = json!({"backbone": "pecnet", "batching": null, "reference_regime": true, "steps": 887,
            "init_seconds": 0.0, "train_seconds": 69.3, "val_seconds": 78.2, "wall_seconds": 149.76,
            "load_before": [3.0, 2.75, 2.42], "load_after": [3.09, 2.88, 2.52]});
        assert_eq!(
            table_row(&measured),
            "| pecnet | original's (reference) | 887 | 0.00 | 69.30 | 78.20 | 149.76 | [3.0,2.75,2.42] → [3.09,2.88,2.52] |\n"
        );
        let failed = json!({"backbone": "sgcn", "batching": null, "reference_regime": true,
            "failed": "training diverged at epoch 0", "wall_seconds": 300.5, "load_before": [2.0, 2.0, 2.0],
            "load_after": [2.0, 2.0, 2.0]});
        assert_eq!(
            table_row(&failed),
            "| sgcn | original's (reference) | — | — | failed | failed | 300.50 | [2.0,2.0,2.0] → [2.0,2.0,2.0] |\n"
        );
    }
}
