//! Log-space Viterbi over a sparse transition: O(T nnz(P)) time, one small back-pointer per
//! (frame, state).
//!
//! Ties are broken deterministically towards the smaller state index, both for the best
//! predecessor and for the final state.

use crate::error::{Error, Result};
use crate::hmm::transition::Transition;

/// Checks a (T x M) row-major log-emission table: -inf allowed, NaN and +inf refused.
pub fn check_log_table(arg: &str, values: &[f64], m: usize) -> Result<usize> {
    if m == 0 || values.len() % m != 0 {
        return Err(Error::arg(
            arg,
            format!("expected rows of {m} states, got {} values", values.len()),
        ));
    }
    let t = values.len() / m;
    if t == 0 {
        return Err(Error::arg(arg, "expected at least one frame, got 0"));
    }
    // A branch-free scan first (`|`, not `||`: it vectorises, and this check reads every
    // entry of large tables); the position only when something is wrong.
    let bad = |v: f64| v.is_nan() | (v == f64::INFINITY);
    if values.iter().fold(false, |any, &v| any | bad(v)) {
        let k = values.iter().position(|&v| bad(v)).unwrap_or(0);
        return Err(Error::arg(
            arg,
            format!(
                "log-probabilities must be < +inf and not NaN, got {} at frame {}, state {}",
                values[k],
                k / m,
                k % m
            ),
        ));
    }
    Ok(t)
}

/// The most likely state sequence and its log-probability (log prior + transitions +
/// emissions). `log_prior` has one entry per state.
pub fn viterbi(
    log_emission: &[f64],
    trans: &Transition,
    log_prior: &[f64],
) -> Result<(Vec<usize>, f64)> {
    check_inputs(log_emission, trans, log_prior)?;
    with_back_pointer!(trans.max_in_degree(), run(log_emission, trans, log_prior))
}

/// Calls `f::<B>(args)` with B the narrowest back-pointer type that holds a position in
/// the longest incoming list (`max_in`): u8 for meshes, a quarter of the memory of u32.
macro_rules! with_back_pointer {
    ($max_in:expr, $f:ident($($arg:expr),* $(,)?)) => {
        match $max_in {
            0..=256 => $f::<u8>($($arg),*),
            257..=65536 => $f::<u16>($($arg),*),
            _ => $f::<u32>($($arg),*),
        }
    };
}
pub(crate) use with_back_pointer;

/// Checks the log-emission table against the transition and the log prior; returns the
/// number of frames (rows of the table).
pub fn check_inputs(log_emission: &[f64], trans: &Transition, log_prior: &[f64]) -> Result<usize> {
    let m = trans.n_states();
    let t = check_log_table("log_emission", log_emission, m)?;
    check_prior_entries(log_prior, m)?;
    Ok(t)
}

/// One log-probability per state, none NaN or +inf (-inf allowed). Viterbi takes any such
/// vector; `hmm::check_log_prior` also asks that it be normalised.
pub fn check_prior_entries(log_prior: &[f64], m: usize) -> Result<()> {
    if log_prior.len() != m {
        return Err(Error::arg(
            "log_prior",
            format!(
                "expected {m} entries (one per state), got {}",
                log_prior.len()
            ),
        ));
    }
    check_log_table("log_prior", log_prior, m).map(|_| ())
}

/// The error for a sequence that no state path can explain.
/// The first index of the largest value and that value (0 and -inf when there is none
/// above -inf): the decoders' final state, and an estimate's most probable state.
pub(crate) fn first_max(values: impl IntoIterator<Item = f64>) -> (usize, f64) {
    let (mut state, mut best) = (0, f64::NEG_INFINITY);
    for (i, v) in values.into_iter().enumerate() {
        if v > best {
            best = v;
            state = i;
        }
    }
    (state, best)
}

/// [`first_max`] of a slice, without the running maximum's chain of dependent steps: the
/// largest by eight interleaved maxima, then the first entry equal to it (the emission's
/// best state per frame over thousands of states).
pub(crate) fn first_max_of(values: &[f64]) -> (usize, f64) {
    let mut lanes = [f64::NEG_INFINITY; 8];
    let chunks = values.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for k in 0..8 {
            lanes[k] = if c[k] > lanes[k] { c[k] } else { lanes[k] };
        }
    }
    let (_, best) = first_max(lanes.iter().chain(rest).copied());
    if best == f64::NEG_INFINITY {
        return (0, best);
    }
    let state = values.iter().position(|&v| v == best).unwrap_or(0);
    (state, best)
}

pub fn infeasible() -> Error {
    Error::infeasible(
        "log_emission",
        "no state sequence has non-zero probability under the prior, transition and emissions",
    )
}

/// A back-pointer: the position of the best predecessor within the state's incoming list.
pub trait BackPointer: Copy + Default + Send + Sync {
    fn from_pos(k: usize) -> Self;
    fn pos(self) -> usize;
}

macro_rules! back_pointer {
    ($t:ty) => {
        impl BackPointer for $t {
            fn from_pos(k: usize) -> Self {
                k as $t
            }
            fn pos(self) -> usize {
                self as usize
            }
        }
    };
}
back_pointer!(u8);
back_pointer!(u16);
back_pointer!(u32);

