//! Bindings for transitions, Viterbi, forward-backward, emissions and simulation.

use super::model::PyMesh;
use super::*;

#[pyclass(name = "Transition", module = "eittrack_rs._core", frozen)]
pub struct PyTransition {
    pub(crate) inner: transition::Transition,
}

#[pymethods]
impl PyTransition {
    /// From scipy CSC arrays (P[i, j] = P(next = i | now = j)).
    #[new]
    fn new(
        n: usize,
        indptr: PyReadonlyArray1<'_, i64>,
        indices: PyReadonlyArray1<'_, i64>,
        data: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<Self> {
        let conv = |a: &PyReadonlyArray1<'_, i64>| -> PyResult<Vec<usize>> {
            a.as_array()
                .iter()
                .map(|&v| {
                    usize::try_from(v)
                        .map_err(|_| shape_err("transition", format!("negative index {v}")))
                })
                .collect()
        };
        let d = slice1(&data);
        Ok(PyTransition {
            inner: transition::Transition::from_csc(n, &conv(&indptr)?, &conv(&indices)?, &d)?,
        })
    }

    #[staticmethod]
    fn neighbour(mesh: PyRef<'_, PyMesh>) -> Self {
        PyTransition {
            inner: transition::Transition::neighbour(&mesh.inner),
        }
    }

    #[staticmethod]
    #[pyo3(signature = (mesh, step, cutoff=3.0))]
    fn gaussian(mesh: PyRef<'_, PyMesh>, step: f64, cutoff: f64) -> PyResult<Self> {
        Ok(PyTransition {
            inner: transition::Transition::gaussian(&mesh.inner, step, cutoff)?,
        })
    }

    #[getter]
    fn n_states(&self) -> usize {
        self.inner.n_states()
    }

    /// (indptr, indices, data) of the columns.
    fn csc<'py>(
        &self,
        py: Python<'py>,
    ) -> (
        Bound<'py, PyArray1<i64>>,
        Bound<'py, PyArray1<i64>>,
        Bound<'py, PyArray1<f64>>,
    ) {
        let (p, i, d) = self.inner.csc();
        let conv = |v: &[usize]| Array1::from_iter(v.iter().map(|&x| x as i64)).into_pyarray(py);
        (conv(p), conv(i), PyArray1::from_slice(py, d))
    }

    fn stationary<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let s = py.detach(|| self.inner.stationary())?;
        Ok(PyArray1::from_vec(py, s))
    }
}

/// The paper's closed-form stationary distribution of the neighbour rule.
#[pyfunction]
pub fn neighbour_stationary<'py>(
    py: Python<'py>,
    mesh: PyRef<'py, PyMesh>,
) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_vec(py, transition::neighbour_stationary(&mesh.inner))
}

#[pyfunction]
pub fn viterbi<'py>(
    py: Python<'py>,
    log_emission: PyReadonlyArray2<'py, f64>,
    transition: PyRef<'py, PyTransition>,
    log_prior: PyReadonlyArray1<'py, f64>,
) -> PyResult<(Bound<'py, PyArray1<i64>>, f64)> {
    check_states(
        "log_emission",
        log_emission.as_array().ncols(),
        transition.inner.n_states(),
    )?;
    let le = slice2(&log_emission);
    let lp = slice1(&log_prior);
    let tr = &transition.inner;
    let (path, score) = py.detach(|| crate::hmm::viterbi::viterbi(&le, tr, &lp))?;
    Ok((
        Array1::from_iter(path.into_iter().map(|v| v as i64)).into_pyarray(py),
        score,
    ))
}

/// Viterbi paths for B independent sequences sharing one transition and prior:
/// `log_emission` (B, T, M) -> (paths (B, T), log-probabilities (B,)): groups of sequences
/// in lockstep on rayon's threads.
#[pyfunction]
pub fn viterbi_batch<'py>(
    py: Python<'py>,
    log_emission: PyReadonlyArray3<'py, f64>,
    transition: PyRef<'py, PyTransition>,
    log_prior: PyReadonlyArray1<'py, f64>,
) -> PyResult<(Bound<'py, PyArray2<i64>>, Bound<'py, PyArray1<f64>>)> {
    let (b, t, m) = log_emission.as_array().dim();
    check_states("log_emission", m, transition.inner.n_states())?;
    let le = c_slice(&log_emission);
    let lp = slice1(&log_prior);
    let tr = &transition.inner;
    let mut states = vec![0usize; b * t];
    let mut scores = vec![0.0; b];
    py.detach(|| {
        crate::hmm::viterbi_lanes::viterbi_batch(&le, b, tr, &lp, &mut states, &mut scores)
    })?;
    let paths = states.into_iter().map(|k| k as i64).collect();
    Ok((to_array2(py, paths, b, t)?, PyArray1::from_vec(py, scores)))
}

/// Posterior marginals (filtered if `smooth` is false) and the sequence log-likelihood.
#[pyfunction]
#[pyo3(signature = (log_emission, transition, log_prior, smooth=true))]
pub fn forward_backward<'py>(
    py: Python<'py>,
    log_emission: PyReadonlyArray2<'py, f64>,
    transition: PyRef<'py, PyTransition>,
    log_prior: PyReadonlyArray1<'py, f64>,
    smooth: bool,
) -> PyResult<(Bound<'py, PyArray2<f64>>, f64)> {
    let (t, m) = log_emission.as_array().dim();
    check_states("log_emission", m, transition.inner.n_states())?;
    let le = slice2(&log_emission);
    let lp = slice1(&log_prior);
    let tr = &transition.inner;
    let (post, ll) = py.detach(|| hmm::marginals(&le, tr, &lp, smooth))?;
    Ok((to_array2(py, post, t, m)?, ll))
}

