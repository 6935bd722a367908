//! Property-based fuzzing of the JSON config parser (`TrainConfig::from_json`), of checkpoint
//! loading (`load_trained` on a mutated `state.json` + `weights.safetensors`), of the stored ET
//! state (`et_state_from_json`) and of the ET-state cache entries (`StateCache::fit`).
//!
//! Every input must give `Ok` or a clean `Err`: no panic, no hang, no unbounded memory; a loaded
//! model must predict (or refuse to) without panicking. Two real snapshots (ET space and the
//! Euclidean baseline) are trained once per run on 8 scenes of zara1 and then mutated.
//!
//! Deterministic: a fixed seed and case count per target, no failure persistence. For a long run,
//! `EIGENTRAJ_FUZZ_CASES=100000` (scaled down for the slow checkpoint targets) and
//! `EIGENTRAJ_FUZZ_SEED=<u64>`. The regression tests at the end keep the minimal input of every
//! crash found.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use et_anchors::AnchorParams;
use et_fuzz::json::{Step, at, get, paths};
use et_fuzz::thread_cpu_time;
use et_train::{CacheOutcome, RunOptions, StateCache, TrainConfig, et_state_from_json, load_trained, train};
use ndarray::Array3;
use proptest::prelude::*;
use serde_json::{Map, Value, json};

/// A single case using more CPU time than this is a failure (a mutated input must not make the
/// code hang or churn).
const CASE_LIMIT: Duration = Duration::from_secs(20);

/// This file's seed and shrink budget (`et_fuzz::config`).
fn fuzz_config(ci_cases: u32) -> ProptestConfig {
    et_fuzz::config(ci_cases, 0x5eed_e7a1, 1024)
}

// ---------------------------------------------------------------------------------------------
// Mutating JSON documents.

/// A JSON number: plausible, boundary, or absurd.
fn json_number() -> impl Strategy<Value = Value> {
    prop_oneof![
        3 => (0i64..40).prop_map(Value::from),
        1 => any::<i64>().prop_map(Value::from),
        1 => any::<u64>().prop_map(Value::from),
        2 => any::<f64>().prop_filter("JSON numbers are finite", |v| v.is_finite()).prop_map(Value::from),
        2 => prop::sample::select(vec![
            json!(0), json!(-1), json!(1), json!(2), json!(0.5), json!(-0.0), json!(1e17), json!(-1e17),
            json!(1e300), json!(-1e300), json!(5e-324), json!(u64::MAX), json!(i64::MIN), json!(u32::MAX),
            json!(1u64 << 31), json!(1u64 << 40), json!(4096), json!(65536), json!(1_000_000), json!(1e9),
        ]),
    ]
}

/// Any JSON value, biased to numbers and the strings the configs use.
fn json_value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        4 => json_number(),
        1 => Just(Value::Null),
        1 => any::<bool>().prop_map(Value::from),
        2 => prop::sample::select(vec![
            "eth", "zara1", "sdd", "gcs", "ETH", "stgcnn", "sgcn", "pecnet", "agentformer", "lbebm", "implicit",
            "et", "euclidean", "sequenced", "collated", "", "nan", "1", "F32", "I64", "F64", "BOOL",
        ])
        .prop_map(Value::from),
        1 => ".{0,12}".prop_map(Value::from),
    ];
    leaf.prop_recursive(3, 24, 6, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..6).prop_map(Value::Array),
            prop::collection::vec(("[a-z_]{1,8}", inner), 0..4)
                .prop_map(|kv| Value::Object(kv.into_iter().collect::<Map<_, _>>())),
        ]
    })
}

/// One edit of a JSON document.
#[derive(Debug, Clone)]
struct Edit {
    /// Which path: of all of them (`focus` 0), of the numbers (1) or of the arrays and objects (2).
    target: prop::sample::Index,
    focus: u8,
    kind: u8,
    value: Value,
    factor: i32,
}

fn edit() -> impl Strategy<Value = Edit> {
    (any::<prop::sample::Index>(), 0u8..3, 0u8..8, json_value(), -70i32..70)
        .prop_map(|(target, focus, kind, value, factor)| Edit { target, focus, kind, value, factor })
}

/// An edit of one number: scaled by a power of two (kept an integer or made fractional), or
/// replaced by another number.
fn number_edit() -> impl Strategy<Value = Edit> {
    (any::<prop::sample::Index>(), prop_oneof![Just(4u8), Just(5u8), Just(0u8)], json_number(), -70i32..70)
        .prop_map(|(target, kind, value, factor)| Edit { target, focus: 1, kind, value, factor })
}

