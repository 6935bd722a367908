//! What eigentraj's property-based fuzz targets share (a test-only crate): deterministic proptest
//! configurations, per-case outcome counts, CPU-time limits and paths into JSON documents.

use std::time::Duration;

use proptest::test_runner::{Config, RngSeed};

/// A deterministic configuration: `ci_cases` cases from `seed`, no failure persistence.
/// `EIGENTRAJ_FUZZ_CASES=<n>` runs `n · ci_cases / 1000` cases instead (so slow targets, with
/// fewer CI cases, stay proportionally fewer) and `EIGENTRAJ_FUZZ_SEED=<u64>` replaces `seed`.
pub fn config(ci_cases: u32, seed: u64, max_shrink_iters: u32) -> Config {
    let cases = std::env::var("EIGENTRAJ_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
        .map_or(ci_cases, |n| scaled_cases(n, ci_cases));
    let seed = std::env::var("EIGENTRAJ_FUZZ_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(seed);
    Config { cases, failure_persistence: None, rng_seed: RngSeed::Fixed(seed), max_shrink_iters, ..Config::default() }
}

/// `requested · ci_cases / 1000`, at least 1, without overflow.
fn scaled_cases(requested: u64, ci_cases: u32) -> u32 {
    let scaled = u128::from(requested) * u128::from(ci_cases) / 1000;
    u32::try_from(scaled.max(1)).unwrap_or(u32::MAX)
}

/// With `EIGENTRAJ_FUZZ_STATS` set, prints one line per case (`fuzz-outcome <target> <outcome>`),
/// to count how often the deep code (an `Ok`, each kind of error) is reached.
pub fn note(target: &str, outcome: &str) {
    if std::env::var_os("EIGENTRAJ_FUZZ_STATS").is_some() {
        eprintln!("fuzz-outcome {target} {outcome}");
    }
}

/// CPU time used by the calling thread. Cases are bounded by it rather than by wall-clock time,
/// which grows with whatever else the machine runs (a case once took 31 s of wall clock beside
/// two trainings and a niced build).
pub fn thread_cpu_time() -> Duration {
    let mut now = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `clock_gettime` writes one `timespec` through the valid pointer it is given.
    #[allow(unsafe_code)]
    let status = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut now) };
    assert_eq!(status, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID)");
    Duration::new(u64::try_from(now.tv_sec).unwrap_or(0), u32::try_from(now.tv_nsec).unwrap_or(0))
}

/// Paths into JSON documents, to pick any node of a valid document and mutate it.
pub mod json {
    use serde_json::Value;

    /// A step into a JSON document.
    #[derive(Debug, Clone, PartialEq, Eq)]
    pub enum Step {
        /// An object's member.
        Key(String),
        /// An array's element.
        Index(usize),
    }

    /// Every path of `value`, depth first; the root is the empty path.
    pub fn paths(value: &Value) -> Vec<Vec<Step>> {
        let mut out = Vec::new();
        collect(value, &mut Vec::new(), &mut out);
        out
    }

    fn collect(value: &Value, prefix: &mut Vec<Step>, out: &mut Vec<Vec<Step>>) {
        out.push(prefix.clone());
        match value {
            Value::Object(map) => {
                for (key, child) in map {
                    prefix.push(Step::Key(key.clone()));
                    collect(child, prefix, out);
                    prefix.pop();
                }
            }
            Value::Array(items) => {
                for (i, child) in items.iter().enumerate() {
                    prefix.push(Step::Index(i));
                    collect(child, prefix, out);
                    prefix.pop();
                }
            }
            _ => {}
        }
    }

    /// The node at `path` (`Value::Null` where it leads nowhere).
    pub fn get<'a>(value: &'a Value, path: &[Step]) -> &'a Value {
        path.iter().fold(value, |v, step| match step {
            Step::Key(k) => &v[k.as_str()],
            Step::Index(i) => &v[*i],
        })
    }

    /// The node at `path`, to replace or edit. `path` must come from [`paths`] of this document
    /// (serde_json panics on an index past an array's end).
    pub fn at<'a>(value: &'a mut Value, path: &[Step]) -> &'a mut Value {
        path.iter().fold(value, |v, step| match step {
            Step::Key(k) => &mut v[k.as_str()],
            Step::Index(i) => &mut v[*i],
        })
    }

    #[cfg(test)]
    mod tests {
        use super::*;
        use serde_json::json;

        #[test]
        fn every_node_has_one_path_and_the_path_leads_back_to_it() {
            let mut doc = json!({"a": [1, {"b": null}], "c": "x"});
            let all = paths(&doc);
            // root, a, a[0], a[1], a[1].b, c
            assert_eq!(all.len(), 6);
            assert_eq!(all[4], [Step::Key("a".into()), Step::Index(1), Step::Key("b".into())]);
            assert_eq!(get(&doc, &all[5]), &json!("x"));
            *at(&mut doc, &all[2]) = json!(7);
            assert_eq!(doc, json!({"a": [7, {"b": null}], "c": "x"}));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requested_cases_scale_with_the_targets_ci_count_and_never_reach_zero_or_overflow() {
        assert_eq!(scaled_cases(100_000, 64), 6_400);
        assert_eq!(scaled_cases(1, 64), 1);
        assert_eq!(scaled_cases(u64::MAX, u32::MAX), u32::MAX);
    }

    #[test]
    fn the_thread_cpu_clock_advances_with_work_on_this_thread() {
        let before = thread_cpu_time();
        let mut x = 0u64;
        while thread_cpu_time() - before < Duration::from_millis(5) {
            x = std::hint::black_box(x.wrapping_add(1));
        }
        assert!(thread_cpu_time() > before);
    }
}
