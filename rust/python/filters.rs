//! Bindings for the Kalman filter and the online HMM tracker.

use super::sequences::PyTransition;
use super::*;
use crate::error::{checked_count, ensure_fits, try_filled};

#[pyclass(name = "KalmanFilter", module = "eittrack_rs._core", frozen)]
pub struct PyKalmanFilter {
    pub(super) inner: kalman::KalmanFilter,
    n: usize,
}

#[pymethods]
impl PyKalmanFilter {
    #[new]
    #[pyo3(signature = (a, jac, q=1.0, r=1.0, max_steps=Count(Ok(10_000))))]
    #[pyo3(text_signature = "(a, jac, q=1.0, r=1.0, max_steps=10000)")]
    fn new(
        py: Python<'_>,
        a: PyReadonlyArray2<'_, f64>,
        jac: PyReadonlyArray2<'_, f64>,
        q: f64,
        r: f64,
        max_steps: Count,
    ) -> PyResult<Self> {
        let max_steps = max_steps.get("max_steps")?;
        let (ar, ac) = a.as_array().dim();
        let (jr, jc) = jac.as_array().dim();
        let (av, jv) = (slice2(&a, "a")?, slice2(&jac, "jac")?);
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
    fn gain<'py>(&self, py: Python<'py>, t: Count) -> PyResult<Bound<'py, PyArray2<f64>>> {
        Ok(mat_to_array2(py, self.inner.gain(t.get("t")?)))
    }

    /// Filtered states x(t|t) for y of shape (B, T, n_meas): (B, T, n_states).
    fn filter<'py>(
        &self,
        py: Python<'py>,
        y: PyReadonlyArray3<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let (b, t, _) = y.as_array().dim();
        let n = self.n;
        let yv = c_slice(&y, "y")?;
        let mut out = try_filled("y", checked_count("y", &[b, t, n])?, 0.0)?;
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
        emission::check_sign(sign)?;
        let (b, t, _) = y.as_array().dim();
        let yv = c_slice(&y, "y")?;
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

pub fn estimate_tuple(e: crate::hmm::online::Estimate) -> (usize, usize, (f64, f64)) {
    (e.frame, e.state, (e.mean[0], e.mean[1]))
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
        lag: Count,
        log_prior: PyReadonlyArray1<'_, f64>,
        log_pi: Option<PyReadonlyArray1<'_, f64>>,
        floor: f64,
        sign: f64,
        variance: f64,
    ) -> PyResult<Self> {
        let m = transition.inner.n_states();
        let lag = lag.get("lag")?;
        let (wr, wc) = weights.as_array().dim();
        if wr != m || wc == 0 {
            return Err(shape_err(
                "weights",
                format!("expected shape ({m}, n) with n >= 1, got ({wr}, {wc})"),
            ));
        }
        let (pr, pc) = positions.as_array().dim();
        if (pr, pc) != (m, 2) {
            return Err(shape_err(
                "positions",
                format!("expected shape ({m}, 2), got ({pr}, {pc})"),
            ));
        }
        let pos_v = slice2(&positions, "positions")?;
        crate::error::ensure_finite("positions", &pos_v)?;
        // The window holds lag + 1 frames of filtered marginals and emissions (m values
        // each, plus the two vectors' headers).
        let frame_bytes = 2 * (8 * m + std::mem::size_of::<Vec<f64>>());
        crate::error::ensure_fits("lag", lag.saturating_add(1), frame_bytes)?;
        let model = match kind {
            "paper" => {
                let lp = log_pi
                    .as_ref()
                    .map(|a| slice1(a, "log_pi").map(Cow::into_owned))
                    .transpose()?
                    .ok_or_else(|| {
                        shape_err("log_pi", "required for the paper's emission".into())
                    })?;
                crate::error::ensure_finite("log_pi", &lp)?;
                emission::check_sign(sign)?;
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
        let pos: Vec<[f64; 2]> = pos_v.chunks(2).map(|r| [r[0], r[1]]).collect();
        let inner = crate::hmm::online::OnlineHmm::new(
            transition.inner.clone(),
            slice2(&weights, "weights")?.into_owned(),
            model,
            pos,
            lag,
            slice1(&log_prior, "log_prior")?.into_owned(),
        )?;
        Ok(PyOnlineHmm { inner })
    }

    /// Returns ((frame, state, mean), smoothed or None).
    #[allow(clippy::type_complexity)]
    fn update(
        &mut self,
        y: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<(
        (usize, usize, (f64, f64)),
        Option<(usize, usize, (f64, f64))>,
    )> {
        let (f, s) = self.inner.update(&slice1(&y, "y")?)?;
        Ok((estimate_tuple(f), s.map(estimate_tuple)))
    }

    fn flush(&self) -> Vec<(usize, usize, (f64, f64))> {
        self.inner.flush().into_iter().map(estimate_tuple).collect()
    }

    #[pyo3(signature = (log_prior=None))]
    fn reset(&mut self, log_prior: Option<PyReadonlyArray1<'_, f64>>) -> PyResult<()> {
        let p = log_prior
            .as_ref()
            .map(|a| slice1(a, "log_prior"))
            .transpose()?;
        Ok(self.inner.reset(p.map(Cow::into_owned))?)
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
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let n = transition.inner.n_states();
    // The dense matrix, then its numpy copy.
    ensure_fits("transition", checked_count("transition", &[n, n, 2])?, 8)?;
    Ok(mat_to_array2(
        py,
        kalman::neighbour_state_matrix(&transition.inner).as_ref(),
    ))
}
