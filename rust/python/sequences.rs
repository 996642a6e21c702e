//! Bindings for transitions, Viterbi, forward-backward and the reconstruction of frames.

use super::model::PyMesh;
use super::*;
use crate::hmm::viterbi::check_log_table;

#[pyclass(name = "Transition", module = "eittrack_rs._core", frozen)]
pub struct PyTransition {
    pub(crate) inner: transition::Transition,
}

#[pymethods]
impl PyTransition {
    /// From scipy CSC arrays (P[i, j] = P(next = i | now = j)). `stationary`: the closed-form
    /// stationary distribution that `neighbour` and `gaussian` transitions carry, given back
    /// by a pickled one so that `stationary()` is the same to the bit.
    #[new]
    #[pyo3(signature = (n, indptr, indices, data, stationary=None))]
    fn new(
        py: Python<'_>,
        n: Count,
        indptr: PyReadonlyArray1<'_, i64>,
        indices: PyReadonlyArray1<'_, i64>,
        data: PyReadonlyArray1<'_, f64>,
        stationary: Option<PyReadonlyArray1<'_, f64>>,
    ) -> PyResult<Self> {
        let n = n.get("n")?;
        let (p, i) = (
            index_vec(&indptr, "indptr")?,
            index_vec(&indices, "indices")?,
        );
        let d = slice1(&data, "data")?;
        let w = stationary
            .as_ref()
            .map(|a| slice1(a, "stationary"))
            .transpose()?;
        let inner = py.detach(|| {
            let t = transition::Transition::from_csc(n, &p, &i, &d)?;
            match w {
                Some(w) => t.with_closed_form(w.into_owned()),
                None => Ok(t),
            }
        })?;
        Ok(PyTransition { inner })
    }

    #[staticmethod]
    fn neighbour(py: Python<'_>, mesh: PyRef<'_, PyMesh>) -> Self {
        let m = &mesh.inner;
        PyTransition {
            inner: py.detach(|| transition::Transition::neighbour(m)),
        }
    }

    #[staticmethod]
    #[pyo3(signature = (mesh, step, cutoff=3.0))]
    fn gaussian(py: Python<'_>, mesh: PyRef<'_, PyMesh>, step: f64, cutoff: f64) -> PyResult<Self> {
        let m = &mesh.inner;
        let inner = py.detach(|| transition::Transition::gaussian(m, step, cutoff))?;
        Ok(PyTransition { inner })
    }

    /// The constructor with the columns and the weight totals: the same matrix, the same
    /// stationary distribution.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>)> {
        let py = slf.py();
        let t = &slf.get().inner;
        let (p, i, d) = slf.get().csc(py);
        let w = t.closed_form().map(|w| PyArray1::from_slice(py, w));
        let args = (t.n_states(), p, i, d, w).into_pyobject(py)?;
        Ok((slf.get_type().into_any(), args))
    }

    /// The same matrix and weight totals.
    fn __eq__(&self, other: PyRef<'_, Self>) -> bool {
        let (a, b) = (&self.inner, &other.inner);
        a.n_states() == b.n_states() && a.csc() == b.csc() && a.closed_form() == b.closed_form()
    }

    fn __hash__(&self) -> u64 {
        let (p, i, d) = self.inner.csc();
        // Stored probabilities are > 0: no -0.0 to hash apart from 0.0.
        let bits: Vec<u64> = d.iter().map(|x| x.to_bits()).collect();
        content_hash((self.inner.n_states(), p, i, bits))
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

    /// log(P exp(log_p)): the predicted log-distribution (unnormalised as `log_p`; -inf
    /// where nothing arrives).
    fn predict_log<'py>(
        &self,
        py: Python<'py>,
        log_p: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let m = self.inner.n_states();
        let lp = slice1(&log_p, "log_p")?;
        if lp.len() != m {
            return Err(shape_err(
                "log_p",
                format!("expected {m} states, got {}", lp.len()),
            ));
        }
        check_log_table("log_p", &lp, m)?;
        if lp.iter().all(|&v| v == f64::NEG_INFINITY) {
            return Err(Error::arg("log_p", "expected at least one state > -inf").into());
        }
        let mut out = vec![0.0; m];
        py.detach(|| hmm::predict_log(&self.inner, &lp, &mut out));
        Ok(PyArray1::from_vec(py, out))
    }

    fn stationary<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let s = py.detach(|| self.inner.stationary())?;
        Ok(PyArray1::from_vec(py, s))
    }
}