fn run<B: BackPointer>(
    log_emission: &[f64],
    trans: &Transition,
    log_prior: &[f64],
) -> Result<(Vec<usize>, f64)> {
    let m = trans.n_states();
    let t_len = log_emission.len() / m;
    let mut delta: Vec<f64> = log_prior
        .iter()
        .zip(&log_emission[..m])
        .map(|(a, b)| a + b)
        .collect();
    let mut next = vec![f64::NEG_INFINITY; m];
    let mut back = vec![B::default(); (t_len - 1) * m];
    for t in 1..t_len {
        let em = &log_emission[t * m..(t + 1) * m];
        let bp = &mut back[(t - 1) * m..t * m];
        for i in 0..m {
            let (src, lp) = trans.incoming(i);
            let (mut best, mut arg) = (f64::NEG_INFINITY, 0);
            for (k, (&j, &l)) in src.iter().zip(lp).enumerate() {
                let v = delta[j] + l;
                if v > best {
                    best = v;
                    arg = k;
                }
            }
            next[i] = best + em[i];
            bp[i] = B::from_pos(arg);
        }
        std::mem::swap(&mut delta, &mut next);
    }
    let (mut state, best) = first_max(delta.iter().copied());
    if best == f64::NEG_INFINITY {
        return Err(infeasible());
    }
    let mut path = vec![0; t_len];
    path[t_len - 1] = state;
    for t in (1..t_len).rev() {
        let k = back[(t - 1) * m + state].pos();
        state = trans.incoming(state).0[k];
        path[t - 1] = state;
    }
    Ok((path, best))
}

#[cfg(test)]
mod tests {
    /// The slice version against the running maximum, with ties, NaN and infinities.
    #[test]
    fn first_max_of_a_slice_is_first_max() {
        let cases: Vec<Vec<f64>> = vec![
            vec![],
            vec![f64::NAN, f64::NEG_INFINITY, f64::NAN],
            vec![1.0, 3.0, 3.0, 2.0, 3.0, f64::NAN, 0.5, 3.0, 3.0, 1.0, 3.0],
            (0..37).map(|i| ((i * 7919) % 23) as f64).collect(),
            (0..40)
                .map(|i| if i == 39 { f64::INFINITY } else { -(i as f64) })
                .collect(),
        ];
        for v in cases {
            let a = first_max(v.iter().copied());
            let b = first_max_of(&v);
            assert_eq!(a.0, b.0, "{v:?}");
            assert_eq!(a.1.to_bits(), b.1.to_bits(), "{v:?}");
        }
    }

    use super::*;

    /// Brute force over all M^T sequences.
    fn brute(le: &[f64], p: &[[f64; 3]; 3], prior: &[f64]) -> (Vec<usize>, f64) {
        let t = le.len() / 3;
        let mut best = (vec![], f64::NEG_INFINITY);
        for code in 0..3usize.pow(t as u32) {
            let s: Vec<usize> = (0..t).map(|k| code / 3usize.pow(k as u32) % 3).collect();
            let mut lp = prior[s[0]].ln() + le[s[0]];
            for k in 1..t {
                lp += p[s[k]][s[k - 1]].ln() + le[k * 3 + s[k]];
            }
            if lp > best.1 {
                best = (s, lp);
            }
        }
        best
    }

    #[test]
    fn matches_brute_force() {
        let p = [[0.5, 0.2, 0.0], [0.5, 0.3, 0.4], [0.0, 0.5, 0.6]];
        let (mut ptr, mut idx, mut val) = (vec![0], vec![], vec![]);
        for j in 0..3 {
            for (i, row) in p.iter().enumerate() {
                if row[j] > 0.0 {
                    idx.push(i);
                    val.push(row[j]);
                }
            }
            ptr.push(idx.len());
        }
        let tr = Transition::from_csc(3, &ptr, &idx, &val).unwrap();
        let le: Vec<f64> = (0..15).map(|k| -(((k * 37) % 11) as f64) / 3.0).collect();
        let prior = [0.2, 0.5, 0.3];
        let (path, lp) = viterbi(&le, &tr, &prior.map(f64::ln)).unwrap();
        let (bp, blp) = brute(&le, &p, &prior);
        assert_eq!(path, bp);
        assert!((lp - blp).abs() < 1e-12);
    }

    #[test]
    fn impossible_sequences_are_an_error() {
        let tr = Transition::from_csc(2, &[0, 1, 2], &[0, 1], &[1.0, 1.0]).unwrap();
        let ninf = f64::NEG_INFINITY;
        // Start in state 0 only, then state 0 is impossible at frame 1: no path.
        let r = viterbi(&[0.0, 0.0, ninf, 0.0], &tr, &[0.0, ninf]);
        assert!(matches!(r, Err(Error::Infeasible { .. })));
        assert!(viterbi(&[0.0, f64::NAN], &tr, &[0.0, 0.0]).is_err());
        assert!(viterbi(&[], &tr, &[0.0, 0.0]).is_err());
    }
}
