//! The paper's emission: E_it = ((H y_t)_+)_i / (||(H y_t)_+||_1 pi_i), in log space.
//!
//! The p_Z(y_t) factor of the paper is the same for every state at time t; it is left out
//! here (it changes the sequence likelihood, never the path) and added by the caller.

use crate::error::{ensure_finite, ensure_positive, Error, Result};
use crate::ln::ln_normal;
use rayon::prelude::*;

/// Below this many frames the emission is computed on the calling thread.
const PARALLEL_FRAMES: usize = 256;

/// Log-emissions (T x M, row-major) into `out` from reconstructions `x` (T x M,
/// row-major, e.g. H y per frame). `sign` = +1 for conductive targets ((x)_+), -1 for
/// insulating ((-x)_+). Normalised entries below `floor` are raised to it so that every
/// state stays possible; a frame with no positive entry gets a uniform emission (log 1 = 0
/// for every state).
pub fn paper_log_emission(
    x: &[f64],
    out: &mut [f64],
    m: usize,
    log_pi: &[f64],
    floor: f64,
    sign: f64,
) -> Result<()> {
    check_floor(floor)?;
    check_sign(sign)?;
    if log_pi.len() != m || m == 0 || x.len() % m != 0 || out.len() != x.len() {
        return Err(Error::arg(
            "log_pi",
            format!(
                "expected one entry per state of the reconstructions ({m}), got {}",
                log_pi.len()
            ),
        ));
    }
    // (x)_+ would turn NaN into 0 and an infinite total into a uniform frame, silently.
    ensure_finite("recon", x)?;
    ensure_finite("log_pi", log_pi)?;
    let frame = |(row, o): (&[f64], &mut [f64])| log_frame(row, o, log_pi, floor, sign);
    // Threads only pay off for many frames; online tracking calls this one frame at a time.
    if x.len() / m >= PARALLEL_FRAMES {
        x.par_chunks(m).zip(out.par_chunks_mut(m)).for_each(frame);
    } else {
        x.chunks(m).zip(out.chunks_mut(m)).for_each(frame);
    }
    Ok(())
}

/// The sign selects conductive (+1) or insulating (-1) targets; anything else (NaN
/// included) would scale or erase every reconstruction.
pub fn check_sign(sign: f64) -> Result<()> {
    if sign == 1.0 || sign == -1.0 {
        Ok(())
    } else {
        Err(Error::arg("sign", format!("expected +1 or -1, got {sign}")))
    }
}

/// The emission floor must be a normal number (ln_normal does not take subnormals) below 1.
pub fn check_floor(floor: f64) -> Result<()> {
    if (f64::MIN_POSITIVE..1.0).contains(&floor) {
        Ok(())
    } else {
        Err(Error::arg(
            "floor",
            format!("expected 2.2e-308 <= floor < 1, got {floor}"),
        ))
    }
}

crate::simd::multiversion! {
    /// One frame of [`paper_log_emission`].
    pub(crate) fn log_frame(row: &[f64], out: &mut [f64], log_pi: &[f64], floor: f64, sign: f64) => log_frame_kernel
}

/// ln(max(p, floor)) rather than max(ln p, ln floor): the same value (ln is monotone),
/// without the slow ln(0) of the many states a frame leaves at zero.
#[inline(always)]
fn log_frame_kernel(row: &[f64], out: &mut [f64], log_pi: &[f64], floor: f64, sign: f64) {
    let total: f64 = row.iter().map(|&v| (sign * v).max(0.0)).sum();
    if total > 0.0 && total.is_finite() {
        for ((o, &v), lp) in out.iter_mut().zip(row).zip(log_pi) {
            let p = (sign * v).max(0.0) / total;
            *o = ln_normal(p.max(floor)) - lp;
        }
    } else {
        out.fill(0.0);
    }
}

