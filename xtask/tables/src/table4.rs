//! Table 4: the SGCN ablation — the baseline, each step into ET space, and the anchors alone.
//! Variants are defined in docs/ablations.md. Rows come from:
//! - Baseline: the Euclidean SGCN cells (`sgcn-euclidean-<scene>-s<seed>`);
//! - "+ Observed trajectory" (ET input, Euclidean output), in two readings, each beside the
//!   paper's row: `pred_svd false`, the `sgcn-et-coords-<scene>-…` cells (ET-SGCN predicting the
//!   future's coordinates without its SVD), and the Gaussian head, the
//!   `sgcn-euclidean-etinput-<scene>-…` cells (the original SGCN's output on the ET input);
//! - "+ Predicted trajectory" (ET output, no anchors): the `sgcn-et-noanchors-<scene>-…` cells,
//!   ET-SGCN with every anchor zero;
//! - + Trajectory anchor: the ET-SGCN cells (Table 2's);
//! - Euclidean anchor and ET anchor: no training — the 20 anchors of each pedestrian's group,
//!   reconstructed in its frame with zero correction (reference §2.6: "without any refinement"),
//!   fitted on train + val like every cell's, clustered in coordinate space (then projected) or in
//!   ET space, scored best-of-20 on the test split.
//!
//! Like Table 2's, the command trains every cell the rows read that has not finished (resumably;
//! `--jobs`, `--list-cells`, `--progress`, `--report-only [--write]` as there).

use std::time::Instant;

use anyhow::{Result, bail};
use et_anchors::KMeansAlgorithm;
use et_train::Space;
use serde_json::{Value, json};

use crate::anchor_frames::{AnchorVariant, anchor_scores};
use crate::cells::{Cell, RunArgs, Variant, parse_kmeans};
use crate::paper::{SCENES, TABLE4, tolerance};
use crate::provenance::provenance;
use crate::table5::{AblationArgs, Patience, finish, parse_patience, report_tail};

/// Options of `cargo xtask reproduce table4`: SGCN's ablation (its Gaussian-head variant is built
/// for the Euclidean SGCN only), its cells trained like Table 2's.
#[derive(clap::Args)]
pub struct Args {
    /// Scenes, comma-separated (AVG needs all five).
    #[arg(long, value_delimiter = ',', default_value = "eth,hotel,univ,zara1,zara2")]
    datasets: Vec<String>,
    /// The Euclidean cells' patience where it differs from `--patience` (`none` or P): the
    /// Baseline and Gaussian-head cells by the original's full recipe, the ET cells early-stopped.
    #[arg(long, value_parser = parse_patience)]
    euclidean_patience: Option<Patience>,
    /// Compute the anchor rows on the first N scenes of each test split only (quick checks: not
    /// the paper's protocol, and said so in the table; not written into the default results/).
    #[arg(long)]
    scene_limit: Option<usize>,
    /// The anchors' k-means implementation for the anchor rows (`linfa`: the one the committed
    /// cells' anchors were fitted with, so that the ET anchor row holds their very anchors).
    #[arg(long, default_value = "linfa", value_parser = parse_kmeans)]
    kmeans: KMeansAlgorithm,
    #[command(flatten)]
    run: RunArgs,
}

impl Args {
    /// The options the report shares with Tables 5 and 6, for the one seed it reports; checked.
    fn ablation(&self) -> Result<AblationArgs> {
        let [seed] = self.run.seeds[..] else {
            bail!("--seeds {:?}: Table 4 reports one seed; give one", self.run.seeds);
        };
        let ablation = AblationArgs {
            backbone: "sgcn".into(),
            datasets: self.datasets.clone(),
            seed,
            patience: self.run.patience,
            euclidean_patience: self.euclidean_patience,
            device: self.run.device().into(),
            snapshot: "best".into(),
            scene_limit: self.scene_limit,
            report_only: !self.run.writes(),
            out_dir: self.run.out_dir.clone(),
        };
        ablation.check()?;
        Ok(ablation)
    }
}

/// Best-of-S ADE and FDE of the anchors alone on a scene's test split, for both anchor spaces:
/// `[[ADE, FDE] Euclidean, [ADE, FDE] ET]`, and the number of test pedestrians.
pub fn anchor_rows(
    dataset: &str,
    seed: u64,
    kmeans: KMeansAlgorithm,
    limit: Option<usize>,
) -> Result<([[f64; 2]; 2], usize)> {
    let (scores, pedestrians) =
        anchor_scores(dataset, &[AnchorVariant::Projected, AnchorVariant::Et], seed, kmeans, limit)?;
    Ok(([scores[0], scores[1]], pedestrians))
}

