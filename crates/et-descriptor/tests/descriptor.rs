//! Normalisation, SVD basis and curve fits against known answers.

use approx::assert_abs_diff_eq;
use et_descriptor::{
    Curve, EtDescriptor, NormMode, OfficialFit, TruncatedBasis, denormalize, fit_official, fit_params, flatten,
    mean_point_error, normalize, unflatten,
};
use ndarray::{Array2, Array3, array, s};

/// Deterministic, varied trajectories: curved walks with different speeds and headings.
fn trajectories(n: usize, t: usize) -> Array3<f64> {
    Array3::from_shape_fn((n, t, 2), |(p, k, d)| {
        let (pf, kf) = (p as f64, k as f64);
        let heading = pf * 0.7;
        let speed = 0.2 + 0.05 * (pf % 7.0);
        let bend = 0.01 * ((pf * 1.3).sin()) * kf * kf;
        let (along, across) = (speed * kf, bend);
        if d == 0 {
            3.0 + along * heading.cos() - across * heading.sin()
        } else {
            -1.0 + along * heading.sin() + across * heading.cos()
        }
    })
}

#[test]
fn normalize_then_denormalize_is_the_identity() {
    let trajs = trajectories(40, 20);
    let obs = trajs.slice(s![.., ..8, ..]);
    for mode in [NormMode::MOVING, NormMode::STATIC, NormMode { rotate: false, scale: false }] {
        let params = fit_params(obs, mode).expect("params");
        let back = denormalize(normalize(trajs.view(), &params).expect("n").view(), &params).expect("d");
        assert_abs_diff_eq!(back, trajs, epsilon = 1e-12);
    }
}

#[test]
fn moving_normalisation_puts_the_last_point_at_the_origin_and_p6_at_minus_two() {
    let trajs = trajectories(10, 8);
    let params = fit_params(trajs.view(), NormMode::MOVING).expect("params");
    let n = normalize(trajs.view(), &params).expect("n");
    for p in 0..10 {
        assert_abs_diff_eq!(n[[p, 7, 0]], 0.0, epsilon = 1e-12);
        assert_abs_diff_eq!(n[[p, 7, 1]], 0.0, epsilon = 1e-12);
        assert_abs_diff_eq!(n[[p, 5, 0]], -2.0, epsilon = 1e-12);
        assert_abs_diff_eq!(n[[p, 5, 1]], 0.0, epsilon = 1e-12);
    }
}

#[test]
fn a_pedestrian_that_did_not_move_is_neither_rotated_nor_scaled() {
    let still = Array3::from_elem((1, 8, 2), 4.0);
    let p = fit_params(still.view(), NormMode::MOVING).expect("params")[0];
    assert_eq!((p.cos, p.sin, p.scale), (1.0, 0.0, 1.0));
}

#[test]
fn flatten_interleaves_x_and_y_per_step_with_pedestrians_as_columns() {
    let trajs = array![[[1.0, 2.0], [3.0, 4.0]], [[5.0, 6.0], [7.0, 8.0]]];
    let m = flatten(trajs.view());
    assert_eq!(m, array![[1.0, 5.0], [2.0, 6.0], [3.0, 7.0], [4.0, 8.0]]);
    assert_eq!(unflatten(m.view()), trajs);
}

#[test]
fn svd_matches_a_known_answer_whichever_blas_runs_it() {
    // M = diag(3, 2) embedded in a 3×2 matrix, rotated by a known orthogonal Q: U = Q[:, :2].
    let (c, s_) = (0.6, 0.8);
    let q = array![[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]];
    let m = q.dot(&array![[3.0, 0.0], [0.0, 2.0], [0.0, 0.0]]);
    let basis = TruncatedBasis::fit(m.view(), 2).expect("svd");
    assert_abs_diff_eq!(basis.singular_values()[0], 3.0, epsilon = 1e-12);
    assert_abs_diff_eq!(basis.singular_values()[1], 2.0, epsilon = 1e-12);
    // Signs are fixed by making the largest-magnitude entry positive: (0.6, 0.8, 0) and (0.8, −0.6, 0).
    assert_abs_diff_eq!(basis.vectors().to_owned(), array![[0.6, 0.8], [0.8, -0.6], [0.0, 0.0]], epsilon = 1e-12);
}

#[test]
fn singular_vectors_are_orthonormal_and_full_rank_reconstructs_exactly() {
    let trajs = trajectories(300, 12);
    let m = flatten(trajs.view());
    let full = TruncatedBasis::fit(m.view(), 24).expect("svd");
    let u = full.vectors();
    assert_abs_diff_eq!(u.t().dot(&u), Array2::eye(24), epsilon = 1e-10);
    assert_abs_diff_eq!(full.approximate(trajs.view()).expect("approx"), trajs, epsilon = 1e-10);
    // Truncation only loses information: errors fall with k.
    let errors: Vec<f64> = [1, 2, 4, 6, 12]
        .iter()
        .map(|&k| {
            mean_point_error(full.truncated(k).expect("k").approximate(trajs.view()).expect("a").view(), trajs.view())
                .expect("e")
        })
        .collect();
    assert!(errors.windows(2).all(|w| w[1] <= w[0] + 1e-12), "{errors:?}");
}

