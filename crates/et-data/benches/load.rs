//! Loading and cutting one split (the largest ETH/UCY training split).
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use et_data::{Dataset, SequenceConfig, Split, default_data_root};

fn load(c: &mut Criterion) {
    let root = default_data_root();
    c.bench_function("load eth/train (2785 scenes)", |b| {
        b.iter(|| Dataset::Eth.load(&root, Split::Train, &SequenceConfig::default()).expect("loads"))
    });
}

criterion_group!(benches, load);
criterion_main!(benches);
