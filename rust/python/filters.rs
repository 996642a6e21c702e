//! Bindings for the Kalman filter and the online HMM tracker.

use super::sequences::PyTransition;
use super::*;
use crate::error::{checked_count, ensure_fits, try_filled};

#[pyclass(name = "KalmanFilter", module = "eittrack_rs._core", frozen)]
pub struct PyKalmanFilter {
    pub(super) inner: kalman::KalmanFilter,
    n: usize,
    /// The constructor's arguments (A and J row-major), for pickling.
    args: KalmanArgs,
}

struct KalmanArgs {
    a: Vec<f64>,
    jac: Vec<f64>,
    n_meas: usize,
    q: f64,
    r: f64,
    max_steps: usize,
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
        let args = KalmanArgs {
            a: av.into_owned(),
            jac: jv.into_owned(),
            n_meas: jr,
            q,
            r,
            max_steps,
        };
        Ok(PyKalmanFilter { inner, n: jc, args })
    }

    /// The constructor and its arguments: the rebuilt filter runs the same (sequential)
    /// covariance recursion again, so its gains are the same to the bit. They are not
    /// carried: n_gains of them can be far larger than A and J.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>)> {
        let py = slf.py();
        let k = &slf.get().args;
        let n = slf.get().n;
        let a = to_array2(py, k.a.clone(), n, n)?;
        let jac = to_array2(py, k.jac.clone(), k.n_meas, n)?;
        let args = (a, jac, k.q, k.r, k.max_steps).into_pyobject(py)?;
        Ok((slf.get_type().into_any(), args))
    }

    #[getter]
    fn max_steps(&self) -> usize {
        self.args.max_steps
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
                    share[ti] = crate::reconstruct::peak(x, sign) as i64;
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
    /// unit dictionary rows, with variance, and the amplitude prior (a0, spread) with the
    /// rows' responses per unit area `scales`, or None: profiled; times the composite-
    /// likelihood `weight`, `hmm::amplitude::StateEmission`). `transition` runs over
    /// cells of `cell_size` states with log-weights `log_weights` (`hmm::cells`; default:
    /// cells of one state), `weights` and `positions` over the states.
    #[new]
    #[pyo3(signature = (transition, weights, kind, positions, lag, log_prior, log_pi=None, floor=1e-12, sign=1.0, variance=1.0, amplitude=None, scales=None, cell_size=1, log_weights=None, weight=1.0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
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
        amplitude: Option<(f64, f64)>,
        scales: Option<PyReadonlyArray1<'_, f64>>,
        cell_size: usize,
        log_weights: Option<PyReadonlyArray1<'_, f64>>,
        weight: f64,
    ) -> PyResult<Self> {
        let cells = match log_weights {
            Some(w) => {
                crate::hmm::cells::Cells::new(cell_size, slice1(&w, "log_weights")?.into_owned())?
            }
            None if cell_size == 1 => {
                crate::hmm::cells::Cells::new(1, vec![0.0; transition.inner.n_states()])?
            }
            None => {
                return Err(shape_err(
                    "log_weights",
                    "required for cells of more than one state".into(),
                ))
            }
        };
        let m = cells.n_states();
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
        // The window holds lag + 1 frames of filtered marginals, emissions and shares (m
        // values each at most, plus the vectors' headers).
        let frame_bytes = 3 * (8 * m + std::mem::size_of::<Vec<f64>>());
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
            "likelihood" => {
                let amplitude = match (amplitude, scales) {
                    (None, _) => None,
                    (Some((a0, spread)), Some(sc)) => {
                        Some(crate::hmm::amplitude::AmplitudePrior::new(
                            &slice1(&sc, "scales")?,
                            a0,
                            spread,
                            variance,
                        )?)
                    }
                    (Some(_), None) => {
                        return Err(shape_err(
                            "scales",
                            "required with an amplitude prior".into(),
                        ))
                    }
                };
                crate::hmm::online::EmissionModel::Likelihood(
                    crate::hmm::amplitude::StateEmission::new(variance, amplitude, weight)?,
                )
            }
            other => {
                return Err(shape_err(
                    "emission",
                    format!("expected 'paper' or 'likelihood', got {other:?}"),
                ))
            }
        };
        let (tr, w, lp) = (
            &transition.inner,
            slice2(&weights, "weights")?,
            slice1(&log_prior, "log_prior")?,
        );
        let inner = py.detach(|| {
            crate::hmm::online::OnlineHmm::new(
                tr.clone(),
                w.into_owned(),
                model,
                pos_v.into_owned(),
                lag,
                lp.into_owned(),
                cells,
            )
        })?;
        Ok(PyOnlineHmm { inner })
    }

    /// The constructor with its arguments (the prior of the last `reset`), and the window
    /// and counters as the state (`__setstate__`): the rebuilt tracker continues exactly as
    /// this one would.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>, Bound<'py, PyTuple>)> {
        use crate::hmm::online::EmissionModel;
        let py = slf.py();
        let this = slf.try_borrow()?;
        let h = &this.inner;
        let (c, cells) = (h.transition().n_states(), h.cells());
        let m = cells.n_states();
        let transition = PyTransition {
            inner: h.transition().clone(),
        };
        let weights = to_array2(py, h.weights(), m, h.n_meas())?;
        let positions = to_array2(py, h.positions().to_vec(), m, 2)?;
        let (mut amplitude, mut scales, mut weight) = (None, None, 1.0);
        let (kind, log_pi, floor, sign, variance) = match h.model() {
            EmissionModel::Paper {
                log_pi,
                floor,
                sign,
            } => (
                "paper",
                Some(PyArray1::from_slice(py, log_pi)),
                *floor,
                *sign,
                1.0,
            ),
            EmissionModel::Likelihood(em) => {
                if let Some(a) = &em.amplitude {
                    amplitude = Some((a.a0, a.spread));
                    scales = Some(PyArray1::from_slice(py, &a.scales));
                }
                weight = em.weight;
                ("likelihood", None, 1e-12, 1.0, em.variance)
            }
        };
        // More arguments than pyo3 makes a tuple of directly.
        let args = PyTuple::new(
            py,
            [
                transition.into_pyobject(py)?.into_any(),
                weights.into_any(),
                kind.into_pyobject(py)?.into_any(),
                positions.into_any(),
                h.lag().into_pyobject(py)?.into_any(),
                PyArray1::from_slice(py, h.log_prior()).into_any(),
                log_pi.into_pyobject(py)?.into_any(),
                floor.into_pyobject(py)?.into_any(),
                sign.into_pyobject(py)?.into_any(),
                variance.into_pyobject(py)?.into_any(),
                amplitude.into_pyobject(py)?.into_any(),
                scales.into_pyobject(py)?.into_any(),
                cells.size.into_pyobject(py)?.into_any(),
                PyArray1::from_slice(py, &cells.log_weights).into_any(),
                weight.into_pyobject(py)?.into_any(),
            ],
        )?;
        let s = h.state();
        let w = s.alphas.len();
        let alphas = to_array2(py, s.alphas.concat(), w, c)?;
        let emissions = to_array2(py, s.emissions.concat(), w, c)?;
        let fine = s.withins.first().map_or(0, Vec::len);
        let withins = to_array2(py, s.withins.concat(), w, fine)?;
        let state = (alphas, emissions, withins, s.frame, s.log_likelihood).into_pyobject(py)?;
        Ok((slf.get_type().into_any(), args, state))
    }

    /// (alphas (W, C), emissions (W, C), shares (W, M or 0), frames seen, log-likelihood),
    /// as `__reduce__` gives them.
    fn __setstate__(
        &mut self,
        state: (
            PyReadonlyArray2<'_, f64>,
            PyReadonlyArray2<'_, f64>,
            PyReadonlyArray2<'_, f64>,
            usize,
            f64,
        ),
    ) -> PyResult<()> {
        let (alphas, emissions, withins, frame, log_likelihood) = state;
        let rows = |a: &PyReadonlyArray2<'_, f64>| -> Vec<Vec<f64>> {
            a.as_array()
                .rows()
                .into_iter()
                .map(|r| r.to_vec())
                .collect()
        };
        self.inner.restore(crate::hmm::online::OnlineState {
            alphas: rows(&alphas),
            emissions: rows(&emissions),
            withins: rows(&withins),
            frame,
            log_likelihood,
        })?;
        Ok(())
    }

    /// Returns ((frame, state, mean, spread), smoothed or None).
    fn update(
        &mut self,
        py: Python<'_>,
        y: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<(EstimateTuple, Option<EstimateTuple>)> {
        let y = slice1(&y, "y")?;
        let inner = &mut self.inner;
        let (f, s) = py.detach(|| inner.update(&y))?;
        Ok((estimate_tuple(f), s.map(estimate_tuple)))
    }

    fn flush(&mut self, py: Python<'_>) -> Vec<EstimateTuple> {
        let inner = &mut self.inner;
        let e = py.detach(|| inner.flush());
        e.into_iter().map(estimate_tuple).collect()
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
    let tr = &transition.inner;
    let n = tr.n_states();
    // The dense matrix, then its numpy copy.
    ensure_fits("transition", checked_count("transition", &[n, n, 2])?, 8)?;
    let v = py.detach(|| {
        let a = kalman::neighbour_state_matrix(tr);
        (0..n * n).map(|k| a[(k / n, k % n)]).collect()
    });
    to_array2(py, v, n, n)
}
