//! The scaled recursions on the states that carry mass: when the emissions are sharp, each
//! frame's filtered distribution lives on a few states of thousands, and the dense
//! recursions of `scaled` spend their time on passes over the rest. Here a frame costs the
//! columns of its active states (and one scan of its log-emissions for their largest).
//!
//! Forward: alpha_t is kept on its active states A_t (those above `negligible` times its
//! largest); the mass left out, d_t, is certified harmless as in `scaled`: it could add at
//! most d_t to the next frame's normaliser c_(t+1) (each column sums to 1), so it must stay
//! under [`PRUNE_TOL`] of c_(t+1). Backward: beta_(t-1)(j) = sum_i P(i | j) e_t(i) beta_t(i)
//! is needed only on A_(t-1), and its sum over i only on A_t: the states left out of A_t
//! carry d_t of alpha_t, so the posterior's normaliser at t-1 loses at most
//! d_t * max(beta_t) of c_t * sum_(A_t) alpha_t beta_t; the same tolerance applies, with
//! beta_t off A_t bounded by max_i u_(t+1)(i) / max beta_t (a mixture of u).
//!
//! Anything the checks refuse, a frame with more than a quarter of the states active, or a
//! normaliser below `TINY`, returns None: the caller runs the dense tiers instead. The
//! backward step and its check ([`retreat_active`], [`combine_active`]) also serve the
//! online tracker's window (`hmm::online`).

use crate::error::Result;
use crate::exp::exp_nonpositive;
use crate::hmm::scaled::{from_log, mean_and_spread, Posterior, PRUNE_TOL};
use crate::hmm::transition::{sparse_dot, Transition};

/// Entries below this times a frame's largest leave its active set (as `scaled::FAST`).
pub(crate) const NEGLIGIBLE: f64 = 1e-18;
/// A normaliser below this is left to the dense tiers and their underflow handling.
const TINY: f64 = 1e-30;

/// Whether `active` of `m` states are too many: scattering their columns then costs more
/// than the dense recursions' gathers over every row.
fn crowded(active: usize, m: usize) -> bool {
    4 * active > m
}

/// The filtered distributions on their active states, frame by frame.
struct Filtered {
    /// Frame t's states and probabilities are `idx[off[t]..off[t + 1]]`, `val[..]`.
    off: Vec<usize>,
    idx: Vec<usize>,
    val: Vec<f64>,
    /// The mass each frame left out of its active states.
    dropped: Vec<f64>,
    /// Each frame's largest log-emission (the scaled emission is exp(le - top)).
    top: Vec<f64>,
    log_likelihood: f64,
}

/// Reusable per-sequence buffers.
struct Work {
    /// The prediction, over all states: zero between frames outside their rows.
    pred: Vec<f64>,
    rows: Vec<usize>,
}

fn max_of(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::NEG_INFINITY, f64::max)
}

/// The active states of the distribution `p` over `states` (largest first kept whatever
/// the floor), appended to `f`; returns the mass left out.
fn keep_active(states: &[usize], p: &[f64], f: &mut Filtered) -> f64 {
    let floor = NEGLIGIBLE * p.iter().copied().fold(0.0, f64::max);
    let mut dropped = 0.0;
    for (&i, &v) in states.iter().zip(p) {
        if v > floor {
            f.idx.push(i);
            f.val.push(v);
        } else {
            dropped += v;
        }
    }
    f.off.push(f.idx.len());
    dropped
}

