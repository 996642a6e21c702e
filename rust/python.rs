//! The Python extension `eittrack_rs._core`: the only module that knows pyo3 and numpy.
//! Arrays come in as read-only views (copied only when not C-contiguous), long kernels run
//! with the GIL released, and every core error becomes a `ValueError` subclass.
// The bindings return numpy tuples, whose types are long by nature.
#![allow(clippy::type_complexity)]

use crate::error::Error;
use crate::{emission, fem, hmm, kalman, mesh, protocol, reconstruct, transition};
use faer::{MatRef, Par};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArray3, PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::borrow::Cow;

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
/// (`as_slice` alone would also accept Fortran-ordered memory and misread it).
fn c_slice<'a, T: numpy::Element + Copy, D: numpy::ndarray::Dimension>(
    a: &'a numpy::PyReadonlyArray<'_, T, D>,
) -> Cow<'a, [T]> {
    match a.as_slice() {
        Ok(s) if a.is_c_contiguous() => Cow::Borrowed(s),
        _ => Cow::Owned(a.as_array().iter().copied().collect()),
    }
}

fn slice1<'a>(a: &'a PyReadonlyArray1<'_, f64>) -> Cow<'a, [f64]> {
    c_slice(a)
}

fn slice2<'a>(a: &'a PyReadonlyArray2<'_, f64>) -> Cow<'a, [f64]> {
    c_slice(a)
}

fn shape_err(arg: &str, msg: String) -> PyErr {
    Error::arg(arg, msg).into()
}

fn to_array2(
    py: Python<'_>,
    v: Vec<f64>,
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'_, PyArray2<f64>>> {
    Ok(Array2::from_shape_vec((rows, cols), v)
        .map_err(|e| shape_err("output", e.to_string()))?
        .into_pyarray(py))
}

fn mat_to_array2<'py>(py: Python<'py>, m: MatRef<'_, f64>) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((m.nrows(), m.ncols()), |(i, j)| m[(i, j)]).into_pyarray(py)
}

#[pyclass(name = "Mesh", subclass, module = "eittrack_rs._core", frozen)]
pub struct PyMesh {
    pub inner: mesh::Mesh,
}

#[pymethods]
impl PyMesh {
    #[new]
    fn new(
        nodes: PyReadonlyArray2<'_, f64>,
        elements: PyReadonlyArray2<'_, i64>,
        electrodes: Vec<Vec<i64>>,
    ) -> PyResult<Self> {
        let nd = nodes.as_array();
        if nd.ncols() != 2 {
            return Err(shape_err(
                "nodes",
                format!("expected shape (N, 2), got (N, {})", nd.ncols()),
            ));
        }
        let el = elements.as_array();
        if el.ncols() != 3 {
            return Err(shape_err(
                "elements",
                format!("expected shape (E, 3), got (E, {})", el.ncols()),
            ));
        }
        let idx = |arg: &str, v: i64| -> PyResult<usize> {
            usize::try_from(v)
                .map_err(|_| shape_err(arg, format!("expected non-negative indices, got {v}")))
        };
        let nodes_v = nd.rows().into_iter().map(|r| [r[0], r[1]]).collect();
        let elems_v = el
            .rows()
            .into_iter()
            .map(|r| {
                Ok([
                    idx("elements", r[0])?,
                    idx("elements", r[1])?,
                    idx("elements", r[2])?,
                ])
            })
            .collect::<PyResult<Vec<_>>>()?;
        let elec_v = electrodes
            .into_iter()
            .map(|e| e.into_iter().map(|v| idx("electrodes", v)).collect())
            .collect::<PyResult<Vec<_>>>()?;
        Ok(PyMesh {
            inner: mesh::Mesh::new(nodes_v, elems_v, elec_v)?,
        })
    }

