//! `cargo xtask study patience`: for each patience P, which finished full-length cells would
//! have selected the same checkpoint had they stopped P epochs after their best, and how many
//! epochs each would have saved. Read from the committed histories only (no training), written
//! to `results/studies/patience.{md,json}`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use et_train::TrainConfig;
use serde_json::{Value, json};

use crate::cells::Cell;
use crate::provenance::{elapsed_s, provenance};
use et_fs::write_file_atomic;

/// Options of `cargo xtask study patience`.
#[derive(clap::Args)]
pub struct Args {
    /// Patience values to test, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "5,10,20,30,50,80")]
    patience: Vec<usize>,
    /// Where the cells are and the study goes.
    #[arg(long, default_value = "results")]
    out_dir: PathBuf,
}

/// What stopping with `patience` would have done to a run with validation values `history`:
/// `(selected epoch, epochs trained)`.
pub fn replay(history: &[f64], patience: usize) -> (usize, usize) {
    let config = TrainConfig { patience: Some(patience), ..TrainConfig::default() };
    let (mut best, mut best_epoch) = (f64::INFINITY, None);
    for (epoch, &value) in history.iter().enumerate() {
        if config.stops_early(epoch, best_epoch) {
            return (best_epoch.unwrap_or(0), epoch);
        }
        if value < best {
            (best, best_epoch) = (value, Some(epoch));
        }
    }
    (best_epoch.unwrap_or(0), history.len())
}

/// The validation metric of every epoch of a run record (`path` names it in errors); NaN for the
/// `null` a non-finite metric is written as, which the replay never takes as an improvement.
fn validation_history(record: &Value, path: &Path) -> Result<Vec<f64>> {
    record["history"]
        .as_array()
        .with_context(|| format!("{}: no history", path.display()))?
        .iter()
        .map(|h| match &h["val"] {
            Value::Null => Ok(f64::NAN),
            v => v.as_f64().with_context(|| format!("{}: a val is not a number", path.display())),
        })
        .collect()
}

/// Replays every finished full-length cell under each patience and writes the study.
pub fn run(args: &Args) -> Result<()> {
    let cells_dir = args.out_dir.join("cells");
    let mut names: Vec<String> = std::fs::read_dir(&cells_dir)
        .with_context(|| format!("{}", cells_dir.display()))?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .collect();
    names.sort();
    let mut rows = Vec::new();
    for name in names {
        let Ok(cell) = Cell::parse(&name) else { continue };
        if cell.patience.is_some() || cell.finished(&cells_dir)?.is_none() {
            continue;
        }
        let path = cells_dir.join(&name).join("run/latest/state.json");
        let record: Value =
            serde_json::from_str(&std::fs::read_to_string(&path)?).with_context(|| format!("{}", path.display()))?;
        let history = validation_history(&record, &path)?;
        let best = record["best_epoch"].as_u64().with_context(|| format!("{}: no best_epoch", path.display()))?;
        let outcomes: Vec<Value> = args
            .patience
            .iter()
            .map(|&p| {
                let (selected, trained) = replay(&history, p);
                json!({"patience": p, "same_checkpoint": selected as u64 == best, "epochs": trained,
                    "saved": history.len() - trained})
            })
            .collect();
        rows.push(json!({"cell": name, "epochs": history.len(), "best_epoch": best, "outcomes": outcomes}));
    }
    let mut md = String::from(
        "# Early stopping replayed on the finished cells\n\nFor each patience P (stop once P epochs \
         bring no strict improvement of the validation min-FDE / NLL), each finished full-length cell's \
         own validation history is replayed: ✓ = the same checkpoint as the full run is selected, then \
         the epochs it would have trained. Produced by `cargo xtask study patience` from \
         `results/cells/*/run/latest/state.json`.\n\n| cell | epochs | best |",
    );
    for p in &args.patience {
        md += &format!(" P = {p} |");
    }
    md += &format!("\n|---|---|---|{}\n", "---|".repeat(args.patience.len()));
    for row in &rows {
        md += &format!("| {} | {} | {} |", row["cell"].as_str().unwrap_or(""), row["epochs"], row["best_epoch"]);
        for outcome in row["outcomes"].as_array().into_iter().flatten() {
            let mark = if outcome["same_checkpoint"] == true { "✓" } else { "✗" };
            md += &format!(" {mark} {} |", outcome["epochs"]);
        }
        md += "\n";
    }
    md += "\n| space | P | same checkpoint | epochs trained / full |\n|---|---|---|---|\n";
    for space in ["et", "euclidean"] {
        let in_space: Vec<&Value> =
            rows.iter().filter(|r| r["cell"].as_str().is_some_and(|c| c.contains(&format!("-{space}-")))).collect();
        for (i, p) in args.patience.iter().enumerate() {
            let same = in_space.iter().filter(|r| r["outcomes"][i]["same_checkpoint"] == true).count();
            let trained: u64 = in_space.iter().filter_map(|r| r["outcomes"][i]["epochs"].as_u64()).sum();
            let full: u64 = in_space.iter().filter_map(|r| r["epochs"].as_u64()).sum();
            md += &format!("| {space} | {p} | {same} of {} | {trained} / {full} |\n", in_space.len());
        }
    }
    println!("{md}");
    let studies = args.out_dir.join("studies");
    let value = json!({"cells": rows, "provenance": provenance(elapsed_s(), json!({}))});
    write_file_atomic(&studies.join("patience.json"), serde_json::to_string_pretty(&value)?.as_bytes())?;
    write_file_atomic(&studies.join("patience.md"), md.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{replay, validation_history};

    #[test]
    fn replay_stops_p_epochs_after_the_best() {
        let history = [5.0, 4.0, 4.5, 4.2, 3.9, 4.0, 4.1, 4.0, 3.0];
        // P = 2: best 4.0 at epoch 1; epochs 2 and 3 are no better, so 4 epochs are trained and
        // the later 3.9 is never seen.
        assert_eq!(replay(&history, 2), (1, 4));
        // P = 3: epochs 2, 3 do not improve, epoch 4 does; then 5, 6, 7 do not → 8 epochs.
        assert_eq!(replay(&history, 3), (4, 8));
        // P = 4 reaches the late best at epoch 8.
        assert_eq!(replay(&history, 4), (8, 9));
    }

    #[test]
    fn a_null_metric_reads_as_nan_and_is_never_the_selected_epoch() {
        let record = serde_json::json!({"history": [{"val": 2.0}, {"val": null}, {"val": 1.5}, {"val": null}]});
        let path = std::path::Path::new("cells/x/run/latest/state.json");
        let history = validation_history(&record, path).expect("null is a non-finite metric");
        assert!(history[0] == 2.0 && history[1].is_nan() && history[2] == 1.5 && history[3].is_nan());
        assert_eq!(replay(&history, 1), (0, 2), "NaN does not improve, so P = 1 stops after it");
        assert_eq!(replay(&history, 2), (2, 4));
        let text = serde_json::json!({"history": [{"val": "x"}]});
        let error = validation_history(&text, path).expect_err("not a number").to_string();
        assert!(error.contains("cells/x/run/latest/state.json"), "{error}");
    }
}
