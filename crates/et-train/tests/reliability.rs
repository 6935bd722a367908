//! Bad input to training and loading is an error naming what is wrong, never a panic.

use et_train::{RunOptions, TrainConfig, TrainSummary, load_trained, train};
use serde_json::Value;

fn config() -> TrainConfig {
    TrainConfig { dataset: "zara1".into(), num_epochs: 2, batch_size: 8, ..TrainConfig::default() }
}

fn options(scene_limit: usize, stop_after: Option<usize>) -> RunOptions {
    RunOptions { scene_limit: Some(scene_limit), stop_after, ..RunOptions::default() }
}

#[test]
fn a_zero_scene_limit_is_an_error() {
    let root = tempfile::tempdir().expect("tempdir");
    let error = train(&config(), root.path(), &options(0, None)).expect_err("no scenes");
    assert!(error.to_string().contains("scene-limit"), "{error}");
}

#[test]
fn a_run_resumes_only_with_the_scene_limit_it_started_with() {
    let root = tempfile::tempdir().expect("tempdir");
    train(&config(), root.path(), &options(8, Some(1))).expect("first epoch");
    let error = train(&config(), root.path(), &options(9, None)).expect_err("another limit");
    let message = error.to_string();
    assert!(message.contains("scene limit") && message.contains("state.json"), "{message}");
    train(&config(), root.path(), &options(8, None)).expect("the same limit resumes");
}

#[test]
fn a_stored_state_of_the_wrong_shape_is_an_error_naming_the_file() {
    let root = tempfile::tempdir().expect("tempdir");
    train(&config(), root.path(), &options(8, None)).expect("trains");
    let best = root.path().join("best");
    let path = best.join("state.json");
    let original: Value = serde_json::from_str(&std::fs::read_to_string(&path).expect("reads")).expect("json");
    type Edit = (&'static str, fn(&mut Value));
    let edits: [Edit; 3] = [
        ("k = 0", |s| s["config"]["k"] = 0.into()),
        ("anchors with 5 rows", |s| {
            let rows = s["et_state"]["moving"]["anchors"].as_array_mut().expect("rows");
            rows.truncate(5);
        }),
        ("u_obs of the wrong shape", |s| {
            let rows = s["et_state"]["static"]["u_obs"].as_array_mut().expect("rows");
            rows.pop();
        }),
    ];
    for (what, edit) in edits {
        let mut state = original.clone();
        edit(&mut state);
        std::fs::write(&path, state.to_string()).expect("writes");
        let error = load_trained(&best, tch::Device::Cpu).err().unwrap_or_else(|| panic!("{what} loaded"));
        assert!(error.to_string().contains("state.json"), "{what}: {error}");
    }
}

#[test]
fn a_prediction_that_is_not_finite_is_an_error_naming_the_cause() {
    let root = tempfile::tempdir().expect("tempdir");
    train(&config(), root.path(), &options(8, None)).expect("trains");
    let best = root.path().join("best");
    let trained = load_trained(&best, tch::Device::Cpu).expect("loads");
    let mut obs = ndarray::Array3::<f64>::zeros((2, 8, 2));
    for t in 0..8 {
        obs[[0, t, 0]] = t as f64 * 0.4;
        obs[[1, t, 1]] = t as f64 * 0.3;
    }
    trained.predict(obs.view()).expect("a sane scene predicts");
    obs[[1, 7, 0]] = 1e39;
    let error = trained.predict(obs.view()).expect_err("1e39 overflows float32");
    assert!(error.to_string().contains("observed coordinate"), "{error}");

    // Weights with a NaN (written as a diverged run would leave them, with no checksum to fail).
    let weights = best.join("weights.safetensors");
    let mut tensors = tch::Tensor::read_safetensors(&weights).expect("reads");
    let _ = tensors[0].1.fill_(f64::NAN);
    tch::Tensor::write_safetensors(&tensors, &weights).expect("writes");
    let state_path = best.join("state.json");
    let mut state: Value = serde_json::from_str(&std::fs::read_to_string(&state_path).expect("reads")).expect("json");
    state.as_object_mut().expect("object").remove("checksums");
    std::fs::write(&state_path, state.to_string()).expect("writes");
    let trained = load_trained(&best, tch::Device::Cpu).expect("loads");
    let error = trained.test(Some(2)).expect_err("NaN weights");
    assert!(error.to_string().contains("weights are not finite"), "{error}");
}

#[test]
fn a_finished_run_reports_its_end_without_reading_the_data_again() {
    let root = tempfile::tempdir().expect("tempdir");
    let data = root.path().join("data");
    let copy = data.join("zara1");
    for split in ["train", "val"] {
        let from = common_data_dir().join("zara1").join(split);
        std::fs::create_dir_all(copy.join(split)).expect("creates");
        for entry in std::fs::read_dir(&from).expect("the workspace's zara1 data") {
            let path = entry.expect("an entry").path();
            std::fs::copy(&path, copy.join(split).join(path.file_name().expect("a file"))).expect("copies");
        }
    }
    let config = TrainConfig { data_dir: Some(data.display().to_string()), ..config() };
    let run = root.path().join("run");
    let first = train(&config, &run, &options(8, None)).expect("trains");
    assert!(first.finished && first.epochs == 2, "{first:?}");
    std::fs::remove_dir_all(&data).expect("removes the data");
    let again = train(&config, &run, &options(8, None)).expect("a finished run needs no data");
    assert_eq!(again, TrainSummary { train_seconds_per_epoch: 0.0, ..first });
    // A run with epochs left does need them, and says which.
    let unfinished = TrainConfig { num_epochs: 3, ..config };
    let error = train(&unfinished, &root.path().join("other"), &options(8, None)).expect_err("no data");
    assert!(error.to_string().contains("zara1"), "{error}");
}

/// The workspace's `data/`.
fn common_data_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data")
}
