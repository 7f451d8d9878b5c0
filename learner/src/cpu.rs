//! Process-wide settings that the learner's update speed depends on, applied once by
//! [`crate::Trainer::new`] before libtorch starts its worker threads (which inherit them).
//!
//! - **Matrix-product precision** (`LearnerConfig::matmul_precision`), libtorch's global
//!   switch, set through a few lines of C++ (`cpp/matmul_precision.cpp`) because tch does not
//!   bind it.
//! - **Denormal floats** are flushed to zero (`LearnerConfig::flush_denormals`). Adam's second
//!   moment of a weight that stops receiving gradient (a dead ReLU unit) decays by 0.999 per
//!   update and becomes subnormal after some 10^5 updates; x86 handles subnormals in microcode,
//!   and `sqrt` on them measured 60x slower here (1.2 ms instead of 19 us for the critics'
//!   146k parameters). Such values are below 1.2e-38, far under Adam's eps of 1e-8, so flushing
//!   them does not change any step. The same switch as PyTorch's `torch.set_flush_denormal`.
//! - **The allocator** is mimalloc, for libtorch's C++ too (below). Every tensor op allocates
//!   its output; glibc's malloc mapped and unmapped blocks above its 128 KiB threshold (a batch
//!   of 256 x 512 activations) every time (113k page faults in a 2000-update benchmark run
//!   instead of 20k) and spent ~13 % of a bfloat16 update consolidating free lists (perf).

use crate::config::MatmulPrecision;

/// libtorch did not take the configured matrix-product precision (the C++ side threw).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("libtorch refused matmul precision {precision:?}")]
pub struct MatmulPrecisionError {
    pub precision: &'static str,
}

/// mimalloc for Rust's allocations; its `override` feature also replaces `malloc`/`free` for
/// the C++ in libtorch, which allocates every tensor op's output and, in oneDNN's bfloat16
/// products, scratch buffers: ~15 % faster SAC updates than glibc's allocator with
/// `matmul_precision = "medium"` (212-225 against 238-256 per second), the same in `highest`.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Applies the settings to libtorch and the calling thread.
pub fn tune(flush_denormals: bool, precision: MatmulPrecision) -> Result<(), MatmulPrecisionError> {
    if flush_denormals {
        flush_denormals_to_zero();
    }
    set_matmul_precision(precision)
}

unsafe extern "C" {
    fn mpcnav_set_float32_matmul_precision(mode: *const std::ffi::c_char) -> std::ffi::c_int;
}

fn set_matmul_precision(precision: MatmulPrecision) -> Result<(), MatmulPrecisionError> {
    let mode = std::ffi::CString::new(precision.name()).expect("no NUL in the names");
    // SAFETY: a NUL-terminated string that outlives the call; the C++ side catches exceptions.
    let rc = unsafe { mpcnav_set_float32_matmul_precision(mode.as_ptr()) };
    if rc != 0 {
        return Err(MatmulPrecisionError {
            precision: precision.name(),
        });
    }
    Ok(())
}

#[cfg(target_arch = "x86_64")]
fn flush_denormals_to_zero() {
    // MXCSR bit 15: flush-to-zero (results), bit 6: denormals-are-zero (inputs).
    #[allow(deprecated)] // the intrinsics are the documented way; inline asm is the alternative
    // SAFETY: only changes how this thread's SSE/AVX unit rounds subnormal floats.
    unsafe {
        use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
        _mm_setcsr(_mm_getcsr() | (1 << 15) | (1 << 6));
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn flush_denormals_to_zero() {
    tracing::debug!("flush_denormals is implemented for x86_64 only; left as is");
}

#[cfg(test)]
mod tests {
    /// After flushing, a product that would be subnormal is exactly zero on this thread.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn flushes_subnormal_results_to_zero() {
        let tiny = 1e-30f32;
        // A fresh thread, so the setting does not leak into other tests of this binary.
        std::thread::spawn(move || {
            let before = std::hint::black_box(tiny) * 1e-10;
            assert!(
                before.is_subnormal(),
                "{before:e} should be subnormal by default"
            );
            super::flush_denormals_to_zero();
            let after = std::hint::black_box(tiny) * 1e-10;
            assert_eq!(after, 0.0);
        })
        .join()
        .unwrap();
    }
}
