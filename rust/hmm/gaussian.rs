//! The Gaussian motion model's geometry, computed once: for every state, its neighbours
//! within a largest radius and their squared centroid distances. A transition for any step
//! whose truncation radius `cutoff * step` fits in that radius is then a filter and an
//! exponential per pair, with no new neighbour search (the step search builds many).

use crate::error::{Error, Result};
use crate::hmm::transition::Transition;
use crate::mesh::Mesh;

#[derive(Debug, Clone)]
pub struct GaussianKernel {
    /// Column j's neighbours i (itself included), ascending, with |c_i - c_j|^2.
    ptr: Vec<usize>,
    idx: Vec<usize>,
    d2: Vec<f64>,
    radius: f64,
}

impl GaussianKernel {
    /// Neighbour lists within `radius` of each centroid of `mesh`.
    pub fn new(mesh: &Mesh, radius: f64) -> Result<Self> {
        Self::build(&mesh.centroids(), radius, "radius")
    }

    /// `arg` names the argument the radius came from in errors (e.g. a transition's cutoff).
    pub(crate) fn build(c: &[[f64; 2]], radius: f64, arg: &str) -> Result<Self> {
        if !(radius.is_finite() && radius > 0.0) {
            return Err(Error::arg(
                arg,
                format!("expected a positive finite radius, got {radius}"),
            ));
        }
        if let Some(k) = c
            .iter()
            .position(|p| !(p[0].is_finite() && p[1].is_finite()))
        {
            return Err(Error::arg(
                "mesh",
                format!("centroid {k} is not finite: {:?}", c[k]),
            ));
        }
        let near = within_radius(c, radius, arg)?;
        let mut ptr = vec![0];
        let (mut idx, mut d2) = (Vec::new(), Vec::new());
        for (j, list) in near.iter().enumerate() {
            for &i in list {
                idx.push(i);
                d2.push((c[i][0] - c[j][0]).powi(2) + (c[i][1] - c[j][1]).powi(2));
            }
            ptr.push(idx.len());
        }
        Ok(GaussianKernel {
            ptr,
            idx,
            d2,
            radius,
        })
    }

    pub fn n_states(&self) -> usize {
        self.ptr.len() - 1
    }

    /// The largest truncation radius this geometry serves.
    pub fn radius(&self) -> f64 {
        self.radius
    }

    /// P(i | j) proportional to exp(-|c_i - c_j|^2 / (2 step^2)) for distances up to
    /// `cutoff * step` (which must not exceed the kernel's radius).
    pub fn transition(&self, step: f64, cutoff: f64) -> Result<Transition> {
        if !(step.is_finite() && step > 0.0) {
            return Err(Error::arg(
                "step",
                format!("expected a positive length, got {step}"),
            ));
        }
        if !(cutoff.is_finite() && cutoff > 0.0) {
            return Err(Error::arg(
                "cutoff",
                format!("expected a positive number of steps, got {cutoff}"),
            ));
        }
        let r = cutoff * step;
        // A relative slack: the kernel built for exactly this radius must serve it.
        if r > self.radius * (1.0 + 1e-12) {
            return Err(Error::arg(
                "step",
                format!(
                    "cutoff * step = {r} exceeds the kernel's radius {}; build the kernel \
                     for the largest step searched",
                    self.radius
                ),
            ));
        }
        let (r2, scale) = (r * r, -0.5 / (step * step));
        let n = self.n_states();
        // The self distance is 0, so every column keeps its own state; the lists are
        // ascending, as the columns must be. The squared distances go in first, then one
        // vectorised exponential over the column.
        Ok(Transition::from_symmetric_columns(
            n,
            self.idx.len(),
            |j, indices, weights| {
                let s = self.ptr[j]..self.ptr[j + 1];
                let start = weights.len();
                for (&i, &d) in self.idx[s.clone()].iter().zip(&self.d2[s]) {
                    if d <= r2 {
                        indices.push(i);
                        weights.push(d);
                    }
                }
                crate::exp::exp_scaled_in_place(&mut weights[start..], scale);
            },
        ))
    }
}

