//! A branch-free exponential for the log-sum-exp of the cell emission (`hmm::cells`), the
//! recursions' scaled emissions and the Gaussian transition's weights, whose arguments are
//! at most 0 (log-ratios to a maximum, negative squared distances): the C library's `exp`
//! is a scalar call, and a frame needs one per state. Cody and Waite's reduction x = k ln 2 + r, |r| <= ln 2 / 2
//! (fdlibm's split of ln 2), and exp(r) by its Taylor polynomial of degree 13, whose
//! truncation error is below r^14 / 14! < 5e-18: the result is within a few ulp of the exact
//! value (the rounding of the Horner sums), and 0 below x = -708 (where exp(x) is subnormal).

const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
const INV_LN2: f64 = std::f64::consts::LOG2_E;
/// 1.5 * 2^52: adding it rounds to an integer held in the low bits of the mantissa.
const ROUND: f64 = 6_755_399_441_055_744.0;
/// Below this the result would be subnormal: it is returned as 0.
pub const LOWEST: f64 = -708.0;

/// exp(x) for x <= 0 (NaN and x > 0 are the caller's to exclude); 0 for x < LOWEST.
#[inline(always)]
pub fn exp_nonpositive(x: f64) -> f64 {
    let keep = x >= LOWEST;
    let x = x.max(LOWEST);
    let kf = x * INV_LN2 + ROUND;
    let k = (kf.to_bits() as i64).wrapping_sub(ROUND.to_bits() as i64);
    let kf = kf - ROUND;
    let r = (x - kf * LN2_HI) - kf * LN2_LO;
    let mut p = 1.0 / 6_227_020_800.0;
    for c in [
        1.0 / 479_001_600.0,
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p * r + c;
    }
    let scale = f64::from_bits(((k + 1023) as u64) << 52);
    if keep {
        p * scale
    } else {
        0.0
    }
}

crate::simd::multiversion! {
    /// out_i = exp(x_i - shift) for x_i <= shift, vectorised: a frame's scaled emission in
    /// the recursions (`hmm::scaled`).
    pub fn exp_shifted(x: &[f64], shift: f64, out: &mut [f64]) => exp_shifted_kernel
}

#[inline(always)]
fn exp_shifted_kernel(x: &[f64], shift: f64, out: &mut [f64]) {
    for (o, &v) in out.iter_mut().zip(x) {
        *o = exp_nonpositive(v - shift);
    }
}

crate::simd::multiversion! {
    /// v_i = exp(scale * v_i) in place for scale * v_i <= 0, vectorised: a Gaussian
    /// transition's weights from its squared distances (`hmm::gaussian`).
    pub fn exp_scaled_in_place(v: &mut [f64], scale: f64) => exp_scaled_kernel
}

#[inline(always)]
fn exp_scaled_kernel(v: &mut [f64], scale: f64) {
    for o in v.iter_mut() {
        *o = exp_nonpositive(scale * *o);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulps(a: f64, b: f64) -> u64 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    /// Against the C library's `exp` over the whole range, densely near 0 and around the
    /// reduction's boundaries (odd multiples of ln 2 / 2).
    #[test]
    fn within_a_few_ulp_of_the_c_library() {
        let mut worst = 0;
        let mut check = |x: f64| {
            let d = ulps(exp_nonpositive(x), x.exp());
            worst = worst.max(d);
            assert!(d <= 3, "exp({x:e}): {} vs {}", exp_nonpositive(x), x.exp());
        };
        for i in 0..=400_000 {
            check(LOWEST * f64::from(i) / 400_000.0);
        }
        for i in 0..=100_000 {
            check(-1e-3 * f64::from(i) / 100_000.0);
        }
        for j in 1..=1021 {
            let b = -(f64::from(2 * j - 1)) * std::f64::consts::LN_2 / 2.0;
            for d in [-1e-12, 0.0, 1e-12] {
                check(b + d);
            }
        }
        assert!(worst <= 3);
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(-709.0), 0.0);
        assert_eq!(exp_nonpositive(f64::NEG_INFINITY), 0.0);
    }

    /// The vectorised loops give the scalar function's bits (the same operations in the
    /// same order, whatever the instruction set chosen), -inf included.
    #[test]
    fn loops_equal_the_scalar_function() {
        let mut x: Vec<f64> = (0..1003).map(|i| -0.37 * f64::from(i)).collect();
        x[7] = f64::NEG_INFINITY;
        let mut out = vec![0.0; x.len()];
        exp_shifted(&x, 2.5, &mut out);
        for (&o, &v) in out.iter().zip(&x) {
            assert_eq!(o.to_bits(), exp_nonpositive(v - 2.5).to_bits());
        }
        let mut v = x.clone();
        exp_scaled_in_place(&mut v, 1.7);
        for (&o, &v) in v.iter().zip(&x) {
            assert_eq!(o.to_bits(), exp_nonpositive(1.7 * v).to_bits());
        }
        assert_eq!(out[7], 0.0);
    }
}
