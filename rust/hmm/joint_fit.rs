//! The multi-target tracker's fit of a set of targets to each frame (`JointLikelihood.fit`
//! in `track/multi_model.py`, docs/multi-target.md): the targets' contributions c_k (the
//! joint model's share of each in the voltages of all together) with non-negative
//! amplitudes (least squares, Lawson-Hanson's active set on the K x K Gram matrix), then
//! each target's local correction (its L directions, least squares off the contributions'
//! span). One frame at a time: K is a few targets, and a frame's whole fit is a few
//! microseconds, where the per-frame calls of scipy's NNLS and numpy cost ~50 each.

use crate::dense::dot;
use crate::error::{ensure_finite, Error, Result};
use crate::hmm::one_more::orthonormal_rows;

/// Iterations of Lawson-Hanson's outer loop per variable: it adds one variable each, and
/// the inner loop removes at least one, so a few times K ends it.
const ITERATIONS_PER_VARIABLE: usize = 3;

/// The fits of `frames` (T x n) with targets `states` (T x K, negative = none):
/// `contributions` (T x K x n, the joint model's, rows of absent targets unused) and the
/// states' local `corrections` (M x L x n).
pub struct JointFit {
    /// (T x n) the fitted voltages: contributions with their amplitudes, plus the
    /// corrections' least-squares part of the rest.
    pub signal: Vec<f64>,
    /// (T x K (1 + L) x n) an orthonormal basis of everything fitted (the contributions of
    /// the frame's targets, then their corrections, by Gram-Schmidt; zero rows unused).
    pub basis: Vec<f64>,
    /// (T x K) the contributions' amplitudes (0 for an absent target).
    pub amplitudes: Vec<f64>,
}

/// Shapes of [`fit_frames`]' arguments.
pub struct Shapes {
    pub t: usize,
    pub k: usize,
    pub n: usize,
    pub m: usize,
    pub l: usize,
}

pub fn fit_frames(
    frames: &[f64],
    states: &[i64],
    contributions: &[f64],
    corrections: &[f64],
    s: &Shapes,
) -> Result<JointFit> {
    let (t, k, n, l) = (s.t, s.k, s.n, s.l);
    let checks = [
        ("frames", frames.len(), t * n),
        ("states", states.len(), t * k),
        ("contributions", contributions.len(), t * k * n),
        ("corrections", corrections.len(), s.m * l * n),
    ];
    for (arg, got, want) in checks {
        if got != want {
            return Err(Error::arg(
                arg,
                format!("expected {want} values (T = {t}, K = {k}, n = {n}, L = {l}), got {got}"),
            ));
        }
    }
    if let Some(&bad) = states.iter().find(|&&x| x >= s.m as i64) {
        return Err(Error::arg(
            "states",
            format!("state {bad} out of range for {} states", s.m),
        ));
    }
    ensure_finite("frames", frames)?;
    ensure_finite("contributions", contributions)?;
    let width = k * (1 + l);
    let mut out = JointFit {
        signal: vec![0.0; t * n],
        basis: vec![0.0; t * width * n],
        amplitudes: vec![0.0; t * k],
    };
    let mut rows = Vec::with_capacity(width * n);
    for ti in 0..t {
        let live: Vec<usize> = (0..k).filter(|&j| states[ti * k + j] >= 0).collect();
        if live.is_empty() {
            continue;
        }
        let y = &frames[ti * n..(ti + 1) * n];
        let c = |j: usize| &contributions[(ti * k + j) * n..(ti * k + j + 1) * n];
        let cols: Vec<&[f64]> = live.iter().map(|&j| c(j)).collect();
        let a = nnls(&cols, y);
        rows.clear();
        for col in &cols {
            rows.extend_from_slice(col);
        }
        for &j in &live {
            let st = states[ti * k + j] as usize;
            rows.extend_from_slice(&corrections[st * l * n..(st + 1) * l * n]);
        }
        // The contributions were checked whole; of the corrections, the rows in use.
        ensure_finite("corrections", &rows[live.len() * n..])?;
        orthonormal_rows(&mut rows, n);
        let signal = &mut out.signal[ti * n..(ti + 1) * n];
        for (col, &aj) in cols.iter().zip(&a) {
            for (v, &x) in signal.iter_mut().zip(col.iter()) {
                *v += aj * x;
            }
        }
        let resid: Vec<f64> = y.iter().zip(signal.iter()).map(|(a, b)| a - b).collect();
        for q in rows[live.len() * n..].chunks(n) {
            let coef = dot(q, &resid);
            for (v, &x) in signal.iter_mut().zip(q) {
                *v += coef * x;
            }
        }
        out.basis[ti * width * n..ti * width * n + rows.len()].copy_from_slice(&rows);
        for (&j, &aj) in live.iter().zip(&a) {
            out.amplitudes[ti * k + j] = aj;
        }
    }
    Ok(out)
}

