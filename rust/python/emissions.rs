//! Bindings for the emissions: the paper's, the profiled likelihood, and et.track's cells.

use super::*;
use crate::hmm::emission::Span;

/// The paper's log-emissions (T x M) from reconstructions (T x M).
#[pyfunction]
pub fn paper_log_emission<'py>(
    py: Python<'py>,
    recon: PyReadonlyArray2<'py, f64>,
    log_pi: PyReadonlyArray1<'py, f64>,
    floor: f64,
    sign: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (t, m) = recon.as_array().dim();
    let (x, lp) = (slice2(&recon, "recon")?, slice1(&log_pi, "log_pi")?);
    let mut out = vec![0.0; t * m];
    py.detach(|| {
        crate::threads::run(|_| emission::paper_log_emission(&x, &mut out, m, &lp, floor, sign))
    })?;
    to_array2(py, out, t, m)
}

/// Profiled Gaussian log-likelihoods (T x M) of frames `y` (T x n) against unit-norm
/// dictionary rows `d` (M x n) with noise variance `variance`.
#[pyfunction]
pub fn profiled_log_likelihood<'py>(
    py: Python<'py>,
    y: PyReadonlyArray2<'py, f64>,
    d: PyReadonlyArray2<'py, f64>,
    variance: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (t, n) = y.as_array().dim();
    let (m, nd) = d.as_array().dim();
    let (yv, dv) = (slice2(&y, "y")?, slice2(&d, "d")?);
    crate::error::ensure_finite("y", &yv)?;
    crate::error::ensure_finite("d", &dv)?;
    crate::error::ensure_fits("y", crate::error::checked_count("y", &[t, m])?, 8)?;
    let out = py.detach(|| {
        crate::threads::run(|par| {
            let work = t.saturating_mul(m).saturating_mul(n);
            let par = crate::threads::par_for_work(work, par);
            emission::profiled_log_likelihood(
                mat_ref(&yv, t, n),
                mat_ref(&dv, m, nd),
                variance,
                par,
            )
        })
    })?;
    to_array2(py, out, t, m)
}

/// A dictionary's span from Python: (basis (r, n), the rows in it (M, r)).
type SpanArg<'py> = (PyReadonlyArray2<'py, f64>, PyReadonlyArray2<'py, f64>);

/// A [`SpanArg`]'s data, checked finite, with its shapes.
struct SpanViews<'a> {
    basis: (Cow<'a, [f64]>, (usize, usize)),
    reduced: (Cow<'a, [f64]>, (usize, usize)),
}

impl<'a> SpanViews<'a> {
    fn new(span: &'a Option<SpanArg<'_>>) -> PyResult<Option<Self>> {
        let Some((basis, reduced)) = span else {
            return Ok(None);
        };
        let (bv, rv) = (slice2(basis, "span")?, slice2(reduced, "span")?);
        crate::error::ensure_finite("span", &bv)?;
        crate::error::ensure_finite("span", &rv)?;
        Ok(Some(SpanViews {
            basis: (bv, basis.as_array().dim()),
            reduced: (rv, reduced.as_array().dim()),
        }))
    }

    fn span(&self) -> Span<'_> {
        let ((b, (r, n)), (d, (m, rr))) = (&self.basis, &self.reduced);
        Span {
            basis: mat_ref(b, *r, *n),
            reduced: mat_ref(d, *m, *rr),
        }
    }
}

/// The likelihood emission of frames `y` (T, n) against unit dictionary rows `d` (M, n):
/// (log-emissions (T, M), mismatch variance), with v = noise_var + mismatch_var and the
/// mismatch estimated from the frames' best-fit residual unless given (docs/likelihood.md).
/// `span` as in [`cell_emission`].
#[pyfunction]
#[pyo3(signature = (y, d, noise_var, mismatch_var=None, span=None))]
pub fn profiled_emission<'py>(
    py: Python<'py>,
    y: PyReadonlyArray2<'py, f64>,
    d: PyReadonlyArray2<'py, f64>,
    noise_var: f64,
    mismatch_var: Option<f64>,
    span: Option<SpanArg<'py>>,
) -> PyResult<(Bound<'py, PyArray2<f64>>, f64)> {
    let (t, n) = y.as_array().dim();
    let (m, nd) = d.as_array().dim();
    let (yv, dv) = (slice2(&y, "y")?, slice2(&d, "d")?);
    crate::error::ensure_finite("y", &yv)?;
    crate::error::ensure_finite("d", &dv)?;
    crate::error::ensure_fits("y", crate::error::checked_count("y", &[t, m])?, 8)?;
    let span = SpanViews::new(&span)?;
    let (out, mismatch) = py.detach(|| {
        crate::threads::run(|par| {
            let work = t.saturating_mul(m).saturating_mul(n);
            emission::profiled_emission(
                mat_ref(&yv, t, n),
                mat_ref(&dv, m, nd),
                noise_var,
                mismatch_var,
                span.as_ref().map(SpanViews::span),
                crate::threads::par_for_work(work, par),
            )
        })
    })?;
    Ok((to_array2(py, out, t, m)?, mismatch))
}

