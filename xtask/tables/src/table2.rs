//! Table 2: each backbone in Euclidean and in ET space on ETH/UCY (metres), SDD and GCS (pixels). Every (backbone, space,
//! dataset, seed) is a cell under `results/cells/`, trained resumably; finished cells are skipped.
//! The report covers every Table 2 backbone and every finished seed on disk, whatever this
//! invocation trained.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Result, bail};
use et_train::{Space, TrainConfig};
use serde_json::{Value, json};

use crate::cells::{
    Cell, RunArgs, Variant, cell_count, check_backbones, check_datasets, mean_std, parse_spaces, space_name,
};
use crate::paper::{self, PIXEL_DATASETS, SCENES, tolerance};
use crate::provenance::{elapsed_s, provenance};
use crate::table5::{Patience, parse_patience};
use et_fs::write_file_atomic;

/// Options of `cargo xtask reproduce table2`.
#[derive(clap::Args)]
pub struct Args {
    /// Backbones to train, comma-separated (default: Table 2's four, stgcnn, sgcn, pecnet and
    /// agentformer; the report shows every one).
    #[arg(long, value_delimiter = ',', default_value = "stgcnn,sgcn,pecnet,agentformer")]
    backbone: Vec<String>,
    /// Datasets, comma-separated (the report always shows all seven: eth, hotel, univ, zara1,
    /// zara2, sdd, gcs).
    #[arg(long, value_delimiter = ',', default_value = "eth,hotel,univ,zara1,zara2")]
    datasets: Vec<String>,
    /// et, euclidean or both.
    #[arg(long, default_value = "both")]
    space: String,
    /// The Euclidean cells' patience where it differs from `--patience` (`none` or P): the
    /// originals train by their full recipes, the ET cells early-stopped.
    #[arg(long, value_parser = parse_patience)]
    euclidean_patience: Option<Patience>,
    #[command(flatten)]
    run: RunArgs,
}

impl Args {
    /// The patience of the cells of `space`.
    fn patience(&self, space: Space) -> Option<usize> {
        match (space, self.euclidean_patience) {
            (Space::Euclidean, Some(Patience(p))) => p,
            _ => self.run.patience,
        }
    }
}

/// The backbones of the paper's Table 2, in its order.
pub const TABLE2_BACKBONES: [&str; 4] = ["stgcnn", "sgcn", "pecnet", "agentformer"];

/// Trains every missing cell asked for, then prints and writes the table.
pub fn run(args: &Args) -> Result<()> {
    check_backbones(&args.backbone)?;
    check_datasets(&args.datasets)?;
    let spaces = parse_spaces(&args.space)?;
    let mut cells = Vec::new();
    for backbone in &args.backbone {
        if !TABLE2_BACKBONES.contains(&backbone.as_str()) {
            bail!("--backbone {backbone}: not in Table 2 (its backbones are {TABLE2_BACKBONES:?}); see table3");
        }
        for dataset in &args.datasets {
            for &space in &spaces {
                for &seed in &args.run.seeds {
                    cells.push(Cell {
                        backbone: backbone.clone(),
                        space,
                        dataset: dataset.clone(),
                        seed,
                        patience: args.patience(space),
                        variant: Variant::Model,
                    });
                }
            }
        }
    }
    let Some(write) = args.run.execute(&cells)? else { return Ok(()) };
    report(&args.run.cells_dir(), &args.run.out_dir, write, args)
}

