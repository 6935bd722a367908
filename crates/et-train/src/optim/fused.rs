//! Single-pass optimizer kernels over the raw data of CPU tensors.
//!
//! tch 0.26 binds neither `_fused_adam_` nor the `_foreach_` ops. Adam through libtorch's ops
//! makes a pass over memory per op where one suffices, and the clipping norm one more per
//! parameter. These kernels read each array once; with them a whole ET-PECNet eth epoch went from
//! 4.3 to 3.3 s and an ET-LB-EBM one from 3.2 to 2.2 s (1 thread; docs/training.md).
//! They run only where that is sound — CPU, contiguous, one float kind, distinct equal-length
//! arrays — and say so by their return value; the caller falls back to libtorch's ops otherwise.
#![allow(unsafe_code)]

use tch::{Device, Kind, Tensor};

/// The scalars of one Adam step (see `adam_update`).
pub(super) struct AdamConstants {
    pub(super) beta1: f64,
    pub(super) beta2: f64,
    pub(super) eps: f64,
    /// `lr / (1 − β₁ᵗ)`.
    pub(super) step_size: f64,
    /// `√(1 − β₂ᵗ)`.
    pub(super) bias2_sqrt: f64,
    /// AdamW's decoupled weight decay, `1 − lr · weight_decay`, applied to θ before the update
    /// (1 for Adam).
    pub(super) decay: f64,
}

/// The float element types the kernels run on.
trait Real: Copy + std::ops::Add<Output = Self> + std::ops::Sub<Output = Self> + std::ops::Mul<Output = Self> {
    const KIND: Kind;
    fn of(value: f64) -> Self;
    fn to_f64(self) -> f64;
    fn sqrt(self) -> Self;
    fn div(self, other: Self) -> Self;
}

impl Real for f32 {
    const KIND: Kind = Kind::Float;
    fn of(value: f64) -> Self {
        value as f32
    }
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    fn div(self, other: Self) -> Self {
        self / other
    }
}

impl Real for f64 {
    const KIND: Kind = Kind::Double;
    fn of(value: f64) -> Self {
        value
    }
    fn to_f64(self) -> f64 {
        self
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn div(self, other: Self) -> Self {
        self / other
    }
}

/// Whether `t` can be read as a plain slice of `n` elements of `kind`.
fn plain(t: &Tensor, kind: Kind, n: usize) -> bool {
    t.device() == Device::Cpu && t.kind() == kind && t.is_contiguous() && t.numel() == n
}

/// The elements of `t`, which [`plain`] has accepted.
///
/// # Safety
/// `t` must be a contiguous CPU tensor of `T::KIND` holding `n` elements, which nothing writes
/// while the slice is alive.
unsafe fn elements<T: Real>(t: &Tensor, n: usize) -> &[T] {
    if n == 0 {
        return &[];
    }
    // SAFETY: the caller's contract: `data_ptr` points at `n` initialised `T`s.
    unsafe { std::slice::from_raw_parts(t.data_ptr().cast::<T>(), n) }
}

/// The elements of `t`, writable.
///
/// # Safety
/// As [`elements`], and no other slice of `t`'s storage may be alive while this one is.
unsafe fn elements_mut<T: Real>(t: &mut Tensor, n: usize) -> &mut [T] {
    if n == 0 {
        return &mut [];
    }
    // SAFETY: the caller's contract: `n` initialised `T`s, reachable only through this slice.
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr().cast::<T>(), n) }
}

/// Adam's update of `p`, `m` and `v` in one pass; `false` (nothing changed) where the tensors
/// are not four distinct plain arrays of one float kind.
pub(super) fn adam(p: &mut Tensor, m: &mut Tensor, v: &mut Tensor, g: &Tensor, c: &AdamConstants) -> bool {
    match p.kind() {
        Kind::Float => adam_typed::<f32>(p, m, v, g, c),
        Kind::Double => adam_typed::<f64>(p, m, v, g, c),
        _ => false,
    }
}

