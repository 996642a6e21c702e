//! Sparse column-stochastic transition matrices: P[i, j] = P(next = i | now = j).

use crate::error::{ensure_positive, Error, Result};
use crate::hmm::gaussian::GaussianKernel;
use crate::mesh::Mesh;
use std::sync::OnceLock;

/// Column sums must equal 1 within this tolerance.
pub const COLUMN_SUM_TOL: f64 = 1e-9;

/// A validated transition matrix, stored both by column (where a state goes) and by row
/// (where a state comes from), with log-probabilities for Viterbi's max-product and the
/// log-space recursions computed on first use (the scaled recursions never need them, and
/// they cost a logarithm per entry).
#[derive(Debug, Clone)]
pub struct Transition {
    n: usize,
    col_ptr: Vec<usize>,
    col_idx: Vec<usize>,
    col_val: Vec<f64>,
    col_log: OnceLock<Vec<f64>>,
    /// The rows, transposed from the columns on first use (the active-state recursions
    /// read only the columns).
    rows: OnceLock<Rows>,
    row_log: OnceLock<Vec<f64>>,
    /// The stationary distribution when it is known in closed form: for matrices built from
    /// symmetric weights w(i, j) normalised per column it is proportional to the column
    /// totals (detailed balance).
    closed_form: Option<Vec<f64>>,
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
        Transition {
            col_log: OnceLock::new(),
            closed_form: None,
            n,
            col_ptr,
            col_idx,
            col_val,
            rows: OnceLock::new(),
            row_log: OnceLock::new(),
        }
    }

    /// The rows: the columns transposed, source indices ascending.
    fn rows(&self) -> &Rows {
        self.rows.get_or_init(|| {
            let n = self.n;
            let mut count = vec![0usize; n + 1];
            for &i in &self.col_idx {
                count[i + 1] += 1;
            }
            for i in 0..n {
                count[i + 1] += count[i];
            }
            let ptr = count.clone();
            let mut next = count;
            let nnz = self.col_idx.len();
            let (mut idx, mut val) = (vec![0; nnz], vec![0.0; nnz]);
            for j in 0..n {
                for k in self.col_ptr[j]..self.col_ptr[j + 1] {
                    let i = self.col_idx[k];
                    idx[next[i]] = j;
                    val[next[i]] = self.col_val[k];
                    next[i] += 1;
                }
            }
            Rows { ptr, idx, val }
        })
    }

    /// The paper's rule: P = (S + I)(D + I)^-1, i.e. from state j to itself or any of its
    /// d_j neighbours (sharing an edge or a node) with probability 1 / (d_j + 1).
    pub fn neighbour(mesh: &Mesh) -> Self {
        let adj = mesh.adjacency();
        Self::from_symmetric_weights(adj.len(), |j, col| {
            col.push((j, 1.0));
            col.extend(adj[j].iter().filter(|&&i| i != j).map(|&i| (i, 1.0)));
        })
    }

    /// A motion model in physical units: P(i | j) proportional to
    /// exp(-|c_i - c_j|^2 / (2 step^2)) for centroid distances up to `cutoff * step`.
    pub fn gaussian(mesh: &Mesh, step: f64, cutoff: f64) -> Result<Self> {
        ensure_positive("step", step, "step")?;
        ensure_positive("cutoff", cutoff, "number of steps")?;
        GaussianKernel::build(&mesh.centroids(), cutoff * step, "cutoff")?.transition(step, cutoff)
    }

    /// Columns from symmetric weights w(i, j) > 0: `column(j, out)` pushes column j's
    /// (i, w(i, j)), itself included, each state once, in any order.
    pub(crate) fn from_symmetric_weights(
        n: usize,
        column: impl Fn(usize, &mut Vec<(usize, f64)>),
    ) -> Self {
        let mut col = Vec::new();
        Self::from_symmetric_columns(n, 0, |j, indices, weights| {
            col.clear();
            column(j, &mut col);
            col.sort_unstable_by_key(|&(i, _)| i);
            indices.extend(col.iter().map(|&(i, _)| i));
            weights.extend(col.iter().map(|&(_, w)| w));
        })
    }

    /// Columns from symmetric weights w(i, j) > 0: `column(j, indices, weights)` appends
    /// column j's states i ascending, itself included, and their w(i, j) (straight into the
    /// matrix's arrays: a Gaussian transition has ~10^6 entries); each column is then
    /// normalised. `nnz_hint`: the entries expected, reserved up front. Detailed balance
    /// gives the stationary distribution: pi_j proportional to column j's total.
    pub(crate) fn from_symmetric_columns(
        n: usize,
        nnz_hint: usize,
        mut column: impl FnMut(usize, &mut Vec<usize>, &mut Vec<f64>),
    ) -> Self {
        let mut indptr = Vec::with_capacity(n + 1);
        indptr.push(0);
        let (mut indices, mut data) = (Vec::with_capacity(nnz_hint), Vec::with_capacity(nnz_hint));
        let mut totals = Vec::with_capacity(n);
        for j in 0..n {
            let start = data.len();
            column(j, &mut indices, &mut data);
            let w = &mut data[start..];
            let total: f64 = w.iter().sum();
            totals.push(total);
            w.iter_mut().for_each(|v| *v /= total);
            indptr.push(indices.len());
        }
        let mut t = Self::build(n, indptr, indices, data);
        let s: f64 = totals.iter().sum();
        t.closed_form = Some(totals.into_iter().map(|x| x / s).collect());
        t
    }

    /// The built-in rules' stationary distribution in closed form (see `stationary`), None
    /// for other matrices.
    pub fn closed_form(&self) -> Option<&[f64]> {
        self.closed_form.as_deref()
    }
    /// `from_csc`'s matrix with a built-in rule's closed form given back (a pickled
    /// neighbour or Gaussian transition), so that `stationary` returns it to the bit.
    pub fn with_closed_form(mut self, pi: Vec<f64>) -> Result<Self> {
        if pi.len() != self.n {
            return Err(Error::arg(
                "stationary",
                format!("expected {} probabilities, got {}", self.n, pi.len()),
            ));
        }
        if let Some(v) = pi.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
            return Err(Error::arg(
                "stationary",
                format!("expected positive finite probabilities, got {v}"),
            ));
        }
        self.closed_form = Some(pi);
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
        let rows = self.rows();
        let r = rows.ptr[i]..rows.ptr[i + 1];
        (&rows.idx[r.clone()], &logs(&self.row_log, &rows.val)[r])
    }
    /// Sources j of state i, with P(i | j).
    pub fn incoming_prob(&self, i: usize) -> (&[usize], &[f64]) {
        let rows = self.rows();
        let r = rows.ptr[i]..rows.ptr[i + 1];
        (&rows.idx[r.clone()], &rows.val[r])
    }
    /// Destinations i of state j, with log P(i | j).
    pub fn outgoing_log(&self, j: usize) -> (&[usize], &[f64]) {
        let r = self.col_ptr[j]..self.col_ptr[j + 1];
        (
            &self.col_idx[r.clone()],
            &logs(&self.col_log, &self.col_val)[r],
        )
    }
    /// Destinations i of state j, with P(i | j).
    pub fn outgoing(&self, j: usize) -> (&[usize], &[f64]) {
        let r = self.col_ptr[j]..self.col_ptr[j + 1];
        (&self.col_idx[r.clone()], &self.col_val[r])
    }
    pub fn max_in_degree(&self) -> usize {
        (0..self.n)
            .map(|i| self.rows().ptr[i + 1] - self.rows().ptr[i])
            .max()
            .unwrap_or(0)
    }

    /// next = P p: next_i = sum_j P(i | j) p_j.
    pub fn propagate(&self, p: &[f64], next: &mut [f64]) {
        self.propagate_above(p, next, 0.0);
    }

    /// [`Self::propagate`] for a non-negative p, leaving out the entries below `negligible`
    /// times its largest (0: only exact zeros). Returns the sum of the entries left out: each
    /// column sums to 1, so the result is short of the exact one by that much in total.
    pub fn propagate_above(&self, p: &[f64], next: &mut [f64], negligible: f64) -> f64 {
        product(
            negligible,
            self.rows().as_compressed(),
            (&self.col_ptr, &self.col_idx, &self.col_val),
            p,
            next,
        )
    }

    /// next = P^T u: next_j = sum_i P(i | j) u_i (the backward message), for a
    /// non-negative u, leaving out the entries below `negligible` times its largest. Returns
    /// the sum of the entries left out.
    pub fn propagate_back(&self, u: &[f64], next: &mut [f64], negligible: f64) -> f64 {
        product(
            negligible,
            (&self.col_ptr, &self.col_idx, &self.col_val),
            self.rows().as_compressed(),
            u,
            next,
        )
    }

    /// The stationary distribution: in closed form for the built-in rules (their weights are
    /// symmetric, so pi_j is proportional to column j's weight total: for the neighbour rule
    /// pi_j = (d_j + 1) / sum_k (d_k + 1)); otherwise by power iteration on the lazy chain
    /// (P + I) / 2, which has the same fixed point and converges for any irreducible P.
    pub fn stationary(&self) -> Result<Vec<f64>> {
        if let Some(pi) = &self.closed_form {
            return Ok(pi.clone());
        }
        if let Some(pi) = self.detailed_balance() {
            return Ok(pi);
        }
        self.power_iteration()
    }

    /// The stationary distribution of a reversible, irreducible chain (one given as CSC
    /// whose weights were symmetric): pi_i / pi_j = P(i | j) / P(j | i) along a spanning
    /// tree, then detailed balance pi_j P(i | j) = pi_i P(j | i) checked on every pair.
    /// None when the chain is not reversible or not irreducible.
    fn detailed_balance(&self) -> Option<Vec<f64>> {
        let n = self.n;
        // P(j | i) for the pair (i, j): row j's sources are ascending.
        let back = |i: usize, j: usize| -> Option<f64> {
            let (src, val) = self.incoming_prob(j);
            src.binary_search(&i).ok().map(|k| val[k])
        };
        let mut pi = vec![0.0; n];
        let mut queue = std::collections::VecDeque::new();
        if n > 0 {
            pi[0] = 1.0;
            queue.push_back(0);
        }
        while let Some(j) = queue.pop_front() {
            let (dst, val) = self.outgoing(j);
            for (&i, &p) in dst.iter().zip(val) {
                if pi[i] == 0.0 {
                    pi[i] = pi[j] * p / back(i, j)?;
                    queue.push_back(i);
                }
            }
        }
        let total: f64 = pi.iter().sum();
        if !(total.is_finite() && pi.iter().all(|&x| x > 0.0)) {
            return None;
        }
        for p in pi.iter_mut() {
            *p /= total;
        }
        for j in 0..n {
            let (dst, val) = self.outgoing(j);
            for (&i, &p) in dst.iter().zip(val) {
                let (a, b) = (pi[j] * p, pi[i] * back(i, j)?);
                if (a - b).abs() > 1e-12 * a.max(b) {
                    return None;
                }
            }
        }
        Some(pi)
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

/// A matrix's rows: where each state comes from.
#[derive(Debug, Clone)]
struct Rows {
    ptr: Vec<usize>,
    idx: Vec<usize>,
    val: Vec<f64>,
}

impl Rows {
    fn as_compressed(&self) -> Compressed<'_> {
        (&self.ptr, &self.idx, &self.val)
    }
}

