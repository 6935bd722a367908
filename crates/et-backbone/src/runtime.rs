//! libtorch runtime choices that tch does not expose: whether CPU convolutions go through oneDNN
//! (MKL-DNN), and which code path MKL's matrix products take on a CPU that is not Intel's.
//!
//! oneDNN builds a primitive for every convolution call, which dominates the tiny convolutions of
//! the backbones here (SGCN's 4-channel asymmetric convolutions on N × N attention maps).
//! libtorch's native kernels compute the same convolutions without that set-up. Measured on 400
//! zara1 scenes, one training epoch, 1 thread: ET-SGCN 9.3 → 3.6 s, ET-Implicit 1.4 → 0.8 s,
//! ET-LB-EBM 0.49 → 0.34 s, ET-STGCNN unchanged (`cargo xtask bench epochs` reports both).
//! Results agree to float rounding, not bit for bit.
//!
//! MKL (inside libtorch's x86-64 build) asks `mkl_serv_intel_cpu_true()` before it picks a kernel
//! and, on any other vendor's CPU, takes its generic path whatever the CPU supports: on an AMD EPYC
//! with AVX-512, `mkl_blas_def_sgemm_kernel_0_zen` was 67 % of a Euclidean PECNet epoch. The
//! binaries answer that question themselves ([`mkl_intel_kernels_on_any_cpu!`]), so that MKL
//! dispatches by the CPU's features as it does on Intel's (`mkl_blas_avx512_sgemm_kernel_0` there):
//! one training epoch of the Euclidean PECNet on zara1 went from 7.54 and 7.00 s to 5.96 and 6.33 s
//! (docs/training.md). Results agree to float rounding, not bit for bit, with the generic path.
//!
//! glibc's malloc hands every block above its mmap threshold (at most 32 MiB) back to the kernel
//! when it is freed, so a tensor that size costs a fresh `mmap` and a page fault with zeroing per
//! 4 KiB page each time it is allocated again: ET-AgentFormer's attention logits over a batch of
//! 128 pedestrians are 33.5 MB, made and freed several times per step. [`keep_freed_memory`] keeps
//! freed memory in the process for the next tensors: one ET-AgentFormer training step (N = 128)
//! went from 1.51 and 1.58 s to 0.96 and 0.91 s on a loaded 2-core host (docs/training.md), with
//! bit-identical weights after a 2-epoch run.
#![allow(unsafe_code)]

use std::ffi::{c_int, c_void};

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

/// The environment variable that, set to `1`, gives MKL its own vendor check back (its generic
/// kernels on a CPU that is not Intel's), e.g. to compare results with PyTorch on the same host.
pub const MKL_VENDOR_DISPATCH_VAR: &str = "ET_MKL_VENDOR_DISPATCH";

/// Defines `mkl_serv_intel_cpu_true`, the question MKL asks before it picks its kernels, in the
/// binary that invokes it (once, at the crate root of a binary linked with libtorch). The
/// executable's definition takes the place of MKL's own for the whole process, because the dynamic
/// linker resolves libtorch's call to the executable first. See [`mkl_cpu_answer`].
#[macro_export]
macro_rules! mkl_intel_kernels_on_any_cpu {
    () => {
        /// MKL's vendor check, answered by [`et_backbone::runtime::mkl_cpu_answer`].
        // SAFETY: MKL declares this name as `int mkl_serv_intel_cpu_true(void)`, the signature
        // defined here; a second definition in the same binary fails to link.
        #[allow(unsafe_code)]
        #[unsafe(no_mangle)]
        pub extern "C" fn mkl_serv_intel_cpu_true() -> ::std::ffi::c_int {
            $crate::runtime::mkl_cpu_answer()
        }
    };
}

/// What [`mkl_intel_kernels_on_any_cpu!`] answers MKL: 1 ("an Intel CPU", so MKL dispatches by the
/// CPU's features), unless [`MKL_VENDOR_DISPATCH_VAR`] is `1`, when it answers what MKL itself
/// would (whether the CPU's vendor string is `GenuineIntel`).
pub fn mkl_cpu_answer() -> c_int {
    if std::env::var_os(MKL_VENDOR_DISPATCH_VAR).is_some_and(|v| v == "1") {
        c_int::from(is_genuine_intel())
    } else {
        1
    }
}

