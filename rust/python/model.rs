//! Bindings for meshes, protocols, the forward model and the reconstruction matrix.

use super::*;
use crate::error::{checked_count, ensure_fits};

/// `solve_many` starts one OS thread per chunk of rows: more than this is a mistake.
const MAX_THREADS: usize = 1024;

#[pyclass(name = "Mesh", subclass, module = "eittrack_rs._core", frozen)]
pub struct PyMesh {
    pub inner: mesh::Mesh,
}

#[pymethods]
impl PyMesh {
    #[new]
    fn new(
        py: Python<'_>,
        nodes: PyReadonlyArray2<'_, f64>,
        elements: PyReadonlyArray2<'_, i64>,
        electrodes: Vec<Vec<Count>>,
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
        let nodes_v = slice2(&nodes, "nodes")?
            .chunks(2)
            .map(|r| [r[0], r[1]])
            .collect();
        let elems_v = index_vec(&elements, "elements")?
            .chunks(3)
            .map(|r| [r[0], r[1], r[2]])
            .collect();
        let elec_v = electrodes
            .into_iter()
            .map(|e| e.into_iter().map(|v| v.get("electrodes")).collect())
            .collect::<PyResult<Vec<_>>>()?;
        let inner = py.detach(|| mesh::Mesh::new(nodes_v, elems_v, elec_v))?;
        Ok(PyMesh { inner })
    }