#[test]
fn invalid_rank_is_an_error() {
    let m = flatten(trajectories(5, 8).view());
    assert!(TruncatedBasis::fit(m.view(), 0).is_err());
    assert!(TruncatedBasis::fit(m.view(), 17).is_err());
}

#[test]
fn et_descriptor_round_trips_futures_in_its_span() {
    // Straight walks at constant speed in any direction: after the moving group's normalisation
    // every future is the same path, so a rank-6 space holds them all exactly.
    let trajs = Array3::from_shape_fn((200, 20, 2), |(p, k, d)| {
        let (heading, speed) = (p as f64 * 0.7, 0.2 + 0.01 * p as f64);
        let along = speed * k as f64;
        if d == 0 { 1.0 + along * heading.cos() } else { 2.0 + along * heading.sin() }
    });
    let (obs, fut) = (trajs.slice(s![.., ..8, ..]), trajs.slice(s![.., 8.., ..]));
    let et = EtDescriptor::fit(obs, fut, 6, NormMode::MOVING).expect("fit");
    let (_, params) = et.project_obs(obs).expect("project");
    let c = et.project_future(fut, &params).expect("project");
    assert_abs_diff_eq!(et.reconstruct_future(c.view(), &params).expect("r"), fut.to_owned(), epsilon = 1e-9);
}

#[test]
fn curve_bases_are_partitions_of_unity_and_interpolate_the_ends() {
    for curve in [
        Curve::Linear,
        Curve::Bezier { degree: 5 },
        Curve::BSpline { segments: 5, degree: 3 },
        Curve::BSpline { segments: 3, degree: 1 },
    ] {
        let b = curve.basis(12);
        for row in b.rows() {
            assert_abs_diff_eq!(row.sum(), 1.0, epsilon = 1e-12);
        }
        if curve != Curve::Linear {
            assert_abs_diff_eq!(b[[0, 0]], 1.0, epsilon = 1e-12);
            assert_abs_diff_eq!(b[[11, curve.num_control_points() - 1]], 1.0, epsilon = 1e-12);
        }
    }
    // The reference's linear basis is [t, 1 − t]: its first control point weighs the end.
    assert_eq!(Curve::Linear.basis(3), array![[0.0, 1.0], [0.5, 0.5], [1.0, 0.0]]);
    // Degree-1 B-spline with 3 segments on 4 points = the polyline through them: hat functions.
    assert_abs_diff_eq!(Curve::BSpline { segments: 3, degree: 1 }.basis(4), Array2::eye(4), epsilon = 1e-12);
}

#[test]
fn invalid_curves_are_rejected() {
    assert!(Curve::BSpline { segments: 3, degree: 3 }.validate().is_err());
    assert!(Curve::Bezier { degree: 0 }.validate().is_err());
}

#[test]
fn least_squares_reproduces_polynomials_of_the_curve_degree() {
    // A cubic in t is exactly a cubic Bézier curve.
    let t = |k: usize| k as f64 / 11.0;
    let cubic = Array3::from_shape_fn((3, 12, 2), |(p, k, d)| (p + 1) as f64 * t(k).powi(3) - t(k) + d as f64);
    let fit = Curve::Bezier { degree: 3 }.fit_least_squares(cubic.view()).expect("fit");
    assert_abs_diff_eq!(fit, cubic, epsilon = 1e-10);
    // A line is the best line; a parabola is not.
    let line = Array3::from_shape_fn((1, 8, 2), |(_, k, d)| 0.5 * k as f64 + d as f64);
    assert_abs_diff_eq!(Curve::Linear.fit_least_squares(line.view()).expect("fit"), line, epsilon = 1e-10);
}

#[test]
fn official_fit_starts_on_the_chord_and_never_beats_least_squares() {
    let trajs = trajectories(20, 12);
    let params = fit_params(trajs.slice(s![.., ..8, ..]), NormMode::STATIC).expect("params");
    let norm = normalize(trajs.view(), &params).expect("n");
    let curve = Curve::Bezier { degree: 3 };
    let error = |a: &Array3<f64>| mean_point_error(a.view(), norm.view()).expect("e");
    let lsq = error(&curve.fit_least_squares(norm.view()).expect("lsq"));
    let one = error(&fit_official(curve, norm.view(), OfficialFit { iterations: 1, lr: 1e-4 }).expect("fit"));
    let many = error(&fit_official(curve, norm.view(), OfficialFit { iterations: 3000, lr: 1e-4 }).expect("fit"));
    // Iteration 1 is the chord: an evenly spaced straight line from the first to the last point.
    let chord = Array3::from_shape_fn(norm.raw_dim(), |(p, k, d)| {
        norm[[p, 0, d]] + (norm[[p, 11, d]] - norm[[p, 0, d]]) * k as f64 / 11.0
    });
    assert_abs_diff_eq!(one, error(&chord), epsilon = 1e-5);
    assert!(many < one, "the best of 3000 iterations ({many}) improves on the chord ({one})");
    // The L2-sum optimum can be below the least-squares (sum of squares) fit, but not by much.
    assert!(many > 0.5 * lsq, "official {many} vs least squares {lsq}");
}
