//! The Jacobian dv/dsigma by the adjoint method.
//!
//! For drive (a, b) and measurement (n, m), v = (e_n - e_m)^T K^-1 (e_a - e_b), so
//! dv/dsigma_k = -(x_n - x_m)^T K_k (x_a - x_b) with x_l = K^-1 e_l the unit-current field
//! of electrode l and K_k = area_k G_k^T G_k. All rows therefore follow from the L x L
//! matrix area_k (G_k x_l) . (G_k x_l') per element: one factorisation, L solves.
//!
//! Threads: the factorisation and solves run on the calling thread (see `fem`); the
//! per-element rows, independent of each other, are shared out over the package's threads
//! in tasks of `ELEMENTS_PER_TASK` elements once there are two tasks or more.

use super::{element, ForwardModel};
use crate::error::{Error, Result};
use crate::threads;
use rayon::prelude::*;

/// Elements per task: about a millisecond of work.
const ELEMENTS_PER_TASK: usize = 2048;

impl ForwardModel {
    /// J (n_meas x E, row-major): J[r, k] = dv_r / dsigma_k, the true sign.
    pub fn jacobian(&self, sigma: &[f64]) -> Result<Vec<f64>> {
        let f = self.fields(sigma)?;
        let l = f.x.ncols();
        let n_meas = self.n_meas();
        let n_elem = self.mesh().n_elements();
        let rows: Vec<[usize; 4]> = self.protocol().rows().collect();
        let mut jt = vec![0.0; n_elem * n_meas];
        let fill = |(c, out): (usize, &mut [f64])| {
            let mut grad = vec![[0.0; 2]; l];
            let mut m = vec![0.0; l * l];
            for (i, row) in out.chunks_mut(n_meas).enumerate() {
                let k = c * ELEMENTS_PER_TASK + i;
                let (tri, g) = (self.mesh().elements()[k], &self.grads[k]);
                for (c, gc) in grad.iter_mut().enumerate() {
                    *gc = element::gradient(g, tri.map(|v| f.x[(v, c)]));
                }
                let area = self.mesh().areas()[k];
                for i in 0..l {
                    for j in 0..=i {
                        let s = area * (grad[i][0] * grad[j][0] + grad[i][1] * grad[j][1]);
                        m[i * l + j] = s;
                        m[j * l + i] = s;
                    }
                }
                for (o, &[a, b, n, mm]) in row.iter_mut().zip(&rows) {
                    *o = -(m[n * l + a] - m[n * l + b] - m[mm * l + a] + m[mm * l + b]);
                }
            }
            out.iter().all(|v| v.is_finite())
        };
        let task = ELEMENTS_PER_TASK * n_meas.max(1);
        let parallel = n_elem > ELEMENTS_PER_TASK;
        let (finite, j) = if parallel {
            threads::run(|_| {
                let finite = jt.par_chunks_mut(task).enumerate().all(fill);
                Ok((finite, transpose(&jt, n_elem, n_meas, true)))
            })?
        } else {
            let finite = jt.chunks_mut(task).enumerate().all(fill);
            (finite, transpose(&jt, n_elem, n_meas, false))
        };
        if !finite {
            return Err(Error::arg(
                "sigma",
                "the Jacobian is not finite at these conductivities (over- or underflow)",
            ));
        }
        Ok(j)
    }
}

/// Blocked transpose of a row-major (rows x cols) matrix; `parallel`: blocks of output
/// rows on the current pool.
pub(crate) fn transpose(a: &[f64], rows: usize, cols: usize, parallel: bool) -> Vec<f64> {
    const B: usize = 32;
    let mut t = vec![0.0; a.len()];
    if rows == 0 {
        return t;
    }
    let block = |(cb, tb): (usize, &mut [f64])| {
        let c0 = cb * B;
        for r0 in (0..rows).step_by(B) {
            for r in r0..(r0 + B).min(rows) {
                for (i, c) in (c0..(c0 + B).min(cols)).enumerate() {
                    tb[i * rows + r] = a[r * cols + c];
                }
            }
        }
    };
    if parallel {
        t.par_chunks_mut(B * rows).enumerate().for_each(block);
    } else {
        t.chunks_mut(B * rows).enumerate().for_each(block);
    }
    t
}
