//! Sparse column-stochastic transition matrices: P[i, j] = P(next = i | now = j).

use crate::error::{Error, Result};
use crate::mesh::Mesh;

/// Column sums must equal 1 within this tolerance.
pub const COLUMN_SUM_TOL: f64 = 1e-9;

/// A validated transition matrix, stored both by column (where a state goes) and by row
/// (where a state comes from, with log-probabilities, for Viterbi's max-product).
#[derive(Debug, Clone)]
pub struct Transition {
    n: usize,
    col_ptr: Vec<usize>,
    col_idx: Vec<usize>,
    col_val: Vec<f64>,
    col_log: Vec<f64>,
    row_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    row_log: Vec<f64>,
    row_val: Vec<f64>,
    /// For matrices built from symmetric weights w(i, j) normalised per column: the column
    /// totals, to which the stationary distribution is proportional (detailed balance).
    weight_totals: Option<Vec<f64>>,
}

impl Transition {
    /// From compressed sparse columns. Explicit zeros are dropped.
    pub fn from_csc(n: usize, indptr: &[usize], indices: &[usize], data: &[f64]) -> Result<Self> {
        if n == 0 {
            return Err(Error::arg("n", "expected at least one state, got 0"));
        }
        if indptr.len() != n.saturating_add(1) {
            return Err(Error::arg(
                "indptr",
                format!(
                    "expected n + 1 = {} entries, got {}",
                    n.saturating_add(1),
                    indptr.len()
                ),
            ));
        }
        // Every column's range must lie inside `indices` before any entry is read.
        if indptr[0] != 0 || indptr[n] != indices.len() || indptr.windows(2).any(|w| w[0] > w[1]) {
            let bad = indptr.windows(2).position(|w| w[0] > w[1]);
            return Err(Error::arg(
                "indptr",
                format!(
                    "expected offsets rising from 0 to len(indices) = {}, got first {}, last {}{}",
                    indices.len(),
                    indptr[0],
                    indptr[n],
                    bad.map_or(String::new(), |k| format!(
                        ", and {} > {} at {k}",
                        indptr[k],
                        indptr[k + 1]
                    ))
                ),
            ));
        }
        if indices.len() != data.len() {
            return Err(Error::arg(
                "transition",
                "indices and data differ in length",
            ));
        }
        let mut col_ptr = vec![0];
        let (mut col_idx, mut col_val) = (Vec::new(), Vec::new());
        for j in 0..n {
            let (lo, hi) = (indptr[j], indptr[j + 1]);
            let mut sum = 0.0;
            for k in lo..hi {
                let (i, p) = (indices[k], data[k]);
                if i >= n {
                    return Err(Error::arg(
                        "transition",
                        format!("row index {i} out of range for {n} states"),
                    ));
                }
                if !p.is_finite() || p < 0.0 {
                    return Err(Error::arg(
                        "transition",
                        format!("probabilities must be finite and >= 0, got {p} at ({i}, {j})"),
                    ));
                }
                if p > 0.0 {
                    col_idx.push(i);
                    col_val.push(p);
                    sum += p;
                }
            }
            if (sum - 1.0).abs() > COLUMN_SUM_TOL {
                return Err(Error::arg(
                    "transition",
                    format!(
                        "column {j} sums to {sum}, expected 1 within {COLUMN_SUM_TOL} \
                         (P[i, j] = P(next = i | now = j))"
                    ),
                ));
            }
            col_ptr.push(col_idx.len());
        }
        Ok(Self::build(n, col_ptr, col_idx, col_val))
    }

    /// From validated columns: transposes them to rows, sources in ascending order.
    fn build(n: usize, col_ptr: Vec<usize>, col_idx: Vec<usize>, col_val: Vec<f64>) -> Self {
        // Transpose to rows, keeping the source indices in ascending order.
        let mut count = vec![0usize; n + 1];
        for &i in &col_idx {
            count[i + 1] += 1;
        }
        for i in 0..n {
            count[i + 1] += count[i];
        }
        let row_ptr = count.clone();
        let mut next = count;
        let nnz = col_idx.len();
        let (mut row_idx, mut row_val) = (vec![0; nnz], vec![0.0; nnz]);
        for j in 0..n {
            for k in col_ptr[j]..col_ptr[j + 1] {
                let i = col_idx[k];
                row_idx[next[i]] = j;
                row_val[next[i]] = col_val[k];
                next[i] += 1;
            }
        }
        let row_log = row_val.iter().map(|p| p.ln()).collect();
        let col_log = col_val.iter().map(|p| p.ln()).collect();
        Transition {
            col_log,
            weight_totals: None,
            n,
            col_ptr,
            col_idx,
            col_val,
            row_ptr,
            row_idx,
            row_log,
            row_val,
        }
    }

    /// The paper's rule: P = (S + I)(D + I)^-1, i.e. from state j to itself or any of its
    /// d_j neighbours (sharing an edge or a node) with probability 1 / (d_j + 1).
    pub fn neighbour(mesh: &Mesh) -> Self {
        let adj = mesh.adjacency();
        Self::from_neighbour_lists(&adj, |_, _| 1.0)
    }

