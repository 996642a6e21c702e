//! Viterbi for a batch of sequences over one transition. `LANES` sequences advance in
//! lockstep: the incoming lists are the same for all of them, so each transition term's
//! add-and-compare is one vector operation across sequences instead of one scalar gather.
//! Sequence by sequence the result equals [`viterbi`]'s: the same paths, ties and scores
//! (the same additions in the same order).

use crate::error::{Error, Result};
use crate::hmm::transition::Transition;
use crate::hmm::viterbi::{
    check_inputs, first_max, infeasible, viterbi, with_back_pointer, BackPointer,
};
use rayon::prelude::*;

/// Sequences per lockstep group: one AVX-512 register of f64 (two AVX2 registers). 16
/// lanes (two independent dependency chains) measured no faster per sequence.
pub const LANES: usize = 8;
pub type Lanes = [f64; LANES];

/// Paths and scores for `b` sequences; `log_emission` is (b, T, M) row-major. `paths` gets
/// (b, T) state indices, `scores` the b path log-probabilities. Groups of `LANES` sequences
/// are shared out over the package's threads (the groups, and so the results, do not depend
/// on the number of threads).
pub fn viterbi_batch(
    log_emission: &[f64],
    b: usize,
    trans: &Transition,
    log_prior: &[f64],
    paths: &mut [usize],
    scores: &mut [f64],
) -> Result<()> {
    if b == 0 {
        return Err(Error::arg("log_emission", "expected at least one sequence"));
    }
    let rows = check_inputs(log_emission, trans, log_prior)?;
    let t = rows / b;
    if rows % b != 0 || paths.len() != rows || scores.len() != b {
        return Err(Error::arg(
            "log_emission",
            format!("{rows} frames do not split into {b} sequences"),
        ));
    }
    with_back_pointer!(
        trans.max_in_degree(),
        run(log_emission, t, trans, log_prior, paths, scores)
    )
}

fn run<B: BackPointer>(
    le: &[f64],
    t: usize,
    trans: &Transition,
    log_prior: &[f64],
    paths: &mut [usize],
    scores: &mut [f64],
) -> Result<()> {
    let m = trans.n_states();
    crate::threads::run(|_| {
        paths
            .par_chunks_mut(LANES * t)
            .zip(scores.par_chunks_mut(LANES))
            .zip(le.par_chunks(LANES * t * m))
            .enumerate()
            .try_for_each(|(g, ((p, s), l))| {
                // A lone sequence gains nothing from the lanes.
                if s.len() == 1 {
                    let (path, score) =
                        viterbi(l, trans, log_prior).map_err(|e| name_sequence(e, g * LANES))?;
                    p.copy_from_slice(&path);
                    s[0] = score;
                    Ok(())
                } else {
                    group::<B>(l, t, trans, log_prior, p, s)
                        .map_err(|lane| name_sequence(infeasible(), g * LANES + lane))
                }
            })
    })
}

/// Prefixes an infeasibility message with the sequence it concerns.
pub(crate) fn name_sequence(e: Error, seq: usize) -> Error {
    match e {
        Error::Infeasible { arg, msg } => Error::Infeasible {
            arg,
            msg: format!("sequence {seq}: {msg}"),
        },
        other => other,
    }
}

/// Up to LANES sequences in lockstep; `Err(lane)` when that lane's sequence has no
/// feasible path.
fn group<B: BackPointer>(
    le: &[f64],
    t: usize,
    trans: &Transition,
    log_prior: &[f64],
    paths: &mut [usize],
    scores: &mut [f64],
) -> std::result::Result<(), usize> {
    let m = trans.n_states();
    // Lanes past the last sequence keep zero emissions: they are computed and ignored.
    let mut em = vec![[0.0; LANES]; m];
    let mut run = Lockstep::<B>::new(trans, log_prior, t);
    let lanes = le.len() / (t * m);
    for frame in 0..t {
        // State by state, so that each lane vector is written whole.
        let rows: [&[f64]; LANES] =
            std::array::from_fn(|l| &le[(l.min(lanes - 1) * t + frame) * m..][..m]);
        for (i, e) in em.iter_mut().enumerate() {
            for l in 0..lanes {
                e[l] = rows[l][i];
            }
        }
        run.push(&em);
    }
    run.finish(paths, scores)
}

/// The recursion for up to LANES sequences of `t_len` frames, fed one frame at a time:
/// `push` each frame's emissions (one `Lanes` per state, lane l = sequence l), then
/// `finish`.
pub struct Lockstep<'a, B> {
    trans: &'a Transition,
    log_prior: &'a [f64],
    delta: Vec<Lanes>,
    next: Vec<Lanes>,
    back: Vec<[B; LANES]>,
    frames: usize,
}

impl<'a, B: BackPointer> Lockstep<'a, B> {
    /// `log_prior` must have one finite-or-(-inf) entry per state (see `check_inputs`).
    pub fn new(trans: &'a Transition, log_prior: &'a [f64], t_len: usize) -> Self {
        let m = trans.n_states();
        Lockstep {
            trans,
            log_prior,
            delta: vec![[0.0; LANES]; m],
            next: vec![[0.0; LANES]; m],
            back: vec![[B::default(); LANES]; t_len.saturating_sub(1) * m],
            frames: 0,
        }
    }

