//! Table 6: robustness to observation noise. Each finished cell's selected checkpoint is tested
//! clean and with i.i.d. Gaussian noise of σ ∈ {0.02, 0.05, 0.10} m added to all 8 observed
//! absolute coordinates before the forward pass (ground truth unchanged, no retraining), over
//! several noise seeds: mean ± std over the seeds, in Euclidean and ET space, with the Diff row
//! (no noise − the largest σ). `--noise-on displacements` perturbs the observed displacements
//! instead, with the last position kept, and writes `table6-displacements.{md,json}`.

use std::collections::BTreeMap;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use et_metrics::PedMetrics;
use et_train::{NoiseTarget, ObsNoise, Trained};
use serde_json::{Value, json};

use crate::cells::space_name;
use crate::paper;
use crate::provenance::{command_line, provenance};
use crate::table5::{AblationArgs, Grid, ade_fde, finish, grid_markdown, paper_reference, report_tail, table_rows};

/// Options of `cargo xtask reproduce table6`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    ablation: AblationArgs,
    /// Noise standard deviations (m), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0.02,0.05,0.10")]
    sigmas: Vec<f64>,
    /// Noise seeds, comma-separated: one test pass per σ and seed.
    #[arg(long, value_delimiter = ',', default_value = "0,1,2,3,4")]
    noise_seeds: Vec<u64>,
    /// What the noise is added to: every observed absolute coordinate (the reference's Table 6),
    /// or each observed displacement with the last position kept (how the originals' displacement
    /// input could have been perturbed; written to `table6-displacements.{md,json}`).
    #[arg(long, value_enum, default_value_t = NoiseOn::Positions)]
    noise_on: NoiseOn,
}

/// The command line's names of [`NoiseTarget`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum NoiseOn {
    /// All 8 observed absolute x and y.
    Positions,
    /// The 7 observed displacements, the last observed position kept.
    Displacements,
}

impl NoiseOn {
    fn target(self) -> NoiseTarget {
        match self {
            NoiseOn::Positions => NoiseTarget::Positions,
            NoiseOn::Displacements => NoiseTarget::Displacements,
        }
    }

    /// The report's file name.
    fn table(self) -> &'static str {
        match self {
            NoiseOn::Positions => "table6",
            NoiseOn::Displacements => "table6-displacements",
        }
    }

    /// The report header's description of the perturbation.
    fn described(self) -> &'static str {
        match self {
            NoiseOn::Positions => "added to all 8 observed absolute x and y",
            NoiseOn::Displacements => {
                "added to each of the 7 observed displacements (x and y), the last observed position \
                 kept and the earlier ones moved by the accumulated draws (`--noise-on displacements`; \
                 the reference adds it to the 8 positions)"
            }
        }
    }
}

/// The row label of a σ, as the paper prints it.
fn label(sigma: f64) -> String {
    format!("{sigma:.2}")
}

/// ADE/FDE of one test pass of a loaded split.
fn pass(trained: &Trained, test: &et_data::SplitData, noise: Option<ObsNoise>) -> Result<[f64; 2]> {
    let mut metrics = PedMetrics::default();
    // The cell's own sampling seed in every pass: with σ = 0 this is the cell's test exactly, and
    // the noisy passes draw the Euclidean samples from the same generator state.
    for scene in trained.predictions_on(test, trained.config.seed, noise)? {
        metrics.extend(scene.metrics()?);
    }
    Ok(ade_fde(&metrics))
}

/// What Table 6 measures on one cell: the clean test and one pass per σ and noise seed.
pub fn evaluate_cell(
    trained: &Trained,
    limit: Option<usize>,
    sigmas: &[f64],
    seeds: &[u64],
    target: NoiseTarget,
) -> Result<Value> {
    let test = trained.test_split(limit)?;
    let clean = pass(trained, &test, None)?;
    let mut noisy = Vec::new();
    for &sigma in sigmas {
        let mut values = Vec::new();
        for &seed in seeds {
            values.push(pass(trained, &test, Some(ObsNoise { sigma, seed, target }))?);
        }
        noisy.push(json!({
            "sigma": sigma, "seeds": seeds,
            "ade": values.iter().map(|v| v[0]).collect::<Vec<_>>(),
            "fde": values.iter().map(|v| v[1]).collect::<Vec<_>>(),
        }));
    }
    Ok(json!({"clean": {"ade": clean[0], "fde": clean[1]}, "noisy": noisy}))
}

/// Tests every finished cell clean and noisy, then prints and (unless `--report-only`) writes
/// the table.
pub fn run(args: &Args) -> Result<()> {
    let (md, value) = build(args)?;
    finish(&md, value, &args.ablation.path(args.noise_on.table()), !args.ablation.report_only)
}

