//! Forward-backward in scaled linear space: each forward step is one sparse product and one
//! exponential per state, normalised to sum 1 (the log-likelihood is the sum of the log
//! scales), and the backward messages are normalised to a maximum of 1. No logarithm per
//! transition entry, no log-sum-exp.
//!
//! Exactness. The sparse products leave out the entries of a message below `negligible`
//! times its largest (sharp emissions leave most states there) and count the mass left out.
//! Each column of the transition sums to 1, so a forward step's normaliser c is short by at
//! most that mass, and a backward step's overlap with the forward message likewise: a step
//! whose mass left out exceeds [`PRUNE_TOL`] of what it keeps is redone with nothing left
//! out. The relative errors of the steps add up, so a sequence's log-likelihood and
//! marginals are exact to `T * PRUNE_TOL`.
//!
//! Linear space also drops values below 1e-308 of a frame's largest. A step keeps its linear
//! result when its scaled mass is at least the tier's `tiny`; otherwise it is redone in log
//! space from the same linear vectors (one logarithm per state). When the mass a frame keeps
//! lies more than `max_shift` (in log units) below its best emission, states lost to
//! underflow earlier could have mattered, and when the forward and backward messages overlap
//! by less than `tiny` the posterior could rest on them: the sequence goes to the next tier
//! (`FAST`, then `FULL`), then to the log-space recursions of `forward_backward`, which carry
//! every reachable state at any magnitude. On the likelihood emissions of simulated data
//! nearly every sequence stays `FAST`.

use crate::dense::dot;
use crate::error::Result;
use crate::hmm::forward_backward::{self as logspace, check_log_prior};
use crate::hmm::sparse;
use crate::hmm::transition::Transition;
use crate::hmm::viterbi::{check_log_table, infeasible};
use rayon::prelude::*;

/// A step whose sparse product left out more than this fraction of the mass it kept is
/// redone in full: 500 frames keep the sequence's relative error under 1e-10.
pub(crate) const PRUNE_TOL: f64 = 1e-13;

/// What the sparse products leave out, and the checks that keep that harmless.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Tier {
    /// Entries below this times the largest are left out of the products.
    pub(crate) negligible: f64,
    /// A step's scaled mass (or the forward-backward overlap) below this fails the check.
    pub(crate) tiny: f64,
    /// The largest log-distance between a frame's best emission and the mass kept.
    max_shift: f64,
}

/// Entries below 1e-18 of the largest leave at most 1e-14 of a message's mass out for
/// 1e4 states, well under [`PRUNE_TOL`] of any step that keeps 1e-1 of it (most do; the
/// others are checked and redone); exp(60) * 1e-308 * 1e13 states is below 1e-17.
pub(crate) const FAST: Tier = Tier {
    negligible: 1e-18,
    tiny: 1e-30,
    max_shift: 60.0,
};

/// Wider margins against underflow (exp(600) * 1e-308 * 1e13 states is below 1e-17); the
/// products leave out what `FAST`'s do, under the same per-step check.
const FULL: Tier = Tier {
    negligible: FAST.negligible,
    tiny: 1e-200,
    max_shift: 600.0,
};

/// Per frame, the posterior mean position and spread, and the sequence log-likelihood.
#[derive(Debug, Clone, PartialEq)]
pub struct Posterior {
    /// (T x 2) row-major.
    pub means: Vec<f64>,
    /// sqrt(E|c - mean|^2) = sqrt of the trace of the position's posterior covariance (T).
    pub spread: Vec<f64>,
    pub log_likelihood: f64,
    /// (T x M) posterior marginals, when asked for.
    pub marginals: Option<Vec<f64>>,
}

/// e_i = exp(le_i - max le) into `e`; returns max le (an error when every entry is -inf).
pub(crate) fn scaled_emission(log_em: &[f64], e: &mut [f64]) -> Result<f64> {
    let top = log_em.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if top == f64::NEG_INFINITY {
        return Err(infeasible());
    }
    crate::exp::exp_shifted(log_em, top, e);
    Ok(top)
}

