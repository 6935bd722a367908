//! Losses on hand-computed cases.

use et_loss::{LossWeights, bivariate_nll, diagonal_gaussian_nll, et_loss, euclidean_norm};
use tch::{Kind, Tensor};

fn t(values: &[f32], shape: &[i64]) -> Tensor {
    Tensor::from_slice(values).view(shape)
}

#[test]
fn each_term_takes_its_own_best_sample() {
    // One pedestrian, 2 steps, 2 samples. gt: (0,0), (1,0).
    let gt = t(&[0.0, 0.0, 1.0, 0.0], &[1, 2, 2]);
    // Sample 0: off by 1 in y at both steps → ADE 1, FDE 1.
    // Sample 1: exact at step 1, off by 3 at step 2 → ADE 1.5, FDE 3... and then sample 0 wins both;
    // make sample 1 win the ADE instead: step 1 exact, step 2 off by 1.8 → ADE 0.9, FDE 1.8.
    let pred = t(&[0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.8], &[2, 1, 2, 2]);
    // Coefficients (k = 2): gt (0, 0); sample 0 at (3, 4) → 5, sample 1 at (0, 2) → 2.
    let c_gt = t(&[0.0, 0.0], &[2, 1]);
    let c_hat = t(&[3.0, 0.0, 4.0, 2.0], &[2, 1, 2]);
    let loss = et_loss(&c_hat, &c_gt, &pred, &gt);
    let v = |x: &Tensor| x.double_value(&[]);
    assert!((v(&loss.coeff) - 2.0).abs() < 1e-6);
    assert!((v(&loss.ade) - 0.9).abs() < 1e-6);
    assert!((v(&loss.fde) - 1.0).abs() < 1e-6);
    assert!((v(&loss.total) - 3.9).abs() < 1e-6);
}

#[test]
fn weights_scale_each_term_of_the_total_and_keep_the_terms() {
    // The case above: coeff 2, ade 0.9, fde 1.0.
    let gt = t(&[0.0, 0.0, 1.0, 0.0], &[1, 2, 2]);
    let pred = t(&[0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.8], &[2, 1, 2, 2]);
    let (c_gt, c_hat) = (t(&[0.0, 0.0], &[2, 1]), t(&[3.0, 0.0, 4.0, 2.0], &[2, 1, 2]));
    let v = |x: &Tensor| x.double_value(&[]);
    let weighted = et_loss(&c_hat, &c_gt, &pred, &gt).weighted(&LossWeights { coeff: 0.0, ade: 2.0, fde: 0.5 });
    assert!((v(&weighted.total) - (2.0 * 0.9 + 0.5 * 1.0)).abs() < 1e-6, "{}", v(&weighted.total));
    assert!((v(&weighted.coeff) - 2.0).abs() < 1e-6, "the logged term stays unweighted");
    let reference = et_loss(&c_hat, &c_gt, &pred, &gt).weighted(&LossWeights::default());
    assert!((v(&reference.total) - 3.9).abs() < 1e-6);
}

#[test]
fn weights_that_cannot_train_are_named() {
    let bad = [
        LossWeights { coeff: -1.0, ..LossWeights::default() },
        LossWeights { ade: f64::NAN, ..LossWeights::default() },
        LossWeights { coeff: 1.0, ade: 0.0, fde: 0.0 },
    ];
    for weights in bad {
        assert!(weights.problem().is_some(), "{weights:?} passed");
    }
    assert_eq!(LossWeights { coeff: 0.0, ..LossWeights::default() }.problem(), None);
}

#[test]
fn nan_total_is_reported_for_the_guard() {
    let gt = t(&[0.0, 0.0], &[1, 1, 2]);
    let pred = t(&[f32::NAN, 0.0], &[1, 1, 1, 2]);
    let zero = Tensor::zeros([1, 1], (Kind::Float, tch::Device::Cpu));
    let loss = et_loss(&zero.unsqueeze(2), &zero, &pred, &gt);
    assert!(loss.is_nan());
    assert!(loss.ade.double_value(&[]).is_nan());
    assert!(!et_loss(&zero.unsqueeze(2), &zero, &pred.nan_to_num(0.0, None, None), &gt).is_nan());
}

