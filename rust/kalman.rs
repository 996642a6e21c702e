//! The Kalman filter over element conductivities:
//! x(t+1) = A x(t) + n_x, y(t) = J x(t) + n_y, Sigma_x = q I, Sigma_y = r I.
//!
//! The covariance recursion does not depend on the data, so the gain sequence is computed
//! once, up to the frame where it has converged, and every sequence is then filtered as
//! x(t|t) = F_t x(t-1|t-1) + K_t y(t), with F_t = (I - K_t J) A, batched over sequences.

use crate::error::{ensure_finite, Error, Result};
use crate::transition::Transition;
use faer::linalg::matmul::matmul;
use faer::linalg::solvers::Solve;
use faer::{Accum, Mat, MatRef, Par, Side};

/// Relative change of the gain below which it counts as converged.
pub const GAIN_TOL: f64 = 1e-13;
/// Below this relative change, a change that stops shrinking is rounding noise: converged.
pub const STAGNATION_TOL: f64 = 1e-9;
/// Memory for stored gains and transitions; past it the last gain is reused (not converged).
pub const MAX_GAIN_BYTES: usize = 1 << 30;

pub struct KalmanFilter {
    /// K_t and F_t for t = 0..; the last pair is the steady state.
    gains: Vec<Mat<f64>>,
    transitions: Vec<Mat<f64>>,
    converged: bool,
}

