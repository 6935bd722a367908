//! The table runner behind `cargo xtask` (which installs the native libraries first): reproduces
//! the paper's tables from the crates of this workspace.
//!
//! The logic lives in the library crates; this binary picks the cells of each table, sets them
//! beside the paper's numbers and writes `results/`.

mod bench;
mod cells;
mod paper;
mod patience;
mod provenance;
mod study;
mod table1;
mod table2;
mod table3;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "cargo xtask", about = "Reproduce the EigenTrajectory paper's tables")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Regenerate one table of the paper.
    Reproduce {
        #[command(subcommand)]
        table: Table,
    },
    /// Studies around the tables' numbers.
    Study {
        #[command(subcommand)]
        study: Study,
    },
    /// Benchmarks of what users wait for.
    Bench {
        #[command(subcommand)]
        bench: Bench,
    },
    /// Train and test one cell (`<backbone>-<et|euclidean>-<dataset>-s<seed>`), resuming it if
    /// interrupted; what `--jobs` runs in a process of its own.
    Cell(CellArgs),
}

#[derive(clap::Args)]
struct CellArgs {
    /// The cell, e.g. `sgcn-et-zara1-s0`.
    name: String,
    /// Epochs (default: the recipe's).
    #[arg(long)]
    epochs: Option<usize>,
    /// cpu, or cuda where a CUDA libtorch and a GPU exist.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// The cells folder.
    #[arg(long, default_value = "results/cells")]
    cells_dir: PathBuf,
}

#[derive(Subcommand)]
enum Study {
    /// Test every epoch of a retraced Table 2 cell: how far one selected checkpoint can lie from
    /// a run's typical epoch.
    Epochs(study::EpochsArgs),
    /// Train an ET cell again under another batching regime and test it beside the cell.
    Batching(study::BatchingArgs),
    /// Replay early stopping on the finished cells' validation histories.
    Patience(patience::Args),
}

#[derive(Subcommand)]
enum Bench {
    /// One whole real training epoch, validation and init per backbone.
    Epochs(bench::Args),
}

#[derive(Subcommand)]
enum Table {
    /// Table 1: reconstruction error of each descriptor on each scene's test split (mm).
    Table1(table1::Args),
    /// Table 2: backbones in Euclidean and ET space on ETH/UCY (resumable cells).
    Table2(table2::Args),
    /// Table 3: the six ET backbones beside other methods on ETH/UCY (resumable cells).
    Table3(table3::Args),
}

fn main() -> anyhow::Result<()> {
    provenance::record_start();
    match Cli::parse().command {
        Command::Reproduce { table: Table::Table1(args) } => table1::run(&args),
        Command::Reproduce { table: Table::Table2(args) } => table2::run(&args),
        Command::Reproduce { table: Table::Table3(args) } => table3::run(&args),
        Command::Bench { bench: Bench::Epochs(args) } => bench::run(&args),
        Command::Cell(args) => {
            let cell = cells::Cell::parse(&args.name)?;
            cells::run_cell(&cell, &args.cells_dir, args.epochs, &args.device)
        }
        Command::Study { study: Study::Epochs(args) } => study::run_epochs(&args),
        Command::Study { study: Study::Batching(args) } => study::run_batching(&args),
        Command::Study { study: Study::Patience(args) } => patience::run(&args),
    }
}