#[test]
fn gaussian_nll_at_the_mean_of_a_standard_normal_is_log_two_pi() {
    // μ = 0, σ = 1 (log σ = 0), ρ = 0: pdf(0) = 1 / 2π.
    let params = Tensor::zeros([1, 1, 5], (Kind::Float, tch::Device::Cpu));
    let target = Tensor::zeros([1, 1, 2], (Kind::Float, tch::Device::Cpu));
    let nll = bivariate_nll(&params, &target).double_value(&[]);
    assert!((nll - (2.0 * std::f64::consts::PI).ln()).abs() < 1e-5, "{nll}");
    // One standard deviation off in x: z = 1, NLL grows by 1/2.
    let target = t(&[1.0, 0.0], &[1, 1, 2]);
    let nll1 = bivariate_nll(&params, &target).double_value(&[]);
    assert!((nll1 - nll - 0.5).abs() < 1e-5, "{nll1}");
    // Far away the density is clamped at 1e-20: −ln(1e-20) = 46.05.
    let target = t(&[100.0, 0.0], &[1, 1, 2]);
    assert!((bivariate_nll(&params, &target).double_value(&[]) - 46.0517).abs() < 1e-3);
}

#[test]
fn the_diagonal_gaussian_nll_is_each_elements_normal_log_density_averaged_and_clamped() {
    // μ = 0, σ = 1: −log pdf(0) = ½ log 2π; at σ = e (log σ = 1) and one σ off: ½ log 2π + 1 + ½.
    let params = t(&[0.0, 0.0, 0.0, 1.0], &[2, 1, 2]);
    let half_log_two_pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    let at_mean = diagonal_gaussian_nll(&params.narrow(0, 0, 1), &t(&[0.0], &[1, 1])).double_value(&[]);
    assert!((at_mean - half_log_two_pi).abs() < 1e-5, "{at_mean}");
    let target = t(&[0.0, std::f32::consts::E], &[2, 1]);
    let mean = diagonal_gaussian_nll(&params, &target).double_value(&[]);
    let expected = (half_log_two_pi + (half_log_two_pi + 1.5)) / 2.0;
    assert!((mean - expected).abs() < 1e-5, "{mean} against {expected}");
    // Far away the density is clamped at 1e-20, as the bivariate one.
    let far = diagonal_gaussian_nll(&params.narrow(0, 0, 1), &t(&[100.0], &[1, 1])).double_value(&[]);
    assert!((far - 46.0517).abs() < 1e-3, "{far}");
}

#[test]
fn euclidean_norm_has_libtorchs_values_and_gradients_zero_vectors_included() {
    tch::manual_seed(3);
    // `(N, 2T, S)` as the reconstruction gives it, with whole zero vectors (both coordinates of a
    // step) and a zero coordinate beside a non-zero one.
    let base = Tensor::randn([5, 2 * 4, 3], (Kind::Float, tch::Device::Cpu));
    let _ = base.narrow(0, 0, 1).narrow(1, 0, 2).fill_(0.0);
    let _ = base.narrow(0, 1, 1).narrow(1, 2, 1).fill_(0.0);
    let leaf = base.set_requires_grad(true);
    // The training loss's view (coordinates in the middle), the last axis, and a strided input.
    type Input = fn(&Tensor) -> Tensor;
    let cases: [(&str, Input, i64); 3] = [
        ("coordinates", |x| x.view([5, 4, 2, 3]), 2),
        ("samples", |x| x.view([5, 4, 2, 3]), 3),
        ("strided", |x| x.transpose(1, 2), 2),
    ];
    let gap = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]);
    for (name, input, dim) in &cases {
        let gradient = |norm: &dyn Fn(&Tensor) -> Tensor| {
            let value = norm(&input(&leaf));
            let weights = Tensor::ones_like(&value).cumsum(0, Kind::Float);
            let grad = Tensor::run_backward(&[(&value * weights).sum(Kind::Float)], &[&leaf], false, false);
            (value, grad[0].shallow_clone())
        };
        let (ours, ours_grad) = gradient(&|x| euclidean_norm(x, *dim));
        let (theirs, theirs_grad) = gradient(&|x| x.norm_scalaropt_dim(2, [*dim], false));
        assert_eq!(ours.size(), theirs.size(), "{name}");
        assert!(gap(&ours, &theirs) < 1e-6, "{name}: values differ by {}", gap(&ours, &theirs));
        assert_eq!(ours_grad.isfinite().all().int64_value(&[]), 1, "{name}: a non-finite gradient");
        assert!(gap(&ours_grad, &theirs_grad) < 1e-6, "{name}: gradients differ by {}", gap(&ours_grad, &theirs_grad));
    }
    let zero = euclidean_norm(&Tensor::zeros([3, 2], (Kind::Float, tch::Device::Cpu)), 1);
    assert_eq!(zero.abs().sum(Kind::Float).double_value(&[]), 0.0, "exactly 0, not a tiny positive value");
}