/// Trains the missing cells (unless `--report-only`; or lists them, or their progress), computes
/// the anchor rows, then prints and (unless `--report-only` without `--write`) writes the table.
pub fn run(args: &Args) -> Result<()> {
    let ablation = args.ablation()?;
    let Some(write) = args.run.execute(&cells(&ablation))? else { return Ok(()) };
    let (md, value) = build(&ablation, args.kmeans)?;
    finish(&md, value, &ablation.path("table4"), write)
}

/// The cells the rows read, scene by scene in the rows' order.
fn cells(ablation: &AblationArgs) -> Vec<Cell> {
    let mut cells = Vec::new();
    for dataset in &ablation.datasets {
        for row in ROWS {
            if let Source::Cell(space, variant) = row.source {
                cells.push(Cell { variant, ..ablation.cell(space, dataset) });
            }
        }
    }
    cells
}

/// Where one of our rows comes from.
#[derive(Clone, Copy)]
enum Source {
    /// A trained cell's test metrics.
    Cell(Space, Variant),
    /// The anchors alone, clustered in coordinate space and projected.
    EuclideanAnchor,
    /// The anchors alone, clustered in ET space.
    EtAnchor,
}

/// One row of our table: its label, the paper's row it stands beside (an index into
/// [`TABLE4`]), whether its output is the original's sampled Gaussians (the Euclidean band), and
/// where its values come from.
#[derive(Clone, Copy)]
struct Row {
    label: &'static str,
    paper_row: usize,
    sampled: bool,
    source: Source,
}

/// Our rows, in the paper's order; "+ Observed trajectory" in both of its readings.
const ROWS: [Row; 7] = [
    Row { label: "Baseline", paper_row: 0, sampled: true, source: Source::Cell(Space::Euclidean, Variant::Model) },
    Row {
        label: "+ Observed trajectory (pred_svd false)",
        paper_row: 1,
        sampled: false,
        source: Source::Cell(Space::Et, Variant::Coordinates),
    },
    Row {
        label: "+ Observed trajectory (Gaussian head)",
        paper_row: 1,
        sampled: true,
        source: Source::Cell(Space::Euclidean, Variant::EtInput),
    },
    Row {
        label: "+ Predicted trajectory",
        paper_row: 2,
        sampled: false,
        source: Source::Cell(Space::Et, Variant::NoAnchors),
    },
    Row { label: "+ Trajectory anchor", paper_row: 3, sampled: false, source: Source::Cell(Space::Et, Variant::Model) },
    Row { label: "Euclidean anchor", paper_row: 4, sampled: false, source: Source::EuclideanAnchor },
    Row { label: "ET anchor", paper_row: 5, sampled: false, source: Source::EtAnchor },
];

/// `a/f`, or `—`.
fn cell_text(values: Option<[f64; 2]>) -> String {
    values.map_or("—".into(), |[a, f]| format!("{a:.3}/{f:.3}"))
}

