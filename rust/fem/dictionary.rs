//! Voltages for a single-element target in each element in turn, by a rank-2 update.
//!
//! Changing sigma_k by delta adds delta F^T F to K (F = sqrt(area_k) G_k on the element's
//! three nodes). By Woodbury, the electrode transfer matrix becomes
//! R' = R - W^T (I/delta + F C F^T)^-1 W, with W = F x_l (the element's gradients of the
//! unit-current fields) and C the element's 3 x 3 block of K^-1. Only those blocks of the
//! inverse are needed; they are read off K^-1 computed a block of columns at a time.
//!
//! Threads: the column blocks of K^-1 (each a sequential solve of 256 right-hand sides)
//! and the elements' updates are independent, and are shared out over the package's
//! threads; the blocks are the same whatever the number of threads, and so are the bits.

use super::{Factor, ForwardModel};
use crate::error::{ensure_finite, Error, Result};
use crate::threads;
use faer::Mat;
use nalgebra::{Matrix2, Matrix3, Vector3};
use rayon::prelude::*;

const COLUMN_BLOCK: usize = 256;
/// Elements per task of the rank-2 updates: a few milliseconds of work.
const ELEMENTS_PER_TASK: usize = 512;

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
        let e = self.mesh().n_elements();
        let n_meas = self.n_meas();
        let mut out = vec![0.0; e * n_meas];
        let parallel = self.mesh().n_nodes() > COLUMN_BLOCK || e > ELEMENTS_PER_TASK;
        let fill = |blocks: &[Matrix3<f64>], (c, rows): (usize, &mut [f64])| {
            let k0 = c * ELEMENTS_PER_TASK;
            let mut r = f.transfer.clone();
            rows.chunks_mut(n_meas)
                .enumerate()
                .try_for_each(|(i, row)| {
                    self.update_row(&f, background, target, blocks, k0 + i, &mut r, row)
                })
        };
        if parallel {
            threads::run(|_| {
                let blocks = self.inverse_blocks(&f.factor, true)?;
                out.par_chunks_mut(ELEMENTS_PER_TASK * n_meas)
                    .enumerate()
                    .try_for_each(|c| fill(&blocks, c))
            })?;
        } else {
            let blocks = self.inverse_blocks(&f.factor, false)?;
            out.chunks_mut(ELEMENTS_PER_TASK * n_meas)
                .enumerate()
                .try_for_each(|c| fill(&blocks, c))?;
        }
        if out.iter().any(|v| !v.is_finite()) {
            return Err(Error::arg(
                "background",
                "the dictionary is not finite for this background and target (over- or underflow)",
            ));
        }
        Ok(out)
    }

    /// Row k of the dictionary: the transfer matrix after the rank-2 update of element k
    /// (in the scratch `r`), read out by the protocol.
    #[allow(clippy::too_many_arguments)]
    fn update_row(
        &self,
        f: &super::Fields<'_>,
        background: &[f64],
        target: f64,
        blocks: &[Matrix3<f64>],
        k: usize,
        r: &mut Mat<f64>,
        row: &mut [f64],
    ) -> Result<()> {
        let delta = target - background[k];
        if delta == 0.0 {
            self.voltages_into(&f.transfer, row);
            return Ok(());
        }
        let tri = self.mesh().elements()[k];
        let l = f.x.ncols();
        let fk = self.grads[k] * self.mesh().areas()[k].sqrt();
        let s = Matrix2::identity() / delta + fk * blocks[k] * fk.transpose();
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
        self.voltages_into(r, row);
        Ok(())
    }

    /// For each element, the 3 x 3 block of K^-1 on its nodes (zero on the ground node,
    /// whose potential is fixed). Columns of K^-1 are solved a block at a time so memory
    /// stays at n_dof x COLUMN_BLOCK per thread; `parallel`: blocks on the pool's threads.
    fn inverse_blocks(&self, factor: &Factor<'_>, parallel: bool) -> Result<Vec<Matrix3<f64>>> {
        let n = self.mesh().n_nodes();
        let elements = self.mesh().elements();
        let mut node_elems: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
        for (e, tri) in elements.iter().enumerate() {
            for (a, &v) in tri.iter().enumerate() {
                node_elems[v].push((e, a));
            }
        }
        // Block c0: for each of its columns c and element e with node c at corner b, the
        // column b of e's block (K^-1 at e's three nodes, row by row).
        let solve_block = |c0: usize| -> Result<Vec<(usize, usize, [f64; 3])>> {
            let c1 = (c0 + COLUMN_BLOCK).min(n);
            let mut y = Mat::<f64>::zeros(self.n_dof, c1 - c0);
            for c in c0..c1 {
                if c != self.ground {
                    y[(c, c - c0)] = 1.0;
                }
            }
            factor.solve_in_place(y.as_mut())?;
            let mut cols = Vec::new();
            for c in (c0..c1).filter(|&c| c != self.ground) {
                for &(e, b) in &node_elems[c] {
                    let at = |v: usize| {
                        if v == self.ground {
                            0.0
                        } else {
                            y[(v, c - c0)]
                        }
                    };
                    cols.push((e, b, elements[e].map(at)));
                }
            }
            Ok(cols)
        };
        let starts: Vec<usize> = (0..n).step_by(COLUMN_BLOCK).collect();
        let solved: Vec<_> = if parallel {
            starts
                .par_iter()
                .map(|&c0| solve_block(c0))
                .collect::<Result<_>>()?
        } else {
            starts
                .iter()
                .map(|&c0| solve_block(c0))
                .collect::<Result<_>>()?
        };
        let mut blocks = vec![Matrix3::zeros(); elements.len()];
        for (e, b, col) in solved.into_iter().flatten() {
            for (a, v) in col.into_iter().enumerate() {
                blocks[e][(a, b)] = v;
            }
        }
        Ok(blocks)
    }
}
