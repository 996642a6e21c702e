//! The Python extension `eittrack_rs._core`: the only module that knows pyo3 and numpy.
//! Arrays come in as read-only views (copied only when not C-contiguous), long kernels run
//! with the GIL released, and every core error becomes a `ValueError` subclass.
// The bindings return numpy tuples, whose types are long by nature.
#![allow(clippy::type_complexity)]

mod emissions;
mod filters;
mod model;
mod multi;
mod sequences;
mod simulated;
mod threads;

use crate::error::Error;
use crate::hmm::{emission, forward_backward as hmm, gaussian, scaled, transition};
use crate::{fem, kalman, mesh, protocol, reconstruct};
use faer::{MatRef, Par};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArray3, PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use std::borrow::Cow;
use std::hash::{Hash, Hasher};

create_exception!(
    _core,
    EitError,
    PyValueError,
    "Invalid input to an eittrack-rs kernel."
);
create_exception!(
    _core,
    SingularSystemError,
    EitError,
    "A linear system could not be factorised."
);

impl From<Error> for PyErr {
    fn from(e: Error) -> PyErr {
        match e {
            Error::Singular(_) => SingularSystemError::new_err(e.to_string()),
            _ => EitError::new_err(e.to_string()),
        }
    }
}

/// The array's elements in C order: borrowed when it is C-contiguous, else copied
/// (`as_slice` alone would also accept Fortran-ordered memory and misread it). The copy of
/// a strided view (e.g. `np.broadcast_to`) can be far larger than its memory: an error
/// when it cannot be allocated.
fn c_slice<'a, T: numpy::Element + Copy, D: numpy::ndarray::Dimension>(
    a: &'a numpy::PyReadonlyArray<'_, T, D>,
    arg: &str,
) -> PyResult<Cow<'a, [T]>> {
    match a.as_slice() {
        Ok(s) if a.is_c_contiguous() => Ok(Cow::Borrowed(s)),
        _ => {
            let mut v = Vec::new();
            v.try_reserve_exact(a.len()).map_err(|_| {
                shape_err(
                    arg,
                    format!(
                        "a C-ordered copy of shape {:?} cannot be allocated",
                        a.shape()
                    ),
                )
            })?;
            v.extend(a.as_array().iter().copied());
            Ok(Cow::Owned(v))
        }
    }
}

fn slice1<'a>(a: &'a PyReadonlyArray1<'_, f64>, arg: &str) -> PyResult<Cow<'a, [f64]>> {
    c_slice(a, arg)
}

fn slice2<'a>(a: &'a PyReadonlyArray2<'_, f64>, arg: &str) -> PyResult<Cow<'a, [f64]>> {
    c_slice(a, arg)
}

/// Non-negative int64 indices as `usize`, refusing negative ones by `arg`'s name.
fn index_vec<D: numpy::ndarray::Dimension>(
    a: &numpy::PyReadonlyArray<'_, i64, D>,
    arg: &str,
) -> PyResult<Vec<usize>> {
    c_slice(a, arg)?
        .iter()
        .map(|&v| {
            usize::try_from(v)
                .map_err(|_| shape_err(arg, format!("expected indices >= 0, got {v}")))
        })
        .collect()
}

/// A Python int taken as a size or an index. pyo3's `usize` conversion raises
/// `OverflowError` (neither a `ValueError` nor named) for a negative or huge int; this one
/// takes any int and leaves the range to [`Count::get`], which names the argument.
/// Anything but an int is still pyo3's `TypeError`, with the argument in its note.
pub struct Count(std::result::Result<usize, String>);

impl<'a, 'py> FromPyObject<'a, 'py> for Count {
    type Error = PyErr;

    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        let py = obj.py();
        match obj.extract::<i64>() {
            Ok(v) => {
                Ok(Count(usize::try_from(v).map_err(|_| {
                    format!("expected a non-negative integer, got {v}")
                })))
            }
            Err(e) if e.is_instance_of::<pyo3::exceptions::PyOverflowError>(py) => {
                let text = obj.str().map(|s| s.to_string()).unwrap_or_default();
                Ok(Count(Err(format!(
                    "expected a non-negative integer below 2**63, got {text}"
                ))))
            }
            Err(e) => Err(e),
        }
    }
}

impl Count {
    fn get(self, arg: &str) -> PyResult<usize> {
        self.0.map_err(|msg| shape_err(arg, msg))
    }
}

fn shape_err(arg: &str, msg: String) -> PyErr {
    Error::arg(arg, msg).into()
}