/// Every finished cell of the given backbones on the given datasets, any seed, in name order; the
/// models' own cells only (Table 4's ablation variants are not a backbone's result), except that
/// ET-AgentFormer cells with attention within each scene ([`Variant::SceneAttention`]) stand in
/// for a scene where no cell of the reference's cost has finished (reports mark them ◇). A seed
/// counts once: where it finished both by the full recipe and early-stopped (`…-p<P>`), only the
/// full recipe's cell is kept, since two runs of one seed are not two seeds.
pub fn finished_cells(cells_dir: &Path, backbones: &[&str], datasets: &[&str]) -> Result<Vec<Value>> {
    let mut finished = Vec::new();
    let Ok(entries) = std::fs::read_dir(cells_dir) else { return Ok(finished) };
    let mut names: Vec<String> = entries.filter_map(|e| e.ok()?.file_name().into_string().ok()).collect();
    names.sort();
    let mut stand_ins = Vec::new();
    for name in names {
        let Ok(cell) = Cell::parse(&name) else { continue };
        let wanted = backbones.contains(&cell.backbone.as_str())
            && datasets.contains(&cell.dataset.as_str())
            && matches!(cell.variant, Variant::Model | Variant::SceneAttention);
        if let Some(value) = wanted.then(|| cell.finished(cells_dir)).transpose()?.flatten() {
            if cell.variant == Variant::SceneAttention {
                stand_ins.push((cell, value));
            } else {
                finished.push(value);
            }
        }
    }
    let has_reference = |cell: &Cell, finished: &[Value]| {
        finished.iter().filter_map(Cell::of_record).any(|c| {
            (c.backbone.as_str(), c.space, c.dataset.as_str())
                == (cell.backbone.as_str(), cell.space, cell.dataset.as_str())
        })
    };
    let stand_ins: Vec<Value> =
        stand_ins.into_iter().filter(|(cell, _)| !has_reference(cell, &finished)).map(|(_, value)| value).collect();
    finished.extend(stand_ins);
    Ok(one_per_seed(finished))
}

/// The records with every early-stopped one dropped whose full-recipe twin (the same cell with
/// no patience) is among them; records that name no cell are kept.
fn one_per_seed(records: Vec<Value>) -> Vec<Value> {
    let full_recipe: Vec<Cell> =
        records.iter().filter_map(Cell::of_record).filter(|cell| cell.patience.is_none()).collect();
    records
        .into_iter()
        .filter(|record| {
            Cell::of_record(record)
                .is_none_or(|cell| cell.patience.is_none() || !full_recipe.contains(&Cell { patience: None, ..cell }))
        })
        .collect()
}

/// Finished cells grouped by `(backbone, dataset, space)`.
pub struct Finished<'a> {
    groups: BTreeMap<(String, String, String), Vec<&'a Value>>,
}

impl<'a> Finished<'a> {
    /// Groups cell records.
    pub fn new(cells: &'a [Value]) -> Self {
        let mut groups: BTreeMap<(String, String, String), Vec<&Value>> = BTreeMap::new();
        for c in cells {
            let text = |k: &str| c[k].as_str().unwrap_or("").to_string();
            groups.entry((text("backbone"), text("dataset"), text("space"))).or_default().push(c);
        }
        Self { groups }
    }

    /// Whether any finished cell of the group stopped early under a patience (footnoted ‡).
    pub fn early_stopped(&self, backbone: &str, dataset: &str, space: &str) -> bool {
        let key = (backbone.to_string(), dataset.to_string(), space.to_string());
        self.groups.get(&key).is_some_and(|cs| cs.iter().any(|c| !c["patience"].is_null()))
    }

    /// Whether the group's cells attend within each scene (ET-AgentFormer standing in for the
    /// reference's cost; footnoted ◇).
    pub fn scene_attention(&self, backbone: &str, dataset: &str, space: &str) -> bool {
        let key = (backbone.to_string(), dataset.to_string(), space.to_string());
        self.groups.get(&key).is_some_and(|cs| {
            cs.iter().any(|c| Cell::of_record(c).is_some_and(|cell| cell.variant == Variant::SceneAttention))
        })
    }

    /// Whether the group's cells trained and validated without the pedestrians that step farther
    /// than a limit (`train_max_step`: the Euclidean SGCN on GCS; footnoted ¶).
    pub fn without_jumps(&self, backbone: &str, dataset: &str, space: &str) -> bool {
        let key = (backbone.to_string(), dataset.to_string(), space.to_string());
        self.groups.get(&key).is_some_and(|cs| cs.iter().any(|c| !c["config"]["train_max_step"].is_null()))
    }

    /// The group's footnote marks: ‡ ([`Self::early_stopped`]), ◇ ([`Self::scene_attention`]),
    /// ¶ ([`Self::without_jumps`]).
    pub fn marks(&self, backbone: &str, dataset: &str, space: &str) -> String {
        let early = if self.early_stopped(backbone, dataset, space) { "‡" } else { "" };
        let scene = if self.scene_attention(backbone, dataset, space) { "◇" } else { "" };
        let jumps = if self.without_jumps(backbone, dataset, space) { "¶" } else { "" };
        format!("{early}{scene}{jumps}")
    }

