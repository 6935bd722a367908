//! Milliseconds per training scene (forward, backward and the amortised optimizer step) and per
//! inference scene of ET-STGCNN on eth's training scenes. The speed target (≤ 4 s per eth epoch of
//! 2,785 scenes, i.e. ≤ 1.44 ms per training scene) is read off the first number.
#![allow(missing_docs)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use et_anchors::AnchorParams;
use et_data::Split;
use et_model::EtState;
use et_train::{AdamW, TrainConfig, build_model, load_split, prepare_scenes, train_epoch};
use tch::nn::VarStore;

const SCENES: usize = 256;

fn stgcnn(c: &mut Criterion) {
    tch::set_num_threads(1);
    let config = TrainConfig::default();
    let train = load_split(&config, Split::Train, Some(SCENES)).expect("eth loads");
    let (obs, fut) = et_data::stack_splits(&[&train]);
    let state = EtState::fit(obs.view(), fut.view(), 6, config.static_dist(), &AnchorParams::new(20)).expect("fits");
    let vars = VarStore::new(tch::Device::Cpu);
    let model = build_model(&config, state, &vars);
    let batches = prepare_scenes(&model, &train.scenes, true).expect("prepares");
    let mut optimizer = AdamW::new(vars.variables().into_iter().collect(), config.weight_decay);

    let mut group = c.benchmark_group("et-stgcnn per scene");
    group.throughput(Throughput::Elements(SCENES as u64));
    group.sample_size(20);
    group.bench_function("train", |b| b.iter(|| train_epoch(&model, &mut optimizer, &batches, &config, 1e-3)));
    group.bench_function("backbone forward only, train mode", |b| {
        b.iter(|| batches.iter().map(|s| model.backbone.forward(&s.input, true).size()[1]).sum::<i64>())
    });
    group.bench_function("forward and loss, train mode", |b| {
        b.iter(|| {
            batches
                .iter()
                .map(|s| model.loss(s, &model.forward(s, true)).map_or(0.0, |l| l.total.double_value(&[])))
                .sum::<f64>()
        })
    });
    group.bench_function("inference", |b| {
        b.iter(|| tch::no_grad(|| batches.iter().map(|s| model.forward(s, false).futures.size()[1]).sum::<i64>()))
    });
    group.finish();
}

criterion_group!(benches, stgcnn);
criterion_main!(benches);
