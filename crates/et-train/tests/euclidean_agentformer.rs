//! The original AgentFormer through the generic Euclidean trainer (euclidean-baselines.md §4, §7):
//! both stages' recipes, its own samples under a frame stride, training that lowers the loss, is
//! deterministic and resumes exactly, the frozen stage-1 VAE of stage 2, the reductions in the
//! run record, and the test on the Social-GAN windows. A binary of its own: its test passes draw
//! from libtorch's global generator, which the other Euclidean tests also use.

use std::path::Path;

use et_agentformer::AgentformerConfig;
use et_agentformer::euclidean::{Decoding, load_samples};
use et_data::{Dataset, Split};
use et_train::{
    AgentformerRun, AgentformerStage, REDUCED_LABEL, RunOptions, TrainConfig, agentformer_label,
    agentformer_reductions, build_euclidean, load_trained, train,
};
use serde_json::Value;

#[allow(dead_code)] // `check_parameter_bound` is for the other models.
mod common;
use common::{bytes, finish_repeat_and_resume, history, options, workspace};

/// Transformer sizes small enough for steps of milliseconds.
fn tiny(dropout: f64) -> et_registry::BackboneConfig {
    et_registry::BackboneConfig::Agentformer(AgentformerConfig {
        model_dim: 16,
        ff_dim: 32,
        heads: 2,
        dropout,
        encoder_layers: 1,
        decoder_layers: 1,
        max_t_len: 20,
        scene_attention: false,
    })
}

/// A stage's config: zara1, the tiny sizes, sample-loss k = 3 (stage 1), `num_epochs` epochs.
fn stage(run: AgentformerRun, num_epochs: usize, dropout: f64) -> TrainConfig {
    let text = serde_json::json!({
        "dataset": "zara1", "baseline": "agentformer", "space": "euclidean", "seed": 3,
        "num_epochs": num_epochs, "backbone": tiny(dropout), "agentformer": run,
    });
    TrainConfig::from_json(&text.to_string(), "agentformer.json").expect("a valid config")
}

fn vae_run() -> AgentformerRun {
    AgentformerRun { sample_k: 3, ..AgentformerRun::default() }
}

fn dlow_run(vae: &Path) -> AgentformerRun {
    AgentformerRun {
        stage: AgentformerStage::Dlow,
        vae_checkpoint: Some(vae.display().to_string()),
        select_on_val: true,
        ..AgentformerRun::default()
    }
}

fn state(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("latest/state.json")).expect("state")).expect("json")
}