/// The forward pass; None where the dense tiers must take over.
fn forward(
    le: &[f64],
    trans: &Transition,
    log_prior: &[f64],
    keep: bool,
) -> Result<Option<Filtered>> {
    let m = trans.n_states();
    let t_len = le.len() / m;
    if t_len == 0 {
        return Ok(None);
    }
    let mut f = Filtered {
        off: vec![0],
        idx: Vec::new(),
        val: Vec::new(),
        dropped: Vec::with_capacity(t_len),
        top: Vec::with_capacity(t_len),
        log_likelihood: 0.0,
    };
    let first = &le[..m];
    let mut a0: Vec<f64> = log_prior.iter().zip(first).map(|(p, l)| p + l).collect();
    f.log_likelihood = from_log(&mut a0)?.0;
    f.top.push(max_of(first));
    let all: Vec<usize> = (0..m).collect();
    let d = keep_active(&all, &a0, &mut f);
    f.dropped.push(d);
    if crowded(f.off[1] - f.off[0], m) {
        return Ok(None);
    }
    let mut w = Work {
        pred: vec![0.0; m],
        rows: Vec::new(),
    };
    let mut cur = Vec::new();
    for t in 1..t_len {
        let row = &le[t * m..(t + 1) * m];
        let top = max_of(row);
        let (lo, hi) = if keep {
            (f.off[t - 1], f.off[t])
        } else {
            (0, f.idx.len())
        };
        // The columns scattered without tracking which rows they reach (a branch per entry
        // in the inner loop), then one scan of the M predictions for those that are not 0,
        // which clears them for the next frame. A row whose products all underflowed to 0
        // is left out, as it would be below the floor.
        for (&j, &a) in f.idx[lo..hi].iter().zip(&f.val[lo..hi]) {
            let (to, p) = trans.outgoing(j);
            for (&i, &pij) in to.iter().zip(p) {
                w.pred[i] += pij * a;
            }
        }
        w.rows.clear();
        cur.clear();
        let mut c = 0.0;
        for (i, p) in w.pred.iter_mut().enumerate() {
            if *p != 0.0 {
                let a = *p * exp_nonpositive(row[i] - top);
                *p = 0.0;
                w.rows.push(i);
                cur.push(a);
                c += a;
            }
        }
        let d_prev = f.dropped[t - 1];
        if c.is_nan() || c < TINY || d_prev > PRUNE_TOL * c {
            return Ok(None);
        }
        f.log_likelihood += top + c.ln();
        let inv = 1.0 / c;
        cur.iter_mut().for_each(|a| *a *= inv);
        if !keep {
            f.idx.clear();
            f.val.clear();
            f.off.truncate(1);
        }
        let d = keep_active(&w.rows, &cur, &mut f);
        if crowded(f.off[f.off.len() - 1] - f.off[f.off.len() - 2], m) {
            return Ok(None);
        }
        f.dropped.push(d);
        f.top.push(top);
    }
    Ok(Some(f))
}

/// The sequence log-likelihood on the active states; None where the dense tiers must
/// take over.
pub(crate) fn log_likelihood(
    le: &[f64],
    trans: &Transition,
    log_prior: &[f64],
) -> Result<Option<f64>> {
    Ok(forward(le, trans, log_prior, false)?.map(|f| f.log_likelihood))
}

/// The smoothed posterior on the active states (as `scaled::posterior`); None where the
/// dense tiers must take over.
pub(crate) fn posterior(
    le: &[f64],
    trans: &Transition,
    log_prior: &[f64],
    positions: &[f64],
    marginals: bool,
) -> Result<Option<Posterior>> {
    let m = trans.n_states();
    let t_len = le.len() / m;
    let Some(f) = forward(le, trans, log_prior, true)? else {
        return Ok(None);
    };
    let mut means = vec![0.0; 2 * t_len];
    let mut spread = vec![0.0; t_len];
    let mut post = if marginals {
        vec![0.0; t_len * m]
    } else {
        Vec::new()
    };
    let mut u = vec![0.0; m];
    let mut beta: Vec<f64> = vec![1.0; f.off[t_len] - f.off[t_len - 1]];
    let mut prev = Vec::new();
    let mut gamma = Vec::new();
    let mut pos = Vec::new();
    // beta off A_t is at most this (1 at the last frame, where beta = 1 everywhere).
    let mut beta_bound = 1.0;
    for t in (0..t_len).rev() {
        let (lo, hi) = (f.off[t], f.off[t + 1]);
        let (states, alpha) = (&f.idx[lo..hi], &f.val[lo..hi]);
        let alpha = alpha.iter().copied();
        if combine_active(alpha, &beta, f.dropped[t], beta_bound, &mut gamma).is_none() {
            return Ok(None);
        }
        pos.clear();
        pos.extend(
            states
                .iter()
                .flat_map(|&i| [positions[2 * i], positions[2 * i + 1]]),
        );
        let (c, sp) = mean_and_spread(&gamma, &pos);
        means[2 * t..2 * t + 2].copy_from_slice(&c);
        spread[t] = sp;
        if marginals {
            for (&i, &g) in states.iter().zip(&gamma) {
                post[t * m + i] = g;
            }
        }
        if t == 0 {
            break;
        }
        let (row, top) = (&le[t * m..(t + 1) * m], f.top[t]);
        let e = |i: usize| exp_nonpositive(row[i] - top);
        let before = &f.idx[f.off[t - 1]..f.off[t]];
        let Some(bound) = retreat_active(trans, states, &beta, e, before, &mut u, &mut prev) else {
            return Ok(None);
        };
        beta_bound = bound;
        std::mem::swap(&mut beta, &mut prev);
    }
    Ok(Some(Posterior {
        means,
        spread,
        log_likelihood: f.log_likelihood,
        marginals: marginals.then_some(post),
    }))
}

/// The states of a distribution `p` over all states above [`NEGLIGIBLE`] times its largest,
/// ascending, into `states`; returns the mass left out.
pub(crate) fn active_states(p: &[f64], states: &mut Vec<usize>) -> f64 {
    let floor = NEGLIGIBLE * p.iter().copied().fold(0.0, f64::max);
    states.clear();
    let mut dropped = 0.0;
    for (i, &v) in p.iter().enumerate() {
        if v > floor {
            states.push(i);
        } else {
            dropped += v;
        }
    }
    dropped
}

