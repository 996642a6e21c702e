//! Voltages for a single-element target in each element in turn, by a rank-2 update.
//!
//! Changing sigma_k by delta adds delta F^T F to K (F = sqrt(area_k) G_k on the element's
//! three nodes). By Woodbury, the electrode transfer matrix becomes
//! R' = R - W^T (I/delta + F C F^T)^-1 W, with W = F x_l (the element's gradients of the
//! unit-current fields) and C the element's 3 x 3 block of K^-1. Only those blocks of the
//! inverse are needed; they are read off K^-1 computed a block of columns at a time.

use super::ForwardModel;
use crate::error::{ensure_finite, Error, Result};
use faer::linalg::solvers::Solve;
use faer::Mat;
use nalgebra::{Matrix2, Matrix3, Vector3};

const COLUMN_BLOCK: usize = 256;

impl ForwardModel {
    /// (E x n_meas, row-major): row k holds the voltages with element k set to `target`
    /// and the others at `background` (one value per element).
    pub fn dictionary(&self, background: &[f64], target: f64) -> Result<Vec<f64>> {
        self.check_sigma("background", background)?;
        ensure_finite("target", &[target])?;
        if target <= 0.0 {
            return Err(Error::arg(
                "target",
                format!("conductivity must be positive, got {target}"),
            ));
        }
        let f = self.fields(background)?;
        let blocks = self.inverse_blocks(background)?;
        let l = f.x.ncols();
        let n_meas = self.n_meas();
        let mut out = vec![0.0; self.mesh().n_elements() * n_meas];
        let mut r = f.transfer.clone();
        for (k, ((tri, g), c)) in self
            .mesh()
            .elements()
            .iter()
            .zip(&self.grads)
            .zip(&blocks)
            .enumerate()
        {
            let row = &mut out[k * n_meas..(k + 1) * n_meas];
            let delta = target - background[k];
            if delta == 0.0 {
                self.voltages_into(&f.transfer, row);
                continue;
            }
            let fk = g * self.mesh().areas()[k].sqrt();
            let s = Matrix2::identity() / delta + fk * c * fk.transpose();
            let s_inv = s.try_inverse().ok_or_else(|| {
                Error::Singular(format!("the rank-2 update of element {k} is singular"))
            })?;
            let w: Vec<[f64; 2]> = (0..l)
                .map(|j| {
                    let v = fk * Vector3::from(tri.map(|v| f.x[(v, j)]));
                    [v[0], v[1]]
                })
                .collect();
            for n in 0..l {
                let sw = s_inv * nalgebra::Vector2::from(w[n]);
                for j in 0..l {
                    r[(n, j)] = f.transfer[(n, j)] - (sw[0] * w[j][0] + sw[1] * w[j][1]);
                }
            }
            self.voltages_into(&r, row);
        }
        if out.iter().any(|v| !v.is_finite()) {
            return Err(Error::arg(
                "background",
                "the dictionary is not finite for this background and target (over- or underflow)",
            ));
        }
        Ok(out)
    }

    /// For each element, the 3 x 3 block of K^-1 on its nodes (zero on the ground node,
    /// whose potential is fixed). Columns of K^-1 are solved a block at a time so memory
    /// stays at n_dof x COLUMN_BLOCK.
    fn inverse_blocks(&self, sigma: &[f64]) -> Result<Vec<Matrix3<f64>>> {
        let llt = self.factorize(sigma)?;
        let n = self.mesh().n_nodes();
        let elements = self.mesh().elements();
        let mut node_elems: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
        for (e, tri) in elements.iter().enumerate() {
            for (a, &v) in tri.iter().enumerate() {
                node_elems[v].push((e, a));
            }
        }
        let mut blocks = vec![Matrix3::zeros(); elements.len()];
        for c0 in (0..n).step_by(COLUMN_BLOCK) {
            let c1 = (c0 + COLUMN_BLOCK).min(n);
            let mut y = Mat::<f64>::zeros(self.n_dof, c1 - c0);
            for c in c0..c1 {
                if c != self.ground {
                    y[(c, c - c0)] = 1.0;
                }
            }
            llt.solve_in_place(y.as_mut());
            for c in c0..c1 {
                if c == self.ground {
                    continue;
                }
                for &(e, b) in &node_elems[c] {
                    for (a, &v) in elements[e].iter().enumerate() {
                        if v != self.ground {
                            blocks[e][(a, b)] = y[(v, c - c0)];
                        }
                    }
                }
            }
        }
        Ok(blocks)
    }
}