    /// Whether any group carries `mark`, so that a report explains only the marks it shows.
    pub fn any_marked(&self, mark: char) -> bool {
        self.groups.keys().any(|(backbone, dataset, space)| self.marks(backbone, dataset, space).contains(mark))
    }

    /// The label of the group's model where its runs were reduced (the Euclidean AgentFormer's
    /// §7 reductions: "AgentFormer (reduced)"), from the finished cells' configs.
    pub fn reduced_label(&self, backbone: &str, dataset: &str, space: &str) -> Option<&'static str> {
        if (backbone, space) != ("agentformer", "euclidean") {
            return None;
        }
        let key = (backbone.to_string(), dataset.to_string(), space.to_string());
        let configs = self
            .groups
            .get(&key)?
            .iter()
            .filter_map(|c| serde_json::from_value::<TrainConfig>(c["config"].clone()).ok());
        configs.map(|config| et_train::agentformer_label(&config)).find(|label| *label == et_train::REDUCED_LABEL)
    }

    fn values(&self, backbone: &str, dataset: &str, space: &str, metric: &str) -> Vec<f64> {
        let key = (backbone.to_string(), dataset.to_string(), space.to_string());
        // A model with a test protocol of its own (the Euclidean PECNet† and AgentFormer†) is
        // reported by it, as the paper does; its values on the windows stay in the cell's record.
        let value = |c: &Value| c["protocol"].get(metric).or(c.get(metric)).and_then(Value::as_f64);
        self.groups.get(&key).map_or(Vec::new(), |cs| cs.iter().filter_map(|c| value(c)).collect())
    }

    /// Mean, std and count over seeds; "avg" is the mean of the five scenes' means, once all five
    /// exist.
    pub fn metric(&self, backbone: &str, dataset: &str, space: &str, metric: &str) -> Option<(f64, f64, usize)> {
        if dataset == "avg" {
            let means: Option<Vec<f64>> = SCENES
                .iter()
                .map(|s| {
                    let values = self.values(backbone, s, space, metric);
                    (!values.is_empty()).then(|| mean_std(&values).0)
                })
                .collect();
            return means.map(|v| (v.iter().sum::<f64>() / v.len() as f64, 0.0, 1));
        }
        let values = self.values(backbone, dataset, space, metric);
        (!values.is_empty()).then(|| {
            let (mean, std) = mean_std(&values);
            (mean, std, values.len())
        })
    }
}

/// The legend of the marks that only some reports show (◇, ¶), for those that `data` carries.
pub fn rare_marks_legend(data: &Finished<'_>) -> String {
    let mut legend = String::new();
    if data.any_marked('◇') {
        legend += " ◇: ET-AgentFormer attending within each scene of a batch (`…-et-sceneattn-…`; \
                   docs/table3.md), not across the batch as the reference does, where the reference's cell \
                   has not finished.";
    }
    if data.any_marked('¶') {
        legend += &format!(
            " ¶: trained and validated without the pedestrians whose annotations jump (a step over \
             `train_max_step`, {} px per 0.4 s: GCS's jumps turn the original SGCN's weights NaN; \
             docs/pixels.md), tested on every pedestrian.",
            crate::cells::GCS_MAX_STEP_PX
        );
    }
    legend
}

/// The table of the cell records themselves (epochs, cost, commit).
pub fn cells_table(finished: &[Value]) -> String {
    let mut md = String::from(
        "\n| cell | epochs | best epoch | s per training epoch | wall (h) | commit |\n|---|---|---|---|---|---|\n",
    );
    let mut hours = 0.0;
    for c in finished {
        let wall = c["wall_s"].as_f64().unwrap_or(0.0) / 3600.0;
        hours += wall;
        md += &format!(
            "| {} | {} | {} | {:.2} | {:.2} | {} |\n",
            Cell::of_record(c).map_or("?".into(), |cell| cell.name()),
            c["epochs"],
            c["best_epoch"],
            c["train_seconds_per_epoch"].as_f64().unwrap_or(0.0),
            wall,
            c["commit"].as_str().unwrap_or("").get(..10).unwrap_or(""),
        );
    }
    md + &format!("\nCPU time of the finished cells: {hours:.2} h (one thread each).\n")
}

