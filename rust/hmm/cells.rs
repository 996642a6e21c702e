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
//! A state's emission is `hmm::amplitude`'s (the amplitude prior, or profiled).

use crate::error::{ensure_finite, Error, Result};
use crate::exp::exp_nonpositive;
use crate::hmm::amplitude::{amplitude_prior, check_scales, AmplitudePrior, StateEmission};
use crate::hmm::emission::{check_variances, variances, Span};
use crate::ln::ln_normal;
use rayon::prelude::*;

/// Frames go to the threads in runs of at least this many (a shorter sequence is one run):
/// a smaller share costs more to hand out than it saves.
const PARALLEL_FRAMES: usize = 128;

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
    span: Option<Span<'_>>,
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
    let mut x = crate::hmm::emission::dictionary_projections(y, d, span, par)?;
    let best: Vec<(usize, f64)> = x
        .par_chunks_exact(m)
        .with_min_len(PARALLEL_FRAMES)
        .map(crate::hmm::viterbi::first_max_of)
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
    x.par_chunks_mut(m)
        .zip(lc.par_chunks_mut(c))
        .with_min_len(PARALLEL_FRAMES)
        .for_each(frame);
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
    // Each frame's states' posterior is written into its row of q (kept) or into a
    // scratch row per task (dropped).
    let mut q = crate::error::try_filled("gamma", if marginals { t * m } else { 0 }, 0.0)?;
    let (mut means, mut spreads) = (vec![0.0; 2 * t], vec![0.0; t]);
    let frame = |k: usize, out: &mut [f64], mean: &mut [f64], spread: &mut f64| {
        cells.expand(&gamma[k * c..(k + 1) * c], &within[k * m..(k + 1) * m], out);
        let (mu, s) = crate::hmm::scaled::mean_and_spread(out, positions);
        mean.copy_from_slice(&mu);
        *spread = s;
    };
    let rows = means
        .par_chunks_exact_mut(2)
        .zip(spreads.par_iter_mut())
        .enumerate();
    if marginals {
        rows.zip(q.par_chunks_exact_mut(m))
            .with_min_len(PARALLEL_FRAMES)
            .for_each(|((k, (mu, s)), out)| frame(k, out, mu, s));
    } else {
        rows.with_min_len(PARALLEL_FRAMES)
            .for_each_init(|| vec![0.0; m], |out, (k, (mu, s))| frame(k, out, mu, s));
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

    #[test]
    fn bad_cells_are_refused() {
        assert!(Cells::new(3, vec![0.0; 4]).is_err());
        assert!(Cells::new(2, vec![0.0; 4]).is_err());
        assert!(Cells::new(1, vec![0.0, f64::NAN]).is_err());
    }
}
