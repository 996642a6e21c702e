//! `et.track`'s emission on a two-level state space (docs/likelihood.md, "Cells and the
//! amplitude prior"): the target's motion is a chain over the cells of a coarse mesh, and
//! within a cell it is in one of the cell's children (the elements of the mesh refined
//! once, 4k .. 4k + 3 for cell k) with probability proportional to the child's area. The
//! emission of cell c is then the mixture over its children,
//!
//! ```text
//! p(y_t | c) = sum_{k in c} w_k p(y_t | k),   w_k = area_k / area_c,
//! ```
//!
//! and the posterior of child k in frame t is gamma_t(c) w_k p(y_t | k) / p(y_t | c): the
//! resolution of the fine dictionary at the cost of a chain over the coarse cells.
//!
//! A child's emission is the Gaussian likelihood of y_t = a d_k + e, e ~ N(0, v I), with the
//! amplitude a (the target's size times its contrast, in units of area: d_k is the response
//! of child k per unit of its area) drawn from N(a0, s^2) in every frame, a0 and s estimated
//! from the sequence (empirical Bayes): with x = u_k . y_t, u_k = d_k / |d_k|, n_k = |d_k|,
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

use crate::error::{ensure_finite, Error, Result};
use crate::exp::exp_nonpositive;
use crate::hmm::emission::{check_variance, check_variances, variances};
use crate::ln::ln_normal;
use rayon::prelude::*;

/// The least amplitude spread, relative to a0: a deconvolved spread of 0 (every frame's
/// amplitude scatter explained by the noise) would pin each frame's amplitude at a0.
pub const MIN_RELATIVE_SPREAD: f64 = 0.05;

/// 1.4826 MAD is the standard deviation of a normal sample.
const MAD_TO_SD: f64 = 1.482_602_218_505_602;

/// Below this many frames the emission is computed on the calling thread.
const PARALLEL_FRAMES: usize = 128;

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
        check_variance("variance", variance)?;
        for (arg, v) in [("amplitude", a0), ("amplitude_spread", spread)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::arg(
                    arg,
                    format!("expected a positive finite number, got {v}"),
                ));
            }
        }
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

