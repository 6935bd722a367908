//! Checkpoints: a folder per snapshot (`weights.safetensors`, `optimizer.safetensors`,
//! `state.json`), written under a temporary name and renamed into place, so a reader — or a run
//! killed at any moment — only ever sees a complete snapshot.

use std::collections::HashMap;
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
        .map(|r| r.as_array().and_then(|c| c.iter().map(Value::as_f64).collect::<Option<Vec<f64>>>()))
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

/// [`et_fs::write_file_atomic`], with this crate's error.
pub(crate) fn write_file_atomic(path: &Path, contents: &[u8]) -> Result<()> {
    et_fs::write_file_atomic(path, contents).map_err(|e| Error::Io { path: e.path, source: e.source })
}

/// 64-bit FNV-1a of `bytes`, continuing from `hash` (start with [`FNV_OFFSET`]): stable across
/// Rust versions and platforms, unlike `std`'s hasher.
pub(crate) fn fnv1a(bytes: impl IntoIterator<Item = u8>, mut hash: u64) -> u64 {
    for b in bytes {
        hash ^= u64::from(b);
        hash = hash.wrapping_mul(0x100_0000_01b3);
    }
    hash
}

/// The FNV-1a start value.
pub(crate) const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// The binary files of a snapshot, whose checksums `state.json` carries.
const BINARIES: [&str; 2] = ["weights.safetensors", "optimizer.safetensors"];

fn file_checksum(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    Ok(format!("{:016x}", fnv1a(bytes, FNV_OFFSET)))
}

