//! `train`, `test` and `predict` as a user runs them (one tiny run: 1 epoch on 20 scenes).

use std::process::{Command, Output};
use std::sync::OnceLock;

use ndarray::{Array1, Array2, Array3, Array4};
use ndarray_npy::NpzReader;
use serde_json::{Value, json};

fn eigentraj(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_eigentraj")).args(args).output().expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// One tiny run shared by the tests of this file: its folder and `train`'s output.
fn trained() -> &'static (tempfile::TempDir, Output) {
    static RUN: OnceLock<(tempfile::TempDir, Output)> = OnceLock::new();
    RUN.get_or_init(|| {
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
        (dir, o)
    })
}

/// A path inside the shared run's folder.
fn path(name: &str) -> String {
    trained().0.path().join(name).to_str().expect("utf8").to_string()
}

fn read_json(path: &str) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("written")).expect("json")
}

#[test]
fn train_reports_every_phase_and_names_its_metric() {
    let o = &trained().1;
    assert!(o.status.success(), "{}", stderr(o));
    assert!(stderr(o).contains("\"lr_schd_step\": 64"), "defaults are printed: {}", stderr(o));
    // Piped (not a terminal): one line per phase and per epoch, naming the metric and its unit.
    for line in ["loaded 20 train and 20 val scenes of zara1", "ET descriptor and anchors of", "epoch 1/1  loss"] {
        assert!(stderr(o).contains(line), "no {line:?} in: {}", stderr(o));
    }
    assert!(stderr(o).contains("val min-FDE") && stderr(o).contains(" m  best"), "{}", stderr(o));
    // The loss terms by name, in the log and in the history.
    assert!(
        stderr(o).contains("(ade ") && stderr(o).contains(" + coeff ") && stderr(o).contains(" + fde "),
        "{}",
        stderr(o)
    );
    let record = read_json(&path("run/latest/state.json"));
    let terms = &record["history"][0]["train_terms"];
    let sum: f64 = ["coeff", "ade", "fde"].iter().filter_map(|t| terms[*t].as_f64()).sum();
    let total = record["history"][0]["train_loss"].as_f64().expect("loss");
    assert!((sum - total).abs() < 1e-5 * total, "terms {terms} do not add up to {total}");
    assert!(String::from_utf8_lossy(&o.stdout).contains("best validation min-FDE (m)"));
    // The binary answers MKL's vendor check (et_backbone::runtime), and the record says so.
    let mkl = &record["invocations"][0]["by"]["mkl_intel_kernels"];
    assert_eq!(mkl.as_bool(), cfg!(target_arch = "x86_64").then_some(true), "record: {}", record["invocations"]);
    let extensions = &record["invocations"][0]["by"]["vector_extensions"];
    assert_eq!(extensions.as_str(), et_backbone::runtime::vector_extensions(), "record: {}", record["invocations"]);
    let kept = &record["invocations"][0]["by"]["keeps_freed_memory"];
    // The child inherits this environment: glibc's defaults stay where it asks for them.
    let glibc = cfg!(all(target_os = "linux", target_env = "gnu"));
    let defaults = std::env::var_os(et_backbone::runtime::MALLOC_DEFAULTS_VAR).is_some_and(|v| v == "1")
        || std::env::var("GLIBC_TUNABLES").is_ok_and(|t| t.contains("glibc.malloc."));
    assert_eq!(kept.as_bool(), glibc.then_some(!defaults), "record: {}", record["invocations"]);
}

