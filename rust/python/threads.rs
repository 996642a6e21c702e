//! Bindings for the package's thread setting.

use super::*;
use pyo3::exceptions::PyTypeError;
use pyo3::types::{PyBool, PyInt};

/// Sets the number of threads every eittrack-rs kernel may use, for the whole package
/// (`None`: back to the default, the CPUs this process may run on). `n`: an int from 1
/// to 1024. The environment variable EITTRACK_NUM_THREADS sets it at import.
#[pyfunction]
#[pyo3(signature = (n))]
pub fn set_num_threads(n: &Bound<'_, PyAny>) -> PyResult<()> {
    if n.is_none() {
        return Ok(crate::threads::set_num_threads(None)?);
    }
    let shown = || n.repr().map_or_else(|_| "?".into(), |r| r.to_string());
    // bool is an int to Python, but True threads is a mistake, not 1.
    let v = match n.extract::<i64>() {
        Ok(v) if !n.is_instance_of::<PyBool>() => Some(v),
        _ if n.is_instance_of::<PyInt>() && !n.is_instance_of::<PyBool>() => None,
        _ => {
            return Err(PyTypeError::new_err(format!(
                "n: expected an int number of threads or None, got {}",
                shown()
            )))
        }
    };
    let n = v.and_then(|v| usize::try_from(v).ok()).ok_or_else(|| {
        Error::arg(
            "n",
            format!(
                "expected a number of threads from 1 to {}, got {}",
                crate::threads::MAX_THREADS,
                shown()
            ),
        )
    })?;
    Ok(crate::threads::set_num_threads(Some(n))?)
}

/// The number of threads eittrack-rs kernels may use (see `set_num_threads`).
#[pyfunction]
pub fn get_num_threads() -> usize {
    crate::threads::num_threads()
}