/// The profiled Gaussian log-likelihood of one state, up to a per-frame constant: with a
/// unit-norm dictionary row d_i, x = d_i . y and y = a d_i + noise, a >= 0, maximising over
/// a leaves log p(y | i) = ((d_i . y)_+)^2 / (2 var) + const(y) (docs/likelihood.md). The
/// one implementation of the formula: offline tables and online frames both call it.
#[inline(always)]
pub fn profiled(x: f64, inv_two_var: f64) -> f64 {
    let p = x.max(0.0);
    p * p * inv_two_var
}

/// The row space of a dictionary d (M x n) whose rows span only r < n dimensions (a
/// redundant protocol: every noise-free voltage change lies in an r-dimensional subspace,
/// docs/likelihood.md): an orthonormal basis B (r x n) and the rows in it, d B^T (M x r).
/// The projections d y^T = (d B^T)(B y^T) then cost r / n of the full product, and agree
/// with it to rounding, d's part outside the span being rounding itself.
#[derive(Clone, Copy)]
pub struct Span<'a> {
    pub basis: faer::MatRef<'a, f64>,
    pub reduced: faer::MatRef<'a, f64>,
}

impl Span<'_> {
    /// The projections (T x M, row-major) of frames `y` (T x n) on the `m` rows.
    fn projections(&self, y: faer::MatRef<'_, f64>, m: usize, par: faer::Par) -> Result<Vec<f64>> {
        let (r, n) = (self.basis.nrows(), self.basis.ncols());
        if self.reduced.nrows() != m || self.reduced.ncols() != r || y.ncols() != n {
            return Err(Error::arg(
                "span",
                format!(
                    "expected a basis (r x {}) and {m} x r reduced rows, got {r} x {n} and {} x {}",
                    y.ncols(),
                    self.reduced.nrows(),
                    self.reduced.ncols()
                ),
            ));
        }
        let mut coords = faer::Mat::<f64>::zeros(y.nrows(), r);
        faer::linalg::matmul::matmul(
            coords.as_mut(),
            faer::Accum::Replace,
            y,
            self.basis.transpose(),
            1.0,
            faer::Par::Seq,
        );
        crate::simd::clear_upper();
        projections(coords.as_ref(), self.reduced, par)
    }
}

/// The projections of frames `y` (T x n) on the rows of `d` (M x n), through its `span`
/// when given: (T x M), row-major.
pub(crate) fn dictionary_projections(
    y: faer::MatRef<'_, f64>,
    d: faer::MatRef<'_, f64>,
    span: Option<Span<'_>>,
    par: faer::Par,
) -> Result<Vec<f64>> {
    match span {
        Some(span) => span.projections(y, d.nrows(), par),
        None => projections(y, d, par),
    }
}

/// The projections d_i . y_t of frames `y` (T x n) on unit dictionary rows `d` (M x n),
/// as a (T x M) row-major table: written as S^T = d y^T (M x T, column-major, the same
/// memory) by one product, so the table is the product's own buffer.
pub(crate) fn projections(
    y: faer::MatRef<'_, f64>,
    d: faer::MatRef<'_, f64>,
    par: faer::Par,
) -> Result<Vec<f64>> {
    if y.ncols() != d.ncols() {
        return Err(Error::arg(
            "y",
            format!("expected {} columns, got {}", d.ncols(), y.ncols()),
        ));
    }
    let (t, m) = (y.nrows(), d.nrows());
    let mut out = vec![0.0; t * m];
    // One product per thread on its own block of frames: faer's own split of this shape
    // (thousands of states, a few hundred frames and channels) ran no faster on two threads
    // than on one (measured: 9-15 ms against 8.5-9 ms for 500 x 192 by 192 x 2,448).
    let blocks = match par {
        faer::Par::Seq => 1,
        faer::Par::Rayon(n) => n.get().min(t),
    };
    let per = t.div_ceil(blocks.max(1)).max(1);
    out.par_chunks_mut(per * m)
        .enumerate()
        .for_each(|(b, chunk)| {
            let frames = chunk.len() / m;
            let st = faer::MatMut::from_column_major_slice_mut(chunk, m, frames);
            let yb = y.subrows(b * per, frames);
            faer::linalg::matmul::matmul(
                st,
                faer::Accum::Replace,
                d,
                yb.transpose(),
                1.0,
                faer::Par::Seq,
            );
            crate::simd::clear_upper();
        });
    crate::simd::clear_upper();
    Ok(out)
}

