//! The forward log-likelihood of one sequence under several walks at once (the step
//! search's first probes: one walk at three steps). The walks' matrices are stored on the
//! union of their sparsity patterns with their values interleaved (entry k's values for
//! walks 0..LANES at `val[k]`, zero where a walk has no such entry), and so are the forward
//! messages (`alpha[j]` holds state j's probability under each walk): per entry the product
//! loads one index, one vector of values and one adjacent vector of messages, where separate
//! passes load an index, a value and a message per walk. The frame's scaled emission is
//! shared too.
//!
//! Each walk's recursion is `scaled`'s `FAST` tier step for step: the same products (the
//! entries of a message below its tier's floor left out when few remain, redone in full when
//! what they left out could matter), the same normalisation. A walk whose normaliser falls
//! below the tier's `tiny` (where `scaled::absorb` would go to log space), or whose first
//! frame is infeasible, leaves the fused pass and is run alone by
//! `scaled::dense_log_likelihood`; so every result is that of `scaled::log_likelihood` to
//! rounding (the sums run in another order, and a product left out or kept whole where the
//! separate pass chose otherwise differs by less than `PRUNE_TOL` of the step).

use crate::error::{Error, Result};
use crate::hmm::forward_backward::check_log_prior;
use crate::hmm::scaled::{self, scaled_emission, FAST, PRUNE_TOL};
use crate::hmm::sparse;
use crate::hmm::transition::Transition;
use crate::hmm::viterbi::check_log_table;

/// Walks per fused pass: four doubles fill an AVX2 register.
pub const LANES: usize = 4;
/// One value per walk, aligned so that no vector load straddles a cache line.
#[derive(Clone, Copy, Debug)]
#[repr(align(32))]
struct Lanes([f64; LANES]);

impl std::ops::Index<usize> for Lanes {
    type Output = f64;
    #[inline(always)]
    fn index(&self, l: usize) -> &f64 {
        &self.0[l]
    }
}

impl std::ops::IndexMut<usize> for Lanes {
    #[inline(always)]
    fn index_mut(&mut self, l: usize) -> &mut f64 {
        &mut self.0[l]
    }
}

const ZERO: Lanes = Lanes([0.0; LANES]);

/// The walks on the union of their entries, as flows: A_ij = P(i | j) pi_j, symmetric for
/// a reversible walk (detailed balance), so one array serves both products. Column j's
/// entries are row j's: P alpha = A x with x_j = alpha_j / pi_j, by rows (gathers) or, from
/// the few states that carry mass, by columns (scatters). Half the memory of rows and
/// columns kept apart: both then stay in a core's cache.
struct Union {
    ptr: Vec<usize>,
    idx: Vec<u32>,
    val: Vec<Lanes>,
    /// 1 / pi_j per lane (1 in the lanes past the walks).
    inv_pi: Vec<Lanes>,
}

impl Union {
    /// From 1..=LANES reversible transitions over the same states with their stationary
    /// distributions (`pis`).
    fn new(walks: &[&Transition], pis: &[&[f64]]) -> Self {
        let n = walks[0].n_states();
        let (mut ptr, mut idx, mut val) = (vec![0], Vec::new(), Vec::new());
        let (mut merged, mut tmp) = (Vec::new(), Vec::new());
        for j in 0..n {
            merged.clear();
            for t in walks {
                merge_into(&merged, t.outgoing(j).0, &mut tmp);
                std::mem::swap(&mut merged, &mut tmp);
            }
            let start = val.len();
            val.resize(start + merged.len(), ZERO);
            for (w, (t, pi)) in walks.iter().zip(pis).enumerate() {
                // Both lists ascend: one merge per walk.
                let (to, p) = t.outgoing(j);
                let mut k = 0;
                for (&i, &v) in to.iter().zip(p) {
                    while merged[k] != i {
                        k += 1;
                    }
                    val[start + k][w] = v * pi[j];
                }
            }
            // n fits u32: checked by the caller.
            idx.extend(merged.iter().map(|&i| i as u32));
            ptr.push(idx.len());
        }
        let mut inv_pi = vec![Lanes([1.0; LANES]); n];
        for (w, pi) in pis.iter().enumerate() {
            for (x, &p) in inv_pi.iter_mut().zip(pi.iter()) {
                x[w] = 1.0 / p;
            }
        }
        Union {
            ptr,
            idx,
            val,
            inv_pi,
        }
    }
}

/// The ascending union of the ascending lists `a` and `b` into `out`.
fn merge_into(a: &[usize], b: &[usize], out: &mut Vec<usize>) {
    out.clear();
    let (mut i, mut k) = (0, 0);
    while i < a.len() && k < b.len() {
        let (x, y) = (a[i], b[k]);
        out.push(x.min(y));
        i += usize::from(x <= y);
        k += usize::from(y <= x);
    }
    out.extend_from_slice(&a[i..]);
    out.extend_from_slice(&b[k..]);
}