/// The Gaussian motion model's geometry within a largest radius, built once: transitions
/// for any step with `cutoff * step <= radius` without a new neighbour search.
#[pyclass(name = "GaussianKernel", module = "eittrack_rs._core", frozen)]
pub struct PyGaussianKernel {
    inner: gaussian::GaussianKernel,
}

#[pymethods]
impl PyGaussianKernel {
    #[new]
    fn new(py: Python<'_>, mesh: PyRef<'_, PyMesh>, radius: f64) -> PyResult<Self> {
        let m = &mesh.inner;
        Ok(PyGaussianKernel {
            inner: py.detach(|| gaussian::GaussianKernel::new(m, radius))?,
        })
    }

    #[getter]
    fn n_states(&self) -> usize {
        self.inner.n_states()
    }

    #[getter]
    fn radius(&self) -> f64 {
        self.inner.radius()
    }

    /// `Transition.gaussian(mesh, step, cutoff)`, from the stored geometry.
    #[pyo3(signature = (step, cutoff=3.0))]
    fn transition(&self, py: Python<'_>, step: f64, cutoff: f64) -> PyResult<PyTransition> {
        Ok(PyTransition {
            inner: py.detach(|| self.inner.transition(step, cutoff))?,
        })
    }

    /// The annular walk of ring radius `shape` widths with the Gaussian's mean squared
    /// displacement (`shape` 0: `transition(step, cutoff)`).
    #[pyo3(signature = (step, shape, cutoff=3.0))]
    fn ring(&self, py: Python<'_>, step: f64, shape: f64, cutoff: f64) -> PyResult<PyTransition> {
        Ok(PyTransition {
            inner: py.detach(|| self.inner.ring(step, shape, cutoff))?,
        })
    }

    /// The forward log-likelihood of one sequence `log_emission` (T, M) under
    /// `ring(step, shape, cutoff)` for each of `steps` -> (len(steps),), in fused passes (the
    /// step search's first probes); `log_prior` (M,): the first state's, None: each walk's
    /// stationary distribution.
    #[pyo3(signature = (log_emission, steps, shape=0.0, cutoff=3.0, log_prior=None))]
    fn log_likelihoods<'py>(
        &self,
        py: Python<'py>,
        log_emission: PyReadonlyArray2<'py, f64>,
        steps: Vec<f64>,
        shape: f64,
        cutoff: f64,
        log_prior: Option<PyReadonlyArray1<'py, f64>>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        check_states(
            "log_emission",
            log_emission.shape()[1],
            self.inner.n_states(),
        )?;
        let le = slice2(&log_emission, "log_emission")?;
        let lp = log_prior
            .as_ref()
            .map(|a| slice1(a, "log_prior"))
            .transpose()?;
        let k = &self.inner;
        let lls = py.detach(|| k.log_likelihoods(&le, &steps, shape, cutoff, lp.as_deref()))?;
        Ok(PyArray1::from_vec(py, lls))
    }
}

/// The paper's closed-form stationary distribution of the neighbour rule.
#[pyfunction]
pub fn neighbour_stationary<'py>(
    py: Python<'py>,
    mesh: PyRef<'py, PyMesh>,
) -> Bound<'py, PyArray1<f64>> {
    let m = &mesh.inner;
    PyArray1::from_vec(py, py.detach(|| transition::neighbour_stationary(m)))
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
    let le = slice2(&log_emission, "log_emission")?;
    let lp = slice1(&log_prior, "log_prior")?;
    let tr = &transition.inner;
    let (path, score) = py.detach(|| crate::hmm::viterbi::viterbi(&le, tr, &lp))?;
    Ok((
        Array1::from_iter(path.into_iter().map(|v| v as i64)).into_pyarray(py),
        score,
    ))
}

/// A transition regrouped by blocks of source states for `viterbi` by branch and bound
/// (`hmm::viterbi_blocks`): the same paths as `viterbi`, faster on peaked messages.
#[pyclass(name = "BlockedTransition", module = "eittrack_rs._core", frozen)]
pub struct PyBlockedTransition {
    inner: crate::hmm::viterbi_blocks::BlockedTransition,
}