/// `et.track`'s emission (`hmm::cells::cell_emission`): frames `y` (T, n) against the
/// states' unit responses `d` (M, n) with their responses per unit area `scales` (M,),
/// grouped in cells of `cell_size` with log-weights `log_weights` (M,). Returns the cells'
/// log-emissions (T, M / cell_size), each state's share of its cell (T, M), the mismatch
/// variance, the amplitude prior (a0, spread) used or None (profiled), n_m (None when
/// `weight` is given) and the composite-likelihood weight. `span`: (basis (r, n), d in it
/// (M, r)), the dictionary's row space when r < n (`hmm::emission::Span`), for the projections.
#[pyfunction]
#[pyo3(signature = (y, d, scales, log_weights, cell_size, noise_var, mismatch_var=None, amplitude=None, weight=None, span=None))]
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
pub fn cell_emission<'py>(
    py: Python<'py>,
    y: PyReadonlyArray2<'py, f64>,
    d: PyReadonlyArray2<'py, f64>,
    scales: PyReadonlyArray1<'py, f64>,
    log_weights: PyReadonlyArray1<'py, f64>,
    cell_size: usize,
    noise_var: f64,
    mismatch_var: Option<f64>,
    amplitude: Option<(f64, f64)>,
    weight: Option<f64>,
    span: Option<SpanArg<'py>>,
) -> PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    f64,
    Option<(f64, f64)>,
    Option<f64>,
    f64,
)> {
    let (t, n) = y.as_array().dim();
    let (m, nd) = d.as_array().dim();
    if nd != n {
        return Err(shape_err("y", format!("expected {nd} columns, got {n}")));
    }
    if t == 0 {
        return Err(shape_err("y", "expected at least one frame".to_string()));
    }
    let (yv, dv) = (slice2(&y, "y")?, slice2(&d, "d")?);
    crate::error::ensure_finite("y", &yv)?;
    crate::error::ensure_finite("d", &dv)?;
    let cells =
        crate::hmm::cells::Cells::new(cell_size, slice1(&log_weights, "log_weights")?.to_vec())?;
    if cells.n_states() != m {
        return Err(shape_err(
            "log_weights",
            format!("expected one per state ({m}), got {}", cells.n_states()),
        ));
    }
    let scales = slice1(&scales, "scales")?.to_vec();
    crate::error::ensure_fits("y", crate::error::checked_count("y", &[t, m])?, 16)?;
    let span = SpanViews::new(&span)?;
    let em = py.detach(|| {
        crate::threads::run(|par| {
            let work = t.saturating_mul(m).saturating_mul(n);
            crate::hmm::cells::cell_emission(
                mat_ref(&yv, t, n),
                mat_ref(&dv, m, nd),
                &scales,
                &cells,
                noise_var,
                mismatch_var,
                amplitude,
                weight,
                span.as_ref().map(SpanViews::span),
                crate::threads::par_for_work(work, par),
            )
        })
    })?;
    let c = cells.n_cells();
    Ok((
        to_array2(py, em.log_emission, t, c)?,
        to_array2(py, em.within, t, m)?,
        em.mismatch,
        em.amplitude,
        em.mismatch_dof,
        em.weight,
    ))
}

/// The posterior of the children from the cells' marginals `gamma` (T, C) and each frame's
/// shares `within` (T, M) (`hmm::cells::cell_moments`): (means (T, 2), spreads (T,), the
/// children's marginals (T, M) when `marginals`, else None).
#[pyfunction]
#[pyo3(signature = (gamma, within, positions, log_weights, cell_size, marginals=false))]
#[allow(clippy::type_complexity)]
pub fn cell_moments<'py>(
    py: Python<'py>,
    gamma: PyReadonlyArray2<'py, f64>,
    within: PyReadonlyArray2<'py, f64>,
    positions: PyReadonlyArray2<'py, f64>,
    log_weights: PyReadonlyArray1<'py, f64>,
    cell_size: usize,
    marginals: bool,
) -> PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Option<Bound<'py, PyArray2<f64>>>,
)> {
    let cells =
        crate::hmm::cells::Cells::new(cell_size, slice1(&log_weights, "log_weights")?.to_vec())?;
    let (t, c) = gamma.as_array().dim();
    if within.as_array().dim() != (t, cells.n_states()) || c != cells.n_cells() {
        return Err(shape_err(
            "within",
            format!(
                "expected ({t}, {}) shares for ({t}, {}) cell marginals, got {:?} and ({t}, {c})",
                cells.n_states(),
                cells.n_cells(),
                within.as_array().dim()
            ),
        ));
    }
    let (g, w, p) = (
        slice2(&gamma, "gamma")?,
        slice2(&within, "within")?,
        slice2(&positions, "positions")?,
    );
    let (means, spreads, q) = py.detach(|| {
        crate::threads::run(|_| crate::hmm::cells::cell_moments(&cells, &g, &w, &p, marginals))
    })?;
    let m = cells.n_states();
    Ok((
        to_array2(py, means, t, 2)?,
        spreads.into_pyarray(py),
        q.map(|q| to_array2(py, q, t, m)).transpose()?,
    ))
}
