//! Studies around Table 2's cells, each written to `results/studies/` with its provenance.
//!
//! - `epochs`: how much a cell's test metrics move from epoch to epoch. The cell's training is
//!   repeated with every epoch's weights kept, checked to retrace the cell, and each epoch from
//!   `--from` on is tested. It measures how far the single selected checkpoint that a paper
//!   reports could lie from a run's typical epoch.
//! - `batching`: an ET cell trained again under another batching regime, beside the cell.
//! - `retrain`: a cell trained again with some config keys changed (`--set`), beside the cell.
//! - `sdd-tracks`: the finished SDD cells tested on every TrajNet test track (windows of at least
//!   one pedestrian) beside the reference's windows of at least two, which keep fewer tracks.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use et_metrics::PedMetrics;
use et_train::{RunOptions, Space, TrainConfig, load_trained, train};
use serde_json::{Value, json};

use crate::provenance::{invocation, provenance};
use et_fs::write_file_atomic;

/// Options of `cargo xtask study epochs`.
#[derive(clap::Args)]
pub struct EpochsArgs {
    /// The Table 2 cell to retrace, e.g. `stgcnn-euclidean-univ-s0`.
    #[arg(long)]
    cell: String,
    /// First epoch to test.
    #[arg(long, default_value_t = 0)]
    from: usize,
    /// Where the cells are and the study goes (`<out_dir>/studies/epochs-<cell>.{json,md}`).
    #[arg(long, default_value = "results")]
    out_dir: PathBuf,
    /// Where the retraced run keeps its per-epoch weights (resumable, not committed).
    #[arg(long, default_value = "runs/studies")]
    runs_dir: PathBuf,
}

/// Quantiles of a sample (nearest rank).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Spearman rank correlation (no ties expected in float metrics).
fn spearman(a: &[f64], b: &[f64]) -> f64 {
    let ranks = |v: &[f64]| {
        let mut order: Vec<usize> = (0..v.len()).collect();
        order.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
        let mut rank = vec![0.0; v.len()];
        for (r, &i) in order.iter().enumerate() {
            rank[i] = r as f64;
        }
        rank
    };
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let mean = (n - 1.0) / 2.0;
    let cov: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - mean) * (y - mean)).sum();
    let var: f64 = ra.iter().map(|x| (x - mean).powi(2)).sum();
    cov / var
}