/// The log vector `v` in place as a distribution summing to 1; returns (log normaliser,
/// max v).
pub(crate) fn from_log(v: &mut [f64]) -> Result<(f64, f64)> {
    let top = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if top == f64::NEG_INFINITY {
        return Err(infeasible());
    }
    let mut s = 0.0;
    for x in v.iter_mut() {
        *x = (*x - top).exp();
        s += *x;
    }
    for x in v.iter_mut() {
        *x /= s;
    }
    Ok((top + s.ln(), top))
}

/// The first frame: alpha = prior * emission, normalised, in log space (the prior may hold
/// values that exp would underflow). Returns log p(y_0).
pub(crate) fn first_frame(log_prior: &[f64], log_em: &[f64], alpha: &mut [f64]) -> Result<f64> {
    for ((a, &p), &l) in alpha.iter_mut().zip(log_prior).zip(log_em) {
        *a = p + l;
    }
    Ok(from_log(alpha)?.0)
}

/// The prediction `pred` = P alpha for the frame whose scaled emission is `e`: the sparse
/// product leaving out the tier's negligible entries, redone in full when what it left out
/// could weigh more than [`PRUNE_TOL`] of the frame's normaliser sum(pred * e).
pub(crate) fn predict(tier: Tier, trans: &Transition, alpha: &[f64], e: &[f64], pred: &mut [f64]) {
    let dropped = trans.propagate_above(alpha, pred, tier.negligible);
    if dropped > 0.0 && dropped > PRUNE_TOL * dot(pred, e) {
        trans.propagate_above(alpha, pred, 0.0);
    }
}

/// One forward step from the prediction `pred` = P alpha_(t-1) and the frame's scaled
/// emission `e` (with its shift `top` and log-emission `log_em`): alpha_t into `alpha`,
/// normalised. Returns (log p(y_t | y_<t), exact), `exact` false when states lost to
/// underflow earlier could have mattered (see the module's note).
pub(crate) fn absorb(
    tier: Tier,
    pred: &[f64],
    e: &[f64],
    top: f64,
    log_em: &[f64],
    alpha: &mut [f64],
) -> Result<(f64, bool)> {
    let mut c = 0.0;
    for ((a, &p), &x) in alpha.iter_mut().zip(pred).zip(e) {
        *a = p * x;
        c += *a;
    }
    if c >= tier.tiny {
        let inv = 1.0 / c;
        for a in alpha.iter_mut() {
            *a *= inv;
        }
        return Ok((top + c.ln(), true));
    }
    for ((a, &p), &l) in alpha.iter_mut().zip(pred).zip(log_em) {
        *a = p.ln() + l;
    }
    let (ll, kept) = from_log(alpha)?;
    Ok((ll, top - kept <= tier.max_shift))
}

/// A frame's emission: scaled to a maximum of 1 (`e`), the shift (`top`) and the log values.
pub(crate) struct FrameEmission<'a> {
    pub e: &'a [f64],
    pub top: f64,
    pub log_em: &'a [f64],
}

/// One backward step: beta_t (normalised to a maximum of 1) into `beta` from beta_(t+1)
/// (`next`) and frame t+1's emission `em`; `u` is scratch. The sparse product is redone in
/// full when what it left out could weigh more than [`PRUNE_TOL`] of beta_t's overlap with
/// the forward message `alpha` (alpha_t; each column sums to 1, so the overlap is short by at
/// most the mass left out). Returns false when the result cannot be trusted (as [`absorb`]).
pub(crate) fn retreat(
    tier: Tier,
    trans: &Transition,
    next: &[f64],
    em: FrameEmission<'_>,
    alpha: &[f64],
    u: &mut [f64],
    beta: &mut [f64],
) -> bool {
    let FrameEmission { e, top, log_em } = em;
    let mut mu = 0.0f64;
    for ((o, &b), &x) in u.iter_mut().zip(next).zip(e) {
        *o = b * x;
        mu = mu.max(*o);
    }
    let mut exact = true;
    if mu < tier.tiny {
        for ((o, &b), &l) in u.iter_mut().zip(next).zip(log_em) {
            *o = b.ln() + l;
        }
        let kept = u.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        exact = top - kept <= tier.max_shift;
        for o in u.iter_mut() {
            *o = (*o - kept).exp();
        }
    }
    let dropped = trans.propagate_back(u, beta, tier.negligible);
    if dropped > 0.0 && dropped > PRUNE_TOL * dot(alpha, beta) {
        trans.propagate_back(u, beta, 0.0);
    }
    let mb = beta.iter().copied().fold(0.0, f64::max);
    if !(mb > 0.0 && mb.is_finite()) {
        return false;
    }
    let inv = 1.0 / mb;
    for b in beta.iter_mut() {
        *b *= inv;
    }
    exact
}

