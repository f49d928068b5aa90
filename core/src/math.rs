//! Scalar functions whose best implementation depends on the build.

/// √x (NaN for x < 0), correctly rounded either way.
///
/// With the `std` feature (the host) this is the compiler's own square root, which follows
/// the target's instruction set. Without it, `libm::sqrt`: on x86-64 that is inline
/// assembly in the legacy SSE encoding, and in a build for a CPU with AVX
/// (`-C target-cpu=native`, say) every call then pays an SSE/AVX state transition, which
/// made a control step 1.8 times slower on the CI machine.
#[inline]
pub fn sqrt(x: f64) -> f64 {
    #[cfg(feature = "std")]
    {
        x.sqrt()
    }
    #[cfg(not(feature = "std"))]
    {
        libm::sqrt(x)
    }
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
