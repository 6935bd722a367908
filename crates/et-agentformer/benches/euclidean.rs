//! Milliseconds per training step of the Euclidean AgentFormer at the sizes its cells train
//! with (zara1's config, the stage-1 sample loss over 5 prior samples, a scene of 32 agents: the
//! cells' cap), on one thread: the VAE's losses forward + backward (train mode, cached decoding)
//! and one DLow step's losses forward + backward on the frozen VAE (its 20 samples decoded
//! against one memory).
#![allow(missing_docs)]

// MKL's kernels as the binaries take them (et_backbone::runtime).
et_backbone::mkl_intel_kernels_on_any_cpu!();

use criterion::{Criterion, criterion_group, criterion_main};
use et_agentformer::euclidean::{Dlow, EuclideanConfig, Sample, Vae, prepare};
use et_data::ndarray::Array3;
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use tch::nn::VarStore;
use tch::{Device, Kind};

/// 32 agents on straight lines of different speeds and headings, in metres.
fn scene(agents: usize) -> Sample {
    let track = |i: usize, t: usize, c: usize| {
        let angle = i as f64 * 0.7;
        let speed = 0.2 + 0.02 * i as f64;
        [i as f64 * 0.8, (i % 5) as f64 * 1.3][c] + speed * t as f64 * [angle.cos(), angle.sin()][c]
    };
    Sample {
        sequence: "synthetic".into(),
        frame: 7,
        agents: (0..agents).map(|i| i as f64).collect(),
        past: Array3::from_shape_fn((agents, 8, 2), |(i, t, c)| track(i, t, c)),
        future: Array3::from_shape_fn((agents, 12, 2), |(i, t, c)| track(i, t + 8, c)),
    }
}

fn euclidean(c: &mut Criterion) {
    tch::set_num_threads(1);
    et_backbone::runtime::keep_freed_memory(); // as the trainer runs
    tch::manual_seed(0);
    let mut config = EuclideanConfig::for_dataset("zara1").expect("zara1");
    config.vae.sample_k = 5;
    let sample = scene(32);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
    let input = prepare(&sample, &config, None).expect("prepare");
    let mut vae_vars = VarStore::new(Device::Cpu);
    let vae = Vae::new(&vae_vars.root(), &config).expect("vae");
    let mut group = c.benchmark_group("euclidean agentformer, 32 agents");
    group.sample_size(10);
    group.bench_function("VAE losses forward+backward", |b| {
        b.iter(|| vae.losses(&input, true, &mut rng).expect("losses").total.backward())
    });
    vae_vars.freeze();
    let dlow_vars = VarStore::new(Device::Cpu);
    let dlow = Dlow::new(&dlow_vars.root(), &config).expect("dlow");
    group.bench_function("DLow losses forward+backward", |b| {
        b.iter(|| dlow.losses(&vae, &input).expect("losses").total.sum(Kind::Float).backward())
    });
    group.finish();
}

criterion_group!(benches, euclidean);
criterion_main!(benches);