/// The table from the finished cells; the missing ones are named as `args` would train them.
fn report(cells_dir: &Path, out_dir: &Path, write: bool, args: &Args) -> Result<()> {
    let datasets: Vec<&str> = SCENES.iter().chain(&PIXEL_DATASETS).copied().collect();
    let finished = finished_cells(cells_dir, &TABLE2_BACKBONES, &datasets)?;
    let data = Finished::new(&finished);
    let mut md = String::from(
        "# Table 2: ours beside the paper's (ETH/UCY, SDD, GCS)\n\nEach cell: ours (± std over seeds when several) / paper. \
         ADE and FDE in metres on ETH/UCY, in pixels on SDD and GCS (docs/pixels.md). Gain = FDE \
         improvement of ET over Euclidean. Δ = ours − paper for ADE and FDE; ✓ within the acceptance \
         band (ETH/UCY: ±0.02 m in ET space, ±0.05 m in Euclidean space; SDD, GCS: ±0.5 px). AVG = \
         mean of the five ETH/UCY scenes, shown once all five are finished. Every finished seed on disk is included. ‡: the \
         scene includes cells trained with early stopping (`patience`, named `…-p<P>`; \
         docs/early-stopping.md), not the reference's 256 epochs. The Euclidean PECNet† is reported \
         by its own test protocol (euclidean-baselines.md §3.4: ADE of the trajectory through the \
         destination nearest the truth, FDE = min over 20 destinations), as the paper's column is; \
         its best-of-20 ADE/FDE stay in its `cell.json`. The Euclidean AgentFormer† likewise, by its \
         own test samples (euclidean-baselines.md §4.1: best-of-20 per agent and frame); its \
         Social-GAN-window metrics stay in its `cell.json`.",
    );
    md += &rare_marks_legend(&data);
    md += "\n";
    let mut missing = Vec::new();
    for backbone in TABLE2_BACKBONES {
        let entry = et_registry::entry(backbone)?;
        let rows = paper::table2(backbone).expect("every Table 2 backbone has paper rows");
        md += &format!(
            "\n## {}\n\n| scene | space | ADE | FDE | TCC | COL | Gain | Δ ADE, Δ FDE |\n|---|---|---|---|---|---|---|---|\n",
            entry.title
        );
        for row in rows {
            for (space, paper) in [(Space::Euclidean, row.euclidean), (Space::Et, row.et)] {
                let cell = Cell {
                    backbone: backbone.into(),
                    space,
                    dataset: row.scene.into(),
                    seed: 0,
                    patience: args.patience(space),
                    variant: Variant::Model,
                };
                let space = space_name(space);
                if row.scene != "avg" && data.metric(backbone, row.scene, space, "ade").is_none() {
                    missing.push(cell.name());
                }
                md += &table2_line(&data, backbone, row.scene, space, &paper, row.gain);
            }
        }
    }
    finish_report(md, &finished, &missing, &out_dir.join("table2"), write)
}

/// "1 cell finished." or "`n` cells finished.", the count line of every table report.
pub fn cells_finished(n: usize) -> String {
    format!("{} finished.", cell_count(n))
}

/// Ends a table report: the count of finished cells, the missing ones by name and the cells'
/// own table; prints it, and with `write` writes `<path>.md` and `<path>.json` (the cells and
/// the provenance).
pub fn finish_report(mut md: String, finished: &[Value], missing: &[String], path: &Path, write: bool) -> Result<()> {
    md += &format!("\n{}\n", cells_finished(finished.len()));
    if !missing.is_empty() {
        md += &format!("\nMissing (no seed finished yet): {}.\n", missing.join(", "));
    }
    if !finished.is_empty() {
        md += &cells_table(finished);
    }
    println!("{md}");
    if !write {
        return Ok(());
    }
    let value = json!({"cells": finished, "missing": missing, "provenance": provenance(elapsed_s(), json!({}))});
    write_file_atomic(&path.with_extension("json"), serde_json::to_string_pretty(&value)?.as_bytes())?;
    write_file_atomic(&path.with_extension("md"), md.as_bytes())?;
    Ok(())
}