/// Applies an edit: replace, delete, add an unknown key, scale a number, wrap, truncate an array.
fn apply(doc: &mut Value, edit: &Edit) {
    let mut all = paths(doc);
    let focused: Vec<_> = match edit.focus {
        1 => all.iter().filter(|p| get(doc, p).is_number()).cloned().collect(),
        2 => all.iter().filter(|p| get(doc, p).is_array() || get(doc, p).is_object()).cloned().collect(),
        _ => Vec::new(),
    };
    if !focused.is_empty() {
        all = focused;
    }
    let path = edit.target.get(&all).clone();
    let (parent_path, last) = match path.split_last() {
        Some((last, parent)) => (parent.to_vec(), Some(last.clone())),
        None => (Vec::new(), None),
    };
    let node = at(doc, &path);
    match edit.kind {
        0 | 1 => *node = edit.value.clone(),
        2 => match (at(doc, &parent_path), last) {
            (Value::Object(map), Some(Step::Key(key))) => {
                map.remove(&key);
            }
            (Value::Array(items), Some(Step::Index(i))) => {
                items.remove(i);
            }
            _ => {}
        },
        3 => {
            if let Value::Object(map) = node {
                map.insert("unknown_key".into(), edit.value.clone());
            } else {
                *node = edit.value.clone();
            }
        }
        4 | 5 => {
            if let Some(v) = node.as_f64() {
                let scaled = v * 2f64.powi(edit.factor);
                *node = if edit.kind == 4 && scaled.abs() < 9e15 {
                    json!(scaled.round() as i64)
                } else {
                    Value::from(if scaled.is_finite() { scaled } else { -v })
                };
            } else {
                *node = edit.value.clone();
            }
        }
        6 => *node = json!([node.clone()]),
        _ => {
            if let Value::Array(items) = node {
                let keep = (edit.factor.unsigned_abs() as usize) % (items.len() + 1);
                if edit.factor < 0 {
                    items.truncate(keep);
                } else if let Some(first) = items.first().cloned() {
                    items.push(first);
                }
            } else {
                *node = Value::Null;
            }
        }
    }
}

/// A textual edit of serialised JSON: cut, insert or delete a character.
fn text_edit() -> impl Strategy<Value = (prop::sample::Index, u8, char)> {
    (
        any::<prop::sample::Index>(),
        0u8..3,
        prop::sample::select(vec!['{', '}', '[', ']', ',', ':', '"', '1', '-', 'e', '\\', '\u{0}', 'é']),
    )
}