#[test]
fn the_recipes_are_the_specs_and_the_stride_keeps_every_nth_sample_of_each_recording() {
    // Stage 1: Adam 1e-4, StepLR(10, 0.5), 100 epochs, one frame-scene per step.
    let vae = TrainConfig::euclidean("eth", "agentformer").expect("the Euclidean AgentFormer exists");
    assert_eq!((vae.lr, vae.weight_decay, vae.num_epochs, vae.clip_grad, vae.batch_size), (1e-4, 0.0, 100, None, 1));
    assert_eq!(vae.agentformer.as_ref().map(|a| a.stage), Some(AgentformerStage::Vae));
    for (epoch, lr) in [(0, 1e-4), (9, 1e-4), (10, 5e-5), (19, 5e-5), (20, 2.5e-5), (99, 1e-4 * 0.5f64.powi(9))] {
        assert!((vae.lr_at(epoch) - lr).abs() < 1e-18, "vae epoch {epoch}: {}", vae.lr_at(epoch));
    }
    let parsed = TrainConfig::from_json(r#"{"dataset": "eth", "baseline": "agentformer", "space": "euclidean"}"#, "v")
        .expect("valid");
    assert_eq!(parsed, vae);
    // Stage 2: 50 epochs of StepLR(5, 0.5); zara1 the linear rule, 10 epochs constant.
    let dlow = |dataset: &str| {
        let text = format!(
            r#"{{"dataset": "{dataset}", "baseline": "agentformer", "space": "euclidean",
                "agentformer": {{"stage": "dlow", "vae_checkpoint": "runs/vae/best"}}}}"#
        );
        TrainConfig::from_json(&text, "dlow.json").expect("valid")
    };
    let eth = dlow("eth");
    assert_eq!((eth.lr, eth.num_epochs, eth.lr_constant_epochs), (1e-4, 50, None));
    for (epoch, lr) in [(0, 1e-4), (4, 1e-4), (5, 5e-5), (10, 2.5e-5), (49, 1e-4 * 0.5f64.powi(9))] {
        assert!((eth.lr_at(epoch) - lr).abs() < 1e-18, "eth dlow epoch {epoch}: {}", eth.lr_at(epoch));
    }
    let zara1 = dlow("zara1");
    assert_eq!(zara1.lr_constant_epochs, Some(10));
    for (epoch, factor) in [(0, 1.0), (10, 1.0), (11, 1.0 - 1.0 / 41.0), (30, 1.0 - 20.0 / 41.0), (49, 2.0 / 41.0)] {
        assert!((zara1.lr_at(epoch) - 1e-4 * factor).abs() < 1e-18, "zara1 dlow epoch {epoch}");
    }
    for config in [&vae, &eth, &zara1] {
        let written = serde_json::to_string(config).expect("serialises");
        assert_eq!(&TrainConfig::from_json(&written, "written.json").expect("reads"), config, "{written}");
    }
    // Stage 2 without its VAE, a section elsewhere, a zero stride, or another window: errors.
    for (text, needle) in [
        (r#"{"baseline": "agentformer", "space": "euclidean", "agentformer": {"stage": "dlow"}}"#, "vae_checkpoint"),
        (r#"{"baseline": "sgcn", "space": "euclidean", "agentformer": {}}"#, "agentformer section"),
        (r#"{"baseline": "agentformer", "space": "euclidean", "agentformer": {"train_frame_stride": 0}}"#, "stride"),
        (r#"{"baseline": "agentformer", "space": "euclidean", "pred_len": 8}"#, "pred_len"),
    ] {
        let error = TrainConfig::from_json(text, "bad.json").expect_err(text).to_string();
        assert!(error.contains("bad.json") && error.contains(needle), "{error}");
    }

    // Steps per epoch: one per training sample kept, every 3rd of each recording.
    let strided = stage(AgentformerRun { train_frame_stride: 3, ..vae_run() }, 1, 0.1);
    let samples = load_samples(&workspace().join("data"), Dataset::Zara1, Split::Train).expect("zara1 samples");
    let mut per_recording: Vec<(String, usize)> = Vec::new();
    for sample in &samples {
        match per_recording.last_mut() {
            Some((name, count)) if *name == sample.sequence => *count += 1,
            _ => per_recording.push((sample.sequence.clone(), 1)),
        }
    }
    let expected: usize = per_recording.iter().map(|(_, n)| n.div_ceil(3)).sum();
    let vars = tch::nn::VarStore::new(tch::Device::Cpu);
    let model = build_euclidean(&strided, &vars, None).expect("builds");
    let own = |split| model.own_scenes(split, &strided, None, tch::Device::Cpu).expect("loads").expect("own items");
    let (train, val) = (own(Split::Train), own(Split::Val));
    let val_samples = load_samples(&workspace().join("data"), Dataset::Zara1, Split::Val).expect("val samples");
    assert_eq!((train.len(), val.len()), (expected, val_samples.len()), "stride 3 on training only");
    let order: Vec<usize> = (0..train.len()).collect();
    assert_eq!(model.train_batches(&train, &order, &strided).len(), expected, "one step per kept sample");
    assert!(train.iter().all(|s| s.obs().size()[1] == 8 && s.fut().expect("future").size()[1] == 12));
    println!("zara1: {} training samples, {expected} under stride 3", samples.len());
}

#[test]
fn the_reductions_are_named_by_their_keys_and_label_the_run() {
    let faithful = AgentformerRun { decoding: Decoding::Reencode, ..AgentformerRun::default() };
    let config = |run: AgentformerRun| TrainConfig {
        agentformer: Some(run),
        ..TrainConfig::euclidean("eth", "agentformer").expect("recipe")
    };
    assert!(agentformer_reductions(&config(faithful.clone())).is_empty());
    assert_eq!(agentformer_label(&config(faithful.clone())), "AgentFormer");
    // The defaults decode stage 1 with KV caching (§7 item 1), the library's default.
    assert_eq!(agentformer_reductions(&config(AgentformerRun::default())), ["decoding"]);
    let eth_cap = AgentformerRun { max_train_agents: Some(32), ..faithful.clone() };
    assert!(agentformer_reductions(&config(eth_cap)).is_empty(), "eth's own cap is no reduction");
    let reduced = AgentformerRun {
        train_frame_stride: 3,
        sample_k: 5,
        max_train_agents: Some(16),
        select_on_val: true,
        ..faithful.clone()
    };
    let shortened = TrainConfig { num_epochs: 25, lr_schd_step: 3, ..config(reduced) };
    assert_eq!(
        agentformer_reductions(&shortened),
        ["train_frame_stride", "sample_k", "max_train_agents", "schedule", "select_on_val"]
    );
    assert_eq!(agentformer_label(&shortened), REDUCED_LABEL);
}

#[test]
fn both_stages_train_deterministically_resume_exactly_record_their_reductions_and_test() {
    let root = tempfile::tempdir().expect("tempdir");
    let dir = |name: &str| root.path().join(name);

    // Stage 1: mse + kld + sample logged, one step per sample, the section in the record.
    let vae = stage(vae_run(), 2, 0.1);
    let one = train(&vae, &dir("vae-a"), &options(Some(1))).expect("one epoch");
    assert!(one.epochs == 1 && one.best_val.is_finite() && one.best_val > 0.0, "{one:?}");
    let first = history(&dir("vae-a"));
    let term = |name: &str| first[0]["train_terms"][name].as_f64().expect(name);
    let loss = first[0]["train_loss"].as_f64().expect("loss");
    assert!((term("mse") + term("kld") + term("sample") - loss).abs() <= 1e-5 * loss.abs(), "{first:?}");
    assert!(term("kld") >= 2.0 - 1e-6, "kld clamped at 2: {first:?}");
    assert_eq!((first[0]["lr"].as_f64(), first[0]["steps"].as_u64()), (Some(1e-4), Some(common::SCENES as u64)));
    let record = state(&dir("vae-a"));
    assert_eq!(record["val_metric"], "min_ade");
    assert_eq!(record["config"]["agentformer"]["sample_k"], 3);
    assert_eq!(record["config"]["agentformer"]["decoding"], "cached");
    finish_repeat_and_resume(&vae, [&dir("vae-a"), &dir("vae-b"), &dir("vae-c")]);

    // Stage 2 on the frozen VAE: kld + diverse + recon, the VAE's provenance and checksum recorded
    // and its weights unchanged by training.
    let dlow = stage(dlow_run(&dir("vae-a").join("best")), 2, 0.1);
    train(&dlow, &dir("dlow-a"), &options(Some(1))).expect("one DLow epoch");
    let first = history(&dir("dlow-a"));
    let term = |name: &str| first[0]["train_terms"][name].as_f64().expect(name);
    let loss = first[0]["train_loss"].as_f64().expect("loss");
    assert!((term("kld") + term("diverse") + term("recon") - loss).abs() <= 1e-5 * loss.abs(), "{first:?}");
    finish_repeat_and_resume(&dlow, [&dir("dlow-a"), &dir("dlow-b"), &dir("dlow-c")]);
    let record = state(&dir("dlow-a"));
    let frozen = &record["frozen"];
    assert_eq!(frozen["vae_checkpoint"], dir("vae-a").join("best").display().to_string());
    assert_eq!(frozen["vae_reductions"], serde_json::json!(["decoding", "sample_k", "schedule"]));
    assert_eq!(frozen["vae_epochs_done"].as_u64(), state(&dir("vae-a"))["best_epoch"].as_u64().map(|e| e + 1));
    assert!(frozen["vae_weights_fnv1a"].as_str().is_some_and(|c| c.len() == 16), "{frozen}");
    let weights = |path: &Path| -> Vec<(String, tch::Tensor)> {
        let mut named: Vec<_> = tch::Tensor::read_safetensors(path).expect("reads");
        named.retain(|(name, _)| name.starts_with("vae."));
        named.sort_by(|a, b| a.0.cmp(&b.0));
        named
    };
    let (before, after) = (
        weights(&dir("vae-a").join("best/weights.safetensors")),
        weights(&dir("dlow-a").join("latest/weights.safetensors")),
    );
    assert!(!before.is_empty() && before.len() == after.len());
    assert!(before.iter().zip(&after).all(|((n, a), (m, b))| n == m && a.equal(b)), "the VAE stayed frozen");

    // The original's selection needs the VAE of pred_epoch (zara1: 100 epochs), not a 2-epoch one.
    let fixed = stage(AgentformerRun { select_on_val: false, ..dlow_run(&dir("vae-a").join("best")) }, 2, 0.1);
    let error = train(&fixed, &dir("dlow-fixed"), &options(None)).expect_err("not the pred_epoch VAE");
    assert!(error.to_string().contains("pred_epoch"), "{error}");
    // A stage-2 run cannot resume on a VAE that changed since it began (the checksum).
    let moving = dir("vae-moving");
    copy_dir(&dir("vae-a").join("best"), &moving);
    let on_moving = stage(dlow_run(&moving), 2, 0.1);
    train(&on_moving, &dir("dlow-moving"), &options(Some(1))).expect("one epoch");
    let other = TrainConfig { seed: 4, ..stage(vae_run(), 1, 0.1) };
    train(&other, &dir("vae-other"), &options(None)).expect("another VAE");
    assert!(bytes(moving.join("weights.safetensors")) != bytes(dir("vae-other").join("latest/weights.safetensors")));
    std::fs::remove_dir_all(&moving).expect("removes");
    copy_dir(&dir("vae-other").join("latest"), &moving);
    let error = train(&on_moving, &dir("dlow-moving"), &options(None)).expect_err("another VAE");
    assert!(error.to_string().contains("changed since the run began"), "{error}");

    // The DLow checkpoint tests on the Social-GAN windows: 20 futures per pedestrian from the
    // observations alone, twice the same.
    let trained = load_trained(&dir("dlow-a").join("latest"), tch::Device::Cpu).expect("loads");
    let (m1, m2) = (trained.test(Some(4)).expect("tests").mean(), trained.test(Some(4)).expect("tests").mean());
    assert_eq!(m1, m2);
    assert!(m1.ade.is_finite() && m1.fde.is_finite() && m1.ade > 0.0, "{m1:?}");
    for scene in trained.test_predictions(Some(3), 0).expect("predicts") {
        assert_eq!(scene.pred.shape(), [20, scene.fut.shape()[0], 12, 2]);
        assert!(scene.pred.iter().all(|v| v.is_finite()) && scene.protocol.is_none());
        // A future from the observation alone is the one predicted with the true future beside it.
        assert_eq!(trained.predict(scene.obs.view()).expect("predicts"), scene.pred, "deterministic DLow");
    }
    // AgentFormer's own test protocol, on its own §4.1 test samples: every agent of the first 3
    // samples, best-of-20, the same under the same seed.
    let own = trained.test_own_items(Some(3), 0).expect("tests").expect("AgentFormer has own test items");
    assert!(own.protocol.contains("AgentFormer's own test samples"), "{}", own.protocol);
    let samples = load_samples(&workspace().join("data"), Dataset::Zara1, Split::Test).expect("test samples");
    let agents: usize = samples.iter().take(3).map(|s| s.past.shape()[0]).sum();
    assert_eq!((own.ade.len(), own.fde.len()), (agents, agents));
    assert!(own.ade.iter().chain(&own.fde).all(|v| v.is_finite() && *v >= 0.0));
    assert_eq!(own, trained.test_own_items(Some(3), 0).expect("tests").expect("again"));
    // The stage-1 checkpoint tests too (20 prior samples, seeded).
    let vae = load_trained(&dir("vae-a").join("best"), tch::Device::Cpu).expect("loads");
    assert_eq!(vae.test(Some(2)).expect("tests").mean(), vae.test(Some(2)).expect("tests").mean());
}

/// SDD and GCS, which AgentFormer has no config for, load as its own samples of the recordings
/// our other models' windows come from (in pixels, one step every `frame_step` frame ids); a model
/// trains on them in its units (pixels ÷ 20) and reports its own protocol in pixels.
#[test]
fn pixel_datasets_train_in_the_models_units_and_report_pixels() {
    let data = workspace().join("data");
    for dataset in [Dataset::Sdd, Dataset::Gcs] {
        let samples = load_samples(&data, dataset, Split::Test).expect("test samples");
        assert!(samples.len() > 100, "{dataset}: {} samples", samples.len());
        let mut steps: Vec<f64> = samples
            .iter()
            .flat_map(|s| {
                let past = &s.past;
                (0..past.shape()[0])
                    .map(move |n| (past[[n, 7, 0]] - past[[n, 6, 0]]).hypot(past[[n, 7, 1]] - past[[n, 6, 1]]))
            })
            .collect();
        steps.sort_by(f64::total_cmp);
        // A pedestrian's step per 0.4 s is several pixels (a median of 10–14 px on the raw files).
        let median = steps[steps.len() / 2];
        assert!((3.0..40.0).contains(&median), "{dataset}: median step {median} px");
        let config = TrainConfig::from_json(
            &format!(r#"{{"dataset": "{dataset}", "baseline": "agentformer", "space": "euclidean"}}"#),
            "p",
        )
        .expect("a config of its own");
        assert_eq!(config.model_scale(), 20.0);
    }

    // One epoch at 1e-4 on four samples leaves the output head near its N(0, 0.01) start, so every
    // sample stays close to the last observed position; best-of-20 in pixels is then about that
    // of staying put, not a twentieth of it (metrics left in the model's units) or twenty times.
    let root = tempfile::tempdir().expect("tempdir");
    let text = serde_json::json!({
        "dataset": "sdd", "baseline": "agentformer", "space": "euclidean", "seed": 3,
        "num_epochs": 1, "backbone": tiny(0.0), "agentformer": vae_run(),
    });
    let config = TrainConfig::from_json(&text.to_string(), "sdd.json").expect("a valid config");
    train(&config, root.path(), &RunOptions { scene_limit: Some(4), ..RunOptions::default() }).expect("trains");
    let trained = load_trained(&root.path().join("latest"), tch::Device::Cpu).expect("loads");
    let own = trained.test_own_items(Some(3), 0).expect("tests").expect("own items");
    let samples = load_samples(&data, Dataset::Sdd, Split::Test).expect("test samples");
    let stay: Vec<f64> = samples
        .iter()
        .take(3)
        .flat_map(|s| {
            (0..s.past.shape()[0]).map(move |n| {
                let (x, y) = (s.past[[n, 7, 0]], s.past[[n, 7, 1]]);
                (0..12).map(|t| (s.future[[n, t, 0]] - x).hypot(s.future[[n, t, 1]] - y)).sum::<f64>() / 12.0
            })
        })
        .collect();
    assert_eq!(own.ade.len(), stay.len());
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let ratio = mean(&own.ade) / mean(&stay);
    assert!((0.6..1.2).contains(&ratio), "own ADE {} px against staying put {} px", mean(&own.ade), mean(&stay));
}

/// On a handful of samples and without dropout, both stages lower their training loss.
#[test]
fn both_stages_lower_their_loss_on_a_tiny_overfit() {
    let root = tempfile::tempdir().expect("tempdir");
    let few = RunOptions { scene_limit: Some(4), ..RunOptions::default() };
    let fast = |config: TrainConfig| TrainConfig { lr: 3e-3, lr_schd: false, ..config };
    let losses =
        |dir: &Path| -> Vec<f64> { history(dir).iter().map(|e| e["train_loss"].as_f64().expect("loss")).collect() };
    let vae = fast(stage(vae_run(), 10, 0.0));
    train(&vae, &root.path().join("vae"), &few).expect("trains");
    let stage1 = losses(&root.path().join("vae"));
    assert!(stage1[9] < 0.8 * stage1[0], "stage 1: {stage1:?}");
    let dlow = fast(stage(dlow_run(&root.path().join("vae/latest")), 8, 0.0));
    train(&dlow, &root.path().join("dlow"), &few).expect("trains");
    let stage2 = losses(&root.path().join("dlow"));
    assert!(stage2[7] < stage2[0], "stage 2: {stage2:?}");
    println!("stage 1 {stage1:?}\nstage 2 {stage2:?}");
}

/// The parameter bound holds for both stages (VAE 6,497,922 parameters on eth, 5,972,098
/// elsewhere; DLow 591,872; §4.7) and is not far above.
#[test]
fn the_parameter_bound_bounds_both_stages() {
    for (dataset, vae_count) in [("eth", 6_497_922), ("hotel", 5_972_098)] {
        let vae = TrainConfig::euclidean(dataset, "agentformer").expect("recipe").validated().expect("valid");
        let dlow = TrainConfig { agentformer: Some(dlow_run(Path::new("unused"))), ..vae.clone() };
        for (config, count) in [(vae, vae_count), (dlow, vae_count + 591_872)] {
            let vars = tch::nn::VarStore::new(tch::Device::Cpu);
            let _model = build_euclidean(&config, &vars, None).expect("builds");
            let actual: i64 = vars.variables().values().map(tch::Tensor::numel).map(|n| n as i64).sum();
            // The three sinusoid tables (200 × 256) are buffers among the variables.
            assert_eq!(actual, count + 3 * 200 * 256, "{dataset} {:?}: the spec's count", config.stage());
            let bound = config.parameter_bound();
            assert!(actual as f64 <= bound && bound <= 1.2 * actual as f64, "{dataset}: {actual} vs {bound}");
        }
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("creates");
    for entry in std::fs::read_dir(from).expect("reads") {
        let entry = entry.expect("entry");
        let target = to.join(entry.file_name());
        if entry.file_type().expect("type").is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).expect("copies");
        }
    }
}
