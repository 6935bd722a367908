//! How a results file was produced: commit, command, machine, wall time.

use std::process::Command;
use std::sync::OnceLock;

use serde_json::{Value, json};

/// The commit and time this process started with: what a long run's results come from, even if
/// the tree moves on while it runs.
struct Start {
    commit: String,
    date: String,
}

static START: OnceLock<Start> = OnceLock::new();

fn now() -> String {
    chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true)
}

/// Records the commit (with `-dirty` when tracked files differ from it) at process start.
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
        Start { commit: if dirty { format!("{commit}-dirty") } else { commit }, date: now() }
    });
}

/// Commit and date at process start, command line, finish date, wall time and threads.
pub fn provenance(wall_s: f64, extra: Value) -> Value {
    record_start();
    let start = START.get().expect("recorded");
    let threads = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|t| t.parse::<usize>().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map(usize::from).unwrap_or(1));
    let mut value = json!({
        "commit": start.commit,
        "command": std::env::args().skip(1).fold("cargo xtask".to_string(), |acc, a| acc + " " + &a),
        "started": start.date,
        "date": now(),
        "wall_s": (wall_s * 10.0).round() / 10.0,
        "threads": threads,
    });
    if let (Value::Object(map), Value::Object(more)) = (&mut value, extra) {
        map.extend(more);
    }
    value
}
