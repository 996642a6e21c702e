//! Viterbi with exact branch-and-bound over blocks of source states: the same path and
//! log-probability as `viterbi::viterbi`, in a fraction of its time when the log-messages
//! are peaked (the multi-target tracker's, which differ by hundreds between states).
//!
//! The states are partitioned into blocks (nearby mesh elements, chosen by the caller), and
//! each state's incoming list is regrouped by the block of the source, with the group's
//! largest log-transition. At each frame a block's bound is its largest log-message; a
//! group can raise the best predecessor found so far only if its bound plus its largest
//! log-transition exceeds it, so the group with the highest such bound is scanned first and
//! any other not above the best is skipped. Rounding is monotone, so fl(delta + l) never
//! exceeds fl(bound + lmax): each maximum is exact. The predecessors are found again in the
//! backtrack, with `viterbi::viterbi`'s ties (the smaller source index).

use crate::error::{Error, Result};
use crate::hmm::transition::Transition;
use crate::hmm::viterbi::{check_log_table, check_prior_entries, first_max, infeasible};

/// A transition's incoming lists grouped by the block of their sources.
#[derive(Debug, Clone)]
pub struct BlockedTransition {
    n: usize,
    n_blocks: usize,
    labels: Vec<usize>,
    /// Groups of destination i: `dest_ptr[i]..dest_ptr[i + 1]`.
    dest_ptr: Vec<usize>,
    group_block: Vec<usize>,
    group_lmax: Vec<f64>,
    /// Entries of group g: `group_ptr[g]..group_ptr[g + 1]`, sources ascending.
    group_ptr: Vec<usize>,
    src: Vec<usize>,
    log: Vec<f64>,
}

impl BlockedTransition {
    /// `labels[j]`: the block of state j, each below the number of states.
    pub fn new(trans: &Transition, labels: &[usize]) -> Result<Self> {
        let n = trans.n_states();
        if labels.len() != n {
            return Err(Error::arg(
                "blocks",
                format!("expected {n} labels (one per state), got {}", labels.len()),
            ));
        }
        if let Some(&b) = labels.iter().find(|&&b| b >= n) {
            return Err(Error::arg(
                "blocks",
                format!("labels must be below the number of states {n}, got {b}"),
            ));
        }
        let n_blocks = labels.iter().max().map_or(0, |&b| b + 1);
        let mut out = BlockedTransition {
            n,
            n_blocks,
            labels: labels.to_vec(),
            dest_ptr: vec![0],
            group_block: Vec::new(),
            group_lmax: Vec::new(),
            group_ptr: vec![0],
            src: Vec::with_capacity(trans.nnz()),
            log: Vec::with_capacity(trans.nnz()),
        };
        let mut order = Vec::new();
        for i in 0..n {
            let (src, lp) = trans.incoming(i);
            order.clear();
            order.extend(0..src.len());
            // Stable: sources stay ascending within a group.
            order.sort_by_key(|&k| labels[src[k]]);
            let mut k = 0;
            while k < order.len() {
                let b = labels[src[order[k]]];
                let mut lmax = f64::NEG_INFINITY;
                while k < order.len() && labels[src[order[k]]] == b {
                    out.src.push(src[order[k]]);
                    out.log.push(lp[order[k]]);
                    lmax = lmax.max(lp[order[k]]);
                    k += 1;
                }
                out.group_block.push(b);
                out.group_lmax.push(lmax);
                out.group_ptr.push(out.src.len());
            }
            out.dest_ptr.push(out.group_block.len());
        }
        Ok(out)
    }

    pub fn n_states(&self) -> usize {
        self.n
    }

    /// The most likely state sequence and its log-probability, as `viterbi::viterbi`. The
    /// forward pass keeps every frame's messages and no back-pointers (its maxima are then
    /// branch-free); the backtrack finds each predecessor again, one state per frame.
    pub fn viterbi(&self, log_emission: &[f64], log_prior: &[f64]) -> Result<(Vec<usize>, f64)> {
        let m = self.n;
        let t_len = check_log_table("log_emission", log_emission, m)?;
        check_prior_entries(log_prior, m)?;
        let mut delta = vec![f64::NEG_INFINITY; t_len * m];
        for (d, (a, b)) in delta
            .iter_mut()
            .zip(log_prior.iter().zip(&log_emission[..m]))
        {
            *d = a + b;
        }
        let mut bound = vec![f64::NEG_INFINITY; self.n_blocks];
        let mut group_bound = Vec::new();
        for t in 1..t_len {
            let (done, rest) = delta.split_at_mut(t * m);
            let prev = &done[(t - 1) * m..];
            bound.fill(f64::NEG_INFINITY);
            for (&b, &d) in self.labels.iter().zip(prev) {
                bound[b] = bound[b].max(d);
            }
            let em = &log_emission[t * m..(t + 1) * m];
            for (i, next) in rest[..m].iter_mut().enumerate() {
                *next = self.best_source(i, prev, &bound, &mut group_bound) + em[i];
            }
        }
        let last = &delta[(t_len - 1) * m..];
        let (mut state, best) = first_max(last.iter().copied());
        if best == f64::NEG_INFINITY {
            return Err(infeasible());
        }
        let mut path = vec![0; t_len];
        path[t_len - 1] = state;
        for t in (1..t_len).rev() {
            state = self.argmax_source(state, &delta[(t - 1) * m..t * m]);
            path[t - 1] = state;
        }
        Ok((path, best))
    }

