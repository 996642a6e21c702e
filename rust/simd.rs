//! faer's x86 matrix-product kernels return with the upper halves of the AVX registers
//! dirty (no `vzeroupper`). Until they are cleared, ordinary SSE code on that thread pays a
//! transition penalty on every instruction: measured here, scalar `ln` loops ran 14-30x
//! slower after one product. Every kernel that calls faer's products clears them after.

/// Clears the upper AVX state of the calling thread (a no-op without AVX).
pub fn clear_upper() {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: AVX support was just checked at run time.
            unsafe { zero_upper() }
        }
    }
}

/// Clears it on the calling thread and on every thread of rayon's global pool, where
/// faer's parallel products run.
pub fn clear_upper_everywhere() {
    clear_upper();
    rayon::broadcast(|_| clear_upper());
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn zero_upper() {
    std::arch::x86_64::_mm256_zeroupper();
}