#[pymethods]
impl PyBlockedTransition {
    /// `blocks` (n_states,) int64: each state's block, in 0..n_states.
    #[new]
    fn new(
        py: Python<'_>,
        transition: PyRef<'_, PyTransition>,
        blocks: PyReadonlyArray1<'_, i64>,
    ) -> PyResult<Self> {
        let labels = index_vec(&blocks, "blocks")?;
        let tr = &transition.inner;
        let inner =
            py.detach(|| crate::hmm::viterbi_blocks::BlockedTransition::new(tr, &labels))?;
        Ok(PyBlockedTransition { inner })
    }

    #[getter]
    fn n_states(&self) -> usize {
        self.inner.n_states()
    }

    /// `viterbi(log_emission, transition, log_prior)`: the same path and log-probability.
    fn viterbi<'py>(
        &self,
        py: Python<'py>,
        log_emission: PyReadonlyArray2<'py, f64>,
        log_prior: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<(Bound<'py, PyArray1<i64>>, f64)> {
        let (le, lp) = hmm_inputs(&log_emission, self.inner.n_states(), &log_prior)?;
        let (path, score) = py.detach(|| self.inner.viterbi(&le, &lp))?;
        Ok((
            Array1::from_iter(path.into_iter().map(|v| v as i64)).into_pyarray(py),
            score,
        ))
    }
}

/// The log-emission table (.., M) checked against the transition's `n_states`, and it and
/// the log prior as contiguous slices: the inputs of every HMM kernel.
fn hmm_inputs<'a, D: numpy::ndarray::Dimension>(
    log_emission: &'a numpy::PyReadonlyArray<'_, f64, D>,
    n_states: usize,
    log_prior: &'a PyReadonlyArray1<'_, f64>,
) -> PyResult<(Cow<'a, [f64]>, Cow<'a, [f64]>)> {
    let m = log_emission.shape().last().copied().unwrap_or(0);
    check_states("log_emission", m, n_states)?;
    Ok((
        c_slice(log_emission, "log_emission")?,
        slice1(log_prior, "log_prior")?,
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
    let (b, t, _) = log_emission.as_array().dim();
    let (le, lp) = hmm_inputs(&log_emission, transition.inner.n_states(), &log_prior)?;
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
    let (le, lp) = hmm_inputs(&log_emission, transition.inner.n_states(), &log_prior)?;
    let tr = &transition.inner;
    let (post, ll) = py.detach(|| -> Result<_, Error> {
        if smooth {
            let p = scaled::posterior(&le, tr, &lp, &vec![0.0; 2 * m], true)?;
            Ok((p.marginals.unwrap_or_default(), p.log_likelihood))
        } else {
            scaled::filtered(&le, tr, &lp)
        }
    })?;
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
    let (means, _, lls, _) =
        posterior_batch(py, log_emission, transition, log_prior, positions, false)?;
    Ok((means, lls))
}

fn check_positions(positions: &PyReadonlyArray2<'_, f64>, m: usize) -> PyResult<()> {
    let got = positions.as_array().dim();
    if got != (m, 2) {
        return Err(shape_err(
            "positions",
            format!("expected shape ({m}, 2), got {got:?}"),
        ));
    }
    Ok(())
}

/// The smoothed posterior of B sequences sharing one transition and prior, in parallel:
/// log_emission (B, T, M), positions (M, 2) -> (means (B, T, 2), spread (B, T),
/// log-likelihoods (B,), marginals (B, T, M) when `marginals` else None). Scaled linear
/// space, log space only for a sequence that would underflow.
#[pyfunction]
#[pyo3(signature = (log_emission, transition, log_prior, positions, marginals=false))]
pub fn posterior_batch<'py>(
    py: Python<'py>,
    log_emission: PyReadonlyArray3<'py, f64>,
    transition: PyRef<'py, PyTransition>,
    log_prior: PyReadonlyArray1<'py, f64>,
    positions: PyReadonlyArray2<'py, f64>,
    marginals: bool,
) -> PyResult<(
    Bound<'py, PyArray3<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Option<Bound<'py, PyArray3<f64>>>,
)> {
    let (b, t, m) = log_emission.as_array().dim();
    let (le, lp) = hmm_inputs(&log_emission, transition.inner.n_states(), &log_prior)?;
    check_positions(&positions, m)?;
    let pos = slice2(&positions, "positions")?;
    crate::error::ensure_finite("positions", &pos)?;
    // Checked here too: an empty batch must not let a bad prior through.
    hmm::check_log_prior(&lp, m)?;
    let tr = &transition.inner;
    let posts = py.detach(|| {
        crate::threads::run(|_| scaled::posterior_batch(&le, b, tr, &lp, &pos, marginals))
    })?;
    let mut means = Vec::with_capacity(b * t * 2);
    let mut spread = Vec::with_capacity(b * t);
    let mut lls = Vec::with_capacity(b);
    let mut marg = Vec::with_capacity(if marginals { b * t * m } else { 0 });
    for p in posts {
        means.extend_from_slice(&p.means);
        spread.extend_from_slice(&p.spread);
        lls.push(p.log_likelihood);
        if let Some(g) = p.marginals {
            marg.extend_from_slice(&g);
        }
    }
    let shape3 = |v: Vec<f64>, k: usize| -> PyResult<Bound<'py, PyArray3<f64>>> {
        Ok(Array3::from_shape_vec((b, t, k), v)
            .map_err(|e| shape_err("output", e.to_string()))?
            .into_pyarray(py))
    };
    let marg = if marginals {
        Some(shape3(marg, m)?)
    } else {
        None
    };
    Ok((
        shape3(means, 2)?,
        to_array2(py, spread, b, t)?,
        PyArray1::from_vec(py, lls),
        marg,
    ))
}

