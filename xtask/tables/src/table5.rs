//! Table 5: every test pedestrian ("All") against the non-linear ones only ("NL", the loader's
//! flag: a quadratic fit to the 12 future steps leaves summed squared residuals ≥ 0.02), in
//! Euclidean and ET space, with the Diff rows (All − NL). No training: each finished cell's
//! selected checkpoint is tested once and both rows come from the same predictions.
//!
//! Also the machinery Table 6 shares: which cells a backbone's ablation reads, the grid of
//! (space, row, scene) values with their AVG and Diff, and the report beside the paper.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use et_metrics::PedMetrics;
use et_train::{Space, Trained, load_trained};
use serde_json::{Value, json};

use crate::cells::{Cell, Variant, check_backbones, check_datasets, mean_std, space_name};
use crate::paper::{self, AblationRow, SCENES, tolerance};
use crate::provenance::{command_line, provenance};
use crate::table2::{cells_finished, cells_table};
use et_fs::write_file_atomic;

/// A patience for the Euclidean cells: `none` (the full recipe) or a positive integer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Patience(pub Option<usize>);

pub(crate) fn parse_patience(text: &str) -> Result<Patience, String> {
    if text == "none" {
        return Ok(Patience(None));
    }
    match text.parse::<usize>() {
        Ok(p) if p > 0 => Ok(Patience(Some(p))),
        _ => Err(format!("{text:?}: expected none or a positive integer")),
    }
}

/// Options Tables 5 and 6 share: which cells, where, and how to report.
#[derive(clap::Args, Clone, Debug)]
pub struct AblationArgs {
    /// The backbone, a registry name (the paper's Tables 5 and 6 are SGCN's; other backbones
    /// are printed beside the paper's SGCN rows for reference).
    #[arg(long, default_value = "sgcn")]
    pub backbone: String,
    /// Scenes, comma-separated (AVG needs all five).
    #[arg(long, value_delimiter = ',', default_value = "eth,hotel,univ,zara1,zara2")]
    pub datasets: Vec<String>,
    /// The cells' training seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Read the cells trained with this early-stopping patience (`…-p<P>`); unset: the
    /// full-recipe cells.
    #[arg(long)]
    pub patience: Option<usize>,
    /// The Euclidean cells' patience where it differs from `--patience` (`none` or P).
    #[arg(long, value_parser = parse_patience)]
    pub euclidean_patience: Option<Patience>,
    /// cpu, or cuda where a CUDA libtorch and a GPU exist.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Which snapshot of each finished cell to test: `best` (the selected checkpoint, what the
    /// tables report) or `latest` (the last epoch trained: how much the choice of checkpoint
    /// moves a row; not written into the default results/).
    #[arg(long, default_value = "best", value_parser = ["best", "latest"])]
    pub snapshot: String,
    /// Test only the first N scenes of each test split (quick checks: not the paper's protocol,
    /// and said so in the table; not written into the default results/).
    #[arg(long)]
    pub scene_limit: Option<usize>,
    /// Only print the table (results/ is left as it is).
    #[arg(long)]
    pub report_only: bool,
    /// Where the cells are read from (`<out-dir>/cells`, never written) and the table goes.
    #[arg(long, default_value = "results")]
    pub out_dir: PathBuf,
}

/// The two spaces in the paper's row order.
pub const SPACES: [Space; 2] = [Space::Euclidean, Space::Et];

impl AblationArgs {
    /// Checks the names and the write target.
    pub fn check(&self) -> Result<()> {
        check_backbones(std::slice::from_ref(&self.backbone))?;
        check_datasets(&self.datasets)?;
        let default_out = !self.report_only && self.out_dir == Path::new("results");
        if self.scene_limit.is_some() && default_out {
            bail!("--scene-limit: only with --report-only or another --out-dir (results/ holds the full tables)");
        }
        if self.snapshot != "best" && default_out {
            bail!("--snapshot {}: only with --report-only or another --out-dir", self.snapshot);
        }
        Ok(())
    }

