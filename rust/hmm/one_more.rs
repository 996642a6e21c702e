//! The multi-target tracker's scan for one more target (`JointLikelihood.one_more` in
//! `track/multi_model.py`, derived in docs/multi-target.md): for every state i, the
//! log-likelihood of a frame with a new target on i beside the fitted others, its amplitude
//! profiled on its unit direction d_i taken off the others' span Q (orthonormal rows):
//!
//!   gain_i = ((d_i . r - sum_k (q_k . d_i)(q_k . r))_+)^2 / max(1 - sum_k (q_k . d_i)^2, eps),
//!
//! r the residual of the others' fit, and the frame's likelihood the mixture over the
//! mismatch ratio's grid at residual |r|^2 - gain_i and signal |s|^2 + gain_i. One product
//! [r; Q] D^T per block of frames gives every dot product with a direction; the mixture is
//! `hmm::mixture`'s.
//! Given the span that every direction lies in (orthonormal rows B, r of them; the
//! dictionary's span, 76 of 192 measurements for the paper's protocol), the product is
//! taken in its coordinates, d_i . x = (B d_i) . (B x) for any row x of [r; Q], as for
//! `et.track`'s emission (`hmm::emission::Span`): a row's part off the span meets no
//! direction. (The rows need not lie in it: one target's share of the joint voltages is not
//! a symmetric transfer matrix's, only their sum is.)

use crate::dense::dot;
use crate::error::{ensure_finite, Error, Result};
use crate::hmm::amplitude::check_scales;
use crate::hmm::mixture::Mixture;
use crate::ln::ln_normal;

/// Smallest squared norm of a candidate direction off the others' span (guards 0 / 0).
pub const MIN_RESIDUAL_NORM2: f64 = 1e-6;
/// The largest part of a direction's squared norm that may lie off the span it is said to
/// be in: the responses lie in it to 1e-12, rounding aside.
const SPAN_TOL: f64 = 1e-9;
/// Rows ([r; Q] of consecutive frames) per product: a table of ROWS x M stays in cache.
const ROWS: usize = 256;
/// The product's tile: ROW_TILE rows (then single rows) by STATE_TILE states, 64
/// accumulators: sixteen AVX2 registers (eight AVX-512). Measured on an AVX2 machine (one
/// 500-frame scan beside two others): 8 x 8 55-64 ms, 4 x 32 (twice the registers, spilled)
/// 73-79 ms; the sums are the same in every tiling, so are the bits.
const ROW_TILE: usize = 8;
const STATE_TILE: usize = 8;

/// A target's amplitude prior N(a0, s^2) in units of area (`JointLikelihood.amplitude_prior`).
pub struct AmplitudePrior {
    a0: f64,
    s2: f64,
}

impl AmplitudePrior {
    pub fn new(a0: f64, s: f64) -> Result<Self> {
        if !(a0.is_finite() && a0 > 0.0 && s.is_finite() && s > 0.0) {
            return Err(Error::arg(
                "prior",
                format!("expected positive finite (a0, s), got ({a0}, {s})"),
            ));
        }
        Ok(AmplitudePrior { a0, s2: s * s })
    }