/// A row-major (rows, cols) vector as a numpy array, without a copy.
fn to_array2<T: numpy::Element>(
    py: Python<'_>,
    v: Vec<T>,
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'_, PyArray2<T>>> {
    Ok(Array2::from_shape_vec((rows, cols), v)
        .map_err(|e| shape_err("output", e.to_string()))?
        .into_pyarray(py))
}

fn mat_to_array2<'py>(py: Python<'py>, m: MatRef<'_, f64>) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((m.nrows(), m.ncols()), |(i, j)| m[(i, j)]).into_pyarray(py)
}

fn mat_ref<'a>(data: &'a [f64], rows: usize, cols: usize) -> MatRef<'a, f64> {
    MatRef::from_row_major_slice(data, rows, cols)
}

/// `__reduce__`'s answer for an object rebuilt by calling its type with `args`; a Python
/// subclass's instance `__dict__`, when it holds anything, comes along as the state.
fn reduce_by_constructor<'py>(
    obj: &Bound<'py, PyAny>,
    args: Bound<'py, PyTuple>,
) -> PyResult<Bound<'py, PyTuple>> {
    let cls = obj.get_type().into_any();
    match obj.getattr_opt("__dict__")? {
        Some(d) if d.len()? > 0 => PyTuple::new(obj.py(), [cls, args.into_any(), d]),
        _ => PyTuple::new(obj.py(), [cls, args.into_any()]),
    }
}

/// `__hash__` of an immutable object from the values its `__eq__` compares.
fn content_hash(v: impl Hash) -> u64 {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    v.hash(&mut h);
    h.finish()
}

fn check_states(arg: &str, got: usize, m: usize) -> PyResult<()> {
    if got != m {
        return Err(shape_err(
            arg,
            format!("expected {m} columns (one per state), got {got}"),
        ));
    }
    Ok(())
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("EitError", m.py().get_type::<EitError>())?;
    m.add(
        "SingularSystemError",
        m.py().get_type::<SingularSystemError>(),
    )?;
    m.add("DEFAULT_CONTACT_IMPEDANCE", fem::DEFAULT_CONTACT_IMPEDANCE)?;
    // Read once, at import: a bad value fails the import with an error naming the variable.
    crate::threads::configure_from_env()?;
    m.add_function(wrap_pyfunction!(threads::set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(threads::get_num_threads, m)?)?;
    m.add_class::<model::PyMesh>()?;
    m.add_class::<model::PyProtocol>()?;
    m.add_class::<model::PyForwardModel>()?;
    m.add_class::<multi::PyJointModel>()?;
    m.add_class::<multi::PyTargetScan>()?;
    m.add_class::<sequences::PyTransition>()?;
    m.add_class::<sequences::PyBlockedTransition>()?;
    m.add_class::<sequences::PyGaussianKernel>()?;
    m.add_class::<filters::PyKalmanFilter>()?;
    m.add_class::<filters::PyOnlineHmm>()?;
    m.add_function(wrap_pyfunction!(multi::mixture_log_lik, m)?)?;
    m.add_function(wrap_pyfunction!(multi::fit_frames, m)?)?;
    m.add_function(wrap_pyfunction!(model::ring_disk, m)?)?;
    m.add_function(wrap_pyfunction!(model::jac_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(sequences::neighbour_stationary, m)?)?;
    m.add_function(wrap_pyfunction!(sequences::viterbi, m)?)?;
    m.add_function(wrap_pyfunction!(sequences::viterbi_batch, m)?)?;
    m.add_function(wrap_pyfunction!(sequences::forward_backward, m)?)?;
    m.add_function(wrap_pyfunction!(sequences::forward_step, m)?)?;
    m.add_function(wrap_pyfunction!(sequences::posterior_mean_batch, m)?)?;
    m.add_function(wrap_pyfunction!(sequences::posterior_batch, m)?)?;
    m.add_function(wrap_pyfunction!(sequences::log_likelihood_batch, m)?)?;
    m.add_function(wrap_pyfunction!(emissions::profiled_emission, m)?)?;
    m.add_function(wrap_pyfunction!(emissions::cell_emission, m)?)?;
    m.add_function(wrap_pyfunction!(emissions::cell_moments, m)?)?;
    m.add_function(wrap_pyfunction!(emissions::paper_log_emission, m)?)?;
    m.add_function(wrap_pyfunction!(filters::neighbour_state_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(emissions::profiled_log_likelihood, m)?)?;
    m.add_function(wrap_pyfunction!(simulated::noisy_frames, m)?)?;
    m.add_function(wrap_pyfunction!(simulated::track_simulated, m)?)?;
    m.add_function(wrap_pyfunction!(sequences::reconstruct_frames, m)?)?;
    Ok(())
}
