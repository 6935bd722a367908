//! The table runner behind `cargo xtask` (which installs the native libraries first): reproduces
//! the paper's tables from the crates of this workspace.
//!
//! The logic lives in the library crates; this binary picks the cells of each table, sets them
//! beside the paper's numbers and writes `results/`.
//!
//! Everything but Table 1 trains or reads trained models, through libtorch: it sits behind the
//! default feature `torch`. Built without it, the runner has Table 1 alone and links OpenBLAS only
//! (what `cargo xtask reproduce table1` builds, so that a newcomer's first table downloads no
//! libtorch).

#[cfg(feature = "torch")]
mod anchor_frames;
#[cfg(feature = "torch")]
mod bench;
#[cfg(feature = "torch")]
mod cells;
#[cfg(feature = "torch")]
mod configs;
#[cfg(feature = "torch")]
mod official_state;
#[cfg(feature = "torch")]
mod paper;
#[cfg(feature = "torch")]
mod patience;
#[cfg(feature = "torch")]
mod progress;
mod provenance;
#[cfg(feature = "torch")]
mod study;
mod table1;
#[cfg(feature = "torch")]
mod table2;
#[cfg(feature = "torch")]
mod table3;
#[cfg(feature = "torch")]
mod table4;
#[cfg(feature = "torch")]
mod table5;
#[cfg(feature = "torch")]
mod table6;

#[cfg(feature = "torch")]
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
    #[cfg(feature = "torch")]
    Study {
        #[command(subcommand)]
        study: Study,
    },
    /// Benchmarks of what users wait for.
    #[cfg(feature = "torch")]
    Bench {
        #[command(subcommand)]
        bench: Bench,
    },
    /// Train and test one cell (`<backbone>-<et|euclidean>-<dataset>-s<seed>`), resuming it if
    /// interrupted; what `--jobs` runs in a process of its own.
    #[cfg(feature = "torch")]
    Cell(CellArgs),
    /// Write `config/`: one training config per backbone × space × scene, the cells' own recipe
    /// (`--check`: fail where the folder differs).
    #[cfg(feature = "torch")]
    Configs(configs::Args),
}

#[cfg(feature = "torch")]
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

#[cfg(feature = "torch")]
#[derive(Subcommand)]
enum Study {
    /// Test every epoch of a retraced Table 2 cell: how far one selected checkpoint can lie from
    /// a run's typical epoch.
    Epochs(study::EpochsArgs),
    /// Train an ET cell again under another batching regime and test it beside the cell.
    Batching(study::BatchingArgs),
    /// Train a finished cell again with some config keys changed and test it beside the cell.
    Retrain(study::RetrainArgs),
    /// Replay early stopping on the finished cells' validation histories.
    Patience(patience::Args),
    /// Test the finished SDD cells on every TrajNet test track beside the reference's windows.
    SddTracks(study::SddTracksArgs),
    /// Score the anchors alone clustered in other frames beside Table 4's two anchor rows.
    AnchorFrames(anchor_frames::Args),
    /// Compare our fitted ET state with the official code's (the parity fixtures' weights).
    OfficialState(official_state::Args),
}

#[cfg(feature = "torch")]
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
    #[cfg(feature = "torch")]
    Table2(table2::Args),
    /// Table 3: the six ET backbones beside other methods on ETH/UCY (resumable cells).
    #[cfg(feature = "torch")]
    Table3(table3::Args),
    /// Table 4: the SGCN ablation — baseline, ET input/output, and the anchors alone clustered in
    /// either space (reads the cells; the anchor rows need no training).
    #[cfg(feature = "torch")]
    Table4(table4::Args),
    /// Table 5: all versus non-linear pedestrians, in Euclidean and ET space (tests the finished
    /// cells; no training).
    #[cfg(feature = "torch")]
    Table5(table5::Args),
    /// Table 6: Gaussian noise on the observation at test time, in Euclidean and ET space (tests
    /// the finished cells over several noise seeds; no training).
    #[cfg(feature = "torch")]
    Table6(table6::Args),
}

