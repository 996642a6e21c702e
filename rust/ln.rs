//! A branch-free natural logarithm for positive normal numbers, so that loops over it
//! vectorise (the C library's `log` is a scalar call with special-case branches; at zero
//! it is several times slower still). The algorithm and constants are fdlibm's `e_log.c`
//! (Sun Microsystems, 1993), whose error is below 1 ulp: x = 2^k m with m in
//! [sqrt(2)/2, sqrt(2)), ln m = f - f^2/2 + s (f^2/2 + R(s^2)), s = f / (2 + f), f = m - 1.

// fdlibm's constants, by their bits (its source gives both the decimals and these).
const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
const LG1: f64 = f64::from_bits(0x3fe5_5555_5555_5593);
const LG2: f64 = f64::from_bits(0x3fd9_9999_9997_fa04);
const LG3: f64 = f64::from_bits(0x3fd2_4924_9422_9359);
const LG4: f64 = f64::from_bits(0x3fcc_71c5_1d8e_78af);
const LG5: f64 = f64::from_bits(0x3fc7_4664_96cb_03de);
const LG6: f64 = f64::from_bits(0x3fc3_9a09_d078_c69f);
const LG7: f64 = f64::from_bits(0x3fc2_f112_df3e_5244);

/// ln(x) for finite x >= f64::MIN_POSITIVE (no zero, subnormal, negative, inf or NaN: the
/// caller clamps). Within 1 ulp of the exact value.
#[inline(always)]
pub fn ln_normal(x: f64) -> f64 {
    let bits = x.to_bits();
    // Shift the exponent so that the mantissa lands in [sqrt(2)/2, sqrt(2)).
    let hx = ((bits >> 32) as u32).wrapping_add(0x3ff0_0000 - 0x3fe6_a09e);
    let k = (hx >> 20) as i32 - 0x3ff;
    let hm = (hx & 0x000f_ffff) + 0x3fe6_a09e;
    let m = f64::from_bits((u64::from(hm) << 32) | (bits & 0xffff_ffff));
    let f = m - 1.0;
    let hfsq = 0.5 * f * f;
    let s = f / (2.0 + f);
    let z = s * s;
    let w = z * z;
    let t1 = w * (LG2 + w * (LG4 + w * LG6));
    let t2 = z * (LG1 + w * (LG3 + w * (LG5 + w * LG7)));
    let dk = f64::from(k);
    s * (hfsq + t2 + t1) + dk * LN2_LO - hfsq + f + dk * LN2_HI
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulps(a: f64, b: f64) -> u64 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    /// Against the C library's `log` (correctly rounded in all but rare cases): fdlibm's
    /// bound of < 1 ulp allows at most 1 ulp between the two. A log-spaced sweep over the
    /// whole normal range, plus dense sweeps around 1 and the reduction's boundaries.
    #[test]
    fn within_one_ulp_of_the_c_library() {
        let check = |x: f64| {
            let d = ulps(ln_normal(x), x.ln());
            assert!(d <= 1, "ln({x:e}): {} vs {}", ln_normal(x), x.ln());
        };
        let (lo, hi) = (f64::MIN_POSITIVE.ln(), f64::MAX.ln());
        for i in 0..=200_000 {
            check(
                (lo + (hi - lo) * f64::from(i) / 200_000.0)
                    .exp()
                    .min(f64::MAX),
            );
        }
        for centre in [
            1.0,
            std::f64::consts::SQRT_2,
            std::f64::consts::FRAC_1_SQRT_2,
            0.5,
            2.0,
        ] {
            for i in -20_000..=20_000 {
                check(centre * (1.0 + f64::from(i) * 1e-9));
            }
        }
        for x in [
            f64::MIN_POSITIVE,
            1.0,
            2.0,
            0.5,
            1e-12,
            f64::MAX,
            f64::EPSILON,
        ] {
            check(x);
        }
        assert_eq!(ln_normal(1.0), 0.0);
    }
}