crate::simd::multiversion! {
    /// out_i = sum_j A_ij x_j per lane, by rows.
    fn gather_rows(ptr: &[usize], idx: &[u32], val: &[Lanes], x: &[Lanes], out: &mut [Lanes])
        => gather_rows_kernel
}

#[inline(always)]
fn gather_rows_kernel(ptr: &[usize], idx: &[u32], val: &[Lanes], x: &[Lanes], out: &mut [Lanes]) {
    for (i, o) in out.iter_mut().enumerate() {
        let r = ptr[i]..ptr[i + 1];
        let (idx, val) = (&idx[r.clone()], &val[r]);
        // Four sums per lane: the adds of one entry need not wait for the last one's.
        let mut acc = [ZERO; 4];
        let (ic, vc) = (idx.chunks_exact(4), val.chunks_exact(4));
        let (ir, vr) = (ic.remainder(), vc.remainder());
        for (i4, v4) in ic.zip(vc) {
            for k in 0..4 {
                let xj = &x[i4[k] as usize];
                for w in 0..LANES {
                    acc[k][w] += v4[k][w] * xj[w];
                }
            }
        }
        for (&j, v) in ir.iter().zip(vr) {
            let xj = &x[j as usize];
            for w in 0..LANES {
                acc[0][w] += v[w] * xj[w];
            }
        }
        for w in 0..LANES {
            o[w] = (acc[0][w] + acc[1][w]) + (acc[2][w] + acc[3][w]);
        }
    }
}

crate::simd::multiversion! {
    /// out += the columns j of `active` times x_j, per lane (x_j zero in the lanes that
    /// leave state j out).
    fn scatter_columns(ptr: &[usize], idx: &[u32], val: &[Lanes], active: &[(usize, Lanes)],
        out: &mut [Lanes]) => scatter_columns_kernel
}

#[inline(always)]
fn scatter_columns_kernel(
    ptr: &[usize],
    idx: &[u32],
    val: &[Lanes],
    active: &[(usize, Lanes)],
    out: &mut [Lanes],
) {
    for &(j, xj) in active {
        let r = ptr[j]..ptr[j + 1];
        for (&i, v) in idx[r.clone()].iter().zip(&val[r]) {
            let o = &mut out[i as usize];
            for w in 0..LANES {
                o[w] += v[w] * xj[w];
            }
        }
    }
}

/// Per-pass buffers over the states.
struct Work {
    alpha: Vec<Lanes>,
    /// alpha_j / pi_j.
    x: Vec<Lanes>,
    pred: Vec<Lanes>,
    e: Vec<f64>,
    active: Vec<(usize, Lanes)>,
}

impl Union {
    /// pred = P alpha per lane, leaving out (as `Transition::propagate_above`) the entries
    /// of each lane below `negligible` times its largest when fewer than a third of the
    /// states keep an entry in any lane. Returns the mass each lane left out.
    fn product(&self, negligible: f64, w: &mut Work) -> Lanes {
        let mut top = ZERO;
        for a in &w.alpha {
            for l in 0..LANES {
                top[l] = top[l].max(a[l]);
            }
        }
        let floor = Lanes(top.0.map(|t| negligible * t));
        let mut dropped = ZERO;
        w.active.clear();
        for (j, (a, s)) in w.alpha.iter().zip(&self.inv_pi).enumerate() {
            let mut x = ZERO;
            let mut any = false;
            for l in 0..LANES {
                x[l] = a[l] * s[l];
                if a[l] > floor[l] {
                    any = true;
                } else {
                    dropped[l] += a[l];
                }
            }
            w.x[j] = x;
            if any {
                for l in 0..LANES {
                    if a[l] <= floor[l] {
                        x[l] = 0.0;
                    }
                }
                w.active.push((j, x));
            }
        }
        if 3 * w.active.len() < w.alpha.len() {
            w.pred.fill(ZERO);
            scatter_columns(&self.ptr, &self.idx, &self.val, &w.active, &mut w.pred);
            dropped
        } else {
            gather_rows(&self.ptr, &self.idx, &self.val, &w.x, &mut w.pred);
            ZERO
        }
    }
}

/// sum_i pred_i e_i per lane.
fn normalisers(pred: &[Lanes], e: &[f64]) -> Lanes {
    let mut c = ZERO;
    for (p, &x) in pred.iter().zip(e) {
        for l in 0..LANES {
            c[l] += p[l] * x;
        }
    }
    c
}

