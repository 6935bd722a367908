//! Checkpoints: a folder per snapshot (`weights.safetensors`, `optimizer.safetensors`,
//! `state.json`), written under a temporary name and renamed into place, so a reader — or a run
//! killed at any moment — only ever sees a complete snapshot.

use std::path::{Path, PathBuf};

use et_anchors::{Anchors, SpaceAnchors};
use et_descriptor::{EtDescriptor, EtSpace, NormMode, TruncatedBasis};
use et_model::EtState;
use ndarray::{Array2, ArrayView2};
use serde_json::{Value, json};
use tch::Tensor;
use tch::nn::VarStore;

use crate::error::{Error, Result, io};

fn matrix_json(m: ArrayView2<f64>) -> Value {
    Value::Array(m.rows().into_iter().map(|r| json!(r.to_vec())).collect())
}

fn matrix_from(v: &Value, path: &Path, what: &str) -> Result<Array2<f64>> {
    let bad = || Error::Checkpoint { path: path.to_path_buf(), message: format!("{what}: expected a numeric matrix") };
    let rows = v.as_array().ok_or_else(bad)?;
    let data: Vec<Vec<f64>> = rows
        .iter()
        .map(|r| r.as_array().map(|c| c.iter().filter_map(Value::as_f64).collect()))
        .collect::<Option<_>>()
        .ok_or_else(bad)?;
    let cols = data.first().map_or(0, Vec::len);
    if data.iter().any(|r| r.len() != cols) {
        return Err(bad());
    }
    Array2::from_shape_vec((data.len(), cols), data.into_iter().flatten().collect()).map_err(|_| bad())
}

/// The descriptor state as JSON.
pub fn et_state_json(state: &EtState) -> Value {
    let group = |d: &EtDescriptor, a: &Anchors| json!({"u_obs": matrix_json(d.obs.vectors()), "u_pred": matrix_json(d.pred.vectors()), "anchors": matrix_json(a.centers())});
    json!({
        "static_dist": state.space.static_dist,
        "moving": group(&state.space.moving, &state.anchors.moving),
        "static": group(&state.space.stationary, &state.anchors.stationary),
    })
}

/// Inverse of [`et_state_json`].
pub fn et_state_from_json(v: &Value, path: &Path) -> Result<EtState> {
    let group = |name: &str, mode| -> Result<(EtDescriptor, Anchors)> {
        let g = &v[name];
        let descriptor = EtDescriptor {
            obs: TruncatedBasis::from_vectors(matrix_from(&g["u_obs"], path, &format!("{name}.u_obs"))?),
            pred: TruncatedBasis::from_vectors(matrix_from(&g["u_pred"], path, &format!("{name}.u_pred"))?),
            mode,
        };
        Ok((descriptor, Anchors::from_centers(matrix_from(&g["anchors"], path, &format!("{name}.anchors"))?)))
    };
    let (moving, moving_anchors) = group("moving", NormMode::MOVING)?;
    let (stationary, static_anchors) = group("static", NormMode::STATIC)?;
    let static_dist = v["static_dist"].as_f64().ok_or_else(|| Error::Checkpoint {
        path: path.to_path_buf(),
        message: "static_dist: expected a number".into(),
    })?;
    Ok(EtState {
        space: EtSpace { moving, stationary, static_dist },
        anchors: SpaceAnchors { moving: moving_anchors, stationary: static_anchors },
    })
}

/// What a snapshot holds besides the weights.
pub struct Snapshot<'a> {
    /// The weights.
    pub vars: &'a VarStore,
    /// Optimizer moments, if this snapshot resumes training.
    pub optimizer: Option<Vec<(String, Tensor)>>,
    /// Everything else, as JSON (epoch, history, config, descriptor state).
    pub state: Value,
}

/// Writes `contents` to `path` through `<path>.tmp-<pid>` and a rename (creating the parent
/// folder), so a reader, or a run killed at any moment, never sees a half-written file.
pub fn write_file_atomic(path: &Path, contents: &[u8]) -> Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    let tmp = PathBuf::from(format!("{}.tmp-{}", path.display(), std::process::id()));
    std::fs::write(&tmp, contents).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// Writes a snapshot to `dir` atomically (through `dir.tmp-<pid>` and a rename).
