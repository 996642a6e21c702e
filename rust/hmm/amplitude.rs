//! The emission of one state (`hmm::cells` mixes them over cells): the Gaussian likelihood
//! of y_t = a d_k + e, e ~ N(0, v I), with the amplitude a (the target's size times its
//! contrast, in units of area: d_k is the response of state k per unit of its area) drawn
//! from N(a0, s^2) in every frame, a0 and s estimated from the sequence (empirical Bayes):
//! with x = u_k . y_t, u_k = d_k / |d_k|, n_k = |d_k|,
//!
//! ```text
//! log p(y_t | k) = x^2 / (2 v) - (x - a0 n_k)^2 / (2 (v + s^2 n_k^2))
//!                  - log(v + s^2 n_k^2) / 2 + const(y_t).
//! ```
//!
//! Profiling a >= 0 instead (the likelihood emission of `track_hmm`) treats every frame's
//! amplitude as unknown and lets a state explain a frame with any amplitude; the prior
//! keeps a state from explaining, with a far larger or smaller target, a frame that the
//! true state explains with the sequence's own.

use crate::error::{ensure_positive, Error, Result};

/// The least amplitude spread, relative to a0: a deconvolved spread of 0 (every frame's
/// amplitude scatter explained by the noise) would pin each frame's amplitude at a0.
pub const MIN_RELATIVE_SPREAD: f64 = 0.05;

/// 1.4826 MAD is the standard deviation of a normal sample.
const MAD_TO_SD: f64 = 1.482_602_218_505_602;

/// The amplitude prior N(a0, s^2) with the emission's variance v, as per-child constants.
#[derive(Debug, Clone, PartialEq)]
pub struct AmplitudePrior {
    pub a0: f64,
    pub spread: f64,
    pub variance: f64,
    pub scales: Vec<f64>,
    /// Per child: a0 n_k, 1 / (2 (v + s^2 n_k^2)) and -log(v + s^2 n_k^2) / 2 (one vector
    /// each, so that the frame's loop vectorises).
    centre: Vec<f64>,
    inv_two_var: Vec<f64>,
    log_norm: Vec<f64>,
}

impl AmplitudePrior {
    /// `scales` (M,): n_k = |d_k| / area_k of each child; `a0 > 0`, `spread > 0`.
    pub fn new(scales: &[f64], a0: f64, spread: f64, variance: f64) -> Result<Self> {
        ensure_positive("variance", variance, "variance")?;
        ensure_positive("amplitude", a0, "number")?;
        ensure_positive("amplitude_spread", spread, "number")?;
        check_scales(scales)?;
        let var: Vec<f64> = scales
            .iter()
            .map(|&n| variance + spread * spread * n * n)
            .collect();
        Ok(AmplitudePrior {
            a0,
            spread,
            variance,
            scales: scales.to_vec(),
            centre: scales.iter().map(|&n| a0 * n).collect(),
            inv_two_var: var.iter().map(|&v| 0.5 / v).collect(),
            log_norm: var.iter().map(|&v| -0.5 * v.ln()).collect(),
        })
    }

    pub fn n_states(&self) -> usize {
        self.centre.len()
    }

    /// Log-emissions of one frame, written over its projections x_k = u_k . y_t (module
    /// docs).
    pub fn log_emission(&self, x: &mut [f64]) {
        amplitude_log_emission(
            x,
            0.5 / self.variance,
            &self.centre,
            &self.inv_two_var,
            &self.log_norm,
        );
    }
}

crate::simd::multiversion! {
    /// [`AmplitudePrior::log_emission`]'s loop.
    fn amplitude_log_emission(x: &mut [f64], inv: f64, centre: &[f64], inv_two_var: &[f64], log_norm: &[f64]) => amplitude_kernel
}

#[inline(always)]
fn amplitude_kernel(
    x: &mut [f64],
    inv: f64,
    centre: &[f64],
    inv_two_var: &[f64],
    log_norm: &[f64],
) {
    for (((x, &c), &w), &l) in x.iter_mut().zip(centre).zip(inv_two_var).zip(log_norm) {
        let r = *x - c;
        *x = *x * *x * inv - r * r * w + l;
    }
}

pub(crate) fn check_scales(scales: &[f64]) -> Result<()> {
    if scales.iter().any(|&n| !(n.is_finite() && n > 0.0)) {
        return Err(Error::arg(
            "scales",
            "expected positive finite responses per unit area, one per state",
        ));
    }
    Ok(())
}

