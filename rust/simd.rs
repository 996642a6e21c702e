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

/// Clears it on the calling thread and, when called on a rayon pool (the package's, inside
/// [`crate::threads::run`], where faer's parallel products run), on every thread of it.
pub fn clear_upper_everywhere() {
    clear_upper();
    if rayon::current_thread_index().is_some() {
        rayon::broadcast(|_| clear_upper());
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn zero_upper() {
    std::arch::x86_64::_mm256_zeroupper();
}

/// Defines `fn $name(args)` that runs `$kernel(args)` compiled for the widest vector
/// instructions the CPU has (AVX-512F, else AVX2, else the baseline the wheel was built
/// for), chosen at run time. `$kernel` must be `#[inline(always)]` so that each copy is
/// compiled, and vectorised, with its own target features. Rust does not contract a * b + c
/// into FMA on its own, so every copy gives the same bits.
macro_rules! multiversion {
    ($(#[$doc:meta])* $vis:vis fn $name:ident $(<$g:ident: $bound:path>)? ($($arg:ident: $ty:ty),* $(,)?) => $kernel:ident) => {
        $(#[$doc])*
        $vis fn $name $(<$g: $bound>)? ($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                unsafe fn wide $(<$g: $bound>)? ($($arg: $ty),*) {
                    $kernel $(::<$g>)? ($($arg),*)
                }
                #[target_feature(enable = "avx2")]
                unsafe fn mid $(<$g: $bound>)? ($($arg: $ty),*) {
                    $kernel $(::<$g>)? ($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: AVX-512F support was just checked at run time.
                    return unsafe { wide $(::<$g>)? ($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: AVX2 support was just checked at run time.
                    return unsafe { mid $(::<$g>)? ($($arg),*) };
                }
            }
            $kernel $(::<$g>)? ($($arg),*)
        }
    };
}
pub(crate) use multiversion;