/// A finished cell's record and its training config.
fn read_cell(out_dir: &std::path::Path, name: &str) -> Result<(Value, TrainConfig)> {
    let path = out_dir.join("cells").join(name).join("cell.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("{}: cannot read", path.display()))?;
    let cell: Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let config = serde_json::from_value(cell["config"].clone())
        .with_context(|| format!("{}: `config` is not a training config", path.display()))?;
    Ok((cell, config))
}

pub fn run_epochs(args: &EpochsArgs) -> Result<()> {
    let started = std::time::Instant::now();
    let (cell, config) = read_cell(&args.out_dir, &args.cell)?;
    let dir = args.runs_dir.join(&args.cell);
    eprintln!("{}: retracing {} epochs with every epoch kept in {}", args.cell, config.num_epochs, dir.display());
    let options = RunOptions {
        keep_epochs: true,
        progress: true,
        provenance: invocation(),
        state_cache: Some(crate::cells::STATE_CACHE.into()),
        ..RunOptions::default()
    };
    let summary = train(&config, &dir, &options)?;
    // The kept epochs only speak for the cell if the retraced run is the same run. (Up to the
    // last bit: cells resumed before serde_json parsed floats exactly carry a 1-ulp error.)
    let same_value = cell["best_val"].as_f64().is_some_and(|v| (v - summary.best_val).abs() <= 1e-12 * v.abs());
    let retraces = cell["best_epoch"].as_u64() == Some(summary.best_epoch as u64) && same_value;
    if !retraces {
        bail!(
            "{}: the retraced run selected epoch {} (validation {}), the cell epoch {} ({}); not the same run",
            args.cell,
            summary.best_epoch,
            summary.best_val,
            cell["best_epoch"],
            cell["best_val"]
        );
    }
    let latest: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("latest/state.json"))?)?;
    let history = latest["history"].as_array().cloned().unwrap_or_default();
    let mut rows = Vec::new();
    for epoch in args.from..summary.epochs {
        let snapshot = dir.join("epochs").join(format!("{epoch:03}"));
        let metrics = load_trained(&snapshot, options.device)?.test(None)?.mean();
        let val = history.get(epoch).and_then(|h| h["val"].as_f64());
        eprintln!(
            "epoch {epoch:3}: val {:>9.5}  ADE {:.3}  FDE {:.3}",
            val.unwrap_or(f64::NAN),
            metrics.ade,
            metrics.fde
        );
        rows.push(json!({"epoch": epoch, "val": val, "ade": metrics.ade, "fde": metrics.fde,
            "tcc": metrics.tcc, "col": metrics.col}));
    }
    if rows.is_empty() {
        bail!("--from {} leaves no epoch to test (the run has {})", args.from, summary.epochs);
    }
    let column = |key: &str| rows.iter().map(|r| r[key].as_f64().unwrap_or(f64::NAN)).collect::<Vec<f64>>();
    let spread = |values: &[f64]| {
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        json!({"min": sorted[0], "q10": quantile(&sorted, 0.1), "median": quantile(&sorted, 0.5),
            "q90": quantile(&sorted, 0.9), "max": sorted[sorted.len() - 1]})
    };
    let (ade, fde, val) = (column("ade"), column("fde"), column("val"));
    let summary_json = json!({
        "epochs_tested": rows.len(),
        "selected": {"epoch": summary.best_epoch, "ade": cell["ade"], "fde": cell["fde"]},
        "ade": spread(&ade),
        "fde": spread(&fde),
        "spearman_val_test_fde": spearman(&val, &fde),
    });
    let study = json!({
        "cell": args.cell,
        "from_epoch": args.from,
        "summary": summary_json,
        "epochs": rows,
        "config": cell["config"],
        "trained_by": latest["invocations"],
        "provenance": provenance(started.elapsed().as_secs_f64(), json!({})),
    });
    let out = args.out_dir.join("studies");
    let s = &study["summary"];
    let line = |key: &str| {
        let q = &s[key];
        format!(
            "| {key} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
            s["selected"][key].as_f64().unwrap_or(f64::NAN),
            q["min"].as_f64().unwrap_or(f64::NAN),
            q["q10"].as_f64().unwrap_or(f64::NAN),
            q["median"].as_f64().unwrap_or(f64::NAN),
            q["q90"].as_f64().unwrap_or(f64::NAN),
            q["max"].as_f64().unwrap_or(f64::NAN)
        )
    };
    let md = format!(
        "# Test metrics per epoch: {} (epochs {}–{})\n\n`{}` at {}; the selected checkpoint is epoch {}. \
         Spearman correlation of validation metric and test FDE over these epochs: {:.2}.\n\n\
         | metric | selected | min | 10 % | median | 90 % | max |\n|---|---|---|---|---|---|---|\n{}\n{}\n",
        args.cell,
        args.from,
        summary.epochs - 1,
        study["provenance"]["command"].as_str().unwrap_or(""),
        study["provenance"]["commit"].as_str().unwrap_or(""),
        summary.best_epoch,
        s["spearman_val_test_fde"].as_f64().unwrap_or(f64::NAN),
        line("ade"),
        line("fde"),
    );
    write_file_atomic(
        &out.join(format!("epochs-{}.json", args.cell)),
        serde_json::to_string_pretty(&study)?.as_bytes(),
    )?;
    write_file_atomic(&out.join(format!("epochs-{}.md", args.cell)), md.as_bytes())?;
    print!("{md}");
    Ok(())
}

/// Options of `cargo xtask study batching`.
#[derive(clap::Args)]
pub struct BatchingArgs {
    /// The ET cell to train again, e.g. `stgcnn-et-eth-s0`.
    #[arg(long)]
    cell: String,
    /// The regime to train it with.
    #[arg(long, value_parser = ["sequenced", "collated"])]
    batching: String,
    /// Where the cells are and the study goes (`<out_dir>/studies/batching-<cell>-<regime>.json`).
    #[arg(long, default_value = "results")]
    out_dir: PathBuf,
    /// Where the run is trained (resumable, not committed).
    #[arg(long, default_value = "runs/studies")]
    runs_dir: PathBuf,
}

pub fn run_batching(args: &BatchingArgs) -> Result<()> {
    let (_, config) = read_cell(&args.out_dir, &args.cell)?;
    if config.space != Space::Et {
        bail!("{}: batching regimes apply to ET-space cells", args.cell);
    }
    let retrain = RetrainArgs {
        cell: args.cell.clone(),
        set: json!({"batching": args.batching}).to_string(),
        name: args.batching.clone(),
        out_dir: args.out_dir.clone(),
        runs_dir: args.runs_dir.clone(),
        state_cache: crate::cells::STATE_CACHE.into(),
    };
    retrain_study("batching", &retrain)
}

