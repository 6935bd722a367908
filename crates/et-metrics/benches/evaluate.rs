//! Every metric on 20 samples of a 20-pedestrian scene, and on 1000 scenes of 5.
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use et_metrics::PedMetrics;
use ndarray::{Array3, Array4};

fn evaluate(c: &mut Criterion) {
    let scene = |n: usize| {
        let gt = Array3::from_shape_fn((n, 12, 2), |(p, t, d)| (p * 3 + t * (d + 1)) as f64 * 0.1);
        let pred =
            Array4::from_shape_fn((20, n, 12, 2), |(s, p, t, d)| gt[[p, t, d]] + ((s * 7 + t) as f64).sin() * 0.3);
        (pred, gt)
    };
    let (pred, gt) = scene(20);
    c.bench_function("all metrics, S=20, N=20", |b| {
        b.iter(|| PedMetrics::of_scene(pred.view(), gt.view(), 0.2).expect("ok"))
    });
    let (pred, gt) = scene(5);
    c.bench_function("all metrics, S=20, 1000 scenes of N=5", |b| {
        b.iter(|| {
            let mut all = PedMetrics::default();
            for _ in 0..1000 {
                all.extend(PedMetrics::of_scene(pred.view(), gt.view(), 0.2).expect("ok"));
            }
            all.mean()
        })
    });
}

criterion_group!(benches, evaluate);
criterion_main!(benches);