/// argmin_{a >= 0} |sum_j a_j cols_j - y|: Lawson and Hanson's active-set algorithm on the
/// normal equations (G = C C^T, b = C y), each passive set solved by Cholesky. A variable
/// whose Cholesky pivot vanishes (its column in the span of the passive ones) stays at 0.
fn nnls(cols: &[&[f64]], y: &[f64]) -> Vec<f64> {
    let p = cols.len();
    let mut g = vec![0.0; p * p];
    for i in 0..p {
        for j in 0..=i {
            let v = dot(cols[i], cols[j]);
            (g[i * p + j], g[j * p + i]) = (v, v);
        }
    }
    let b: Vec<f64> = cols.iter().map(|c| dot(c, y)).collect();
    let scale = (0..p).map(|i| g[i * p + i]).fold(0.0, f64::max);
    let tol = 1e-12
        * scale.max(f64::MIN_POSITIVE)
        * b.iter().map(|v| v.abs()).fold(0.0, f64::max).max(1.0);
    let mut a = vec![0.0; p];
    let mut passive = vec![false; p];
    for _ in 0..ITERATIONS_PER_VARIABLE * p.max(1) {
        let w: Vec<f64> = (0..p)
            .map(|i| b[i] - dot(&g[i * p..(i + 1) * p], &a))
            .collect();
        let next = (0..p)
            .filter(|&i| !passive[i] && w[i] > tol)
            .max_by(|&i, &j| w[i].total_cmp(&w[j]));
        let Some(j) = next else { break };
        passive[j] = true;
        // Each pass drops at least one variable (the one that limits the step), so it ends.
        for _ in 0..p {
            let z = solve_passive(&g, &b, &passive, scale);
            if (0..p).all(|i| !passive[i] || z[i] > 0.0) {
                a = z;
                break;
            }
            // Step from a towards z as far as feasibility allows; drop what reaches 0.
            let (limit, alpha) = (0..p)
                .filter(|&i| passive[i] && z[i] <= 0.0)
                .map(|i| {
                    (
                        i,
                        if a[i] > 0.0 {
                            a[i] / (a[i] - z[i])
                        } else {
                            0.0
                        },
                    )
                })
                .min_by(|x, y| x.1.total_cmp(&y.1))
                .unwrap_or((j, 0.0));
            for i in 0..p {
                if passive[i] {
                    a[i] += alpha * (z[i] - a[i]);
                    if i == limit || a[i] <= 0.0 {
                        (passive[i], a[i]) = (false, 0.0);
                    }
                }
            }
        }
    }
    a
}

/// The least-squares solution on the passive variables (zero elsewhere), by Cholesky of
/// their block of `g`; a pivot below 1e-13 of the largest diagonal `scale` leaves its
/// variable at 0 (dependent on those before it).
fn solve_passive(g: &[f64], b: &[f64], passive: &[bool], scale: f64) -> Vec<f64> {
    let p = b.len();
    let idx: Vec<usize> = (0..p).filter(|&i| passive[i]).collect();
    let q = idx.len();
    let mut lo = vec![0.0; q * q];
    let mut ok = vec![true; q];
    for i in 0..q {
        for j in 0..=i {
            let mut v = g[idx[i] * p + idx[j]];
            for r in 0..j {
                v -= lo[i * q + r] * lo[j * q + r];
            }
            if i == j {
                if v > 1e-13 * scale {
                    lo[i * q + i] = v.sqrt();
                } else {
                    ok[i] = false;
                    lo[i * q + i] = 1.0;
                }
            } else {
                lo[i * q + j] = if ok[j] { v / lo[j * q + j] } else { 0.0 };
            }
        }
        if !ok[i] {
            lo[i * q..i * q + i].fill(0.0);
        }
    }
    let mut x = vec![0.0; q];
    for i in 0..q {
        let v = b[idx[i]] - (0..i).map(|r| lo[i * q + r] * x[r]).sum::<f64>();
        x[i] = if ok[i] { v / lo[i * q + i] } else { 0.0 };
    }
    for i in (0..q).rev() {
        let v = x[i] - (i + 1..q).map(|r| lo[r * q + i] * x[r]).sum::<f64>();
        x[i] = if ok[i] { v / lo[i * q + i] } else { 0.0 };
    }
    let mut z = vec![0.0; p];
    for (i, &v) in idx.iter().zip(&x) {
        z[*i] = v;
    }
    z
}

