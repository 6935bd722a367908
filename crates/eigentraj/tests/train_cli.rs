//! `train`, `test` and `predict` as a user runs them (tiny: 1 epoch on 20 scenes).

use std::process::{Command, Output};

use serde_json::Value;

fn eigentraj(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_eigentraj")).args(args).output().expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn train_test_and_predict_work_end_to_end() {
    let dir = tempfile::tempdir().expect("tempdir");
    let p = |name: &str| dir.path().join(name).to_str().expect("utf8").to_string();
    std::fs::write(
        p("config.json"),
        r#"{"dataset": "zara1", "baseline": "stgcnn", "num_epochs": 1, "batch_size": 16}"#,
    )
    .expect("write");
    let o = eigentraj(&[
        "train",
        "--config",
        &p("config.json"),
        "--dir",
        &p("run"),
        "--scene-limit",
        "20",
        "--state-cache",
        &p("cache"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("\"lr_schd_step\": 64"), "defaults are printed: {}", stderr(&o));
    // Piped (not a terminal): one line per phase and per epoch, naming the metric and its unit.
    for line in ["loaded 20 train and 20 val scenes of zara1", "ET descriptor and anchors of", "epoch 1/1  loss"] {
        assert!(stderr(&o).contains(line), "no {line:?} in: {}", stderr(&o));
    }
    assert!(stderr(&o).contains("val min-FDE") && stderr(&o).contains(" m  best"), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("best validation min-FDE (m)"));

    let o = eigentraj(&["test", "--checkpoint", &p("run/best"), "--json", &p("metrics.json")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let metrics: Value =
        serde_json::from_str(&std::fs::read_to_string(p("metrics.json")).expect("written")).expect("json");
    assert_eq!(metrics["per_ped"]["ade"].as_array().map(Vec::len), Some(2253), "every zara1 test pedestrian");
    assert!(metrics["mean"]["fde"].as_f64().is_some_and(f64::is_finite));

    // A scene of our own: three walkers over 10 frames, one who leaves early.
    let mut scene = String::new();
    for t in 0..10 {
        for ped in 0..3 {
            if ped == 2 && t > 4 {
                continue;
            }
            scene += &format!("{}\t{ped}\t{}\t{}\n", t * 10, 1.0 + 0.4 * f64::from(t), f64::from(ped));
        }
    }
    std::fs::write(p("scene.txt"), scene).expect("write");
    let o =
        eigentraj(&["predict", "--checkpoint", &p("run/best"), "--input", &p("scene.txt"), "--json", &p("pred.json")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let pred: Value = serde_json::from_str(&std::fs::read_to_string(p("pred.json")).expect("written")).expect("json");
    assert_eq!(pred["peds"], serde_json::json!([0.0, 1.0]), "only pedestrians present in the last 8 frames");
    let samples = pred["pred"].as_array().expect("pred");
    assert_eq!(samples.len(), 20);
    assert_eq!(samples[0].as_array().map(Vec::len), Some(2));
    assert_eq!(samples[0][0].as_array().map(Vec::len), Some(12));
}

#[test]
fn unknown_config_keys_are_errors() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("config.json");
    std::fs::write(&config, r#"{"dataset": "eth", "learning_rate": 0.1}"#).expect("write");
    let o =
        eigentraj(&["train", "--config", config.to_str().expect("utf8"), "--dir", dir.path().to_str().expect("utf8")]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("unknown field `learning_rate`"), "{}", stderr(&o));
}