/// The fused `FAST` pass of up to LANES walks: each walk's log-likelihood, or None for the
/// walks that left it.
fn fused_forward(
    log_emission: &[f64],
    walks: &[&Transition],
    pis: &[&[f64]],
    log_priors: &[&[f64]],
) -> Vec<Option<f64>> {
    let m = walks[0].n_states();
    let union = Union::new(walks, pis);
    let mut w = Work {
        alpha: vec![ZERO; m],
        x: vec![ZERO; m],
        pred: vec![ZERO; m],
        e: vec![0.0; m],
        active: Vec::with_capacity(m),
    };
    let mut rows = log_emission.chunks_exact(m);
    let first = rows.next().unwrap_or_default();
    let mut ll: Vec<Option<f64>> = vec![None; walks.len()];
    let mut a0 = vec![0.0; m];
    for (l, lp) in log_priors.iter().enumerate() {
        if let Ok(v) = scaled::first_frame(lp, first, &mut a0) {
            ll[l] = Some(v);
            for (a, &p) in w.alpha.iter_mut().zip(&a0) {
                a[l] = p;
            }
        }
    }
    for le in rows {
        if ll.iter().all(Option::is_none) {
            break;
        }
        let Ok(top) = scaled_emission(le, &mut w.e) else {
            return vec![None; walks.len()];
        };
        let dropped = union.product(FAST.negligible, &mut w);
        let mut c = normalisers(&w.pred, &w.e);
        if (0..walks.len()).any(|l| dropped[l] > 0.0 && dropped[l] > PRUNE_TOL * c[l]) {
            union.product(0.0, &mut w);
            c = normalisers(&w.pred, &w.e);
        }
        let mut inv = ZERO;
        for (l, v) in ll.iter_mut().enumerate() {
            // Below `tiny` (or NaN) the separate pass would take a log-space step: this walk
            // is run alone, and its lane carries zeros from here on.
            match v {
                Some(s) if c[l] >= FAST.tiny => {
                    *s += top + c[l].ln();
                    inv[l] = 1.0 / c[l];
                }
                _ => *v = None,
            }
        }
        for ((a, p), &x) in w.alpha.iter_mut().zip(&w.pred).zip(&w.e) {
            for l in 0..LANES {
                a[l] = p[l] * x * inv[l];
            }
        }
    }
    ll
}

