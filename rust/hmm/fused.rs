//! The forward log-likelihood of one sequence under several walks at once (the step
//! search's first probes: one walk at three steps). The walks are stored on the union of
//! their entries with their values interleaved (entry k's values for walks 0..LANES side
//! by side), and so are the forward messages (state j's probability under each walk side
//! by side): per entry the product loads one index, one vector of values and one adjacent
//! vector of messages, where separate passes load an index, a value and a message per
//! walk. The frame's scaled emission is shared too. Measured on the step search's three
//! probes at 20 dB (612 states, 500 frames): 0.69-0.74 of the time of three separate
//! passes (docs/likelihood.md).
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
/// columns kept apart.
///
/// Each entry is stored only as wide as its last nonzero lane: with the walks by falling
/// reach (lane 0 the longest), the entries beyond the second walk's reach hold one value,
/// those beyond the third's two (at 20 dB, 48% of the union's entries: a third fewer bytes
/// read).
struct Union {
    wide: Band<Lanes>,
    pair: Band<Pair>,
    single: Band<Single>,
    /// 1 / pi_j per lane (1 in the lanes past the walks).
    inv_pi: Vec<Lanes>,
}

/// Two values, aligned so that no load straddles a cache line.
#[derive(Clone, Copy, Debug)]
#[repr(align(16))]
struct Pair([f64; 2]);

/// One value.
#[derive(Clone, Copy, Debug)]
struct Single([f64; 1]);

/// Values for the first `N` lanes.
trait Width<const N: usize>: Copy {
    fn values(&self) -> &[f64; N];
}

impl Width<LANES> for Lanes {
    #[inline(always)]
    fn values(&self) -> &[f64; LANES] {
        &self.0
    }
}

impl Width<2> for Pair {
    #[inline(always)]
    fn values(&self) -> &[f64; 2] {
        &self.0
    }
}

impl Width<1> for Single {
    #[inline(always)]
    fn values(&self) -> &[f64; 1] {
        &self.0
    }
}

/// The entries of one width, by columns (= rows).
struct Band<V> {
    ptr: Vec<usize>,
    idx: Vec<u32>,
    val: Vec<V>,
}

impl<V> Band<V> {
    fn new() -> Self {
        Band {
            ptr: vec![0],
            idx: Vec::new(),
            val: Vec::new(),
        }
    }

    fn close_column(&mut self) {
        self.ptr.push(self.idx.len());
    }

    fn column(&self, j: usize) -> (&[u32], &[V]) {
        let r = self.ptr[j]..self.ptr[j + 1];
        (&self.idx[r.clone()], &self.val[r])
    }
}

