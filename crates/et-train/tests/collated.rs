//! The collated regime (reference §1.4, §4.2): batches of whole scenes holding at least
//! `batch_size` pedestrians, origins centred across a batch's scenes, one step per batch.

use std::path::Path;

use et_data::{Scene, Split, collated_batches};
use et_model::EtState;
use et_train::{
    AdamW, Batching, Optimizer, RunOptions, TrainConfig, build_model, load_split, load_trained, prepare_collated,
    prepare_scenes, train, train_collated_epoch,
};
use serde_json::Value;
use tch::Tensor;

const SCENES: usize = 60;
const MIN_PEDS: usize = 32;

fn config() -> TrainConfig {
    TrainConfig {
        dataset: "zara1".into(),
        num_epochs: 2,
        seed: 11,
        batch_size: MIN_PEDS,
        batching: Some(Batching::Collated),
        ..TrainConfig::default()
    }
}

fn options(stop_after: Option<usize>) -> RunOptions {
    RunOptions { scene_limit: Some(SCENES), stop_after, ..RunOptions::default() }
}

fn model_and_scenes(config: &TrainConfig, vars: &tch::nn::VarStore) -> (et_model::EigenTrajectory, Vec<Scene>) {
    let data = load_split(config, Split::Train, Some(SCENES)).expect("loads");
    let (obs, fut) = et_data::stack_splits(&[&data]);
    let state = EtState::fit(obs.view(), fut.view(), 6, config.static_dist(), &et_anchors::AnchorParams::new(20))
        .expect("fits");
    (build_model(config, state, vars).expect("model"), data.scenes)
}

/// Counts what the trainer asks of the optimizer.
struct Counting<O> {
    inner: O,
    steps: usize,
    zeroed: usize,
}

impl<O: Optimizer> Optimizer for Counting<O> {
    fn zero_grad(&mut self) {
        self.zeroed += 1;
        self.inner.zero_grad();
    }
    fn step(&mut self, lr: f64) {
        self.steps += 1;
        self.inner.step(lr);
    }
    fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        self.inner.clip_grad_norm(max_norm)
    }
    fn state(&self) -> Vec<(String, Tensor)> {
        self.inner.state()
    }
    fn load_state(&mut self, state: &[(String, Tensor)]) -> Vec<String> {
        self.inner.load_state(state)
    }
}

#[test]
fn a_batch_is_whole_scenes_centred_together_and_gets_one_step() {
    let config = config();
    let vars = tch::nn::VarStore::new(tch::Device::Cpu);
    let (model, scenes) = model_and_scenes(&config, &vars);
    let sizes: Vec<usize> = scenes.iter().map(Scene::num_peds).collect();
    let order: Vec<usize> = (0..scenes.len()).rev().collect();
    let groups = collated_batches(&sizes, &order, MIN_PEDS, false);
    let per_scene = prepare_scenes(&model, &scenes, true).expect("prepares");
    let batches = prepare_collated(&model, &per_scene, &groups);
    assert!(batches.len() >= 2, "the subset makes several batches");

    // Collating prepared scenes is preparing their concatenation, to the last bit.
    for (group, batch) in groups.iter().zip(&batches) {
        let cat = |part: fn(&Scene) -> ndarray::ArrayView3<'_, f64>| {
            let views: Vec<_> = group.iter().map(|&i| part(&scenes[i])).collect();
            ndarray::concatenate(ndarray::Axis(0), &views).expect("same window lengths")
        };
        let (obs, fut) = (cat(|s| s.obs.view()), cat(|s| s.fut.view()));
        let sizes: Vec<i64> = group.iter().map(|&i| scenes[i].num_peds() as i64).collect();
        let direct = model.prepare(obs.view(), Some(fut.view()), sizes).expect("prepares");
        assert!(batch.input.x.equal(&direct.input.x));
        assert_eq!(batch.input.scene_sizes, direct.input.scene_sizes);
        assert!(batch.input.prepared[0].equal(&direct.input.prepared[0]), "the graph");
        let (a, b) = (
            model.training_loss(batch, false).expect("targets"),
            model.training_loss(&direct, false).expect("targets"),
        );
        assert_eq!(a.total.double_value(&[]), b.total.double_value(&[]));
        let (fa, fb) = (
            model.forward(batch, false).expect("forward").futures,
            model.forward(&direct, false).expect("forward").futures,
        );
        assert!(fa.equal(&fb), "the futures");
    }

    let k = model.state.k() as i64;
    for (group, batch) in groups.iter().zip(&batches) {
        let expected: Vec<i64> = group.iter().map(|&i| sizes[i] as i64).collect();
        assert_eq!(batch.input.scene_sizes, expected);
        assert!(batch.num_peds() >= MIN_PEDS as i64);
        // Origins are centred over the whole batch, not per scene.
        let origins = batch.input.x.narrow(0, k, 2).to_kind(tch::Kind::Double);
        let batch_mean: Vec<f64> = Vec::try_from(origins.mean_dim(1, false, tch::Kind::Double)).expect("2 values");
        assert!(batch_mean.iter().all(|m| m.abs() < 1e-4), "batch mean {batch_mean:?}");
        let first_scene = origins.narrow(1, 0, expected[0]).mean_dim(1, false, tch::Kind::Double);
        let first_mean: Vec<f64> = Vec::try_from(first_scene).expect("2 values");
        assert!(expected.len() == 1 || first_mean.iter().any(|m| m.abs() > 1e-3), "scene mean {first_mean:?}");
    }

    let adamw = AdamW::new(vars.variables().into_iter().collect(), config.weight_decay);
    let mut optimizer = Counting { inner: adamw, steps: 0, zeroed: 0 };
    let before: f64 = vars.variables().values().map(|v| v.abs().sum(tch::Kind::Double).double_value(&[])).sum();
    let progress = indicatif::ProgressBar::hidden();
    let means = train_collated_epoch(&model, &mut optimizer, &batches, &config, 1e-3, &progress).expect("epoch");
    // The within-epoch bar counts every forward of the epoch.
    assert_eq!((progress.position(), progress.length()), (batches.len() as u64, Some(batches.len() as u64)));
    let mean = means.total;
    // The logged terms are the total's: coefficient + ADE + FDE.
    let terms: f64 = ["coeff", "ade", "fde"].iter().map(|t| means.terms[*t]).sum();
    assert!((terms - mean).abs() < 1e-5 * mean, "{terms} vs {mean}");
    let after: f64 = vars.variables().values().map(|v| v.abs().sum(tch::Kind::Double).double_value(&[])).sum();
    assert_eq!(optimizer.steps, batches.len());
    assert_eq!(optimizer.zeroed, batches.len(), "gradients are cleared before every batch");
    assert!(mean.is_finite() && mean > 0.0);
    assert_ne!(before, after, "the steps moved the weights");
}

