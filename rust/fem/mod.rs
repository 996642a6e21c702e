//! The FEM forward model: P1 assembly of the point-electrode or complete electrode model,
//! a sparse Cholesky factorisation whose symbolic part is computed once per mesh, and the
//! electrode voltages of every drive pattern from one factorisation.

mod dictionary;
mod element;
mod jacobian;
pub mod multi;
#[cfg(test)]
mod tests;

use crate::error::{ensure_finite, Error, Result};
use crate::mesh::Mesh;
use crate::protocol::Protocol;
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{Argsort, Pair, SparseColMat, SymbolicSparseColMat};
use faer::{Mat, Side};
use nalgebra::Matrix2x3;

/// Default contact impedance of CEM electrodes (Ohm m^2; EIDORS's distmesh default).
pub const DEFAULT_CONTACT_IMPEDANCE: f64 = 0.01;

/// One entry of the lower triangle of the system matrix: `elem`'s conductivity times
/// `local`, plus a conductivity-independent `constant` (electrode terms, the ground).
struct Entry {
    elem: usize,
    local: f64,
    constant: f64,
}

pub struct ForwardModel {
    mesh: Mesh,
    protocol: Protocol,
    grads: Vec<Matrix2x3<f64>>,
    /// System unknown carrying each electrode's voltage: its node (point electrodes) or
    /// an extra unknown U_l (complete electrode model).
    electrode_dof: Vec<usize>,
    n_dof: usize,
    /// The node whose potential is fixed to 0; voltage differences do not depend on it.
    ground: usize,
    entries: Vec<Entry>,
    symbolic: SymbolicSparseColMat<usize>,
    argsort: Argsort<usize>,
    llt_symbolic: SymbolicLlt<usize>,
}

/// A factorised system and the potentials of a unit current into each electrode.
pub(crate) struct Fields {
    /// (n_dof, L): column l solves K x = e_l (ground row removed).
    pub x: Mat<f64>,
    /// (L, L): voltage of electrode n for a unit current into electrode l.
    pub transfer: Mat<f64>,
}