/// Writes a snapshot to `dir` atomically: everything goes into `dir.tmp-<pid>` (its `state.json`
/// last, carrying the checksums of the binary files), which then replaces `dir`. The previous
/// snapshot stays as `dir.old` until the new one is in place, and a complete snapshot is never
/// deleted before another is, so any sequence of kills loses at most the epoch in progress.
pub fn save(dir: &Path, snapshot: &Snapshot<'_>) -> Result<()> {
    let tmp = PathBuf::from(format!("{}.tmp-{}", dir.display(), std::process::id()));
    let old = PathBuf::from(format!("{}.old", dir.display()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    snapshot.vars.save(tmp.join("weights.safetensors"))?;
    if let Some(optimizer) = &snapshot.optimizer {
        Tensor::write_safetensors(optimizer, tmp.join("optimizer.safetensors"))?;
    }
    let mut state = snapshot.state.clone();
    let mut checksums = serde_json::Map::new();
    for name in BINARIES {
        if tmp.join(name).exists() {
            checksums.insert(name.into(), json!(file_checksum(&tmp.join(name))?));
        }
    }
    if let Value::Object(map) = &mut state {
        map.insert("checksums".into(), Value::Object(checksums));
    }
    let text = serde_json::to_string_pretty(&state).expect("JSON values serialise");
    write_file_atomic(&tmp.join("state.json"), text.as_bytes())?;
    if dir.join("state.json").exists() {
        // `dir` is complete: it becomes `.old` (replacing an older one) until `tmp` is in place.
        let _ = std::fs::remove_dir_all(&old);
        std::fs::rename(dir, &old).map_err(io(dir))?;
    } else {
        // An earlier save was interrupted: `.old` may be the only complete snapshot; keep it.
        let _ = std::fs::remove_dir_all(dir);
    }
    std::fs::rename(&tmp, dir).map_err(io(dir))?;
    let _ = std::fs::remove_dir_all(&old);
    clean_stale_temporaries(dir);
    Ok(())
}

/// `dir.tmp-<pid>` folders of processes that no longer exist (after a kill), complete or not.
fn stale_temporaries(dir: &Path) -> Vec<PathBuf> {
    let (Some(parent), Some(name)) = (dir.parent(), dir.file_name().and_then(|n| n.to_str())) else {
        return Vec::new();
    };
    let prefix = format!("{name}.tmp-");
    let Ok(entries) = std::fs::read_dir(if parent.as_os_str().is_empty() { Path::new(".") } else { parent }) else {
        return Vec::new();
    };
    let mut found: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .filter(|e| {
            e.file_name()
                .to_str()
                .and_then(|n| n.strip_prefix(&prefix))
                .and_then(|pid| pid.parse::<u32>().ok())
                .is_some_and(|pid| pid != std::process::id() && !crate::lock::alive(pid))
        })
        .map(|e| e.path())
        .collect();
    found.sort();
    found
}

fn clean_stale_temporaries(dir: &Path) {
    for stale in stale_temporaries(dir) {
        let _ = std::fs::remove_dir_all(stale);
    }
}

/// The snapshot folder to read: `dir`; else `dir.old` (a save interrupted between its renames);
/// else a complete `dir.tmp-<pid>` left by a killed process (its `state.json` is written last).
pub fn existing(dir: &Path) -> Option<PathBuf> {
    let old = PathBuf::from(format!("{}.old", dir.display()));
    [dir.to_path_buf(), old]
        .into_iter()
        .chain(stale_temporaries(dir).into_iter().rev())
        .find(|d| d.join("state.json").exists())
}

/// Checks the binary files of a snapshot against the checksums its `state.json` carries (written
/// by [`save`]; snapshots from before checksums have none and are not checked). Checksums that are
/// there but not an object of hex strings naming the file are an error, not a reason to skip the
/// check (a `"checksums": 0` let corrupt weights load).
fn verify(dir: &Path, name: &str) -> Result<()> {
    let state = read_state(dir)?;
    if !dir.join(name).exists() {
        // What a clone of a cell in progress holds: its record is committed, its weights are not.
        return Err(Error::Checkpoint {
            path: dir.join(name),
            message: "missing beside the snapshot's state.json (a clone carries a run's record, not its \
                      resumable weights); delete the run folder to train it anew"
                .into(),
        });
    }
    let malformed = |found: &Value| Error::Checkpoint {
        path: dir.join("state.json"),
        message: format!("checksums: expected an object with the hex checksum of {name}, found {found}"),
    };
    let expected = match &state["checksums"] {
        Value::Null => return Ok(()),
        Value::Object(map) => match map.get(name) {
            Some(Value::String(expected)) => expected.clone(),
            _ => return Err(malformed(&state["checksums"])),
        },
        other => return Err(malformed(other)),
    };
    let path = dir.join(name);
    let actual = file_checksum(&path)?;
    if actual != expected {
        return Err(Error::Checkpoint {
            path,
            message: format!("checksum {actual} differs from {expected} recorded in state.json: the file is corrupt"),
        });
    }
    Ok(())
}

/// Reads a snapshot's `state.json`.
pub fn read_state(dir: &Path) -> Result<Value> {
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    serde_json::from_str(&text).map_err(|e| Error::Checkpoint { path, message: format!("not valid JSON: {e}") })
}

/// Loads the weights of a snapshot into `vars`: every variable must be stored under its name with
/// its own shape and kind.
///
/// (`VarStore::load` would convert a stored tensor of another kind, which panics for an integer
/// kind and leaves integer weights otherwise, and would broadcast one of another shape.)
pub fn load_weights(dir: &Path, vars: &mut VarStore) -> Result<()> {
    load_weights_under(dir, vars, "")
}

/// [`load_weights`] for the variables whose names start with `prefix` only (a frozen part of the
/// model: the other variables are left as they are).
pub(crate) fn load_weights_under(dir: &Path, vars: &mut VarStore, prefix: &str) -> Result<()> {
    verify(dir, "weights.safetensors")?;
    let path = dir.join("weights.safetensors");
    let stored: HashMap<String, Tensor> = Tensor::read_safetensors(&path)?.into_iter().collect();
    let bad = |message: String| Error::Checkpoint { path: path.clone(), message };
    let mut variables: Vec<(String, Tensor)> =
        vars.variables().into_iter().filter(|(name, _)| name.starts_with(prefix)).collect();
    variables.sort_by(|a, b| a.0.cmp(&b.0));
    tch::no_grad(|| {
        for (name, mut var) in variables {
            let source = stored.get(&name).ok_or_else(|| bad(format!("no tensor {name:?} for this model")))?;
            if source.kind() != var.kind() || source.size() != var.size() {
                return Err(bad(format!(
                    "{name} is {:?} {:?}, expected {:?} {:?} for this model",
                    source.kind(),
                    source.size(),
                    var.kind(),
                    var.size()
                )));
            }
            var.f_copy_(source)?;
        }
        Ok(())
    })
}

/// Reads a snapshot's optimizer moments.
pub fn load_optimizer(dir: &Path) -> Result<Vec<(String, Tensor)>> {
    verify(dir, "optimizer.safetensors")?;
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
    fn an_atomic_write_that_fails_is_this_crate_s_io_error_naming_the_file() {
        let root = tempfile::tempdir().expect("tempdir");
        let blocker = root.path().join("a-file");
        std::fs::write(&blocker, b"not a folder").expect("writes");
        let target = blocker.join("state.json");
        match write_file_atomic(&target, b"{}") {
            Err(Error::Io { path, .. }) => assert!(path.starts_with(&blocker), "{}", path.display()),
            other => panic!("expected an I/O error under {}, got {other:?}", blocker.display()),
        }
        write_file_atomic(&root.path().join("ok.json"), b"{}").expect("a writable folder");
        assert_eq!(std::fs::read(root.path().join("ok.json")).expect("reads"), b"{}");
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
    fn two_kills_in_a_row_lose_at_most_the_epoch_in_progress() {
        let root = tempfile::tempdir().expect("tempdir");
        let dir = root.path().join("latest");
        let old = root.path().join("latest.old");
        let vars = VarStore::new(tch::Device::Cpu);
        let _w = vars.root().var("w", &[2], tch::nn::Init::Const(1.5));
        save(&dir, &snapshot(&vars, 1)).expect("saves");
        // First kill: between the two renames of a save, only `.old` is left.
        std::fs::rename(&dir, &old).expect("rename");
        assert_eq!(read_state(&existing(&dir).expect("old")).expect("reads")["epochs_done"], 1);
        // The next save must not delete `.old` before its own snapshot is in place: a second kill
        // right before its final rename leaves `.old` and a complete temporary.
        save(&dir, &snapshot(&vars, 2)).expect("saves");
        assert_eq!(read_state(&existing(&dir).expect("new")).expect("reads")["epochs_done"], 2);
        assert!(!old.exists(), "the superseded snapshot is removed once the new one is in place");
        // A complete temporary of a killed process, with nothing else left, is used.
        let killed = root.path().join("latest.tmp-4294967295");
        std::fs::rename(&dir, &killed).expect("rename");
        assert_eq!(existing(&dir).expect("the temporary"), killed);
        save(&dir, &snapshot(&vars, 3)).expect("saves");
        assert!(!killed.exists(), "a killed process's temporary is cleaned up");
    }

    #[test]
    fn a_flipped_byte_in_the_weights_is_an_error_naming_the_file() {
        let root = tempfile::tempdir().expect("tempdir");
        let dir = root.path().join("best");
        let mut vars = VarStore::new(tch::Device::Cpu);
        let _w = vars.root().var("w", &[64], tch::nn::Init::Const(1.5));
        save(&dir, &snapshot(&vars, 1)).expect("saves");
        load_weights(&dir, &mut vars).expect("intact");
        let path = dir.join("weights.safetensors");
        let mut bytes = std::fs::read(&path).expect("reads");
        let last = bytes.len() - 1;
        bytes[last] ^= 0x01;
        std::fs::write(&path, bytes).expect("writes");
        let error = load_weights(&dir, &mut vars).expect_err("corrupt");
        assert!(error.to_string().contains("weights.safetensors") && error.to_string().contains("corrupt"), "{error}");
    }

    #[test]
    fn a_snapshot_without_its_weights_is_an_error_saying_how_to_start_anew() {
        let root = tempfile::tempdir().expect("tempdir");
        let dir = root.path().join("latest");
        let mut vars = VarStore::new(tch::Device::Cpu);
        let _w = vars.root().var("w", &[4], tch::nn::Init::Const(1.5));
        save(&dir, &snapshot(&vars, 1)).expect("saves");
        std::fs::remove_file(dir.join("weights.safetensors")).expect("removes");
        let error = load_weights(&dir, &mut vars).expect_err("no weights").to_string();
        assert!(error.contains("weights.safetensors") && error.contains("delete the run folder"), "{error}");
    }
}
