//! The regularised one-step reconstruction H = (J^T J + lam diag(J^T J)^p)^-1 J^T.

use crate::dense::llt_solve_in_place;
use crate::error::{ensure_finite, ensure_positive, Error, Result};
use faer::{Mat, MatRef, Par};

/// The element estimate of JAC and of the Kalman filter: the index of the largest `sign * x`
/// (sign +1 for a conductive target, -1 for an insulating one), the first of equals.
pub fn peak(x: &[f64], sign: f64) -> usize {
    let (mut best, mut arg) = (f64::NEG_INFINITY, 0);
    for (i, &v) in x.iter().enumerate() {
        if sign * v > best {
            best = sign * v;
            arg = i;
        }
    }
    arg
}

/// H (E x n_meas) from J (n_meas x E). With R = lam diag(J^T J)^p positive, the push-through
/// identity H = R^-1 J^T (J R^-1 J^T + I)^-1 needs only an n_meas x n_meas Cholesky solve,
/// which is the smaller system whenever E > n_meas; otherwise the E x E system is solved.
/// `par`: for the product and the Cholesky solve (see [`par_for`]).
pub fn jac_matrix(j: MatRef<'_, f64>, lam: f64, p: f64, par: Par) -> Result<Mat<f64>> {
    ensure_positive("lam", lam, "value")?;
    if !p.is_finite() {
        return Err(Error::arg(
            "p",
            format!("expected a finite exponent, got {p}"),
        ));
    }
    let (n_meas, n_elem) = (j.nrows(), j.ncols());
    if n_meas == 0 || n_elem == 0 {
        return Err(Error::arg("J", "expected a non-empty matrix"));
    }
    for c in 0..n_elem {
        for r in 0..n_meas {
            ensure_finite("J", &[j[(r, c)]])?;
        }
    }
    let diag: Vec<f64> = (0..n_elem)
        .map(|c| (0..n_meas).map(|r| j[(r, c)] * j[(r, c)]).sum::<f64>())
        .collect();
    if let Some(k) = diag.iter().position(|&d| d == 0.0) {
        return Err(Error::arg(
            "J",
            format!("column {k} is zero: element {k} has no sensitivity, the weight is singular"),
        ));
    }
    let reg: Vec<f64> = diag.iter().map(|d| lam * d.powf(p)).collect();
    if let Some(k) = reg.iter().position(|r| !(r.is_finite() && *r > 0.0)) {
        return Err(Error::arg(
            "p",
            format!(
                "lam diag(J^T J)^p is {} at element {k} (over- or underflow)",
                reg[k]
            ),
        ));
    }
    let singular = |e| Error::Singular(format!("J^T J + lam diag(J^T J)^p: {e:?}"));
    if n_elem > n_meas {
        // (J R^-1 J^T + I) X = J R^-1, then H = X^T.
        let jr = Mat::from_fn(n_meas, n_elem, |r, c| j[(r, c)] / reg[c]);
        let mut g = Mat::<f64>::identity(n_meas, n_meas);
        faer::linalg::matmul::matmul(
            g.as_mut(),
            faer::Accum::Add,
            jr.as_ref(),
            j.transpose(),
            1.0,
            par,
        );
        let mut x = jr;
        llt_solve_in_place(g.as_ref(), x.as_mut(), par).map_err(singular)?;
        crate::simd::clear_upper_everywhere();
        Ok(x.transpose().to_owned())
    } else {
        let mut g = Mat::<f64>::zeros(n_elem, n_elem);
        faer::linalg::matmul::matmul(g.as_mut(), faer::Accum::Replace, j.transpose(), j, 1.0, par);
        for (k, r) in reg.iter().enumerate() {
            g[(k, k)] += r;
        }
        let mut h = j.transpose().to_owned();
        llt_solve_in_place(g.as_ref(), h.as_mut(), par).map_err(singular)?;
        crate::simd::clear_upper_everywhere();
        Ok(h)
    }
}

/// The parallelism for `jac_matrix` on (n_meas x E) J, given the pool's `par`: its cost
/// is about min(n_meas, E)^2 max(n_meas, E) multiply-adds.
pub fn par_for(n_meas: usize, n_elem: usize, par: Par) -> Par {
    let small = n_meas.min(n_elem);
    crate::threads::par_for_work(
        small
            .saturating_mul(small)
            .saturating_mul(n_meas.max(n_elem)),
        par,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::linalg::solvers::Solve;
    use faer::Side;

    fn dense_reference(j: &Mat<f64>, lam: f64, p: f64) -> Mat<f64> {
        let jtj = j.transpose() * j;
        let mut g = jtj.clone();
        for k in 0..g.nrows() {
            g[(k, k)] += lam * jtj[(k, k)].powf(p);
        }
        g.llt(Side::Lower).unwrap().solve(j.transpose())
    }

    #[test]
    fn both_branches_agree_with_the_normal_equations() {
        for (m, e) in [(12, 30), (30, 12)] {
            let j = Mat::from_fn(m, e, |r, c| {
                ((r * 31 + c * 17) % 13) as f64 - 6.0 + 0.1 * c as f64
            });
            let h = jac_matrix(j.as_ref(), 0.3, 0.5, Par::Seq).unwrap();
            let r = dense_reference(&j, 0.3, 0.5);
            let err = (&h - &r).norm_max() / r.norm_max();
            assert!(err < 1e-10, "{m}x{e}: {err}");
        }
    }
}
