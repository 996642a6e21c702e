//! The Kalman filter over element conductivities:
//! x(t+1) = A x(t) + n_x, y(t) = J x(t) + n_y, Sigma_x = q I, Sigma_y = r I.
//!
//! The covariance recursion does not depend on the data, so the gain sequence is computed
//! once, up to the frame where it has converged, and every sequence is then filtered as
//! x(t|t) = K_t y(t) + F_t x(t-1|t-1), with F_t = (I - K_t J) A, batched over sequences.
//!
//! Threads: the gain recursion runs on the calling thread (its products are a few hundred
//! states wide, and the experiment computes it alongside the meshing on another core);
//! sequences are filtered in groups of `SEQS_PER_TASK` on the package's threads.

use crate::dense::llt_solve_in_place;
use crate::error::{checked_count, ensure_finite, ensure_fits, ensure_positive, Error, Result};
use crate::hmm::transition::Transition;
use crate::threads;
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par};
use rayon::prelude::*;

/// Relative change of the gain below which it counts as converged.
pub const GAIN_TOL: f64 = 1e-13;
/// Below this relative change, a change that stops shrinking is rounding noise: converged.
pub const STAGNATION_TOL: f64 = 1e-9;
/// Memory for stored gains and transitions; past it the last gain is reused (not converged).
pub const MAX_GAIN_BYTES: usize = 1 << 30;
/// Sequences filtered together by one task: wide enough for an efficient product per frame,
/// small enough that a batch of a few hundred makes several tasks per thread (which keeps
/// the threads busy when another process takes a core), and fixed, so that the result does
/// not depend on the number of threads.
pub const SEQS_PER_TASK: usize = 32;

pub struct KalmanFilter {
    /// [K_t | F_t] (n x (m + n)) for t = 0..; the last one is the steady state. One matrix
    /// per frame so that a frame's update is a single product with [y(t); x(t-1|t-1)].
    steps: Vec<Mat<f64>>,
    n_meas: usize,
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
        ensure_positive("q", q, "variance")?;
        ensure_positive("r", r, "variance")?;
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
        // The covariances (n x n, three of them), the innovation terms (m x m, n x m) and
        // one stored [K | F] step, allocated by faer, which aborts when it cannot.
        let work = [[n, n, 3], [m, m, 1], [n, m, 2], [n, m + n, 1]]
            .iter()
            .try_fold(0usize, |acc, d| {
                acc.checked_add(checked_count("J", d).ok()?)
            })
            .ok_or_else(|| Error::arg("J", format!("the size ({m}, {n}) overflows")))?;
        ensure_fits("J", work, std::mem::size_of::<f64>())?;
        ensure_finite("J", &dense_values(j))?;
        ensure_finite("A", &dense_values(a))?;
        let par = Par::Seq;
        let per_step = (n * m + n * n) * std::mem::size_of::<f64>();
        let max_steps = max_steps.min((MAX_GAIN_BYTES / per_step.max(1)).max(2));
        let mut ja = Mat::<f64>::zeros(m, n);
        matmul(ja.as_mut(), Accum::Replace, j, a, 1.0, par);
        let mut p_pred = Mat::<f64>::identity(n, n) * q;
        let mut steps: Vec<Mat<f64>> = Vec::new();
        let (mut last_change, mut converged) = (f64::INFINITY, false);
        let mut pjt = Mat::<f64>::zeros(n, m);
        let mut s = Mat::<f64>::zeros(m, m);
        for _ in 0..max_steps {
            // S = J P J^T + r I; K = P J^T S^-1 (solved with S's Cholesky factor).
            matmul(
                pjt.as_mut(),
                Accum::Replace,
                &p_pred,
                j.transpose(),
                1.0,
                par,
            );
            matmul(s.as_mut(), Accum::Replace, j, &pjt, 1.0, par);
            for d in 0..m {
                s[(d, d)] += r;
            }
            let mut kt = pjt.transpose().to_owned();
            llt_solve_in_place(s.as_ref(), kt.as_mut(), par)
                .map_err(|e| Error::Singular(format!("innovation covariance: {e:?}")))?;
            let k = kt.transpose().to_owned();
            if !k.is_all_finite() {
                return Err(Error::Singular(
                    "the Kalman gain is not finite (J or A too large?)".into(),
                ));
            }
            // [K | F] with F = (I - K J) A = A - K (J A).
            let mut step = Mat::<f64>::zeros(n, m + n);
            step.as_mut().subcols_mut(0, m).copy_from(&k);
            let mut f = step.as_mut().subcols_mut(m, n);
            f.copy_from(a);
            matmul(f, Accum::Add, &k, &ja, -1.0, par);
            let change = steps.last().map_or(f64::INFINITY, |prev| {
                (&k - prev.as_ref().subcols(0, m)).norm_max() / k.norm_max()
            });
            // Converged when the gain has stopped changing, or when its change has reached
            // the rounding floor (it no longer shrinks) below STAGNATION_TOL.
            let done = change <= GAIN_TOL || (change <= STAGNATION_TOL && change >= last_change);
            last_change = change;
            steps.push(step);
            if done {
                converged = true;
                break;
            }
            // P(t|t) = (I - K J) P = P - K (P J^T)^T, symmetrised; P(t+1|t) = A P A^T + q I.
            let mut p_filt = p_pred.clone();
            matmul(p_filt.as_mut(), Accum::Add, &k, pjt.transpose(), -1.0, par);
            let p_filt = (&p_filt + p_filt.transpose()) * 0.5;
            let mut ap = Mat::<f64>::zeros(n, n);
            matmul(ap.as_mut(), Accum::Replace, a, &p_filt, 1.0, par);
            matmul(
                p_pred.as_mut(),
                Accum::Replace,
                &ap,
                a.transpose(),
                1.0,
                par,
            );
            for d in 0..n {
                p_pred[(d, d)] += q;
            }
        }
        crate::simd::clear_upper_everywhere();
        Ok(KalmanFilter {
            steps,
            n_meas: m,
            converged,
        })
    }

    /// Number of distinct gains kept (the last one is reused from then on).
    pub fn n_gains(&self) -> usize {
        self.steps.len()
    }
    pub fn converged(&self) -> bool {
        self.converged
    }
    pub fn n_states(&self) -> usize {
        self.steps[0].nrows()
    }
    pub fn n_meas(&self) -> usize {
        self.n_meas
    }
    pub fn gain(&self, t: usize) -> MatRef<'_, f64> {
        self.step(t).subcols(0, self.n_meas)
    }
    fn step(&self, t: usize) -> MatRef<'_, f64> {
        self.steps[t.min(self.steps.len() - 1)].as_ref()
    }

    /// Filters `b` sequences of `t_len` frames; `y` is (b, t_len, m) row-major. `out` holds
    /// an equal share per sequence; `emit(t, x, share)` receives x(t|t) of one sequence (n
    /// values) and that sequence's share. Groups of `SEQS_PER_TASK` sequences are shared out
    /// over the package's threads, each group filtered frame by frame: one product per
    /// frame, kept in cache.
    pub fn filter_batch<O: Send>(
        &self,
        y: &[f64],
        b: usize,
        t_len: usize,
        out: &mut [O],
        emit: impl Fn(usize, &[f64], &mut [O]) + Sync,
    ) -> Result<()> {
        let m = self.n_meas;
        if y.len() != b * t_len * m || b == 0 || t_len == 0 {
            return Err(Error::arg(
                "y",
                format!("expected {b} x {t_len} x {m} values, got {}", y.len()),
            ));
        }
        if out.len() % b != 0 {
            return Err(Error::arg(
                "out",
                format!("{} values do not split over {b} sequences", out.len()),
            ));
        }
        ensure_finite("y", y)?;
        let share = out.len() / b;
        let task = |(yc, oc): (&[f64], &mut [O])| self.filter_chunk(yc, t_len, oc, share, &emit);
        let (y_task, out_task) = (SEQS_PER_TASK * t_len * m, (SEQS_PER_TASK * share).max(1));
        if b <= SEQS_PER_TASK {
            task((y, out));
        } else {
            threads::run(|_| {
                y.par_chunks(y_task)
                    .zip(out.par_chunks_mut(out_task))
                    .for_each(task);
                crate::simd::clear_upper_everywhere();
                Ok(())
            })?;
        }
        crate::simd::clear_upper();
        Ok(())
    }

    fn filter_chunk<O>(
        &self,
        y: &[f64],
        t_len: usize,
        out: &mut [O],
        share: usize,
        emit: &impl Fn(usize, &[f64], &mut [O]),
    ) {
        let (n, m) = (self.n_states(), self.n_meas);
        let bc = y.len() / (t_len * m);
        let mut batch = Batch::new(self, bc);
        for t in 0..t_len {
            for (s, col) in batch.z.chunks_mut(m + n).enumerate() {
                col[..m].copy_from_slice(&y[(s * t_len + t) * m..][..m]);
            }
            batch.update(self, t);
            for (s, xs) in batch.x.chunks(n).enumerate() {
                if share > 0 {
                    emit(t, xs, &mut out[s * share..(s + 1) * share]);
                }
            }
        }
    }
}

