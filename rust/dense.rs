//! Dense symmetric positive definite solves with the parallelism chosen by the caller.
//! faer's `Mat::llt` and `Llt::solve` take its global parallelism (every thread of the
//! current rayon pool, or of rayon's global pool outside one); these take it explicitly.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::LltError;
use faer::linalg::cholesky::llt::{factor, solve};
use faer::{Conj, Mat, MatMut, MatRef, Par};

/// Solves A X = B in place (`rhs` holds B), A symmetric positive definite, of which only
/// the lower triangle is read.
pub fn llt_solve_in_place(
    a: MatRef<'_, f64>,
    rhs: MatMut<'_, f64>,
    par: Par,
) -> Result<(), LltError> {
    let n = a.nrows();
    let mut l = Mat::<f64>::zeros(n, n);
    l.copy_from_triangular_lower(a);
    let mut mem = MemBuffer::new(factor::cholesky_in_place_scratch::<f64>(
        n,
        par,
        Default::default(),
    ));
    factor::cholesky_in_place(
        l.as_mut(),
        Default::default(),
        par,
        MemStack::new(&mut mem),
        Default::default(),
    )?;
    let mut mem = MemBuffer::new(solve::solve_in_place_scratch::<f64>(n, rhs.ncols(), par));
    solve::solve_in_place_with_conj(l.as_ref(), Conj::No, rhs, par, MemStack::new(&mut mem));
    Ok(())
}

/// The dot product of two slices (over the shorter's length), summed in order.
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