impl ForwardModel {
    /// `contact_impedance`: `None` for the default on CEM electrodes; one value or one per
    /// electrode. Refused for point electrodes, where it has no meaning.
    pub fn new(mesh: Mesh, protocol: Protocol, contact_impedance: Option<&[f64]>) -> Result<Self> {
        let l = mesh.n_electrodes();
        if protocol.n_electrodes() > l {
            return Err(Error::arg(
                "protocol",
                format!(
                    "the protocol uses {} electrodes, the mesh has {l}",
                    protocol.n_electrodes()
                ),
            ));
        }
        let cem = mesh.is_cem();
        if !cem && !mesh.is_point_electrode() {
            return Err(Error::arg(
                "mesh",
                "electrodes mix single nodes (point) and node sets (CEM); use one model",
            ));
        }
        let z = contact_impedances(cem, l, contact_impedance)?;
        let n = mesh.n_nodes();
        let n_dof = if cem { n + l } else { n };
        let electrode_dof: Vec<usize> = if cem {
            (0..l).map(|k| n + k).collect()
        } else {
            mesh.electrodes().iter().map(|e| e[0]).collect()
        };
        // Ground a node that no point electrode sits on, so every injection stays in the system.
        let ground = (0..n)
            .find(|v| !electrode_dof.contains(v))
            .ok_or_else(|| Error::arg("mesh", "every node is an electrode: no node to ground"))?;

        let nodes = mesh.nodes();
        let grads: Vec<Matrix2x3<f64>> = mesh
            .elements()
            .iter()
            .zip(mesh.areas())
            .map(|(t, &a)| element::hat_gradients(t.map(|v| nodes[v]), a))
            .collect();

        let mut pairs = Vec::new();
        let mut entries = Vec::new();
        let mut push = |i: usize, j: usize, e: Entry, pairs: &mut Vec<Pair<usize, usize>>| {
            if i == ground || j == ground {
                return;
            }
            let (row, col) = if i >= j { (i, j) } else { (j, i) };
            pairs.push(Pair { row, col });
            entries.push(e);
        };
        for (e, (tri, g)) in mesh.elements().iter().zip(&grads).enumerate() {
            let area = mesh.areas()[e];
            for a in 0..3 {
                for b in 0..=a {
                    let local = area * g.column(a).dot(&g.column(b));
                    push(
                        tri[a],
                        tri[b],
                        Entry {
                            elem: e,
                            local,
                            constant: 0.0,
                        },
                        &mut pairs,
                    );
                }
            }
        }
        if cem {
            for (k, &zk) in z.iter().enumerate() {
                let u = n + k;
                for &[i, j] in mesh.electrode_edges(k) {
                    let h = edge_length(nodes[i], nodes[j]);
                    let c = |v: f64| Entry {
                        elem: usize::MAX,
                        local: 0.0,
                        constant: v,
                    };
                    push(i, i, c(h / (3.0 * zk)), &mut pairs);
                    push(j, j, c(h / (3.0 * zk)), &mut pairs);
                    push(i, j, c(h / (6.0 * zk)), &mut pairs);
                    push(i, u, c(-h / (2.0 * zk)), &mut pairs);
                    push(j, u, c(-h / (2.0 * zk)), &mut pairs);
                    push(u, u, c(h / zk), &mut pairs);
                }
            }
        }
        pairs.push(Pair {
            row: ground,
            col: ground,
        });
        entries.push(Entry {
            elem: usize::MAX,
            local: 0.0,
            constant: 1.0,
        });

        let (symbolic, argsort) = SymbolicSparseColMat::try_new_from_indices(n_dof, n_dof, &pairs)
            .map_err(|e| Error::Singular(format!("building the system pattern: {e:?}")))?;
        let llt_symbolic = SymbolicLlt::try_new(symbolic.as_ref(), Side::Lower)
            .map_err(|e| Error::Singular(format!("symbolic factorisation: {e:?}")))?;
        Ok(ForwardModel {
            mesh,
            protocol,
            grads,
            electrode_dof,
            n_dof,
            ground,
            entries,
            symbolic,
            argsort,
            llt_symbolic,
        })
    }

    pub fn mesh(&self) -> &Mesh {
        &self.mesh
    }
    pub fn protocol(&self) -> &Protocol {
        &self.protocol
    }
    pub fn n_meas(&self) -> usize {
        self.protocol.n_meas()
    }

    pub(crate) fn check_sigma(&self, arg: &str, sigma: &[f64]) -> Result<()> {
        let e = self.mesh.n_elements();
        if sigma.len() != e {
            return Err(Error::arg(
                arg,
                format!(
                    "expected {e} conductivities (one per element), got {}",
                    sigma.len()
                ),
            ));
        }
        ensure_finite(arg, sigma)?;
        if let Some(i) = sigma.iter().position(|&s| s <= 0.0) {
            return Err(Error::arg(
                arg,
                format!(
                    "conductivity must be positive, got {} at element {i}",
                    sigma[i]
                ),
            ));
        }
        Ok(())
    }

    fn factorize(&self, sigma: &[f64]) -> Result<Llt<usize, f64>> {
        let vals: Vec<f64> = self
            .entries
            .iter()
            .map(|e| {
                let s = if e.elem == usize::MAX {
                    0.0
                } else {
                    sigma[e.elem]
                };
                s * e.local + e.constant
            })
            .collect();
        let k = SparseColMat::new_from_argsort(self.symbolic.clone(), &self.argsort, &vals)
            .map_err(|e| Error::Singular(format!("assembling: {e:?}")))?;
        Llt::try_new_with_symbolic(self.llt_symbolic.clone(), k.as_ref(), Side::Lower).map_err(
            |e| {
                Error::Singular(format!(
                    "the system matrix is not positive definite ({e:?}); is every part of the \
                 mesh connected to an electrode?"
                ))
            },
        )
    }

