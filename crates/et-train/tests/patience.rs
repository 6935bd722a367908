//! Early stopping: a run with `patience` P stops exactly P epochs after its best, and a resumed
//! run stops where an uninterrupted one does.

use std::path::Path;

use et_train::{RunOptions, TrainConfig, train};
use serde_json::Value;

fn vals(dir: &Path) -> Vec<f64> {
    let text = std::fs::read_to_string(dir.join("latest/state.json")).expect("state written");
    let state: Value = serde_json::from_str(&text).expect("json");
    state["history"].as_array().expect("history").iter().map(|h| h["val"].as_f64().expect("val")).collect()
}

#[test]
fn patience_stops_after_p_epochs_without_improvement_and_resumes_to_the_same_stop() {
    // A short, noisy run (few scenes, big steps) so that improvements stall early.
    let config = TrainConfig {
        dataset: "zara1".into(),
        num_epochs: 12,
        seed: 3,
        batch_size: 8,
        lr: 1e-2,
        patience: Some(2),
        ..TrainConfig::default()
    };
    let options = |stop_after| RunOptions { scene_limit: Some(24), stop_after, ..RunOptions::default() };
    let root = tempfile::tempdir().expect("tempdir");
    let (a, b) = (root.path().join("a"), root.path().join("b"));

    let whole = train(&config, &a, &options(None)).expect("trains");
    let history = vals(&a);
    assert_eq!(history.len(), whole.epochs);
    // The stop is where the history says it must be, computed here from the values alone.
    let mut best = (f64::INFINITY, 0);
    let mut expected_stop = history.len();
    for (epoch, &v) in history.iter().enumerate() {
        if v < best.0 {
            best = (v, epoch);
        } else if epoch >= best.1 + 2 {
            expected_stop = epoch + 1;
            break;
        }
    }
    assert_eq!(whole.epochs, expected_stop, "history {history:?}");
    assert_eq!(whole.best_epoch, best.1);
    assert!(whole.stopped_early && whole.epochs < config.num_epochs, "this case must stop early: {history:?}");
    assert!(whole.finished);

    // Interrupted after 2 epochs, resumed twice: the same epochs, then nothing more.
    train(&config, &b, &options(Some(2))).expect("first part");
    let resumed = train(&config, &b, &options(None)).expect("resumes");
    assert_eq!((resumed.epochs, resumed.best_epoch), (whole.epochs, whole.best_epoch));
    assert_eq!(vals(&b), history);
    let again = train(&config, &b, &options(None)).expect("nothing left");
    assert_eq!(again.epochs, whole.epochs);
    assert_eq!(vals(&b).len(), history.len());
}