fn adam_typed<T: Real>(p: &mut Tensor, m: &mut Tensor, v: &mut Tensor, g: &Tensor, c: &AdamConstants) -> bool {
    let n = p.numel();
    let tensors = [&*p, &*m, &*v, g];
    if !tensors.iter().all(|t| plain(t, T::KIND, n)) {
        return false;
    }
    let pointers = tensors.map(|t| t.data_ptr() as usize);
    if n > 0 && (1..4).any(|i| pointers[..i].contains(&pointers[i])) {
        return false;
    }
    // SAFETY: all four are plain arrays of n `T`s (checked above) with distinct storage
    // (`zeros_like` moments, the parameter and its gradient), and nothing else reads or writes
    // them during the loop: the optimizer runs between backward passes, under `no_grad`.
    let (p, m, v, g) =
        unsafe { (elements_mut::<T>(p, n), elements_mut::<T>(m, n), elements_mut::<T>(v, n), elements::<T>(g, n)) };
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked on the line above).
        unsafe { adam_loop_avx2(p, m, v, g, c) };
        return true;
    }
    adam_loop(p, m, v, g, c);
    true
}

/// [`adam_loop`] compiled for AVX2: 8 f32 lanes where the baseline x86-64 target has 4. Every
/// operation is the same IEEE operation per element (no FMA contraction), so the results are
/// bit for bit those of the baseline loop. Quiet eth epochs, alternating binaries: ET-LB-EBM
/// −6 %, ET-PECNet −2 % (medians of 10 runs, `results/bench/adam-avx2/`); AVX-512 gained nothing
/// more (the pass is bound by memory).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn adam_loop_avx2<T: Real>(p: &mut [T], m: &mut [T], v: &mut [T], g: &[T], c: &AdamConstants) {
    adam_loop(p, m, v, g, c);
}

/// The element-wise Adam update, inlined into each instruction-set variant that calls it.
#[inline(always)]
fn adam_loop<T: Real>(p: &mut [T], m: &mut [T], v: &mut [T], g: &[T], c: &AdamConstants) {
    let (one_minus_beta1, beta2, one_minus_beta2) = (T::of(1.0 - c.beta1), T::of(c.beta2), T::of(1.0 - c.beta2));
    let (bias2_sqrt, eps, step_size, decay) = (T::of(c.bias2_sqrt), T::of(c.eps), T::of(c.step_size), T::of(c.decay));
    for (((p, m), v), &g) in p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g.iter()) {
        *m = *m + one_minus_beta1 * (g - *m);
        // ATen's association: `mul_` for the decay, `lerp_` for m, `mul_` then `addcmul_`
        // (value · t₁ · t₂) for v, and `addcdiv_` (value · t₁ / t₂) for θ. A decay of 1 is exact.
        *v = beta2 * *v + one_minus_beta2 * g * g;
        let denom = v.sqrt().div(bias2_sqrt) + eps;
        *p = *p * decay - step_size * m.div(denom);
    }
}

/// `Σ t²` accumulated in f64 in one pass, or `None` where `t` is not a plain float array.
pub(super) fn sum_of_squares(t: &Tensor) -> Option<f64> {
    match t.kind() {
        Kind::Float => sum_of_squares_typed::<f32>(t),
        Kind::Double => sum_of_squares_typed::<f64>(t),
        _ => None,
    }
}