/// The empirical-Bayes amplitude prior of a sequence from each frame's best child k_t (the
/// largest projection) and its amplitude a_t = (x_t)_+ / n_{k_t}: a0 the median of the a_t,
/// s^2 their variance (1.4826 MAD, robust to the frames whose best child is wrong) less the
/// part the noise explains, mean_t v / n_{k_t}^2, and at least (MIN_RELATIVE_SPREAD a0)^2.
/// None when no frame has a positive projection (nothing to estimate an amplitude from).
pub fn amplitude_prior(best: &[(usize, f64)], scales: &[f64], variance: f64) -> Option<(f64, f64)> {
    let mut a: Vec<f64> = best.iter().map(|&(k, x)| x.max(0.0) / scales[k]).collect();
    let a0 = median(&mut a);
    // NaN cannot arise (finite projections and positive scales); a0 = 0 leaves nothing.
    if a0 <= 0.0 {
        return None;
    }
    let mut dev: Vec<f64> = a.iter().map(|v| (v - a0).abs()).collect();
    let sd = MAD_TO_SD * median(&mut dev);
    let noise: f64 = best
        .iter()
        .map(|&(k, _)| variance / (scales[k] * scales[k]))
        .sum::<f64>()
        / best.len() as f64;
    let floor = MIN_RELATIVE_SPREAD * a0;
    Some((a0, (sd * sd - noise).max(floor * floor).sqrt()))
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The states' log-emission of a frame from its projections: the amplitude prior's, or the
/// profiled one, at variance v, times the composite-likelihood weight (1 without mismatch;
/// docs/likelihood.md). Shared by the offline tables and the online frames.
#[derive(Debug, Clone, PartialEq)]
pub struct StateEmission {
    pub variance: f64,
    pub amplitude: Option<AmplitudePrior>,
    pub weight: f64,
}

impl StateEmission {
    pub fn new(variance: f64, amplitude: Option<AmplitudePrior>, weight: f64) -> Result<Self> {
        ensure_positive("variance", variance, "variance")?;
        if !(weight > 0.0 && weight <= 1.0) {
            return Err(Error::arg(
                "weight",
                format!("expected a weight in (0, 1], got {weight}"),
            ));
        }
        Ok(StateEmission {
            variance,
            amplitude,
            weight,
        })
    }

    /// Written over the projections x_k = u_k . y_t.
    pub fn log_emission(&self, x: &mut [f64]) {
        match &self.amplitude {
            Some(p) => p.log_emission(x),
            None => {
                let inv = 0.5 / self.variance;
                for v in x.iter_mut() {
                    *v = crate::hmm::emission::profiled(*v, inv);
                }
            }
        }
        if self.weight != 1.0 {
            for v in x.iter_mut() {
                *v *= self.weight;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The closed form against a numerical integral over the amplitude.
    #[test]
    fn amplitude_prior_is_the_marginal_likelihood() {
        let (a0, s, v, n) = (0.8f64, 0.3, 0.05, 2.0);
        let p = AmplitudePrior::new(&[n], a0, s, v).unwrap();
        let marginal = |x: f64| {
            // The likelihood of the projection x = a n + e, e ~ N(0, v), integrated over a.
            let steps = 20_000;
            let (lo, hi) = (a0 - 12.0 * s, a0 + 12.0 * s);
            let h = (hi - lo) / steps as f64;
            (0..=steps)
                .map(|i| {
                    let a = lo + i as f64 * h;
                    let wt = if i == 0 || i == steps { 0.5 } else { 1.0 };
                    wt * (-(x - a * n).powi(2) / (2.0 * v)).exp()
                        * (-(a - a0).powi(2) / (2.0 * s * s)).exp()
                })
                .sum::<f64>()
                * h
        };
        let xs = [-0.5, 0.3, 1.6, 2.5];
        let got: Vec<f64> = xs
            .iter()
            .map(|&x| {
                let mut out = [x];
                p.log_emission(&mut out);
                out[0] - x * x / (2.0 * v)
            })
            .collect();
        // Up to a constant (the normalisers and the x^2 / (2 v) the docs add back).
        let want: Vec<f64> = xs.iter().map(|&x| marginal(x).ln()).collect();
        for i in 1..xs.len() {
            let d = (got[i] - got[0]) - (want[i] - want[0]);
            assert!(d.abs() < 1e-9, "{d}");
        }
    }

    #[test]
    fn empirical_bayes_prior() {
        let scales = [2.0, 4.0];
        let best = [(0, 2.0), (1, 4.4), (0, 1.8), (1, 4.0), (0, 2.2)];
        let (a0, s) = amplitude_prior(&best, &scales, 1e-6).unwrap();
        assert!((a0 - 1.0).abs() < 1e-15);
        // MAD of (0, 0.1, 0.1, 0, 0.1) is 0.1.
        assert!((s - (0.01f64 * MAD_TO_SD * MAD_TO_SD - 1e-6 * 0.175).sqrt()).abs() < 1e-12);
        assert_eq!(amplitude_prior(&[(0, -1.0)], &scales, 1.0), None);
        let (_, s) = amplitude_prior(&[(0, 2.0)], &scales, 1.0).unwrap();
        assert!((s - MIN_RELATIVE_SPREAD).abs() < 1e-15);
    }

    #[test]
    fn bad_priors_are_refused() {
        assert!(AmplitudePrior::new(&[1.0], 0.0, 1.0, 1.0).is_err());
        assert!(AmplitudePrior::new(&[-1.0], 1.0, 1.0, 1.0).is_err());
    }
}