pub fn save(dir: &Path, snapshot: &Snapshot<'_>) -> Result<()> {
    let tmp = PathBuf::from(format!("{}.tmp-{}", dir.display(), std::process::id()));
    let old = PathBuf::from(format!("{}.old", dir.display()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    snapshot.vars.save(tmp.join("weights.safetensors"))?;
    if let Some(optimizer) = &snapshot.optimizer {
        Tensor::write_safetensors(optimizer, tmp.join("optimizer.safetensors"))?;
    }
    let text = serde_json::to_string_pretty(&snapshot.state).expect("JSON values serialise");
    std::fs::write(tmp.join("state.json"), text).map_err(io(&tmp))?;
    // Keep the previous snapshot as `.old` until the new one is in place.
    let _ = std::fs::remove_dir_all(&old);
    if dir.exists() {
        std::fs::rename(dir, &old).map_err(io(dir))?;
    }
    std::fs::rename(&tmp, dir).map_err(io(dir))?;
    let _ = std::fs::remove_dir_all(&old);
    Ok(())
}

/// The snapshot folder to read: `dir`, or `dir.old` if a save was interrupted between its renames.
pub fn existing(dir: &Path) -> Option<PathBuf> {
    let old = PathBuf::from(format!("{}.old", dir.display()));
    [dir.to_path_buf(), old].into_iter().find(|d| d.join("state.json").exists())
}

/// Reads a snapshot's `state.json`.
pub fn read_state(dir: &Path) -> Result<Value> {
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    serde_json::from_str(&text).map_err(|e| Error::Checkpoint { path, message: format!("not valid JSON: {e}") })
}

/// Loads the weights of a snapshot into `vars`.
pub fn load_weights(dir: &Path, vars: &mut VarStore) -> Result<()> {
    Ok(vars.load(dir.join("weights.safetensors"))?)
}

/// Reads a snapshot's optimizer moments.
pub fn load_optimizer(dir: &Path) -> Result<Vec<(String, Tensor)>> {
    Ok(Tensor::read_safetensors(dir.join("optimizer.safetensors"))?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn snapshot(vars: &VarStore, epoch: u64) -> Snapshot<'_> {
        Snapshot {
            vars,
            optimizer: Some(vec![("step".into(), Tensor::from_slice(&[7i64]))]),
            state: json!({"epochs_done": epoch}),
        }
    }

    #[test]
    fn a_save_replaces_the_snapshot_and_an_interrupted_one_falls_back_to_the_previous() {
        let root = tempfile::tempdir().expect("tempdir");
        let dir = root.path().join("latest");
        let vars = VarStore::new(tch::Device::Cpu);
        let _w = vars.root().var("w", &[2], tch::nn::Init::Const(1.5));
        save(&dir, &snapshot(&vars, 1)).expect("saves");
        save(&dir, &snapshot(&vars, 2)).expect("saves again");
        assert_eq!(read_state(&existing(&dir).expect("present")).expect("reads")["epochs_done"], 2);
        assert!(!PathBuf::from(format!("{}.old", dir.display())).exists(), "the previous snapshot is removed");
        // A kill between the two renames of `save` leaves only `latest.old`: it is used.
        std::fs::rename(&dir, format!("{}.old", dir.display())).expect("rename");
        let fallback = existing(&dir).expect("falls back");
        assert!(fallback.ends_with("latest.old"));
        assert_eq!(load_optimizer(&fallback).expect("reads")[0].0, "step");
        // Nothing at all: no snapshot.
        assert!(existing(&root.path().join("missing")).is_none());
    }

    #[test]
    fn an_atomic_file_write_creates_its_folder_replaces_the_file_and_leaves_no_temporary() {
        let root = tempfile::tempdir().expect("tempdir");
        let path = root.path().join("new/cell.json");
        write_file_atomic(&path, b"first").expect("writes");
        write_file_atomic(&path, b"second").expect("replaces");
        assert_eq!(std::fs::read(&path).expect("reads"), b"second");
        let names: Vec<_> = std::fs::read_dir(root.path().join("new")).expect("lists").flatten().collect();
        assert_eq!(names.len(), 1, "only the file itself remains");
        let error = write_file_atomic(&path.join("under-a-file"), b"x").expect_err("a file is not a folder");
        assert!(error.to_string().contains("cell.json"), "the error names the path: {error}");
    }
}