fn apply_text(text: &mut String, (index, kind, c): &(prop::sample::Index, u8, char)) {
    let boundaries: Vec<usize> = text.char_indices().map(|(i, _)| i).chain([text.len()]).collect();
    let at = *index.get(&boundaries);
    match kind {
        0 => text.truncate(at),
        1 => text.insert(at, *c),
        _ => {
            if at < text.len() {
                text.remove(at);
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Target 1: `TrainConfig::from_json`.

/// Valid configs: every backbone with its sizes written out, the Euclidean baseline, options set.
fn valid_configs() -> Vec<Value> {
    let mut configs = Vec::new();
    for baseline in ["stgcnn", "sgcn", "pecnet", "agentformer", "lbebm", "implicit"] {
        let base = TrainConfig { baseline: baseline.into(), ..TrainConfig::default() };
        let mut with_sizes = serde_json::to_value(&base).expect("serialises");
        with_sizes["backbone"] = serde_json::to_value(base.backbone_config()).expect("serialises");
        configs.push(with_sizes);
    }
    let options = TrainConfig {
        dataset: "sdd".into(),
        static_dist: Some(6.5),
        patience: Some(3),
        batching: Some(et_train::Batching::Collated),
        data_dir: Some("data".into()),
        ..TrainConfig::default()
    };
    configs.push(serde_json::to_value(options).expect("serialises"));
    configs.push(serde_json::to_value(TrainConfig::euclidean_stgcnn("zara2")).expect("serialises"));
    configs.push(json!({"dataset": "hotel", "k": 4, "num_samples": 8}));
    configs
}

/// Checks what `from_json` gives: a clean error, or a config that stays valid, whose accessors
/// work and that survives being written and read back (as every snapshot does).
fn check_config(text: &str) -> Result<(), TestCaseError> {
    let Ok(config) = TrainConfig::from_json(text, "fuzz.json") else {
        et_fuzz::note("config", "err");
        return Ok(());
    };
    et_fuzz::note("config", "ok");
    prop_assert!(config.clone().validated().is_ok());
    let _ = (config.batching(), config.entry().name, config.dataset(), config.static_dist());
    let sizes = config.backbone_config();
    prop_assert!(sizes.validate(config.k as i64).is_ok());
    for epoch in [0, 1, config.lr_schd_step, usize::MAX] {
        let lr = config.lr_at(epoch);
        prop_assert!(lr >= 0.0, "lr_at({}) = {}", epoch, lr);
        if config.lr_schd_gamma <= 1.0 {
            prop_assert!(lr <= config.lr, "lr_at({}) = {} grew with gamma {}", epoch, lr, config.lr_schd_gamma);
        }
    }
    for best in [0, 7, usize::MAX / 2] {
        // One epoch after the best never stops a run with patience ≥ 1.
        prop_assert!(!config.stops_early(best + 1, Some(best)), "stops right after epoch {}", best);
    }
    let _ = config.stops_early(usize::MAX, Some(usize::MAX));
    let written = serde_json::to_string(&config).expect("serialises");
    let reread = TrainConfig::from_json(&written, "written.json");
    prop_assert!(reread.as_ref().is_ok_and(|c| *c == config), "{} does not read back: {:?}", written, reread.err());
    Ok(())
}

proptest! {
    #![proptest_config(fuzz_config(4000))]

    #[test]
    fn arbitrary_text_is_a_config_or_an_error(text in prop_oneof![
        ".{0,200}",
        "[{}\\[\\]\":,0-9a-z_ .eE+\\-]{0,200}",
    ]) {
        check_config(&text)?;
    }

    #[test]
    fn mutated_valid_configs_are_a_config_or_an_error(
        base in prop::sample::select(valid_configs()),
        edits in prop::collection::vec(prop_oneof![1 => number_edit(), 1 => edit()], 0..3),
        text_edits in prop_oneof![4 => Just(Vec::new()), 1 => prop::collection::vec(text_edit(), 1..3)],
    ) {
        let mut doc = base;
        for e in &edits {
            apply(&mut doc, e);
        }
        let mut text = doc.to_string();
        for e in &text_edits {
            apply_text(&mut text, e);
        }
        check_config(&text)?;
    }

    #[test]
    fn deep_and_large_json_is_an_error(depth in 0usize..100_000, wide in 0usize..10_000) {
        let deep = format!("{{\"dataset\": {}{}}}", "[".repeat(depth), "]".repeat(depth));
        check_config(&deep)?;
        let many = format!("{{\"backbone\": {{\"pecnet\": {{\"dec_size\": [{}]}}}}}}", vec!["1"; wide].join(","));
        check_config(&many)?;
    }
}

// ---------------------------------------------------------------------------------------------
// Target 2: snapshots loaded by `load_trained`.

struct Snapshots {
    _root: tempfile::TempDir,
    et: PathBuf,
    euclidean: PathBuf,
}

/// Two real snapshots, trained once per test run (one epoch on 8 scenes of zara1).
fn snapshots() -> &'static Snapshots {
    static SNAPSHOTS: OnceLock<Snapshots> = OnceLock::new();
    SNAPSHOTS.get_or_init(|| {
        let root = tempfile::tempdir().expect("tempdir");
        let options = RunOptions { scene_limit: Some(8), ..RunOptions::default() };
        let et = TrainConfig { dataset: "zara1".into(), num_epochs: 1, batch_size: 8, ..TrainConfig::default() };
        train(&et, &root.path().join("et"), &options).expect("trains the ET snapshot");
        let euclidean = TrainConfig { num_epochs: 1, batch_size: 8, ..TrainConfig::euclidean_stgcnn("zara1") };
        train(&euclidean, &root.path().join("euclidean"), &options).expect("trains the Euclidean snapshot");
        Snapshots { et: root.path().join("et/best"), euclidean: root.path().join("euclidean/best"), _root: root }
    })
}

/// 64-bit FNV-1a, as `state.json` checksums the binary files.
fn fnv1a(bytes: &[u8]) -> String {
    let hash = bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3));
    format!("{hash:016x}")
}

/// How the weights file is mutated.
#[derive(Debug, Clone)]
enum WeightsEdit {
    None,
    FlipByte(prop::sample::Index, u8),
    Truncate(prop::sample::Index),
    Append(Vec<u8>),
    /// The header's JSON edited (shapes, dtypes, offsets), the data kept.
    Header(Vec<Edit>),
    /// One tensor re-declared: 0 flattened, 1 as `[1, numel]`, 2 as I32, 3 as U8 with 4× the
    /// elements, 4 reversed shape, 5 dropped from the header (its bytes too), 6 renamed.
    Tensor(prop::sample::Index, u8),
    /// The first 8 bytes (the header length) replaced.
    HeaderLength(u64),
}

fn weights_edit() -> impl Strategy<Value = WeightsEdit> {
    prop_oneof![
        8 => Just(WeightsEdit::None),
        1 => (any::<prop::sample::Index>(), 1u8..=255).prop_map(|(i, x)| WeightsEdit::FlipByte(i, x)),
        1 => any::<prop::sample::Index>().prop_map(WeightsEdit::Truncate),
        1 => prop::collection::vec(any::<u8>(), 1..16).prop_map(WeightsEdit::Append),
        2 => prop::collection::vec(edit(), 1..3).prop_map(WeightsEdit::Header),
        3 => (any::<prop::sample::Index>(), 0u8..7).prop_map(|(i, k)| WeightsEdit::Tensor(i, k)),
        1 => prop_oneof![any::<u64>(), 0u64..4096].prop_map(WeightsEdit::HeaderLength),
    ]
}

/// A safetensors file as its header and data.
fn split_safetensors(bytes: &[u8]) -> (Map<String, Value>, Vec<u8>) {
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let header: Value = serde_json::from_slice(&bytes[8..8 + n]).expect("a valid header");
    (header.as_object().expect("an object").clone(), bytes[8 + n..].to_vec())
}

fn join_safetensors(header: &Value, data: &[u8]) -> Vec<u8> {
    let text = header.to_string();
    let mut out = (text.len() as u64).to_le_bytes().to_vec();
    out.extend(text.as_bytes());
    out.extend(data);
    out
}

fn mutate_weights(bytes: &[u8], edit: &WeightsEdit) -> Vec<u8> {
    let mut bytes = bytes.to_vec();
    match edit {
        WeightsEdit::None => {}
        WeightsEdit::FlipByte(i, x) => {
            let i = i.index(bytes.len());
            bytes[i] ^= x;
        }
        WeightsEdit::Truncate(i) => bytes.truncate(i.index(bytes.len())),
        WeightsEdit::Append(extra) => bytes.extend(extra),
        WeightsEdit::Header(edits) => {
            let (header, data) = split_safetensors(&bytes);
            let mut header = Value::Object(header);
            for e in edits {
                apply(&mut header, e);
            }
            bytes = join_safetensors(&header, &data);
        }
        WeightsEdit::Tensor(i, kind) => {
            let (mut header, mut data) = split_safetensors(&bytes);
            let names: Vec<String> = header.keys().filter(|k| *k != "__metadata__").cloned().collect();
            let name = i.get(&names).clone();
            let info = header[&name].clone();
            let shape: Vec<u64> = info["shape"].as_array().expect("shape").iter().filter_map(Value::as_u64).collect();
            let numel: u64 = shape.iter().product();
            let mut changed = info.clone();
            match kind {
                0 => changed["shape"] = json!([numel]),
                1 => changed["shape"] = json!([1, numel]),
                2 => changed["dtype"] = json!("I32"),
                3 => {
                    changed["dtype"] = json!("U8");
                    changed["shape"] = json!([numel * 4]);
                }
                4 => changed["shape"] = json!(shape.iter().rev().collect::<Vec<_>>()),
                5 | 6 => {
                    header.remove(&name);
                    let (start, end) = (
                        info["data_offsets"][0].as_u64().expect("offset") as usize,
                        info["data_offsets"][1].as_u64().expect("offset") as usize,
                    );
                    if *kind == 6 {
                        header.insert(format!("{name}_renamed"), info.clone());
                    } else {
                        // Drop its bytes and shift the offsets of the tensors after it.
                        data.drain(start..end);
                        for (_, other) in header.iter_mut() {
                            if let Some(offsets) = other.get_mut("data_offsets").and_then(Value::as_array_mut) {
                                for o in offsets.iter_mut() {
                                    let v = o.as_u64().expect("offset") as usize;
                                    if v >= end {
                                        *o = json!(v - (end - start));
                                    }
                                }
                            }
                        }
                    }
                    return join_safetensors(&Value::Object(header), &data);
                }
                _ => unreachable!(),
            }
            header.insert(name, changed);
            bytes = join_safetensors(&Value::Object(header), &data);
        }
        WeightsEdit::HeaderLength(n) => {
            if bytes.len() >= 8 {
                bytes[..8].copy_from_slice(&n.to_le_bytes());
            }
        }
    }
    bytes
}

/// Edits of `state.json` biased to the keys that decide what is built: (key, value) pairs, a
/// backbone's sizes with one number made large, then generic edits.
#[derive(Debug, Clone)]
struct StateEdit {
    focused: Option<(u8, Value)>,
    sizes: Option<(prop::sample::Index, prop::sample::Index, u64)>,
    edits: Vec<Edit>,
}

fn state_edit() -> impl Strategy<Value = StateEdit> {
    let focused = (0u8..11, prop_oneof![3 => json_number(), 1 => json_value()]);
    let large = prop::sample::select(vec![0, 1, 3, 64, 4096, 100_000, 1 << 20, 1 << 31, 1 << 40, u64::MAX]);
    let sizes = (any::<prop::sample::Index>(), any::<prop::sample::Index>(), large);
    let edits = prop::collection::vec(prop_oneof![2 => number_edit(), 1 => edit()], 0..3);
    (prop::option::weighted(0.5, focused), prop::option::weighted(0.2, sizes), edits)
        .prop_map(|(focused, sizes, edits)| StateEdit { focused, sizes, edits })
}

const BASELINES: [&str; 6] = ["stgcnn", "sgcn", "pecnet", "agentformer", "lbebm", "implicit"];

fn apply_state_edit(state: &mut Value, edit: &StateEdit) {
    if let Some((which, value)) = &edit.focused {
        let (section, key) = match which {
            0 => ("config", "k"),
            1 => ("config", "obs_len"),
            2 => ("config", "pred_len"),
            3 => ("config", "num_samples"),
            4 => ("config", "baseline"),
            5 => ("config", "space"),
            6 => ("", "backbone"),
            7 => ("", "version"),
            8 => ("", "checksums"),
            9 => ("", "config"),
            _ => ("", "et_state"),
        };
        if section.is_empty() {
            state[key] = value.clone();
        } else if state[section].is_object() {
            state[section][key] = value.clone();
        }
    }
    if let Some((baseline, number, large)) = &edit.sizes {
        // A backbone's reference sizes with one number changed, for the run's baseline.
        let baseline = *baseline.get(&BASELINES);
        let mut sizes =
            serde_json::to_value(TrainConfig { baseline: baseline.into(), ..TrainConfig::default() }.backbone_config())
                .expect("serialises");
        let mut all = paths(&sizes);
        all.retain(|p| get(&sizes, p).is_number());
        if !all.is_empty() {
            let path = number.get(&all).clone();
            *at(&mut sizes, &path) = json!(large);
        }
        if state["config"].is_object() {
            state["config"]["baseline"] = json!(baseline);
        }
        state["backbone"] = sizes;
    }
    for e in &edit.edits {
        apply(state, e);
    }
}

/// What to do with the checksums in `state.json` after the files changed.
fn checksum_policy() -> impl Strategy<Value = u8> {
    // 0 keep (a changed file must then fail its checksum), 1 recompute, 2 remove.
    prop_oneof![1 => Just(0u8), 3 => Just(1u8), 1 => Just(2u8)]
}

/// Writes a mutated copy of `snapshot` to a new folder and loads it: `Ok` with a model that
/// predicts or refuses to, or a clean `Err`.
fn check_snapshot(snapshot: &Path, state: &StateEdit, weights: &WeightsEdit, policy: u8) -> Result<(), TestCaseError> {
    let dir = tempfile::tempdir().expect("tempdir");
    let target = dir.path().join("best");
    std::fs::create_dir_all(&target).expect("mkdir");
    let original_weights = std::fs::read(snapshot.join("weights.safetensors")).expect("reads");
    let new_weights = mutate_weights(&original_weights, weights);
    std::fs::write(target.join("weights.safetensors"), &new_weights).expect("writes");
    let mut doc: Value =
        serde_json::from_str(&std::fs::read_to_string(snapshot.join("state.json")).expect("reads")).expect("json");
    apply_state_edit(&mut doc, state);
    match policy {
        0 => {}
        1 => {
            if doc.is_object() {
                doc["checksums"] = json!({"weights.safetensors": fnv1a(&new_weights)});
            }
        }
        _ => {
            if let Some(map) = doc.as_object_mut() {
                map.remove("checksums");
            }
        }
    }
    std::fs::write(target.join("state.json"), doc.to_string()).expect("writes");

    let started = thread_cpu_time();
    let loaded = load_trained(&target, tch::Device::Cpu);
    let used = thread_cpu_time() - started;
    prop_assert!(used < CASE_LIMIT, "loading took {used:?} of CPU");
    let trained = match loaded {
        Ok(trained) => trained,
        Err(error) => {
            let kind = match &error {
                et_train::Error::Checkpoint { message, .. } if message.contains("checksum") => "err-checksum",
                et_train::Error::Checkpoint { .. } => "err-checkpoint",
                et_train::Error::Torch(_) => "err-torch",
                _ => "err-other",
            };
            et_fuzz::note("snapshot", kind);
            if std::env::var_os("EIGENTRAJ_FUZZ_STATS").is_some() {
                eprintln!("fuzz-error {}", error.to_string().chars().take(150).collect::<String>());
            }
            return Ok(());
        }
    };
    let config = &trained.config;
    prop_assert!(config.clone().validated().is_ok());
    let original_checksum = fnv1a(&original_weights);
    if policy == 0 && new_weights != original_weights && doc["checksums"]["weights.safetensors"] == original_checksum {
        return Err(TestCaseError::fail("weights that fail their checksum were loaded"));
    }
    let obs = Array3::from_shape_fn((3, config.obs_len, 2), |(n, t, d)| {
        n as f64 * 0.7 + t as f64 * if d == 0 { 0.4 } else { -0.3 }
    });
    let started = thread_cpu_time();
    let predicted = trained.predict(obs.view());
    et_fuzz::note("snapshot", if predicted.is_ok() { "ok-predicts" } else { "ok-refuses-to-predict" });
    if let Ok(futures) = predicted {
        prop_assert_eq!(futures.dim(), (config.num_samples, 3, config.pred_len, 2));
        prop_assert!(futures.iter().all(|v| v.is_finite()));
    }
    let used = thread_cpu_time() - started;
    prop_assert!(used < CASE_LIMIT, "predicting took {used:?} of CPU");
    Ok(())
}

proptest! {
    #![proptest_config(fuzz_config(150))]

    #[test]
    fn mutated_et_snapshots_load_or_are_refused(
        state in state_edit(),
        weights in weights_edit(),
        policy in checksum_policy(),
    ) {
        check_snapshot(&snapshots().et, &state, &weights, policy)?;
    }

    #[test]
    fn mutated_euclidean_snapshots_load_or_are_refused(
        state in state_edit(),
        weights in weights_edit(),
        policy in checksum_policy(),
    ) {
        check_snapshot(&snapshots().euclidean, &state, &weights, policy)?;
    }
}

// ---------------------------------------------------------------------------------------------
// Target 3: the stored ET state and the ET-state cache.

/// The `et_state` of the ET snapshot.
fn stored_state() -> Value {
    let text = std::fs::read_to_string(snapshots().et.join("state.json")).expect("reads");
    serde_json::from_str::<Value>(&text).expect("json")["et_state"].clone()
}

proptest! {
    #![proptest_config(fuzz_config(2000))]

    #[test]
    fn mutated_et_states_are_read_or_refused(
        edits in prop::collection::vec(prop_oneof![2 => number_edit(), 1 => edit()], 1..4),
        text_edits in prop_oneof![4 => Just(Vec::new()), 1 => prop::collection::vec(text_edit(), 1..3)],
    ) {
        static STATE: OnceLock<Value> = OnceLock::new();
        let mut doc = STATE.get_or_init(stored_state).clone();
        for e in &edits {
            apply(&mut doc, e);
        }
        let mut text = doc.to_string();
        for e in &text_edits {
            apply_text(&mut text, e);
        }
        if let Ok(value) = serde_json::from_str::<Value>(&text) {
            let read = et_state_from_json(&value, Path::new("state.json"));
            et_fuzz::note("et-state", if read.is_ok() { "ok" } else { "err" });
            if let Ok(state) = read {
                // What was read is what is written back.
                let again = et_state_from_json(&et_train::et_state_json(&state), Path::new("state.json"));
                prop_assert!(again.is_ok());
            }
        }
    }
}

/// The fitted data of the cache target: 40 trajectories, 8 observed and 12 future steps.
fn cache_data() -> (Array3<f64>, Array3<f64>) {
    let obs = Array3::from_shape_fn((40, 8, 2), |(n, t, d)| {
        n as f64 * 0.1 + t as f64 * (0.2 + 0.05 * (n % 7) as f64) * if d == 0 { 1.0 } else { 0.3 }
    });
    let fut = Array3::from_shape_fn((40, 12, 2), |(n, t, d)| {
        obs[[n, 7, d]] + (t + 1) as f64 * (0.2 + 0.05 * (n % 7) as f64) * if d == 0 { 1.0 } else { 0.3 }
    });
    (obs, fut)
}

const CACHE_K: usize = 4;
const CACHE_ANCHORS: usize = 5;

fn cache_anchors() -> AnchorParams {
    AnchorParams::new(CACHE_ANCHORS).seed(3).n_runs(1)
}

/// A cache folder holding one valid entry, and that entry's text.
fn cache_entry() -> &'static (tempfile::TempDir, PathBuf, String) {
    static ENTRY: OnceLock<(tempfile::TempDir, PathBuf, String)> = OnceLock::new();
    ENTRY.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tempdir");
        let (obs, fut) = cache_data();
        let (_, outcome) =
            StateCache::new(dir.path()).fit(obs.view(), fut.view(), CACHE_K, 0.3, &cache_anchors()).expect("fits");
        assert_eq!(outcome, CacheOutcome::Miss);
        let path = std::fs::read_dir(dir.path()).expect("lists").next().expect("one entry").expect("entry").path();
        let text = std::fs::read_to_string(&path).expect("reads");
        let name = PathBuf::from(path.file_name().expect("name"));
        (dir, name, text)
    })
}