#[test]
fn test_exports_metrics_and_predictions_that_evaluate_scores_the_same() {
    let o = eigentraj(&[
        "test",
        "--checkpoint",
        &path("run/best"),
        "--json",
        &path("metrics.json"),
        "--save-predictions",
        &path("predictions.json"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains(" m  FDE"), "the unit is printed");
    let metrics = read_json(&path("metrics.json"));
    assert_eq!(metrics["per_ped"]["ade"].as_array().map(Vec::len), Some(2253), "every zara1 test pedestrian");
    assert_eq!(metrics["scene_files"][0], "crowds_zara01.txt");

    let predictions = read_json(&path("predictions.json"));
    assert_eq!((predictions["unit"].as_str(), predictions["time_step_s"].as_f64()), (Some("m"), Some(0.4)));
    let scene = &predictions["scenes"][0];
    assert_eq!(scene["file"], "crowds_zara01.txt");
    let frames: Vec<i64> = serde_json::from_value(scene["frames"].clone()).expect("integer frame ids");
    assert_eq!(frames.len(), 20, "8 observed and 12 future frame ids");
    assert!(frames.windows(2).all(|w| w[0] < w[1]), "{frames:?}");
    let peds: Vec<i64> = serde_json::from_value(scene["peds"].clone()).expect("integer pedestrian ids");
    assert_eq!(peds.len(), scene["gt"].as_array().map_or(0, Vec::len));

    // The saved predictions are `evaluate`'s input and score exactly as `test` did.
    let o = eigentraj(&["evaluate", "--predictions", &path("predictions.json"), "--metrics", &path("again.json")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let again = read_json(&path("again.json"));
    assert_eq!(again["per_ped"], metrics["per_ped"]);
    assert_eq!(again["mean"], metrics["mean"]);
}

#[test]
fn test_exports_csv_and_npz() {
    let o = eigentraj(&[
        "test",
        "--checkpoint",
        &path("run/best"),
        "--metrics",
        &path("metrics.csv"),
        "--save-predictions",
        &path("predictions.npz"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(path("metrics.csv")).expect("written");
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("scene,file,ped,ade,fde,tcc,col,jade,jfde,ade_of_best_fde"));
    assert_eq!(lines.count(), 2253);

    let mut npz = NpzReader::new(std::fs::File::open(path("predictions.npz")).expect("written")).expect("npz");
    let pred: Array4<f64> = npz.by_name("pred.npy").expect("pred");
    let gt: Array3<f64> = npz.by_name("gt.npy").expect("gt");
    let frames: Array2<i64> = npz.by_name("frames.npy").expect("frames");
    let ped: Array1<i64> = npz.by_name("ped.npy").expect("ped");
    assert_eq!((pred.shape(), gt.shape()), (&[20, 2253, 12, 2][..], &[2253, 12, 2][..]));
    assert_eq!((frames.shape(), ped.len()), (&[2253, 20][..], 2253));

    let o = eigentraj(&["test", "--checkpoint", &path("run/best"), "--metrics", &path("metrics.xlsx")]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("must end in .json, .csv or .npz"), "{}", stderr(&o));
}

/// Three walkers over 10 frames (ids 10, 11, 12), one who leaves early, and one frame after the
/// others with a lone walker.
fn own_scene() -> String {
    let mut scene = String::new();
    for t in 0..10 {
        for ped in 10..13 {
            if ped == 12 && t > 4 {
                continue;
            }
            scene += &format!("{}\t{ped}\t{}\t{}\n", 100 + t * 10, 1.0 + 0.4 * f64::from(t), f64::from(ped));
        }
    }
    scene + "200\t99\t0.0\t0.0\n"
}

#[test]
fn predict_names_ids_frames_and_units_and_warns_of_everyone_left_out() {
    std::fs::write(path("scene.txt"), own_scene()).expect("write");
    let o = eigentraj(&[
        "predict",
        "--checkpoint",
        &path("run/best"),
        "--input",
        &path("scene.txt"),
        "--json",
        &path("pred.json"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let pred = read_json(&path("pred.json"));
    assert_eq!(pred["peds"], json!([10, 11]), "only pedestrians present in all 8 observed frames");
    assert_eq!(pred["obs_frames"], json!([120, 130, 140, 150, 160, 170, 180, 190]));
    assert_eq!(pred["future_frames"][0], json!(200));
    assert_eq!(pred["future_frames"].as_array().map(Vec::len), Some(12));
    assert_eq!(
        (pred["unit"].as_str(), pred["time_step_s"].as_f64(), pred["frame_step"].as_i64()),
        (Some("m"), Some(0.4), Some(10))
    );
    let samples = pred["pred"].as_array().expect("pred");
    assert_eq!(samples.len(), 20);
    assert_eq!(samples[0].as_array().map(Vec::len), Some(2));
    assert_eq!(samples[0][0].as_array().map(Vec::len), Some(12));
    let warnings = stderr(&o);
    for expected in [
        "pedestrian 12 is in 3 of the 8 observed frames",
        "the last 1 frames (200–200) are not used",
        "1 pedestrians are not in the observed frames 120–190",
    ] {
        assert!(warnings.contains(expected), "no {expected:?} in: {warnings}");
    }
}

#[test]
fn predict_refuses_ids_that_are_not_integers_naming_the_line() {
    std::fs::write(path("fractional.txt"), own_scene() + "200\t7.5\t0.0\t0.0\n").expect("write");
    let o = eigentraj(&["predict", "--checkpoint", &path("run/best"), "--input", &path("fractional.txt")]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("fractional.txt:27") && stderr(&o).contains("pedestrian 7.5 is not an integer id"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn predict_into_a_reader_that_stops_early_is_not_a_panic() {
    // 30 walkers: ≈ 700 kB of JSON, far more than a pipe holds, so the writer meets the closed pipe.
    let crowd: String = (0..8)
        .flat_map(|t| {
            (0..30).map(move |ped| format!("{}\t{ped}\t{}\t{}\n", t * 10, 0.4 * f64::from(t), f64::from(ped)))
        })
        .collect();
    std::fs::write(path("crowd.txt"), crowd).expect("write");
    let command = format!(
        "set -o pipefail; '{}' predict --checkpoint '{}' --input '{}' | head -c 10 > /dev/null",
        env!("CARGO_BIN_EXE_eigentraj"),
        path("run/best"),
        path("crowd.txt")
    );
    let o = Command::new("bash").args(["-c", &command]).output().expect("bash runs");
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
}

#[test]
fn help_shows_the_input_and_output_schemas() {
    let evaluate = eigentraj(&["evaluate", "--help"]);
    assert!(String::from_utf8_lossy(&evaluate.stdout).contains("\"pred\": [S][N][T][2]"));
    let predict = eigentraj(&["predict", "--help"]);
    assert!(String::from_utf8_lossy(&predict.stdout).contains("\"future_frames\": [T]"));
}

#[test]
fn an_unwritable_run_folder_is_refused_before_any_training() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("config.json");
    std::fs::write(&config, r#"{"dataset": "zara1", "num_epochs": 1}"#).expect("write");
    // A run folder below a plain file can never be created.
    std::fs::write(dir.path().join("file"), "").expect("write");
    let run = dir.path().join("file/run");
    let o = eigentraj(&["train", "--config", config.to_str().expect("utf8"), "--dir", run.to_str().expect("utf8")]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("file/run"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("loaded "), "the data was loaded before the folder was checked: {}", stderr(&o));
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