/// One backward step on the active states: u = e_t * beta_t on A_t (`states`, `beta` on
/// them, `e(i)` frame t's scaled emission), then beta_(t-1) on A_(t-1) (`before`) by the
/// columns of P into `prev`, normalised to a maximum of 1. `u` is scratch over all states,
/// zero before and after. Returns the bound on beta_(t-1) off A_(t-1), max u / max
/// beta_(t-1) (there it is a mixture of u), or None when beta_(t-1) vanishes or overflows.
pub(crate) fn retreat_active(
    trans: &Transition,
    states: &[usize],
    beta: &[f64],
    e: impl Fn(usize) -> f64,
    before: &[usize],
    u: &mut [f64],
    prev: &mut Vec<f64>,
) -> Option<f64> {
    let mut max_u = 0.0f64;
    for (&i, &b) in states.iter().zip(beta) {
        u[i] = e(i) * b;
        max_u = max_u.max(u[i]);
    }
    prev.clear();
    for &j in before {
        let (to, p) = trans.outgoing(j);
        prev.push(sparse_dot(to, p, u));
    }
    for &i in states {
        u[i] = 0.0;
    }
    let mb = prev.iter().copied().fold(0.0, f64::max);
    if !(mb > 0.0 && mb.is_finite()) {
        return None;
    }
    prev.iter_mut().for_each(|b| *b /= mb);
    Some(max_u / mb)
}

/// gamma = alpha * beta on the active states A_t, normalised, into `gamma`; None when the
/// overlap is below `TINY`, or when the states left out of A_t (`dropped` of alpha_t's mass,
/// beta_t at most `beta_bound` there) could weigh more than [`PRUNE_TOL`] of it.
pub(crate) fn combine_active(
    alpha: impl Iterator<Item = f64>,
    beta: &[f64],
    dropped: f64,
    beta_bound: f64,
    gamma: &mut Vec<f64>,
) -> Option<()> {
    gamma.clear();
    gamma.extend(alpha.zip(beta).map(|(a, b)| a * b));
    let s: f64 = gamma.iter().sum();
    if s.is_nan() || s < TINY || dropped * beta_bound > PRUNE_TOL * s {
        return None;
    }
    gamma.iter_mut().for_each(|g| *g /= s);
    Some(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hmm::forward_backward as logspace;
    use crate::hmm::gaussian::GaussianKernel;
    use crate::hmm::scaled::assert_same_posterior;
    use crate::mesh::ring_disk;

    /// A target walking around a ring, seen with emissions of sharpness `sharp`.
    fn case(sharp: f64) -> (Transition, Vec<f64>, Vec<f64>, Vec<f64>) {
        let mesh = ring_disk(8, 16).unwrap();
        let c = mesh.centroids();
        let trans = GaussianKernel::new(&mesh, 0.5)
            .unwrap()
            .transition(0.1, 3.0)
            .unwrap();
        let lp: Vec<f64> = trans.stationary().unwrap().iter().map(|p| p.ln()).collect();
        let mut le = Vec::new();
        for t in 0..80 {
            let a = 0.07 * t as f64;
            let target = [0.5 * a.cos(), 0.5 * a.sin()];
            le.extend(
                c.iter()
                    .map(|p| -sharp * ((p[0] - target[0]).powi(2) + (p[1] - target[1]).powi(2))),
            );
        }
        let pos = c.iter().flat_map(|p| [p[0], p[1]]).collect();
        (trans, le, lp, pos)
    }

    /// Sharp emissions: the active-state recursions run, and give the log-space
    /// recursions' marginals, means, spreads and log-likelihood (the checks bound the
    /// difference by 80 frames * 1e-13).
    #[test]
    fn equals_log_space_on_sharp_emissions() {
        for sharp in [300.0, 3000.0] {
            let (trans, le, lp, pos) = case(sharp);
            let m = trans.n_states();
            let (reference, ll) = logspace::marginals(&le, &trans, &lp, true).unwrap();
            let p = posterior(&le, &trans, &lp, &pos, true)
                .unwrap()
                .expect("sparse path");
            assert_same_posterior(&p, &reference, ll, &pos, m);
            let l = log_likelihood(&le, &trans, &lp)
                .unwrap()
                .expect("sparse path");
            assert!((l - ll).abs() < 1e-9 * ll.abs());
        }
    }

    /// Broad emissions keep most states active: the dense recursions are cheaper, and
    /// the active-state ones decline.
    #[test]
    fn declines_broad_emissions() {
        let (trans, le, lp, pos) = case(0.5);
        assert!(posterior(&le, &trans, &lp, &pos, false).unwrap().is_none());
        assert!(log_likelihood(&le, &trans, &lp).unwrap().is_none());
    }
}