/// The forward log-likelihood of one sequence (T x M log-emissions) under each of the
/// `walks` (with their log priors), as `scaled::log_likelihood` of each: the walks that the
/// active-state recursion serves by it, the others in fused passes of up to [`LANES`].
/// The walks must be reversible with their closed-form stationary distributions (built
/// from symmetric weights, as `GaussianKernel`'s are): the fused pass relies on the flows
/// P(i | j) pi_j being symmetric.
pub(crate) fn log_likelihoods(
    log_emission: &[f64],
    walks: &[&Transition],
    log_priors: &[&[f64]],
) -> Result<Vec<f64>> {
    let Some(first) = walks.first() else {
        return Err(Error::arg("steps", "expected at least one walk, got none"));
    };
    let m = first.n_states();
    if let Some(t) = walks.iter().find(|t| t.n_states() != m) {
        return Err(Error::arg(
            "walks",
            format!(
                "expected walks over {m} states, got one over {}",
                t.n_states()
            ),
        ));
    }
    if log_priors.len() != walks.len() {
        return Err(Error::arg(
            "log_prior",
            format!("expected {} priors, got {}", walks.len(), log_priors.len()),
        ));
    }
    if u32::try_from(m).is_err() {
        return Err(Error::arg("walks", format!("{m} states exceed 2^32")));
    }
    check_log_table("log_emission", log_emission, m)?;
    for lp in log_priors {
        check_log_prior(lp, m)?;
    }
    let mut out = vec![None; walks.len()];
    let mut dense = Vec::new();
    for (k, (t, lp)) in walks.iter().zip(log_priors).enumerate() {
        match (
            sparse::log_likelihood(log_emission, t, lp)?,
            t.closed_form(),
        ) {
            (Some(v), _) => out[k] = Some(v),
            (None, Some(pi)) => dense.push((k, pi)),
            (None, None) => {}
        }
    }
    // One walk alone gains nothing from the fused layout.
    if dense.len() > 1 {
        for group in dense.chunks(LANES) {
            let ws: Vec<&Transition> = group.iter().map(|&(k, _)| walks[k]).collect();
            let pis: Vec<&[f64]> = group.iter().map(|&(_, pi)| pi).collect();
            let ps: Vec<&[f64]> = group.iter().map(|&(k, _)| log_priors[k]).collect();
            let lls = fused_forward(log_emission, &ws, &pis, &ps);
            for (&(k, _), v) in group.iter().zip(lls) {
                out[k] = v;
            }
        }
    }
    walks
        .iter()
        .zip(log_priors)
        .zip(out)
        .map(|((t, lp), v)| match v {
            Some(v) => Ok(v),
            None => scaled::dense_log_likelihood(log_emission, t, lp),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hmm::gaussian::GaussianKernel;
    use crate::mesh::ring_disk;

    /// Emissions of sharpness `sharp` around a point moving on a circle, which jumps to the
    /// opposite side at frame 30 when `jump`.
    fn emissions(c: &[[f64; 2]], sharp: f64, jump: bool) -> Vec<f64> {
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

    /// Each walk's fused log-likelihood against `scaled::log_likelihood` alone (the
    /// separate probes), to 1e-12 relative: the sums run in another order, and each of
    /// the 60 steps may differ by rounding (1e-16) or by what a pruned product left out
    /// (under PRUNE_TOL = 1e-13 of the step). Returns the first fused pass's own results.
    fn assert_as_separate(
        k: &GaussianKernel,
        le: &[f64],
        steps: &[f64],
        shape: f64,
    ) -> Vec<Option<f64>> {
        let got = k.log_likelihoods(le, steps, shape, 3.0, None).unwrap();
        let walks: Vec<Transition> = steps
            .iter()
            .map(|&s| k.ring(s, shape, 3.0).unwrap())
            .collect();
        let lps: Vec<Vec<f64>> = walks
            .iter()
            .map(|t| t.stationary().unwrap().iter().map(|p| p.ln()).collect())
            .collect();
        for ((t, lp), g) in walks.iter().zip(&lps).zip(&got) {
            let want = scaled::log_likelihood(le, t, lp).unwrap();
            assert!((g - want).abs() <= 1e-12 * want.abs(), "{g} vs {want}");
        }
        // The first fused group's own results.
        let walks = &walks[..walks.len().min(LANES)];
        let refs: Vec<&Transition> = walks.iter().collect();
        let pis: Vec<&[f64]> = walks.iter().map(|t| t.closed_form().unwrap()).collect();
        let pr: Vec<&[f64]> = lps[..walks.len()].iter().map(Vec::as_slice).collect();
        fused_forward(le, &refs, &pis, &pr)
    }

    /// Broad emissions (every state active: the active-state recursion refuses them, so
    /// the fused pass runs) under Gaussian and annular walks, three and five at once (two
    /// groups).
    #[test]
    fn fused_pass_equals_separate_passes() {
        let mesh = ring_disk(6, 16).unwrap();
        let c = mesh.centroids();
        let k = GaussianKernel::new(&mesh, 0.6).unwrap();
        let le = emissions(&c, 5.0, false);
        for shape in [0.0, 1.5] {
            let fused = assert_as_separate(&k, &le, &[0.2, 0.15, 0.1], shape);
            assert!(fused.iter().all(Option::is_some), "{fused:?}");
        }
        assert_as_separate(&k, &le, &[0.2, 0.17, 0.15, 0.12, 0.1], 0.0);
    }

    /// A jump that a short walk cannot follow in linear space: its lane leaves the fused
    /// pass (the separate pass goes to log space), the longer walk's stays.
    #[test]
    fn a_walk_that_underflows_is_run_alone() {
        let mesh = ring_disk(6, 16).unwrap();
        let c = mesh.centroids();
        let k = GaussianKernel::new(&mesh, 0.6).unwrap();
        let le = emissions(&c, 300.0, true);
        let fused = assert_as_separate(&k, &le, &[0.2, 0.03], 0.0);
        assert!(fused[0].is_some() && fused[1].is_none(), "{fused:?}");
    }

    #[test]
    fn bad_input_is_refused_by_name() {
        let mesh = ring_disk(4, 16).unwrap();
        let k = GaussianKernel::new(&mesh, 0.3).unwrap();
        let m = k.n_states();
        let le = emissions(&mesh.centroids(), 5.0, false);
        let arg = |r: Result<Vec<f64>>| match r.unwrap_err() {
            Error::InvalidArgument { arg, .. } => arg,
            e => panic!("{e}"),
        };
        assert_eq!(
            arg(k.log_likelihoods(&le, &[0.05, 0.2], 0.0, 3.0, None)),
            "step"
        );
        assert_eq!(
            arg(k.log_likelihoods(&le, &[f64::NAN], 0.0, 3.0, None)),
            "step"
        );
        assert_eq!(arg(k.log_likelihoods(&le, &[], 0.0, 3.0, None)), "steps");
        assert_eq!(
            arg(k.log_likelihoods(&le[1..], &[0.05], 0.0, 3.0, None)),
            "log_emission"
        );
        let mut nan = le.clone();
        nan[7] = f64::NAN;
        assert_eq!(
            arg(k.log_likelihoods(&nan, &[0.05], 0.0, 3.0, None)),
            "log_emission"
        );
        let short = vec![0.0; m - 1];
        assert_eq!(
            arg(k.log_likelihoods(&le, &[0.05], 0.0, 3.0, Some(&short))),
            "log_prior"
        );
    }
}
