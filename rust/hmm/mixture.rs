//! The multi-target tracker's likelihood of a frame under the scale mixture of the model
//! mismatch's ratio (`JointLikelihood.log_lik` in `track/multi_model.py`, derived in
//! docs/multi-target.md, "Likelihood, noise and mismatch"), evaluated with the package's
//! branch-free `exp` and `ln` (a few ulp from the C library's), one grid point across all
//! values at a time so that the loops vectorise.

use crate::error::{ensure_positive, Error, Result};
use crate::exp::exp_nonpositive;
use crate::ln::ln_normal;

/// The frame's likelihood under the scale mixture of the mismatch ratio rho^2 over a grid:
/// log (1/G) sum_g w_g (-|r|^2 / (2 v_g) - (n/2) log(v_g / sigma^2)),
/// v_g = sigma^2 + rho_g^2 |s|^2 / n, w_g = v_g / (sigma^2 + rho_g^2 |s|^2 / n_m).
pub struct Mixture {
    sigma2: f64,
    rho2: Vec<f64>,
    n: f64,
    dof: f64,
    ln_g: f64,
    mean_rho2: f64,
}

impl Mixture {
    pub fn new(sigma2: f64, rho2: &[f64], n_meas: usize, dof: f64) -> Result<Self> {
        ensure_positive("sigma2", sigma2, "variance")?;
        if rho2.is_empty() || rho2.iter().any(|r| !(r.is_finite() && *r >= 0.0)) {
            return Err(Error::arg(
                "rho2",
                format!("expected at least one finite ratio >= 0, got {rho2:?}"),
            ));
        }
        ensure_positive("dof", dof, "number of channels")?;
        Ok(Mixture {
            sigma2,
            rho2: rho2.to_vec(),
            n: n_meas as f64,
            dof,
            ln_g: (rho2.len() as f64).ln(),
            mean_rho2: rho2.iter().sum::<f64>() / rho2.len() as f64,
        })
    }

    /// The variance v / w of one more target's amplitude estimate on its unit direction in a
    /// frame of fitted signal energy `signal2`: the Gaussian likelihood's variance at the
    /// grid's mean ratio over the composite weight (the tempered likelihood's curvature is
    /// w / v). As `JointLikelihood.amplitude_variance`.
    pub fn amplitude_variance(&self, signal2: f64) -> f64 {
        self.sigma2 + self.mean_rho2 / self.dof * signal2
    }

    /// `out[i]`: the mixture's log-likelihood of residual energy `resid2[i]` with signal
    /// energy `signal2[i]`, grid point by grid point over all i (so that the loops
    /// vectorise), then log-sum-exp'd.
    pub fn log_lik(&self, resid2: &[f64], signal2: &[f64], out: &mut [f64]) {
        if resid2.is_empty() {
            return; // a scan's frame where no state gains: nothing to score
        }
        let mut terms = vec![0.0; self.rho2.len() * resid2.len()];
        mixture_kernel(self, resid2, signal2, out, &mut terms);
    }
}

crate::simd::multiversion! {
    fn mixture_kernel(
        mix: &Mixture,
        resid2: &[f64],
        signal2: &[f64],
        out: &mut [f64],
        terms: &mut [f64],
    ) => mixture_terms
}

#[inline(always)]
fn mixture_terms(
    mix: &Mixture,
    resid2: &[f64],
    signal2: &[f64],
    out: &mut [f64],
    terms: &mut [f64],
) {
    let len = resid2.len();
    let (sigma2, n, ratio) = (mix.sigma2, mix.n, mix.n / mix.dof);
    out.fill(f64::NEG_INFINITY);
    for (x, &r) in terms.chunks_mut(len).zip(&mix.rho2) {
        for (((x, o), &a), &b) in x.iter_mut().zip(out.iter_mut()).zip(resid2).zip(signal2) {
            let mu = r * b / n;
            let v = sigma2 + mu;
            let w = v / (sigma2 + mu * ratio);
            *x = w * (-a / (2.0 * v) - 0.5 * n * ln_normal(v / sigma2));
            *o = o.max(*x);
        }
    }
    let mut sum = vec![0.0; len];
    for x in terms.chunks(len) {
        for ((s, &x), &o) in sum.iter_mut().zip(x).zip(out.iter()) {
            *s += exp_nonpositive(x - o);
        }
    }
    for (o, &s) in out.iter_mut().zip(&sum) {
        *o += ln_normal(s) - mix.ln_g;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The grid's mixture by its definition (libm's exp and ln, the mean taken directly).
    #[test]
    fn mixture_is_the_mean_of_the_grids_likelihoods() {
        let (sigma2, rho2, n, dof) = (0.3, [0.0, 0.02, 0.5, 3.0], 40, 7.5);
        let mix = Mixture::new(sigma2, &rho2, n, dof).unwrap();
        for (resid2, signal2) in [(12.0, 0.0), (30.0, 400.0), (1e3, 1e4), (0.0, 5.0)] {
            let mean: f64 = rho2
                .iter()
                .map(|&r| {
                    let mu = r * signal2 / n as f64;
                    let v = sigma2 + mu;
                    let w = v / (sigma2 + mu * n as f64 / dof);
                    (w * (-resid2 / (2.0 * v) - 0.5 * n as f64 * (v / sigma2).ln())).exp()
                })
                .sum::<f64>()
                / rho2.len() as f64;
            let mut got = [0.0];
            mix.log_lik(&[resid2], &[signal2], &mut got);
            let got = got[0];
            assert!((got - mean.ln()).abs() < 1e-12 * mean.ln().abs().max(1.0));
        }
    }

    #[test]
    fn refuses_bad_grids() {
        assert!(Mixture::new(0.0, &[0.0], 4, 4.0).is_err());
        assert!(Mixture::new(1.0, &[], 4, 4.0).is_err());
        assert!(Mixture::new(1.0, &[-0.1], 4, 4.0).is_err());
        assert!(Mixture::new(1.0, &[0.1], 4, 0.0).is_err());
    }
}