    #[getter]
    fn n_elements(&self) -> usize {
        self.inner.n_elements()
    }
    #[getter]
    fn n_nodes(&self) -> usize {
        self.inner.n_nodes()
    }
    #[getter]
    fn n_electrodes(&self) -> usize {
        self.inner.n_electrodes()
    }
    /// How many clockwise triangles were re-ordered to counter-clockwise on input.
    #[getter]
    fn n_reoriented(&self) -> usize {
        self.inner.n_reoriented()
    }
    #[getter]
    fn nodes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let v = self.inner.nodes().iter().flatten().copied().collect();
        to_array2(py, v, self.inner.n_nodes(), 2)
    }
    #[getter]
    fn elements<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        let e = self.inner.elements();
        Array2::from_shape_fn((e.len(), 3), |(i, j)| e[i][j] as i64).into_pyarray(py)
    }
    #[getter]
    fn electrodes<'py>(&self, py: Python<'py>) -> Vec<Bound<'py, PyArray1<i64>>> {
        self.inner
            .electrodes()
            .iter()
            .map(|e| Array1::from_iter(e.iter().map(|&v| v as i64)).into_pyarray(py))
            .collect()
    }
    #[getter]
    fn centroids<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let v = self.inner.centroids().into_iter().flatten().collect();
        to_array2(py, v, self.inner.n_elements(), 2)
    }
    #[getter]
    fn areas<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.areas())
    }
    #[getter]
    fn boundary_edges<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        let b = self.inner.boundary_edges();
        Array2::from_shape_fn((b.len(), 2), |(i, j)| b[i][j] as i64).into_pyarray(py)
    }
    /// Element adjacency (shares an edge or a node) as CSR (indptr, indices).
    fn adjacency_csr<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<i64>>) {
        let adj = self.inner.adjacency();
        let mut ptr = vec![0i64];
        let mut idx = Vec::new();
        for a in &adj {
            idx.extend(a.iter().map(|&v| v as i64));
            ptr.push(idx.len() as i64);
        }
        (PyArray1::from_vec(py, ptr), PyArray1::from_vec(py, idx))
    }
}

/// A structured disk mesh of 6 n_rings^2 triangles (for large benchmarks and convergence).
#[pyfunction]
fn ring_disk(n_rings: usize, n_electrodes: usize) -> PyResult<PyMesh> {
    Ok(PyMesh {
        inner: mesh::ring_disk(n_rings, n_electrodes)?,
    })
}

#[pyclass(name = "Protocol", subclass, module = "eittrack_rs._core", frozen)]
pub struct PyProtocol {
    pub inner: protocol::Protocol,
}

#[pymethods]
impl PyProtocol {
    #[new]
    #[pyo3(signature = (drive_pairs, meas_pairs, n_electrodes=None))]
    fn new(
        drive_pairs: Vec<[i64; 2]>,
        meas_pairs: Vec<Vec<[i64; 2]>>,
        n_electrodes: Option<usize>,
    ) -> PyResult<Self> {
        let conv = |arg: &str, p: [i64; 2]| -> PyResult<[usize; 2]> {
            let f = |v: i64| {
                usize::try_from(v).map_err(|_| {
                    shape_err(arg, format!("expected electrode indices >= 0, got {v}"))
                })
            };
            Ok([f(p[0])?, f(p[1])?])
        };
        let drive = drive_pairs
            .into_iter()
            .map(|p| conv("drive_pairs", p))
            .collect::<PyResult<Vec<_>>>()?;
        let meas = meas_pairs
            .into_iter()
            .map(|ms| {
                ms.into_iter()
                    .map(|p| conv("meas_pairs", p))
                    .collect::<PyResult<Vec<_>>>()
            })
            .collect::<PyResult<Vec<_>>>()?;
        let max = drive
            .iter()
            .chain(meas.iter().flatten())
            .flatten()
            .copied()
            .max()
            .unwrap_or(0);
        let l = n_electrodes.unwrap_or(max + 1);
        Ok(PyProtocol {
            inner: protocol::Protocol::new(l, drive, meas)?,
        })
    }

    /// pyEIT's `protocol.create(n_el, dist_exc, step_meas, parser_meas="std")`.
    #[staticmethod]
    fn pyeit_std(n_electrodes: usize, dist_exc: usize, step_meas: usize) -> PyResult<Self> {
        Ok(PyProtocol {
            inner: protocol::Protocol::pyeit_std(n_electrodes, dist_exc, step_meas)?,
        })
    }

    #[getter]
    fn n_meas(&self) -> usize {
        self.inner.n_meas()
    }
    #[getter]
    fn n_electrodes(&self) -> usize {
        self.inner.n_electrodes()
    }
    #[getter]
    fn drive_pairs<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        let d = self.inner.drive();
        Array2::from_shape_fn((d.len(), 2), |(i, j)| d[i][j] as i64).into_pyarray(py)
    }
    #[getter]
    fn meas_pairs<'py>(&self, py: Python<'py>) -> Vec<Bound<'py, PyArray2<i64>>> {
        self.inner
            .meas()
            .iter()
            .map(|m| Array2::from_shape_fn((m.len(), 2), |(i, j)| m[i][j] as i64).into_pyarray(py))
            .collect()
    }
    /// Every measurement row as (a, b, n, m): drive a -> b, read U_n - U_m.
    fn rows<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        let r: Vec<[usize; 4]> = self.inner.rows().collect();
        Array2::from_shape_fn((r.len(), 4), |(i, j)| r[i][j] as i64).into_pyarray(py)
    }
}

