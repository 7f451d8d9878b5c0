//! Process-wide settings that the learner's update speed depends on, applied once by
//! [`crate::Trainer::new`] before libtorch starts its worker threads (which inherit them).
//!
//! - **Matrix-product precision** (`LearnerConfig::matmul_precision`), libtorch's global
//!   switch, set through a few lines of C++ (`cpp/matmul_precision.cpp`) because tch does not
//!   bind it. [`Bf16Units`] says at start-up which path that gives on this CPU: `medium` is
//!   bfloat16 only where the CPU has AMX-BF16 or AVX512-BF16; elsewhere oneDNN keeps float32
//!   (checked on an AVX2-only AMD EPYC: `medium` products equal `highest`'s to 3.6e-7).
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

/// The CPU's units for bfloat16 matrix products, which `matmul_precision = "medium"` uses
/// through oneDNN; read once with `cpuid` at start-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Bf16Units {
    /// Intel AMX tiles with bfloat16 (Sapphire Rapids and later): ~4x float32's products here.
    pub amx: bool,
    /// AVX-512 BF16 dot products (Cooper Lake, Zen 4 and later): ~2x float32 at best.
    pub avx512: bool,
}

impl Bf16Units {
    /// This CPU's.
    #[cfg(target_arch = "x86_64")]
    pub fn detect() -> Self {
        use std::arch::x86_64::__cpuid_count;
        // Above the maximum leaf (subleaf) a CPU answers with other data, not zeros: check
        // leaf 0's maximum leaf and leaf 7's maximum subleaf before reading them.
        let (max_leaf, leaf7, leaf7_1) = (
            __cpuid_count(0, 0).eax,
            __cpuid_count(7, 0),
            __cpuid_count(7, 1),
        );
        if max_leaf < 7 {
            return Self {
                amx: false,
                avx512: false,
            };
        }
        Self {
            // CPUID.(EAX=7,ECX=0):EDX[22] AMX-BF16; CPUID.(EAX=7,ECX=1):EAX[5] AVX512_BF16.
            amx: leaf7.edx & (1 << 22) != 0,
            avx512: leaf7.eax >= 1 && leaf7_1.eax & (1 << 5) != 0,
        }
    }

    #[cfg(not(target_arch = "x86_64"))]
    pub fn detect() -> Self {
        Self {
            amx: false,
            avx512: false,
        }
    }

    /// Which path the learner's matrix products take on this CPU at `precision`, for the log:
    /// what runs in which precision, and a warning when `medium` cannot help.
    pub fn describe(self, precision: MatmulPrecision) -> (tracing::Level, String) {
        let rest = "weights, gradients, Adam moments and activations stay float32";
        match precision {
            MatmulPrecision::Highest | MatmulPrecision::High => (
                tracing::Level::INFO,
                format!(
                    "CPU matrix products in float32 (matmul_precision = {}); bfloat16 units: {}",
                    precision.name(),
                    self.name()
                ),
            ),
            MatmulPrecision::Medium if self.amx || self.avx512 => (
                tracing::Level::INFO,
                format!(
                    "CPU matrix products in bfloat16 on {} with float32 accumulation (matmul_precision = medium); {rest}",
                    self.name()
                ),
            ),
            MatmulPrecision::MediumEmulated => (
                tracing::Level::INFO,
                format!(
                    "CPU matrix products emulate bfloat16: inputs rounded to bfloat16, multiplied and summed in float32 (matmul_precision = medium-emulated, slower than highest); bfloat16 units: {}",
                    self.name()
                ),
            ),
            MatmulPrecision::Medium => (
                tracing::Level::WARN,
                "matmul_precision = medium asks for bfloat16 matrix products, but this CPU has neither AMX-BF16 nor AVX512-BF16: oneDNN keeps them in float32 (no speed-up); use highest".to_owned(),
            ),
        }
    }

    fn name(self) -> &'static str {
        match (self.amx, self.avx512) {
            (true, true) => "AMX-BF16 and AVX512-BF16",
            (true, false) => "AMX-BF16",
            (false, true) => "AVX512-BF16",
            (false, false) => "none",
        }
    }
}

/// libtorch did not take the configured matrix-product precision (the C++ side threw).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("libtorch refused matmul precision {precision:?}")]
pub struct MatmulPrecisionError {
    /// The configured precision as the user spells it ([`MatmulPrecision::name`]).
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
    let mode = std::ffi::CString::new(precision.libtorch_name()).expect("no NUL in the names");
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
    use super::*;

    /// The log names the path for every combination, and warns exactly when `medium` meets a
    /// CPU without bfloat16 units.
    #[test]
    fn describes_the_path_of_every_precision() {
        let none = Bf16Units {
            amx: false,
            avx512: false,
        };
        let amx = Bf16Units {
            amx: true,
            avx512: true,
        };
        let (level, text) = amx.describe(MatmulPrecision::Medium);
        assert_eq!(level, tracing::Level::INFO);
        assert!(text.contains("bfloat16 on AMX-BF16"), "{text}");
        let (level, text) = none.describe(MatmulPrecision::Medium);
        assert_eq!(level, tracing::Level::WARN);
        assert!(text.contains("float32"), "{text}");
        for units in [none, amx] {
            let (level, text) = units.describe(MatmulPrecision::Highest);
            assert_eq!(level, tracing::Level::INFO);
            assert!(text.contains("in float32"), "{text}");
            let (level, text) = units.describe(MatmulPrecision::MediumEmulated);
            assert_eq!(level, tracing::Level::INFO);
            assert!(text.contains("emulate bfloat16"), "{text}");
        }
    }

    /// `cpuid` agrees with the kernel's reading of the same bits.
    #[cfg(target_os = "linux")]
    #[test]
    fn detection_agrees_with_proc_cpuinfo() {
        let Ok(info) = std::fs::read_to_string("/proc/cpuinfo") else {
            return;
        };
        let Some(flags) = info.lines().find(|l| l.starts_with("flags")) else {
            return;
        };
        let has = |f: &str| flags.split_whitespace().any(|w| w == f);
        let units = Bf16Units::detect();
        assert_eq!(units.amx, has("amx_bf16"), "{flags}");
        assert_eq!(units.avx512, has("avx512_bf16"), "{flags}");
    }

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