    /// The cell of one space and scene.
    pub fn cell(&self, space: Space, dataset: &str) -> Cell {
        let patience = match (space, self.euclidean_patience) {
            (Space::Euclidean, Some(Patience(p))) => p,
            _ => self.patience,
        };
        Cell {
            backbone: self.backbone.clone(),
            space,
            dataset: dataset.into(),
            seed: self.seed,
            patience,
            variant: Variant::Model,
        }
    }

    /// The finished cells asked for (with their `cell.json`) and the names of the others.
    pub fn cells(&self) -> Result<(FinishedCells, Vec<String>)> {
        let cells_dir = self.out_dir.join("cells");
        let (mut finished, mut missing) = (Vec::new(), Vec::new());
        for space in SPACES {
            for dataset in &self.datasets {
                let cell = self.cell(space, dataset);
                match cell.finished(&cells_dir)? {
                    Some(record) => finished.push((cell, record)),
                    None => missing.push(cell.name()),
                }
            }
        }
        Ok((finished, missing))
    }

    /// A cell's selected checkpoint (`run/best`, or `run/latest` with `--snapshot latest`), on
    /// one thread as the cells train (`load_trained`).
    pub fn load(&self, cell: &Cell) -> Result<Trained> {
        let dir = self.out_dir.join("cells").join(cell.name()).join("run").join(&self.snapshot);
        load_trained(&dir, et_train::device(&self.device)?).with_context(|| cell.name())
    }

    /// `<out-dir>/<table>` for SGCN (the paper's), `<out-dir>/<table>-<backbone>` otherwise.
    pub fn path(&self, table: &str) -> PathBuf {
        if self.backbone == "sgcn" {
            self.out_dir.join(table)
        } else {
            self.out_dir.join(format!("{table}-{}", self.backbone))
        }
    }
}

/// Mean ADE and FDE of some pedestrians.
pub fn ade_fde(metrics: &PedMetrics) -> [f64; 2] {
    let m = metrics.mean();
    [m.ade, m.fde]
}

/// Values of the ablation tables by (space, row label, scene): one `[ADE, FDE]` per repeat (one
/// for a deterministic row, one per noise seed for Table 6's noisy rows).
#[derive(Default, Debug)]
pub struct Grid {
    values: BTreeMap<(String, String, String), Vec<[f64; 2]>>,
}

impl Grid {
    /// Sets an entry.
    pub fn insert(&mut self, space: &str, row: &str, scene: &str, values: Vec<[f64; 2]>) {
        self.values.insert((space.into(), row.into(), scene.into()), values);
    }

    /// An entry; `avg` is the mean over the five scenes, repeat by repeat, once all five exist
    /// with the same number of repeats.
    pub fn get(&self, space: &str, row: &str, scene: &str) -> Option<Vec<[f64; 2]>> {
        if scene != "avg" {
            return self.values.get(&(space.into(), row.into(), scene.into())).cloned();
        }
        let scenes: Option<Vec<Vec<[f64; 2]>>> = SCENES.iter().map(|s| self.get(space, row, s)).collect();
        let scenes = scenes?;
        let n = scenes[0].len();
        if scenes.iter().any(|v| v.len() != n) {
            return None;
        }
        Some(
            (0..n)
                .map(|i| {
                    let mean = |m: usize| scenes.iter().map(|v| v[i][m]).sum::<f64>() / scenes.len() as f64;
                    [mean(0), mean(1)]
                })
                .collect(),
        )
    }

    /// `a − b`, repeat by repeat (a single value pairs with every repeat of the other).
    pub fn diff(&self, space: &str, a: &str, b: &str, scene: &str) -> Option<Vec<[f64; 2]>> {
        let (a, b) = (self.get(space, a, scene)?, self.get(space, b, scene)?);
        let n = a.len().max(b.len());
        if (a.len() != n && a.len() != 1) || (b.len() != n && b.len() != 1) {
            return None;
        }
        let at = |v: &[[f64; 2]], i: usize| if v.len() == 1 { v[0] } else { v[i] };
        Some((0..n).map(|i| [at(&a, i)[0] - at(&b, i)[0], at(&a, i)[1] - at(&b, i)[1]]).collect())
    }
}

