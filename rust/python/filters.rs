//! Bindings for the Kalman filter and the online HMM tracker.

use super::sequences::PyTransition;
use super::*;

#[pyclass(name = "KalmanFilter", module = "eittrack_rs._core", frozen)]
pub struct PyKalmanFilter {
    pub(super) inner: kalman::KalmanFilter,
    n: usize,
}

#[pymethods]
impl PyKalmanFilter {
    #[new]
    #[pyo3(signature = (a, jac, q=1.0, r=1.0, max_steps=10_000))]
    fn new(
        py: Python<'_>,
        a: PyReadonlyArray2<'_, f64>,
        jac: PyReadonlyArray2<'_, f64>,
        q: f64,
        r: f64,
        max_steps: usize,
    ) -> PyResult<Self> {
        let (ar, ac) = a.as_array().dim();
        let (jr, jc) = jac.as_array().dim();
        let (av, jv) = (slice2(&a), slice2(&jac));
        let inner = py.detach(|| {
            kalman::KalmanFilter::new(mat_ref(&av, ar, ac), mat_ref(&jv, jr, jc), q, r, max_steps)
        })?;
        Ok(PyKalmanFilter { inner, n: jc })
    }

    #[getter]
    fn n_gains(&self) -> usize {
        self.inner.n_gains()
    }
    #[getter]
    fn converged(&self) -> bool {
        self.inner.converged()
    }
    fn gain<'py>(&self, py: Python<'py>, t: usize) -> Bound<'py, PyArray2<f64>> {
        mat_to_array2(py, self.inner.gain(t))
    }

    /// Filtered states x(t|t) for y of shape (B, T, n_meas): (B, T, n_states).
    fn filter<'py>(
        &self,
        py: Python<'py>,
        y: PyReadonlyArray3<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let (b, t, _) = y.as_array().dim();
        let n = self.n;
        let yv = c_slice(&y);
        let mut out = vec![0.0; b * t * n];
        py.detach(|| {
            self.inner
                .filter_batch(&yv, b, t, &mut out, |ti, x, share| {
                    share[ti * n..(ti + 1) * n].copy_from_slice(x);
                })
        })?;
        Ok(Array3::from_shape_vec((b, t, n), out)
            .map_err(|e| shape_err("output", e.to_string()))?
            .into_pyarray(py))
    }

    /// Per sequence and frame, the state index of the largest (sign = +1) or smallest
    /// (sign = -1) filtered value: (B, T) int64, without storing the states.
    fn filter_argmax<'py>(
        &self,
        py: Python<'py>,
        y: PyReadonlyArray3<'py, f64>,
        sign: f64,
    ) -> PyResult<Bound<'py, PyArray2<i64>>> {
        let (b, t, _) = y.as_array().dim();
        let yv = c_slice(&y);
        let mut out = vec![0i64; b * t];
        py.detach(|| {
            self.inner
                .filter_batch(&yv, b, t, &mut out, |ti, x, share| {
                    let (mut best, mut arg) = (f64::NEG_INFINITY, 0);
                    for (i, &v) in x.iter().enumerate() {
                        if sign * v > best {
                            best = sign * v;
                            arg = i;
                        }
                    }
                    share[ti] = arg as i64;
                })
        })?;
        Ok(Array2::from_shape_vec((b, t), out)
            .map_err(|e| shape_err("output", e.to_string()))?
            .into_pyarray(py))
    }
}

#[pyclass(name = "OnlineHmm", module = "eittrack_rs._core")]
pub struct PyOnlineHmm {
    inner: crate::hmm::online::OnlineHmm,
}

/// (frame, state, (mean x, mean y), spread).
pub type EstimateTuple = (usize, usize, (f64, f64), f64);

pub fn estimate_tuple(e: crate::hmm::online::Estimate) -> EstimateTuple {
    (e.frame, e.state, (e.mean[0], e.mean[1]), e.spread)
}

#[pymethods]
impl PyOnlineHmm {
    /// `kind` "paper" (weights = H, with log_pi, floor, sign) or "likelihood" (weights =
    /// unit dictionary rows, with variance).
    #[new]
    #[pyo3(signature = (transition, weights, kind, positions, lag, log_prior, log_pi=None, floor=1e-12, sign=1.0, variance=1.0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        transition: PyRef<'_, PyTransition>,
        weights: PyReadonlyArray2<'_, f64>,
        kind: &str,
        positions: PyReadonlyArray2<'_, f64>,
        lag: usize,
        log_prior: PyReadonlyArray1<'_, f64>,
        log_pi: Option<PyReadonlyArray1<'_, f64>>,
        floor: f64,
        sign: f64,
        variance: f64,
    ) -> PyResult<Self> {
        let model = match kind {
            "paper" => {
                let lp = log_pi
                    .as_ref()
                    .map(|a| slice1(a).into_owned())
                    .ok_or_else(|| {
                        shape_err("log_pi", "required for the paper's emission".into())
                    })?;
                crate::hmm::online::EmissionModel::Paper {
                    log_pi: lp,
                    floor,
                    sign,
                }
            }
            "likelihood" => crate::hmm::online::EmissionModel::Likelihood { variance },
            other => {
                return Err(shape_err(
                    "emission",
                    format!("expected 'paper' or 'likelihood', got {other:?}"),
                ))
            }
        };
        let (m, cols) = positions.as_array().dim();
        if cols != 2 {
            return Err(shape_err(
                "positions",
                format!("expected shape ({m}, 2), got ({m}, {cols})"),
            ));
        }
        let inner = crate::hmm::online::OnlineHmm::new(
            transition.inner.clone(),
            slice2(&weights).into_owned(),
            model,
            slice2(&positions).into_owned(),
            lag,
            slice1(&log_prior).into_owned(),
        )?;
        Ok(PyOnlineHmm { inner })
    }

    /// Returns ((frame, state, mean, spread), smoothed or None).
    fn update(
        &mut self,
        y: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<(EstimateTuple, Option<EstimateTuple>)> {
        let (f, s) = self.inner.update(&slice1(&y))?;
        Ok((estimate_tuple(f), s.map(estimate_tuple)))
    }

    fn flush(&mut self) -> Vec<EstimateTuple> {
        self.inner.flush().into_iter().map(estimate_tuple).collect()
    }

    #[pyo3(signature = (log_prior=None))]
    fn reset(&mut self, log_prior: Option<PyReadonlyArray1<'_, f64>>) -> PyResult<()> {
        Ok(self
            .inner
            .reset(log_prior.as_ref().map(|a| slice1(a).into_owned()))?)
    }

    #[getter]
    fn frames_seen(&self) -> usize {
        self.inner.frames_seen()
    }
    #[getter]
    fn log_likelihood(&self) -> f64 {
        self.inner.log_likelihood()
    }
}

/// A = (D + I)^-1 (S + I) (dense) from the neighbour transition.
#[pyfunction]
pub fn neighbour_state_matrix<'py>(
    py: Python<'py>,
    transition: PyRef<'py, PyTransition>,
) -> Bound<'py, PyArray2<f64>> {
    mat_to_array2(
        py,
        kalman::neighbour_state_matrix(&transition.inner).as_ref(),
    )
}