/// Options of `cargo xtask study retrain`.
#[derive(clap::Args)]
pub struct RetrainArgs {
    /// The finished cell to train again, e.g. `sgcn-et-noanchors-univ-s0-p20`.
    #[arg(long)]
    cell: String,
    /// What to change, as a JSON object whose keys replace the cell config's, e.g.
    /// `{"loss_weights": {"coeff": 0, "ade": 1, "fde": 1}}`.
    #[arg(long)]
    set: String,
    /// The variant's name: its run is `<runs_dir>/<cell>-<name>`, its study
    /// `<out_dir>/studies/retrain-<cell>-<name>.json`.
    #[arg(long)]
    name: String,
    /// Where the cells are and the study goes.
    #[arg(long, default_value = "results")]
    out_dir: PathBuf,
    /// Where the run is trained (resumable, not committed).
    #[arg(long, default_value = "runs/studies")]
    runs_dir: PathBuf,
    /// Where fitted ET states are cached (shared with the cells).
    #[arg(long, default_value = crate::cells::STATE_CACHE)]
    state_cache: PathBuf,
}

pub fn run_retrain(args: &RetrainArgs) -> Result<()> {
    retrain_study("retrain", args)
}

/// Trains `args.cell` again with `args.set` merged into its config (resuming), tests the selected
/// checkpoint and writes `<out_dir>/studies/<study>-<cell>-<name>.json` beside the cell's metrics.
fn retrain_study(study: &str, args: &RetrainArgs) -> Result<()> {
    if args.name.is_empty() || !args.name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-') {
        bail!("--name {:?}: expected lowercase letters, digits and dashes", args.name);
    }
    let changes: Value = serde_json::from_str(&args.set).with_context(|| format!("--set {:?}: not JSON", args.set))?;
    let Value::Object(changes_map) = &changes else {
        bail!("--set {:?}: expected a JSON object of config keys", args.set);
    };
    let (cell, config) = read_cell(&args.out_dir, &args.cell)?;
    let mut merged = serde_json::to_value(&config)?;
    for (key, value) in changes_map {
        merged[key] = value.clone();
    }
    let config: TrainConfig = serde_json::from_value(merged)
        .with_context(|| format!("--set {}: not a training config once merged into {}'s", args.set, args.cell))?;
    let config = config.validated().with_context(|| format!("--set {}", args.set))?;
    let name = format!("{}-{}", args.cell, args.name);
    let path = args.out_dir.join("studies").join(format!("{study}-{name}.json"));
    let started = std::time::Instant::now();
    let dir = args.runs_dir.join(&name);
    eprintln!("{name}: training {} epochs in {} (resumes if interrupted)", config.num_epochs, dir.display());
    let options = RunOptions {
        progress: true,
        provenance: invocation(),
        state_cache: Some(args.state_cache.clone()),
        ..RunOptions::default()
    };
    let summary = train(&config, &dir, &options)?;
    if !summary.finished {
        bail!("{name}: stopped after {} of {} epochs; rerun to resume", summary.epochs, config.num_epochs);
    }
    let metrics = load_trained(&dir.join("best"), options.device)?.test(None)?.mean();
    let latest: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("latest/state.json"))?)?;
    let history = latest["history"].as_array().cloned().unwrap_or_default();
    let mean_of = |key: &str| history.iter().filter_map(|h| h[key].as_f64()).sum::<f64>() / history.len().max(1) as f64;
    let record = json!({
        "cell": args.cell,
        "set": changes,
        "this": {"ade": metrics.ade, "fde": metrics.fde, "tcc": metrics.tcc, "col": metrics.col,
            "best_epoch": summary.best_epoch, "best_val": summary.best_val, "epochs": summary.epochs,
            "train_seconds_per_epoch": mean_of("train_seconds"), "steps_per_epoch": mean_of("steps")},
        "cell_metrics": {"ade": cell["ade"], "fde": cell["fde"], "tcc": cell["tcc"], "col": cell["col"],
            "best_epoch": cell["best_epoch"], "best_val": cell["best_val"],
            "train_seconds_per_epoch": cell["train_seconds_per_epoch"]},
        "config": serde_json::to_value(&config)?,
        "trained_by": latest["invocations"],
        "provenance": provenance(started.elapsed().as_secs_f64(), json!({})),
    });
    write_file_atomic(&path, serde_json::to_string_pretty(&record)?.as_bytes())?;
    println!(
        "{name}: ADE {:.3} FDE {:.3} (cell {:.3} / {:.3}), best epoch {} of {}, {:.2} s per epoch → {}",
        metrics.ade,
        metrics.fde,
        cell["ade"].as_f64().unwrap_or(f64::NAN),
        cell["fde"].as_f64().unwrap_or(f64::NAN),
        summary.best_epoch,
        summary.epochs,
        mean_of("train_seconds"),
        path.display()
    );
    Ok(())
}

