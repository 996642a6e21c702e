//! The Gaussian motion model's geometry, computed once: for every state, its neighbours
//! within a largest radius and their squared centroid distances. A transition for any step
//! whose truncation radius `cutoff * step` fits in that radius is then a filter and an
//! exponential per pair, with no new neighbour search (the step search builds many).

use crate::error::{ensure_positive, Error, Result};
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
        ensure_positive(arg, radius, "radius")?;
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
        let r = self.reach(step, cutoff)?;
        self.weighted(r * r, |w| {
            crate::exp::exp_scaled_in_place(w, -0.5 / (step * step))
        })
    }

    /// The truncation radius `cutoff * step`, checked: both positive and finite, and within
    /// the kernel's radius.
    fn reach(&self, step: f64, cutoff: f64) -> Result<f64> {
        ensure_positive("step", step, "length")?;
        ensure_positive("cutoff", cutoff, "number of steps")?;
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
        Ok(r)
    }

    /// The annular walk: P(i | j) proportional to exp(-(|c_i - c_j| - q w)^2 / (2 w^2))
    /// for distances up to `cutoff * step`, where `shape` = q >= 0 is the ring's radius in
    /// widths and the width w makes the continuous kernel's mean squared displacement
    /// 2 step^2, the Gaussian's ([`ring_width`]): a target that moves about as far every
    /// frame, most likely by about q w rather than not at all. `shape` 0 is
    /// [`Self::transition`] exactly.
    pub fn ring(&self, step: f64, shape: f64, cutoff: f64) -> Result<Transition> {
        if !(shape.is_finite() && (0.0..=MAX_SHAPE).contains(&shape)) {
            return Err(Error::arg(
                "shape",
                format!("expected a ring radius in [0, {MAX_SHAPE}] widths, got {shape}"),
            ));
        }
        if shape == 0.0 {
            return self.transition(step, cutoff);
        }
        let r = self.reach(step, cutoff)?;
        let w = ring_width(step, shape);
        let (centre, scale) = (shape * w, -0.5 / (w * w));
        self.weighted(r * r, |v| {
            for x in v.iter_mut() {
                let d = x.sqrt() - centre;
                *x = d * d;
            }
            crate::exp::exp_scaled_in_place(v, scale);
        })
    }

    /// The forward log-likelihood of one sequence (T x M log-emissions) under
    /// [`Self::ring`]`(step, shape, cutoff)` for each of `steps`, in fused passes
    /// ([`crate::hmm::fused`]); the first state's log prior is `log_prior`, or with None
    /// each walk's stationary distribution.
    pub fn log_likelihoods(
        &self,
        log_emission: &[f64],
        steps: &[f64],
        shape: f64,
        cutoff: f64,
        log_prior: Option<&[f64]>,
    ) -> Result<Vec<f64>> {
        let walks = steps
            .iter()
            .map(|&s| self.ring(s, shape, cutoff))
            .collect::<Result<Vec<_>>>()?;
        let stationary = match log_prior {
            Some(_) => Vec::new(),
            None => walks
                .iter()
                .map(|t| Ok(t.stationary()?.iter().map(|p| p.ln()).collect()))
                .collect::<Result<Vec<Vec<f64>>>>()?,
        };
        let priors: Vec<&[f64]> = match log_prior {
            Some(lp) => vec![lp; walks.len()],
            None => stationary.iter().map(Vec::as_slice).collect(),
        };
        let refs: Vec<&Transition> = walks.iter().collect();
        crate::hmm::fused::log_likelihoods(log_emission, &refs, &priors)
    }

    /// The transition whose column j holds `weigh`'s values of the squared distances up to
    /// `r2`, normalised (symmetric weights: the stationary distribution in closed form).
    fn weighted(&self, r2: f64, weigh: impl Fn(&mut [f64])) -> Result<Transition> {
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
                weigh(&mut weights[start..]);
            },
        ))
    }
}

/// The largest ring radius, in widths, that [`GaussianKernel::ring`] takes: at 4 widths the
/// kernel at zero distance is exp(-8) of its peak, a walk that all but never stands still.
pub const MAX_SHAPE: f64 = 4.0;

