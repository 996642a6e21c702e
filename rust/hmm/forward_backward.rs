//! Forward-backward over a sparse transition, in log space, finite however peaked the
//! emissions are. Each step sums probabilities shifted by the largest log term. A state
//! whose shifted sum underflows (below 1e-280 of the largest) would drop out for good, and a
//! later, strongly peaked emission could then find no reachable state at all; such a state
//! is instead carried at its largest incoming log term, a lower bound within log(degree) of
//! the exact value. It keeps every reachable state alive at the cost of one add-max per
//! neighbour, where an exact log-sum-exp would cost an exponential per neighbour.

use crate::error::{Error, Result};
use crate::hmm::transition::Transition;
use crate::hmm::viterbi::{check_log_table, check_prior_entries};

/// Below this a shifted sum may have lost terms to underflow: recompute exactly.
const UNDERFLOW: f64 = 1e-280;

fn log_sum_exp(values: impl Iterator<Item = f64> + Clone) -> f64 {
    let top = values.clone().fold(f64::NEG_INFINITY, f64::max);
    if top == f64::NEG_INFINITY {
        return top;
    }
    top + values.map(|v| (v - top).exp()).sum::<f64>().ln()
}

/// out_i = log sum_j P(i | j) exp(log_p_j): the predicted log-distribution.
fn predict(trans: &Transition, log_p: &[f64], shifted: &mut [f64], out: &mut [f64]) {
    let top = log_p.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    for (s, &l) in shifted.iter_mut().zip(log_p) {
        *s = (l - top).exp();
    }
    for (i, o) in out.iter_mut().enumerate() {
        let (src, val) = trans.incoming_prob(i);
        let s: f64 = src.iter().zip(val).map(|(&j, &p)| p * shifted[j]).sum();
        *o = if s > UNDERFLOW {
            s.ln() + top
        } else {
            let (src, lp) = trans.incoming(i);
            src.iter()
                .zip(lp)
                .map(|(&j, &l)| log_p[j] + l)
                .fold(f64::NEG_INFINITY, f64::max)
        };
    }
}

/// out_i = log sum_j P(i | j) exp(log_p_j) (-inf where nothing arrives), for a log_p with
/// no NaN or +inf, and not all -inf. Unlike [`predict`], no state is carried at a bound:
/// the shifted terms below exp(-708) count as 0, so that a peaked message (the
/// multi-target tracker's slots') is propagated from its few live states only
/// ([`Transition::propagate`]'s column product).
pub fn predict_log(trans: &Transition, log_p: &[f64], out: &mut [f64]) {
    let top = log_p.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut shifted = vec![0.0; log_p.len()];
    crate::exp::exp_shifted(log_p, top, &mut shifted);
    trans.propagate(&shifted, out);
    for o in out.iter_mut() {
        *o = o.ln() + top;
    }
}

/// out_j = log sum_i P(i | j) exp(u_i): the backward message.
fn back_propagate(trans: &Transition, u: &[f64], shifted: &mut [f64], out: &mut [f64]) {
    let top = u.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    for (s, &l) in shifted.iter_mut().zip(u) {
        *s = (l - top).exp();
    }
    for (j, o) in out.iter_mut().enumerate() {
        let (dst, val) = trans.outgoing(j);
        let s: f64 = dst.iter().zip(val).map(|(&i, &p)| p * shifted[i]).sum();
        *o = if s > UNDERFLOW {
            s.ln() + top
        } else {
            let (dst, lp) = trans.outgoing_log(j);
            dst.iter()
                .zip(lp)
                .map(|(&i, &l)| u[i] + l)
                .fold(f64::NEG_INFINITY, f64::max)
        };
    }
}

/// The backward message log p(y_{k+1..L} | q_k) for the frame before `log_emission`'s
/// first row (L x M), up to a constant: the fixed-lag smoother's window.
pub fn backward_message(log_emission: &[f64], trans: &Transition) -> Vec<f64> {
    let m = trans.n_states();
    let mut log_beta = vec![0.0; m];
    let (mut u, mut shifted, mut next) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
    for em in log_emission.chunks(m).rev() {
        for ((ui, &e), &b) in u.iter_mut().zip(em).zip(&log_beta) {
            *ui = e + b;
        }
        back_propagate(trans, &u, &mut shifted, &mut next);
        let top = next.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        for (lb, &v) in log_beta.iter_mut().zip(&next) {
            *lb = v - top;
        }
    }
    log_beta
}

