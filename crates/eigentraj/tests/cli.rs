//! The `eigentraj` commands people script against, run as a user would.

use std::process::{Command, Output};

use serde_json::{Value, json};

fn eigentraj(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_eigentraj")).args(args).output().expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// One scene, two pedestrians 3 steps long, two samples; hand-computed metrics below.
fn predictions() -> Value {
    // Ped 0: gt x = 0, 1, 2 (y 0). Sample 0 exact, sample 1 off by 1 in y everywhere.
    // Ped 1: gt at y = 5; sample 0 off by 2 in x everywhere, sample 1 off by 1 in x.
    json!({"scenes": [{
        "obs": [vec![[0.0, 0.0]; 8], vec![[0.0, 5.0]; 8]],
        "gt":  [[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], [[0.0, 5.0], [0.0, 5.0], [0.0, 5.0]]],
        "pred": [
            [[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], [[2.0, 5.0], [2.0, 5.0], [2.0, 5.0]]],
            [[[0.0, 1.0], [1.0, 1.0], [2.0, 1.0]], [[1.0, 5.0], [1.0, 5.0], [1.0, 5.0]]]
        ]
    }]})
}

#[test]
fn evaluate_scores_predictions_and_writes_json() {
    let dir = tempfile::tempdir().expect("tempdir");
    let input = dir.path().join("pred.json");
    let output = dir.path().join("metrics.json");
    std::fs::write(&input, predictions().to_string()).expect("write");
    let o = eigentraj(&[
        "evaluate",
        "--predictions",
        input.to_str().expect("utf8"),
        "--json",
        output.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&output).expect("written")).expect("json");
    // ADE/FDE: ped 0 → 0 (sample 0), ped 1 → 1 (sample 1).
    assert_eq!(report["per_ped"]["ade"], json!([0.0, 1.0]));
    assert_eq!(report["per_ped"]["fde"], json!([0.0, 1.0]));
    // Joint: sample 0 has mean ADE (0 + 2) / 2 = 1, sample 1 (1 + 1) / 2 = 1: a tie keeps sample 0.
    assert_eq!(report["mean"]["jade"], json!(1.0));
    // They are 5 apart: no collisions. TCC: ped 0 x correlates (1), y constant (0) → 0.5; ped 1 constant → 0.
    assert_eq!(report["per_ped"]["col"], json!([0.0, 0.0]));
    assert_eq!(report["per_ped"]["tcc"], json!([0.5, 0.0]));
    assert_eq!(report["mean"]["ade"], json!(0.5));
    assert!(String::from_utf8_lossy(&o.stdout).contains("ADE (best of S)"));
}

#[test]
fn evaluate_shape_mismatch_names_scene_and_array() {
    let dir = tempfile::tempdir().expect("tempdir");
    let input = dir.path().join("pred.json");
    let mut bad = predictions();
    bad["scenes"][0]["pred"][1][1] = json!([[1.0, 5.0], [1.0, 5.0]]);
    std::fs::write(&input, bad.to_string()).expect("write");
    let o = eigentraj(&["evaluate", "--predictions", input.to_str().expect("utf8")]);
    assert!(!o.status.success());
    let message = stderr(&o);
    assert!(message.contains("scene 0: pred sample 1 pedestrian 1 has 2 steps, expected 3"), "{message}");
}

#[test]
fn evaluate_rejects_malformed_json_naming_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let input = dir.path().join("pred.json");
    std::fs::write(&input, r#"{"scenes": [{"gt": 3}]}"#).expect("write");
    let o = eigentraj(&["evaluate", "--predictions", input.to_str().expect("utf8")]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("pred.json"), "{}", stderr(&o));
}

#[test]
fn data_stats_json_has_every_split() {
    let o = eigentraj(&["data", "stats", "--dataset", "eth", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v["dataset"], "eth");
    // reference-implementation.md §1.3.
    assert_eq!(
        v["splits"]["test"],
        json!({"files": 1, "sequences": 70, "pedestrians": 181, "nonlinear": 147, "moving": 114})
    );
    assert_eq!(v["splits"]["train"]["sequences"], 2785);
    assert_eq!(v["splits"]["val"]["pedestrians"], 5349);
}

#[test]
fn data_stats_reports_a_missing_data_folder() {
    let o = eigentraj(&["data", "stats", "--dataset", "hotel", "--data-dir", "/nonexistent"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("/nonexistent/hotel/train"), "{}", stderr(&o));
}

#[test]
fn both_figures_are_written_as_png_and_svg() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_str().expect("utf8");
    for figure in ["eigenvectors", "rank-k"] {
        let o = eigentraj(&["plot", figure, "--dataset", "zara1", "--out", out]);
        assert!(o.status.success(), "{figure}: {}", stderr(&o));
        for ext in ["png", "svg"] {
            let path = dir.path().join(format!("{figure}-zara1.{ext}"));
            let size = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
            assert!(size > 10_000, "{} is {size} bytes", path.display());
        }
    }
}

#[test]
fn evaluate_refuses_a_collision_distance_that_is_not_a_positive_distance() {
    let dir = tempfile::tempdir().expect("tempdir");
    let input = dir.path().join("pred.json");
    std::fs::write(&input, predictions().to_string()).expect("write");
    for distance in ["0", "-0.2", "NaN"] {
        // `=` so that clap takes "-0.2" as the value, not as an option.
        let option = format!("--collision-distance={distance}");
        let o = eigentraj(&["evaluate", "--predictions", input.to_str().expect("utf8"), &option]);
        assert!(!o.status.success(), "{distance} accepted");
        assert!(stderr(&o).contains("--collision-distance"), "{distance}: {}", stderr(&o));
    }
}

#[test]
fn evaluate_refuses_values_whose_errors_overflow() {
    let dir = tempfile::tempdir().expect("tempdir");
    let input = dir.path().join("pred.json");
    let mut huge = predictions();
    huge["scenes"][0]["pred"][0][1][2] = json!([1e308, -1e308]);
    huge["scenes"][0]["pred"][1][1][2] = json!([1e308, -1e308]);
    huge["scenes"][0]["gt"][1][2] = json!([-1e308, 1e308]);
    std::fs::write(&input, huge.to_string()).expect("write");
    let o = eigentraj(&["evaluate", "--predictions", input.to_str().expect("utf8")]);
    assert!(!o.status.success(), "overflow accepted: {}", String::from_utf8_lossy(&o.stdout));
    assert!(stderr(&o).contains("pred.json") && stderr(&o).contains("pedestrian 1"), "{}", stderr(&o));
}
