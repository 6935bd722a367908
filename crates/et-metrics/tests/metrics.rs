//! Metrics on hand-computed cases.

use approx::assert_abs_diff_eq;
use et_metrics::{PedMetrics, ade, ade_of_best_fde, collision_rate, fde, joint, pearson, tcc};
use ndarray::{Array3, Array4};

/// Two samples, one pedestrian, 3 steps along x; gt at x = 0, 1, 2.
/// Sample 0 is off by (1, 1, 1) in y: ADE 1, FDE 1. Sample 1 is off by (0, 0, 3): ADE 1.0, FDE 3.
/// Sample 2 is off by (0.5, 0.5, 2): ADE 1.0, FDE 2.
fn case() -> (Array4<f64>, Array3<f64>) {
    let gt = Array3::from_shape_fn((1, 3, 2), |(_, t, d)| if d == 0 { t as f64 } else { 0.0 });
    let offsets = [[1.0, 1.0, 1.0], [0.0, 0.0, 3.0], [0.5, 0.5, 2.0]];
    let pred = Array4::from_shape_fn((3, 1, 3, 2), |(s, _, t, d)| if d == 0 { t as f64 } else { offsets[s][t] });
    (pred, gt)
}

#[test]
fn ade_and_fde_take_independent_minima_over_samples() {
    let (pred, gt) = case();
    let gt = gt.view();
    // ADE per sample: 1, 1, 1 → 1. FDE per sample: 1, 3, 2 → 1.
    assert_abs_diff_eq!(ade(pred.view(), gt).expect("ade")[0], 1.0, epsilon = 1e-12);
    assert_abs_diff_eq!(fde(pred.view(), gt).expect("fde")[0], 1.0, epsilon = 1e-12);
    // Make sample 1 the best ADE (0, 0, 1.5 → 0.5) but keep sample 0 the best FDE.
    let mut p = pred.clone();
    p[[1, 0, 2, 1]] = 1.5;
    p[[0, 0, 2, 1]] = 0.9;
    assert_abs_diff_eq!(ade(p.view(), gt).expect("ade")[0], 0.5, epsilon = 1e-12);
    assert_abs_diff_eq!(fde(p.view(), gt).expect("fde")[0], 0.9, epsilon = 1e-12);
    // ADE of the best-FDE sample (sample 0): (1 + 1 + 0.9) / 3.
    assert_abs_diff_eq!(ade_of_best_fde(p.view(), gt).expect("a")[0], 2.9 / 3.0, epsilon = 1e-12);
}

#[test]
fn pearson_of_constant_series_is_zero_and_of_affine_series_is_one() {
    assert_eq!(pearson(&[2.0; 12], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0]), 0.0);
    let a: Vec<f64> = (0..12).map(f64::from).collect();
    let b: Vec<f64> = a.iter().map(|x| 3.0 - 2.0 * x).collect();
    assert_abs_diff_eq!(pearson(&a, &b), -1.0, epsilon = 1e-12);
    assert_abs_diff_eq!(pearson(&a, &a), 1.0, epsilon = 1e-12);
}

#[test]
fn tcc_uses_the_best_fde_sample_and_averages_the_axes() {
    // gt moves in x (correlated) and is constant in y (NaN → 0): TCC = (1 + 0) / 2.
    let (pred, gt) = case();
    let t = tcc(pred.view(), gt.view()).expect("tcc");
    // Best-FDE sample 0: x equals gt's x (r = 1); y is constant at 1 (r = 0).
    assert_abs_diff_eq!(t[0], 0.5, epsilon = 1e-12);
}

#[test]
fn collision_checks_the_first_dense_points_of_the_same_sample() {
    // Two pedestrians, 12 steps, 2 samples. Sample 0: they walk side by side 0.1 apart (collide).
    // Sample 1: 1.0 apart until step 4, then cross — beyond the 14 dense points (step ≥ 3.25).
    let pred = Array4::from_shape_fn((2, 2, 12, 2), |(s, p, t, d)| match (s, d) {
        (_, 0) => t as f64,
        (0, _) => 0.1 * p as f64,
        (_, _) => {
            if t < 4 {
                p as f64
            } else {
                0.0
            }
        }
    });
    let col = collision_rate(pred.view(), 0.2);
    assert_eq!(col, [50.0, 50.0]);
    // Cross at step 3 instead (dense point 12 < 14): both samples collide.
    let mut early = pred.clone();
    for p in 0..2 {
        early[[1, p, 3, 1]] = 0.0;
    }
    assert_eq!(collision_rate(early.view(), 0.2), [100.0, 100.0]);
    // Alone in a scene: never collides.
    assert_eq!(collision_rate(pred.slice(ndarray::s![.., ..1, .., ..]), 0.2), [0.0]);
}

#[test]
fn collisions_between_densified_points_are_found() {
    // Ped 0 goes (0,0)→(1,0); ped 1 goes (1,0.0)→(0,0) offset 0.15 in y: they pass at t = 0.5, which
    // only the sub-steps see (the frames are 1 apart).
    let pred = Array4::from_shape_fn((1, 2, 12, 2), |(_, p, t, d)| match (p, d) {
        (0, 0) => {
            if t == 0 {
                0.0
            } else {
                1.0
            }
        }
        (1, 0) => {
            if t == 0 {
                1.0
            } else {
                0.0
            }
        }
        (1, _) => 0.15 + 10.0 * t.saturating_sub(1) as f64,
        _ => 10.0 * t.saturating_sub(1) as f64,
    });
    assert_eq!(collision_rate(pred.view(), 0.2), [100.0, 100.0]);
}

#[test]
fn joint_metrics_pick_one_sample_per_scene() {
    // Two peds, two samples: sample 0 perfect for ped 0 and bad (2) for ped 1; sample 1 is 0.5 off
    // for both. Per ped, best-of-2 FDE = (0, 0.5); jointly sample 1 wins (mean 0.5 < 1).
    let gt = Array3::<f64>::zeros((2, 12, 2));
    let err = [[0.0, 2.0], [0.5, 0.5]];
    let pred = Array4::from_shape_fn((2, 2, 12, 2), |(s, p, _, d)| if d == 0 { err[s][p] } else { 0.0 });
    assert_eq!(fde(pred.view(), gt.view()).expect("fde"), [0.0, 0.5]);
    let (jade, jfde) = joint(pred.view(), gt.view()).expect("joint");
    assert_eq!(jfde, [0.5, 0.5]);
    assert_eq!(jade, [0.5, 0.5]);
    let all = PedMetrics::of_scene(pred.view(), gt.view(), 0.2).expect("all");
    assert_abs_diff_eq!(all.mean().fde, 0.25, epsilon = 1e-12);
    assert_abs_diff_eq!(all.mean().jfde, 0.5, epsilon = 1e-12);
}

#[test]
fn mismatched_shapes_are_errors() {
    let gt = Array3::<f64>::zeros((2, 12, 2));
    let pred = Array4::<f64>::zeros((20, 3, 12, 2));
    assert!(ade(pred.view(), gt.view()).is_err());
}