proptest! {
    #![proptest_config(fuzz_config(200))]

    #[test]
    fn mutated_cache_entries_are_used_or_refitted(
        edits in prop::collection::vec(prop_oneof![1 => number_edit(), 1 => edit()], 1..4),
        text_edits in prop_oneof![3 => Just(Vec::new()), 1 => prop::collection::vec(text_edit(), 1..2)],
        fix_checksum in prop::bool::weighted(0.8),
    ) {
        let (_, name, original) = cache_entry();
        let mut doc: Value = serde_json::from_str(original).expect("json");
        for e in &edits {
            // Mostly in the state, whose checksum is then recomputed so that it is read.
            if fix_checksum && doc["et_state"].is_object() {
                apply(&mut doc["et_state"], e);
            } else {
                apply(&mut doc, e);
            }
        }
        if fix_checksum && doc.is_object() {
            let stored = doc["et_state"].to_string();
            doc["checksum"] = json!(fnv1a(stored.as_bytes()));
        }
        let mut text = doc.to_string();
        for e in &text_edits {
            apply_text(&mut text, e);
        }
        let dir = tempfile::tempdir().expect("tempdir");
        std::fs::write(dir.path().join(name), &text).expect("writes");
        let (obs, fut) = cache_data();
        let started = thread_cpu_time();
        let (state, outcome) =
            StateCache::new(dir.path()).fit(obs.view(), fut.view(), CACHE_K, 0.3, &cache_anchors()).expect("fits");
        let used = thread_cpu_time() - started;
        prop_assert!(used < CASE_LIMIT, "took {used:?} of CPU");
        et_fuzz::note("cache", &format!("{outcome:?}"));
        // Whatever the entry held, the state used has the shapes and finite values of a fit.
        for (descriptor, anchors) in [
            (&state.space.moving, &state.anchors.moving),
            (&state.space.stationary, &state.anchors.stationary),
        ] {
            prop_assert_eq!(descriptor.obs.vectors().dim(), (16, CACHE_K), "{:?}", outcome);
            prop_assert_eq!(descriptor.pred.vectors().dim(), (24, CACHE_K), "{:?}", outcome);
            prop_assert_eq!(anchors.centers().dim(), (CACHE_K, CACHE_ANCHORS), "{:?}", outcome);
            let values = descriptor.obs.vectors().iter().chain(descriptor.pred.vectors().iter()).chain(anchors.centers().iter()).all(|v| v.is_finite());
            prop_assert!(values, "{:?}", outcome);
        }
        prop_assert_eq!(state.space.static_dist, 0.3, "{:?}", outcome);
    }
}