fn logs<'a>(cell: &'a OnceLock<Vec<f64>>, values: &[f64]) -> &'a [f64] {
    cell.get_or_init(|| values.iter().map(|p| p.ln()).collect())
}

/// A sparse matrix as (pointers, indices, values), by rows or by columns.
type Compressed<'a> = (&'a [usize], &'a [usize], &'a [f64]);

/// out = A x for a non-negative x, from A's rows (`rows`) or, when most of x is negligible
/// (below `negligible` times its largest, or exactly 0), from its columns (`cols`),
/// visiting only the columns of the entries that count: sharp emissions leave most states
/// far below the largest. Returns the sum of the entries of x left out (0 from the rows).
fn product(
    negligible: f64,
    rows: Compressed<'_>,
    cols: Compressed<'_>,
    x: &[f64],
    out: &mut [f64],
) -> f64 {
    let floor = negligible * x.iter().copied().fold(0.0, f64::max);
    let (mut counted, mut dropped) = (0, 0.0);
    for &v in x {
        if v > floor {
            counted += 1;
        } else {
            dropped += v;
        }
    }
    if 3 * counted < x.len() {
        out.fill(0.0);
        let (ptr, idx, val) = cols;
        for (j, &xj) in x.iter().enumerate() {
            if xj > floor {
                let r = ptr[j]..ptr[j + 1];
                for (&i, &v) in idx[r.clone()].iter().zip(&val[r]) {
                    out[i] += v * xj;
                }
            }
        }
        dropped
    } else {
        let (ptr, idx, val) = rows;
        for (i, o) in out.iter_mut().enumerate() {
            let r = ptr[i]..ptr[i + 1];
            *o = sparse_dot(&idx[r.clone()], &val[r], x);
        }
        0.0
    }
}