/// The forward log-likelihood log p(y_1..T) of each of B sequences (B, T, M) -> (B,), in
/// parallel and in O(M) memory per sequence: the motion-step search's kernel.
#[pyfunction]
pub fn log_likelihood_batch<'py>(
    py: Python<'py>,
    log_emission: PyReadonlyArray3<'py, f64>,
    transition: PyRef<'py, PyTransition>,
    log_prior: PyReadonlyArray1<'py, f64>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let b = log_emission.as_array().dim().0;
    let (le, lp) = hmm_inputs(&log_emission, transition.inner.n_states(), &log_prior)?;
    let tr = &transition.inner;
    let lls =
        py.detach(|| crate::threads::run(|_| scaled::log_likelihood_batch(&le, b, tr, &lp)))?;
    Ok(PyArray1::from_vec(py, lls))
}

/// One forward step in place on `log_p` (the filtered log-distribution); returns
/// log p(y_t | past).
#[pyfunction]
pub fn forward_step(
    py: Python<'_>,
    transition: PyRef<'_, PyTransition>,
    mut log_p: numpy::PyReadwriteArray1<'_, f64>,
    log_em: PyReadonlyArray1<'_, f64>,
) -> PyResult<f64> {
    let m = transition.inner.n_states();
    let le = slice1(&log_em, "log_em")?;
    if !log_p.is_c_contiguous() {
        return Err(shape_err("log_p", "expected a C-contiguous array".into()));
    }
    let ps = log_p
        .as_slice_mut()
        .map_err(|_| shape_err("log_p", "expected a contiguous array".into()))?;
    for (arg, v) in [("log_p", &*ps), ("log_em", &*le)] {
        if v.len() != m {
            return Err(shape_err(
                arg,
                format!("expected {m} states, got {}", v.len()),
            ));
        }
        check_log_table(arg, v, m)?;
    }
    let tr = &transition.inner;
    let mut scratch = vec![0.0; 2 * m];
    Ok(py.detach(|| hmm::forward_step(tr, ps, &le, &mut scratch))?)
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
    let (hv, yv) = (slice2(&h, "h")?, slice2(&y, "y")?);
    crate::error::ensure_finite("h", &hv)?;
    crate::error::ensure_finite("y", &yv)?;
    // x^T (M x K, column-major) is x (K x M, row-major): the output needs no copy.
    let mut x = crate::error::try_filled("y", crate::error::checked_count("y", &[k, m])?, 0.0)?;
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
