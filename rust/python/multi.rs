//! Bindings of the K-target forward model (`fem::multi`).

use super::model::PyForwardModel;
use super::{slice1, to_array2};
use crate::error::{checked_count, ensure_finite, ensure_fits, Error};
use crate::fem::multi::JointModel;
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2};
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