fn sum_of_squares_typed<T: Real>(t: &Tensor) -> Option<f64> {
    let n = t.numel();
    if !plain(t, T::KIND, n) {
        return None;
    }
    // SAFETY: a plain array of n `T`s (checked above), only read here.
    let values: &[T] = unsafe { elements::<T>(t, n) };
    // Eight independent partial sums, so that the loop vectorises instead of waiting on one adder.
    let mut lanes = [0.0f64; 8];
    let chunks = values.chunks_exact(lanes.len());
    let rest: f64 = chunks.remainder().iter().map(|x| x.to_f64() * x.to_f64()).sum();
    for chunk in chunks {
        for (lane, x) in lanes.iter_mut().zip(chunk) {
            *lane += x.to_f64() * x.to_f64();
        }
    }
    Some(lanes.iter().sum::<f64>() + rest)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// AdamW's scalars at step 2 (lr 0.01, weight decay 0.01, PyTorch's betas and eps).
    fn step_two_constants() -> AdamConstants {
        AdamConstants {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            step_size: 0.01 / 0.19,
            bias2_sqrt: 0.0447,
            decay: 1.0 - 0.01 * 1e-2,
        }
    }

    /// The fused pass against libtorch's ops on the same random arrays.
    #[test]
    fn fused_adam_matches_libtorchs_ops() {
        tch::manual_seed(3);
        for kind in [Kind::Float, Kind::Double] {
            let normal = || Tensor::randn([1031], (kind, Device::Cpu));
            let (mut p, mut m, g) = (normal(), normal(), normal());
            let mut v = Tensor::rand([1031], (kind, Device::Cpu));
            let c = step_two_constants();
            let expected_m = &m + (&g - &m) * (1.0 - c.beta1);
            let expected_v = &v * c.beta2 + &g * &g * (1.0 - c.beta2);
            let expected_p = &p * c.decay - &expected_m / (expected_v.sqrt() / c.bias2_sqrt + c.eps) * c.step_size;
            assert!(adam(&mut p, &mut m, &mut v, &g, &c));
            let tolerance = if kind == Kind::Float { 1e-5 } else { 1e-12 };
            for (got, want) in [(&p, &expected_p), (&m, &expected_m), (&v, &expected_v)] {
                let gap = (got - want).abs().max().double_value(&[]);
                assert!(gap < tolerance, "{kind:?}: {gap}");
            }
        }
    }

    /// The AVX2 variant changes the instructions, never the numbers: bit for bit the baseline
    /// loop's, on a length that leaves a remainder after the vector lanes.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_adam_pass_is_bit_for_bit_the_baseline_one() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            return;
        }
        let c = step_two_constants();
        let n = 4099;
        let noise = |seed: u64| -> Vec<f32> {
            let mut state = seed;
            (0..n)
                .map(|_| {
                    state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 4.0
                })
                .collect()
        };
        let (p0, m0, g) = (noise(1), noise(2), noise(3));
        let v0: Vec<f32> = noise(4).iter().map(|x| x.abs()).collect();
        let (mut p, mut m, mut v) = (p0.clone(), m0.clone(), v0.clone());
        adam_loop(&mut p, &mut m, &mut v, &g, &c);
        let (mut p2, mut m2, mut v2) = (p0, m0, v0);
        // SAFETY: AVX2 was detected above.
        unsafe { adam_loop_avx2(&mut p2, &mut m2, &mut v2, &g, &c) };
        let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&p), bits(&p2));
        assert_eq!(bits(&m), bits(&m2));
        assert_eq!(bits(&v), bits(&v2));
    }

    #[test]
    fn fused_kernels_refuse_what_they_cannot_read() {
        let c = AdamConstants { beta1: 0.9, beta2: 0.999, eps: 1e-8, step_size: 0.1, bias2_sqrt: 0.1, decay: 1.0 };
        let mut p = Tensor::ones([4, 3], (Kind::Float, Device::Cpu));
        let mut strided = Tensor::ones([3, 4], (Kind::Float, Device::Cpu)).tr();
        let mut double = Tensor::ones([4, 3], (Kind::Double, Device::Cpu));
        let (mut v, g) = (p.zeros_like(), p.ones_like());
        assert!(!adam(&mut p, &mut strided, &mut v, &g, &c), "non-contiguous moment");
        assert!(!adam(&mut p, &mut double, &mut v, &g, &c), "mixed kinds");
        assert!(!adam(&mut p, &mut v.shallow_clone(), &mut v, &g, &c), "aliased arrays");
        assert_eq!(p, Tensor::ones([4, 3], (Kind::Float, Device::Cpu)), "a refusal changes nothing");
        assert_eq!(sum_of_squares(&strided), None);
        assert_eq!(sum_of_squares(&Tensor::from_slice(&[1i64, 2])), None);
        let values = Tensor::arange(21, (Kind::Float, Device::Cpu));
        assert_eq!(sum_of_squares(&values), Some((0..21).map(|i| f64::from(i * i)).sum()));
    }
}