/// gamma = alpha * beta normalised, in place in `alpha`; None when the two barely overlap
/// (the posterior would rest on values linear space may have dropped).
pub(crate) fn combine(tier: Tier, alpha: &mut [f64], beta: &[f64]) -> Option<()> {
    let mut s = 0.0;
    for (a, &b) in alpha.iter_mut().zip(beta) {
        *a *= b;
        s += *a;
    }
    if s.is_nan() || s < tier.tiny {
        return None;
    }
    let inv = 1.0 / s;
    for a in alpha.iter_mut() {
        *a *= inv;
    }
    Some(())
}

/// The mean of `positions` (M x 2) under the distribution `p`, and sqrt(E|c - mean|^2).
pub fn mean_and_spread(p: &[f64], positions: &[f64]) -> ([f64; 2], f64) {
    let mut m = [0.0; 2];
    for (&w, c) in p.iter().zip(positions.chunks_exact(2)) {
        m[0] += w * c[0];
        m[1] += w * c[1];
    }
    // Second pass about the mean: no cancellation when the spread is small.
    let var: f64 = p
        .iter()
        .zip(positions.chunks_exact(2))
        .map(|(&w, c)| w * ((c[0] - m[0]).powi(2) + (c[1] - m[1]).powi(2)))
        .sum();
    (m, var.max(0.0).sqrt())
}

fn check(log_emission: &[f64], trans: &Transition, log_prior: &[f64]) -> Result<usize> {
    let m = trans.n_states();
    let t = check_log_table("log_emission", log_emission, m)?;
    check_log_prior(log_prior, m)?;
    Ok(t)
}

/// Reusable per-sequence buffers of M values.
struct Scratch {
    pred: Vec<f64>,
    e: Vec<f64>,
}

impl Scratch {
    fn new(m: usize) -> Self {
        Scratch {
            pred: vec![0.0; m],
            e: vec![0.0; m],
        }
    }
}

/// Filtered marginals alpha_t (T x M) into `alpha` by the scaled recursion; None when the
/// sequence needs log space.
fn scaled_forward(
    tier: Tier,
    log_emission: &[f64],
    trans: &Transition,
    log_prior: &[f64],
    alpha: &mut [f64],
    keep_all: bool,
) -> Result<Option<f64>> {
    let m = trans.n_states();
    let mut s = Scratch::new(m);
    let mut rows = log_emission.chunks_exact(m);
    let first = rows.next().ok_or_else(infeasible)?;
    let mut ll = first_frame(log_prior, first, &mut alpha[..m])?;
    for (t, le) in rows.enumerate() {
        let top = scaled_emission(le, &mut s.e)?;
        // Without `keep_all` one row is overwritten in place, after its prediction.
        let (prev, cur) = if keep_all {
            (t * m, (t + 1) * m)
        } else {
            (0, 0)
        };
        predict(tier, trans, &alpha[prev..prev + m], &s.e, &mut s.pred);
        // No mass left can be the product's doing: a state it left out may have been the
        // only way on. Log space decides whether any sequence is possible.
        let Ok((l, exact)) = absorb(tier, &s.pred, &s.e, top, le, &mut alpha[cur..cur + m]) else {
            return Ok(None);
        };
        if !exact {
            return Ok(None);
        }
        ll += l;
    }
    Ok(Some(ll))
}