    /// `out[i]`: what integrating the amplitude of one more target on state i over the prior
    /// costs against profiling it (docs/multi-target.md, "The cost of a target"). Its
    /// direction u_i has the part 1 - `sq[i]` of its norm off the others' span and the
    /// projection `proj[i]` of the residual there, so with the others refitted the
    /// likelihood in its amplitude b is Gaussian about b^ = proj / (1 - sq) with variance
    /// V / (1 - sq), V the frame's `var` ([`Mixture::amplitude_variance`]); with n_i the
    /// state's response per unit of area (`scales[i]`) and the prior N(a0 n_i, s^2 n_i^2):
    /// 1/2 ln(1 + s^2 n_i^2 (1 - sq) / V) + (b^ - a0 n_i)^2 / (2 (V / (1 - sq) + s^2 n_i^2)).
    /// (Taking b^ as proj, the overlap ignored, made a target beside others look several
    /// times too weak: most of its response is the others' span, which their fit takes.)
    fn costs(&self, proj: &[f64], sq: &[f64], scales: &[f64], var: f64, out: &mut [f64]) {
        for (((o, &p), &q), &ni) in out.iter_mut().zip(proj).zip(sq).zip(scales) {
            let keep = (1.0 - q).max(MIN_RESIDUAL_NORM2);
            let (spread, v) = (self.s2 * ni * ni, var / keep);
            let d = p / keep - self.a0 * ni;
            *o = 0.5 * ln_normal(1.0 + spread / v) + d * d / (2.0 * (v + spread));
        }
    }
}

/// The states' unit directions d_i (M x n), kept transposed (n x M_p, M_p = M rounded up
/// to a whole STATE_TILE, zero-padded) for [`products`], or their coordinates in a span
/// (r_p x M_p) when given one, with the span's rows kept the same way (n x r_p); and
/// optionally their responses per unit of area (M,), which an amplitude prior is stated in.
pub struct TargetScan {
    dt: Vec<f64>,
    m: usize,
    n: usize,
    span_t: Option<Vec<f64>>,
    scales: Option<Vec<f64>>,
}

/// `rows` (k x w) transposed, its columns padded with zeros to a whole STATE_TILE: the
/// right-hand side [`products`] takes.
fn padded_transpose(rows: &[f64], w: usize) -> Vec<f64> {
    let k = rows.len() / w;
    let kp = k.div_ceil(STATE_TILE) * STATE_TILE;
    let mut t = vec![0.0; w * kp];
    for (i, d) in rows.chunks(w).enumerate() {
        for (c, &v) in d.iter().enumerate() {
            t[c * kp + i] = v;
        }
    }
    t
}

/// `rows` (n wide) in the coordinates of a span kept as `span_t` (n x r_p): r_p wide.
fn coordinates(rows: &[f64], span_t: &[f64], n: usize) -> Vec<f64> {
    let mut z = vec![0.0; rows.len() / n * (span_t.len() / n)];
    products(rows, span_t, n, &mut z);
    z
}

/// Whether each of `rows` (n wide) has at most SPAN_TOL of its squared norm off the span
/// its `coords` (r wide) are taken in.
fn in_span(rows: &[f64], coords: &[f64], n: usize, r: usize) -> bool {
    rows.chunks(n)
        .zip(coords.chunks(r))
        .all(|(x, z)| dot(x, x) - dot(z, z) <= SPAN_TOL * dot(x, x))
}

/// `span` (r x n, r >= 1) finite with orthonormal rows (to 1e-9), or an error naming it.
fn check_span(span: &[f64], n: usize) -> Result<()> {
    let r = span.len() / n;
    if r == 0 || span.len() % n != 0 {
        return Err(Error::arg(
            "span",
            format!("expected (r, {n}) rows, r >= 1, got {} values", span.len()),
        ));
    }
    ensure_finite("span", span)?;
    for (i, a) in span.chunks(n).enumerate() {
        for (j, b) in span.chunks(n).enumerate().take(i + 1) {
            let want = if i == j { 1.0 } else { 0.0 };
            if (dot(a, b) - want).abs() > 1e-9 {
                return Err(Error::arg("span", "expected orthonormal rows"));
            }
        }
    }
    Ok(())
}

