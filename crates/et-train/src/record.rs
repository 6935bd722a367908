//! The run record (`state.json` of every snapshot): what a run has done, how it was configured and
//! who trained it, as a typed, versioned struct.
//!
//! Version 1 is the untyped record written before versioning (no `version` key, no `backbone`):
//! it reads as a [`RunRecord`] with `version = 1`, and is written back as the current version on
//! the next epoch. Keys this version does not know are kept, not lost (`extra`).

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::config::TrainConfig;
use crate::error::{Error, Result};

/// The version this code writes.
pub const RECORD_VERSION: u32 = 2;

fn unversioned() -> u32 {
    1
}

/// A number, or NaN for the `null` that JSON writes in place of a non-finite one.
fn nan_for_null<'de, D: serde::Deserializer<'de>>(deserializer: D) -> std::result::Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(deserializer)?.unwrap_or(f64::NAN))
}

/// One epoch of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// 0-based.
    pub epoch: usize,
    /// Learning rate used.
    pub lr: f64,
    /// Mean training loss per forward (display only, as in the reference).
    pub train_loss: f64,
    /// Its terms by name, means per forward (ET: `coeff`, `ade`, `fde`; Euclidean STGCNN and
    /// SGCN: `nll`; Euclidean PECNet: `rcl`, `kld`, `adl`, per step); empty in records written
    /// before they were logged.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub train_terms: BTreeMap<String, f64>,
    /// Optimizer steps taken.
    #[serde(default)]
    pub steps: Option<usize>,
    /// The validation (selection) metric; NaN where it was not finite, written as `null` (the
    /// reference's strict `<` never selects such an epoch, and its training goes on).
    #[serde(deserialize_with = "nan_for_null")]
    pub val: f64,
    /// Seconds of training.
    pub train_seconds: f64,
    /// Seconds of validation.
    #[serde(default)]
    pub val_seconds: Option<f64>,
}

/// One invocation that trained part of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Invocation {
    /// The first epoch it trained.
    pub first_epoch: usize,
    /// Who ran it (commit, command, …), as the caller described it.
    pub by: Value,
}

/// The record of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// Record format version ([`RECORD_VERSION`]; 1 for records written before versioning).
    #[serde(default = "unversioned")]
    pub version: u32,
    /// Epochs completed over all invocations.
    pub epochs_done: usize,
    /// Lowest validation metric so far.
    pub best_val: Option<f64>,
    /// Its epoch.
    pub best_epoch: Option<usize>,
    /// Every epoch, in order (empty in per-epoch snapshots, which keep only what loading needs).
    pub history: Vec<EpochRecord>,
    /// Seconds of the ET-state fit (0 for the Euclidean baseline).
    pub init_seconds: f64,
    /// `min_fde` (ET), `nll` (Euclidean STGCNN and SGCN) or `pecnet_ade` (Euclidean PECNet: the
    /// §3.4 protocol ADE, in the data's unit); `EuclideanRecipe::val_metric`.
    pub val_metric: String,
    /// Who trained which epochs.
    #[serde(default)]
    pub invocations: Vec<Invocation>,
    /// The scenes of train and val it is limited to (`RunOptions::scene_limit`); part of the
    /// resume guard, so that one history never mixes two data sets.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_limit: Option<usize>,
    /// The run's config (set from the first epoch on).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<TrainConfig>,
    /// The backbone and its sizes, so that loading builds what the run trained (ET space).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backbone: Option<et_registry::BackboneConfig>,
    /// The descriptor state (ET space; `checkpoint::et_state_json`), or null.
    #[serde(default)]
    pub et_state: Value,
    /// The frozen, pre-trained part a model was trained on (the Euclidean AgentFormer's stage 2:
    /// the stage-1 snapshot it loaded, that run's epochs and reductions, the weights' checksum),
    /// or null.
    #[serde(default, skip_serializing_if = "Value::is_null")]
    pub frozen: Value,
    /// Keys of a newer or older format that this version does not interpret, kept as they were.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, Value>,
}