    /// The constructor and its input (clockwise triangles as given), and a Python
    /// subclass's `__dict__`: the rebuilt mesh is the same, `n_reoriented` included.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let py = slf.py();
        let m = &slf.get().inner;
        let mut elements: Vec<[i64; 3]> =
            m.elements().iter().map(|t| t.map(|v| v as i64)).collect();
        for &e in m.reoriented() {
            elements[e].swap(1, 2);
        }
        let electrodes: Vec<Vec<i64>> = m
            .electrodes()
            .iter()
            .map(|e| e.iter().map(|&v| v as i64).collect())
            .collect();
        let nodes = PyMesh::nodes(slf.get(), py)?;
        let elements = to_array2(
            py,
            elements.into_iter().flatten().collect(),
            m.n_elements(),
            3,
        )?;
        let args = (nodes, elements, electrodes).into_pyobject(py)?;
        reduce_by_constructor(slf.as_any(), args)
    }

    /// The same nodes, elements (after re-orientation) and electrodes.
    fn __eq__(&self, other: PyRef<'_, Self>) -> bool {
        let (a, b) = (&self.inner, &other.inner);
        a.nodes() == b.nodes() && a.elements() == b.elements() && a.electrodes() == b.electrodes()
    }

    fn __hash__(&self) -> u64 {
        let m = &self.inner;
        // + 0.0 makes -0.0 hash as 0.0, which it equals.
        let bits: Vec<u64> = m
            .nodes()
            .iter()
            .flatten()
            .map(|x| (x + 0.0).to_bits())
            .collect();
        content_hash((bits, m.elements(), m.electrodes()))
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
        let v = py.detach(|| self.inner.centroids().into_iter().flatten().collect());
        to_array2(py, v, self.inner.n_elements(), 2)
    }
    #[getter]
    fn areas<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.areas())
    }
    #[getter]
    fn boundary_edges<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        let b = py.detach(|| self.inner.boundary_edges());
        Array2::from_shape_fn((b.len(), 2), |(i, j)| b[i][j] as i64).into_pyarray(py)
    }
    /// Element adjacency (shares an edge or a node) as CSR (indptr, indices).
    fn adjacency_csr<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<i64>>) {
        let adj = py.detach(|| self.inner.adjacency());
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
pub fn ring_disk(py: Python<'_>, n_rings: Count, n_electrodes: Count) -> PyResult<PyMesh> {
    let (n_rings, n_electrodes) = (n_rings.get("n_rings")?, n_electrodes.get("n_electrodes")?);
    let inner = py.detach(|| mesh::ring_disk(n_rings, n_electrodes))?;
    Ok(PyMesh { inner })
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
        drive_pairs: Vec<[Count; 2]>,
        meas_pairs: Vec<Vec<[Count; 2]>>,
        n_electrodes: Option<Count>,
    ) -> PyResult<Self> {
        let conv = |arg: &str, [a, b]: [Count; 2]| -> PyResult<[usize; 2]> {
            Ok([a.get(arg)?, b.get(arg)?])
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
        let l = match n_electrodes {
            Some(l) => l.get("n_electrodes")?,
            None => max + 1,
        };
        Ok(PyProtocol {
            inner: protocol::Protocol::new(l, drive, meas)?,
        })
    }

    /// The constructor and its arguments (and a Python subclass's `__dict__`).
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let p = &slf.get().inner;
        let pair = |q: &[usize; 2]| [q[0] as i64, q[1] as i64];
        let drive: Vec<[i64; 2]> = p.drive().iter().map(pair).collect();
        let meas: Vec<Vec<[i64; 2]>> = p
            .meas()
            .iter()
            .map(|m| m.iter().map(pair).collect())
            .collect();
        let args = (drive, meas, p.n_electrodes()).into_pyobject(slf.py())?;
        reduce_by_constructor(slf.as_any(), args)
    }

    /// The same electrode count, drive pairs and measurement pairs.
    fn __eq__(&self, other: PyRef<'_, Self>) -> bool {
        self.inner == other.inner
    }

    fn __hash__(&self) -> u64 {
        let p = &self.inner;
        content_hash((p.n_electrodes(), p.drive(), p.meas()))
    }

    /// pyEIT's `protocol.create(n_el, dist_exc, step_meas, parser_meas="std")`.
    #[staticmethod]
    fn pyeit_std(n_electrodes: Count, dist_exc: Count, step_meas: Count) -> PyResult<Self> {
        let l = n_electrodes.get("n_electrodes")?;
        let (d, s) = (dist_exc.get("dist_exc")?, step_meas.get("step_meas")?);
        Ok(PyProtocol {
            inner: protocol::Protocol::pyeit_std(l, d, s)?,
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
    pub(crate) inner: fem::ForwardModel,
    /// As given (None: the default on CEM electrodes), for pickling.
    contact_impedance: Option<Vec<f64>>,
}

#[pymethods]
impl PyForwardModel {
    #[new]
    #[pyo3(signature = (mesh, protocol, contact_impedance=None))]
    fn new(
        py: Python<'_>,
        mesh: PyRef<'_, PyMesh>,
        protocol: PyRef<'_, PyProtocol>,
        contact_impedance: Option<PyReadonlyArray1<'_, f64>>,
    ) -> PyResult<Self> {
        let z = contact_impedance
            .as_ref()
            .map(|a| slice1(a, "contact_impedance"))
            .transpose()?;
        let (m, p) = (&mesh.inner, &protocol.inner);
        let inner = py.detach(|| fem::ForwardModel::new(m.clone(), p.clone(), z.as_deref()))?;
        Ok(PyForwardModel {
            inner,
            contact_impedance: z.map(Cow::into_owned),
        })
    }

    /// The contact impedance as given (one value or one per electrode), None for the default.
    #[getter]
    fn contact_impedance<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        self.contact_impedance
            .as_ref()
            .map(|z| PyArray1::from_slice(py, z))
    }

    /// The constructor with the mesh, protocol and contact impedance: the rebuilt model
    /// assembles and factorises the same system again (symbolically; the numeric Cholesky
    /// is per conductivity), so its results are the same to the bit.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let py = slf.py();
        let f = slf.get();
        let mesh = PyMesh {
            inner: f.inner.mesh().clone(),
        };
        let protocol = PyProtocol {
            inner: f.inner.protocol().clone(),
        };
        let args = (mesh, protocol, f.contact_impedance(py)).into_pyobject(py)?;
        reduce_by_constructor(slf.as_any(), args)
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
        let s = slice1(&sigma, "sigma")?;
        let v = py.detach(|| self.inner.solve(&s))?;
        Ok(PyArray1::from_vec(py, v))
    }

    /// `threads`: None for the package setting (`set_num_threads`).
    #[pyo3(signature = (sigmas, threads=None))]
    fn solve_many<'py>(
        &self,
        py: Python<'py>,
        sigmas: PyReadonlyArray2<'py, f64>,
        threads: Option<Count>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let threads = threads.map(|t| t.get("threads")).transpose()?;
        if let Some(t) = threads.filter(|&t| t > MAX_THREADS) {
            return Err(shape_err(
                "threads",
                format!("expected at most {MAX_THREADS} threads, got {t}"),
            ));
        }
        let k = sigmas.as_array().nrows();
        ensure_fits(
            "sigmas",
            checked_count("sigmas", &[k, self.inner.n_meas()])?,
            8,
        )?;
        let s = slice2(&sigmas, "sigmas")?;
        let v = py.detach(|| self.inner.solve_many(&s, threads))?;
        to_array2(py, v, k, self.inner.n_meas())
    }

    fn jacobian<'py>(
        &self,
        py: Python<'py>,
        sigma: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let s = slice1(&sigma, "sigma")?;
        // The Jacobian and its transpose, built by the core.
        let n = checked_count(
            "protocol",
            &[self.inner.n_meas(), self.inner.mesh().n_elements(), 2],
        )?;
        ensure_fits("protocol", n, 8)?;
        let v = py.detach(|| self.inner.jacobian(&s))?;
        to_array2(py, v, self.inner.n_meas(), self.inner.mesh().n_elements())
    }

    fn dictionary<'py>(
        &self,
        py: Python<'py>,
        background: PyReadonlyArray1<'py, f64>,
        target: f64,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let b = slice1(&background, "background")?;
        let n = checked_count(
            "protocol",
            &[self.inner.n_meas(), self.inner.mesh().n_elements()],
        )?;
        ensure_fits("protocol", n, 8)?;
        let v = py.detach(|| self.inner.dictionary(&b, target))?;
        to_array2(py, v, self.inner.mesh().n_elements(), self.inner.n_meas())
    }
}

#[pyfunction]
#[pyo3(signature = (jac, lam, p=0.5))]
pub fn jac_matrix<'py>(
    py: Python<'py>,
    jac: PyReadonlyArray2<'py, f64>,
    lam: f64,
    p: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (r, c) = jac.as_array().dim();
    let j = slice2(&jac, "jac")?;
    let h = py.detach(|| {
        crate::threads::run(|par| {
            let par = reconstruct::par_for(r, c, par);
            reconstruct::jac_matrix(mat_ref(&j, r, c), lam, p, par)
        })
    })?;
    Ok(mat_to_array2(py, h.as_ref()))
}