/// Options of `cargo xtask study sdd-tracks`.
#[derive(clap::Args)]
pub struct SddTracksArgs {
    /// Where the cells are and the study goes (`<out_dir>/studies/sdd-tracks.{json,md}`).
    #[arg(long, default_value = "results")]
    out_dir: PathBuf,
}

/// Tests the best checkpoint of every finished SDD cell on the test windows of at least 2
/// pedestrians (the reference's cutter, the cells' own test) and of at least 1 (every TrajNet
/// track, which the SDD literature evaluates: each track is a pre-cut 20-step chunk, in one
/// window of its own frames), and writes both beside each other.
///
/// A cell whose weights are not on this machine (a clone holds the MLP and transformer cells'
/// records, not their weights) keeps its row from the study's previous `sdd-tracks.json`, with
/// the commit and date it was tested at, and the report says so; a cell with neither is listed
/// as untested. Each row records when it was tested.
pub fn run_sdd_tracks(args: &SddTracksArgs) -> Result<()> {
    let started = std::time::Instant::now();
    let cells_dir = args.out_dir.join("cells");
    let mut names: Vec<String> = std::fs::read_dir(&cells_dir)
        .with_context(|| format!("{}", cells_dir.display()))?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|name| crate::cells::Cell::parse(name).is_ok_and(|c| c.dataset == "sdd"))
        .filter(|name| cells_dir.join(name).join("cell.json").exists())
        .collect();
    names.sort();
    if names.is_empty() {
        bail!("no finished SDD cell in {}", cells_dir.display());
    }
    let out = args.out_dir.join("studies");
    let previous = previous_rows(&out.join("sdd-tracks.json"))?;
    let this_run = json!({"commit": invocation()["commit"], "date": crate::provenance::now()});
    let (mut rows, mut kept, mut untested) = (Vec::new(), Vec::new(), Vec::new());
    for name in &names {
        let best = cells_dir.join(name).join("run/best");
        if !best.join("weights.safetensors").exists() {
            match previous.iter().find(|row| row["cell"] == name.as_str()) {
                Some(row) => {
                    kept.push(format!("{name} (tested at {})", short_commit(&row["tested"])));
                    rows.push(row.clone());
                }
                None => untested.push(name.clone()),
            }
            continue;
        }
        let trained = load_trained(&best, tch::Device::Cpu)?;
        let mut by_min_peds = Vec::new();
        for min_peds in [2, 1] {
            let split = trained.test_split_with(None, min_peds)?;
            let mut all = PedMetrics::default();
            for scene in trained.predictions_on(&split, trained.config.seed, None)? {
                all.extend(scene.metrics()?);
            }
            let mean = all.mean();
            by_min_peds.push(json!({"min_peds": min_peds, "peds": all.len(), "scenes": split.scenes.len(),
                "ade": mean.ade, "fde": mean.fde, "tcc": mean.tcc, "col": mean.col}));
        }
        rows.push(json!({"cell": name, "tests": by_min_peds, "tested": this_run}));
    }
    let md = sdd_tracks_report(&rows, &kept, &untested);
    println!("{md}");
    let value = json!({"rows": rows, "untested": untested,
                       "provenance": provenance(started.elapsed().as_secs_f64(), json!({}))});
    write_file_atomic(&out.join("sdd-tracks.json"), serde_json::to_string_pretty(&value)?.as_bytes())?;
    write_file_atomic(&out.join("sdd-tracks.md"), md.as_bytes())?;
    Ok(())
}

