//! `--progress`: where each cell a table asks for stands, and how long its remaining epochs take
//! at the pace its own last epochs were measured at — what a user planning a reproduction across
//! sessions or machines needs before starting one.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use et_train::{RunRecord, TrainConfig, lock_holder};

use crate::cells::{Cell, cell_count};

/// Epochs whose measured time sets a run's pace (the latest ones: the machine's load drifts).
const PACE_EPOCHS: usize = 10;

/// One training run of a cell, as its latest snapshot records it.
#[derive(Debug, Clone)]
pub struct StageProgress {
    /// The run's recipe (its epochs and patience).
    pub config: TrainConfig,
    /// Epochs trained.
    pub done: usize,
    /// The selected epoch so far (0-based, as the record keeps it) and its validation metric.
    pub best: Option<(usize, f64)>,
    /// Mean training + validation seconds of the last [`PACE_EPOCHS`] epochs; `None` before the
    /// first epoch.
    pub seconds_per_epoch: Option<f64>,
    /// The live process training it, if any.
    pub trained_by: Option<u32>,
}

impl StageProgress {
    /// Reads `<run_dir>/latest/state.json` (a run not started is all zero).
    pub fn read(run_dir: &Path, config: &TrainConfig) -> Result<Self> {
        let path = run_dir.join("latest/state.json");
        let trained_by = lock_holder(run_dir);
        let text = match std::fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Ok(Self { config: config.clone(), done: 0, best: None, seconds_per_epoch: None, trained_by });
            }
            Err(e) => return Err(e).with_context(|| path.display().to_string()),
        };
        let value = serde_json::from_str(&text).with_context(|| path.display().to_string())?;
        let record = RunRecord::from_json(value, &path)?;
        let recent = &record.history[record.history.len().saturating_sub(PACE_EPOCHS)..];
        let seconds = recent.iter().map(|e| e.train_seconds + e.val_seconds.unwrap_or(0.0)).sum::<f64>();
        Ok(Self {
            config: config.clone(),
            done: record.epochs_done,
            best: record.best_epoch.zip(record.best_val),
            seconds_per_epoch: (!recent.is_empty()).then(|| seconds / recent.len() as f64),
            trained_by,
        })
    }

    /// Epochs the recipe asks for.
    pub fn planned(&self) -> usize {
        self.config.num_epochs
    }

    /// Epochs still to train: at least (under the recipe's patience, if the selected epoch does
    /// not move) and at most (every planned epoch); none once the run has stopped early.
    pub fn epochs_left(&self) -> (usize, usize) {
        let best = self.best.map(|(epoch, _)| epoch);
        if self.config.stops_early(self.done, best) {
            return (0, 0);
        }
        let most = self.planned().saturating_sub(self.done);
        // The first epoch count at which the rule stops the run, if the best stays where it is.
        let stop = (self.done..self.planned()).find(|&n| self.config.stops_early(n, best)).unwrap_or(self.planned());
        (stop.saturating_sub(self.done), most)
    }
}

/// A cell's runs in order (the Euclidean AgentFormer's VAE, then DLow; one run otherwise).
#[derive(Debug)]
pub struct CellProgress {
    /// The cell's name.
    pub name: String,
    /// Whether its `cell.json` says it finished.
    pub finished: bool,
    /// Its runs.
    pub stages: Vec<StageProgress>,
}

impl CellProgress {
    /// Reads every run of `cell` under `cells_dir`.
    pub fn read(cell: &Cell, cells_dir: &Path, epochs: Option<usize>) -> Result<Self> {
        let dir = cells_dir.join(cell.name());
        let stages = cell
            .stages(&dir, epochs)?
            .iter()
            .map(|stage| StageProgress::read(&dir.join(stage.dir), &stage.config))
            .collect::<Result<_>>()?;
        Ok(Self { name: cell.name(), finished: cell.is_done(cells_dir, epochs)?, stages })
    }

    /// Seconds still to train, at least and at most, at each run's own pace; `None` while a run
    /// with epochs left has no measured pace yet.
    pub fn seconds_left(&self) -> Option<(f64, f64)> {
        if self.finished {
            return Some((0.0, 0.0));
        }
        self.stages.iter().try_fold((0.0, 0.0), |(least, most), stage| {
            let (fewest, all) = stage.epochs_left();
            if all == 0 {
                return Some((least, most));
            }
            let pace = stage.seconds_per_epoch?;
            Some((least + fewest as f64 * pace, most + all as f64 * pace))
        })
    }
}