/// The sequence log-likelihood log p(y_1..T) by the forward recursion alone, in O(M)
/// memory.
pub fn log_likelihood(log_emission: &[f64], trans: &Transition, log_prior: &[f64]) -> Result<f64> {
    check(log_emission, trans, log_prior)?;
    if let Some(ll) = sparse::log_likelihood(log_emission, trans, log_prior)? {
        return Ok(ll);
    }
    dense_log_likelihood(log_emission, trans, log_prior)
}

/// [`log_likelihood`] without the active-state recursion (where it has already failed),
/// on checked inputs.
pub(crate) fn dense_log_likelihood(
    log_emission: &[f64],
    trans: &Transition,
    log_prior: &[f64],
) -> Result<f64> {
    let mut alpha = vec![0.0; trans.n_states()];
    for tier in [FAST, FULL] {
        if let Some(ll) = scaled_forward(tier, log_emission, trans, log_prior, &mut alpha, false)? {
            return Ok(ll);
        }
    }
    Ok(logspace::forward(log_emission, trans, log_prior)?.1)
}

/// Filtered marginals p(q_t | y_<=t) (T x M, probabilities) and the log-likelihood.
pub fn filtered(
    log_emission: &[f64],
    trans: &Transition,
    log_prior: &[f64],
) -> Result<(Vec<f64>, f64)> {
    check(log_emission, trans, log_prior)?;
    let mut alpha = vec![0.0; log_emission.len()];
    for tier in [FAST, FULL] {
        if let Some(ll) = scaled_forward(tier, log_emission, trans, log_prior, &mut alpha, true)? {
            return Ok((alpha, ll));
        }
    }
    logspace::marginals(log_emission, trans, log_prior, false)
}

/// Smoothed posterior of one sequence: means, spreads, log-likelihood and, when
/// `marginals`, the (T x M) marginals. `positions` is (M x 2) row-major.
pub fn posterior(
    log_emission: &[f64],
    trans: &Transition,
    log_prior: &[f64],
    positions: &[f64],
    marginals: bool,
) -> Result<Posterior> {
    let m = trans.n_states();
    let t_len = check(log_emission, trans, log_prior)?;
    if positions.len() != 2 * m {
        return Err(crate::error::Error::arg(
            "positions",
            format!(
                "expected {m} x 2 state positions, got {} values",
                positions.len()
            ),
        ));
    }
    if let Some(p) = sparse::posterior(log_emission, trans, log_prior, positions, marginals)? {
        return Ok(p);
    }
    let mut post = vec![0.0; log_emission.len()];
    let mut ll = None;
    for tier in [FAST, FULL] {
        if let Some(v) = scaled_forward(tier, log_emission, trans, log_prior, &mut post, true)? {
            if scaled_backward(tier, log_emission, trans, &mut post) {
                ll = Some(v);
                break;
            }
        }
    }
    let ll = match ll {
        Some(v) => v,
        None => {
            let (p, v) = logspace::marginals(log_emission, trans, log_prior, true)?;
            post = p;
            v
        }
    };
    let mut means = Vec::with_capacity(2 * t_len);
    let mut spread = Vec::with_capacity(t_len);
    for row in post.chunks_exact(m) {
        let (c, s) = mean_and_spread(row, positions);
        means.extend_from_slice(&c);
        spread.push(s);
    }
    Ok(Posterior {
        means,
        spread,
        log_likelihood: ll,
        marginals: marginals.then_some(post),
    })
}