    /// A motion model in physical units: P(i | j) proportional to
    /// exp(-|c_i - c_j|^2 / (2 step^2)) for centroid distances up to `cutoff * step`.
    pub fn gaussian(mesh: &Mesh, step: f64, cutoff: f64) -> Result<Self> {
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
        let c = mesh.centroids();
        let radius = cutoff * step;
        let near = within_radius(&c, radius)?;
        Ok(Self::from_neighbour_lists(&near, |i, j| {
            let d2 = (c[i][0] - c[j][0]).powi(2) + (c[i][1] - c[j][1]).powi(2);
            (-d2 / (2.0 * step * step)).exp()
        }))
    }

    /// Columns from neighbour lists (self included automatically) and weights w(i, j).
    fn from_neighbour_lists(nb: &[Vec<usize>], w: impl Fn(usize, usize) -> f64) -> Self {
        let n = nb.len();
        let mut indptr = vec![0];
        let (mut indices, mut data) = (Vec::new(), Vec::new());
        let mut totals = Vec::with_capacity(n);
        for (j, list) in nb.iter().enumerate() {
            let mut col: Vec<usize> = list.iter().copied().filter(|&i| i != j).collect();
            col.push(j);
            col.sort_unstable();
            let weights: Vec<f64> = col.iter().map(|&i| w(i, j)).collect();
            let total: f64 = weights.iter().sum();
            totals.push(total);
            indices.extend_from_slice(&col);
            data.extend(weights.iter().map(|x| x / total));
            indptr.push(indices.len());
        }
        // Columns are normalised and positive by construction (the self weight is 1).
        let mut t = Self::build(n, indptr, indices, data);
        t.weight_totals = Some(totals);
        t
    }

    /// The column weight totals of the built-in rules (see `stationary`), None otherwise.
    pub fn weight_totals(&self) -> Option<&[f64]> {
        self.weight_totals.as_deref()
    }
    /// `from_csc`'s matrix with a built-in rule's column totals given back (a pickled
    /// neighbour or Gaussian transition), so that `stationary` is its closed form again.
    pub fn with_weight_totals(mut self, totals: Vec<f64>) -> Result<Self> {
        if totals.len() != self.n {
            return Err(Error::arg(
                "weight_totals",
                format!("expected {} column totals, got {}", self.n, totals.len()),
            ));
        }
        if let Some(v) = totals.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
            return Err(Error::arg(
                "weight_totals",
                format!("expected positive finite totals, got {v}"),
            ));
        }
        self.weight_totals = Some(totals);
        Ok(self)
    }

    pub fn n_states(&self) -> usize {
        self.n
    }
    pub fn nnz(&self) -> usize {
        self.col_idx.len()
    }
    pub fn csc(&self) -> (&[usize], &[usize], &[f64]) {
        (&self.col_ptr, &self.col_idx, &self.col_val)
    }
    /// Sources j of state i, with log P(i | j), sources ascending.
    pub fn incoming(&self, i: usize) -> (&[usize], &[f64]) {
        let r = self.row_ptr[i]..self.row_ptr[i + 1];
        (&self.row_idx[r.clone()], &self.row_log[r])
    }
    /// Sources j of state i, with P(i | j).
    pub fn incoming_prob(&self, i: usize) -> (&[usize], &[f64]) {
        let r = self.row_ptr[i]..self.row_ptr[i + 1];
        (&self.row_idx[r.clone()], &self.row_val[r])
    }
    /// Destinations i of state j, with log P(i | j).
    pub fn outgoing_log(&self, j: usize) -> (&[usize], &[f64]) {
        let r = self.col_ptr[j]..self.col_ptr[j + 1];
        (&self.col_idx[r.clone()], &self.col_log[r])
    }
    /// Destinations i of state j, with P(i | j).
    pub fn outgoing(&self, j: usize) -> (&[usize], &[f64]) {
        let r = self.col_ptr[j]..self.col_ptr[j + 1];
        (&self.col_idx[r.clone()], &self.col_val[r])
    }
    pub fn max_in_degree(&self) -> usize {
        (0..self.n)
            .map(|i| self.row_ptr[i + 1] - self.row_ptr[i])
            .max()
            .unwrap_or(0)
    }

    /// next = P p.
    pub fn propagate(&self, p: &[f64], next: &mut [f64]) {
        for (i, o) in next.iter_mut().enumerate() {
            let (src, val) = self.incoming_prob(i);
            *o = src.iter().zip(val).map(|(&j, &v)| v * p[j]).sum();
        }
    }

    /// The stationary distribution: in closed form for the built-in rules (their weights are
    /// symmetric, so pi_j is proportional to column j's weight total: for the neighbour rule
    /// pi_j = (d_j + 1) / sum_k (d_k + 1)); otherwise by power iteration on the lazy chain
    /// (P + I) / 2, which has the same fixed point and converges for any irreducible P.
    pub fn stationary(&self) -> Result<Vec<f64>> {
        if let Some(w) = &self.weight_totals {
            let s: f64 = w.iter().sum();
            return Ok(w.iter().map(|x| x / s).collect());
        }
        self.power_iteration()
    }

    /// The stationary distribution by power iteration, whatever the matrix.
    pub fn power_iteration(&self) -> Result<Vec<f64>> {
        let n = self.n;
        let mut p = vec![1.0 / n as f64; n];
        let mut next = vec![0.0; n];
        for _ in 0..200_000 {
            self.propagate(&p, &mut next);
            let mut diff = 0.0;
            for (a, b) in next.iter_mut().zip(&p) {
                *a = 0.5 * (*a + b);
                diff += (*a - b).abs();
            }
            std::mem::swap(&mut p, &mut next);
            if diff < 1e-15 {
                let s: f64 = p.iter().sum();
                return Ok(p.into_iter().map(|x| x / s).collect());
            }
        }
        Err(Error::infeasible(
            "transition",
            "the stationary distribution did not converge (is the chain reducible?); \
             give log_prior explicitly",
        ))
    }
}