fn history(dir: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(dir.join("latest/state.json")).expect("state written");
    let state: Value = serde_json::from_str(&text).expect("json");
    state["history"].as_array().expect("history").clone()
}

#[test]
fn collated_training_is_deterministic_resumes_exactly_and_steps_once_per_full_batch() {
    let config = config();
    let root = tempfile::tempdir().expect("tempdir");
    let (a, b, c) = (root.path().join("a"), root.path().join("b"), root.path().join("c"));
    let full = train(&config, &a, &options(None)).expect("trains");
    assert!(full.finished && full.best_val.is_finite());
    let again = train(&config, &b, &options(None)).expect("trains");
    assert_eq!(
        history(&a).iter().map(|h| &h["val"]).collect::<Vec<_>>(),
        history(&b).iter().map(|h| &h["val"]).collect::<Vec<_>>()
    );
    train(&config, &c, &options(Some(1))).expect("first epoch");
    let resumed = train(&config, &c, &options(None)).expect("resumes");
    assert_eq!((resumed.best_val, resumed.best_epoch), (full.best_val, full.best_epoch));
    assert_eq!((again.best_val, again.best_epoch), (full.best_val, full.best_epoch));

    // A full batch holds MIN_PEDS ..= MIN_PEDS + largest scene − 1 pedestrians and the dropped
    // tail fewer than MIN_PEDS, which bounds the steps of an epoch from both sides (the
    // sequenced regime would take ⌈60 / 32⌉ = 2).
    let data = load_split(&config, Split::Train, Some(SCENES)).expect("loads");
    let (peds, largest) = (data.num_peds(), data.scenes.iter().map(Scene::num_peds).max().expect("scenes"));
    let (fewest, most) = ((peds + 1 - MIN_PEDS).div_ceil(MIN_PEDS + largest - 1), peds / MIN_PEDS);
    assert!(fewest > SCENES.div_ceil(MIN_PEDS), "the subset tells the regimes apart");
    for epoch in history(&a) {
        let steps = epoch["steps"].as_u64().expect("steps recorded") as usize;
        assert!((fewest..=most).contains(&steps), "{steps} steps for {peds} pedestrians, expected {fewest}..={most}");
    }

    // A run resumes only under its own config: here, not sequenced.
    let other = TrainConfig { batching: Some(Batching::Sequenced), num_epochs: 3, ..config.clone() };
    let error = train(&other, &a, &options(None)).expect_err("another regime");
    assert!(error.to_string().contains("another config"), "{error}");

    // Too few pedestrians for one batch is an error, not an epoch without steps.
    let too_big = TrainConfig { batch_size: 100_000, ..config.clone() };
    let error = train(&too_big, &root.path().join("d"), &options(None)).expect_err("nothing to train on");
    assert!(error.to_string().contains("do not fill one batch"), "{error}");

    // The checkpoint records its regime and tests one scene per forward.
    let trained = load_trained(&a.join("best"), tch::Device::Cpu).expect("loads");
    assert_eq!(trained.config.batching(), Batching::Collated);
    assert!(trained.test(Some(5)).expect("tests").mean().fde.is_finite());
}
