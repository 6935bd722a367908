//! The sequence and pedestrian counts of every ETH/UCY split must equal the reference loader's
//! (reference-implementation.md §1.3, checked there against the official code on this data).

use et_data::{Dataset, SequenceConfig, Split, default_data_root};
use et_descriptor::moving_mask;

/// (dataset, split, sequences, pedestrians, moving pedestrians)
const REFERENCE: [(Dataset, Split, usize, usize, usize); 15] = [
    (Dataset::Eth, Split::Train, 2785, 29809, 5976),
    (Dataset::Eth, Split::Val, 660, 5349, 1253),
    (Dataset::Eth, Split::Test, 70, 181, 114),
    (Dataset::Hotel, Split::Train, 2594, 29152, 8756),
    (Dataset::Hotel, Split::Val, 621, 5136, 1815),
    (Dataset::Hotel, Split::Test, 301, 1053, 305),
    (Dataset::Univ, Split::Train, 2076, 9231, 5640),
    (Dataset::Univ, Split::Val, 530, 2708, 1390),
    (Dataset::Univ, Split::Test, 947, 24334, 11229),
    (Dataset::Zara1, Split::Train, 2322, 28010, 8430),
    (Dataset::Zara1, Split::Val, 605, 5118, 1735),
    (Dataset::Zara1, Split::Test, 602, 2253, 1592),
    (Dataset::Zara2, Split::Train, 2112, 25507, 7340),
    (Dataset::Zara2, Split::Val, 501, 4173, 1483),
    (Dataset::Zara2, Split::Test, 921, 5833, 2312),
];

/// Non-linear pedestrians of each test split.
const TEST_NONLINEAR: [(Dataset, usize); 5] =
    [(Dataset::Eth, 147), (Dataset::Hotel, 454), (Dataset::Univ, 11000), (Dataset::Zara1, 750), (Dataset::Zara2, 1517)];

#[test]
fn eth_ucy_counts_match_the_reference_loader() {
    let mut mismatches = Vec::new();
    for (dataset, split, sequences, peds, moving) in REFERENCE {
        let data =
            dataset.load(&default_data_root(), split, &SequenceConfig::default()).expect("the shipped data loads");
        let got = (
            data.scenes.len(),
            data.num_peds(),
            data.scenes
                .iter()
                .map(|s| moving_mask(s.obs.view(), dataset.static_dist()).iter().filter(|&&m| m).count())
                .sum::<usize>(),
        );
        if got != (sequences, peds, moving) {
            mismatches.push(format!("{dataset} {split}: got {got:?}, reference {:?}", (sequences, peds, moving)));
        }
    }
    assert!(mismatches.is_empty(), "{}", mismatches.join("\n"));
}

#[test]
fn test_split_nonlinear_flags_match_the_reference_loader() {
    for (dataset, nonlinear) in TEST_NONLINEAR {
        let data = dataset
            .load(&default_data_root(), Split::Test, &SequenceConfig::default())
            .expect("the shipped data loads");
        assert_eq!(data.num_nonlinear(), nonlinear, "{dataset} test");
    }
}