/// The others' fitted rows for [`TargetScan::scan`]: `rows` (T x k x n), per frame an
/// orthonormal basis of what is fitted (all-zero rows unused), and `ridge` (T x kr x n),
/// random effects rather than free rows (orthonormal and off `rows`; all-zero rows
/// unused): directions e whose coefficients are N(0, tau^2), each given as sqrt(kappa) e,
/// kappa = tau^2 / (tau^2 + V) (V the frame's [`Mixture::amplitude_variance`]). With C = V I + tau^2 sum e e^T the frame's covariance,
/// r^T C^-1 r = (|r|^2 - sum kappa (e . r)^2) / V and u^T C^-1 x = (u . x - sum kappa
/// (e . u)(e . x)) / V: the scan's residual energy, projections and overlaps with those
/// weights, the free rows' kappa being 1 (docs/multi-target.md, "The correction's next
/// directions").
pub struct Basis<'a> {
    pub rows: &'a [f64],
    pub k: usize,
    pub ridge: &'a [f64],
    pub kr: usize,
}

impl TargetScan {
    /// `span`: orthonormal rows (r x n) that every direction lies in, or None.
    pub fn new(
        directions: Vec<f64>,
        n: usize,
        scales: Option<Vec<f64>>,
        span: Option<Vec<f64>>,
    ) -> Result<Self> {
        if n == 0 || directions.is_empty() || directions.len() % n != 0 {
            return Err(Error::arg(
                "directions",
                format!(
                    "expected a non-empty (M, n) table, got {} values for n = {n}",
                    directions.len()
                ),
            ));
        }
        ensure_finite("directions", &directions)?;
        let m = directions.len() / n;
        if let Some(sc) = &scales {
            if sc.len() != m {
                return Err(Error::arg(
                    "scales",
                    format!("expected {m} values, one per state, got {}", sc.len()),
                ));
            }
            check_scales(sc)?;
        }
        let (coords, span_t) = match &span {
            None => (directions, None),
            Some(b) => {
                check_span(b, n)?;
                let bt = padded_transpose(b, n);
                let z = coordinates(&directions, &bt, n);
                if !in_span(&directions, &z, n, bt.len() / n) {
                    return Err(Error::arg(
                        "span",
                        "the directions do not lie in it (more than 1e-9 of a squared norm off it)",
                    ));
                }
                (z, Some(bt))
            }
        };
        Ok(TargetScan {
            dt: padded_transpose(&coords, coords.len() / m),
            m,
            n,
            span_t,
            scales,
        })
    }

    /// The scales an amplitude prior needs, or an error naming `prior`.
    fn scales_for(&self, prior: Option<&AmplitudePrior>) -> Result<Option<&[f64]>> {
        match (prior, &self.scales) {
            (None, _) => Ok(None),
            (Some(_), Some(sc)) => Ok(Some(sc)),
            (Some(_), None) => Err(Error::arg(
                "prior",
                "the scan was built without the states' scales, which an amplitude prior needs",
            )),
        }
    }

    pub fn n_states(&self) -> usize {
        self.m
    }

    /// The products' dimension: n, or the span's r_p.
    fn width(&self) -> usize {
        self.span_t.as_ref().map_or(self.n, |bt| bt.len() / self.n)
    }

    pub fn n_meas(&self) -> usize {
        self.n
    }