/// The width w of the annular kernel exp(-(rho - q w)^2 / (2 w^2)) on the plane whose mean
/// squared displacement is 2 step^2: E[rho^2] = w^2 m2(q), with (x = rho / w - q, over
/// x >= -q, E = exp(-q^2 / 2), M0 = sqrt(2 pi) Phi(q))
///
/// ```text
/// int rho e^(..)   = E + q M0,   int rho^3 e^(..) = (q^2 + 2) E + q (q^2 + 3) M0,
/// ```
///
/// m2 = their ratio (2 at q = 0, the Gaussian: w = step).
pub fn ring_width(step: f64, shape: f64) -> f64 {
    let q = shape;
    let e = (-0.5 * q * q).exp();
    let m0 = (2.0 * std::f64::consts::PI).sqrt() * 0.5 * libm::erfc(-q / std::f64::consts::SQRT_2);
    let m2 = ((q * q + 2.0) * e + q * (q * q + 3.0) * m0) / (e + q * m0);
    step * (2.0 / m2).sqrt()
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
        let k = |d: f64| (-d * d / (2.0 * step * step)).exp();
        assert_brute_force(&own, &c, cutoff * step, k, 1e-15);
    }

    /// P(i | j) = k(d_ij) / sum_i k(d_ij) over the pairs within `reach`, every column.
    fn assert_brute_force(
        t: &Transition,
        c: &[[f64; 2]],
        reach: f64,
        k: impl Fn(f64) -> f64,
        tol: f64,
    ) {
        for j in 0..c.len() {
            let w: Vec<f64> = (0..c.len())
                .map(|i| {
                    let d = ((c[i][0] - c[j][0]).powi(2) + (c[i][1] - c[j][1]).powi(2)).sqrt();
                    if d <= reach {
                        k(d)
                    } else {
                        0.0
                    }
                })
                .collect();
            let total: f64 = w.iter().sum();
            let (dst, val) = t.outgoing(j);
            assert_eq!(dst.len(), w.iter().filter(|&&x| x > 0.0).count());
            for (&i, &p) in dst.iter().zip(val) {
                assert!((p - w[i] / total).abs() < tol);
            }
        }
    }

    /// The annular kernel's width against the second moment of its density on the plane,
    /// integrated numerically (Simpson's rule on 20,000 intervals: error far below 1e-9),
    /// and its transition against the formula over all pairs.
    #[test]
    fn ring_matches_its_definition() {
        for q in [0.0, 0.5, 1.0, 2.0, 4.0] {
            let w = ring_width(1.0, q);
            let f = |rho: f64, k: i32| rho.powi(k) * (-(rho - q * w).powi(2) / (2.0 * w * w)).exp();
            let simpson = |k: i32| {
                let (n, hi) = (20_000, q * w + 12.0 * w);
                let h = hi / n as f64;
                let inner: f64 = (1..n)
                    .map(|i| f(i as f64 * h, k) * if i % 2 == 1 { 4.0 } else { 2.0 })
                    .sum();
                (f(0.0, k) + inner + f(hi, k)) * h / 3.0
            };
            let m2 = simpson(3) / simpson(1);
            assert!(
                (m2 - 2.0).abs() < 1e-9,
                "q {q}: mean squared displacement {m2}"
            );
        }
        let m = ring_disk(6, 16).unwrap();
        let c = m.centroids();
        let (step, q, cutoff) = (0.11, 1.5, 3.0);
        let k = GaussianKernel::new(&m, 0.9).unwrap();
        assert_eq!(
            k.ring(step, 0.0, cutoff).unwrap().csc(),
            k.transition(step, cutoff).unwrap().csc()
        );
        let ring = k.ring(step, q, cutoff).unwrap();
        let w = ring_width(step, q);
        let kernel = |d: f64| (-(d - q * w).powi(2) / (2.0 * w * w)).exp();
        assert_brute_force(&ring, &c, cutoff * step, kernel, 1e-14);
        for bad in [-0.1, MAX_SHAPE + 0.1, f64::NAN] {
            assert!(k.ring(step, bad, cutoff).is_err());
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