/// The rows of a previous `sdd-tracks.json`, each with the `tested` commit and date (rows from
/// before rows carried them take the file's provenance); none where there is no file.
fn previous_rows(path: &std::path::Path) -> Result<Vec<Value>> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(Vec::new()) };
    let study: Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let rows = study["rows"].as_array().with_context(|| format!("{}: no \"rows\" list", path.display()))?;
    let file_run = json!({"commit": study["provenance"]["commit"], "date": study["provenance"]["date"]});
    Ok(rows
        .iter()
        .map(|row| {
            let mut row = row.clone();
            if row["tested"].is_null() {
                row["tested"] = file_run.clone();
            }
            row
        })
        .collect())
}

/// The first 10 hex digits of a `tested` record's commit.
fn short_commit(tested: &Value) -> &str {
    let commit = tested["commit"].as_str().unwrap_or("an unknown commit");
    commit.get(..10).unwrap_or(commit)
}

/// The study's markdown: one line per row, then the rows kept from an earlier run and the cells
/// tested in neither.
fn sdd_tracks_report(rows: &[Value], kept: &[String], untested: &[String]) -> String {
    let mut md = String::from(
        "# SDD: the reference's test windows against every TrajNet test track\n\nProduced by `cargo xtask study \
         sdd-tracks`. Each finished SDD cell's best checkpoint, tested twice: on the windows the reference's \
         cutter keeps (at least 2 pedestrians present throughout, the cells' and Table 2's test) and on the \
         windows of at least 1 pedestrian, which hold every test track (TrajNet's tracks are pre-cut 20-step \
         chunks). ADE/FDE in pixels, best of 20 for every model (the Euclidean PECNet's own protocol, which \
         Table 2 reports for it, is not used here); COL counts collisions with the other pedestrians of the \
         same window.\n\n\
         | cell | peds (≥ 2) | ADE | FDE | COL | peds (≥ 1) | ADE | FDE | COL | tested at |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
    );
    for row in rows {
        md += &format!("| {} |", row["cell"].as_str().unwrap_or("?"));
        for r in row["tests"].as_array().map_or(&[][..], Vec::as_slice) {
            let number = |key: &str| r[key].as_f64().unwrap_or(f64::NAN);
            md += &format!(" {} | {:.2} | {:.2} | {:.3} |", r["peds"], number("ade"), number("fde"), number("col"));
        }
        md += &format!(" {} |\n", short_commit(&row["tested"]));
    }
    if !kept.is_empty() {
        md += &format!(
            "\nNot tested again here, their weights not being on this machine (rows kept from the study's earlier \
             run): {}.\n",
            kept.join(", ")
        );
    }
    if !untested.is_empty() {
        md += &format!("\nUntested (no weights here and no earlier row): {}.\n", untested.join(", "));
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cells folder holding one finished-looking ET-STGCNN zara1 cell whose recipe is 1 epoch.
    fn one_epoch_cell() -> (tempfile::TempDir, &'static str) {
        let root = tempfile::tempdir().expect("tempdir");
        let name = "stgcnn-et-zara1-s5";
        let config = TrainConfig { dataset: "zara1".into(), num_epochs: 1, seed: 5, ..TrainConfig::default() };
        let record = json!({"config": config, "ade": 0.5, "fde": 1.0, "best_epoch": 0});
        let dir = root.path().join("cells").join(name);
        std::fs::create_dir_all(&dir).expect("creates");
        std::fs::write(dir.join("cell.json"), record.to_string()).expect("writes");
        (root, name)
    }

    #[test]
    fn sdd_tracks_keeps_the_rows_of_cells_without_weights_and_names_the_untested() {
        let root = tempfile::tempdir().expect("tempdir");
        let config = TrainConfig { dataset: "sdd".into(), ..TrainConfig::default() };
        for name in ["pecnet-et-sdd-s0", "lbebm-et-sdd-s0"] {
            let best = root.path().join("cells").join(name).join("run/best");
            std::fs::create_dir_all(&best).expect("creates");
            std::fs::write(best.join("state.json"), "{}").expect("writes");
            let record = json!({"config": config, "ade": 8.0, "fde": 13.0});
            std::fs::write(root.path().join("cells").join(name).join("cell.json"), record.to_string()).expect("writes");
        }
        let studies = root.path().join("studies");
        std::fs::create_dir_all(&studies).expect("creates");
        let tests = json!([{"min_peds": 2, "peds": 1357, "ade": 7.98, "fde": 13.24, "col": 0.339},
                           {"min_peds": 1, "peds": 2829, "ade": 8.58, "fde": 14.24, "col": 0.163}]);
        let earlier = json!({"rows": [{"cell": "pecnet-et-sdd-s0", "tests": tests}],
                             "provenance": {"commit": "fbaaf19d23172caf", "date": "2026-12-17T01:25:06Z"}});
        std::fs::write(studies.join("sdd-tracks.json"), earlier.to_string()).expect("writes");
        run_sdd_tracks(&SddTracksArgs { out_dir: root.path().to_path_buf() }).expect("runs");
        let written: Value =
            serde_json::from_str(&std::fs::read_to_string(studies.join("sdd-tracks.json")).expect("reads"))
                .expect("json");
        let rows = written["rows"].as_array().expect("rows");
        assert_eq!(rows.len(), 1, "{written}");
        assert_eq!(rows[0]["tests"], tests, "the earlier measurement, unchanged");
        assert_eq!(rows[0]["tested"]["commit"], "fbaaf19d23172caf", "with the commit it was measured at");
        assert_eq!(written["untested"], json!(["lbebm-et-sdd-s0"]));
        let md = std::fs::read_to_string(studies.join("sdd-tracks.md")).expect("reads");
        assert!(
            md.contains(
                "| pecnet-et-sdd-s0 | 1357 | 7.98 | 13.24 | 0.339 | 2829 | 8.58 | 14.24 | 0.163 | fbaaf19d23 |"
            ),
            "{md}"
        );
        assert!(
            md.contains("rows kept from the study's earlier run): pecnet-et-sdd-s0 (tested at fbaaf19d23)"),
            "{md}"
        );
        assert!(md.contains("Untested (no weights here and no earlier row): lbebm-et-sdd-s0."), "{md}");
    }

    fn retrain_args(root: &std::path::Path, cell: &str, set: &str, name: &str) -> RetrainArgs {
        RetrainArgs {
            cell: cell.into(),
            set: set.into(),
            name: name.into(),
            out_dir: root.to_path_buf(),
            runs_dir: root.join("runs"),
            state_cache: root.join("cache"),
        }
    }

    #[test]
    fn a_retrained_cell_records_its_change_beside_the_cell_and_bad_changes_are_refused() {
        let (root, cell) = one_epoch_cell();
        let refused = [
            (r#"{"loss_weights": {"coeff": 0, "ade": 1, "fde": 1}}"#, "Bad Name", "--name"),
            ("[1, 2]", "x", "JSON object"),
            (r#"{"los_weights": {}}"#, "x", "los_weights"),
            (r#"{"loss_weights": {"coeff": -1, "ade": 1, "fde": 1}}"#, "x", "coeff"),
        ];
        for (set, name, expected) in refused {
            let error = run_retrain(&retrain_args(root.path(), cell, set, name)).expect_err(set);
            assert!(format!("{error:#}").contains(expected), "{set}: {error:#}");
        }
        let set = r#"{"loss_weights": {"coeff": 0.0, "ade": 1.0, "fde": 1.0}}"#;
        run_retrain(&retrain_args(root.path(), cell, set, "no-coeff")).expect("trains and tests");
        let path = root.path().join("studies").join(format!("retrain-{cell}-no-coeff.json"));
        let study: Value = serde_json::from_str(&std::fs::read_to_string(&path).expect("written")).expect("json");
        assert_eq!(study["set"], serde_json::from_str::<Value>(set).expect("json"));
        assert_eq!(study["config"]["loss_weights"]["coeff"], 0.0);
        assert_eq!(study["cell_metrics"]["fde"], 1.0);
        assert!(study["this"]["fde"].as_f64().is_some_and(|f| f > 0.0 && f != 1.0), "{}", study["this"]);
    }

    #[test]
    fn spearman_is_one_for_monotone_and_minus_one_for_reversed_pairs() {
        let a = [0.1, 0.5, 0.3, 0.9];
        assert!((spearman(&a, &[1.0, 7.0, 2.0, 8.0]) - 1.0).abs() < 1e-12);
        assert!((spearman(&a, &[4.0, -1.0, 0.0, -3.0]) + 1.0).abs() < 1e-12);
    }

    #[test]
    fn quantiles_pick_the_nearest_rank() {
        let sorted: Vec<f64> = (0..11).map(f64::from).collect();
        assert_eq!((quantile(&sorted, 0.0), quantile(&sorted, 0.1), quantile(&sorted, 0.5)), (0.0, 1.0, 5.0));
        assert_eq!(quantile(&sorted, 1.0), 10.0);
    }
}
