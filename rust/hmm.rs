//! Forward-backward over a sparse transition, scaled so that it stays finite however
//! peaked the emissions are: each step combines predicted probabilities with the emission
//! in log space and renormalises by the step's largest term before leaving log space.

use crate::error::{Error, Result};
use crate::transition::Transition;
use crate::viterbi::check_log_table;

/// One forward step: the filtered distribution `p` (sums to 1) becomes the filtered
/// distribution after propagating and weighting by `log_em`; returns log p(y_t | y_<t).
pub fn forward_step(
    trans: &Transition,
    p: &mut [f64],
    log_em: &[f64],
    scratch: &mut [f64],
) -> Result<f64> {
    trans.propagate(p, scratch);
    weigh(scratch, log_em, p)
}

/// p <- normalise(pred * exp(log_em)); returns the log of the normaliser.
fn weigh(pred: &[f64], log_em: &[f64], out: &mut [f64]) -> Result<f64> {
    let mut top = f64::NEG_INFINITY;
    for ((o, &q), &e) in out.iter_mut().zip(pred).zip(log_em) {
        *o = if q > 0.0 { q.ln() + e } else { f64::NEG_INFINITY };
        top = top.max(*o);
    }
    if top == f64::NEG_INFINITY {
        return Err(Error::infeasible(
            "log_emission",
            "no state sequence has non-zero probability under the prior, transition and emissions",
        ));
    }
    let mut total = 0.0;
    for o in out.iter_mut() {
        *o = (*o - top).exp();
        total += *o;
    }
    for o in out.iter_mut() {
        *o /= total;
    }
    Ok(top + total.ln())
}

/// Filtered marginals p(q_t | y_<=t) (T x M, row-major) and the sequence log-likelihood.
pub fn forward(log_emission: &[f64], trans: &Transition, prior: &[f64]) -> Result<(Vec<f64>, f64)> {
    let m = trans.n_states();
    let t_len = check_log_table("log_emission", log_emission, m)?;
    check_prior(prior, m)?;
    let mut alpha = vec![0.0; t_len * m];
    let mut ll = weigh(prior, &log_emission[..m], &mut alpha[..m])?;
    let mut scratch = vec![0.0; m];
    for t in 1..t_len {
        let (done, rest) = alpha.split_at_mut(t * m);
        let cur = &mut rest[..m];
        cur.copy_from_slice(&done[(t - 1) * m..]);
        ll += forward_step(trans, cur, &log_emission[t * m..(t + 1) * m], &mut scratch)?;
    }
    Ok((alpha, ll))
}

/// Posterior marginals p(q_t | y_1..T) (T x M, row-major) and the sequence log-likelihood.
pub fn forward_backward(
    log_emission: &[f64],
    trans: &Transition,
    prior: &[f64],
) -> Result<(Vec<f64>, f64)> {
    let m = trans.n_states();
    let (mut post, ll) = forward(log_emission, trans, prior)?;
    let t_len = post.len() / m;
    // log beta_t, kept one frame at a time.
    let mut log_beta = vec![0.0; m];
    let mut w = vec![0.0; m];
    for t in (0..t_len).rev() {
        if t + 1 < t_len {
            let em = &log_emission[(t + 1) * m..(t + 2) * m];
            let mut top = f64::NEG_INFINITY;
            for ((wi, &e), &b) in w.iter_mut().zip(em).zip(&log_beta) {
                *wi = e + b;
                top = top.max(*wi);
            }
            for wi in w.iter_mut() {
                *wi = (*wi - top).exp();
            }
            for (j, lb) in log_beta.iter_mut().enumerate() {
                let (dst, val) = trans.outgoing(j);
                let s: f64 = dst.iter().zip(val).map(|(&i, &p)| p * w[i]).sum();
                *lb = s.ln() + top;
            }
        }
        let row = &mut post[t * m..(t + 1) * m];
        let mut top = f64::NEG_INFINITY;
        for (g, &b) in row.iter_mut().zip(&log_beta) {
            *g = if *g > 0.0 { g.ln() + b } else { f64::NEG_INFINITY };
            top = top.max(*g);
        }
        let mut total = 0.0;
        for g in row.iter_mut() {
            *g = (*g - top).exp();
            total += *g;
        }
        for g in row.iter_mut() {
            *g /= total;
        }
    }
    Ok((post, ll))
}

/// A prior must be a probability vector over the states.
pub fn check_prior(prior: &[f64], m: usize) -> Result<()> {
    if prior.len() != m {
        return Err(Error::arg(
            "log_prior",
            format!("expected {m} entries (one per state), got {}", prior.len()),
        ));
    }
    if prior.iter().any(|p| !p.is_finite() || *p < 0.0) {
        return Err(Error::arg("log_prior", "probabilities must be finite and >= 0"));
    }
    let s: f64 = prior.iter().sum();
    if (s - 1.0).abs() > 1e-9 {
        return Err(Error::arg("log_prior", format!("exp(log_prior) sums to {s}, expected 1")));
    }
    Ok(())
}