/// Normalises a log-distribution in place; returns the log of the normaliser.
pub(crate) fn normalise(log_p: &mut [f64]) -> Result<f64> {
    let c = log_sum_exp(log_p.iter().copied());
    if c == f64::NEG_INFINITY {
        return Err(Error::infeasible(
            "log_emission",
            "no state sequence has non-zero probability under the prior, transition and emissions",
        ));
    }
    for v in log_p.iter_mut() {
        *v -= c;
    }
    Ok(c)
}

/// One forward step: the filtered log-distribution `log_p` becomes that of the next frame
/// given its log-emissions; returns log p(y_t | y_<t). `scratch` holds 2 M values.
pub fn forward_step(
    trans: &Transition,
    log_p: &mut [f64],
    log_em: &[f64],
    scratch: &mut [f64],
) -> Result<f64> {
    let m = trans.n_states();
    let (shifted, pred) = scratch.split_at_mut(m);
    predict(trans, log_p, shifted, &mut pred[..m]);
    for ((o, &p), &e) in log_p.iter_mut().zip(pred.iter()).zip(log_em) {
        *o = p + e;
    }
    normalise(log_p)
}

/// Filtered log-marginals log p(q_t | y_<=t) (T x M, row-major) and the log-likelihood.
pub fn forward(
    log_emission: &[f64],
    trans: &Transition,
    log_prior: &[f64],
) -> Result<(Vec<f64>, f64)> {
    let m = trans.n_states();
    let t_len = check_log_table("log_emission", log_emission, m)?;
    check_log_prior(log_prior, m)?;
    let mut alpha = vec![0.0; t_len * m];
    for ((a, &p), &e) in alpha[..m].iter_mut().zip(log_prior).zip(&log_emission[..m]) {
        *a = p + e;
    }
    let mut ll = normalise(&mut alpha[..m])?;
    let mut scratch = vec![0.0; 2 * m];
    for t in 1..t_len {
        let (done, rest) = alpha.split_at_mut(t * m);
        let cur = &mut rest[..m];
        cur.copy_from_slice(&done[(t - 1) * m..]);
        ll += forward_step(trans, cur, &log_emission[t * m..(t + 1) * m], &mut scratch)?;
    }
    Ok((alpha, ll))
}

/// Posterior marginals p(q_t | y_1..T) (T x M, row-major, probabilities) and the
/// log-likelihood; `smooth = false` gives the filtered marginals instead.
pub fn marginals(
    log_emission: &[f64],
    trans: &Transition,
    log_prior: &[f64],
    smooth: bool,
) -> Result<(Vec<f64>, f64)> {
    let m = trans.n_states();
    let (mut post, ll) = forward(log_emission, trans, log_prior)?;
    let t_len = post.len() / m;
    let mut log_beta = vec![0.0; m];
    let (mut u, mut shifted, mut next) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
    for t in (0..t_len).rev() {
        let row = &mut post[t * m..(t + 1) * m];
        if smooth {
            if t + 1 < t_len {
                let em = &log_emission[(t + 1) * m..(t + 2) * m];
                for ((ui, &e), &b) in u.iter_mut().zip(em).zip(&log_beta) {
                    *ui = e + b;
                }
                back_propagate(trans, &u, &mut shifted, &mut next);
                // Shift to keep log beta near 0; the posterior is normalised anyway.
                let top = next.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                for (lb, &v) in log_beta.iter_mut().zip(&next) {
                    *lb = v - top;
                }
            }
            for (g, &b) in row.iter_mut().zip(&log_beta) {
                *g += b;
            }
            normalise(row)?;
        }
        for g in row.iter_mut() {
            *g = g.exp();
        }
    }
    Ok((post, ll))
}

/// A log prior must be a log-probability vector over the states.
pub fn check_log_prior(log_prior: &[f64], m: usize) -> Result<()> {
    check_prior_entries(log_prior, m)?;
    let s = log_sum_exp(log_prior.iter().copied());
    if s.abs() > 1e-9 {
        return Err(Error::arg(
            "log_prior",
            format!("exp(log_prior) sums to {}, expected 1", s.exp()),
        ));
    }
    Ok(())
}