// MKL's kernels by the CPU's features on any vendor's CPU (et_backbone::runtime).
#[cfg(feature = "torch")]
et_backbone::mkl_intel_kernels_on_any_cpu!();

fn main() -> anyhow::Result<()> {
    // Parsed first, so that `--help` and a mistyped command print no provenance warning.
    let cli = Cli::parse();
    provenance::record_start();
    match cli.command {
        Command::Reproduce { table: Table::Table1(args) } => table1::run(&args),
        #[cfg(feature = "torch")]
        Command::Reproduce { table: Table::Table2(args) } => table2::run(&args),
        #[cfg(feature = "torch")]
        Command::Reproduce { table: Table::Table3(args) } => table3::run(&args),
        #[cfg(feature = "torch")]
        Command::Reproduce { table: Table::Table4(args) } => table4::run(&args),
        #[cfg(feature = "torch")]
        Command::Reproduce { table: Table::Table5(args) } => table5::run(&args),
        #[cfg(feature = "torch")]
        Command::Reproduce { table: Table::Table6(args) } => table6::run(&args),
        #[cfg(feature = "torch")]
        Command::Bench { bench: Bench::Epochs(args) } => bench::run(&args),
        #[cfg(feature = "torch")]
        Command::Cell(args) => {
            let cell = cells::Cell::parse(&args.name)?;
            cells::run_cell(&cell, &args.cells_dir, args.epochs, &args.device)
        }
        #[cfg(feature = "torch")]
        Command::Configs(args) => configs::run(&args),
        #[cfg(feature = "torch")]
        Command::Study { study: Study::Epochs(args) } => study::run_epochs(&args),
        #[cfg(feature = "torch")]
        Command::Study { study: Study::Batching(args) } => study::run_batching(&args),
        #[cfg(feature = "torch")]
        Command::Study { study: Study::Retrain(args) } => study::run_retrain(&args),
        #[cfg(feature = "torch")]
        Command::Study { study: Study::Patience(args) } => patience::run(&args),
        #[cfg(feature = "torch")]
        Command::Study { study: Study::AnchorFrames(args) } => anchor_frames::run(&args),
        #[cfg(feature = "torch")]
        Command::Study { study: Study::SddTracks(args) } => study::run_sdd_tracks(&args),
        #[cfg(feature = "torch")]
        Command::Study { study: Study::OfficialState(args) } => official_state::run(&args),
    }
}

#[cfg(test)]
mod tests {
    use std::process::Command;

    /// The crates that link libtorch (or pull it in): none may be a dependency of Table 1's build.
    const LIBTORCH: [&str; 4] = ["tch", "torch-sys", "et-train", "et-registry"];

    /// The normal (not dev, not build) dependencies of this crate with `features`, by name.
    fn dependencies(features: &[&str]) -> Vec<String> {
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml");
        let output = Command::new(cargo)
            .args(["tree", "--manifest-path", manifest, "-p", "xtask-tables", "-e", "normal", "--prefix", "none"])
            .args(features)
            .output()
            .expect("runs cargo tree");
        assert!(output.status.success(), "cargo tree failed:\n{}", String::from_utf8_lossy(&output.stderr));
        let names: Vec<String> = String::from_utf8(output.stdout)
            .expect("utf-8")
            .lines()
            .filter_map(|line| line.split_whitespace().next().map(String::from))
            .collect();
        assert!(names.iter().any(|n| n == "et-descriptor"), "not the dependency tree of xtask-tables: {names:?}");
        names
    }

    #[test]
    fn table1_depends_on_no_libtorch() {
        let names = dependencies(&["--no-default-features"]);
        let found: Vec<_> = names.iter().filter(|n| LIBTORCH.contains(&n.as_str())).collect();
        assert!(found.is_empty(), "xtask-tables --no-default-features depends on {found:?}");
        // The same reading of the same output finds them in the full runner.
        let names = dependencies(&[]);
        for name in LIBTORCH {
            assert!(names.iter().any(|n| n == name), "{name} is not a dependency of the full runner: {names:?}");
        }
    }
}