/// The state of `bc` sequences filtered together, frame by frame.
pub struct Batch {
    /// Column s is [y_s(t); x_s(t-1|t-1)] ((m + n) x bc, column-major): the caller writes
    /// y_s(t) into the first m rows; the prior mean x(0|-1) is 0.
    pub z: Vec<f64>,
    /// x_s(t|t), column s (n x bc, column-major), after `update`.
    pub x: Vec<f64>,
    bc: usize,
}

impl Batch {
    pub fn new(kf: &KalmanFilter, bc: usize) -> Self {
        let (n, m) = (kf.n_states(), kf.n_meas);
        Batch {
            z: vec![0.0; (m + n) * bc],
            x: vec![0.0; n * bc],
            bc,
        }
    }

    /// Frame t: x = [K_t | F_t] z, on the calling thread, then x into z for the next frame.
    pub fn update(&mut self, kf: &KalmanFilter, t: usize) {
        let (n, m) = (kf.n_states(), kf.n_meas);
        matmul(
            MatMut::from_column_major_slice_mut(&mut self.x, n, self.bc),
            Accum::Replace,
            kf.step(t),
            MatRef::from_column_major_slice(&self.z, m + n, self.bc),
            1.0,
            Par::Seq,
        );
        crate::simd::clear_upper();
        for (xs, col) in self.x.chunks(n).zip(self.z.chunks_mut(m + n)) {
            col[m..].copy_from_slice(xs);
        }
    }
}

/// A dense matrix's entries, column by column, for the finiteness check.
fn dense_values(a: MatRef<'_, f64>) -> Vec<f64> {
    a.col_iter().flat_map(|c| c.iter().copied()).collect()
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
