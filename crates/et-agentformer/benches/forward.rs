//! Milliseconds per batch of ET-AgentFormer's backbone in train mode (dropout on), forward alone
//! and forward + backward, at N = 39 (the parity fixture's collated batch) and N = 128 (the
//! collated trainer's minimum batch), on one thread as the trainer's cells run; and N = 128 in
//! 32 scenes of 1 to 8 agents with `scene_attention` (the `agentformer-et-sceneattn-…` cells).
#![allow(missing_docs)]

// MKL's kernels as the binaries take them (et_backbone::runtime).
et_backbone::mkl_intel_kernels_on_any_cpu!();

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use et_agentformer::{AgentformerConfig, EtAgentformer};
use et_backbone::{Backbone, EtInput};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

fn agentformer(c: &mut Criterion) {
    tch::set_num_threads(1);
    et_backbone::runtime::keep_freed_memory(); // as the trainer runs
    tch::manual_seed(0);
    let vars = VarStore::new(Device::Cpu);
    let model = EtAgentformer::new(&vars.root(), 6, 20, &AgentformerConfig::default());
    let mut group = c.benchmark_group("et-agentformer backbone, train mode");
    group.sample_size(20);
    for n in [39, 128] {
        let x = Tensor::randn([8, n], (Kind::Float, Device::Cpu));
        let input = EtInput { prepared: model.prepare(&x, &[n]), x, scene_sizes: vec![n] };
        group.bench_with_input(BenchmarkId::new("forward", n), &input, |b, input| {
            b.iter(|| model.forward(input, true).expect("forward"))
        });
        group.bench_with_input(BenchmarkId::new("forward+backward", n), &input, |b, input| {
            b.iter(|| {
                let loss = model.forward(input, true).expect("forward").square().mean(Kind::Float);
                loss.backward();
            })
        });
    }
    // Attention within each scene: 32 scenes of 1–8 agents, so that every packing group is used.
    let vars = VarStore::new(Device::Cpu);
    let config = AgentformerConfig { scene_attention: true, ..AgentformerConfig::default() };
    let model = EtAgentformer::new(&vars.root(), 6, 20, &config);
    let scene_sizes: Vec<i64> = [1, 2, 3, 5, 8, 2, 4, 7].repeat(4);
    let n = scene_sizes.iter().sum();
    let x = Tensor::randn([8, n], (Kind::Float, Device::Cpu));
    let input = EtInput { prepared: model.prepare(&x, &scene_sizes), x, scene_sizes };
    group.bench_with_input(BenchmarkId::new("forward+backward, 32 scenes", n), &input, |b, input| {
        b.iter(|| {
            let loss = model.forward(input, true).expect("forward").square().mean(Kind::Float);
            loss.backward();
        })
    });
    group.finish();
}

criterion_group!(benches, agentformer);
criterion_main!(benches);