impl Union {
    /// From 1..=LANES reversible transitions over the same states with their stationary
    /// distributions (`pis`), longest reach first.
    fn new(walks: &[&Transition], pis: &[&[f64]]) -> Self {
        let n = walks[0].n_states();
        let (mut wide, mut pair, mut single) = (Band::new(), Band::new(), Band::new());
        let (mut merged, mut tmp, mut val) = (Vec::new(), Vec::new(), Vec::new());
        for j in 0..n {
            merged.clear();
            for t in walks {
                merge_into(&merged, t.outgoing(j).0, &mut tmp);
                std::mem::swap(&mut merged, &mut tmp);
            }
            val.clear();
            val.resize(merged.len(), ZERO);
            for (w, (t, pi)) in walks.iter().zip(pis).enumerate() {
                // Both lists ascend: one merge per walk.
                let (to, p) = t.outgoing(j);
                let mut k = 0;
                for (&i, &v) in to.iter().zip(p) {
                    while merged[k] != i {
                        k += 1;
                    }
                    val[k][w] = v * pi[j];
                }
            }
            for (&i, v) in merged.iter().zip(&val) {
                // n fits u32: checked by the caller.
                let i = i as u32;
                match (0..LANES).rev().find(|&l| v[l] != 0.0) {
                    Some(0) => {
                        single.idx.push(i);
                        single.val.push(Single([v[0]]));
                    }
                    Some(1) => {
                        pair.idx.push(i);
                        pair.val.push(Pair([v[0], v[1]]));
                    }
                    Some(_) => {
                        wide.idx.push(i);
                        wide.val.push(*v);
                    }
                    // A zero in every walk (an underflowed weight) adds nothing.
                    None => {}
                }
            }
            wide.close_column();
            pair.close_column();
            single.close_column();
        }
        let mut inv_pi = vec![Lanes([1.0; LANES]); n];
        for (w, pi) in pis.iter().enumerate() {
            for (x, &p) in inv_pi.iter_mut().zip(pi.iter()) {
                x[w] = 1.0 / p;
            }
        }
        Union {
            wide,
            pair,
            single,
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
    fn gather_rows(u: &Union, x: &[Lanes], out: &mut [Lanes]) => gather_rows_kernel
}

#[inline(always)]
fn gather_rows_kernel(u: &Union, x: &[Lanes], out: &mut [Lanes]) {
    #[cfg(target_arch = "x86_64")]
    let avx = std::arch::is_x86_feature_detected!("avx");
    #[cfg(not(target_arch = "x86_64"))]
    let avx = false;
    for (i, o) in out.iter_mut().enumerate() {
        *o = ZERO;
        add_wide_row(&u.wide, i, x, o, avx);
        add_row(&u.pair, i, x, o);
        add_row(&u.single, i, x, o);
    }
}

/// [`add_row`] for the wide band: LLVM splits its lanes into two halves (measured), so with
/// AVX it is written as whole-register operations (multiplications and additions in the
/// same order, so the same bits either way).
#[inline(always)]
fn add_wide_row(band: &Band<Lanes>, i: usize, x: &[Lanes], o: &mut Lanes, avx: bool) {
    let (idx, val) = band.column(i);
    #[cfg(target_arch = "x86_64")]
    if avx {
        // SAFETY: AVX support was checked at run time by the caller.
        let s = unsafe { wide_dot_avx(idx, val, x) };
        for (t, v) in o.0.iter_mut().zip(s) {
            *t += v;
        }
        return;
    }
    let _ = avx;
    add_row(band, i, x, o);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn wide_dot_avx(idx: &[u32], val: &[Lanes], x: &[Lanes]) -> [f64; LANES] {
    use std::arch::x86_64::{_mm256_add_pd, _mm256_load_pd, _mm256_mul_pd, _mm256_setzero_pd};
    // SAFETY (the loads): `Lanes` is four doubles aligned to 32 bytes.
    let term = |v: &Lanes, xj: &Lanes| unsafe {
        _mm256_mul_pd(_mm256_load_pd(v.0.as_ptr()), _mm256_load_pd(xj.0.as_ptr()))
    };
    let mut acc = [_mm256_setzero_pd(); 4];
    let (ic, vc) = (idx.chunks_exact(4), val.chunks_exact(4));
    let (ir, vr) = (ic.remainder(), vc.remainder());
    for (i4, v4) in ic.zip(vc) {
        for k in 0..4 {
            acc[k] = _mm256_add_pd(acc[k], term(&v4[k], &x[i4[k] as usize]));
        }
    }
    for (&j, v) in ir.iter().zip(vr) {
        acc[0] = _mm256_add_pd(acc[0], term(v, &x[j as usize]));
    }
    let s = _mm256_add_pd(_mm256_add_pd(acc[0], acc[1]), _mm256_add_pd(acc[2], acc[3]));
    let mut out = Lanes([0.0; LANES]);
    // SAFETY: as the loads.
    unsafe { std::arch::x86_64::_mm256_store_pd(out.0.as_mut_ptr(), s) };
    out.0
}

/// o += row i of `band` times x, in its lanes.
#[inline(always)]
fn add_row<const N: usize, V: Width<N>>(band: &Band<V>, i: usize, x: &[Lanes], o: &mut Lanes) {
    let (idx, val) = band.column(i);
    // Four sums per lane: the adds of one entry need not wait for the last one's.
    let mut acc = [[0.0; N]; 4];
    let (ic, vc) = (idx.chunks_exact(4), val.chunks_exact(4));
    let (ir, vr) = (ic.remainder(), vc.remainder());
    for (i4, v4) in ic.zip(vc) {
        for k in 0..4 {
            acc[k] = madd(acc[k], v4[k].values(), &x[i4[k] as usize].0);
        }
    }
    for (&j, v) in ir.iter().zip(vr) {
        acc[0] = madd(acc[0], v.values(), &x[j as usize].0);
    }
    for (l, t) in o.0.iter_mut().take(N).enumerate() {
        *t += (acc[0][l] + acc[1][l]) + (acc[2][l] + acc[3][l]);
    }
}

/// a + v x, with x's first N lanes.
#[inline(always)]
fn madd<const N: usize>(a: [f64; N], v: &[f64; N], x: &[f64; LANES]) -> [f64; N] {
    std::array::from_fn(|l| a[l] + v[l] * x[l])
}

crate::simd::multiversion! {
    /// out += the columns j of `active` times x_j, per lane (x_j zero in the lanes that
    /// leave state j out).
    fn scatter_columns(u: &Union, active: &[(usize, Lanes)], out: &mut [Lanes])
        => scatter_columns_kernel
}

#[inline(always)]
fn scatter_columns_kernel(u: &Union, active: &[(usize, Lanes)], out: &mut [Lanes]) {
    for &(j, xj) in active {
        add_column(&u.wide, j, &xj, out);
        add_column(&u.pair, j, &xj, out);
        add_column(&u.single, j, &xj, out);
    }
}

/// out += column j of `band` times xj, in its lanes.
#[inline(always)]
fn add_column<const N: usize, V: Width<N>>(
    band: &Band<V>,
    j: usize,
    xj: &Lanes,
    out: &mut [Lanes],
) {
    let (idx, val) = band.column(j);
    for (&i, v) in idx.iter().zip(val) {
        let (v, o) = (v.values(), &mut out[i as usize].0);
        for l in 0..N {
            o[l] += v[l] * xj.0[l];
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
            scatter_columns(self, &w.active, &mut w.pred);
            dropped
        } else {
            gather_rows(self, &w.x, &mut w.pred);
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
    // One walk alone gains nothing from the fused layout. Longest reach first: the lanes
    // of an entry beyond a walk's reach are zero from that walk's lane on.
    dense.sort_by_key(|&(k, _)| std::cmp::Reverse(walks[k].nnz()));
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
mod tests;
