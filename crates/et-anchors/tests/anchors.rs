//! Seeded k-means++ anchors.

use et_anchors::{AnchorParams, AnchorSpace, Anchors};
use et_descriptor::{EtDescriptor, NormMode};
use ndarray::{Array2, Array3, s};

/// 4 tight blobs in 3-D, 50 points each.
fn blobs() -> (Array2<f64>, [[f64; 3]; 4]) {
    let centres = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]];
    let points = Array2::from_shape_fn((3, 200), |(d, n)| centres[n % 4][d] + 0.1 * ((n * 7 + d * 3) as f64).sin());
    (points, centres)
}

#[test]
fn recovers_separated_clusters() {
    let (points, centres) = blobs();
    let anchors = Anchors::fit(points.view(), &AnchorParams::new(4).check().expect("valid")).expect("fit");
    let c = anchors.centers();
    for centre in centres {
        let nearest = (0..4)
            .map(|j| (0..3).map(|d| (c[[d, j]] - centre[d]).powi(2)).sum::<f64>().sqrt())
            .fold(f64::INFINITY, f64::min);
        assert!(nearest < 0.2, "no anchor near {centre:?}: {c}");
    }
}

#[test]
fn same_seed_same_anchors_other_seed_may_differ_but_still_valid() {
    let (points, _) = blobs();
    let fit =
        |seed| Anchors::fit(points.view(), &AnchorParams::new(20).seed(seed).check().expect("valid")).expect("fit");
    assert_eq!(fit(3), fit(3));
    assert_eq!(fit(4).centers().dim(), (3, 20));
}

#[test]
fn invalid_parameters_and_too_few_points_are_errors() {
    assert!(AnchorParams::new(0).check().is_err());
    assert!(AnchorParams::new(3).n_runs(0).check().is_err());
    assert!(AnchorParams::new(3).tolerance(-1.0).check().is_err());
    let few = Array2::<f64>::zeros((6, 5));
    assert!(Anchors::fit(few.view(), &AnchorParams::new(20).check().expect("valid")).is_err());
}

#[test]
fn euclidean_and_et_anchors_agree_when_the_futures_live_in_the_et_space() {
    // Straight walks: after normalisation, every future lies in a rank-1 space, so clustering
    // coordinates and then projecting equals clustering coefficients.
    let trajs = Array3::from_shape_fn((120, 20, 2), |(p, k, d)| {
        let (heading, speed) = (p as f64 * 0.3, 0.3 + 0.02 * (p % 10) as f64);
        let accel = 1.0 + 0.05 * (p % 3) as f64 * k.saturating_sub(7) as f64;
        let along = speed * k as f64 * accel;
        if d == 0 { along * heading.cos() } else { along * heading.sin() }
    });
    let (obs, fut) = (trajs.slice(s![.., ..8, ..]), trajs.slice(s![.., 8.., ..]));
    let et = EtDescriptor::fit(obs, fut, 6, NormMode::MOVING).expect("fit");
    let params = AnchorParams::new(3).check().expect("valid");
    let a = Anchors::fit_group(&et, obs, fut, AnchorSpace::Et, &params).expect("et");
    let b = Anchors::fit_group(&et, obs, fut, AnchorSpace::Euclidean, &params).expect("euclidean");
    let sort = |a: &Anchors| {
        let mut cols: Vec<Vec<f64>> = a.centers().columns().into_iter().map(|c| c.to_vec()).collect();
        cols.sort_by(|x, y| x[0].total_cmp(&y[0]));
        cols
    };
    for (x, y) in sort(&a).iter().zip(sort(&b)) {
        for (u, v) in x.iter().zip(&y) {
            assert!((u - v).abs() < 1e-6, "{x:?} vs {y:?}");
        }
    }
}