impl RunRecord {
    /// A run before its first epoch.
    pub fn fresh(init_seconds: f64, val_metric: &str) -> Self {
        Self {
            version: RECORD_VERSION,
            epochs_done: 0,
            best_val: None,
            best_epoch: None,
            history: Vec::new(),
            init_seconds,
            val_metric: val_metric.into(),
            invocations: Vec::new(),
            scene_limit: None,
            config: None,
            backbone: None,
            et_state: Value::Null,
            frozen: Value::Null,
            extra: serde_json::Map::new(),
        }
    }

    /// Parses a record; `path` names the file in errors.
    pub fn from_json(value: Value, path: &Path) -> Result<Self> {
        let record: Self = serde_json::from_value(value)
            .map_err(|e| Error::Checkpoint { path: path.to_path_buf(), message: format!("run record: {e}") })?;
        if record.version > RECORD_VERSION {
            return Err(Error::Checkpoint {
                path: path.to_path_buf(),
                message: format!("run record version {} is newer than this code's {RECORD_VERSION}", record.version),
            });
        }
        Ok(record)
    }

    /// The record as JSON, at the current version.
    pub fn to_json(&self) -> Value {
        let current = Self { version: RECORD_VERSION, ..self.clone() };
        serde_json::to_value(current).expect("run records serialise")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unversioned_record_reads_as_version_1_and_keeps_unknown_keys() {
        let old = serde_json::json!({"epochs_done": 2, "best_val": 0.5, "best_epoch": 1, "init_seconds": 3.0,
            "val_metric": "min_fde", "history": [
                {"epoch": 0, "lr": 0.001, "train_loss": 1.0, "val": 0.6, "train_seconds": 2.0},
                {"epoch": 1, "lr": 0.001, "train_loss": 0.9, "steps": 4, "val": 0.5, "train_seconds": 2.0, "val_seconds": 0.1}],
            "note": "kept"});
        let record = RunRecord::from_json(old, Path::new("state.json")).expect("reads");
        assert_eq!((record.version, record.epochs_done, record.best_epoch), (1, 2, Some(1)));
        assert_eq!(record.history[1].steps, Some(4));
        let written = record.to_json();
        assert_eq!(written["version"], RECORD_VERSION);
        assert_eq!(written["note"], "kept");
        assert_eq!(RunRecord::from_json(written, Path::new("state.json")).expect("rereads").history, record.history);
    }

    #[test]
    fn a_non_finite_validation_metric_round_trips_as_nan() {
        let mut record = RunRecord::fresh(0.0, "nll");
        let epoch = |epoch, val| EpochRecord {
            epoch,
            lr: 0.01,
            train_loss: -1.0,
            train_terms: BTreeMap::new(),
            steps: Some(1),
            val,
            train_seconds: 1.0,
            val_seconds: None,
        };
        record.history = vec![epoch(0, -0.5), epoch(1, f64::NAN), epoch(2, f64::INFINITY)];
        let written = record.to_json();
        assert!(written["history"][1]["val"].is_null() && written["history"][2]["val"].is_null());
        let read = RunRecord::from_json(written, Path::new("state.json")).expect("a null val reads");
        assert_eq!(read.history[0].val, -0.5);
        assert!(read.history[1].val.is_nan() && read.history[2].val.is_nan());
        let text = serde_json::json!({"epoch": 0, "lr": 0.01, "train_loss": 1.0, "val": "x", "train_seconds": 1.0});
        assert!(serde_json::from_value::<EpochRecord>(text).is_err(), "only null stands for a non-finite value");
    }

    #[test]
    fn a_newer_or_malformed_record_is_an_error_naming_the_file() {
        let newer = serde_json::json!({"version": RECORD_VERSION + 1, "epochs_done": 0, "best_val": null,
            "best_epoch": null, "history": [], "init_seconds": 0.0, "val_metric": "nll"});
        let error = RunRecord::from_json(newer, Path::new("runs/x/state.json")).expect_err("newer");
        assert!(error.to_string().contains("runs/x/state.json") && error.to_string().contains("newer"), "{error}");
        let bad = serde_json::json!({"epochs_done": "two"});
        assert!(RunRecord::from_json(bad, Path::new("s.json")).is_err());
    }
}