/// Mean (and sample std when there are several repeats) of ADE and FDE.
pub fn summary(values: &[[f64; 2]]) -> [(f64, f64); 2] {
    let of = |m: usize| mean_std(&values.iter().map(|v| v[m]).collect::<Vec<_>>());
    [of(0), of(1)]
}

/// `0.355/0.592`, or `0.355±0.004/0.592±0.006` over several repeats.
pub fn format_values(values: &[[f64; 2]]) -> String {
    let [a, f] = summary(values);
    if values.len() > 1 {
        format!("{:.3}±{:.3}/{:.3}±{:.3}", a.0, a.1, f.0, f.1)
    } else {
        format!("{:.3}/{:.3}", a.0, f.0)
    }
}

/// One row of an ablation table: its label in ours and the paper's values to set beside it.
pub struct Row {
    /// As printed (`All`, `NL`, `Diff`; `-`, `0.02`, …).
    pub label: String,
    /// The paper's row for this backbone, if it has one.
    pub paper: Option<[(f64, f64); 6]>,
    /// Whether `paper` is another backbone's (SGCN's Diff beside another backbone's): shown
    /// marked as such, its Δ not held to the band.
    pub indicative: bool,
}

/// The rows of a table: the paper's own for SGCN; for another backbone its clean test from
/// Table 2 (`clean` row) and SGCN's Diff as an indicative reference.
pub fn table_rows(table: &[AblationRow], backbone: &str, space: &str, labels: &[String], clean: &str) -> Vec<Row> {
    labels
        .iter()
        .map(|label| {
            let (paper, indicative) = if backbone == "sgcn" {
                (paper_row(table, space, label), false)
            } else if label == clean {
                (paper_clean(backbone, space), false)
            } else if label == "Diff" {
                (paper_row(table, space, label), true)
            } else {
                (None, false)
            };
            Row { label: label.clone(), paper, indicative }
        })
        .collect()
}

/// The paper's row of a table for a space and label.
pub fn paper_row(rows: &[AblationRow], space: &str, label: &str) -> Option<[(f64, f64); 6]> {
    rows.iter().find(|r| r.space == space && r.label == label).map(|r| r.values)
}

/// The paper's clean-test ADE/FDE of a non-SGCN backbone (its Table 2, two decimals as Tables 5
/// and 6 print them), if the paper has the backbone.
pub fn paper_clean(backbone: &str, space: &str) -> Option<[(f64, f64); 6]> {
    let rows = paper::table2(backbone)?;
    let mut values = [(0.0, 0.0); 6];
    for (v, row) in values.iter_mut().zip(rows.iter()) {
        let m = if space == "et" { row.et } else { row.euclidean };
        *v = (m[0], m[1]);
    }
    Some(values)
}