    pub fn push(&mut self, em: &[Lanes]) {
        let m = self.trans.n_states();
        if self.frames == 0 {
            for ((d, e), &p) in self.delta.iter_mut().zip(em).zip(self.log_prior) {
                *d = e.map(|v| p + v);
            }
        } else {
            let f = self.frames;
            step::<B>(
                &self.delta,
                &mut self.next,
                em,
                &mut self.back[(f - 1) * m..f * m],
                self.trans,
            );
            std::mem::swap(&mut self.delta, &mut self.next);
        }
        self.frames += 1;
    }

    /// Paths (one row of T states per sequence, for as many sequences as `scores` has
    /// entries) and scores, once all T frames are in; `Err(lane)` for an infeasible lane.
    pub fn finish(
        &self,
        paths: &mut [usize],
        scores: &mut [f64],
    ) -> std::result::Result<(), usize> {
        let (m, t) = (self.trans.n_states(), self.frames);
        if t == 0 {
            return Ok(());
        }
        for (l, (path, score)) in paths.chunks_mut(t).zip(scores.iter_mut()).enumerate() {
            let (mut state, best) = first_max(self.delta.iter().map(|d| d[l]));
            if best == f64::NEG_INFINITY {
                return Err(l);
            }
            *score = best;
            path[t - 1] = state;
            for frame in (1..t).rev() {
                let k = self.back[(frame - 1) * m + state][l].pos();
                state = self.trans.incoming(state).0[k];
                path[frame - 1] = state;
            }
        }
        Ok(())
    }
}

crate::simd::multiversion! {
    /// One frame of the lockstep recursion.
    fn step<B: BackPointer>(
        delta: &[Lanes],
        next: &mut [Lanes],
        em: &[Lanes],
        back: &mut [[B; LANES]],
        trans: &Transition,
    ) => step_lanes
}

/// One frame: next[i] = max_j (delta[j] + log P(i | j)) + em[i], lane by lane, and the
/// position of the best j in i's incoming list (the first of equals, as in `viterbi`).
#[inline(always)]
fn step_lanes<B: BackPointer>(
    delta: &[Lanes],
    next: &mut [Lanes],
    em: &[Lanes],
    back: &mut [[B; LANES]],
    trans: &Transition,
) {
    for (i, ((nx, e), bp)) in next.iter_mut().zip(em).zip(back.iter_mut()).enumerate() {
        let (src, lp) = trans.incoming(i);
        let mut best = [f64::NEG_INFINITY; LANES];
        let mut arg = [0u64; LANES];
        for (k, (&j, &w)) in src.iter().zip(lp).enumerate() {
            let d = &delta[j];
            for l in 0..LANES {
                let v = d[l] + w;
                let better = v > best[l];
                best[l] = if better { v } else { best[l] };
                arg[l] = if better { k as u64 } else { arg[l] };
            }
        }
        for l in 0..LANES {
            nx[l] = best[l] + e[l];
            bp[l] = B::from_pos(arg[l] as usize);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::ring_disk;
    use crate::testing::xorshift;

    /// Deterministic pseudo-random log-emissions with repeated values (so that ties
    /// occur) and some -inf entries.
    fn table(len: usize, seed: u64) -> Vec<f64> {
        xorshift(seed, len)
            .into_iter()
            .map(|x| match x % 23 {
                0 => f64::NEG_INFINITY,
                k => -((k % 5) as f64) * 0.75,
            })
            .collect()
    }

    /// Against the one-sequence Viterbi, for batch sizes around the lane width.
    #[test]
    fn equals_viterbi_sequence_by_sequence() {
        let mesh = ring_disk(3, 8).unwrap();
        let trans = Transition::neighbour(&mesh);
        let m = trans.n_states();
        let prior = vec![-(m as f64).ln(); m];
        let t = 37;
        for b in [1, 2, 7, 8, 9, 17] {
            let le = table(b * t * m, 0x9E37_79B9 + b as u64);
            let (mut paths, mut scores) = (vec![0; b * t], vec![0.0; b]);
            match viterbi_batch(&le, b, &trans, &prior, &mut paths, &mut scores) {
                Ok(()) => {
                    for s in 0..b {
                        let (p, sc) = viterbi(&le[s * t * m..(s + 1) * t * m], &trans, &prior)
                            .expect("a feasible sequence");
                        assert_eq!(&paths[s * t..(s + 1) * t], &p[..], "b={b}, sequence {s}");
                        assert_eq!(scores[s], sc, "b={b}, sequence {s}");
                    }
                }
                Err(e) => panic!("b={b}: {e}"),
            }
        }
    }

    #[test]
    fn names_the_infeasible_sequence() {
        let trans = Transition::from_csc(2, &[0, 1, 2], &[0, 1], &[1.0, 1.0]).unwrap();
        let ninf = f64::NEG_INFINITY;
        // Three sequences of 2 frames; the second starts in state 0 and then needs state 1.
        let le = [0.0, 0.0, 0.0, 0.0, 0.0, ninf, ninf, 0.0, 0.0, 0.0, 0.0, 0.0];
        let (mut paths, mut scores) = (vec![0; 6], vec![0.0; 3]);
        let err = viterbi_batch(&le, 3, &trans, &[0.0, 0.0], &mut paths, &mut scores)
            .expect_err("sequence 1 is infeasible");
        assert!(
            matches!(&err, Error::Infeasible { arg, msg } if arg == "log_emission" && msg.starts_with("sequence 1:")),
            "{err}"
        );
        let err = viterbi_batch(&le[..8], 3, &trans, &[0.0, 0.0], &mut paths, &mut scores);
        assert!(matches!(err, Err(Error::InvalidArgument { .. })));
    }
}
