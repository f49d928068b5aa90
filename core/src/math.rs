//! Scalar functions whose best implementation depends on the target.

/// √x (NaN for x < 0), correctly rounded.
///
/// On x86-64 this is the SSE2 square-root intrinsic, which the compiler encodes for the
/// instruction set of the build. `libm::sqrt` there is inline assembly in the legacy SSE
/// encoding: in a build for a CPU with AVX (`-C target-cpu=native`, say) every call paid
/// an SSE/AVX state transition, which made a control step 1.8 times slower on the CI
/// machine. Elsewhere (the Cortex-M4F) it is `libm::sqrt`.
#[cfg(target_arch = "x86_64")]
#[inline]
#[allow(unsafe_code)]
pub fn sqrt(x: f64) -> f64 {
    use core::arch::x86_64::{_mm_cvtsd_f64, _mm_set_sd, _mm_sqrt_pd};
    // SAFETY: these intrinsics only require SSE2, which every x86-64 target has (it is
    // part of the architecture's baseline, so the feature is enabled at compile time),
    // and they work on registers alone: no memory is read or written.
    unsafe { _mm_cvtsd_f64(_mm_sqrt_pd(_mm_set_sd(x))) }
}

/// √x (NaN for x < 0), correctly rounded.
#[cfg(not(target_arch = "x86_64"))]
#[inline]
pub fn sqrt(x: f64) -> f64 {
    libm::sqrt(x)
}

#[cfg(test)]
mod tests {
    /// Both square roots are correctly rounded, so the host's and the MCU's agree to the bit.
    #[test]
    fn sqrt_is_libm_sqrt_to_the_bit() {
        let mut x = 1e-310_f64; // subnormal
        while x < 1e300 {
            for v in [x, x * 1.37, x * 2.0_f64.sqrt()] {
                assert_eq!(super::sqrt(v).to_bits(), libm::sqrt(v).to_bits(), "{v:e}");
            }
            x *= 3.1;
        }
        assert_eq!(super::sqrt(0.0).to_bits(), 0.0f64.to_bits());
        assert_eq!(super::sqrt(-0.0).to_bits(), (-0.0f64).to_bits());
        assert_eq!(super::sqrt(f64::INFINITY), f64::INFINITY);
        assert!(super::sqrt(-1.0).is_nan());
    }
}
