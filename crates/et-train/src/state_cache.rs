//! A cache of fitted ET states (descriptors and anchors), keyed by everything that determines the
//! fit: the fitted trajectories themselves (so the data files' content, the split, any scene limit
//! and the window lengths), k, the static threshold, the number of anchors and the seed. Every cell,
//! test and study on the same split then reuses one fit.
//!
//! An entry is `<dir>/<key hash>.json` holding the key in full and the state. A stale entry (its
//! key differs, e.g. a hash collision), a corrupt one (unreadable JSON, a bad state, a checksum
//! mismatch) or a missing one is refitted and rewritten atomically; a warning names the file.

use std::path::{Path, PathBuf};

use et_anchors::AnchorParams;
use et_model::EtState;
use ndarray::ArrayView3;
use serde_json::{Value, json};

use crate::checkpoint::{FNV_OFFSET, et_state_from_json, et_state_json, fnv1a, write_file_atomic};
use crate::error::Result;

/// Bump when what a fit produces changes (descriptor, anchors or their JSON form).
const FORMAT: u32 = 1;

fn hash_array(a: ArrayView3<f64>, hash: u64) -> u64 {
    let shape = a.shape().iter().flat_map(|&d| (d as u64).to_le_bytes());
    let values = a.iter().flat_map(|v| v.to_bits().to_le_bytes());
    fnv1a(shape.chain(values), hash)
}

/// What determines a fit.
fn key(obs: ArrayView3<f64>, fut: ArrayView3<f64>, k: usize, static_dist: f64, anchors: &AnchorParams) -> Value {
    let data = hash_array(fut, hash_array(obs, FNV_OFFSET));
    json!({"format": FORMAT, "data_fnv1a": format!("{data:016x}"), "trajectories": obs.shape()[0], "k": k,
        "static_dist": static_dist, "anchors": format!("{anchors:?}")})
}

/// Where fitted states are kept.
#[derive(Debug, Clone)]
pub struct StateCache {
    dir: PathBuf,
}

/// How [`StateCache::fit`] got its state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CacheOutcome {
    /// Read from a valid entry.
    Hit,
    /// No entry: fitted and stored.
    Miss,
    /// An entry was stale or corrupt: fitted again and replaced.
    Refitted,
}

impl StateCache {
    /// A cache in `dir` (created when first written).
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    fn entry_path(&self, key: &Value) -> PathBuf {
        let name = fnv1a(key.to_string().into_bytes(), FNV_OFFSET);
        self.dir.join(format!("{name:016x}.json"))
    }

    /// The state `EtState::fit` gives for these arguments, from the cache when a valid entry
    /// exists.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)`.
    pub fn fit(
        &self,
        obs: ArrayView3<f64>,
        fut: ArrayView3<f64>,
        k: usize,
        static_dist: f64,
        anchors: &AnchorParams,
    ) -> Result<(EtState, CacheOutcome)> {
        let key = key(obs, fut, k, static_dist, anchors);
        let path = self.entry_path(&key);
        let outcome = match std::fs::read_to_string(&path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => CacheOutcome::Miss,
            Err(e) => {
                eprintln!("{}: unreadable ET-state cache entry ({e}); refitting", path.display());
                CacheOutcome::Refitted
            }
            Ok(text) => match read_entry(&text, &key, &path).and_then(|state| {
                let s = anchors.clone().check().map_err(|e| e.to_string())?.n_anchors();
                let expected = (2 * obs.shape()[1], 2 * fut.shape()[1], k, s, static_dist);
                consistent(&state, expected).map(|()| state)
            }) {
                Ok(state) => return Ok((state, CacheOutcome::Hit)),
                Err(why) => {
                    eprintln!("{}: {why}; refitting", path.display());
                    CacheOutcome::Refitted
                }
            },
        };
        let state = EtState::fit(obs, fut, k, static_dist, anchors)?;
        let stored = et_state_json(&state);
        let entry = json!({"key": key, "checksum": checksum(&stored), "et_state": stored});
        write_file_atomic(&path, serde_json::to_string(&entry).expect("JSON values serialise").as_bytes())?;
        Ok((state, outcome))
    }
}

/// Whether a stored state is one a fit with these arguments can give: `u_obs` `(2·T_obs, k)`,
/// `u_pred` `(2·T_pred, k)`, anchors `(k, S)` in both groups, finite values, the same threshold.
/// An entry whose checksum was recomputed after an edit would otherwise be used as it is.
fn consistent(
    state: &EtState,
    (obs_dim, pred_dim, k, s, static_dist): (usize, usize, usize, usize, f64),
) -> std::result::Result<(), String> {
    let groups = [
        ("moving", &state.space.moving, &state.anchors.moving),
        ("static", &state.space.stationary, &state.anchors.stationary),
    ];
    for (name, descriptor, anchors) in groups {
        let shapes = [
            ("u_obs", descriptor.obs.vectors().dim(), (obs_dim, k)),
            ("u_pred", descriptor.pred.vectors().dim(), (pred_dim, k)),
            ("anchors", anchors.centers().dim(), (k, s)),
        ];
        for (what, got, expected) in shapes {
            if got != expected {
                return Err(format!("corrupt ET-state cache entry ({name}.{what} is {got:?}, expected {expected:?})"));
            }
        }
        let (u_obs, u_pred, centers) = (descriptor.obs.vectors(), descriptor.pred.vectors(), anchors.centers());
        if !u_obs.iter().chain(u_pred.iter()).chain(centers.iter()).all(|v| v.is_finite()) {
            return Err(format!("corrupt ET-state cache entry ({name} holds non-finite values)"));
        }
    }
    if state.space.static_dist.to_bits() != static_dist.to_bits() {
        return Err(format!(
            "corrupt ET-state cache entry (static_dist {} for {static_dist})",
            state.space.static_dist
        ));
    }
    Ok(())
}

