//! Table 1 of the paper: the ET descriptor's in-sample reconstruction error at k = 6, averaged over
//! the five ETH/UCY test splits, must be within 1 mm of the paper's 12 mm (observation) and 30 mm
//! (prediction). This runs the same library pipeline as `cargo xtask reproduce table1`.

use et_data::{Dataset, SequenceConfig, Split, default_data_root};
use et_descriptor::{NormMode, TruncatedBasis, denormalize, fit_params, flatten, mean_point_error, normalize};

const PAPER_ET6_AVG_MM: [f64; 2] = [12.0, 30.0];

#[test]
fn et_k6_average_is_within_one_millimetre_of_the_paper() {
    let mut sums = [0.0; 2];
    for dataset in Dataset::ETH_UCY {
        let (obs, fut) =
            dataset.load(&default_data_root(), Split::Test, &SequenceConfig::default()).expect("loads").stacked();
        let params = fit_params(obs.view(), NormMode::STATIC).expect("params");
        for (sum, part) in sums.iter_mut().zip([obs, fut]) {
            let normalised = normalize(part.view(), &params).expect("normalise");
            let basis = TruncatedBasis::fit(flatten(normalised.view()).view(), 6).expect("svd");
            let recon =
                denormalize(basis.approximate(normalised.view()).expect("approx").view(), &params).expect("back");
            *sum += mean_point_error(recon.view(), part.view()).expect("error") * 1000.0 / 5.0;
        }
    }
    for (ours, paper) in sums.iter().zip(PAPER_ET6_AVG_MM) {
        assert!((ours - paper).abs() <= 1.0, "ET k=6 average {ours:.2} mm vs paper {paper} mm (obs, pred: {sums:?})");
    }
}