/// For each point, the indices of the points within `radius` (itself included), ascending,
/// by a uniform grid of cell size `radius`. A radius that takes in most of the mesh makes
/// E^2 pairs: refused (naming `arg`) when the pairs of neighbouring cells, an upper bound on
/// the result, cannot be allocated (with the transitions built from them).
fn within_radius(c: &[[f64; 2]], radius: f64, arg: &str) -> Result<Vec<Vec<usize>>> {
    use std::collections::HashMap;
    let cell = |p: [f64; 2]| {
        (
            (p[0] / radius).floor() as i64,
            (p[1] / radius).floor() as i64,
        )
    };
    let mut grid: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for (i, &p) in c.iter().enumerate() {
        grid.entry(cell(p)).or_default().push(i);
    }
    let pairs = grid.iter().fold(0usize, |total, (&(cx, cy), v)| {
        let near: usize = (-1..=1)
            .flat_map(|dx| (-1..=1).map(move |dy| (cx + dx, cy + dy)))
            .filter_map(|k| grid.get(&k).map(Vec::len))
            .sum();
        total.saturating_add(v.len().saturating_mul(near))
    });
    // Per pair: the index and distance here, then row and column copies with values and logs.
    crate::error::ensure_fits(arg, pairs, 64)?;
    Ok(c.iter()
        .enumerate()
        .map(|(j, &p)| {
            let (cx, cy) = cell(p);
            let mut out = vec![j];
            for dx in -1..=1 {
                for dy in -1..=1 {
                    if let Some(v) = grid.get(&(cx + dx, cy + dy)) {
                        out.extend(v.iter().copied().filter(|&k| {
                            k != j
                                && (c[k][0] - p[0]).powi(2) + (c[k][1] - p[1]).powi(2)
                                    <= radius * radius
                        }));
                    }
                }
            }
            out.sort_unstable();
            out
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::ring_disk;

    /// A transition from a larger kernel equals the one built for its own radius, and both
    /// equal the brute-force formula over all pairs.
    #[test]
    fn shared_geometry_matches_brute_force() {
        let m = ring_disk(6, 16).unwrap();
        let c = m.centroids();
        let (step, cutoff) = (0.11, 3.0);
        let big = GaussianKernel::new(&m, 0.9)
            .unwrap()
            .transition(step, cutoff)
            .unwrap();
        let own = Transition::gaussian(&m, step, cutoff).unwrap();
        assert_eq!(big.csc(), own.csc());
        let n = c.len();
        for j in 0..n {
            let w: Vec<f64> = (0..n)
                .map(|i| {
                    let d2 = (c[i][0] - c[j][0]).powi(2) + (c[i][1] - c[j][1]).powi(2);
                    if d2 <= (cutoff * step).powi(2) {
                        (-d2 / (2.0 * step * step)).exp()
                    } else {
                        0.0
                    }
                })
                .collect();
            let total: f64 = w.iter().sum();
            let (dst, val) = own.outgoing(j);
            assert_eq!(dst.len(), w.iter().filter(|&&x| x > 0.0).count());
            for (&i, &p) in dst.iter().zip(val) {
                assert!((p - w[i] / total).abs() < 1e-15);
            }
        }
    }

    #[test]
    fn refuses_a_step_beyond_its_radius() {
        let m = ring_disk(4, 16).unwrap();
        let k = GaussianKernel::new(&m, 0.3).unwrap();
        assert!(k.transition(0.1, 3.0).is_ok());
        assert!(k.transition(0.2, 3.0).is_err());
        assert!(k.transition(f64::NAN, 3.0).is_err());
        assert!(GaussianKernel::new(&m, -1.0).is_err());
    }
}
