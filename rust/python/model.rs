//! Bindings for meshes, protocols, the forward model and the reconstruction matrix.

use super::*;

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
pub fn ring_disk(n_rings: usize, n_electrodes: usize) -> PyResult<PyMesh> {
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
    pub(crate) inner: fem::ForwardModel,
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

    /// `threads`: None for the package setting (`set_num_threads`).
    #[pyo3(signature = (sigmas, threads=None))]
    fn solve_many<'py>(
        &self,
        py: Python<'py>,
        sigmas: PyReadonlyArray2<'py, f64>,
        threads: Option<usize>,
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

#[pyfunction]
#[pyo3(signature = (jac, lam, p=0.5))]
pub fn jac_matrix<'py>(
    py: Python<'py>,
    jac: PyReadonlyArray2<'py, f64>,
    lam: f64,
    p: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (r, c) = jac.as_array().dim();
    let j = slice2(&jac);
    let h = py.detach(|| {
        crate::threads::run(|par| {
            let par = reconstruct::par_for(r, c, par);
            reconstruct::jac_matrix(mat_ref(&j, r, c), lam, p, par)
        })
    })?;
    Ok(mat_to_array2(py, h.as_ref()))
}
