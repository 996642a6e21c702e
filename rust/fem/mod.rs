//! The FEM forward model: P1 assembly of the point-electrode or complete electrode model,
//! a sparse Cholesky factorisation whose symbolic part is computed once per mesh, and the
//! electrode voltages of every drive pattern from one factorisation.
//!
//! Threads: one factorisation and its solves run on the calling thread (`Par::Seq`). On 2-D
//! meshes the supernodes are small, so faer's parallel factorisation and triangular solves
//! spend more on synchronisation than they save (the 65,536-element disk: 0.05 s on one
//! thread, 0.17 to 0.26 s on two). What is split over the package's threads
//! ([`crate::threads`]) is independent work: the rows of `solve_many`, the elements of the
//! Jacobian and the dictionary, the column blocks of K^-1.

mod dictionary;
mod element;
mod jacobian;
pub mod multi;
#[cfg(test)]
mod tests;

use crate::error::{ensure_finite, Error, Result};
use crate::mesh::Mesh;
use crate::protocol::Protocol;
use crate::threads;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{factorize_symbolic_cholesky, LltRef, SymbolicCholesky};
use faer::sparse::{Argsort, Pair, SparseColMat, SymbolicSparseColMat};
use faer::{Conj, Mat, MatMut, Par, Side};
use nalgebra::Matrix2x3;
use rayon::prelude::*;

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
    llt_symbolic: SymbolicCholesky<usize>,
}

/// The numeric Cholesky factor of one K(sigma).
pub(crate) struct Factor<'a> {
    symbolic: &'a SymbolicCholesky<usize>,
    values: Vec<f64>,
}

impl Factor<'_> {
    /// Solves K x = rhs in place on the calling thread (see the module's note on threads).
    pub fn solve_in_place(&self, rhs: MatMut<'_, f64>) -> Result<()> {
        let par = Par::Seq;
        let mut buf = MemBuffer::try_new(
            self.symbolic
                .solve_in_place_scratch::<f64>(rhs.ncols(), par),
        )
        .map_err(|_| Error::arg("mesh", "out of memory for the solve's workspace"))?;
        LltRef::new(self.symbolic, &self.values).solve_in_place_with_conj(
            Conj::No,
            rhs,
            par,
            MemStack::new(&mut buf),
        );
        Ok(())
    }
}

/// A factorised system and the potentials of a unit current into each electrode.
pub(crate) struct Fields<'a> {
    /// (n_dof, L): column l solves K x = e_l (ground row removed).
    pub x: Mat<f64>,
    /// (L, L): voltage of electrode n for a unit current into electrode l.
    pub transfer: Mat<f64>,
    pub factor: Factor<'a>,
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
        let llt_symbolic = factorize_symbolic_cholesky(
            symbolic.as_ref(),
            Side::Lower,
            Default::default(),
            Default::default(),
        )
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

    fn factorize(&self, sigma: &[f64]) -> Result<Factor<'_>> {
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
        let par = Par::Seq;
        let symbolic = &self.llt_symbolic;
        let oom = || Error::arg("mesh", "out of memory for the factorisation");
        let mut values = Vec::new();
        values
            .try_reserve_exact(symbolic.len_val())
            .map_err(|_| oom())?;
        values.resize(symbolic.len_val(), 0.0);
        let mut buf = MemBuffer::try_new(
            symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()),
        )
        .map_err(|_| oom())?;
        symbolic
            .factorize_numeric_llt(
                &mut values,
                k.as_ref(),
                Side::Lower,
                Default::default(),
                par,
                MemStack::new(&mut buf),
                Default::default(),
            )
            .map_err(|e| {
                Error::Singular(format!(
                    "the system matrix is not positive definite ({e:?}); is every part of the \
                 mesh connected to an electrode?"
                ))
            })?;
        Ok(Factor { symbolic, values })
    }

    /// Factorises K(sigma) and solves for a unit current into each electrode.
    pub(crate) fn fields(&self, sigma: &[f64]) -> Result<Fields<'_>> {
        self.check_sigma("sigma", sigma)?;
        let factor = self.factorize(sigma)?;
        let l = self.electrode_dof.len();
        let mut x = Mat::<f64>::zeros(self.n_dof, l);
        for (k, &d) in self.electrode_dof.iter().enumerate() {
            if d != self.ground {
                x[(d, k)] = 1.0;
            }
        }
        factor.solve_in_place(x.as_mut())?;
        let transfer = Mat::from_fn(l, l, |n, k| x[(self.electrode_dof[n], k)]);
        if transfer
            .col_iter()
            .flat_map(|c| c.iter().copied())
            .any(|v| !v.is_finite())
        {
            return Err(Error::Singular("the solution is not finite".into()));
        }
        Ok(Fields {
            x,
            transfer,
            factor,
        })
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

    /// `solve` for each row of `sigmas` (K rows of E), sharing the symbolic factorisation.
    /// Rows are independent: they are shared out over `threads` threads (`None`: the
    /// package setting), each row solved on one thread, so the result does not depend on
    /// the number of threads.
    pub fn solve_many(&self, sigmas: &[f64], threads: Option<usize>) -> Result<Vec<f64>> {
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
        let row = |(o, sig): (&mut [f64], &[f64])| -> Result<()> {
            let f = self.fields(sig)?;
            self.voltages_into(&f.transfer, o);
            Ok(())
        };
        if k <= 1 {
            out.chunks_mut(m.max(1))
                .zip(sigmas.chunks(e))
                .try_for_each(row)?;
        } else {
            threads::run_on(threads, |_| {
                out.par_chunks_mut(m.max(1))
                    .zip(sigmas.par_chunks(e))
                    .try_for_each(row)
            })?;
        }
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