    /// (present (T x M, row-major), absent (T,)): each state's log-likelihood as one more
    /// target, and the others' alone, for frames `y` and the others' fitted `signal` (T x n)
    /// and orthonormal `basis` (T x K x n; all-zero rows are unused slots). A state that
    /// gains nothing has the others' likelihood itself. With a `prior`, each present value
    /// is less what the target costs under it ([`AmplitudePrior::costs`], from the
    /// projections the scan computes anyway).
    pub fn scan(
        &self,
        y: &[f64],
        signal: &[f64],
        others: &Basis,
        mix: &Mixture,
        prior: Option<&AmplitudePrior>,
    ) -> Result<(Vec<f64>, Vec<f64>)> {
        let (basis, k, ridge, kr) = (others.rows, others.k, others.ridge, others.kr);
        let (n, m) = (self.n, self.n_states());
        let t = y.len() / n;
        if ridge.len() != t * kr * n {
            return Err(Error::arg(
                "ridge",
                format!("expected ({t}, {kr}, {n}), got {} values", ridge.len()),
            ));
        }
        if y.len() != t * n || signal.len() != y.len() || basis.len() != t * k * n {
            return Err(Error::arg(
                "basis",
                format!(
                    "expected y and signal ({t}, {n}) and basis ({t}, {k}, {n}), got {}, {} and {} values",
                    y.len(),
                    signal.len(),
                    basis.len()
                ),
            ));
        }
        for (arg, v) in [
            ("y", y),
            ("signal", signal),
            ("basis", basis),
            ("ridge", ridge),
        ] {
            ensure_finite(arg, v)?;
        }
        let scales = self.scales_for(prior)?;
        let mut cost = vec![0.0; if prior.is_some() { m } else { 0 }];
        let mp = self.dt.len() / self.width();
        let mut present = vec![0.0; t * m];
        let mut absent = vec![0.0; t];
        let (mut proj, mut sq) = (vec![0.0; m], vec![0.0; m]);
        let (mut live, mut resid, mut sig, mut lik) = (vec![], vec![], vec![], vec![]);
        let mut t0 = 0;
        while t0 < t {
            // [r_t; live rows of basis_t] for frames t0..t1, whole frames only.
            let (mut rows, mut spans) = (Vec::new(), Vec::new());
            let mut t1 = t0;
            while t1 < t && (t1 == t0 || rows.len() / n + 1 + k + kr <= ROWS) {
                let start = rows.len() / n;
                let (yt, st) = (&y[t1 * n..(t1 + 1) * n], &signal[t1 * n..(t1 + 1) * n]);
                rows.extend(yt.iter().zip(st).map(|(a, b)| a - b));
                let live = |q: &&[f64]| q.iter().any(|&v| v != 0.0);
                for q in basis[t1 * k * n..(t1 + 1) * k * n].chunks(n).filter(live) {
                    rows.extend_from_slice(q);
                }
                let fixed = rows.len() / n;
                for q in ridge[t1 * kr * n..(t1 + 1) * kr * n].chunks(n).filter(live) {
                    rows.extend_from_slice(q);
                }
                spans.push((start..rows.len() / n, fixed));
                t1 += 1;
            }
            let mut table = vec![0.0; rows.len() / n * mp];
            match &self.span_t {
                None => products(&rows, &self.dt, n, &mut table),
                Some(bt) => {
                    let z = coordinates(&rows, bt, n);
                    products(&z, &self.dt, bt.len() / n, &mut table)
                }
            }
            for (ti, (span, fixed)) in (t0..t1).zip(spans) {
                let row = |j: usize| &rows[j * n..(j + 1) * n];
                let r = row(span.start);
                let mut r2 = dot(r, r);
                let s2 = dot(&signal[ti * n..(ti + 1) * n], &signal[ti * n..(ti + 1) * n]);
                proj.copy_from_slice(&table[span.start * mp..span.start * mp + m]);
                sq.fill(0.0);
                for j in span.start + 1..span.end {
                    let br = dot(row(j), r);
                    if j >= fixed {
                        r2 -= br * br; // a random effect's share, sqrt(kappa) (q . r)
                    }
                    for ((p, s), &qu) in proj
                        .iter_mut()
                        .zip(sq.iter_mut())
                        .zip(&table[j * mp..j * mp + m])
                    {
                        *p -= qu * br;
                        *s += qu * qu;
                    }
                }
                if let (Some(p), Some(sc)) = (prior, scales) {
                    p.costs(&proj, &sq, sc, mix.amplitude_variance(s2), &mut cost);
                }
                let mut a = [0.0];
                mix.log_lik(&[r2], &[s2], &mut a);
                absent[ti] = a[0];
                // A state whose projection is not positive gains nothing: the others' own
                // likelihood, to the bit (the mixture is elementwise, the same operations on
                // the same values). About half the states; the mixture only for the rest.
                live.clear();
                resid.clear();
                sig.clear();
                for (i, (&p, &q)) in proj.iter().zip(&sq).enumerate() {
                    if p > 0.0 {
                        let gain = (p * p / (1.0 - q).max(MIN_RESIDUAL_NORM2)).min(r2);
                        live.push(i);
                        resid.push(r2 - gain);
                        sig.push(s2 + gain);
                    }
                }
                lik.resize(live.len(), 0.0);
                mix.log_lik(&resid, &sig, &mut lik);
                let out = &mut present[ti * m..(ti + 1) * m];
                out.fill(a[0]);
                for (&i, &l) in live.iter().zip(&lik) {
                    out[i] = l;
                }
                if prior.is_some() {
                    for (o, c) in out.iter_mut().zip(&cost) {
                        *o -= c;
                    }
                }
            }
            t0 = t1;
        }
        Ok((present, absent))
    }
}