#[pyclass(name = "ForwardModel", subclass, module = "eittrack_rs._core", frozen)]
pub struct PyForwardModel {
    inner: fem::ForwardModel,
}

#[pymethods]
impl PyForwardModel {
    #[new]
    #[pyo3(signature = (mesh, protocol, contact_impedance=None))]
    fn new(
        mesh: PyRef<'_, PyMesh>,
        protocol: PyRef<'_, PyProtocol>,
        contact_impedance: Option<PyReadonlyArray1<'_, f64>>,
    ) -> PyResult<Self> {
        let z = contact_impedance.as_ref().map(slice1);
        let inner =
            fem::ForwardModel::new(mesh.inner.clone(), protocol.inner.clone(), z.as_deref())?;
        Ok(PyForwardModel { inner })
    }

    #[getter]
    fn n_meas(&self) -> usize {
        self.inner.n_meas()
    }

    fn solve<'py>(
        &self,
        py: Python<'py>,
        sigma: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let s = slice1(&sigma);
        let v = py.detach(|| self.inner.solve(&s))?;
        Ok(PyArray1::from_vec(py, v))
    }

    #[pyo3(signature = (sigmas, threads=2))]
    fn solve_many<'py>(
        &self,
        py: Python<'py>,
        sigmas: PyReadonlyArray2<'py, f64>,
        threads: usize,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let k = sigmas.as_array().nrows();
        let s = slice2(&sigmas);
        let v = py.detach(|| self.inner.solve_many(&s, threads))?;
        to_array2(py, v, k, self.inner.n_meas())
    }

    fn jacobian<'py>(
        &self,
        py: Python<'py>,
        sigma: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let s = slice1(&sigma);
        let v = py.detach(|| self.inner.jacobian(&s))?;
        to_array2(py, v, self.inner.n_meas(), self.inner.mesh().n_elements())
    }

    fn dictionary<'py>(
        &self,
        py: Python<'py>,
        background: PyReadonlyArray1<'py, f64>,
        target: f64,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let b = slice1(&background);
        let v = py.detach(|| self.inner.dictionary(&b, target))?;
        to_array2(py, v, self.inner.mesh().n_elements(), self.inner.n_meas())
    }
}

fn mat_ref<'a>(data: &'a [f64], rows: usize, cols: usize) -> MatRef<'a, f64> {
    MatRef::from_row_major_slice(data, rows, cols)
}

#[pyfunction]
#[pyo3(signature = (jac, lam, p=0.5))]
fn jac_matrix<'py>(
    py: Python<'py>,
    jac: PyReadonlyArray2<'py, f64>,
    lam: f64,
    p: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (r, c) = jac.as_array().dim();
    let j = slice2(&jac);
    let h = py.detach(|| reconstruct::jac_matrix(mat_ref(&j, r, c), lam, p, Par::rayon(0)))?;
    Ok(mat_to_array2(py, h.as_ref()))
}

#[pyclass(name = "Transition", module = "eittrack_rs._core", frozen)]
pub struct PyTransition {
    inner: transition::Transition,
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
fn neighbour_stationary<'py>(
    py: Python<'py>,
    mesh: PyRef<'py, PyMesh>,
) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_vec(py, transition::neighbour_stationary(&mesh.inner))
}

#[pyfunction]
fn viterbi<'py>(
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
    let (path, score) = py.detach(|| crate::viterbi::viterbi(&le, tr, &lp))?;
    Ok((
        Array1::from_iter(path.into_iter().map(|v| v as i64)).into_pyarray(py),
        score,
    ))
}