/// The markdown of one table: per space, the rows ours / paper over the scenes and AVG, then the
/// Δ (ours − paper) of every entry that has a paper value, ✓ within the band.
pub fn grid_markdown(grid: &Grid, rows: &dyn Fn(&str) -> Vec<Row>, datasets: &[String]) -> String {
    let columns: Vec<&str> =
        SCENES.iter().copied().filter(|s| datasets.iter().any(|d| d == s)).chain(["avg"]).collect();
    let header = |first: &str| {
        let mut h = format!("| space | {first} |");
        for c in &columns {
            h += &format!(" {} |", c.to_uppercase());
        }
        h + "\n|---|---|" + &"---|".repeat(columns.len()) + "\n"
    };
    let mut md = header("type");
    let mut delta = header("Δ ADE/FDE");
    for space in SPACES {
        let space = space_name(space);
        let title = if space == "et" { "ET" } else { "Euclidean" };
        for row in rows(space) {
            let values = |scene: &str| grid.get(space, &row.label, scene);
            md += &format!("| {title} | {} |", row.label);
            let mut line = format!("| {title} | {} |", row.label);
            for scene in &columns {
                let i = if *scene == "avg" { 5 } else { SCENES.iter().position(|s| s == scene).expect("a scene") };
                let ours = values(scene);
                let paper = row.paper.map(|p| p[i]);
                let whose = if row.indicative { "SGCN " } else { "" };
                md += &match (&ours, paper) {
                    (Some(v), Some(p)) => format!(" {} / {whose}{:.2}/{:.2} |", format_values(v), p.0, p.1),
                    (Some(v), None) => format!(" {} |", format_values(v)),
                    (None, Some(p)) => format!(" — / {whose}{:.2}/{:.2} |", p.0, p.1),
                    (None, None) => " — |".into(),
                };
                line += &match (&ours, paper) {
                    (Some(v), Some(p)) => {
                        let [a, f] = summary(v);
                        let (da, df) = (a.0 - p.0, f.0 - p.1);
                        let band = tolerance(space, scene);
                        let mark = if row.indicative {
                            "·"
                        } else if da.abs() <= band && df.abs() <= band {
                            "✓"
                        } else {
                            "✗"
                        };
                        format!(" {da:+.3}/{df:+.3} {mark} |")
                    }
                    _ => " |".into(),
                };
            }
            md += "\n";
            if row.paper.is_some() {
                if row.indicative {
                    line = line.replacen(&format!("| {} |", row.label), &format!("| {} vs SGCN |", row.label), 1);
                }
                delta += &(line + "\n");
            }
        }
    }
    md + "\nΔ = ours − paper (mean over repeats); ✓: ADE and FDE both within the band (±0.02 m in ET \
          space, ±0.05 m in Euclidean space); `SGCN` and `vs SGCN` (·): the paper's SGCN Diff beside another \
          backbone's, a reference, not an acceptance check.\n\n"
        + &delta
}

/// Prints a report and, with `write`, writes `<path>.md` and `<path>.json`.
pub fn finish(md: &str, value: Value, path: &Path, write: bool) -> Result<()> {
    println!("{md}");
    if write {
        write_file_atomic(&path.with_extension("json"), serde_json::to_string_pretty(&value)?.as_bytes())?;
        write_file_atomic(&path.with_extension("md"), md.as_bytes())?;
        eprintln!("wrote {}.{{md,json}}", path.display());
    }
    Ok(())
}

/// The lines every ablation report ends with: the protocol note, the missing cells, the cells'
/// own table.
pub fn report_tail(args: &AblationArgs, records: &[Value], missing: &[String]) -> String {
    let mut md = String::new();
    if args.snapshot != "best" {
        md += &format!(
            "\n**Snapshot `{}` of each cell, not its selected checkpoint** (the recorded-test check \
             does not apply).\n",
            args.snapshot
        );
    }
    if let Some(limit) = args.scene_limit {
        md += &format!(
            "\n**Quick check: only the first {limit} test scenes of each split** (not the paper's protocol).\n"
        );
    }
    md += &format!("\n{}\n", cells_finished(records.len()));
    if !missing.is_empty() {
        md += &format!("\nMissing (not finished): {}.\n", missing.join(", "));
    }
    if !records.is_empty() {
        md += &cells_table(records);
    }
    md
}

/// The paper's SGCN rows, for a report on another backbone.
pub fn paper_reference(rows: &[AblationRow], what: &str) -> String {
    let mut md = format!(
        "\nThe paper reports {what} for SGCN only; its rows, for reference (ADE/FDE):\n\n\
         | space | type | ETH | HOTEL | UNIV | ZARA1 | ZARA2 | AVG |\n|---|---|---|---|---|---|---|---|\n"
    );
    for row in rows {
        md += &format!("| {} | {} |", row.space, row.label);
        for (a, f) in row.values {
            md += &format!(" {a:.2}/{f:.2} |");
        }
        md += "\n";
    }
    md
}

/// Finished cells with their `cell.json` records.
pub type FinishedCells = Vec<(Cell, Value)>;

/// Options of `cargo xtask reproduce table5`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    ablation: AblationArgs,
}