// ---------------------------------------------------------------------------------------------
// Regression tests: the minimal input of every crash the fuzzing found.

/// A copy of a snapshot with `state.json` edited and the weights replaced (their checksum
/// recomputed), loaded.
fn load_edited(
    snapshot: &Path,
    edit: impl FnOnce(&mut Value),
    weights: Option<Vec<(String, tch::Tensor)>>,
) -> et_train::Result<et_train::Trained> {
    let dir = tempfile::tempdir().expect("tempdir");
    let target = dir.path().join("best");
    std::fs::create_dir_all(&target).expect("mkdir");
    let weights_path = target.join("weights.safetensors");
    match weights {
        Some(tensors) => tch::Tensor::write_safetensors(&tensors, &weights_path).expect("writes"),
        None => {
            std::fs::copy(snapshot.join("weights.safetensors"), &weights_path).expect("copies");
        }
    }
    let mut state: Value =
        serde_json::from_str(&std::fs::read_to_string(snapshot.join("state.json")).expect("reads")).expect("json");
    edit(&mut state);
    state["checksums"] = json!({"weights.safetensors": fnv1a(&std::fs::read(&weights_path).expect("reads"))});
    std::fs::write(target.join("state.json"), state.to_string()).expect("writes");
    load_trained(&target, tch::Device::Cpu)
}