/// The report's markdown and JSON.
pub fn build(args: &Args) -> Result<(String, Value)> {
    let ab = &args.ablation;
    ab.check()?;
    if args.sigmas.is_empty() || args.noise_seeds.is_empty() {
        bail!("--sigmas and --noise-seeds need at least one value each");
    }
    if args.sigmas.iter().any(|s| !s.is_finite() || *s <= 0.0) {
        bail!("--sigmas {:?}: each σ must be a positive number of metres", args.sigmas);
    }
    let mut sigmas = args.sigmas.clone();
    sigmas.sort_by(f64::total_cmp);
    sigmas.dedup();
    let started = Instant::now();
    let (finished, missing) = ab.cells()?;
    let mut grid = Grid::default();
    let mut evaluations = Vec::new();
    let mut mismatches = Vec::new();
    for (cell, record) in &finished {
        let t = Instant::now();
        let trained = ab.load(cell)?;
        let mut value = evaluate_cell(&trained, ab.scene_limit, &sigmas, &args.noise_seeds, args.noise_on.target())
            .with_context(|| cell.name())?;
        let space = space_name(cell.space);
        let clean =
            [value["clean"]["ade"].as_f64().unwrap_or(f64::NAN), value["clean"]["fde"].as_f64().unwrap_or(f64::NAN)];
        grid.insert(space, "-", &cell.dataset, vec![clean]);
        for (sigma, noisy) in sigmas.iter().zip(value["noisy"].as_array().expect("noisy rows")) {
            let column =
                |k: &str| noisy[k].as_array().map_or(Vec::new(), |v| v.iter().filter_map(Value::as_f64).collect());
            let values = column("ade").into_iter().zip(column("fde")).map(|(a, f)| [a, f]).collect();
            grid.insert(space, &label(*sigma), &cell.dataset, values);
        }
        let last = label(*sigmas.last().expect("a σ"));
        let diff = grid.diff(space, "-", &last, &cell.dataset).expect("both rows are set");
        grid.insert(space, "Diff", &cell.dataset, diff);
        let recorded = [record["ade"].as_f64().unwrap_or(f64::NAN), record["fde"].as_f64().unwrap_or(f64::NAN)];
        if ab.scene_limit.is_none() && ab.snapshot == "best" && (0..2).any(|m| (recorded[m] - clean[m]).abs() > 1e-4) {
            mismatches.push(format!("{} (recorded {:.4}/{:.4})", cell.name(), recorded[0], recorded[1]));
        }
        value["cell"] = json!(cell.name());
        value["space"] = json!(space);
        value["dataset"] = json!(cell.dataset);
        value["sampling_seed"] = json!(trained.config.seed);
        value["recorded"] = json!({"ade": recorded[0], "fde": recorded[1]});
        value["seconds"] = json!((t.elapsed().as_secs_f64() * 10.0).round() / 10.0);
        eprintln!("{}: clean {:.3}/{:.3} ({:.1} s)", cell.name(), clean[0], clean[1], t.elapsed().as_secs_f64());
        evaluations.push(value);
    }
    // The averages over scenes, per repeat, for the JSON.
    let mut averages = BTreeMap::new();
    for space in ["euclidean", "et"] {
        for row in std::iter::once("-".to_string()).chain(sigmas.iter().map(|s| label(*s))).chain(["Diff".into()]) {
            if let Some(v) = grid.get(space, &row, "avg") {
                averages.insert(format!("{space} {row}"), json!(v));
            }
        }
    }
    let sgcn = ab.backbone == "sgcn";
    let labels: Vec<String> =
        std::iter::once("-".to_string()).chain(sigmas.iter().map(|s| label(*s))).chain(["Diff".into()]).collect();
    let rows = |space: &str| table_rows(&paper::TABLE6, &ab.backbone, space, &labels, "-");
    let title = et_registry::entry(&ab.backbone)?.title;
    let seeds: Vec<String> = args.noise_seeds.iter().map(u64::to_string).collect();
    let mut md = format!(
        "# Table 6 ({title}): Gaussian noise on the observation (ADE/FDE, m)\n\n\
         `{}`. Each entry: ours / paper. Noise: i.i.d. N(0, σ²) {} before the forward pass, test time only (ground truth unchanged, no retraining); \
         rows σ = {} m, each mean ± std (sample) over noise seeds {}. `-` = no noise; Diff = `-` − \
         σ {}. Every pass samples the Euclidean futures with the cell's training seed (its own \
         test's draw) and draws the noise from a generator of its own (xoshiro256++ seeded with \
         the noise seed, the same standard normals scaled by each σ): the ± is the noise draw's \
         alone. AVG = mean of the five scenes, per noise seed. No training. docs/ablations.md.\n\n",
        command_line(),
        args.noise_on.described(),
        sigmas.iter().map(|s| label(*s)).collect::<Vec<_>>().join(", "),
        seeds.join(", "),
        label(*sigmas.last().expect("a σ")),
    );
    if !sgcn {
        md += &format!(
            "The paper's Table 6 is SGCN's: for {title} only its `-` row has a paper value (Table 2, \
             two decimals); the Diff rows are set beside SGCN's as a reference, and the paper's SGCN \
             rows follow the table.\n\n"
        );
    }
    md += &grid_markdown(&grid, &rows, &ab.datasets);
    if ab.scene_limit.is_none() && ab.snapshot == "best" && !finished.is_empty() {
        md += &if mismatches.is_empty() {
            "\nEvery `-` entry equals its cell's recorded test (`cell.json`) to 1e-4.\n".to_string()
        } else {
            format!("\n`-` differs from the cell's recorded test by more than 1e-4: {}.\n", mismatches.join(", "))
        };
    }
    if !sgcn {
        md += &paper_reference(&paper::TABLE6, "Table 6");
    }
    let records: Vec<Value> = finished.iter().map(|(_, r)| r.clone()).collect();
    md += &report_tail(ab, &records, &missing);
    let wall = started.elapsed().as_secs_f64();
    let value = json!({
        "backbone": ab.backbone, "snapshot": ab.snapshot, "scene_limit": ab.scene_limit, "sigmas": sigmas,
        "noise_seeds": args.noise_seeds, "noise_on": args.noise_on.target(), "evaluations": evaluations, "averages": averages,
        "missing": missing, "cells": records, "provenance": provenance(wall, json!({})),
    });
    Ok((md, value))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table5::tests::{args as ablation_args, row, tiny_cells};

    fn args(limit: usize) -> Args {
        Args {
            ablation: ablation_args(tiny_cells(), limit),
            sigmas: vec![0.10, 0.02],
            noise_seeds: vec![0, 1, 2],
            noise_on: NoiseOn::Positions,
        }
    }

    #[test]
    fn the_report_sets_clean_and_noisy_rows_with_their_spread_and_names_the_missing_cells() {
        let (md, value) = build(&args(10)).expect("report");
        for space in ["Euclidean", "ET"] {
            // Sorted σ rows; zara1 (4th scene) has ours, mean ± std over the three seeds.
            let clean = row(&md, space, "-");
            assert!(!clean[5].contains('±') && !clean[5].starts_with('—'), "{clean:?}");
            for sigma in ["0.02", "0.10"] {
                let noisy = row(&md, space, sigma);
                assert!(noisy[5].contains('±'), "{noisy:?}");
                assert!(noisy[2].starts_with('—'), "eth has no cell: {noisy:?}");
            }
            assert!(row(&md, space, "Diff")[5].contains('±'));
            let order: Vec<usize> = ["| {space} | 0.02 |", "| {space} | 0.10 |", "| {space} | Diff |"]
                .iter()
                .map(|p| md.find(&p.replace("{space}", space)).expect("row"))
                .collect();
            assert!(order.windows(2).all(|w| w[0] < w[1]), "rows in σ order");
        }
        assert!(md.contains("stgcnn-et-univ-s3") && md.contains("stgcnn-euclidean-eth-s3"), "{md}");
        // The JSON keeps every seed's pass; the clean pass is the cell's own (sampling) test.
        let evaluations = value["evaluations"].as_array().expect("evaluations");
        assert_eq!(evaluations.len(), 2);
        for e in evaluations {
            let cell = crate::cells::Cell::parse(e["cell"].as_str().expect("name")).expect("cell");
            let trained = args(10).ablation.load(&cell).expect("loads");
            let m = trained.test(Some(10)).expect("tests").mean();
            assert_eq!(e["clean"]["ade"].as_f64(), Some(m.ade), "{}", cell.name());
            let noisy = &e["noisy"][1];
            assert_eq!(noisy["sigma"].as_f64(), Some(0.10));
            let ade: Vec<f64> = noisy["ade"].as_array().expect("ade").iter().filter_map(Value::as_f64).collect();
            assert_eq!(ade.len(), 3);
            assert!(ade.iter().all(|&a| a != m.ade), "noise changes the metrics: {ade:?} vs {}", m.ade);
            assert!(ade[0] != ade[1] && ade[1] != ade[2], "each seed its own draw: {ade:?}");
        }
    }

    #[test]
    fn displacement_noise_is_its_own_report_with_its_own_draws() {
        let mut a = args(10);
        a.noise_on = NoiseOn::Displacements;
        let (md, value) = build(&a).expect("report");
        assert!(md.contains("7 observed displacements"), "{md}");
        assert_eq!(value["noise_on"], "displacements");
        let file = a.ablation.path(a.noise_on.table());
        assert!(
            file.file_name().and_then(|f| f.to_str()).is_some_and(|f| f.starts_with("table6-displacements")),
            "{file:?}"
        );
        let (_, positions) = build(&args(10)).expect("report");
        assert_eq!(positions["noise_on"], "positions");
        for (d, p) in value["evaluations"]
            .as_array()
            .expect("cells")
            .iter()
            .zip(positions["evaluations"].as_array().expect("cells"))
        {
            // The same clean test, other noisy passes.
            assert_eq!(d["clean"], p["clean"]);
            assert_ne!(d["noisy"][0]["ade"], p["noisy"][0]["ade"]);
        }
    }

    #[test]
    fn bad_sigmas_are_errors() {
        let mut a = args(1);
        a.sigmas = vec![0.05, -0.1];
        assert!(format!("{:#}", build(&a).expect_err("negative σ")).contains("σ"));
        a.sigmas = vec![];
        assert!(build(&a).is_err());
    }
}
