//! Clustering the anchors of both groups on eth train + val (20 anchors, 10 k-means++ runs), with
//! each k-means implementation.
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use et_anchors::{AnchorParams, AnchorSpace, Anchors, KMeansAlgorithm};
use et_data::{Dataset, SequenceConfig, Split, default_data_root};
use et_descriptor::{EtSpace, with_y_mirror};

fn cluster(c: &mut Criterion) {
    let root = default_data_root();
    let (obs, fut) =
        Dataset::Eth.load_stacked(&root, &[Split::Train, Split::Val], &SequenceConfig::default()).expect("loads");
    let (obs, fut) = with_y_mirror(obs.view(), fut.view());
    let space = EtSpace::fit(obs.view(), fut.view(), 6, Dataset::Eth.static_dist()).expect("fits");
    let mut group = c.benchmark_group("anchors");
    group.sample_size(10);
    for algorithm in KMeansAlgorithm::ALL {
        let params = AnchorParams::new(20).algorithm(algorithm).check().expect("valid");
        group.bench_function(format!("{} k-means++ x10, both groups, eth train+val mirrored", algorithm.name()), |b| {
            b.iter(|| Anchors::fit_space(&space, obs.view(), fut.view(), AnchorSpace::Et, &params).expect("fits"))
        });
    }
    group.finish();
}

criterion_group!(benches, cluster);
criterion_main!(benches);
