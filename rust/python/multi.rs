//! Bindings of the K-target forward model (`fem::multi`).

use super::model::PyForwardModel;
use super::{c_slice, slice1, slice2, to_array2};
use crate::error::{checked_count, ensure_finite, ensure_fits, Error};
use crate::fem::multi::JointModel;
use crate::hmm::joint_fit::{fit_frames as fit_joint, Shapes};
use crate::hmm::mixture::Mixture;
use crate::hmm::one_more::{AmplitudePrior, Basis, TargetScan};
use numpy::ndarray::Array3;
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArray3, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

#[pyclass(name = "JointModel", module = "eittrack_rs._core", frozen)]
pub struct PyJointModel {
    inner: JointModel,
}

/// Element indices from int64, negative entries meaning "no target" (padding).
fn indices(arg: &str, v: &[i64], e: usize) -> PyResult<Vec<usize>> {
    v.iter()
        .map(|&x| {
            if x < 0 {
                Ok(usize::MAX)
            } else if (x as u64) < e as u64 {
                Ok(x as usize)
            } else {
                Err(Error::arg(
                    arg,
                    format!("element index {x} out of range for {e} elements"),
                )
                .into())
            }
        })
        .collect()
}

#[pymethods]
impl PyJointModel {
    #[new]
    fn new(
        py: Python<'_>,
        forward: PyRef<'_, PyForwardModel>,
        background: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<Self> {
        let b = slice1(&background, "background")?;
        let fwd = &forward.inner;
        let inner = py.detach(|| fwd.joint_model(&b))?;
        Ok(PyJointModel { inner })
    }

    #[getter]
    fn n_meas(&self) -> usize {
        self.inner.n_meas()
    }

    #[getter]
    fn n_elements(&self) -> usize {
        self.inner.n_elements()
    }

    /// (K, n_meas): each target's share of v(set at `target`) - v(background).
    fn contributions<'py>(
        &self,
        py: Python<'py>,
        set: Vec<i64>,
        target: f64,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        ensure_finite("target", &[target])?;
        let s = indices("set", &set, self.inner.n_elements())?;
        if s.contains(&usize::MAX) {
            return Err(Error::arg("set", "element indices must be >= 0").into());
        }
        let v = py.detach(|| self.inner.contributions_batch(&s, s.len().max(1), target))?;
        to_array2(py, v, s.len(), self.inner.n_meas())
    }

    /// (B, kmax, n_meas) for sets (B, kmax) int64, -1 for an empty slot (zero rows).
    fn contributions_batch<'py>(
        &self,
        py: Python<'py>,
        sets: PyReadonlyArray2<'py, i64>,
        target: f64,
    ) -> PyResult<Bound<'py, PyArray3<f64>>> {
        ensure_finite("target", &[target])?;
        let (b, k) = sets.as_array().dim();
        ensure_fits(
            "sets",
            checked_count("sets", &[b, k, self.inner.n_meas()])?,
            8,
        )?;
        let flat: Vec<i64> = sets.as_array().iter().copied().collect();
        let s = indices("sets", &flat, self.inner.n_elements())?;
        let n = self.inner.n_meas();
        let v = py.detach(|| self.inner.contributions_batch(&s, k, target))?;
        if k == 0 {
            return Ok(Array3::<f64>::zeros((b, 0, n)).into_pyarray(py));
        }
        Ok(Array3::from_shape_vec((b, k, n), v)
            .map_err(|e| Error::arg("output", e.to_string()))?
            .into_pyarray(py))
    }
}

/// The scan for one more target over the states' unit directions (`hmm::one_more`).
#[pyclass(name = "TargetScan", module = "eittrack_rs._core", frozen)]
pub struct PyTargetScan {
    inner: TargetScan,
}

#[pymethods]
impl PyTargetScan {
    /// `directions` (M, n): the states' unit single-target responses; `scales` (M,), their
    /// responses per unit of area, which an amplitude prior is stated in; `span` (r, n):
    /// orthonormal rows that the directions (and every basis scanned) lie in, whose
    /// coordinates the products are then taken in.
    #[new]
    #[pyo3(signature = (directions, scales=None, span=None))]
    fn new(
        directions: PyReadonlyArray2<'_, f64>,
        scales: Option<PyReadonlyArray1<'_, f64>>,
        span: Option<PyReadonlyArray2<'_, f64>>,
    ) -> PyResult<Self> {
        let n = directions.shape()[1];
        let d = slice2(&directions, "directions")?.into_owned();
        let sc = match &scales {
            Some(a) => Some(slice1(a, "scales")?.into_owned()),
            None => None,
        };
        let sp = match &span {
            Some(b) if b.shape()[1] != n => {
                return Err(Error::arg(
                    "span",
                    format!("expected {n} columns, got {}", b.shape()[1]),
                )
                .into())
            }
            Some(b) => Some(slice2(b, "span")?.into_owned()),
            None => None,
        };
        Ok(PyTargetScan {
            inner: TargetScan::new(d, n, sc, sp)?,
        })
    }