fn checksum(state: &Value) -> String {
    format!("{:016x}", fnv1a(state.to_string().into_bytes(), FNV_OFFSET))
}

fn read_entry(text: &str, key: &Value, path: &Path) -> std::result::Result<EtState, String> {
    let entry: Value = serde_json::from_str(text).map_err(|e| format!("corrupt ET-state cache entry ({e})"))?;
    if entry["key"] != *key {
        return Err("stale ET-state cache entry (its key differs)".into());
    }
    if entry["checksum"].as_str() != Some(checksum(&entry["et_state"]).as_str()) {
        return Err("corrupt ET-state cache entry (checksum mismatch)".into());
    }
    et_state_from_json(&entry["et_state"], path).map_err(|e| format!("corrupt ET-state cache entry ({e})"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

    fn data(shift: f64) -> (Array3<f64>, Array3<f64>) {
        let obs = Array3::from_shape_fn((60, 8, 2), |(n, t, d)| {
            shift + n as f64 * 0.1 + t as f64 * (0.2 + 0.05 * (n % 7) as f64) * if d == 0 { 1.0 } else { 0.3 }
        });
        let fut = Array3::from_shape_fn((60, 12, 2), |(n, t, d)| {
            obs[[n, 7, d]] + (t + 1) as f64 * (0.2 + 0.05 * (n % 7) as f64) * if d == 0 { 1.0 } else { 0.3 }
        });
        (obs, fut)
    }

    #[test]
    fn hit_miss_and_invalidation() {
        let dir = tempfile::tempdir().expect("tempdir");
        let cache = StateCache::new(dir.path());
        let anchors = AnchorParams::new(4).seed(0);
        let (obs, fut) = data(0.0);
        let fresh = EtState::fit(obs.view(), fut.view(), 4, 0.3, &anchors).expect("fits");

        let (first, outcome) = cache.fit(obs.view(), fut.view(), 4, 0.3, &anchors).expect("fits");
        assert_eq!(outcome, CacheOutcome::Miss);
        let (second, outcome) = cache.fit(obs.view(), fut.view(), 4, 0.3, &anchors).expect("reads");
        assert_eq!(outcome, CacheOutcome::Hit);
        // What a run uses of a state (and what checkpoints store) is bit for bit the fitted one.
        let stored = |s: &EtState| et_state_json(s).to_string();
        assert_eq!((stored(&first), stored(&second)), (stored(&fresh), stored(&fresh)));

        // Anything that determines the fit is a different entry: data, k, threshold, seed.
        let (other_obs, other_fut) = data(1.0);
        let (_, outcome) = cache.fit(other_obs.view(), other_fut.view(), 4, 0.3, &anchors).expect("fits");
        assert_eq!(outcome, CacheOutcome::Miss);
        for (k, dist, seed) in [(3, 0.3, 0), (4, 0.4, 0), (4, 0.3, 1)] {
            let params = AnchorParams::new(4).seed(seed);
            let (_, outcome) = cache.fit(obs.view(), fut.view(), k, dist, &params).expect("fits");
            assert_eq!(outcome, CacheOutcome::Miss, "k {k}, static_dist {dist}, seed {seed}");
        }

        // A corrupted entry is detected, refitted and replaced.
        let path = cache.entry_path(&key(obs.view(), fut.view(), 4, 0.3, &anchors));
        let text = std::fs::read_to_string(&path).expect("entry written");
        let tampered = text.replacen("\"anchors\":[[", "\"anchors\":[[1.0e3,", 1);
        assert_ne!(tampered, text);
        std::fs::write(&path, tampered).expect("tamper");
        let (refitted, outcome) = cache.fit(obs.view(), fut.view(), 4, 0.3, &anchors).expect("refits");
        assert_eq!((outcome, stored(&refitted)), (CacheOutcome::Refitted, stored(&fresh)));
        std::fs::write(&path, "{not json").expect("truncate");
        assert_eq!(cache.fit(obs.view(), fut.view(), 4, 0.3, &anchors).expect("refits").1, CacheOutcome::Refitted);
        assert_eq!(cache.fit(obs.view(), fut.view(), 4, 0.3, &anchors).expect("reads").1, CacheOutcome::Hit);
    }
}
