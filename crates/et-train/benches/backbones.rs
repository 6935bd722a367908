//! Milliseconds per training scene (forward, backward and the amortised optimizer step) and per
//! inference scene of every registered ET backbone and of the Euclidean Social-STGCNN and SGCN (each
//! with its recipe's optimizer), on eth's first 256 training scenes; "train" is the sequenced
//! regime, "train, collated" the collated one (batches of ≥ 128 pedestrians, regrouped and collated
//! every epoch, as the trainer does).
//!
//! The subset misses eth's large scenes, so these figures under-predict a real epoch (by about 3×
//! for STGCNN): `cargo xtask bench epochs` times whole real epochs.
#![allow(missing_docs)]

// MKL's kernels as the binaries take them (et_backbone::runtime).
et_backbone::mkl_intel_kernels_on_any_cpu!();

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use et_anchors::AnchorParams;
use et_data::{Scene, Split, collated_batches};
use et_model::EtState;
use et_train::{
    AdamW, EuclideanScene, TrainConfig, build_euclidean, build_model, euclidean_accumulate, euclidean_recipe,
    load_split, prepare_collated, prepare_scenes, sample_paths, train_collated_epoch, train_epoch,
};
use indicatif::ProgressBar;
use tch::nn::VarStore;

const SCENES: usize = 256;

fn backbones(c: &mut Criterion) {
    tch::set_num_threads(1);
    et_backbone::runtime::keep_freed_memory(); // as the trainer runs
    let train = load_split(&TrainConfig::default(), Split::Train, Some(SCENES)).expect("eth loads");
    let (obs, fut) = et_data::stack_splits(&[&train]);
    let static_dist = TrainConfig::default().static_dist();
    let state = EtState::fit(obs.view(), fut.view(), 6, static_dist, &AnchorParams::new(20)).expect("fits");
    for entry in et_registry::BACKBONES {
        let config = TrainConfig { baseline: entry.name.into(), ..TrainConfig::default() };
        et_backbone_group(c, &config, state.clone(), &train.scenes);
    }
    for name in ["stgcnn", "sgcn"] {
        euclidean_group(c, name, &train.scenes);
    }
}

fn et_backbone_group(c: &mut Criterion, config: &TrainConfig, state: EtState, scenes: &[Scene]) {
    let vars = VarStore::new(tch::Device::Cpu);
    let model = build_model(config, state, &vars).expect("model");
    let batches = prepare_scenes(&model, scenes, true).expect("prepares");
    let mut optimizer = AdamW::new(vars.variables().into_iter().collect(), config.weight_decay);

    let mut group = c.benchmark_group(format!("et-{} per scene", config.baseline));
    group.throughput(Throughput::Elements(SCENES as u64));
    group.sample_size(20);
    group.bench_function("train", |b| {
        b.iter(|| train_epoch(&model, &mut optimizer, &batches, config, 1e-3, &ProgressBar::hidden()).expect("epoch"))
    });
    let sizes: Vec<usize> = scenes.iter().map(Scene::num_peds).collect();
    let order: Vec<usize> = (0..sizes.len()).collect();
    assert!(!collated_batches(&sizes, &order, config.batch_size, false).is_empty(), "the subset fills a batch");
    group.bench_function("train, collated", |b| {
        b.iter(|| {
            let groups = collated_batches(&sizes, &order, config.batch_size, false);
            let batches = prepare_collated(&model, &batches, &groups);
            train_collated_epoch(&model, &mut optimizer, &batches, config, 1e-3, &ProgressBar::hidden()).expect("epoch")
        })
    });
    group.bench_function("backbone forward only, train mode", |b| {
        b.iter(|| {
            batches.iter().map(|s| model.backbone.forward(&s.input, true).expect("forward").size()[1]).sum::<i64>()
        })
    });
    group.bench_function("forward and loss, train mode", |b| {
        b.iter(|| {
            batches
                .iter()
                .map(|s| {
                    model.loss(s, &model.forward(s, true).expect("forward")).map_or(0.0, |l| l.total.double_value(&[]))
                })
                .sum::<f64>()
        })
    });
    group.bench_function("inference", |b| {
        b.iter(|| {
            tch::no_grad(|| {
                batches.iter().map(|s| model.forward(s, false).expect("forward").futures.size()[1]).sum::<i64>()
            })
        })
    });
    group.finish();
}

fn euclidean_group(c: &mut Criterion, name: &str, scenes: &[Scene]) {
    let recipe = euclidean_recipe(name).expect("a Euclidean model");
    let config = recipe.config("eth");
    let vars = VarStore::new(tch::Device::Cpu);
    let model = build_euclidean(&config, &vars, None).expect("builds");
    let scenes: Vec<EuclideanScene> =
        scenes.iter().map(|s| EuclideanScene::new(s, model.as_ref(), tch::Device::Cpu).expect("scene")).collect();
    let refs: Vec<&EuclideanScene> = scenes.iter().collect();
    let mut optimizer = recipe.optimizer(&vars, &config);
    let mut group = c.benchmark_group(format!("euclidean-{name} per scene"));
    group.throughput(Throughput::Elements(SCENES as u64));
    group.sample_size(20);
    group.bench_function("train", |b| {
        b.iter(|| {
            euclidean_accumulate(model.as_ref(), config.batch_size, &refs, true, |loss| {
                optimizer.zero_grad();
                loss.backward();
                if let Some(max_norm) = config.clip_grad {
                    optimizer.clip_grad_norm(max_norm);
                }
                optimizer.step(config.lr);
            })
            .expect("epoch")
        })
    });
    group.bench_function("inference (network and 20 samples)", |b| {
        b.iter(|| {
            tch::no_grad(|| {
                scenes
                    .iter()
                    .map(|s| {
                        let params = model.forward(s, false).expect("forward");
                        let last = tch::Tensor::zeros([params.size()[1], 2], (tch::Kind::Float, tch::Device::Cpu));
                        sample_paths(&params, &last, 20).size()[0]
                    })
                    .sum::<i64>()
            })
        })
    });
    group.finish();
}

criterion_group!(benches, backbones);
criterion_main!(benches);