    /// (present (T, M), absent (T,)) for frames `y` (T, n), the others' fitted `signal`
    /// (T, n) and orthonormal `basis` (T, K, n), noise variance `sigma2`, the mismatch
    /// ratio's grid `rho2` (G,) and the mismatch's channels `dof`; with `prior` = (a0, s),
    /// present less what the target costs under it (`hmm::one_more::AmplitudePrior`);
    /// `ridge` (T, R, n): random-effect rows, each scaled by the root of its shrinkage factor
    /// (`hmm::one_more::Basis`).
    #[allow(clippy::too_many_arguments)] // the Python signature's
    #[pyo3(signature = (y, signal, basis, sigma2, rho2, dof, prior=None, ridge=None))]
    fn scan<'py>(
        &self,
        py: Python<'py>,
        y: PyReadonlyArray2<'py, f64>,
        signal: PyReadonlyArray2<'py, f64>,
        basis: PyReadonlyArray3<'py, f64>,
        sigma2: f64,
        rho2: PyReadonlyArray1<'py, f64>,
        dof: f64,
        prior: Option<(f64, f64)>,
        ridge: Option<PyReadonlyArray3<'py, f64>>,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>)> {
        let n = self.inner.n_meas();
        let (t, k, nb) = basis.as_array().dim();
        for (arg, shape) in [("y", y.shape()), ("signal", signal.shape())] {
            if shape != [t, n] {
                return Err(
                    Error::arg(arg, format!("expected shape ({t}, {n}), got {shape:?}")).into(),
                );
            }
        }
        if nb != n {
            return Err(Error::arg("basis", format!("expected {n} columns, got {nb}")).into());
        }
        let (yv, sv, bv) = (
            slice2(&y, "y")?,
            slice2(&signal, "signal")?,
            c_slice(&basis, "basis")?,
        );
        let (kr, rv) = match &ridge {
            None => (0, Default::default()),
            Some(r) => {
                let (tr, kr, nr) = r.as_array().dim();
                if (tr, nr) != (t, n) {
                    let got = (tr, kr, nr);
                    let want = format!("expected shape ({t}, R, {n}), got {got:?}");
                    return Err(Error::arg("ridge", want).into());
                }
                (kr, c_slice(r, "ridge")?)
            }
        };
        let mix = Mixture::new(sigma2, &slice1(&rho2, "rho2")?, n, dof)?;
        let p = prior
            .map(|(a0, s)| AmplitudePrior::new(a0, s))
            .transpose()?;
        let scan = &self.inner;
        let others = Basis {
            rows: &bv,
            k,
            ridge: &rv,
            kr,
        };
        let (present, absent) = py.detach(|| scan.scan(&yv, &sv, &others, &mix, p.as_ref()))?;
        Ok((
            to_array2(py, present, t, scan.n_states())?,
            PyArray1::from_vec(py, absent),
        ))
    }
}

/// The mixture's log-likelihood (`hmm::mixture::Mixture`) of residual energies `resid2`
/// with signal energies `signal2` (both (N,)), for frames of `n_meas` measurements.
#[pyfunction]
pub fn mixture_log_lik<'py>(
    py: Python<'py>,
    resid2: PyReadonlyArray1<'py, f64>,
    signal2: PyReadonlyArray1<'py, f64>,
    sigma2: f64,
    rho2: PyReadonlyArray1<'py, f64>,
    n_meas: usize,
    dof: f64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (r, s) = (slice1(&resid2, "resid2")?, slice1(&signal2, "signal2")?);
    if r.len() != s.len() {
        return Err(Error::arg(
            "signal2",
            format!(
                "expected {} values (one per resid2), got {}",
                r.len(),
                s.len()
            ),
        )
        .into());
    }
    ensure_finite("resid2", &r)?;
    ensure_finite("signal2", &s)?;
    let mix = Mixture::new(sigma2, &slice1(&rho2, "rho2")?, n_meas, dof)?;
    let mut out = vec![0.0; r.len()];
    mix.log_lik(&r, &s, &mut out);
    Ok(PyArray1::from_vec(py, out))
}

/// The joint model's fit of targets `states` (T, K; negative = none) to `frames` (T, n)
/// (`hmm::joint_fit`): their `contributions` (T, K, n) with non-negative amplitudes, then
/// the states' local `corrections` (M, L, n). Returns (signal (T, n), basis
/// (T, K (1 + L), n), amplitudes (T, K)).
#[pyfunction]
#[allow(clippy::type_complexity)] // three arrays, as the Python function returns them
pub fn fit_frames<'py>(
    py: Python<'py>,
    frames: PyReadonlyArray2<'py, f64>,
    states: PyReadonlyArray2<'py, i64>,
    contributions: PyReadonlyArray3<'py, f64>,
    corrections: PyReadonlyArray3<'py, f64>,
) -> PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray3<f64>>,
    Bound<'py, PyArray2<f64>>,
)> {
    let (t, n) = frames.as_array().dim();
    let k = states.as_array().dim().1;
    let (m, l, nc) = corrections.as_array().dim();
    if nc != n {
        return Err(Error::arg("corrections", format!("expected {n} columns, got {nc}")).into());
    }
    let shapes = Shapes { t, k, n, m, l };
    let (f, st) = (slice2(&frames, "frames")?, c_slice(&states, "states")?);
    let (c, corr) = (
        c_slice(&contributions, "contributions")?,
        c_slice(&corrections, "corrections")?,
    );
    let fit = py.detach(|| fit_joint(&f, &st, &c, &corr, &shapes))?;
    let basis = Array3::from_shape_vec((t, k * (1 + l), n), fit.basis)
        .map_err(|e| Error::arg("output", e.to_string()))?;
    Ok((
        to_array2(py, fit.signal, t, n)?,
        basis.into_pyarray(py),
        to_array2(py, fit.amplitudes, t, k)?,
    ))
}