/// The paper's closed form for the neighbour rule: pi_j = (d_j + 1) / sum_k (d_k + 1).
pub fn neighbour_stationary(mesh: &Mesh) -> Vec<f64> {
    let adj = mesh.adjacency();
    let total: usize = adj.iter().map(|a| a.len() + 1).sum();
    adj.iter()
        .map(|a| (a.len() + 1) as f64 / total as f64)
        .collect()
}

/// For each point, the indices of the points within `radius` (itself included), by a
/// uniform grid of cell size `radius`. A radius that takes in most of the mesh makes
/// E^2 pairs: refused (naming `cutoff`) when the pairs of neighbouring cells, an upper
/// bound on the result, cannot be allocated (with the transition built from them).
fn within_radius(c: &[[f64; 2]], radius: f64) -> Result<Vec<Vec<usize>>> {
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
    // Per pair: the index here, then row and column copies with values and logs.
    crate::error::ensure_fits("cutoff", pairs, 64)?;
    Ok(c.iter()
        .map(|&p| {
            let (cx, cy) = cell(p);
            let mut out = Vec::new();
            for dx in -1..=1 {
                for dy in -1..=1 {
                    if let Some(v) = grid.get(&(cx + dx, cy + dy)) {
                        out.extend(v.iter().copied().filter(|&k| {
                            (c[k][0] - p[0]).powi(2) + (c[k][1] - p[1]).powi(2) <= radius * radius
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

    #[test]
    fn closed_form_stationary_matches_power_iteration() {
        let m = ring_disk(5, 16).unwrap();
        let p = Transition::neighbour(&m);
        let a = p.power_iteration().unwrap();
        let b = neighbour_stationary(&m);
        assert_eq!(p.stationary().unwrap().len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-12, "{x} vs {y}");
        }
    }

    #[test]
    fn gaussian_columns_are_stochastic() {
        let m = ring_disk(6, 16).unwrap();
        let p = Transition::gaussian(&m, 0.15, 3.0).unwrap();
        for j in 0..p.n_states() {
            let s: f64 = p.outgoing(j).1.iter().sum();
            assert!((s - 1.0).abs() < 1e-12);
        }
        assert!(p.nnz() < p.n_states() * p.n_states());
        // Detailed balance gives the closed form; the power iteration is independent of it.
        let (a, b) = (p.stationary().unwrap(), p.power_iteration().unwrap());
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-12, "{x} vs {y}");
        }
    }

    #[test]
    fn rejects_non_stochastic_columns() {
        assert!(Transition::from_csc(2, &[0, 1, 2], &[0, 1], &[1.0, 0.5]).is_err());
        assert!(Transition::from_csc(2, &[0, 2, 3], &[0, 1, 1], &[1.5, -0.5, 1.0]).is_err());
        assert!(Transition::from_csc(2, &[0, 1, 2], &[0, 2], &[1.0, 1.0]).is_err());
    }

    /// The crash of issue 10: a column range past the end of `indices` was read.
    #[test]
    fn rejects_column_ranges_outside_the_indices() {
        let e = Transition::from_csc(2, &[0, 3, 1], &[0], &[1.0]).unwrap_err();
        assert!(
            matches!(e, Error::InvalidArgument { ref arg, .. } if arg == "indptr"),
            "{e}"
        );
        assert!(Transition::from_csc(0, &[0], &[], &[]).is_err());
        assert!(Transition::from_csc(usize::MAX, &[0], &[], &[]).is_err());
    }

    #[test]
    fn gaussian_refuses_a_cutoff_that_is_not_a_positive_number() {
        let m = ring_disk(2, 8).unwrap();
        for c in [f64::NAN, f64::INFINITY, 0.0, -1.0] {
            let e = Transition::gaussian(&m, 0.2, c).unwrap_err();
            assert!(matches!(e, Error::InvalidArgument { ref arg, .. } if arg == "cutoff"));
        }
    }
}
