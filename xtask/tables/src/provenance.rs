//! How a results file was produced: commit, command, machine, wall time.

use std::process::Command;
use std::sync::OnceLock;
use std::time::Instant;

use serde_json::{Value, json};

/// The commit the checkout held and the time when this process started.
struct Start {
    commit: String,
    date: String,
    instant: Instant,
}

/// The commit this binary was built from (`build.rs`): what its numbers come from, even when the
/// checkout has moved on since.
pub const BUILD_COMMIT: &str = env!("ET_BUILD_COMMIT");

static START: OnceLock<Start> = OnceLock::new();

/// The current UTC time, RFC 3339 to the second.
pub fn now() -> String {
    chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true)
}

/// Records the checkout's commit (with `-dirty` when tracked files differ from it) and the time
/// at process start.
pub fn record_start() {
    START.get_or_init(|| {
        let git = |args: &[&str]| {
            Command::new("git")
                .args(args)
                .output()
                .ok()
                .filter(|o| o.status.success())
                .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        };
        let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
        // Result files written by running jobs do not make the code dirty.
        let dirty = git(&["status", "--porcelain", "--untracked-files=no", "--", ".", ":!results"])
            .is_some_and(|s| !s.is_empty());
        let commit = if dirty { format!("{commit}-dirty") } else { commit };
        if commit != BUILD_COMMIT {
            // A stale build (e.g. a target folder shared with another clone) would otherwise go
            // unnoticed until someone reads two commits in a results file.
            eprintln!(
                "warning: this binary was built from {BUILD_COMMIT}, the checkout is at {commit}; \
                 results record both (`commit`, `checkout_commit`): rebuild before runs whose results you keep"
            );
        }
        Start { commit, date: now(), instant: Instant::now() }
    });
}

/// Seconds since [`record_start`]: the wall time of a report that has no run of its own to time.
pub fn elapsed_s() -> f64 {
    record_start();
    START.get().expect("recorded").instant.elapsed().as_secs_f64()
}

/// This invocation as a user would type it.
pub fn command_line() -> String {
    std::env::args().skip(1).fold("cargo xtask".to_string(), |acc, a| acc + " " + &a)
}

/// The CPU's model name as Linux reports it (`/proc/cpuinfo`), `None` elsewhere.
fn cpu_model() -> Option<String> {
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("model name"))?;
    Some(line.split_once(':')?.1.trim().to_string())
}

/// Who runs this process: the binary's commit, the checkout's commit where it differs, the
/// command line, the start date, the CPU, and the thread counts the libraries use (rayon's pool,
/// as `RAYON_NUM_THREADS` or the machine sets it; libtorch's intra-op threads) with MKL's code
/// path and the CPU's vector extensions (`et_backbone::runtime`: timings and rounding depend on
/// all three).
pub fn invocation() -> Value {
    record_start();
    let start = START.get().expect("recorded");
    let rayon_threads = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|t| t.parse::<usize>().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map(usize::from).unwrap_or(1));
    let mut value = json!({
        "commit": BUILD_COMMIT,
        "command": command_line(),
        "started": start.date,
        "cpu": cpu_model(),
        "rayon_threads": rayon_threads,
    });
    if start.commit != BUILD_COMMIT {
        value["checkout_commit"] = json!(start.commit);
    }
    #[cfg(feature = "torch")]
    {
        value["torch_threads"] = json!(tch::get_num_threads());
        value["mkl_intel_kernels"] = json!(et_backbone::runtime::mkl_intel_kernels());
        value["vector_extensions"] = json!(et_backbone::runtime::vector_extensions());
    }
    value
}

/// [`invocation`], the finish date, `wall_s` (the caller's measured duration, e.g.
/// [`elapsed_s`]) and `extra`.
pub fn provenance(wall_s: f64, extra: Value) -> Value {
    let mut value = invocation();
    value["date"] = json!(now());
    value["wall_s"] = json!((wall_s * 10.0).round() / 10.0);
    if let (Value::Object(map), Value::Object(more)) = (&mut value, extra) {
        map.extend(more);
    }
    value
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_binary_names_the_commit_it_was_built_from() {
        let hash = BUILD_COMMIT.strip_suffix("-dirty").unwrap_or(BUILD_COMMIT);
        assert!(
            hash == "unknown" || (hash.len() == 40 && hash.chars().all(|c| c.is_ascii_hexdigit())),
            "{BUILD_COMMIT}"
        );
        assert_eq!(provenance(1.0, json!({}))["commit"], BUILD_COMMIT);
    }

    #[test]
    fn the_machine_is_recorded_with_mkls_code_path() {
        let value = invocation();
        if cfg!(target_os = "linux") {
            assert!(value["cpu"].as_str().is_some_and(|m| !m.is_empty()), "{value}");
        }
        // main.rs answers MKL's vendor check, so on x86-64 MKL dispatches by the CPU's features.
        #[cfg(feature = "torch")]
        assert_eq!(value["mkl_intel_kernels"].as_bool(), cfg!(target_arch = "x86_64").then_some(true), "{value}");
        #[cfg(feature = "torch")]
        assert_eq!(value["vector_extensions"].as_str(), et_backbone::runtime::vector_extensions(), "{value}");
    }

    #[test]
    fn a_report_records_measured_seconds_and_the_caller_s_duration_apart() {
        let before = elapsed_s();
        std::thread::sleep(std::time::Duration::from_millis(20));
        assert!(elapsed_s() >= before + 0.02);
        let value = provenance(12.34, json!({"seed": 3}));
        assert_eq!(value["wall_s"], 12.3);
        assert_eq!(value["seed"], 3);
        assert!(value["started"].is_string() && value["date"].is_string());
    }
}