/// Viterbi paths for B independent sequences sharing one transition and prior:
/// `log_emission` (B, T, M) -> (paths (B, T), log-probabilities (B,)), split over threads.
#[pyfunction]
#[pyo3(signature = (log_emission, transition, log_prior, threads=2))]
fn viterbi_batch<'py>(
    py: Python<'py>,
    log_emission: PyReadonlyArray3<'py, f64>,
    transition: PyRef<'py, PyTransition>,
    log_prior: PyReadonlyArray1<'py, f64>,
    threads: usize,
) -> PyResult<(Bound<'py, PyArray2<i64>>, Bound<'py, PyArray1<f64>>)> {
    let (b, t, m) = log_emission.as_array().dim();
    check_states("log_emission", m, transition.inner.n_states())?;
    let le = c_slice(&log_emission);
    let lp = slice1(&log_prior);
    let tr = &transition.inner;
    let mut paths = vec![0i64; b * t];
    let mut scores = vec![0.0; b];
    py.detach(|| -> Result<(), Error> {
        if b == 0 || t == 0 {
            return Ok(());
        }
        let per = b.div_ceil(threads.max(1));
        std::thread::scope(|s| {
            let handles: Vec<_> = paths
                .chunks_mut(per * t)
                .zip(scores.chunks_mut(per))
                .zip(le.chunks(per * t * m))
                .map(|((pc, sc), lc)| {
                    let lp = &lp;
                    s.spawn(move || -> Result<(), Error> {
                        for ((p, sv), l) in
                            pc.chunks_mut(t).zip(sc.iter_mut()).zip(lc.chunks(t * m))
                        {
                            let (path, score) = crate::viterbi::viterbi(l, tr, lp)?;
                            for (o, v) in p.iter_mut().zip(path) {
                                *o = v as i64;
                            }
                            *sv = score;
                        }
                        Ok(())
                    })
                })
                .collect();
            handles.into_iter().try_for_each(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(Error::Singular("worker failed".into())))
            })
        })
    })?;
    Ok((
        to_array2_i64(py, paths, b, t)?,
        PyArray1::from_vec(py, scores),
    ))
}

fn to_array2_i64(
    py: Python<'_>,
    v: Vec<i64>,
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'_, PyArray2<i64>>> {
    Ok(Array2::from_shape_vec((rows, cols), v)
        .map_err(|e| shape_err("output", e.to_string()))?
        .into_pyarray(py))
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

/// Posterior marginals (filtered if `smooth` is false) and the sequence log-likelihood.
#[pyfunction]
#[pyo3(signature = (log_emission, transition, log_prior, smooth=true))]
fn forward_backward<'py>(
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
fn posterior_mean_batch<'py>(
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
fn forward_step(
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
fn paper_log_emission<'py>(
    py: Python<'py>,
    recon: PyReadonlyArray2<'py, f64>,
    log_pi: PyReadonlyArray1<'py, f64>,
    floor: f64,
    sign: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (t, m) = recon.as_array().dim();
    let mut x = slice2(&recon).into_owned();
    let lp = slice1(&log_pi);
    py.detach(|| emission::paper_log_emission(&mut x, m, &lp, floor, sign))?;
    to_array2(py, x, t, m)
}

/// Profiled Gaussian log-likelihoods (T x M) of frames `y` (T x n) against unit-norm
/// dictionary rows `d` (M x n) with noise variance `variance`.
#[pyfunction]
fn profiled_log_likelihood<'py>(
    py: Python<'py>,
    y: PyReadonlyArray2<'py, f64>,
    d: PyReadonlyArray2<'py, f64>,
    variance: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (t, n) = y.as_array().dim();
    let (m, nd) = d.as_array().dim();
    let (yv, dv) = (slice2(&y), slice2(&d));
    let out = py.detach(|| {
        emission::profiled_log_likelihood(
            mat_ref(&yv, t, n),
            mat_ref(&dv, m, nd),
            variance,
            Par::rayon(0),
        )
    })?;
    to_array2(py, out, t, m)
}

/// Simulated frames (R, T, n) for trajectories `paths` (R, T) at `snr_db`; see
/// `simulate::noisy_frames`.
#[pyfunction]
fn noisy_frames<'py>(
    py: Python<'py>,
    dictionary: PyReadonlyArray2<'py, f64>,
    v0: PyReadonlyArray1<'py, f64>,
    paths: PyReadonlyArray2<'py, i64>,
    snr_db: f64,
    seeds: PyReadonlyArray1<'py, u64>,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let n = dictionary.as_array().ncols();
    let (r, t) = paths.as_array().dim();
    let p = paths
        .as_array()
        .iter()
        .map(|&k| usize::try_from(k).map_err(|_| shape_err("paths", format!("negative index {k}"))))
        .collect::<PyResult<Vec<_>>>()?;
    let sd: Vec<u64> = seeds.as_array().to_vec();
    let (d, v) = (slice2(&dictionary), slice1(&v0));
    let out = py.detach(|| crate::simulate::noisy_frames(&d, n, &v, &p, t, snr_db, &sd))?;
    Ok(Array3::from_shape_vec((r, t, n), out)
        .map_err(|e| shape_err("output", e.to_string()))?
        .into_pyarray(py))
}