fn check_scales(scales: &[f64]) -> Result<()> {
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

/// Children grouped into cells of `size` consecutive states, each with its log-weight
/// log(area_k / area_c) (the weights of a cell sum to 1). `size` 1 is the one-level model.
#[derive(Debug, Clone, PartialEq)]
pub struct Cells {
    pub size: usize,
    pub log_weights: Vec<f64>,
}

impl Cells {
    pub fn new(size: usize, log_weights: Vec<f64>) -> Result<Self> {
        let m = log_weights.len();
        if size == 0 || m == 0 || m % size != 0 {
            return Err(Error::arg(
                "cell_size",
                format!("expected a positive divisor of the {m} states, got {size}"),
            ));
        }
        ensure_finite("log_weights", &log_weights)?;
        for (c, w) in log_weights.chunks_exact(size).enumerate() {
            let total: f64 = w.iter().map(|v| v.exp()).sum();
            if (total - 1.0).abs() > 1e-9 {
                return Err(Error::arg(
                    "log_weights",
                    format!("the weights of cell {c} sum to {total}, expected 1"),
                ));
            }
        }
        Ok(Cells { size, log_weights })
    }

    pub fn n_states(&self) -> usize {
        self.log_weights.len()
    }

    pub fn n_cells(&self) -> usize {
        self.log_weights.len() / self.size
    }

    /// One frame: the cells' log-emissions `lc` from the children's log-emissions in
    /// `row`, which then holds each child's share of its cell's emission (its posterior
    /// within the cell).
    pub fn aggregate(&self, row: &mut [f64], lc: &mut [f64]) {
        match self.size {
            1 => {
                lc.copy_from_slice(row);
                row.fill(1.0);
            }
            4 => aggregate4(row, &self.log_weights, lc),
            s => {
                for ((l, w), out) in row
                    .chunks_exact_mut(s)
                    .zip(self.log_weights.chunks_exact(s))
                    .zip(lc.iter_mut())
                {
                    *out = mixture(l, w);
                }
            }
        }
    }

    /// A distribution over the cells `g` as one over the children: g_c times the child's
    /// share in its cell.
    pub fn expand(&self, g: &[f64], within: &[f64], out: &mut [f64]) {
        for ((o, w), &gc) in out
            .chunks_exact_mut(self.size)
            .zip(within.chunks_exact(self.size))
            .zip(g)
        {
            for (oi, &wi) in o.iter_mut().zip(w) {
                *oi = gc * wi;
            }
        }
    }
}

/// log sum_k exp(l_k + w_k), and the shares exp(l_k + w_k) / sum written over `l`.
#[inline(always)]
fn mixture(l: &mut [f64], w: &[f64]) -> f64 {
    for (a, &b) in l.iter_mut().zip(w) {
        *a += b;
    }
    let top = l.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut total = 0.0;
    for a in l.iter_mut() {
        *a = exp_nonpositive(*a - top);
        total += *a;
    }
    let inv = 1.0 / total;
    for a in l.iter_mut() {
        *a *= inv;
    }
    // total is in [1, size]: the top term is exp(0).
    top + ln_normal(total)
}

crate::simd::multiversion! {
    /// [`Cells::aggregate`] for cells of 4 (a refinement), with the cell's size known to
    /// the compiler.
    fn aggregate4(row: &mut [f64], log_weights: &[f64], lc: &mut [f64]) => aggregate4_kernel
}

/// [`mixture`] in flat passes over the frame, each a loop the compiler vectorises.
#[inline(always)]
fn aggregate4_kernel(row: &mut [f64], log_weights: &[f64], lc: &mut [f64]) {
    for (a, &b) in row.iter_mut().zip(log_weights) {
        *a += b;
    }
    for (l, top) in row.chunks_exact(4).zip(lc.iter_mut()) {
        *top = l[0].max(l[1]).max(l[2].max(l[3]));
    }
    for (l, &top) in row.chunks_exact_mut(4).zip(lc.iter()) {
        for v in l.iter_mut() {
            *v = exp_nonpositive(*v - top);
        }
    }
    for (l, out) in row.chunks_exact_mut(4).zip(lc.iter_mut()) {
        // The top term is exp(0) = 1: the total is in [1, 4].
        let total = (l[0] + l[1]) + (l[2] + l[3]);
        let inv = 1.0 / total;
        for v in l.iter_mut() {
            *v *= inv;
        }
        *out += ln_normal(total);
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
        check_variance("variance", variance)?;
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

/// The mismatch's effective number of independent channels n_m: the participation ratio
/// (sum lambda)^2 / sum lambda^2 of the eigenvalues of the best-fit residuals' covariance
/// less the noise floor (clipped at 0), between 1 and n; n when nothing is left. The
/// residual of frame t is y_t - (x_t)_+ u_k at its best state (`best`).
fn mismatch_dof(
    y: faer::MatRef<'_, f64>,
    d: faer::MatRef<'_, f64>,
    best: &[(usize, f64)],
    noise: f64,
) -> Result<f64> {
    let (t, n) = (y.nrows(), y.ncols());
    let r = faer::Mat::<f64>::from_fn(t, n, |i, j| {
        let (k, x) = best[i];
        y[(i, j)] - x.max(0.0) * d[(k, j)]
    });
    let mut c = faer::Mat::<f64>::zeros(n, n);
    let par = faer::Par::Seq;
    faer::linalg::matmul::matmul(
        c.as_mut(),
        faer::Accum::Replace,
        r.transpose(),
        r.as_ref(),
        1.0 / t as f64,
        par,
    );
    crate::simd::clear_upper();
    let mut ev = faer::diag::Diag::<f64>::zeros(n);
    let scratch = faer::linalg::evd::self_adjoint_evd_scratch::<f64>(
        n,
        faer::linalg::evd::ComputeEigenvectors::No,
        par,
        Default::default(),
    );
    let mut buf = faer::dyn_stack::MemBuffer::new(scratch);
    faer::linalg::evd::self_adjoint_evd(
        c.as_ref(),
        ev.as_mut(),
        None,
        par,
        faer::dyn_stack::MemStack::new(&mut buf),
        Default::default(),
    )
    .map_err(|e| Error::Singular(format!("residual covariance: {e:?}")))?;
    crate::simd::clear_upper();
    let lam: Vec<f64> = ev
        .column_vector()
        .iter()
        .map(|&v| (v - noise).max(0.0))
        .collect();
    let (s1, s2): (f64, f64) = (lam.iter().sum(), lam.iter().map(|v| v * v).sum());
    if !(s1 > 0.0 && s2 > 0.0) {
        return Ok(n as f64);
    }
    Ok((s1 * s1 / s2).clamp(1.0, n as f64))
}

/// A sequence's cell emission: the cells' log-emissions (T x C, row-major), the states'
/// shares of their cells (T x M), the mismatch variance, the amplitude prior (a0, spread)
/// used (None: profiled), n_m (None when the weight was given) and the composite-likelihood
/// weight.
pub struct CellEmission {
    pub log_emission: Vec<f64>,
    pub within: Vec<f64>,
    pub mismatch: f64,
    pub amplitude: Option<(f64, f64)>,
    pub mismatch_dof: Option<f64>,
    pub weight: f64,
}

/// The cell emission of frames `y` (T x n) against the states' unit responses `d` (M x n):
/// the projections x (one product), the mismatch (as `emission::profiled_emission`: the
/// best profiled fit's residual per channel less the noise, unless given), the amplitude
/// prior (`amplitude_prior`, unless given; profiled when no frame has a positive
/// projection), the composite-likelihood weight w = v / (sigma^2 + tau^2 n / n_m) that
/// counts the mismatch's n channels as the n_m they are worth (`mismatch_dof`; unless
/// given), and the cells' log-emissions with the states' shares.
#[allow(clippy::too_many_arguments)]
pub fn cell_emission(
    y: faer::MatRef<'_, f64>,
    d: faer::MatRef<'_, f64>,
    scales: &[f64],
    cells: &Cells,
    noise: f64,
    mismatch: Option<f64>,
    amplitude: Option<(f64, f64)>,
    weight: Option<f64>,
    par: faer::Par,
) -> Result<CellEmission> {
    let m = cells.n_states();
    let (t, n) = (y.nrows(), y.ncols());
    if scales.len() != m || d.nrows() != m || t == 0 || n == 0 {
        return Err(Error::arg(
            "scales",
            format!(
                "expected {m} scales and dictionary rows, and frames, got {} and {} x {n}",
                scales.len(),
                d.nrows()
            ),
        ));
    }
    check_scales(scales)?;
    check_variances(noise, mismatch)?;
    let mut x = crate::hmm::emission::projections(y, d, par)?;
    let best: Vec<(usize, f64)> = x
        .chunks_exact(m)
        .map(|row| crate::hmm::viterbi::first_max(row.iter().copied()))
        .collect();
    let (mismatch, var) = variances(y, |r| best[r].1, noise, mismatch)?;
    let (dof, weight) = match weight {
        Some(w) => (None, w),
        None if mismatch == 0.0 => (Some(n as f64), 1.0),
        None => {
            let dof = mismatch_dof(y, d, &best, noise)?;
            (Some(dof), var / (noise + mismatch * n as f64 / dof))
        }
    };
    let amplitude = amplitude.or_else(|| amplitude_prior(&best, scales, var));
    let prior = match amplitude {
        Some((a0, s)) => Some(AmplitudePrior::new(scales, a0, s, var)?),
        None => None,
    };
    let model = StateEmission::new(var, prior, weight)?;
    let c = cells.n_cells();
    let mut lc = crate::error::try_filled("y", t * c, 0.0)?;
    let frame = |(row, out): (&mut [f64], &mut [f64])| {
        model.log_emission(row);
        cells.aggregate(row, out);
    };
    if t >= PARALLEL_FRAMES {
        x.par_chunks_mut(m)
            .zip(lc.par_chunks_mut(c))
            .for_each(frame);
    } else {
        x.chunks_mut(m).zip(lc.chunks_mut(c)).for_each(frame);
    }
    Ok(CellEmission {
        log_emission: lc,
        within: x,
        mismatch,
        amplitude,
        mismatch_dof: dof,
        weight,
    })
}

/// Means (T x 2), spreads (T) and the states' marginals (T x M) when asked for.
pub type Moments = (Vec<f64>, Vec<f64>, Option<Vec<f64>>);

/// Per frame t of `gamma` (T x C, the cells' posterior): the children's posterior q_t
/// (`Cells::expand` with the frame's shares `within`, T x M), its mean position and spread
/// (`scaled::mean_and_spread` over the children's `positions`, M x 2). Returns (means
/// T x 2, spreads, q when `marginals`).
pub fn cell_moments(
    cells: &Cells,
    gamma: &[f64],
    within: &[f64],
    positions: &[f64],
    marginals: bool,
) -> Result<Moments> {
    let (m, c) = (cells.n_states(), cells.n_cells());
    let t = gamma.len() / c;
    if gamma.len() != t * c || within.len() != t * m || positions.len() != 2 * m {
        return Err(Error::arg(
            "gamma",
            format!("expected T x {c} cell marginals, T x {m} shares and {m} x 2 positions"),
        ));
    }
    let mut q = crate::error::try_filled("gamma", if marginals { t * m } else { m }, 0.0)?;
    let (mut means, mut spreads) = (vec![0.0; 2 * t], vec![0.0; t]);
    for k in 0..t {
        let out = if marginals {
            &mut q[k * m..(k + 1) * m]
        } else {
            &mut q[..]
        };
        cells.expand(&gamma[k * c..(k + 1) * c], &within[k * m..(k + 1) * m], out);
        let (mean, spread) = crate::hmm::scaled::mean_and_spread(out, positions);
        means[2 * k..2 * k + 2].copy_from_slice(&mean);
        spreads[k] = spread;
    }
    Ok((means, spreads, marginals.then_some(q)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The cell emission against the mixture written out term by term.
    #[test]
    fn aggregate_is_the_area_weighted_mixture() {
        let w = [0.1f64, 0.2, 0.3, 0.4, 0.25, 0.25, 0.25, 0.25];
        let cells = Cells::new(4, w.iter().map(|v| v.ln()).collect()).unwrap();
        let le = [-3.0, 1.0, 700.0, 2.0, -1.0, -2.0, -3.0, -4.0];
        let (mut lc, mut within) = ([0.0; 2], le);
        cells.aggregate(&mut within, &mut lc);
        for c in 0..2 {
            let top = 700.0 * (1 - c) as f64;
            let direct: f64 = (0..4)
                .map(|k| w[4 * c + k] * (le[4 * c + k] - top).exp())
                .sum::<f64>()
                .ln()
                + top;
            assert!((lc[c] - direct).abs() < 1e-12 * direct.abs().max(1.0));
            for k in 4 * c..4 * c + 4 {
                let want = (w[k].ln() + le[k] - direct).exp();
                assert!(
                    (within[k] - want).abs() < 1e-12,
                    "{k}: {} vs {want}",
                    within[k]
                );
            }
        }
        // The generic path (cells of 2) and the one-level model (cells of 1).
        let halves: Vec<f64> = vec![0.5f64.ln(); 8];
        let (mut lc2, mut within2) = ([0.0; 4], le);
        Cells::new(2, halves)
            .unwrap()
            .aggregate(&mut within2, &mut lc2);
        let want = (0.5 * (le[2].exp() + (le[3] - 700.0).exp() * 700f64.exp())).ln();
        assert!((lc2[1] - want).abs() < 1e-12 * want.abs());
        let (mut lc1, mut within1) = ([0.0; 8], le);
        Cells::new(1, vec![0.0; 8])
            .unwrap()
            .aggregate(&mut within1, &mut lc1);
        assert_eq!((lc1, within1), (le, [1.0; 8]));
        let mut fine = [0.0; 8];
        cells.expand(&[0.75, 0.25], &within, &mut fine);
        assert!((fine.iter().sum::<f64>() - 1.0).abs() < 1e-15);
    }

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
    fn bad_cells_are_refused() {
        assert!(Cells::new(3, vec![0.0; 4]).is_err());
        assert!(Cells::new(2, vec![0.0; 4]).is_err());
        assert!(Cells::new(1, vec![0.0, f64::NAN]).is_err());
        assert!(AmplitudePrior::new(&[1.0], 0.0, 1.0, 1.0).is_err());
        assert!(AmplitudePrior::new(&[-1.0], 1.0, 1.0, 1.0).is_err());
    }
}