/// Whether the CPU's vendor string (CPUID leaf 0) is `GenuineIntel`.
pub fn is_genuine_intel() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        let leaf = std::arch::x86_64::__cpuid(0);
        [leaf.ebx, leaf.edx, leaf.ecx].iter().flat_map(|r| r.to_le_bytes()).eq(*b"GenuineIntel")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Whether MKL in this process takes its Intel code path (dispatch by the CPU's features): the
/// answer of whichever `mkl_serv_intel_cpu_true` the dynamic linker resolves — the binary's
/// (see [`mkl_intel_kernels_on_any_cpu!`]) or MKL's own. `None` where no MKL is loaded (a libtorch
/// built without it). Run records carry it, since the two paths round differently.
pub fn mkl_intel_kernels() -> Option<bool> {
    // SAFETY: `dlsym` with RTLD_DEFAULT only looks a name up; the name is NUL-terminated.
    let symbol = unsafe { libc::dlsym(libc::RTLD_DEFAULT, c"mkl_serv_intel_cpu_true".as_ptr()) };
    if symbol.is_null() {
        return None;
    }
    // SAFETY: both definitions (MKL's and the macro's) are `int (void)` C functions.
    let answer: extern "C" fn() -> c_int = unsafe { std::mem::transmute(symbol) };
    Some(answer() != 0)
}

/// The widest vector extension this x86-64 CPU has among those MKL's Intel path picks kernels
/// for (`"avx512"`, `"avx2"`, else `"sse"`); `None` on other architectures. Hosts with the same
/// model name can differ here (two "AMD EPYC" hosts of this project did: AVX-512 and AVX2 only),
/// and timings and rounding follow it, so run records carry it beside [`mkl_intel_kernels`].
pub fn vector_extensions() -> Option<&'static str> {
    #[cfg(target_arch = "x86_64")]
    {
        Some(if std::arch::is_x86_feature_detected!("avx512f") {
            "avx512"
        } else if std::arch::is_x86_feature_detected!("avx2") {
            "avx2"
        } else {
            "sse"
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    None
}

/// The environment variable that, set to `1`, leaves glibc's malloc at its defaults (freed large
/// blocks go back to the kernel) where [`keep_freed_memory`] would change them.
pub const MALLOC_DEFAULTS_VAR: &str = "ET_MALLOC_DEFAULTS";

/// Makes glibc's malloc keep the memory the process frees for its next allocations: no `mmap`
/// per large block (`M_MMAP_MAX` 0) and no trimming of the heap below 2 GiB of free space at its
/// top (`M_TRIM_THRESHOLD`). The process's resident memory then stays at its peak instead of
/// following its current use. For the whole process; the trainer calls it before it trains.
///
/// Returns whether the setting holds: `None` without glibc, `Some(false)` when
/// [`MALLOC_DEFAULTS_VAR`] is `1` or `GLIBC_TUNABLES` already sets a malloc tunable (the user's
/// choice stands) or glibc refused.
pub fn keep_freed_memory() -> Option<bool> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let defaults = std::env::var_os(MALLOC_DEFAULTS_VAR).is_some_and(|v| v == "1");
        let tuned = std::env::var("GLIBC_TUNABLES").is_ok_and(|t| t.contains("glibc.malloc."));
        if defaults || tuned {
            return Some(false);
        }
        // SAFETY: mallopt only sets malloc's parameters, under malloc's own lock.
        let set = |parameter, value| unsafe { libc::mallopt(parameter, value) } == 1;
        Some(set(libc::M_MMAP_MAX, 0) && set(libc::M_TRIM_THRESHOLD, c_int::MAX))
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Kind, Tensor};

    /// A 40 MiB tensor, above the largest mmap threshold glibc allows (32 MiB), comes from the
    /// heap. (Below 64 MiB: a test thread's arena maps larger blocks whatever the setting, the
    /// main thread's, where the trainer runs, does not.)
    #[test]
    fn large_tensors_are_not_mapped_afresh_once_freed_memory_is_kept() {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        {
            if std::env::var_os(MALLOC_DEFAULTS_VAR).is_some() || std::env::var_os("GLIBC_TUNABLES").is_some() {
                return;
            }
            assert_eq!(keep_freed_memory(), Some(true));
            // SAFETY: mallinfo2 only reads malloc's statistics.
            let mapped = || unsafe { libc::mallinfo2() }.hblkhd;
            let before = mapped();
            let tensor = Tensor::ones([10 << 20], (Kind::Float, tch::Device::Cpu));
            assert_eq!(mapped(), before, "the 40 MiB tensor was mapped on its own");
            drop(tensor);
        }
    }

    /// The CPU's own account (Linux's flags line) against the detection.
    #[test]
    fn the_vector_extensions_are_those_linux_reports() {
        let Ok(info) = std::fs::read_to_string("/proc/cpuinfo") else { return };
        let Some(flags) = info.lines().find(|l| l.starts_with("flags")) else { return };
        let has = |flag: &str| flags.split_whitespace().any(|f| f == flag);
        let expected = if has("avx512f") {
            "avx512"
        } else if has("avx2") {
            "avx2"
        } else {
            "sse"
        };
        assert_eq!(vector_extensions(), cfg!(target_arch = "x86_64").then_some(expected));
    }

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