#[cfg(test)]
mod tests {
    use super::*;

    /// NNLS against the best of every support's unconstrained least squares (brute force
    /// over the 2^p supports, each by the normal equations): the optimum is a support's
    /// solution with positive coefficients, of the least residual.
    #[test]
    fn nnls_is_the_best_feasible_support() {
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        for _ in 0..200 {
            let (p, n) = (3, 9);
            let cols: Vec<Vec<f64>> = (0..p).map(|_| (0..n).map(|_| rnd()).collect()).collect();
            let y: Vec<f64> = (0..n).map(|_| rnd()).collect();
            let refs: Vec<&[f64]> = cols.iter().map(|c| c.as_slice()).collect();
            let a = nnls(&refs, &y);
            let resid = |a: &[f64]| -> f64 {
                (0..n)
                    .map(|i| (y[i] - (0..p).map(|j| a[j] * cols[j][i]).sum::<f64>()).powi(2))
                    .sum()
            };
            let mut best = resid(&vec![0.0; p]);
            for mask in 1..(1 << p) {
                let passive: Vec<bool> = (0..p).map(|j| mask >> j & 1 == 1).collect();
                let mut g = vec![0.0; p * p];
                for i in 0..p {
                    for j in 0..p {
                        g[i * p + j] = dot(&cols[i], &cols[j]);
                    }
                }
                let b: Vec<f64> = cols.iter().map(|c| dot(c, &y)).collect();
                let z = solve_passive(&g, &b, &passive, 1.0);
                if (0..p).all(|j| !passive[j] || z[j] > 0.0) {
                    best = best.min(resid(&z));
                }
            }
            assert!(a.iter().all(|&v| v >= 0.0));
            assert!((resid(&a) - best).abs() < 1e-12 * best.max(1.0), "{a:?}");
        }
    }

    #[test]
    fn a_column_in_the_span_of_the_others_stays_at_zero() {
        let (c0, c1) = (vec![1.0, 0.0, 0.0], vec![0.0, 1.0, 0.0]);
        let c2: Vec<f64> = c0.iter().zip(&c1).map(|(a, b)| a + b).collect();
        let a = nnls(&[&c0, &c1, &c2], &[2.0, 3.0, 1.0]);
        let fit: Vec<f64> = (0..3)
            .map(|i| a[0] * c0[i] + a[1] * c1[i] + a[2] * c2[i])
            .collect();
        assert!(
            (fit[0] - 2.0).abs() < 1e-12 && (fit[1] - 3.0).abs() < 1e-12,
            "{a:?}"
        );
    }

    #[test]
    fn refuses_bad_arguments() {
        let s = Shapes {
            t: 1,
            k: 1,
            n: 2,
            m: 1,
            l: 1,
        };
        let ok = fit_frames(&[1.0, 2.0], &[0], &[1.0, 0.0], &[0.0, 1.0], &s);
        assert!(ok.is_ok());
        assert!(fit_frames(&[1.0], &[0], &[1.0, 0.0], &[0.0, 1.0], &s).is_err());
        assert!(fit_frames(&[1.0, 2.0], &[1], &[1.0, 0.0], &[0.0, 1.0], &s).is_err());
        assert!(fit_frames(&[f64::NAN, 2.0], &[0], &[1.0, 0.0], &[0.0, 1.0], &s).is_err());
    }
}