/// [`profiled`] for every frame of `y` (T x n) and row of `d` (M x n): (T x M) row-major.
pub fn profiled_log_likelihood(
    y: faer::MatRef<'_, f64>,
    d: faer::MatRef<'_, f64>,
    var: f64,
    par: faer::Par,
) -> Result<Vec<f64>> {
    ensure_positive("variance", var, "variance")?;
    let mut s = projections(y, d, par)?;
    table(&mut s, 0.5 / var);
    Ok(s)
}

/// The projections, in place, as [`profiled`] log-likelihoods.
fn table(s: &mut [f64], inv_two_var: f64) {
    for x in s.iter_mut() {
        *x = profiled(*x, inv_two_var);
    }
}

/// The noise and (when given) mismatch variances: finite and >= 0.
pub(crate) fn check_variances(noise: f64, mismatch: Option<f64>) -> Result<()> {
    for (arg, v) in [("noise_var", Some(noise)), ("mismatch_var", mismatch)] {
        if let Some(v) = v {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::arg(
                    arg,
                    format!("expected a finite variance >= 0, got {v}"),
                ));
            }
        }
    }
    Ok(())
}

/// (mismatch, v = noise + mismatch) for frames `y` whose best profiled fit in frame r has
/// amplitude `best(r)` along a unit direction (its largest projection, at least 0): the
/// mismatch, unless given, is the residual per channel that the noise does not explain,
/// max(mean_r (|y_r|^2 - best(r)^2) / n - noise, 0) (docs/likelihood.md).
pub(crate) fn variances(
    y: faer::MatRef<'_, f64>,
    best: impl Fn(usize) -> f64,
    noise: f64,
    mismatch: Option<f64>,
) -> Result<(f64, f64)> {
    let (t, n) = (y.nrows(), y.ncols());
    let mismatch = match mismatch {
        Some(v) => v,
        None => {
            let resid: f64 = (0..t)
                .map(|r| {
                    let b = best(r).max(0.0);
                    (0..n).map(|k| y[(r, k)] * y[(r, k)]).sum::<f64>() - b * b
                })
                .sum();
            (resid / (t * n) as f64 - noise).max(0.0)
        }
    };
    let var = noise + mismatch;
    if !(var > 0.0 && var.is_finite()) {
        return Err(Error::arg(
            "y",
            "the frames carry no signal and no noise (all identical): no variance to use",
        ));
    }
    Ok((mismatch, var))
}

/// The likelihood emission of a sequence with its variance v = noise + mismatch: the
/// mismatch, unless given, is the best-fit residual per channel that the noise does not
/// explain, max(mean_t (|y_t|^2 - max_i ((d_i . y_t)_+)^2) / n - noise, 0)
/// (docs/likelihood.md). Returns the (T x M) log-emissions and the mismatch variance.
pub fn profiled_emission(
    y: faer::MatRef<'_, f64>,
    d: faer::MatRef<'_, f64>,
    noise: f64,
    mismatch: Option<f64>,
    span: Option<Span<'_>>,
    par: faer::Par,
) -> Result<(Vec<f64>, f64)> {
    check_variances(noise, mismatch)?;
    let (t, n) = (y.nrows(), y.ncols());
    if t == 0 || n == 0 {
        return Err(Error::arg(
            "y",
            format!("expected at least one frame of measurements, got shape ({t}, {n})"),
        ));
    }
    let mut s = dictionary_projections(y, d, span, par)?;
    let m = d.nrows();
    let (mismatch, var) = variances(
        y,
        |r| s[r * m..(r + 1) * m].iter().copied().fold(0.0, f64::max),
        noise,
        mismatch,
    )?;
    table(&mut s, 0.5 / var);
    Ok((s, mismatch))
}