fn expect_refused(result: et_train::Result<et_train::Trained>, what: &str, needle: &str) {
    let error = result.err().unwrap_or_else(|| panic!("{what} loaded")).to_string();
    assert!(error.contains("state.json") || error.contains("weights.safetensors"), "{what}: {error}");
    assert!(error.contains(needle), "{what}: {error}");
}

/// `"backbone": {"stgcnn": {"n_txpcnn": 2147483648}}` in `state.json` built 2³¹ TXP-CNN layers:
/// the allocation of 360 GB for their list aborted the process. Refused from the sizes now.
#[test]
fn regression_a_backbone_of_2_pow_31_layers_is_refused_not_allocated() {
    let huge = |s: &mut Value| s["backbone"] = json!({"stgcnn": {"n_txpcnn": 1u64 << 31}});
    expect_refused(load_edited(&snapshots().et, huge, None), "2^31 layers", "parameters");
}

/// `"num_samples": 18446744073709551615` in a Euclidean snapshot (S has no stored counterpart there)
/// loaded, and `predict` panicked in `randn` ("negative dimension -1"; a large S tried to allocate
/// 316 TB instead).
#[test]
fn regression_a_euclidean_snapshot_with_absurd_samples_is_refused() {
    for samples in [u64::MAX, 1 << 40] {
        let huge = |s: &mut Value| s["config"]["num_samples"] = json!(samples);
        expect_refused(load_edited(&snapshots().euclidean, huge, None), "absurd S", "num_samples");
    }
}

