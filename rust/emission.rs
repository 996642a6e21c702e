//! The paper's emission: E_it = ((H y_t)_+)_i / (||(H y_t)_+||_1 pi_i), in log space.
//!
//! The p_Z(y_t) factor of the paper is the same for every state at time t; it is left out
//! here (it changes the sequence likelihood, never the path) and added by the caller.

use crate::error::{Error, Result};
use rayon::prelude::*;

/// Below this many frames the emission is computed on the calling thread.
const PARALLEL_FRAMES: usize = 256;

/// Log-emissions (T x M, row-major) from reconstructions `x` (T x M, row-major, e.g. H y
/// per frame). `sign` = +1 for conductive targets ((x)_+), -1 for insulating ((-x)_+).
/// Normalised entries below `floor` are raised to it so that every state stays possible;
/// a frame with no positive entry gets a uniform emission (log 1 = 0 for every state).
pub fn paper_log_emission(
    x: &mut [f64],
    m: usize,
    log_pi: &[f64],
    floor: f64,
    sign: f64,
) -> Result<()> {
    if !(floor.is_finite() && floor > 0.0 && floor < 1.0) {
        return Err(Error::arg(
            "floor",
            format!("expected 0 < floor < 1, got {floor}"),
        ));
    }
    if log_pi.len() != m || m == 0 || x.len() % m != 0 {
        return Err(Error::arg(
            "H",
            "reconstruction and stationary distribution sizes differ",
        ));
    }
    let log_floor = floor.ln();
    let frame = |row: &mut [f64]| {
        let total: f64 = row.iter().map(|&v| (sign * v).max(0.0)).sum();
        if total > 0.0 && total.is_finite() {
            for (v, lp) in row.iter_mut().zip(log_pi) {
                let p = (sign * *v).max(0.0) / total;
                *v = p.ln().max(log_floor) - lp;
            }
        } else {
            row.fill(0.0);
        }
    };
    // Threads only pay off for many frames; online tracking calls this one frame at a time.
    if x.len() / m >= PARALLEL_FRAMES {
        x.par_chunks_mut(m).for_each(frame);
    } else {
        x.chunks_mut(m).for_each(frame);
    }
    Ok(())
}

/// The profiled Gaussian log-likelihood (up to a per-frame constant) of a target in each
/// state: with unit-norm dictionary columns d_i and y = a d_i + noise, a >= 0, maximising
/// over a leaves log p(y | i) = ((d_i . y)_+)^2 / (2 var) + const(y).
/// `y` is (T x n), `d` is (M x n) with unit rows; returns (T x M) row-major.
pub fn profiled_log_likelihood(
    y: faer::MatRef<'_, f64>,
    d: faer::MatRef<'_, f64>,
    var: f64,
    par: faer::Par,
) -> Result<Vec<f64>> {
    if !(var.is_finite() && var > 0.0) {
        return Err(Error::arg(
            "variance",
            format!("expected a positive variance, got {var}"),
        ));
    }
    if y.ncols() != d.ncols() {
        return Err(Error::arg(
            "y",
            format!("expected {} columns, got {}", d.ncols(), y.ncols()),
        ));
    }
    let (t, m) = (y.nrows(), d.nrows());
    let mut s = faer::Mat::<f64>::zeros(t, m);
    faer::linalg::matmul::matmul(s.as_mut(), faer::Accum::Replace, y, d.transpose(), 1.0, par);
    crate::simd::clear_upper_everywhere();
    let inv = 0.5 / var;
    let mut out = Vec::with_capacity(t * m);
    for r in 0..t {
        out.extend((0..m).map(|c| {
            let p = s[(r, c)].max(0.0);
            p * p * inv
        }));
    }
    Ok(out)
}
