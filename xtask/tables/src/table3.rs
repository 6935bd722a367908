//! Table 3: the six EigenTrajectory rows on ETH/UCY (ADE/FDE, AVG over the five scenes) beside
//! the paper's, with the other methods' rows quoted from the paper and marked as quoted. The ET
//! cells are the same `results/cells/<backbone>-et-<scene>-s<seed>` as Table 2's.

use std::path::Path;

use anyhow::Result;
use et_train::Space;

use crate::cells::{Cell, RunArgs, Variant, check_backbones};
use crate::paper::{SCENES, TABLE3_ET, TABLE3_QUOTED};
use crate::table2::{Finished, finish_report, finished_cells, rare_marks_legend};

/// Options of `cargo xtask reproduce table3`.
#[derive(clap::Args)]
pub struct Args {
    /// ET backbones to train, comma-separated (default: all six; the report shows every one).
    #[arg(long, value_delimiter = ',', default_value = "stgcnn,agentformer,implicit,sgcn,pecnet,lbebm")]
    backbone: Vec<String>,
    #[command(flatten)]
    run: RunArgs,
}

/// Trains every missing ET cell asked for, then prints and writes the table.
pub fn run(args: &Args) -> Result<()> {
    check_backbones(&args.backbone)?;
    let mut cells = Vec::new();
    for backbone in &args.backbone {
        for dataset in SCENES {
            for &seed in &args.run.seeds {
                cells.push(Cell {
                    backbone: backbone.clone(),
                    space: Space::Et,
                    dataset: dataset.into(),
                    seed,
                    patience: args.run.patience,
                    variant: Variant::Model,
                });
            }
        }
    }
    let Some(write) = args.run.execute(&cells)? else { return Ok(()) };
    report(&args.run.cells_dir(), &args.run.out_dir, write, args.run.patience)
}

/// The table from the finished cells; the missing ones are named as `patience` would train them.
fn report(cells_dir: &Path, out_dir: &Path, write: bool, patience: Option<usize>) -> Result<()> {
    let backbones: Vec<&str> = TABLE3_ET.iter().map(|(b, _)| *b).collect();
    let finished = finished_cells(cells_dir, &backbones, &SCENES)?;
    let finished: Vec<_> = finished.into_iter().filter(|c| c["space"] == "et").collect();
    let data = Finished::new(&finished);
    let mut md = String::from(
        "# Table 3: EigenTrajectory methods beside other stochastic models (ETH/UCY, ADE/FDE in m)\n\n\
         Rows marked *quoted* are the paper's numbers for other methods, not ours. Each ET row shows \
         ours (mean over finished seeds) / the paper's; AVG = mean of the five scenes, once all five \
         are finished. † as in the paper: GitHub issues of the original code fixed. ‡: ours includes \
         cells trained with early stopping (`patience`, named `…-p<P>`; docs/early-stopping.md).",
    );
    md += &rare_marks_legend(&data);
    md += "\n\n| model | source | ETH | HOTEL | UNIV | ZARA1 | ZARA2 | AVG |\n|---|---|---|---|---|---|---|---|\n";
    for row in &TABLE3_QUOTED {
        md += &format!("| {} | quoted |", row.method);
        for (ade, fde) in row.values {
            md += &format!(" {ade:.2}/{fde:.2} |");
        }
        md += "\n";
    }
    let mut missing = Vec::new();
    for (backbone, row) in &TABLE3_ET {
        md += &format!("| {} | ours / paper |", row.method);
        for (scene, (ade, fde)) in SCENES.iter().chain(["avg"].iter()).zip(row.values) {
            let ours = |m: &str| data.metric(backbone, scene, "et", m).map(|v| v.0);
            let mark = data.marks(backbone, scene, "et");
            md += &match (ours("ade"), ours("fde")) {
                (Some(a), Some(f)) => format!(" {a:.2}/{f:.2}{mark} / {ade:.2}/{fde:.2} |"),
                _ => format!(" — / {ade:.2}/{fde:.2} |"),
            };
            if *scene != "avg" && ours("ade").is_none() {
                let cell = Cell {
                    backbone: backbone.to_string(),
                    space: Space::Et,
                    dataset: scene.to_string(),
                    seed: 0,
                    patience,
                    variant: Variant::Model,
                };
                missing.push(cell.name());
            }
        }
        md += "\n";
    }
    finish_report(md, &finished, &missing, &out_dir.join("table3"), write)
}