    /// max_j delta_j + log P(i | j) (-inf when i has no source).
    fn best_source(
        &self,
        i: usize,
        delta: &[f64],
        bound: &[f64],
        group_bound: &mut Vec<f64>,
    ) -> f64 {
        let groups = self.dest_ptr[i]..self.dest_ptr[i + 1];
        group_bound.clear();
        group_bound.extend(
            groups
                .clone()
                .map(|g| bound[self.group_block[g]] + self.group_lmax[g]),
        );
        let (mut first, mut top) = (0, f64::NEG_INFINITY);
        for (o, &gb) in group_bound.iter().enumerate() {
            if gb > top {
                (first, top) = (o, gb);
            }
        }
        let scan = |g: usize, best: f64| {
            (self.group_ptr[g]..self.group_ptr[g + 1])
                .fold(best, |b, k| b.max(delta[self.src[k]] + self.log[k]))
        };
        let Some(g0) = groups.clone().nth(first) else {
            return f64::NEG_INFINITY;
        };
        let mut best = scan(g0, f64::NEG_INFINITY);
        for (o, &gb) in group_bound.iter().enumerate() {
            if o != first && gb > best {
                best = scan(groups.start + o, best);
            }
        }
        best
    }

    /// The predecessor of state i on the best path: the smallest j maximising
    /// delta_j + log P(i | j), as `viterbi::viterbi`'s first maximum in ascending sources.
    fn argmax_source(&self, i: usize, delta: &[f64]) -> usize {
        let (mut best, mut arg) = (f64::NEG_INFINITY, usize::MAX);
        let entries = self.group_ptr[self.dest_ptr[i]]..self.group_ptr[self.dest_ptr[i + 1]];
        for k in entries {
            let (j, v) = (self.src[k], delta[self.src[k]] + self.log[k]);
            if v > best || (v == best && j < arg) {
                (best, arg) = (v, j);
            }
        }
        arg
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hmm::viterbi::viterbi;

    /// A random sparse column-stochastic transition on `n` states (each column a few
    /// destinations, the diagonal always), and log-emissions with a large spread.
    fn problem(n: usize, t: usize, seed: u64) -> (Transition, Vec<f64>, Vec<f64>) {
        let mut s = seed;
        let mut rnd = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut ptr, mut idx, mut val) = (vec![0], vec![], vec![]);
        for j in 0..n {
            let mut col = Vec::new();
            for i in 0..n {
                if i == j || rnd() < 0.3 {
                    col.push((i, 0.05 + rnd()));
                }
            }
            let sum: f64 = col.iter().map(|c| c.1).sum();
            col.iter_mut().for_each(|c| c.1 /= sum);
            for (i, p) in col {
                idx.push(i);
                val.push(p);
            }
            ptr.push(idx.len());
        }
        let tr = Transition::from_csc(n, &ptr, &idx, &val).unwrap();
        // Rounded emissions make exact ties between paths common.
        let le = (0..n * t).map(|_| (-40.0 * rnd()).round()).collect();
        let prior = (0..n).map(|_| -(n as f64).ln()).collect();
        (tr, le, prior)
    }

    #[test]
    fn matches_plain_viterbi() {
        for seed in 0..40 {
            let (n, t) = (3 + (seed as usize % 20), 2 + (seed as usize % 7));
            let (tr, le, prior) = problem(n, t, seed);
            for n_blocks in [1, 2, 3, n] {
                let labels: Vec<usize> = (0..n).map(|i| i * n_blocks / n).collect();
                let bt = BlockedTransition::new(&tr, &labels).unwrap();
                assert_eq!(
                    bt.viterbi(&le, &prior).unwrap(),
                    viterbi(&le, &tr, &prior).unwrap(),
                    "seed {seed}, {n_blocks} blocks"
                );
            }
        }
    }

    #[test]
    fn refuses_bad_labels_and_tables() {
        let (tr, le, prior) = problem(4, 3, 1);
        assert!(BlockedTransition::new(&tr, &[0, 1, 2]).is_err());
        assert!(BlockedTransition::new(&tr, &[0, 1, 2, 4]).is_err());
        let bt = BlockedTransition::new(&tr, &[0, 0, 1, 1]).unwrap();
        assert!(bt.viterbi(&le[..5], &prior).is_err());
        assert!(bt.viterbi(&le, &prior[..3]).is_err());
        let ninf = vec![f64::NEG_INFINITY; 4];
        assert!(matches!(
            bt.viterbi(&le, &ninf),
            Err(Error::Infeasible { .. })
        ));
    }
}
