//! Table 2 as a regression check: the committed ET-STGCNN checkpoints (`results/cells/`), tested by
//! today's code (data, descriptor, model, metrics), must give the metrics their `cell.json`
//! recorded when they were trained, and those must stay within ±0.02 m of the paper's ADE/FDE.
//! The Euclidean checkpoints must reproduce their recorded (seeded, sampled) metrics.

use std::path::{Path, PathBuf};

use serde_json::Value;

/// Paper Table 2, ET-STGCNN: (scene, ADE, FDE).
const PAPER_ET_STGCNN: [(&str, f64, f64); 5] = [
    ("eth", 0.365, 0.582),
    ("hotel", 0.147, 0.220),
    ("univ", 0.246, 0.427),
    ("zara1", 0.217, 0.393),
    ("zara2", 0.168, 0.290),
];

fn cell(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../results/cells").join(name)
}

/// Tests the cell's checkpoint now, asserts that it gives the ADE/FDE its `cell.json` recorded,
/// and returns them.
fn retest_matches_record(name: &str) -> [f64; 2] {
    let dir = cell(name);
    let text = std::fs::read_to_string(dir.join("cell.json")).expect("the cell is committed");
    let record: Value = serde_json::from_str(&text).expect("cell.json is JSON");
    let recorded = [record["ade"].as_f64().expect("ade"), record["fde"].as_f64().expect("fde")];
    let trained = et_train::load_trained(&dir.join("run/best"), tch::Device::Cpu).expect("checkpoint loads");
    let metrics = trained.test(None).expect("test pass").mean();
    let now = [metrics.ade, metrics.fde];
    for (i, what) in ["ADE", "FDE"].iter().enumerate() {
        assert!((now[i] - recorded[i]).abs() < 1e-4, "{name} {what}: recorded {} but now {}", recorded[i], now[i]);
    }
    now
}

#[test]
fn et_stgcnn_checkpoints_reproduce_their_metrics_within_the_papers_band() {
    for (scene, ade, fde) in PAPER_ET_STGCNN {
        let name = format!("stgcnn-et-{scene}-s0");
        let now = retest_matches_record(&name);
        assert!((now[0] - ade).abs() <= 0.02 && (now[1] - fde).abs() <= 0.02, "{name}: {now:?} vs paper {ade}/{fde}");
    }
}

#[test]
fn the_sdd_checkpoint_reproduces_its_pixel_metrics() {
    // Trained on pixels ÷ 20 and tested in pixels (docs/pixels.md): a change to either side of
    // the scaling, or to the SDD loader, moves these.
    retest_matches_record("stgcnn-et-sdd-s0");
}

#[test]
fn euclidean_stgcnn_checkpoints_reproduce_their_sampled_metrics() {
    for scene in ["eth", "zara1"] {
        retest_matches_record(&format!("stgcnn-euclidean-{scene}-s0"));
    }
}

#[test]
fn every_other_et_checkpoint_with_weights_reproduces_its_metrics() {
    // The weights of the large backbones (PECNet, LB-EBM, AgentFormer) are not committed
    // (.gitignore); their cells are checked wherever their weights exist, the others always.
    let cells = Path::new(env!("CARGO_MANIFEST_DIR")).join("../results/cells");
    let mut checked = Vec::new();
    for entry in std::fs::read_dir(&cells).expect("results/cells") {
        let name = entry.expect("entry").file_name().into_string().expect("utf-8 name");
        let is_other_et = name.contains("-et-") && !name.starts_with("stgcnn-");
        let finished = cell(&name).join("cell.json").exists();
        if is_other_et && finished && cell(&name).join("run/best/weights.safetensors").exists() {
            retest_matches_record(&name);
            checked.push(name);
        }
    }
    println!("re-tested: {checked:?}");
}