    /// Factorises K(sigma) and solves for a unit current into each electrode.
    pub(crate) fn fields(&self, sigma: &[f64]) -> Result<Fields> {
        self.check_sigma("sigma", sigma)?;
        let llt = self.factorize(sigma)?;
        let l = self.electrode_dof.len();
        let mut x = Mat::<f64>::zeros(self.n_dof, l);
        for (k, &d) in self.electrode_dof.iter().enumerate() {
            if d != self.ground {
                x[(d, k)] = 1.0;
            }
        }
        llt.solve_in_place(x.as_mut());
        let transfer = Mat::from_fn(l, l, |n, k| x[(self.electrode_dof[n], k)]);
        if transfer
            .col_iter()
            .flat_map(|c| c.iter().copied())
            .any(|v| !v.is_finite())
        {
            return Err(Error::Singular("the solution is not finite".into()));
        }
        Ok(Fields { x, transfer })
    }

    /// Writes the protocol's voltages for the transfer matrix `r` into `out`.
    pub(crate) fn voltages_into(&self, r: &Mat<f64>, out: &mut [f64]) {
        for (o, [a, b, n, m]) in out.iter_mut().zip(self.protocol.rows()) {
            *o = r[(n, a)] - r[(n, b)] - r[(m, a)] + r[(m, b)];
        }
    }

    /// Electrode voltage differences for conductivities `sigma` (one per element).
    pub fn solve(&self, sigma: &[f64]) -> Result<Vec<f64>> {
        let f = self.fields(sigma)?;
        let mut v = vec![0.0; self.n_meas()];
        self.voltages_into(&f.transfer, &mut v);
        Ok(v)
    }

    /// `solve` for each row of `sigmas` (K rows of E), sharing the symbolic factorisation;
    /// split over `threads` worker threads.
    pub fn solve_many(&self, sigmas: &[f64], threads: usize) -> Result<Vec<f64>> {
        let e = self.mesh.n_elements();
        if e == 0 || sigmas.len() % e != 0 {
            return Err(Error::arg(
                "sigmas",
                format!(
                    "expected rows of {e} conductivities, got {} values",
                    sigmas.len()
                ),
            ));
        }
        let m = self.n_meas();
        let k = sigmas.len() / e;
        let mut out = vec![0.0; k * m];
        let per = k.div_ceil(threads.max(1)).max(1);
        std::thread::scope(|s| {
            let handles: Vec<_> = out
                .chunks_mut(per * m)
                .zip(sigmas.chunks(per * e))
                .map(|(o, sg)| {
                    s.spawn(move || -> Result<()> {
                        for (row, sig) in o.chunks_mut(m).zip(sg.chunks(e)) {
                            let f = self.fields(sig)?;
                            self.voltages_into(&f.transfer, row);
                        }
                        Ok(())
                    })
                })
                .collect();
            handles.into_iter().try_for_each(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(Error::Singular("worker failed".into())))
            })
        })?;
        Ok(out)
    }
}

fn contact_impedances(cem: bool, l: usize, given: Option<&[f64]>) -> Result<Vec<f64>> {
    let z = match (cem, given) {
        (false, None) => return Ok(Vec::new()),
        (false, Some(_)) => {
            return Err(Error::arg(
                "contact_impedance",
                "given for a mesh with point electrodes only (it applies to CEM electrodes)",
            ))
        }
        (true, None) => vec![DEFAULT_CONTACT_IMPEDANCE; l],
        (true, Some([v])) => vec![*v; l],
        (true, Some(v)) if v.len() == l => v.to_vec(),
        (true, Some(v)) => {
            return Err(Error::arg(
                "contact_impedance",
                format!(
                    "expected a scalar or {l} values (one per electrode), got {}",
                    v.len()
                ),
            ))
        }
    };
    if let Some(i) = z.iter().position(|&v| !(v.is_finite() && v > 0.0)) {
        return Err(Error::arg(
            "contact_impedance",
            format!(
                "expected positive finite values, got {} at electrode {i}",
                z[i]
            ),
        ));
    }
    Ok(z)
}

fn edge_length(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}