/// One scene × space line of a backbone's section (ADE and FDE with three decimals in metres,
/// two in pixels, as the paper prints them).
fn table2_line(data: &Finished<'_>, backbone: &str, ds: &str, space: &str, paper: &[f64; 4], gain: f64) -> String {
    let marks = data.marks(backbone, ds, space);
    let mark = if marks.is_empty() { marks } else { format!(" {marks}") };
    let model = data.reduced_label(backbone, ds, space).map_or(String::new(), |label| format!(" ({label})"));
    let mut line = format!("| {}{mark} | {space}{model} |", ds.to_uppercase());
    let decimals = |metric: usize| if metric < 2 && PIXEL_DATASETS.contains(&ds) { 2 } else { 3 };
    for (i, m) in ["ade", "fde", "tcc", "col"].iter().enumerate() {
        let d = decimals(i);
        line += &match data.metric(backbone, ds, space, m) {
            Some((mean, std, n)) if n > 1 => format!(" {mean:.d$} ± {std:.d$} / {:.d$} |", paper[i]),
            Some((mean, _, _)) => format!(" {mean:.d$} / {:.d$} |", paper[i]),
            None => format!(" — / {:.d$} |", paper[i]),
        };
    }
    line += &if space == "et" {
        match (data.metric(backbone, ds, "euclidean", "fde"), data.metric(backbone, ds, "et", "fde")) {
            (Some(e), Some(t)) => format!(" {:.1}% / {gain:.1}% |", 100.0 * (e.0 - t.0) / e.0),
            _ => format!(" — / {gain:.1}% |"),
        }
    } else {
        " |".to_string()
    };
    let band = tolerance(space, ds);
    line += &match (data.metric(backbone, ds, space, "ade"), data.metric(backbone, ds, space, "fde")) {
        (Some(a), Some(f)) => {
            let (da, df) = (a.0 - paper[0], f.0 - paper[1]);
            let mark = |d: f64| if d.abs() <= band { "✓" } else { "✗" };
            format!(" {da:+.3} {}, {df:+.3} {} |", mark(da), mark(df))
        }
        _ => " |".to_string(),
    };
    line + "\n"
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_count_line_agrees_in_number() {
        assert_eq!(cells_finished(1), "1 cell finished.");
        assert_eq!(cells_finished(0), "0 cells finished.");
        assert_eq!(cells_finished(23), "23 cells finished.");
    }

    #[test]
    fn euclidean_cells_take_their_own_patience_where_one_is_given() {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            args: Args,
        }
        let parse = |line: &[&str]| <Cli as clap::Parser>::try_parse_from(line).expect("parses").args;
        let both = parse(&["table2", "--patience", "20"]);
        assert_eq!((both.patience(Space::Et), both.patience(Space::Euclidean)), (Some(20), Some(20)));
        let split = parse(&["table2", "--patience", "20", "--euclidean-patience", "none"]);
        assert_eq!((split.patience(Space::Et), split.patience(Space::Euclidean)), (Some(20), None));
        assert!(<Cli as clap::Parser>::try_parse_from(["table2", "--euclidean-patience", "0"]).is_err());
    }

    #[test]
    fn the_ablation_cells_without_anchors_are_not_the_backbones_results() {
        let root = tempfile::tempdir().expect("tempdir");
        for name in ["sgcn-et-univ-s0-p20", "sgcn-et-noanchors-univ-s0-p20"] {
            let dir = root.path().join(name);
            std::fs::create_dir_all(&dir).expect("mkdir");
            std::fs::write(dir.join("cell.json"), format!("{{\"name\": \"{name}\"}}")).expect("write");
        }
        let finished = finished_cells(root.path(), &["sgcn"], &SCENES).expect("reads");
        assert_eq!(finished, vec![serde_json::json!({"name": "sgcn-et-univ-s0-p20"})]);
    }

    #[test]
    fn a_seed_trained_both_by_the_full_recipe_and_early_stopped_counts_once_as_the_full_recipe() {
        let root = tempfile::tempdir().expect("tempdir");
        let names = ["lbebm-et-eth-s0", "lbebm-et-eth-s0-p20", "lbebm-et-eth-s1-p20", "lbebm-et-hotel-s0-p20"];
        for (name, ade) in names.into_iter().zip([0.3, 0.9, 0.5, 0.2]) {
            let cell = Cell::parse(name).expect("parses");
            let config = serde_json::to_value(cell.config(None).expect("config")).expect("serialises");
            let record = json!({
                "backbone": "lbebm", "space": "et", "dataset": cell.dataset, "seed": cell.seed,
                "patience": cell.patience, "config": config, "ade": ade, "fde": 0.5,
            });
            let dir = root.path().join(name);
            std::fs::create_dir_all(&dir).expect("mkdir");
            std::fs::write(dir.join("cell.json"), record.to_string()).expect("write");
        }
        let finished = finished_cells(root.path(), &["lbebm"], &SCENES).expect("reads");
        let kept: Vec<String> = finished.iter().map(|c| Cell::of_record(c).expect("a cell").name()).collect();
        assert_eq!(kept, ["lbebm-et-eth-s0", "lbebm-et-eth-s1-p20", "lbebm-et-hotel-s0-p20"]);
        let data = Finished::new(&finished);
        // Seeds 0 (full recipe) and 1, not the early-stopped rerun of seed 0.
        let (mean, _, count) = data.metric("lbebm", "eth", "et", "ade").expect("eth");
        assert_eq!(count, 2);
        assert!((mean - 0.4).abs() < 1e-12, "{mean}");
    }

    #[test]
    fn scene_attention_cells_stand_in_only_where_the_reference_cell_is_missing_and_are_marked() {
        let root = tempfile::tempdir().expect("tempdir");
        for name in [
            "agentformer-et-univ-s0-p20",
            "agentformer-et-sceneattn-univ-s0-p20",
            "agentformer-et-sceneattn-eth-s0-p20",
        ] {
            let cell = Cell::parse(name).expect("parses");
            let config = serde_json::to_value(cell.config(None).expect("config")).expect("serialises");
            let record = json!({
                "backbone": "agentformer", "space": "et", "dataset": cell.dataset, "seed": 0, "patience": 20,
                "config": config, "ade": 0.3, "fde": 0.5,
            });
            let dir = root.path().join(name);
            std::fs::create_dir_all(&dir).expect("mkdir");
            std::fs::write(dir.join("cell.json"), record.to_string()).expect("write");
        }
        let finished = finished_cells(root.path(), &["agentformer"], &SCENES).expect("reads");
        let names: Vec<String> = finished.iter().map(|c| Cell::of_record(c).expect("a cell").name()).collect();
        assert_eq!(names, ["agentformer-et-univ-s0-p20", "agentformer-et-sceneattn-eth-s0-p20"]);
        let data = Finished::new(&finished);
        assert_eq!(data.marks("agentformer", "eth", "et"), "‡◇");
        assert_eq!(data.marks("agentformer", "univ", "et"), "‡");
        assert!(table2_line(&data, "agentformer", "eth", "et", &[0.0; 4], 0.0).starts_with("| ETH ‡◇ | et |"));
        assert!(rare_marks_legend(&data).contains("◇:") && !rare_marks_legend(&data).contains("¶"));
    }

    #[test]
    fn a_cell_trained_without_the_annotation_jumps_is_marked_and_its_mark_explained() {
        let record = |name: &str| {
            let cell = Cell::parse(name).expect("parses");
            let config = serde_json::to_value(cell.config(None).expect("config")).expect("serialises");
            json!({"backbone": cell.backbone, "space": "euclidean", "dataset": cell.dataset, "seed": 0,
                   "patience": null, "config": config, "ade": 9.0, "fde": 15.0})
        };
        let finished = [record("sgcn-euclidean-gcs-s0"), record("stgcnn-euclidean-gcs-s0")];
        let data = Finished::new(&finished);
        assert_eq!(data.marks("sgcn", "gcs", "euclidean"), "¶");
        assert_eq!(data.marks("stgcnn", "gcs", "euclidean"), "");
        assert!(table2_line(&data, "sgcn", "gcs", "euclidean", &[0.0; 4], 0.0).starts_with("| GCS ¶ | euclidean |"));
        let legend = rare_marks_legend(&data);
        assert!(legend.contains("¶:") && !legend.contains("◇"), "{legend}");
    }
}