/// The report's markdown and JSON from the finished cells and the anchor rows.
pub fn build(ablation: &AblationArgs, kmeans: KMeansAlgorithm) -> Result<(String, Value)> {
    ablation.check()?;
    let started = Instant::now();
    let (mut finished, mut missing) = (Vec::new(), Vec::new());
    let cells_dir = ablation.out_dir.join("cells");
    for cell in cells(ablation) {
        match cell.finished(&cells_dir)? {
            Some(record) => finished.push((cell, record)),
            None => missing.push(cell.name()),
        }
    }
    let metric = |space: Space, variant: Variant, dataset: &str| -> Option<[f64; 2]> {
        let name = Cell { variant, ..ablation.cell(space, dataset) }.name();
        let (_, record) = finished.iter().find(|(c, _)| c.name() == name)?;
        Some([record["ade"].as_f64()?, record["fde"].as_f64()?])
    };
    let mut values: Vec<Vec<Option<[f64; 2]>>> = vec![Vec::new(); ROWS.len()];
    let mut anchors_json = serde_json::Map::new();
    for dataset in &ablation.datasets {
        let (anchor, pedestrians) = anchor_rows(dataset, ablation.seed, kmeans, ablation.scene_limit)?;
        eprintln!(
            "{dataset}: Euclidean anchor {:?}, ET anchor {:?} on {pedestrians} pedestrians",
            anchor[0], anchor[1]
        );
        anchors_json.insert(
            dataset.clone(),
            json!({"euclidean_anchor": anchor[0], "et_anchor": anchor[1], "pedestrians": pedestrians}),
        );
        let row_values = ROWS.map(|row| match row.source {
            Source::Cell(space, variant) => metric(space, variant, dataset),
            Source::EuclideanAnchor => Some(anchor[0]),
            Source::EtAnchor => Some(anchor[1]),
        });
        for (column, value) in values.iter_mut().zip(row_values) {
            column.push(value);
        }
    }
    let columns: Vec<&str> = SCENES.iter().copied().filter(|s| ablation.datasets.iter().any(|d| d == s)).collect();
    let position = |scene: &str| ablation.datasets.iter().position(|d| d == scene).expect("a scene asked for");
    let mut md = format!(
        "# Table 4: SGCN ablation (ADE/FDE in m, best of 20), ours / paper\n\n\
         Variants: docs/ablations.md. Anchor rows: the 20 anchors alone (zero correction), fitted on \
         train + val with {} k-means, on every test pedestrian; the other rows are the trained cells' \
         test metrics.\n\n",
        kmeans.name()
    );
    let header = |first: &str| {
        let scenes: String = columns.iter().chain(["avg"].iter()).map(|c| format!(" {} |", c.to_uppercase())).collect();
        format!("| {first} |{scenes}\n|---|{}\n", "---|".repeat(columns.len() + 1))
    };
    md += &header("model");
    let mut delta = header("Δ (ours − paper)");
    for (ours_row, ours) in ROWS.iter().zip(&values) {
        let row = &TABLE4[ours_row.paper_row];
        md += &format!("| {} |", ours_row.label);
        let mut line = format!("| {} |", ours_row.label);
        let avg = (columns.len() == SCENES.len())
            .then(|| {
                let all: Option<Vec<[f64; 2]>> = ours.iter().copied().collect();
                all.map(|v| [0, 1].map(|m| v.iter().map(|x| x[m]).sum::<f64>() / v.len() as f64))
            })
            .flatten();
        let mut any = false;
        for (scene, value) in columns.iter().map(|s| (*s, ours[position(s)])).chain([("avg", avg)]) {
            let i = SCENES.iter().position(|s| *s == scene).unwrap_or(5);
            let (pa, pf) = row.values[i];
            md += &format!(" {} / {pa:.2}/{pf:.2} |", cell_text(value));
            line += &match value {
                Some([a, f]) => {
                    any = true;
                    let band = tolerance(if ours_row.sampled { "euclidean" } else { "et" }, scene);
                    let mark = if (a - pa).abs() <= band && (f - pf).abs() <= band { "✓" } else { "✗" };
                    format!(" {:+.3}/{:+.3} {mark} |", a - pa, f - pf)
                }
                None => " |".into(),
            };
        }
        md += "\n";
        if any {
            delta += &(line + "\n");
        }
    }
    md += "\n+ Observed trajectory is read two ways, each beside the paper's row: pred_svd false is ET-SGCN \
           predicting the future's 24 coordinates in each pedestrian's normalised frame, without the SVD \
           (`sgcn-et-coords-<scene>-…` cells); Gaussian head is the original SGCN's Gaussian output on the ET \
           input, its displacements in each pedestrian's normalised frame (`sgcn-euclidean-etinput-<scene>-…` \
           cells). + Predicted trajectory is ET-SGCN with every anchor zero (`sgcn-et-noanchors-<scene>-…` \
           cells); docs/ablations.md. Band: ±0.05 m for the rows with the original's sampled Gaussian output \
           (Baseline, + Observed trajectory (Gaussian head)), ±0.02 m otherwise.\n\n";
    md += &delta;
    let records: Vec<Value> = finished.iter().map(|(_, r)| r.clone()).collect();
    md += &report_tail(ablation, &records, &missing);
    let value = json!({
        "anchors": anchors_json,
        "kmeans": kmeans,
        "scene_limit": ablation.scene_limit,
        "cells": records,
        "missing": missing,
        "provenance": provenance(started.elapsed().as_secs_f64(), json!({"seed": ablation.seed})),
    });
    Ok((md, value))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table5::tests::{args as ablation_args, tiny_cells};

    /// The entries of the row starting with `| label |`.
    fn row<'a>(md: &'a str, label: &str) -> Vec<&'a str> {
        let prefix = format!("| {label} |");
        let line = md.lines().find(|l| l.starts_with(&prefix)).unwrap_or_else(|| panic!("no row {prefix} in\n{md}"));
        line.trim_matches('|').split('|').map(str::trim).collect()
    }

    #[test]
    fn the_report_sets_the_cells_and_the_anchor_rows_beside_the_paper() {
        let root = tiny_cells();
        let mut ablation = ablation_args(root, 4);
        ablation.datasets = vec!["zara1".into()];
        let (md, value) = build(&ablation, KMeansAlgorithm::Sklearn).expect("report");
        let record = |space: &str| -> Value {
            let path = root.join(format!("cells/stgcnn-{space}-zara1-s3/cell.json"));
            serde_json::from_str(&std::fs::read_to_string(path).expect("cell.json")).expect("json")
        };
        for (label, space) in [("Baseline", "euclidean"), ("+ Trajectory anchor", "et")] {
            let r = record(space);
            let ours = format!("{:.3}/{:.3} / ", r["ade"].as_f64().expect("ade"), r["fde"].as_f64().expect("fde"));
            assert!(row(&md, label)[1].starts_with(&ours), "{label}: {:?} vs {ours}", row(&md, label));
        }
        for label in [
            "+ Observed trajectory (pred_svd false)",
            "+ Observed trajectory (Gaussian head)",
            "+ Predicted trajectory",
        ] {
            assert!(row(&md, label)[1].starts_with("— / 0.2"), "{label}: {:?}", row(&md, label));
        }
        let anchors = &value["anchors"]["zara1"];
        assert!(anchors["pedestrians"].as_u64().expect("count") > 0);
        for (label, key) in [("Euclidean anchor", "euclidean_anchor"), ("ET anchor", "et_anchor")] {
            let [ade, fde] = [0, 1].map(|m| anchors[key][m].as_f64().expect("a number"));
            assert!(ade > 0.05 && ade < fde && fde < 2.0, "{key}: {ade}/{fde}");
            assert!(row(&md, label)[1].starts_with(&format!("{ade:.3}/{fde:.3} / ")), "{:?}", row(&md, label));
        }
        assert!(md.contains("Quick check: only the first 4 test scenes"), "{md}");
        assert_eq!(
            value["missing"],
            serde_json::json!([
                "stgcnn-et-coords-zara1-s3",
                "stgcnn-euclidean-etinput-zara1-s3",
                "stgcnn-et-noanchors-zara1-s3"
            ])
        );
    }

    /// `reproduce table4` with these options.
    fn parse(options: &[&str]) -> Result<Args, clap::Error> {
        #[derive(clap::Parser)]
        struct Command {
            #[command(flatten)]
            args: Args,
        }
        let line = ["table4"].iter().chain(options);
        <Command as clap::Parser>::try_parse_from(line).map(|c| c.args)
    }

    #[test]
    fn the_command_trains_each_rows_sgcn_cell_by_its_recipe() {
        let out = tempfile::tempdir().expect("tempdir");
        let out_dir = out.path().to_str().expect("a UTF-8 path");
        let options =
            ["--patience", "20", "--euclidean-patience", "none", "--datasets", "zara1,eth", "--out-dir", out_dir];
        let args = parse(&options).expect("options");
        let cells = cells(&args.ablation().expect("checked"));
        let names: Vec<String> = cells.iter().map(Cell::name).collect();
        let scene = |s: &str| {
            [
                format!("sgcn-euclidean-{s}-s0"),
                format!("sgcn-et-coords-{s}-s0-p20"),
                format!("sgcn-euclidean-etinput-{s}-s0"),
                format!("sgcn-et-noanchors-{s}-s0-p20"),
                format!("sgcn-et-{s}-s0-p20"),
            ]
        };
        assert_eq!(names, [scene("zara1"), scene("eth")].concat());
        // None has finished: each is listed to train, by a recipe that passes the config's checks.
        let commands = crate::cells::missing_commands(&cells, &out.path().join("cells"), None, "cpu").expect("recipes");
        assert_eq!(commands.len(), cells.len());
        for (command, name) in commands.iter().zip(&names) {
            assert!(command.starts_with(&format!("cargo xtask cell {name} --device cpu")), "{command}");
        }
    }

    #[test]
    fn options_the_report_cannot_honour_are_errors() {
        let error = |options: &[&str]| parse(options).expect("parses").ablation().expect_err("an error").to_string();
        assert!(error(&["--seeds", "0,1"]).contains("one seed"));
        // A quick check never overwrites the committed table.
        assert!(error(&["--scene-limit", "4"]).contains("--scene-limit"));
        assert!(error(&["--scene-limit", "4", "--report-only", "--write"]).contains("--scene-limit"));
        assert!(parse(&["--scene-limit", "4", "--report-only"]).expect("parses").ablation().is_ok());
        assert!(error(&["--datasets", "zara3"]).contains("zara3"));
        assert!(parse(&["--backbone", "stgcnn"]).is_err(), "Table 4 is SGCN's");
    }
}
