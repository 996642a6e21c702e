//! Voltages of several single-element targets at once, by a rank-2K update.
//!
//! Changing sigma_k by delta_k on the K elements of a set S adds sum_k delta_k F_k^T F_k to
//! the system matrix (F_k = sqrt(area_k) G_k on element k's three nodes). Woodbury with the
//! stacked F (2K x n) gives the electrode transfer matrix
//!
//!   R' = R - W^T A^-1 W,   A = D^-1 + F K^-1 F^T,   W = F X,
//!
//! D = diag(delta_k I_2), X the unit-current fields. A's 2 x 2 blocks need K^-1 between the
//! nodes of every pair of elements in S, not only on one element as for the single-element
//! dictionary, so [`JointModel`] keeps K^-1 on the nodes (dense: meant for state meshes of
//! up to a few thousand nodes). The correction splits into one term per target,
//! -W^T (A^-1)_{:,k} W_k: target k's induced current source in the presence of all the
//! others. The voltages are linear in R, so the K terms' voltages sum exactly to the FEM
//! voltages of the set, and scaling each by its own amplitude is the K-target model.

use super::ForwardModel;
use crate::error::{ensure_finite, Error, Result};
use faer::Mat;
use nalgebra::{DMatrix, Matrix2x3, Matrix3};

/// Largest number of nodes whose dense K^-1 a [`JointModel`] keeps (8 bytes each squared).
pub const MAX_JOINT_NODES: usize = 6000;

/// Everything the K-target voltages need, precomputed once for one background.
pub struct JointModel {
    rows: Vec<[usize; 4]>,
    elements: Vec<[usize; 3]>,
    /// F_k (2 x 3) per element.
    f: Vec<Matrix2x3<f64>>,
    /// W_k = F_k X[tri_k, :] (2 x L) per element.
    w: Vec<DMatrix<f64>>,
    /// K^-1 on the mesh nodes (n x n, row-major; zero on the ground node).
    kinv: Vec<f64>,
    n_nodes: usize,
    background: Vec<f64>,
    n_electrodes: usize,
}

impl ForwardModel {
    /// The K-target model at conductivity `background` (one value per element).
    pub fn joint_model(&self, background: &[f64]) -> Result<JointModel> {
        self.check_sigma("background", background)?;
        let n = self.mesh().n_nodes();
        if n > MAX_JOINT_NODES {
            return Err(Error::arg(
                "mesh",
                format!(
                    "the joint model keeps a dense K^-1: at most {MAX_JOINT_NODES} nodes, got {n}"
                ),
            ));
        }
        let f = self.fields(background)?;
        let mut kinv = vec![0.0; n * n];
        const BLOCK: usize = 256;
        for c0 in (0..n).step_by(BLOCK) {
            let c1 = (c0 + BLOCK).min(n);
            let mut y = Mat::<f64>::zeros(self.n_dof, c1 - c0);
            for c in c0..c1 {
                if c != self.ground {
                    y[(c, c - c0)] = 1.0;
                }
            }
            f.factor.solve_in_place(y.as_mut())?;
            for c in c0..c1 {
                if c == self.ground {
                    continue;
                }
                for r in 0..n {
                    if r != self.ground {
                        kinv[r * n + c] = y[(r, c - c0)];
                    }
                }
            }
        }
        let l = f.x.ncols();
        let areas = self.mesh().areas();
        let elements = self.mesh().elements().to_vec();
        let fs: Vec<Matrix2x3<f64>> = self
            .grads
            .iter()
            .zip(areas)
            .map(|(g, &a)| g * a.sqrt())
            .collect();
        let w = elements
            .iter()
            .zip(&fs)
            .map(|(tri, fk)| {
                DMatrix::from_fn(2, l, |r, j| {
                    (0..3).map(|a| fk[(r, a)] * f.x[(tri[a], j)]).sum::<f64>()
                })
            })
            .collect();
        Ok(JointModel {
            rows: self.protocol().rows().collect(),
            elements,
            f: fs,
            w,
            kinv,
            n_nodes: n,
            background: background.to_vec(),
            n_electrodes: l,
        })
    }
}

impl JointModel {
    pub fn n_elements(&self) -> usize {
        self.elements.len()
    }
    pub fn n_meas(&self) -> usize {
        self.rows.len()
    }

