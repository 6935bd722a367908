//! Property-based fuzzing of the `evaluate` input (`evaluate::evaluate_file`): arbitrary text and
//! near-valid predictions files (`{"scenes":[{"obs"?,"gt":[N][T][2],"pred":[S][N][T][2],…}]}`)
//! with mutated numbers, shapes and keys, written to temporary files, with arbitrary collision
//! distances. Every input must give metrics or a clean error: no panic, no hang.
//!
//! Deterministic: a fixed seed and case count, no failure persistence. For a long run,
//! `EIGENTRAJ_FUZZ_CASES=100000` and `EIGENTRAJ_FUZZ_SEED=<u64>`.

use std::path::Path;
use std::time::Duration;

use et_fuzz::json::{Step, at, paths};
use et_fuzz::thread_cpu_time;
use proptest::prelude::*;
use serde_json::{Map, Value, json};

use crate::evaluate::evaluate_file;

/// A single case using more CPU time than this is a failure (a hang, or work out of proportion to
/// the input).
const CASE_LIMIT: Duration = Duration::from_secs(10);

/// This file's seed and shrink budget (`et_fuzz::config`).
fn fuzz_config(ci_cases: u32) -> ProptestConfig {
    et_fuzz::config(ci_cases, 0x5eed_e7a7, 2048)
}

/// A coordinate: plausible, or an edge case JSON can carry.
fn coordinate() -> impl Strategy<Value = Value> {
    prop_oneof![
        8 => (-20.0f64..20.0).prop_map(|v| json!(v)),
        1 => any::<f64>().prop_filter("finite", |v| v.is_finite()).prop_map(|v| json!(v)),
        1 => prop::sample::select(vec![
            json!(0), json!(-0.0), json!(1e308), json!(-1e308), json!(1e154), json!(5e-324), json!(1e17),
            json!(u64::MAX), json!(i64::MIN), json!(null), json!("1.0"), json!([1.0]), json!(true),
        ]),
    ]
}

/// A coordinate of a valid file: plausible, rarely an extreme number.
fn valid_coordinate() -> impl Strategy<Value = Value> {
    prop_oneof![
        100 => (-20.0f64..20.0).prop_map(|v| json!(v)),
        1 => any::<f64>().prop_filter("finite", |v| v.is_finite()).prop_map(|v| json!(v)),
        1 => prop::sample::select(vec![json!(0), json!(-0.0), json!(1e308), json!(-1e308), json!(1e154), json!(5e-324)]),
    ]
}

/// A scene with S samples of N pedestrians over T steps, often with the optional keys.
fn scene() -> impl Strategy<Value = Value> {
    (1usize..4, 1usize..5, 1usize..7, 0usize..9).prop_flat_map(|(s, n, t, t_obs)| {
        let points = move |count: usize| prop::collection::vec((valid_coordinate(), valid_coordinate()), count);
        let constant = any::<bool>();
        (points(n * t), points(s * n * t), points(n * t_obs), constant, any::<[bool; 4]>()).prop_map(
            move |(gt, pred, obs, constant, optional)| {
                let nest = |points: &[(Value, Value)], steps: usize| -> Vec<Value> {
                    points
                        .chunks(steps.max(1))
                        .map(|ped| {
                            Value::Array(
                                ped.iter()
                                    .map(|(x, y)| if constant { json!([1.0, 2.0]) } else { json!([x, y]) })
                                    .collect(),
                            )
                        })
                        .collect()
                };
                let mut scene = Map::new();
                scene.insert("gt".into(), Value::Array(nest(&gt, t)));
                let samples: Vec<Value> = pred.chunks(n * t).map(|sample| Value::Array(nest(sample, t))).collect();
                scene.insert("pred".into(), Value::Array(samples));
                if optional[0] {
                    let obs = if t_obs == 0 { vec![json!([]); n] } else { nest(&obs, t_obs) };
                    scene.insert("obs".into(), Value::Array(obs));
                }
                if optional[1] {
                    let steps = if optional[0] { t_obs + t } else { t };
                    scene.insert("frames".into(), json!((0..steps as i64).map(|f| f * 10).collect::<Vec<_>>()));
                }
                if optional[2] {
                    scene.insert("peds".into(), json!((0..n as i64).collect::<Vec<_>>()));
                }
                if optional[3] {
                    scene.insert("file".into(), json!("biwi_eth.txt"));
                }
                Value::Object(scene)
            },
        )
    })
}

fn predictions() -> impl Strategy<Value = Value> {
    (prop::collection::vec(scene(), 0..4), prop::option::of(".{0,4}"), prop::option::of(any::<f64>())).prop_map(
        |(scenes, unit, dt)| {
            let mut doc = json!({"scenes": scenes});
            if let Some(unit) = unit {
                doc["unit"] = json!(unit);
            }
            if let Some(dt) = dt.filter(|v| v.is_finite()) {
                doc["time_step_s"] = json!(dt);
            }
            doc
        },
    )
}