/// The weights with one tensor stored as I32 (same bytes, checksum recomputed): `VarStore::load`
/// converted the variable to the stored kind, and `set_data` panicked ("data set to a tensor that
/// requires gradients must be floating point"). A tensor of another kind or shape is an error now;
/// one of shape `[1]` used to be broadcast into the variable silently.
#[test]
fn regression_weights_of_another_kind_or_shape_are_refused() {
    let stored = tch::Tensor::read_safetensors(snapshots().et.join("weights.safetensors")).expect("reads");
    let edited = |change: &dyn Fn(&tch::Tensor) -> tch::Tensor| {
        let mut tensors: Vec<(String, tch::Tensor)> =
            stored.iter().map(|(n, t)| (n.clone(), t.shallow_clone())).collect();
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        let i = tensors.iter().position(|(_, t)| t.numel() > 1).expect("a tensor of several values");
        tensors[i].1 = change(&tensors[i].1);
        tensors
    };
    let int = edited(&|t| t.to_kind(tch::Kind::Int));
    expect_refused(load_edited(&snapshots().et, |_| {}, Some(int)), "I32 weights", "expected Float");
    let scalar = edited(&|t| t.flatten(0, -1).narrow(0, 0, 1).contiguous());
    expect_refused(load_edited(&snapshots().et, |_| {}, Some(scalar)), "a [1] tensor", "expected Float");
    let intact = edited(&|t| t.shallow_clone());
    load_edited(&snapshots().et, |_| {}, Some(intact)).expect("the same tensors load");
}