/// Gram-Schmidt on the rows of `c` (K x n, row-major), in place: row i becomes its part
/// off rows 0..i, normalised (classical Gram-Schmidt, each projection from the original
/// row), or zero when that part is below 1e-12 of the row (in the span of the others).
/// The fitted others' orthonormal basis that [`TargetScan::scan`] takes.
pub fn orthonormal_rows(c: &mut [f64], n: usize) {
    let k = c.len().checked_div(n).unwrap_or(0);
    let mut coef = vec![0.0; k];
    for i in 0..k {
        let (done, rest) = c.split_at_mut(i * n);
        let row = &mut rest[..n];
        let norm = dot(row, row).sqrt();
        for (a, q) in coef.iter_mut().zip(done.chunks(n)) {
            *a = dot(q, row);
        }
        for (&a, q) in coef.iter().zip(done.chunks(n)) {
            for (v, &qv) in row.iter_mut().zip(q) {
                *v -= a * qv;
            }
        }
        let nv = dot(row, row).sqrt();
        let scale = if nv > 1e-12 * norm.max(1e-300) {
            1.0 / nv
        } else {
            0.0
        };
        row.iter_mut().for_each(|v| *v *= scale);
    }
}

crate::simd::multiversion! {
    /// table (R x M_p, row-major) = rows (R x n) D^T, from D^T (n x M_p): one frame's
    /// [r; Q] is a few rows, where a general product runs at a third of this tiling's speed
    /// (measured: 9 rows by 863 states, 200 us against 60).
    fn products(rows: &[f64], dt: &[f64], n: usize, table: &mut [f64]) => products_kernel
}

#[inline(always)]
fn products_kernel(rows: &[f64], dt: &[f64], n: usize, table: &mut [f64]) {
    let mp = dt.len() / n;
    let whole = rows.len() / (ROW_TILE * n) * ROW_TILE;
    let (head, tail) = rows.split_at(whole * n);
    let (out_head, out_tail) = table.split_at_mut(whole * mp);
    tiles::<ROW_TILE>(head, dt, n, out_head);
    tiles::<1>(tail, dt, n, out_tail);
}

