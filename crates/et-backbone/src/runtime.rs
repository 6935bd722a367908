//! A libtorch runtime switch that tch does not expose: whether CPU convolutions go through
//! oneDNN (MKL-DNN).
//!
//! oneDNN builds a primitive for every convolution call, which dominates the tiny convolutions of
//! the backbones here (SGCN's 4-channel asymmetric convolutions on N × N attention maps).
//! libtorch's native kernels compute the same convolutions without that set-up. Measured on 400
//! zara1 scenes, one training epoch, 1 thread: ET-SGCN 9.3 → 3.6 s, ET-Implicit 1.4 → 0.8 s,
//! ET-LB-EBM 0.49 → 0.34 s, ET-STGCNN unchanged (`cargo xtask bench epochs` reports both).
//! Results agree to float rounding, not bit for bit.
#![allow(unsafe_code)]

use std::ffi::c_void;

// libtorch 2.13's C++ API (`at::globalContext()`, `at::Context::setUserEnabledMkldnn(bool)`,
// `at::Context::userEnabledMkldnn() const`), by their Itanium-mangled names: the names encode the
// parameter types, so a libtorch without these exact functions fails to link rather than
// misbehaving. A member function takes `this` as its first argument.
unsafe extern "C" {
    #[link_name = "_ZN2at13globalContextEv"]
    fn global_context() -> *mut c_void;
    #[link_name = "_ZN2at7Context20setUserEnabledMkldnnEb"]
    fn set_user_enabled_mkldnn(context: *mut c_void, enabled: bool);
    #[link_name = "_ZNK2at7Context17userEnabledMkldnnEv"]
    fn user_enabled_mkldnn(context: *const c_void) -> bool;
}

/// Routes CPU convolutions through oneDNN (`true`, libtorch's default) or libtorch's native
/// kernels (`false`), for the whole process.
pub fn set_onednn(enabled: bool) {
    // SAFETY: `globalContext()` returns a reference to libtorch's process-wide context, valid for
    // the whole program; the setter only stores a flag in it.
    unsafe { set_user_enabled_mkldnn(global_context(), enabled) }
}

/// Whether CPU convolutions go through oneDNN.
pub fn onednn_enabled() -> bool {
    // SAFETY: as in `set_onednn`; the getter only reads the flag.
    unsafe { user_enabled_mkldnn(global_context()) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Kind, Tensor};

    #[test]
    fn the_switch_holds_and_both_kernels_agree() {
        let x = Tensor::randn([1, 4, 9, 9], (Kind::Float, tch::Device::Cpu));
        let w = Tensor::randn([4, 4, 3, 1], (Kind::Float, tch::Device::Cpu));
        let conv = || x.conv2d(&w, None::<Tensor>, [1, 1], [1, 0], [1, 1], 1);
        set_onednn(true);
        assert!(onednn_enabled());
        let with = conv();
        set_onednn(false);
        assert!(!onednn_enabled());
        let without = conv();
        set_onednn(true);
        let worst = (&with - &without).abs().max().double_value(&[]);
        assert!(worst < 1e-5, "kernels differ by {worst}");
    }
}