/// What Table 5 measures on one cell: every pedestrian and the non-linear ones, from one test
/// pass of the selected checkpoint (sampling seeded with the cell's training seed, as its own
/// test was).
pub fn evaluate_cell(trained: &Trained, limit: Option<usize>) -> Result<Value> {
    let (mut all, mut nl) = (PedMetrics::default(), PedMetrics::default());
    for scene in trained.test_predictions(limit, trained.config.seed)? {
        nl.extend(scene.nonlinear_metrics()?);
        all.extend(scene.metrics()?);
    }
    let (a, n) = (all.mean(), nl.mean());
    Ok(json!({
        "pedestrians": all.len(), "nonlinear": nl.len(),
        "all": {"ade": a.ade, "fde": a.fde, "tcc": a.tcc, "col": a.col},
        "nl": {"ade": n.ade, "fde": n.fde, "tcc": n.tcc, "col": n.col},
    }))
}

/// The reference loader's non-linear counts on each test split
/// (reference-implementation.md §1.3), to check ours against.
const REFERENCE_NONLINEAR: [(&str, usize, usize); 5] =
    [("eth", 181, 147), ("hotel", 1053, 454), ("univ", 24334, 11000), ("zara1", 2253, 750), ("zara2", 5833, 1517)];

/// Tests every finished cell, then prints and (unless `--report-only`) writes the table.
pub fn run(args: &Args) -> Result<()> {
    let (md, value) = build(&args.ablation)?;
    finish(&md, value, &args.ablation.path("table5"), !args.ablation.report_only)
}

/// The report's markdown and JSON.
pub fn build(args: &AblationArgs) -> Result<(String, Value)> {
    args.check()?;
    let started = Instant::now();
    let (finished, missing) = args.cells()?;
    let mut grid = Grid::default();
    let mut evaluations = Vec::new();
    let mut counts = BTreeMap::new();
    let mut mismatches = Vec::new();
    for (cell, record) in &finished {
        let t = Instant::now();
        let trained = args.load(cell)?;
        let mut value = evaluate_cell(&trained, args.scene_limit).with_context(|| cell.name())?;
        let space = space_name(cell.space);
        let pair =
            |k: &str| [value[k]["ade"].as_f64().unwrap_or(f64::NAN), value[k]["fde"].as_f64().unwrap_or(f64::NAN)];
        let (all, nl) = (pair("all"), pair("nl"));
        grid.insert(space, "All", &cell.dataset, vec![all]);
        grid.insert(space, "NL", &cell.dataset, vec![nl]);
        grid.insert(space, "Diff", &cell.dataset, vec![[all[0] - nl[0], all[1] - nl[1]]]);
        let recorded = [record["ade"].as_f64().unwrap_or(f64::NAN), record["fde"].as_f64().unwrap_or(f64::NAN)];
        if args.scene_limit.is_none() && args.snapshot == "best" && (0..2).any(|m| (recorded[m] - all[m]).abs() > 1e-4)
        {
            mismatches.push(format!("{} (recorded {:.4}/{:.4})", cell.name(), recorded[0], recorded[1]));
        }
        counts.insert(cell.dataset.clone(), (value["pedestrians"].clone(), value["nonlinear"].clone()));
        value["cell"] = json!(cell.name());
        value["space"] = json!(space);
        value["dataset"] = json!(cell.dataset);
        value["recorded"] = json!({"ade": recorded[0], "fde": recorded[1]});
        value["seconds"] = json!((t.elapsed().as_secs_f64() * 10.0).round() / 10.0);
        eprintln!(
            "{}: All {:.3}/{:.3}, NL {:.3}/{:.3} ({:.1} s)",
            cell.name(),
            all[0],
            all[1],
            nl[0],
            nl[1],
            t.elapsed().as_secs_f64()
        );
        evaluations.push(value);
    }
    let sgcn = args.backbone == "sgcn";
    let labels: Vec<String> = ["All", "NL", "Diff"].iter().map(|l| l.to_string()).collect();
    let rows = |space: &str| table_rows(&paper::TABLE5, &args.backbone, space, &labels, "All");
    let title = et_registry::entry(&args.backbone)?.title;
    let mut md = format!(
        "# Table 5 ({title}): all versus non-linear pedestrians (ADE/FDE, m)\n\n\
         `{}`. Each entry: ours / paper. NL = only the pedestrians whose loader flag is set (a \
         quadratic fit to the 12 future x and y leaves summed squared residuals ≥ 0.02 m², the \
         official code's rule; docs/deviations.md), every metric computed on the whole scene; \
         Diff = All − NL. All and NL come from one test pass of each cell's selected checkpoint \
         (Euclidean sampling seeded with the cell's training seed, as its own test). AVG = mean of \
         the five scenes. No training. docs/ablations.md.\n\n",
        command_line()
    );
    if !sgcn {
        md += &format!(
            "The paper's Table 5 is SGCN's: for {title} only its All row has a paper value (Table 2, \
             two decimals); the Diff rows are set beside SGCN's as a reference, and the paper's SGCN \
             rows follow the table.\n\n"
        );
    }
    md += &grid_markdown(&grid, &rows, &args.datasets);
    if !counts.is_empty() {
        md += "\nPedestrians tested (non-linear among them), ours | reference loader:";
        for (scene, total, nonlinear) in REFERENCE_NONLINEAR {
            if let Some((n, nl)) = counts.get(scene) {
                md += &format!(" {} {n} ({nl}) | {total} ({nonlinear});", scene.to_uppercase());
            }
        }
        md += "\n";
    }
    if args.scene_limit.is_none() && args.snapshot == "best" && !finished.is_empty() {
        md += &if mismatches.is_empty() {
            "\nEvery All entry equals its cell's recorded test (`cell.json`) to 1e-4.\n".to_string()
        } else {
            format!("\nAll differs from the cell's recorded test by more than 1e-4: {}.\n", mismatches.join(", "))
        };
    }
    if !sgcn {
        md += &paper_reference(&paper::TABLE5, "Table 5");
    }
    let records: Vec<Value> = finished.iter().map(|(_, r)| r.clone()).collect();
    md += &report_tail(args, &records, &missing);
    let wall = started.elapsed().as_secs_f64();
    let value = json!({
        "backbone": args.backbone, "snapshot": args.snapshot, "scene_limit": args.scene_limit,
        "evaluations": evaluations,
        "missing": missing, "cells": records, "provenance": provenance(wall, json!({})),
    });
    Ok((md, value))
}