/// The Markdown report of `cells`: one row per cell that has not finished, then the totals.
pub fn report(cells: &[CellProgress]) -> String {
    let mut out = String::new();
    let open: Vec<&CellProgress> = cells.iter().filter(|c| !c.finished).collect();
    let _ = writeln!(out, "{} of {} cells finished.", cells.len() - open.len(), cells.len());
    if open.is_empty() {
        return out;
    }
    let _ = writeln!(
        out,
        "\nLeft: hours of one core at each run's pace over its last {PACE_EPOCHS} epochs; with patience, the \
         fewest if the selected epoch does not move, else every planned epoch.\n"
    );
    let _ = writeln!(out, "| cell | state | epochs | selected epoch (val) | s per epoch | left (h) |");
    let _ = writeln!(out, "|---|---|---|---|---|---|");
    let (mut least, mut most, mut unknown) = (0.0, 0.0, 0);
    for cell in &open {
        let state = match cell.stages.iter().find_map(|s| s.trained_by) {
            Some(pid) => format!("training (process {pid})"),
            None if cell.stages.iter().all(|s| s.done == 0) => "not started".into(),
            None => "stopped, resumable".into(),
        };
        let join = |f: &dyn Fn(&StageProgress) -> String| cell.stages.iter().map(f).collect::<Vec<_>>().join(" + ");
        let epochs = join(&|s| format!("{} / {}", s.done, s.planned()));
        let best = join(&|s| s.best.map_or("—".into(), |(epoch, val)| format!("{} ({val:.4})", epoch + 1)));
        let pace = join(&|s| s.seconds_per_epoch.map_or("—".into(), |p| format!("{p:.1}")));
        let left = match cell.seconds_left() {
            Some((l, m)) => {
                least += l;
                most += m;
                hours(l, m)
            }
            None => {
                unknown += 1;
                "— (no pace yet)".into()
            }
        };
        let _ = writeln!(out, "| {} | {state} | {epochs} | {best} | {pace} | {left} |", cell.name);
    }
    let _ = write!(out, "\nLeft in all: {} h of one core", hours(least, most));
    if unknown > 0 {
        let _ = write!(out, ", and {} with no measured pace yet", cell_count(unknown));
    }
    let _ = writeln!(out, ".");
    out
}

fn hours(least: f64, most: f64) -> String {
    let (least, most) = (least / 3600.0, most / 3600.0);
    if (most - least).abs() < 0.05 { format!("{most:.1}") } else { format!("{least:.1}–{most:.1}") }
}

#[cfg(test)]
mod tests {
    use super::*;
    use et_train::EpochRecord;

    fn record(epochs: usize, best: usize, seconds: f64) -> RunRecord {
        let mut record = RunRecord::fresh(1.0, "val");
        record.history = (0..epochs)
            .map(|epoch| EpochRecord {
                epoch,
                lr: 0.01,
                train_loss: 1.0,
                train_terms: Default::default(),
                steps: None,
                val: if epoch == best { 0.5 } else { 1.0 },
                // The pace is the last 10 epochs': the first ones are slower.
                train_seconds: if epoch + PACE_EPOCHS < epochs { 1000.0 } else { seconds - 1.0 },
                val_seconds: Some(1.0),
            })
            .collect();
        record.epochs_done = epochs;
        record.best_epoch = Some(best);
        record.best_val = Some(0.5);
        record
    }

    fn write(dir: &Path, record: &RunRecord) {
        std::fs::create_dir_all(dir.join("latest")).expect("dir");
        std::fs::write(dir.join("latest/state.json"), record.to_json().to_string()).expect("write");
    }

    #[test]
    fn a_cells_progress_and_time_left_come_from_its_record_and_lock() {
        let root = tempfile::tempdir().expect("tempdir");
        let cells_dir = root.path();
        let cell = Cell::parse("stgcnn-et-eth-s0-p20").expect("cell");
        let run = cells_dir.join(cell.name()).join("run");
        let unstarted = CellProgress::read(&cell, cells_dir, None).expect("reads");
        assert_eq!((unstarted.stages[0].done, unstarted.stages[0].planned()), (0, 256));
        assert_eq!(unstarted.seconds_left(), None, "no pace before the first epoch");

        write(&run, &record(50, 39, 30.0));
        let progress = CellProgress::read(&cell, cells_dir, None).expect("reads");
        let stage = &progress.stages[0];
        assert_eq!((stage.done, stage.best, stage.trained_by), (50, Some((39, 0.5)), None));
        assert!((stage.seconds_per_epoch.expect("pace") - 30.0).abs() < 1e-9, "{stage:?}");
        // Patience 20 after the selected epoch 39 (0-based): at least up to epoch 60, at most all 256.
        assert_eq!(stage.epochs_left(), (10, 206));
        let (least, most) = progress.seconds_left().expect("a pace");
        assert!((least - 300.0).abs() < 1e-6 && (most - 206.0 * 30.0).abs() < 1e-6, "{least} {most}");

        std::fs::write(run.join("lock"), std::process::id().to_string()).expect("lock");
        let report = report(&[CellProgress::read(&cell, cells_dir, None).expect("reads")]);
        assert!(report.contains(&format!("training (process {})", std::process::id())), "{report}");
        assert!(report.contains("| 50 / 256 | 40 (0.5000) | 30.0 | 0.1–1.7 |"), "{report}");
        std::fs::write(run.join("lock"), "4294967295").expect("stale lock");
        let report = super::report(&[CellProgress::read(&cell, cells_dir, None).expect("reads")]);
        assert!(report.contains("stopped, resumable"), "a stale lock is no training: {report}");
    }

    #[test]
    fn the_euclidean_agentformer_counts_both_of_its_runs() {
        let root = tempfile::tempdir().expect("tempdir");
        let cell = Cell::parse("agentformer-euclidean-zara1-s0").expect("cell");
        let dir = root.path().join(cell.name());
        write(&dir.join("vae"), &record(5, 4, 100.0));
        let progress = CellProgress::read(&cell, root.path(), None).expect("reads");
        assert_eq!(progress.stages.len(), 2);
        assert_eq!(progress.seconds_left(), None, "DLow has no pace yet");
        let report = report(&[progress]);
        assert!(report.contains("| 5 / 25 + 0 / 10 |"), "{report}");
        assert!(report.contains("and 1 cell with no measured pace yet."), "{report}");
    }
}