/// One structural edit: replace a node, delete it, duplicate an array's first element, wrap a
/// node in an array, or add an unknown key.
fn edit(doc: &mut Value, target: &prop::sample::Index, kind: u8, value: &Value) {
    let all = paths(doc);
    let path = target.get(&all).clone();
    match kind {
        0 => *at(doc, &path) = value.clone(),
        1 => {
            if let Some((last, parent)) = path.split_last() {
                match (at(doc, parent), last) {
                    (Value::Object(map), Step::Key(key)) => {
                        map.remove(key);
                    }
                    (Value::Array(items), Step::Index(i)) => {
                        items.remove(*i);
                    }
                    _ => {}
                }
            }
        }
        2 => {
            if let Value::Array(items) = at(doc, &path)
                && let Some(first) = items.first().cloned()
            {
                items.push(first);
            }
        }
        3 => {
            let node = at(doc, &path);
            *node = json!([node.clone()]);
        }
        _ => {
            if let Value::Object(map) = at(doc, &path) {
                map.insert("extra".into(), value.clone());
            }
        }
    }
}

fn collision_distance() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => Just(et_metrics::COLLISION_DISTANCE),
        2 => 0.0f64..5.0,
        1 => any::<f64>(),
        1 => prop::sample::select(vec![0.0, -0.2, f64::NAN, f64::INFINITY, f64::MIN_POSITIVE, 1e308]),
    ]
}

/// Scores `text` as a predictions file: metrics that make sense, or an error naming the file.
fn check(text: &str, collision_distance: f64) -> Result<(), TestCaseError> {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("predictions.json");
    std::fs::write(&path, text).expect("writes");
    let started = thread_cpu_time();
    let result = evaluate_file(&path, collision_distance);
    let used = thread_cpu_time() - started;
    prop_assert!(used < CASE_LIMIT, "took {:?}", used);
    match result {
        Ok((predictions, metrics)) => {
            et_fuzz::note("evaluate", "ok");
            let peds: usize = predictions.scenes.iter().map(|s| s.gt.shape()[0]).sum();
            prop_assert_eq!(metrics.len(), peds);
            let columns = [
                &metrics.ade,
                &metrics.fde,
                &metrics.tcc,
                &metrics.col,
                &metrics.jade,
                &metrics.jfde,
                &metrics.ade_of_best_fde,
            ];
            prop_assert!(columns.iter().all(|c| c.len() == peds && c.iter().all(|v| v.is_finite())));
            prop_assert!(metrics.col.iter().all(|c| (0.0..=100.0).contains(c)));
            prop_assert!(metrics.tcc.iter().all(|c| (-1.0..=1.0).contains(c)));
            prop_assert!(metrics.ade.iter().zip(&metrics.jade).all(|(a, j)| *a >= 0.0 && *a <= *j * (1.0 + 1e-12)));
        }
        Err(error) => {
            et_fuzz::note("evaluate", "err");
            let message = format!("{error:#}");
            prop_assert!(message.contains("predictions.json") || message.contains("collision-distance"), "{}", message);
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(fuzz_config(3000))]

    #[test]
    fn arbitrary_text_is_scored_or_refused(
        text in prop_oneof![".{0,200}", "[{}\\[\\]\":,0-9a-z_ .eE+\\-]{0,200}"],
        distance in collision_distance(),
    ) {
        check(&text, distance)?;
    }

    #[test]
    fn near_valid_predictions_are_scored_or_refused(
        doc in predictions(),
        edits in prop::collection::vec((any::<prop::sample::Index>(), 0u8..5, coordinate()), 0..3),
        truncate in prop::option::weighted(0.1, any::<prop::sample::Index>()),
        distance in collision_distance(),
    ) {
        let mut doc = doc;
        for (target, kind, value) in &edits {
            edit(&mut doc, target, *kind, value);
        }
        let mut text = doc.to_string();
        if let Some(at) = truncate {
            let cut = at.index(text.len() + 1);
            text.truncate(text.floor_char_boundary(cut));
        }
        check(&text, distance)?;
    }
}

/// A file that is not there, or not text, is an error naming it.
#[test]
fn unreadable_predictions_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("missing.json");
    let error = evaluate_file(&missing, 0.2).err().expect("missing");
    assert!(format!("{error:#}").contains("missing.json"), "{error:#}");
    let binary = dir.path().join("binary.json");
    std::fs::write(&binary, [0xff, 0xfe, 0x00]).expect("writes");
    let error = evaluate_file(Path::new(&binary), 0.2).err().expect("not UTF-8");
    assert!(format!("{error:#}").contains("binary.json"), "{error:#}");
}