/// Posterior-mean positions for B sequences: log_emission (B, T, M) and state positions
/// (M, 2) -> (B, T, 2) and the log-likelihoods (B,); sequences in parallel.
#[pyfunction]
pub fn posterior_mean_batch<'py>(
    py: Python<'py>,
    log_emission: PyReadonlyArray3<'py, f64>,
    transition: PyRef<'py, PyTransition>,
    log_prior: PyReadonlyArray1<'py, f64>,
    positions: PyReadonlyArray2<'py, f64>,
) -> PyResult<(Bound<'py, PyArray3<f64>>, Bound<'py, PyArray1<f64>>)> {
    use rayon::prelude::*;
    let (b, t, m) = log_emission.as_array().dim();
    check_states("log_emission", m, transition.inner.n_states())?;
    if positions.as_array().dim() != (m, 2) {
        return Err(shape_err("positions", format!("expected shape ({m}, 2)")));
    }
    let le = c_slice(&log_emission);
    let lp = slice1(&log_prior);
    let pos = slice2(&positions);
    let tr = &transition.inner;
    let mut out = vec![0.0; b * t * 2];
    let mut lls = vec![0.0; b];
    py.detach(|| -> Result<(), Error> {
        if b == 0 || t == 0 {
            return Ok(());
        }
        // One sequence per task on the package's threads.
        crate::threads::run(|_| {
            out.par_chunks_mut(t * 2)
                .zip(lls.par_iter_mut())
                .zip(le.par_chunks(t * m))
                .try_for_each(|((o, ll), l)| {
                    let (post, v) = hmm::marginals(l, tr, &lp, true)?;
                    *ll = v;
                    for (row, c) in post.chunks(m).zip(o.chunks_mut(2)) {
                        c[0] = row.iter().zip(pos.chunks(2)).map(|(p, q)| p * q[0]).sum();
                        c[1] = row.iter().zip(pos.chunks(2)).map(|(p, q)| p * q[1]).sum();
                    }
                    Ok(())
                })
        })
    })?;
    Ok((
        Array3::from_shape_vec((b, t, 2), out)
            .map_err(|e| shape_err("output", e.to_string()))?
            .into_pyarray(py),
        PyArray1::from_vec(py, lls),
    ))
}

/// One forward step in place on `log_p` (the filtered log-distribution); returns
/// log p(y_t | past).
#[pyfunction]
pub fn forward_step(
    transition: PyRef<'_, PyTransition>,
    mut log_p: numpy::PyReadwriteArray1<'_, f64>,
    log_em: PyReadonlyArray1<'_, f64>,
) -> PyResult<f64> {
    let m = transition.inner.n_states();
    let le = slice1(&log_em);
    if !log_p.is_c_contiguous() {
        return Err(shape_err("log_p", "expected a C-contiguous array".into()));
    }
    let ps = log_p
        .as_slice_mut()
        .map_err(|_| shape_err("log_p", "expected a contiguous array".into()))?;
    if ps.len() != m || le.len() != m {
        return Err(shape_err("log_em", format!("expected {m} states")));
    }
    let mut scratch = vec![0.0; 2 * m];
    Ok(hmm::forward_step(&transition.inner, ps, &le, &mut scratch)?)
}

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
    let (x, lp) = (slice2(&recon), slice1(&log_pi));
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
    let (yv, dv) = (slice2(&y), slice2(&d));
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

/// Frames per task of `reconstruct_frames`: a sequential product of some milliseconds.
const FRAMES_PER_TASK: usize = 512;

/// x = y H^T for frames y (K, n) and H (M, n): (K, M). Blocks of `FRAMES_PER_TASK` frames
/// are independent products, shared out over the package's threads.
#[pyfunction]
pub fn reconstruct_frames<'py>(
    py: Python<'py>,
    h: PyReadonlyArray2<'py, f64>,
    y: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    use rayon::prelude::*;
    let (m, n) = h.as_array().dim();
    let (k, ny) = y.as_array().dim();
    if ny != n {
        return Err(shape_err("y", format!("expected {n} columns, got {ny}")));
    }
    let (hv, yv) = (slice2(&h), slice2(&y));
    // x^T (M x K, column-major) is x (K x M, row-major): the output needs no copy.
    let mut x = vec![0.0; k * m];
    let block = |(xb, yb): (&mut [f64], &[f64])| {
        let kb = yb.len() / n.max(1);
        faer::linalg::matmul::matmul(
            faer::MatMut::from_column_major_slice_mut(xb, m, kb),
            faer::Accum::Replace,
            mat_ref(&hv, m, n),
            faer::MatRef::from_column_major_slice(yb, n, kb),
            1.0,
            Par::Seq,
        );
        crate::simd::clear_upper();
    };
    if m > 0 && n > 0 && k > 0 {
        py.detach(|| {
            let (xs, ys) = (FRAMES_PER_TASK * m, FRAMES_PER_TASK * n);
            if k <= FRAMES_PER_TASK {
                block((&mut x, &yv));
                Ok(())
            } else {
                crate::threads::run(|_| {
                    x.par_chunks_mut(xs).zip(yv.par_chunks(ys)).for_each(block);
                    Ok(())
                })
            }
        })?;
    }
    to_array2(py, x, k, m)
}
