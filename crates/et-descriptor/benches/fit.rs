//! Fitting the two-group ET space on eth train + val with the y-mirror (≈ 70k trajectories).
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use et_data::{Dataset, SequenceConfig, Split, default_data_root};
use et_descriptor::{EtSpace, with_y_mirror};

fn fit(c: &mut Criterion) {
    let root = default_data_root();
    let (obs, fut) =
        Dataset::Eth.load_stacked(&root, &[Split::Train, Split::Val], &SequenceConfig::default()).expect("loads");
    let (obs, fut) = with_y_mirror(obs.view(), fut.view());
    c.bench_function("fit ET space, eth train+val mirrored", |b| {
        b.iter(|| EtSpace::fit(obs.view(), fut.view(), 6, Dataset::Eth.static_dist()).expect("fits"))
    });
}

criterion_group!(benches, fit);
criterion_main!(benches);