    /// (K x n_meas, row-major): row k is target k's share of the difference voltages when
    /// every element of `set` is at `target`; the rows sum to v(set) - v(background).
    pub fn contributions(&self, set: &[usize], target: f64) -> Result<Vec<f64>> {
        let k = set.len();
        let e = self.n_elements();
        if let Some(&bad) = set.iter().find(|&&s| s >= e) {
            return Err(Error::arg(
                "set",
                format!("element index {bad} out of range for {e} elements"),
            ));
        }
        for (i, a) in set.iter().enumerate() {
            if set[..i].contains(a) {
                return Err(Error::arg("set", format!("element {a} appears twice")));
            }
        }
        let n_meas = self.n_meas();
        let mut out = vec![0.0; k * n_meas];
        if k == 0 {
            return Ok(out);
        }
        // An element already at `target` changes nothing: its row stays zero.
        let active: Vec<(usize, usize, f64)> = set
            .iter()
            .enumerate()
            .map(|(p, &ep)| (p, ep, target - self.background[ep]))
            .filter(|&(_, _, d)| d != 0.0)
            .collect();
        let ka = active.len();
        if ka == 0 {
            return Ok(out);
        }
        let mut a = DMatrix::<f64>::zeros(2 * ka, 2 * ka);
        for (p, &(_, ep, delta)) in active.iter().enumerate() {
            a[(2 * p, 2 * p)] = 1.0 / delta;
            a[(2 * p + 1, 2 * p + 1)] = 1.0 / delta;
            for (q, &(_, eq, _)) in active.iter().enumerate() {
                let (tp, tq) = (self.elements[ep], self.elements[eq]);
                let c = Matrix3::from_fn(|i, j| self.kinv[tp[i] * self.n_nodes + tq[j]]);
                let blk = self.f[ep] * c * self.f[eq].transpose();
                for i in 0..2 {
                    for j in 0..2 {
                        a[(2 * p + i, 2 * q + j)] += blk[(i, j)];
                    }
                }
            }
        }
        let a_inv = a
            .try_inverse()
            .ok_or_else(|| Error::Singular("the rank-2K update is singular".into()))?;
        let l = self.n_electrodes;
        let mut wst = DMatrix::<f64>::zeros(2 * ka, l);
        for (p, &(_, ep, _)) in active.iter().enumerate() {
            wst.rows_mut(2 * p, 2).copy_from(&self.w[ep]);
        }
        for (p, &(slot, ep, _)) in active.iter().enumerate() {
            // -W^T (A^-1)_{:,p} W_p: L x L.
            let corr = -(wst.transpose() * a_inv.columns(2 * p, 2)) * &self.w[ep];
            let row = &mut out[slot * n_meas..(slot + 1) * n_meas];
            for (o, &[a, b, n, m]) in row.iter_mut().zip(&self.rows) {
                *o = corr[(n, a)] - corr[(n, b)] - corr[(m, a)] + corr[(m, b)];
            }
        }
        ensure_finite("target", &out).map_err(|_| {
            Error::arg(
                "target",
                "the joint voltages are not finite for this target (over- or underflow)",
            )
        })?;
        Ok(out)
    }

    /// Contributions of many sets at once: `sets` (B x kmax, row-major) with `usize::MAX`
    /// padding; (B x kmax x n_meas), zero rows for the padding.
    pub fn contributions_batch(
        &self,
        sets: &[usize],
        kmax: usize,
        target: f64,
    ) -> Result<Vec<f64>> {
        ensure_finite("target", &[target])?;
        if target <= 0.0 {
            return Err(Error::arg(
                "target",
                format!("conductivity must be positive, got {target}"),
            ));
        }
        let n_meas = self.n_meas();
        if kmax == 0 {
            return Ok(Vec::new());
        }
        let mut out = vec![0.0; sets.len() * n_meas];
        for (b, s) in sets.chunks(kmax).enumerate() {
            let live: Vec<usize> = s.iter().copied().filter(|&e| e != usize::MAX).collect();
            let c = self.contributions(&live, target)?;
            let mut p = 0;
            for (slot, &e) in s.iter().enumerate() {
                if e == usize::MAX {
                    continue;
                }
                let dst = (b * kmax + slot) * n_meas;
                out[dst..dst + n_meas].copy_from_slice(&c[p * n_meas..(p + 1) * n_meas]);
                p += 1;
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use crate::fem::ForwardModel;
    use crate::mesh::ring_disk;
    use crate::protocol::Protocol;

    #[test]
    fn contributions_sum_to_the_direct_solve() {
        let mesh = ring_disk(5, 16).unwrap();
        let e = mesh.n_elements();
        let f = ForwardModel::new(mesh, Protocol::opposite_adjacent(16).unwrap(), None).unwrap();
        let bg = vec![1.0; e];
        let jm = f.joint_model(&bg).unwrap();
        let v0 = f.solve(&bg).unwrap();
        let set = [3, e / 2, e - 7];
        let c = jm.contributions(&set, 1000.0).unwrap();
        let mut s = bg.clone();
        for &k in &set {
            s[k] = 1000.0;
        }
        let v = f.solve(&s).unwrap();
        let n = f.n_meas();
        let scale = v.iter().map(|x| x.abs()).fold(0.0, f64::max);
        for i in 0..n {
            let sum: f64 = (0..3).map(|k| c[k * n + i]).sum();
            assert!((sum - (v[i] - v0[i])).abs() <= 1e-10 * scale);
        }
    }
}
