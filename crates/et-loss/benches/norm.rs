//! The 2-norm of the training loss, forward and backward, on one collated batch's shape
//! (N = 500 pedestrians, T = 12 steps, 2 coordinates, S = 20 samples, read through the strided
//! `(N, T, 2, S)` view of the reconstruction): ours against libtorch's `norm(2, dim)`.
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use et_loss::euclidean_norm;
use tch::{Kind, Tensor};

fn norm(c: &mut Criterion) {
    tch::manual_seed(0);
    let leaf = Tensor::randn([500, 24, 20], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
    let view = || leaf.view([500, 12, 2, 20]);
    let step = |norm: &dyn Fn(&Tensor) -> Tensor| {
        let loss = norm(&view()).sum(Kind::Float);
        Tensor::run_backward(&[loss], &[&leaf], false, false)
    };
    c.bench_function("euclidean_norm over the coordinates, forward + backward", |b| {
        b.iter(|| step(&|x| euclidean_norm(x, 2)))
    });
    c.bench_function("libtorch norm(2) over the coordinates, forward + backward", |b| {
        b.iter(|| step(&|x| x.norm_scalaropt_dim(2, [2i64], false)))
    });
}

criterion_group!(benches, norm);
criterion_main!(benches);