/// [`products`] B rows at a time (rows.len() a multiple of B n), STATE_TILE states by B
/// rows accumulated in registers.
#[inline(always)]
fn tiles<const B: usize>(rows: &[f64], dt: &[f64], n: usize, table: &mut [f64]) {
    let mp = dt.len() / n;
    for (block, out) in rows.chunks_exact(B * n).zip(table.chunks_exact_mut(B * mp)) {
        for s0 in (0..mp).step_by(STATE_TILE) {
            let mut acc = [[0.0; STATE_TILE]; B];
            for c in 0..n {
                let d: &[f64; STATE_TILE] = dt[c * mp + s0..c * mp + s0 + STATE_TILE]
                    .try_into()
                    .expect("a whole tile");
                for (a, row) in acc.iter_mut().zip(block.chunks_exact(n)) {
                    let x = row[c];
                    for (a, &dv) in a.iter_mut().zip(d) {
                        *a += x * dv;
                    }
                }
            }
            for (a, o) in acc.iter().zip(out.chunks_exact_mut(mp)) {
                o[s0..s0 + STATE_TILE].copy_from_slice(a);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `k` free rows per frame.
    fn basis(rows: &[f64], k: usize) -> Basis<'_> {
        Basis {
            rows,
            k,
            ridge: &[],
            kr: 0,
        }
    }

    #[test]
    fn refuses_bad_arguments() {
        assert!(TargetScan::new(vec![1.0; 5], 2, None, None).is_err());
        assert!(TargetScan::new(vec![f64::NAN, 1.0], 2, None, None).is_err());
        assert!(TargetScan::new(vec![1.0, 0.0], 2, Some(vec![1.0, 1.0]), None).is_err());
        assert!(TargetScan::new(vec![1.0, 0.0], 2, Some(vec![0.0]), None).is_err());
        let scan = TargetScan::new(vec![1.0, 0.0, 0.0, 1.0], 2, None, None).unwrap();
        let mix = Mixture::new(1.0, &[0.0], 2, 2.0).unwrap();
        assert!(scan
            .scan(&[1.0, 2.0], &[0.0, 0.0], &basis(&[1.0], 1), &mix, None)
            .is_err());
        assert!(scan
            .scan(&[1.0, f64::NAN], &[0.0, 0.0], &basis(&[], 0), &mix, None)
            .is_err());
        assert!(AmplitudePrior::new(0.0, 1.0).is_err());
        assert!(AmplitudePrior::new(1.0, f64::NAN).is_err());
        let prior = AmplitudePrior::new(1.0, 0.5).unwrap();
        // Without scales a prior cannot be priced.
        assert!(scan
            .scan(&[1.0, 2.0], &[0.0, 0.0], &basis(&[], 0), &mix, Some(&prior))
            .is_err());
    }

    /// A frame whose residual is zero (no state gains, e.g. frames of zeros) scores every
    /// state at the others' own likelihood, which the mixture gives for a zero residual.
    #[test]
    fn a_frame_where_no_state_gains_scores_the_others() {
        let scan = TargetScan::new(vec![1.0, 0.0, 0.0, 1.0], 2, None, None).unwrap();
        let mix = Mixture::new(0.5, &[0.0, 0.1], 2, 2.0).unwrap();
        let (present, absent) = scan
            .scan(&[0.0; 4], &[0.0; 4], &basis(&[], 0), &mix, None)
            .unwrap();
        let mut want = [0.0];
        mix.log_lik(&[0.0], &[0.0], &mut want);
        assert_eq!(absent, vec![want[0]; 2]);
        assert_eq!(present, vec![want[0]; 4]);
    }

    /// The scan with a prior is the scan without less the costs, which are the formula's
    /// with the overlap of each direction with the others' span (one basis row here).
    #[test]
    fn prior_costs_are_subtracted_from_the_scan() {
        let (sc, s) = (vec![0.7, 1.3, 2.0], 0.4);
        let d = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.6, 0.8, 0.0];
        let scan = TargetScan::new(d.to_vec(), 3, Some(sc.clone()), None).unwrap();
        let mix = Mixture::new(0.2, &[0.0, 0.05], 3, 2.0).unwrap();
        let prior = AmplitudePrior::new(0.9, s).unwrap();
        let (y, signal) = ([1.5, -0.4, 0.3], [0.2, 0.1, 0.0]);
        let q = [0.0, 0.6, 0.8];
        let (plain, _) = scan.scan(&y, &signal, &basis(&q, 1), &mix, None).unwrap();
        let (priced, _) = scan
            .scan(&y, &signal, &basis(&q, 1), &mix, Some(&prior))
            .unwrap();
        let s2: f64 = signal.iter().map(|v| v * v).sum();
        let var = 0.2 + 0.025 / 2.0 * s2;
        let r: Vec<f64> = y.iter().zip(&signal).map(|(a, b)| a - b).collect();
        for i in 0..3 {
            let di = &d[i * 3..i * 3 + 3];
            let (qd, qr) = (dot(&q, di), dot(&q, &r));
            let keep = 1.0 - qd * qd;
            let (bhat, v) = ((dot(di, &r) - qd * qr) / keep, var / keep);
            let spread = s * s * sc[i] * sc[i];
            let want =
                0.5 * (1.0 + spread / v).ln() + (bhat - 0.9 * sc[i]).powi(2) / (2.0 * (v + spread));
            assert!((plain[i] - priced[i] - want).abs() < 1e-12, "{i}");
        }
    }

    /// In the coordinates of a span holding every direction the scan is the plain one, with
    /// a residual and a basis row partly off it (the products in r = 3 of n = 5 dimensions,
    /// summed in other orders: 1e-12 relative); a direction off the span is refused.
    #[test]
    fn scan_in_the_span_is_the_plain_scan() {
        let n = 5;
        // An orthonormal basis of 3 of the 5 coordinates, rotated in the plane of the first two.
        let (c, s) = (0.6, 0.8);
        let span = vec![
            c, s, 0.0, 0.0, 0.0, //
            -s, c, 0.0, 0.0, 0.0, //
            0.0, 0.0, 0.0, 1.0, 0.0,
        ];
        let unit = |v: [f64; 5]| {
            let norm = dot(&v, &v).sqrt();
            v.map(|x| x / norm)
        };
        let dirs: Vec<f64> = [
            [1.0, 0.0, 0.0, 0.0, 0.0],
            [0.3, -0.7, 0.0, 0.2, 0.0],
            [0.0, 0.0, 0.0, 1.0, 0.0],
            [-0.5, 0.1, 0.0, 0.9, 0.0],
        ]
        .into_iter()
        .flat_map(unit)
        .collect();
        let sc = vec![1.0, 2.0, 0.5, 1.5];
        let plain = TargetScan::new(dirs.clone(), n, Some(sc.clone()), None).unwrap();
        let spanned =
            TargetScan::new(dirs.clone(), n, Some(sc.clone()), Some(span.clone())).unwrap();
        let mix = Mixture::new(0.3, &[0.0, 0.1], n, 3.0).unwrap();
        let prior = AmplitudePrior::new(0.8, 0.3).unwrap();
        // Two frames, the residual and the basis row with parts off the span.
        let y = [1.0, -2.0, 0.7, 0.4, 3.0, 0.2, 0.5, -1.0, 1.1, -0.3];
        let signal = [0.1, 0.2, 0.0, 0.1, 0.0, 0.0, 0.3, 0.0, 0.2, 0.0];
        let q = unit([0.2, 0.4, 0.5, -0.6, 0.1]);
        let rows: Vec<f64> = q.iter().chain(q.iter()).copied().collect();
        let free = |rows| basis(rows, 1);
        for prior in [None, Some(&prior)] {
            let (a, a0) = plain.scan(&y, &signal, &free(&rows), &mix, prior).unwrap();
            let (b, b0) = spanned
                .scan(&y, &signal, &free(&rows), &mix, prior)
                .unwrap();
            for (x, z) in a.iter().zip(&b).chain(a0.iter().zip(&b0)) {
                assert!((x - z).abs() <= 1e-12 * x.abs().max(1.0), "{x} {z}");
            }
        }
        let mut off_dirs = dirs.clone();
        off_dirs[2] = 0.1; // the first direction gains a part off the span
        assert!(TargetScan::new(off_dirs, n, None, Some(span.clone())).is_err());
        let mut skew = span.clone();
        skew[0] = 0.7; // no longer orthonormal
        assert!(TargetScan::new(dirs.clone(), n, None, Some(skew)).is_err());
        assert!(TargetScan::new(dirs, n, None, Some(vec![1.0; 4])).is_err());
    }
}
