//! Dropout drawn from libtorch's global generator, without `Tensor::dropout`'s cost.
//!
//! `Tensor::dropout` draws each keep/drop decision through libtorch's serial Bernoulli kernel
//! (two Mersenne-Twister outputs and a double comparison per element, ≈ 7 ns here) and then
//! makes two more passes (`noise / (1 − p)`, `x · noise`). The attention weights alone are
//! `8 · (8N)²` elements per encoder layer, so at N = 128 this made a train-mode forward 2.4×
//! as slow as an eval-mode one. Here the random bits come from the same global generator as
//! 64-bit integers (`random_` over the full range), each split into two 32-bit decisions,
//! compared in one pass into a 0/1 float mask, applied as one multiply, and the `1 / (1 − p)`
//! factor is returned to the caller, which applies it to a smaller tensor where it can (the
//! attention output rather than its weights).
//!
//! The drop probability is `round(p · 2³²) / 2³²`, within 1.2e-10 of `p`, and the factor uses
//! that value, so the result stays unbiased. Reproducibility is as with `Tensor::dropout`: the
//! draws depend only on libtorch's global generator, which the caller seeds and owns (one
//! process per run); the masks themselves differ from `Tensor::dropout`'s for the same seed.

use tch::{Kind, Tensor};

/// 2³²: the range of one decision.
const RANGE: f64 = 4_294_967_296.0;

/// `x` with each entry zeroed with probability `p` in train mode, and the factor `1 / (1 − p)`
/// still to be applied (1 in eval mode, where `x` is returned as is).
pub(crate) fn drop_unscaled(x: &Tensor, p: f64, train: bool) -> (Tensor, f64) {
    if !train || p == 0.0 {
        return (x.shallow_clone(), 1.0);
    }
    let numel = x.numel() as i64;
    let words = Tensor::empty([(numel + 1) / 2], (Kind::Int64, x.device())).random_from_(i64::MIN, None);
    let threshold = (p * RANGE).round();
    let decisions = words.view_dtype(Kind::Int).narrow(0, 0, numel);
    // Drop iff the unsigned 32-bit value is below `threshold`, i.e. the signed one below
    // `threshold − 2³¹`. The comparison writes the 0/1 mask straight into x's float kind:
    // multiplying by it (forward and backward) is vectorised, where `where` is not.
    let keep = Tensor::empty([numel], (x.kind(), x.device()));
    let keep = decisions.ge_scalar_out(&keep, threshold as i64 - (1 << 31)).view(x.size().as_slice());
    (x * keep, RANGE / (RANGE - threshold))
}

/// Inverted dropout, as `nn.Dropout(p)`: in train mode each entry is zeroed with probability
/// `p` and the others are scaled by `1 / (1 − p)`; in eval mode `x` itself.
pub(crate) fn dropout(x: &Tensor, p: f64, train: bool) -> Tensor {
    match drop_unscaled(x, p, train) {
        (kept, 1.0) => kept,
        (kept, scale) => kept * scale,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drops_a_fraction_p_scales_the_rest_and_follows_the_global_seed() {
        let (p, n) = (0.1, 1_000_000);
        let x = Tensor::ones([n], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
        let _generator = crate::GENERATOR_LOCK.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        tch::manual_seed(7);
        let y = dropout(&x, p, true);
        let dropped = y.eq(0.0).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
        // Binomial standard deviation √(p(1 − p)/n) = 3e-4.
        assert!((dropped - p).abs() < 1.5e-3, "dropped {dropped}");
        let kept = y.max().double_value(&[]);
        assert!((kept - 1.0 / (1.0 - p)).abs() < 1e-6 && y.min().double_value(&[]) == 0.0, "kept values {kept}");
        // Gradient: the same mask and factor.
        y.sum(Kind::Float).backward();
        assert_eq!((x.grad() - &y).abs().max().double_value(&[]), 0.0);
        tch::manual_seed(7);
        assert!(dropout(&x, p, true).equal(&y), "same seed, same mask");
        assert!(!dropout(&x, p, true).equal(&y), "next draw, another mask");
        // Odd sizes use half of the last 64-bit word.
        assert_eq!(dropout(&Tensor::ones([3, 5], (Kind::Float, tch::Device::Cpu)), p, true).size(), [3, 5]);
    }

    #[test]
    fn eval_mode_and_p_zero_return_the_input() {
        let x = Tensor::arange(12, (Kind::Float, tch::Device::Cpu)).view([4, 3]);
        assert!(dropout(&x, 0.1, false).equal(&x));
        assert!(dropout(&x, 0.0, true).equal(&x));
        assert_eq!(drop_unscaled(&x, 0.1, false).1, 1.0);
    }
}