/// x = y H^T for frames y (K, n) and H (M, n): (K, M), a parallel GEMM.
#[pyfunction]
fn reconstruct_frames<'py>(
    py: Python<'py>,
    h: PyReadonlyArray2<'py, f64>,
    y: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (m, n) = h.as_array().dim();
    let (k, ny) = y.as_array().dim();
    if ny != n {
        return Err(shape_err("y", format!("expected {n} columns, got {ny}")));
    }
    let (hv, yv) = (slice2(&h), slice2(&y));
    let x = py.detach(|| {
        let mut x = faer::Mat::<f64>::zeros(k, m);
        faer::linalg::matmul::matmul(
            x.as_mut(),
            faer::Accum::Replace,
            mat_ref(&yv, k, n),
            mat_ref(&hv, m, n).transpose(),
            1.0,
            Par::rayon(0),
        );
        crate::simd::clear_upper_everywhere();
        x
    });
    Ok(mat_to_array2(py, x.as_ref()))
}

#[pyclass(name = "KalmanFilter", module = "eittrack_rs._core", frozen)]
pub struct PyKalmanFilter {
    inner: kalman::KalmanFilter,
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
            self.inner.filter_batch(&yv, b, t, Par::rayon(0), |ti, x| {
                for s in 0..b {
                    for i in 0..n {
                        out[(s * t + ti) * n + i] = x[(i, s)];
                    }
                }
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
        let n = self.n;
        let yv = c_slice(&y);
        let mut out = vec![0i64; b * t];
        py.detach(|| {
            self.inner.filter_batch(&yv, b, t, Par::rayon(0), |ti, x| {
                for s in 0..b {
                    let col = x.col(s);
                    let (mut best, mut arg) = (f64::NEG_INFINITY, 0);
                    for i in 0..n {
                        let v = sign * col[i];
                        if v > best {
                            best = v;
                            arg = i;
                        }
                    }
                    out[s * t + ti] = arg as i64;
                }
            })
        })?;
        Ok(Array2::from_shape_vec((b, t), out)
            .map_err(|e| shape_err("output", e.to_string()))?
            .into_pyarray(py))
    }
}

#[pyclass(name = "OnlineHmm", module = "eittrack_rs._core")]
pub struct PyOnlineHmm {
    inner: crate::online::OnlineHmm,
}

fn estimate_tuple(e: crate::online::Estimate) -> (usize, usize, (f64, f64)) {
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
                crate::online::EmissionModel::Paper {
                    log_pi: lp,
                    floor,
                    sign,
                }
            }
            "likelihood" => crate::online::EmissionModel::Likelihood { variance },
            other => {
                return Err(shape_err(
                    "emission",
                    format!("expected 'paper' or 'likelihood', got {other:?}"),
                ))
            }
        };
        let pos: Vec<[f64; 2]> = positions
            .as_array()
            .rows()
            .into_iter()
            .map(|r| [r[0], r.get(1).copied().unwrap_or(0.0)])
            .collect();
        let inner = crate::online::OnlineHmm::new(
            transition.inner.clone(),
            slice2(&weights).into_owned(),
            model,
            pos,
            lag,
            slice1(&log_prior).into_owned(),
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
        let (f, s) = self.inner.update(&slice1(&y))?;
        Ok((estimate_tuple(f), s.map(estimate_tuple)))
    }

    fn flush(&self) -> Vec<(usize, usize, (f64, f64))> {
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
fn neighbour_state_matrix<'py>(
    py: Python<'py>,
    transition: PyRef<'py, PyTransition>,
) -> Bound<'py, PyArray2<f64>> {
    mat_to_array2(
        py,
        kalman::neighbour_state_matrix(&transition.inner).as_ref(),
    )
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
    m.add_class::<PyMesh>()?;
    m.add_class::<PyProtocol>()?;
    m.add_class::<PyForwardModel>()?;
    m.add_class::<PyTransition>()?;
    m.add_class::<PyKalmanFilter>()?;
    m.add_class::<PyOnlineHmm>()?;
    m.add_function(wrap_pyfunction!(ring_disk, m)?)?;
    m.add_function(wrap_pyfunction!(jac_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(neighbour_stationary, m)?)?;
    m.add_function(wrap_pyfunction!(viterbi, m)?)?;
    m.add_function(wrap_pyfunction!(viterbi_batch, m)?)?;
    m.add_function(wrap_pyfunction!(forward_backward, m)?)?;
    m.add_function(wrap_pyfunction!(forward_step, m)?)?;
    m.add_function(wrap_pyfunction!(posterior_mean_batch, m)?)?;
    m.add_function(wrap_pyfunction!(paper_log_emission, m)?)?;
    m.add_function(wrap_pyfunction!(neighbour_state_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(profiled_log_likelihood, m)?)?;
    m.add_function(wrap_pyfunction!(noisy_frames, m)?)?;
    m.add_function(wrap_pyfunction!(reconstruct_frames, m)?)?;
    Ok(())
}