/// Turns the filtered marginals in `post` into smoothed ones; false when the sequence
/// needs log space.
fn scaled_backward(tier: Tier, log_emission: &[f64], trans: &Transition, post: &mut [f64]) -> bool {
    let m = trans.n_states();
    let t_len = post.len() / m;
    let mut s = Scratch::new(m);
    let (mut beta, mut next) = (vec![1.0; m], vec![0.0; m]);
    for t in (0..t_len.saturating_sub(1)).rev() {
        let le = &log_emission[(t + 1) * m..(t + 2) * m];
        std::mem::swap(&mut beta, &mut next);
        let Ok(top) = scaled_emission(le, &mut s.e) else {
            return false;
        };
        let em = FrameEmission {
            e: &s.e,
            top,
            log_em: le,
        };
        let alpha = &mut post[t * m..(t + 1) * m];
        if !retreat(tier, trans, &next, em, alpha, &mut s.pred, &mut beta) {
            return false;
        }
        if combine(tier, alpha, &beta).is_none() {
            return false;
        }
    }
    true
}

/// `f` on each of the B equal-length sequences of `log_emission` (B x T x M), in parallel,
/// results in sequence order.
fn per_sequence<R: Send>(
    log_emission: &[f64],
    b: usize,
    f: impl Fn(&[f64]) -> Result<R> + Sync + Send,
) -> Result<Vec<R>> {
    if b == 0 {
        return Ok(Vec::new());
    }
    let per = log_emission.len() / b;
    if per * b != log_emission.len() {
        return Err(crate::error::Error::arg(
            "log_emission",
            "expected B sequences of equal length",
        ));
    }
    log_emission.par_chunks(per.max(1)).map(f).collect()
}

/// [`posterior`] for B sequences (B x T x M) sharing one transition and prior, in
/// parallel.
pub fn posterior_batch(
    log_emission: &[f64],
    b: usize,
    trans: &Transition,
    log_prior: &[f64],
    positions: &[f64],
    marginals: bool,
) -> Result<Vec<Posterior>> {
    per_sequence(log_emission, b, |le| {
        posterior(le, trans, log_prior, positions, marginals)
    })
}

/// The summed log-likelihood of B sequences (B x T x M), each by the forward recursion, in
/// parallel.
pub fn log_likelihood_batch(
    log_emission: &[f64],
    b: usize,
    trans: &Transition,
    log_prior: &[f64],
) -> Result<Vec<f64>> {
    per_sequence(log_emission, b, |le| log_likelihood(le, trans, log_prior))
}

/// A posterior against reference marginals (T x M) and log-likelihood: marginals, means
/// and spreads to 1e-10, the log-likelihood to 1e-8 relative.
#[cfg(test)]
pub(crate) fn assert_same_posterior(
    p: &Posterior,
    reference: &[f64],
    ll: f64,
    pos: &[f64],
    m: usize,
) {
    assert!((p.log_likelihood - ll).abs() < 1e-8 * ll.abs().max(1.0));
    let got = p.marginals.as_ref().expect("marginals");
    for (a, b) in got.iter().zip(reference) {
        assert!((a - b).abs() < 1e-10, "{a} vs {b}");
    }
    for (t, row) in reference.chunks(m).enumerate() {
        let (c, s) = mean_and_spread(row, pos);
        assert!((c[0] - p.means[2 * t]).abs() < 1e-10);
        assert!((c[1] - p.means[2 * t + 1]).abs() < 1e-10);
        assert!((s - p.spread[t]).abs() < 1e-10);
    }
}

/// 60 frames of emissions of sharpness `sharp` around a point moving on a circle, which
/// jumps to the opposite side at frame 30 when `jump` (over states at centroids `c`).
#[cfg(test)]
pub(crate) fn moving_point_emissions(c: &[[f64; 2]], sharp: f64, jump: bool) -> Vec<f64> {
    let mut le = Vec::new();
    for t in 0..60 {
        let a = 0.05 * t as f64;
        let r = if jump && t >= 30 { -0.5 } else { 0.5 };
        let target = [r * a.cos(), r * a.sin()];
        le.extend(
            c.iter()
                .map(|p| -sharp * ((p[0] - target[0]).powi(2) + (p[1] - target[1]).powi(2))),
        );
    }
    le
}

#[cfg(test)]
mod tests;
