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
//!
//! States that cannot lie on a best path are pruned first ([`PathBound`]): a state i at
//! frame t is on one only if delta_t(i) + beta_t(i) = the best score, and
//! delta_t(i) <= max_j delta_{t-1}(j) + max_j log P(i | j) + e_t(i), while beta_t(i), the
//! best continuation, is at most that of i's block in the chain of blocks (each block's
//! largest emission, each pair's largest log-transition), a Viterbi over a few dozen
//! blocks. A state whose bound is below a path's score (the greedy path's) is given -inf
//! instead of its message: a lower bound, and it changes no best path, none of whose
//! states is pruned (their bounds reach the best score) and whose predecessors, ties
//! included, are on best paths too. The comparison keeps a margin of 1e-9 of the scores'
//! scale for the sums' rounding.

use crate::error::{Error, Result};
use crate::hmm::transition::Transition;
use crate::hmm::viterbi::{check_log_table, check_prior_entries, first_max, infeasible};

/// The pruning's margin, relative to the scale of the scores (their terms' magnitudes).
const MARGIN: f64 = 1e-9;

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
    bound: PathBound,
}

/// What the pruning needs: the block chain (its edges by source block, each with the
/// largest log-transition between the two blocks), each state's largest incoming
/// log-transition, and the outgoing lists (for the greedy path).
#[derive(Debug, Clone)]
struct PathBound {
    edge_ptr: Vec<usize>,
    edge_dst: Vec<usize>,
    edge_lmax: Vec<f64>,
    in_lmax: Vec<f64>,
    out_ptr: Vec<usize>,
    out_dst: Vec<usize>,
    out_log: Vec<f64>,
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
            bound: PathBound::new(trans, labels, n_blocks),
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
        let (lower, future, margin) = self.bound.plan(self, log_emission, log_prior);
        let keep = |t: usize, i: usize, ub: f64| {
            ub + future[t * self.n_blocks + self.labels[i]] >= lower - margin
        };
        let mut delta = vec![f64::NEG_INFINITY; t_len * m];
        for (i, (d, (a, b))) in delta
            .iter_mut()
            .zip(log_prior.iter().zip(&log_emission[..m]))
            .enumerate()
        {
            if keep(0, i, a + b) {
                *d = a + b;
            }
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
            let top = bound.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let em = &log_emission[t * m..(t + 1) * m];
            for (i, next) in rest[..m].iter_mut().enumerate() {
                if keep(t, i, top + self.bound.in_lmax[i] + em[i]) {
                    *next = self.best_source(i, prev, &bound, &mut group_bound) + em[i];
                }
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

impl PathBound {
    fn new(trans: &Transition, labels: &[usize], n_blocks: usize) -> Self {
        let n = trans.n_states();
        let mut edges = Vec::new();
        let mut in_lmax = vec![f64::NEG_INFINITY; n];
        let (mut out_ptr, mut out_dst, mut out_log) = (vec![0], Vec::new(), Vec::new());
        for i in 0..n {
            let (src, lp) = trans.incoming(i);
            for (&j, &l) in src.iter().zip(lp) {
                edges.push((labels[j], labels[i], l));
                in_lmax[i] = in_lmax[i].max(l);
            }
        }
        for j in 0..n {
            let (dst, lp) = trans.outgoing_log(j);
            out_dst.extend_from_slice(dst);
            out_log.extend_from_slice(lp);
            out_ptr.push(out_dst.len());
        }
        edges.sort_by_key(|e| (e.0, e.1));
        let (mut edge_ptr, mut edge_dst, mut edge_lmax) = (vec![0; n_blocks + 1], vec![], vec![]);
        for (k, &(a, b, l)) in edges.iter().enumerate() {
            if k > 0 && edges[k - 1].0 == a && edges[k - 1].1 == b {
                let last = edge_lmax.len() - 1;
                edge_lmax[last] = f64::max(edge_lmax[last], l);
            } else {
                edge_dst.push(b);
                edge_lmax.push(l);
                edge_ptr[a + 1] = edge_dst.len();
            }
        }
        for a in 0..n_blocks {
            edge_ptr[a + 1] = edge_ptr[a + 1].max(edge_ptr[a]);
        }
        PathBound {
            edge_ptr,
            edge_dst,
            edge_lmax,
            in_lmax,
            out_ptr,
            out_dst,
            out_log,
        }
    }

    /// (the greedy path's score (the best first state, then each frame's best successor;
    /// -inf if it reaches a dead end), the block chain's best continuation per frame and
    /// block (T x blocks), the margin).
    fn plan(&self, bt: &BlockedTransition, le: &[f64], prior: &[f64]) -> (f64, Vec<f64>, f64) {
        let (m, nb) = (bt.n, bt.n_blocks);
        let t_len = le.len() / m;
        let mut emax = vec![f64::NEG_INFINITY; t_len * nb];
        for (e, row) in emax.chunks_mut(nb).zip(le.chunks(m)) {
            for (&b, &v) in bt.labels.iter().zip(row) {
                e[b] = e[b].max(v);
            }
        }
        let mut future = vec![0.0; t_len * nb];
        for t in (0..t_len.saturating_sub(1)).rev() {
            let (now, later) = future.split_at_mut((t + 1) * nb);
            let (now, later) = (&mut now[t * nb..], &later[..nb]);
            let e = &emax[(t + 1) * nb..(t + 2) * nb];
            for (a, f) in now.iter_mut().enumerate() {
                let r = self.edge_ptr[a]..self.edge_ptr[a + 1];
                *f = self.edge_dst[r.clone()]
                    .iter()
                    .zip(&self.edge_lmax[r])
                    .map(|(&b, &l)| l + e[b] + later[b])
                    .fold(f64::NEG_INFINITY, f64::max);
            }
        }
        let (mut x, mut lower) = first_max(prior.iter().zip(&le[..m]).map(|(a, b)| a + b));
        let mut scale = lower.abs();
        for row in le.chunks(m).skip(1) {
            let r = self.out_ptr[x]..self.out_ptr[x + 1];
            let (k, v) = first_max(
                self.out_dst[r.clone()]
                    .iter()
                    .zip(&self.out_log[r.clone()])
                    .map(|(&i, &l)| l + row[i]),
            );
            if v == f64::NEG_INFINITY {
                return (f64::NEG_INFINITY, future, 0.0);
            }
            x = self.out_dst[r.start + k];
            lower += v;
            scale += v.abs();
        }
        // The scale of the sums compared: a sum's rounding is at most a small multiple of the
        // magnitudes it adds, and sum |x| = -sum x + 2 sum max(x, 0). Every sum that decides
        // whether a best path's state is kept (its prefix, the block chain's continuation,
        // the greedy path) is at least the greedy path's score less what positive terms can
        // add, so the greedy path's magnitudes and twice the largest positive prior and each
        // frame's largest positive emission bound them all (log-transitions are <= 0). A
        // frame's emissions far below the rest (-1e10 where a slot's absence cannot explain
        // a target at high SNR) are in none of these sums and widen no margin.
        let positive = |v: &f64| if v.is_finite() { v.max(0.0) } else { 0.0 };
        scale += 2.0 * prior.iter().map(positive).fold(0.0, f64::max);
        scale += 2.0
            * emax
                .chunks(nb)
                .map(|row| row.iter().map(positive).fold(0.0, f64::max))
                .sum::<f64>();
        (lower, future, MARGIN * scale)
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
                blocked_equals_plain(&tr, &le, &prior, n_blocks, seed);
            }
        }
    }

    /// The blocked Viterbi of `n_blocks` consecutive blocks against the plain one: the same
    /// path and score. Returns the blocked transition and its labels.
    fn blocked_equals_plain(
        tr: &Transition,
        le: &[f64],
        prior: &[f64],
        n_blocks: usize,
        seed: u64,
    ) -> (BlockedTransition, Vec<usize>) {
        let n = prior.len();
        let labels: Vec<usize> = (0..n).map(|i| i * n_blocks / n).collect();
        let bt = BlockedTransition::new(tr, &labels).unwrap();
        assert_eq!(
            bt.viterbi(le, prior).unwrap(),
            viterbi(le, tr, prior).unwrap(),
            "seed {seed}, {n_blocks} blocks"
        );
        (bt, labels)
    }

    /// Peaked emissions (a few states per frame near the top, the rest hundreds below,
    /// some impossible), where most states are pruned: the same paths and scores as the
    /// plain Viterbi, exact ties included.
    #[test]
    fn pruning_keeps_every_best_path() {
        let mut pruned = 0;
        for seed in 0..60 {
            let (n, t) = (5 + (seed as usize % 30), 2 + (seed as usize % 9));
            let (tr, mut le, prior) = problem(n, t, seed + 1000);
            for (k, v) in le.iter_mut().enumerate() {
                *v = match k % 11 {
                    3 => f64::NEG_INFINITY,
                    _ if *v > -6.0 => v.round(),
                    _ => (*v * 40.0).round(),
                };
            }
            for n_blocks in [1, 3, n] {
                let (bt, labels) = blocked_equals_plain(&tr, &le, &prior, n_blocks, seed);
                let (lower, future, margin) = bt.bound.plan(&bt, &le, &prior);
                pruned += (0..n)
                    .filter(|&i| {
                        let d = prior[i] + le[i];
                        d.is_finite() && d + future[labels[i]] < lower - margin
                    })
                    .count();
            }
        }
        assert!(pruned > 100, "only {pruned} first-frame states pruned");
    }

    /// Emissions far below the rest (-1e10: a slot's absence at high SNR) widen no margin:
    /// with every state but the greedy path's pushed there in every other frame, the margin
    /// is the same (it once summed every block's largest emission, so it grew to thousands
    /// of nats and pruned nothing), and the result is still the plain Viterbi's.
    #[test]
    fn far_emissions_widen_no_margin() {
        for seed in 0..20 {
            let (n, t) = (6 + (seed as usize % 20), 3 + (seed as usize % 7));
            let (tr, le, prior) = problem(n, t, seed + 3000);
            let labels: Vec<usize> = (0..n).map(|i| i * 3 / n).collect();
            let bt = BlockedTransition::new(&tr, &labels).unwrap();
            let mut x = first_max(prior.iter().zip(&le[..n]).map(|(a, b)| a + b)).0;
            let mut far = le.clone();
            for f in 1..t {
                let (dst, lp) = tr.outgoing_log(x);
                let k = first_max(dst.iter().zip(lp).map(|(&i, &l)| l + le[f * n + i])).0;
                x = dst[k];
                if f % 2 == 1 {
                    let row = &mut far[f * n..(f + 1) * n];
                    row.iter_mut()
                        .enumerate()
                        .filter(|(i, _)| *i != x)
                        .for_each(|(_, v)| *v = -1e10);
                }
            }
            let (_, _, margin) = bt.bound.plan(&bt, &le, &prior);
            let (_, _, far_margin) = bt.bound.plan(&bt, &far, &prior);
            assert_eq!(far_margin, margin, "seed {seed}");
            assert_eq!(
                bt.viterbi(&far, &prior).unwrap(),
                viterbi(&far, &tr, &prior).unwrap()
            );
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