/// A cache entry with one row of `u_obs` removed and its checksum recomputed was a hit: the run
/// would have used a `(15, k)` basis for 16 observed values. Such an entry is refitted now.
#[test]
fn regression_a_cache_entry_of_the_wrong_shape_is_refitted() {
    let (_, name, original) = cache_entry();
    let mut doc: Value = serde_json::from_str(original).expect("json");
    doc["et_state"]["moving"]["u_obs"].as_array_mut().expect("rows").pop();
    let stored = doc["et_state"].to_string();
    doc["checksum"] = json!(fnv1a(stored.as_bytes()));
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(dir.path().join(name), doc.to_string()).expect("writes");
    let (obs, fut) = cache_data();
    let (state, outcome) =
        StateCache::new(dir.path()).fit(obs.view(), fut.view(), CACHE_K, 0.3, &cache_anchors()).expect("fits");
    assert_eq!((outcome, state.space.moving.obs.vectors().dim()), (CacheOutcome::Refitted, (16, CACHE_K)));
}

/// `"patience": 18446744073709551615` ("never stop"): `best + 1 + patience` wrapped to `best`, so
/// the run stopped right after its best epoch (a panic in a debug build). It saturates now; and
/// `lr_at` no longer wraps its step count past 2³¹ steps into a negative power.
#[test]
fn regression_a_huge_patience_never_stops_and_the_schedule_does_not_wrap() {
    let config = TrainConfig::from_json(r#"{"patience": 18446744073709551615}"#, "p.json").expect("valid");
    assert!(!config.stops_early(1, Some(0)));
    assert!(!config.stops_early(1000, Some(999)));
    let config = TrainConfig { lr_schd_step: 1, ..TrainConfig::default() };
    let lr = config.lr_at(1 << 32 | 1 << 31);
    assert!((0.0..=config.lr).contains(&lr), "{lr}");
}

/// `"checksums": 0` in `state.json` skipped the check as for a snapshot from before checksums, so
/// weights with a flipped byte loaded. Checksums of the wrong form are an error now.
#[test]
fn regression_checksums_of_the_wrong_form_are_an_error_not_skipped() {
    let dir = tempfile::tempdir().expect("tempdir");
    let target = dir.path().join("best");
    std::fs::create_dir_all(&target).expect("mkdir");
    let mut weights = std::fs::read(snapshots().et.join("weights.safetensors")).expect("reads");
    let last = weights.len() - 1;
    weights[last] ^= 1;
    std::fs::write(target.join("weights.safetensors"), &weights).expect("writes");
    let text = std::fs::read_to_string(snapshots().et.join("state.json")).expect("reads");
    let mut state: Value = serde_json::from_str(&text).expect("json");
    for checksums in [json!(0), json!("x"), json!({}), json!({"weights.safetensors": 7})] {
        state["checksums"] = checksums.clone();
        std::fs::write(target.join("state.json"), state.to_string()).expect("writes");
        expect_refused(load_trained(&target, tch::Device::Cpu), &format!("checksums {checksums}"), "checksums");
    }
}

/// Resuming from an optimizer state whose moments have another shape (checksum recomputed)
/// panicked in `copy_`; they count as missing now, a clean error naming the file.
#[test]
fn regression_an_optimizer_state_of_another_shape_is_an_error() {
    let root = tempfile::tempdir().expect("tempdir");
    let config = TrainConfig { dataset: "zara1".into(), num_epochs: 2, batch_size: 8, ..TrainConfig::default() };
    let options = |stop_after| RunOptions { scene_limit: Some(8), stop_after, ..RunOptions::default() };
    train(&config, root.path(), &options(Some(1))).expect("first epoch");
    let latest = root.path().join("latest");
    let path = latest.join("optimizer.safetensors");
    let mut tensors = tch::Tensor::read_safetensors(&path).expect("reads");
    let moment = tensors.iter_mut().find(|(n, _)| n.starts_with("exp_avg.")).expect("a moment");
    moment.1 = tch::Tensor::zeros([3, 5, 7], (tch::Kind::Float, tch::Device::Cpu));
    let step = tensors.iter_mut().find(|(n, _)| n == "step").expect("step");
    step.1 = tch::Tensor::zeros([0], (tch::Kind::Int64, tch::Device::Cpu));
    tch::Tensor::write_safetensors(&tensors, &path).expect("writes");
    let state_path = latest.join("state.json");
    let mut state: Value = serde_json::from_str(&std::fs::read_to_string(&state_path).expect("reads")).expect("json");
    state["checksums"]["optimizer.safetensors"] = json!(fnv1a(&std::fs::read(&path).expect("reads")));
    std::fs::write(&state_path, state.to_string()).expect("writes");
    let error = train(&config, root.path(), &options(None)).expect_err("mismatched moments").to_string();
    assert!(error.contains("optimizer state lacks") && error.contains("step"), "{error}");
}
