//! The binary's answer to MKL's vendor check is the one the whole process resolves, and the opt-out
//! gives MKL's own answer back.
#![allow(missing_docs)]

et_backbone::mkl_intel_kernels_on_any_cpu!();

use et_backbone::runtime::{MKL_VENDOR_DISPATCH_VAR, is_genuine_intel, mkl_intel_kernels};
use tch::{Device, Kind, Tensor};

#[test]
fn mkl_resolves_the_binarys_answer_and_the_opt_out_restores_its_own() {
    // A matrix product first, so that libtorch (and MKL with it) is loaded and used.
    let ones = Tensor::ones([64, 64], (Kind::Float, Device::Cpu));
    assert_eq!(ones.matmul(&ones).double_value(&[0, 0]), 64.0);
    // libtorch's x86-64 build (the one scripts/setup installs) carries MKL; other builds ask nothing.
    let expected = cfg!(target_arch = "x86_64").then_some(true);
    assert_eq!(mkl_intel_kernels(), expected, "the process resolves MKL's own vendor check, not this binary's");
    if expected.is_none() {
        return;
    }
    // SAFETY: this file has one test, so no other thread reads the environment meanwhile.
    #[allow(unsafe_code)]
    unsafe {
        std::env::set_var(MKL_VENDOR_DISPATCH_VAR, "1")
    };
    assert_eq!(mkl_intel_kernels(), Some(is_genuine_intel()));
}