impl KalmanFilter {
    /// `a`: the state transition (dense n x n); the prior is x(0|-1) = 0, P(0|-1) = q I.
    pub fn new(
        a: MatRef<'_, f64>,
        j: MatRef<'_, f64>,
        q: f64,
        r: f64,
        max_steps: usize,
    ) -> Result<Self> {
        for (name, v) in [("q", q), ("r", r)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::arg(
                    name,
                    format!("expected a positive finite variance, got {v}"),
                ));
            }
        }
        let (m, n) = (j.nrows(), j.ncols());
        if a.nrows() != n || a.ncols() != n {
            return Err(Error::arg(
                "A",
                format!("expected {n} x {n}, got {} x {}", a.nrows(), a.ncols()),
            ));
        }
        if max_steps == 0 {
            return Err(Error::arg("max_steps", "expected at least 1"));
        }
        // The matrices are a few hundred wide: threads cost more than they save here.
        let par = Par::Seq;
        let per_step = (n * m + n * n) * std::mem::size_of::<f64>();
        let max_steps = max_steps.min((MAX_GAIN_BYTES / per_step.max(1)).max(2));
        let mut last_change = f64::INFINITY;
        let mut p_pred = Mat::<f64>::identity(n, n) * q;
        let (mut gains, mut transitions) = (Vec::new(), Vec::new());
        let mut converged = false;
        let eye_n = Mat::<f64>::identity(n, n);
        for _ in 0..max_steps {
            // S = J P J^T + r I; K = P J^T S^-1 (solved with S's Cholesky factor).
            let pjt = &p_pred * j.transpose();
            let mut s = Mat::<f64>::identity(m, m) * r;
            matmul(s.as_mut(), Accum::Add, j, pjt.as_ref(), 1.0, par);
            let llt = s
                .llt(Side::Lower)
                .map_err(|e| Error::Singular(format!("innovation covariance: {e:?}")))?;
            let k = llt.solve(pjt.transpose()).transpose().to_owned();
            ensure_finite(
                "J",
                &k.col_iter()
                    .flat_map(|c| c.iter().copied())
                    .collect::<Vec<_>>(),
            )?;
            let ikj = &eye_n - &k * j;
            let p_filt = &ikj * &p_pred;
            let p_filt = (&p_filt + p_filt.transpose()) * 0.5;
            let f = &ikj * a;
            let change = gains.last().map_or(f64::INFINITY, |prev: &Mat<f64>| {
                (&k - prev).norm_max() / k.norm_max()
            });
            // Converged when the gain has stopped changing, or when its change has reached
            // the rounding floor (it no longer shrinks) below STAGNATION_TOL.
            let done = change <= GAIN_TOL || (change <= STAGNATION_TOL && change >= last_change);
            last_change = change;
            gains.push(k);
            transitions.push(f);
            if done {
                converged = true;
                break;
            }
            let mut next = &(a * &p_filt) * a.transpose();
            for d in 0..n {
                next[(d, d)] += q;
            }
            p_pred = next;
        }
        crate::simd::clear_upper_everywhere();
        Ok(KalmanFilter {
            gains,
            transitions,
            converged,
        })
    }

    /// Number of distinct gains kept (the last one is reused from then on).
    pub fn n_gains(&self) -> usize {
        self.gains.len()
    }
    pub fn converged(&self) -> bool {
        self.converged
    }
    pub fn gain(&self, t: usize) -> MatRef<'_, f64> {
        self.gains[t.min(self.gains.len() - 1)].as_ref()
    }

    /// Filters `b` sequences of `t_len` frames at once. `y` is (b, t_len, m) row-major;
    /// `visit(t, x)` receives x(t|t) as an n x b matrix (column s = sequence s).
    pub fn filter_batch(
        &self,
        y: &[f64],
        b: usize,
        t_len: usize,
        par: Par,
        mut visit: impl FnMut(usize, MatRef<'_, f64>),
    ) -> Result<()> {
        let (n, m) = (self.gains[0].nrows(), self.gains[0].ncols());
        if y.len() != b * t_len * m || b == 0 || t_len == 0 {
            return Err(Error::arg(
                "y",
                format!("expected {b} x {t_len} x {m} values, got {}", y.len()),
            ));
        }
        ensure_finite("y", y)?;
        // From the steady state on, K y(t) for every frame is one large product; only the
        // recursion x <- F x + K y(t) remains sequential.
        let t_ss = self.gains.len() - 1;
        let steady = MatRef::from_row_major_slice(y, b * t_len, m);
        let mut ky = Mat::<f64>::zeros(b * t_len, n);
        if t_len > t_ss {
            matmul(
                ky.as_mut(),
                Accum::Replace,
                steady,
                self.gains[t_ss].transpose(),
                1.0,
                par,
            );
        }
        let mut x = Mat::<f64>::zeros(n, b);
        let mut x_next = Mat::<f64>::zeros(n, b);
        let mut yt = Mat::<f64>::zeros(m, b);
        for t in 0..t_len {
            let k = t.min(t_ss);
            if t < t_ss {
                for s in 0..b {
                    let row = &y[(s * t_len + t) * m..(s * t_len + t + 1) * m];
                    for (i, &v) in row.iter().enumerate() {
                        yt[(i, s)] = v;
                    }
                }
                matmul(
                    x_next.as_mut(),
                    Accum::Replace,
                    self.gains[k].as_ref(),
                    yt.as_ref(),
                    1.0,
                    par,
                );
            } else {
                for s in 0..b {
                    let row = ky.row(s * t_len + t);
                    for i in 0..n {
                        x_next[(i, s)] = row[i];
                    }
                }
            }
            if t > 0 {
                matmul(
                    x_next.as_mut(),
                    Accum::Add,
                    self.transitions[k].as_ref(),
                    x.as_ref(),
                    1.0,
                    par,
                );
            }
            std::mem::swap(&mut x, &mut x_next);
            crate::simd::clear_upper();
            visit(t, x.as_ref());
        }
        crate::simd::clear_upper_everywhere();
        Ok(())
    }
}

/// A = (D + I)^-1 (S + I) as a dense matrix: row i spreads state i evenly over itself and
/// its neighbours. This is the transpose of the HMM's column-stochastic neighbour matrix.
pub fn neighbour_state_matrix(trans: &Transition) -> Mat<f64> {
    let n = trans.n_states();
    let mut a = Mat::<f64>::zeros(n, n);
    for j in 0..n {
        let (dst, val) = trans.outgoing(j);
        for (&i, &p) in dst.iter().zip(val) {
            a[(j, i)] = p;
        }
    }
    a
}