#[cfg(test)]
pub mod tests {
    use super::*;

    /// A tiny finished cell in `cells_dir`: one epoch on a few zara1 scenes, tested, with a
    /// `cell.json` as `run_cell` writes it (the fields the reports read).
    pub fn tiny_cell(cells_dir: &Path, cell: &Cell) -> Value {
        let mut config = cell.config(Some(1)).expect("recipe");
        config.batch_size = 8;
        let dir = cells_dir.join(cell.name());
        let options = et_train::RunOptions { scene_limit: Some(24), ..Default::default() };
        et_train::train(&config, &dir.join("run"), &options).expect("trains");
        let trained = load_trained(&dir.join("run/best"), tch::Device::Cpu).expect("loads");
        let m = trained.test(Some(12)).expect("tests").mean();
        let record = json!({
            "backbone": cell.backbone, "space": space_name(cell.space), "dataset": cell.dataset,
            "seed": cell.seed, "epochs": 1, "best_epoch": 0, "patience": cell.patience,
            "ade": m.ade, "fde": m.fde, "wall_s": 1.0, "train_seconds_per_epoch": 1.0, "commit": "test",
        });
        std::fs::write(dir.join("cell.json"), serde_json::to_string(&record).expect("json")).expect("writes");
        record
    }

    /// Both spaces of STGCNN on zara1, trained once for every test of this crate that needs them.
    pub fn tiny_cells() -> &'static Path {
        static ROOT: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
        ROOT.get_or_init(|| {
            let root = tempfile::tempdir().expect("tempdir");
            for space in SPACES {
                let cell = Cell {
                    backbone: "stgcnn".into(),
                    space,
                    dataset: "zara1".into(),
                    seed: 3,
                    patience: None,
                    variant: Variant::Model,
                };
                tiny_cell(&root.path().join("cells"), &cell);
            }
            root
        })
        .path()
    }

    pub fn args(out_dir: &Path, limit: usize) -> AblationArgs {
        AblationArgs {
            backbone: "stgcnn".into(),
            datasets: SCENES.iter().map(|s| s.to_string()).collect(),
            seed: 3,
            patience: None,
            euclidean_patience: None,
            device: "cpu".into(),
            snapshot: "best".into(),
            scene_limit: Some(limit),
            report_only: true,
            out_dir: out_dir.to_path_buf(),
        }
    }

    /// The markdown row of a space and label, split into its entries.
    pub fn row<'a>(md: &'a str, space: &str, label: &str) -> Vec<&'a str> {
        let prefix = format!("| {space} | {label} |");
        let line = md.lines().find(|l| l.starts_with(&prefix)).unwrap_or_else(|| panic!("no row {prefix} in\n{md}"));
        line.trim_matches('|').split('|').map(str::trim).collect()
    }

    #[test]
    fn the_report_tests_the_finished_cells_sets_nl_beside_all_and_names_the_missing_ones() {
        let root = tiny_cells();
        let (md, value) = build(&args(root, 12)).expect("report");
        // zara1 has a value in each space; the four other scenes are named as missing.
        for space in ["Euclidean", "ET"] {
            let all = row(&md, space, "All");
            let nl = row(&md, space, "NL");
            let diff = row(&md, space, "Diff");
            assert_eq!(all.len(), 2 + 6, "{all:?}");
            // ZARA1 is the 4th scene column; the others and AVG have no value of ours.
            for (i, entry) in all.iter().enumerate().skip(2) {
                assert_eq!(entry.starts_with('—'), i != 5, "{space} All: {all:?}");
            }
            let parse = |e: &str| -> Vec<f64> {
                e.split(" / ").next().expect("ours").split('/').map(|v| v.parse().expect("a number")).collect()
            };
            let (a, n, d) = (parse(all[5]), parse(nl[5]), parse(diff[5]));
            // Another backbone's Diff is set beside SGCN's, marked and not held to the band.
            assert!(diff[5].contains(" / SGCN -0.05/-0.08") || space == "Euclidean", "{diff:?}");
            assert!(md.contains(&format!("| {space} | Diff vs SGCN |")), "{md}");
            assert!(all[5].contains(" / 0.") && !all[5].contains("SGCN"), "All beside the backbone's Table 2: {all:?}");
            for m in 0..2 {
                assert!((a[m] - n[m] - d[m]).abs() <= 0.0015, "Diff = All − NL: {a:?} {n:?} {d:?}");
            }
        }
        for name in ["stgcnn-euclidean-eth-s3", "stgcnn-et-hotel-s3", "stgcnn-et-zara2-s3"] {
            assert!(md.contains(name), "{name} is not listed as missing:\n{md}");
        }
        assert_eq!(value["missing"].as_array().expect("missing").len(), 8);
        assert!(md.contains("only the first 12 test scenes"), "{md}");
        assert!(md.contains("The paper reports Table 5 for SGCN only"), "{md}");
        // The evaluations agree with a direct test pass of the same checkpoints.
        let evaluations = value["evaluations"].as_array().expect("evaluations");
        assert_eq!(evaluations.len(), 2);
        for e in evaluations {
            let cell = Cell::parse(e["cell"].as_str().expect("name")).expect("cell");
            let trained = args(root, 12).load(&cell).expect("loads");
            let m = trained.test(Some(12)).expect("tests").mean();
            assert_eq!(e["all"]["ade"].as_f64(), Some(m.ade));
            assert_eq!(e["all"]["fde"].as_f64(), Some(m.fde));
            let mut nl = PedMetrics::default();
            for scene in trained.test_predictions(Some(12), 3).expect("tests") {
                nl.extend(scene.nonlinear_metrics().expect("metrics"));
            }
            assert_eq!(e["nl"]["ade"].as_f64(), Some(nl.mean().ade));
            assert_eq!(e["nl"]["fde"].as_f64(), Some(nl.mean().fde));
            assert_ne!(nl.mean().ade, m.ade);
            let (n, nl) = (e["pedestrians"].as_u64().expect("n"), e["nonlinear"].as_u64().expect("nl"));
            assert!(nl > 0 && nl < n, "{e}");
        }
    }

    #[test]
    fn sgcn_is_set_beside_the_papers_table_and_reports_every_cell_missing_by_name() {
        let root = tempfile::tempdir().expect("tempdir");
        let mut a = args(root.path(), 1);
        a.backbone = "sgcn".into();
        a.seed = 0;
        a.patience = Some(20);
        a.euclidean_patience = Some(Patience(None));
        let (md, value) = build(&a).expect("report");
        assert_eq!(row(&md, "ET", "NL")[2], "— / 0.41/0.65");
        assert_eq!(row(&md, "Euclidean", "Diff")[7], "— / -0.15/-0.32");
        assert!(md.contains("sgcn-et-eth-s0-p20") && md.contains("sgcn-euclidean-eth-s0,"), "{md}");
        assert_eq!(value["missing"].as_array().expect("missing").len(), 10);
        assert!(a.check().is_ok());
        a.backbone = "sgcnn".into();
        let error = format!("{:#}", a.check().expect_err("unknown backbone"));
        assert!(error.contains("sgcn") && error.contains("stgcnn"), "{error}");
        let mut a = args(Path::new("results"), 1);
        a.report_only = false;
        assert!(a.check().is_err(), "a quick check must not overwrite results/");
        a.scene_limit = None;
        assert!(a.check().is_ok());
        a.snapshot = "latest".into();
        assert!(a.check().is_err(), "another snapshot must not overwrite results/");
    }

    #[test]
    fn report_only_writes_nothing_and_the_default_writes_the_backbones_files() {
        let root = tiny_cells();
        let mut ablation = args(root, 3);
        ablation.datasets = vec!["zara1".into()];
        run(&Args { ablation: ablation.clone() }).expect("reports");
        assert!(!root.join("table5-stgcnn.md").exists() && !root.join("table5-stgcnn.json").exists());
        ablation.report_only = false;
        run(&Args { ablation }).expect("reports");
        let md = std::fs::read_to_string(root.join("table5-stgcnn.md")).expect("md written");
        let json: Value =
            serde_json::from_str(&std::fs::read_to_string(root.join("table5-stgcnn.json")).expect("json"))
                .expect("json");
        assert!(md.starts_with("# Table 5 (Social-STGCNN)"), "{md}");
        assert_eq!(json["evaluations"].as_array().expect("evaluations").len(), 2);
        assert_eq!(json["missing"], json!([]));
        assert!(json["provenance"]["commit"].is_string());
    }

    #[test]
    fn grid_averages_repeat_by_repeat_and_diffs_pair_one_value_with_every_repeat() {
        let mut grid = Grid::default();
        for (i, scene) in SCENES.iter().enumerate() {
            grid.insert("et", "-", scene, vec![[1.0 + i as f64, 2.0]]);
            grid.insert("et", "0.10", scene, vec![[2.0 + i as f64, 3.0], [4.0 + i as f64, 3.0]]);
        }
        assert_eq!(grid.get("et", "-", "avg"), Some(vec![[3.0, 2.0]]));
        assert_eq!(grid.get("et", "0.10", "avg"), Some(vec![[4.0, 3.0], [6.0, 3.0]]));
        assert_eq!(grid.diff("et", "-", "0.10", "eth"), Some(vec![[-1.0, -1.0], [-3.0, -1.0]]));
        assert_eq!(format_values(&grid.diff("et", "-", "0.10", "avg").expect("avg")), "-2.000±1.414/-1.000±0.000");
        grid.values.remove(&("et".into(), "-".into(), "univ".into()));
        assert_eq!(grid.get("et", "-", "avg"), None, "AVG needs all five scenes");
    }
}