/// sum_k val_k x[idx_k] with four independent sums: the gathers overlap instead of waiting
/// on one chain of additions (the recursions' inner loop).
#[inline]
pub(crate) fn sparse_dot(idx: &[usize], val: &[f64], x: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let (ic, vc) = (idx.chunks_exact(4), val.chunks_exact(4));
    let (ir, vr) = (ic.remainder(), vc.remainder());
    for (i, v) in ic.zip(vc) {
        for k in 0..4 {
            acc[k] += v[k] * x[i[k]];
        }
    }
    let tail: f64 = ir.iter().zip(vr).map(|(&i, &v)| v * x[i]).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// The paper's closed form for the neighbour rule: pi_j = (d_j + 1) / sum_k (d_k + 1).
pub fn neighbour_stationary(mesh: &Mesh) -> Vec<f64> {
    // The neighbour rule's weights are symmetric: its closed form is always there.
    Transition::neighbour(mesh).closed_form.unwrap_or_default()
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

    /// The same matrix given as bare CSC (no weights known): detailed balance recovers the
    /// stationary distribution that the power iteration finds; a non-reversible chain
    /// (a cycle) goes to the power iteration and still gets the right answer.
    #[test]
    fn detailed_balance_from_bare_columns() {
        let m = ring_disk(5, 16).unwrap();
        let g = Transition::gaussian(&m, 0.2, 3.0).unwrap();
        let (p, i, d) = g.csc();
        let bare = Transition::from_csc(g.n_states(), p, i, d).unwrap();
        let a = bare.detailed_balance().unwrap();
        let b = g.power_iteration().unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-12, "{x} vs {y}");
        }
        // 0 -> 1 -> 2 -> 0 with a lazy self-loop: stationary uniform, not reversible.
        let cyc = Transition::from_csc(
            3,
            &[0, 2, 4, 6],
            &[0, 1, 1, 2, 0, 2],
            &[0.5, 0.5, 0.5, 0.5, 0.5, 0.5],
        )
        .unwrap();
        assert!(cyc.detailed_balance().is_none());
        for x in cyc.stationary().unwrap() {
            assert!((x - 1.0 / 3.0).abs() < 1e-12);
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
