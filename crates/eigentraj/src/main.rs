//! `eigentraj`: train, test and run EigenTrajectory models, score anyone's predictions, inspect the
//! datasets, and draw the paper's figures.

mod evaluate;
mod export;
#[cfg(test)]
mod fuzz_tests;
mod plot;
mod stats;
mod train;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "eigentraj",
    version,
    about = "EigenTrajectory on the CPU: train, test, predict, metrics, data, figures"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Score predictions from any model: best-of-S ADE/FDE, TCC, collision rate, joint ADE/FDE.
    Evaluate(evaluate::Args),
    /// Train a model from a JSON config (resumable).
    Train(train::TrainArgs),
    /// Test metrics of a checkpoint, and its predictions (JSON, CSV or NPZ; as `evaluate`).
    Test(train::TestArgs),
    /// Futures for a scene of your own.
    Predict(train::PredictArgs),
    /// Dataset commands.
    Data {
        #[command(subcommand)]
        command: DataCommand,
    },
    /// Draw the paper's figures (Fig. 3–5) and a run's training curves (PNG and SVG).
    Plot {
        #[command(subcommand)]
        figure: plot::Figure,
    },
}

#[derive(Subcommand)]
enum DataCommand {
    /// Files, sequences, pedestrians, non-linear and moving pedestrians of every split.
    Stats(stats::Args),
}

/// Options shared by the commands that read the datasets.
#[derive(clap::Args, Clone)]
pub struct DataDir {
    /// The data folder (default: `$EIGENTRAJ_DATA`, else the workspace's `data/`).
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
}

impl DataDir {
    /// The folder to read.
    pub fn path(&self) -> PathBuf {
        self.data_dir.clone().unwrap_or_else(et_data::default_data_root)
    }
}

// MKL's kernels by the CPU's features on any vendor's CPU (et_backbone::runtime).
et_backbone::mkl_intel_kernels_on_any_cpu!();

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Evaluate(args) => evaluate::run(&args),
        Command::Data { command: DataCommand::Stats(args) } => stats::run(&args),
        Command::Plot { figure } => plot::run(&figure),
        Command::Train(args) => train::run_train(&args),
        Command::Test(args) => train::run_test(&args),
        Command::Predict(args) => train::run_predict(&args),
    }
}
