//! Online HMM tracking: the filtered estimate of each new frame and the fixed-lag smoothed
//! estimate of the frame `lag` steps back, without re-decoding the history. The window of
//! the last lag + 1 frames is kept in scaled linear space (`hmm::scaled`'s steps): a frame
//! costs one emission, one forward product and `lag` backward products, whatever the number
//! of frames already tracked. The backward products run on the states that carry the
//! window's filtered mass (`hmm::sparse`'s step and check; over every state when a check
//! refuses, as at a jump the filter did not foresee).

use crate::error::{ensure_finite, ensure_positive, Error, Result};
use crate::hmm::amplitude::StateEmission;
use crate::hmm::cells::Cells;
use crate::hmm::emission::{self, check_floor};
use crate::hmm::forward_backward::check_log_prior;
use crate::hmm::scaled::{
    absorb, combine, first_frame, from_log, mean_and_spread, predict, retreat, scaled_emission,
    FrameEmission, FAST,
};
use crate::hmm::sparse::{active_states, combine_active, retreat_active};
use crate::hmm::transition::Transition;
use crate::hmm::viterbi::{check_log_table, first_max};
use std::collections::VecDeque;

mod project;
mod state;
pub use state::OnlineState;

use project::Blocked;

/// The longest window accepted: beyond it the buffers (3 M values a frame) would outgrow
/// any machine long before the lag is reached.
pub const MAX_LAG: usize = 1_000_000;

/// How a frame becomes log-emissions: the rows of `weights` (M x n) applied to y, then
/// either the paper's normalised positive part (`Paper`) or the Gaussian log-likelihood
/// (`Likelihood`, `hmm::amplitude::StateEmission`: with the amplitude prior when it has one,
/// else profiled).
pub enum EmissionModel {
    Paper {
        log_pi: Vec<f64>,
        floor: f64,
        sign: f64,
    },
    Likelihood(StateEmission),
}

/// A state estimate: the most probable state, the posterior mean position and its spread
/// (sqrt of the trace of the position's posterior covariance).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub frame: usize,
    pub state: usize,
    pub mean: [f64; 2],
    pub spread: f64,
}

/// One frame of the window: its filtered distribution (summing to 1), its emission scaled
/// to a maximum of 1 with that shift, its log-emission (for steps redone in log space),
/// each state's share of its cell's emission (empty for cells of one state), and the
/// filtered distribution's active states (`sparse::active_states`) with the mass it has
/// outside them.
#[derive(Debug, Clone)]
pub struct Slot {
    pub alpha: Vec<f64>,
    pub e: Vec<f64>,
    pub top: f64,
    pub log_em: Vec<f64>,
    pub within: Vec<f64>,
    pub active: Vec<usize>,
    pub dropped: f64,
}

impl Slot {
    /// Sets the active states from `alpha`.
    fn activate(&mut self) {
        self.dropped = active_states(&self.alpha, &mut self.active);
    }
}

pub struct OnlineHmm {
    trans: Transition,
    weights: Blocked,
    n_meas: usize,
    model: EmissionModel,
    /// The chain runs over the cells; emissions and estimates are the states'.
    cells: Cells,
    /// (states x 2) row-major.
    positions: Vec<f64>,
    lag: usize,
    log_prior: Vec<f64>,
    /// The last lag + 1 frames, oldest first.
    window: VecDeque<Slot>,
    frame: usize,
    log_likelihood: f64,
    /// Scratch: prediction and two backward messages (per cell), projections and a
    /// posterior over the states; the backward pass on the active states: two messages and
    /// a posterior on them, e * beta over the cells (zero between steps), and its estimates.
    work: Vec<f64>,
    beta: Vec<f64>,
    next: Vec<f64>,
    proj: Vec<f64>,
    fine: Vec<f64>,
    active_beta: Vec<f64>,
    active_next: Vec<f64>,
    active_gamma: Vec<f64>,
    u: Vec<f64>,
    smoothed: Vec<Estimate>,
}

impl OnlineHmm {
    /// `trans` over the cells of `cells`; `weights` (states x n) and `positions` (states x 2,
    /// their centres) row-major; `log_prior` over the cells.
    pub fn new(
        trans: Transition,
        weights: Vec<f64>,
        model: EmissionModel,
        positions: Vec<f64>,
        lag: usize,
        log_prior: Vec<f64>,
        cells: Cells,
    ) -> Result<Self> {
        let m = cells.n_states();
        if trans.n_states() != cells.n_cells() {
            return Err(Error::arg(
                "transition",
                format!(
                    "expected one state per cell ({}), got {}",
                    cells.n_cells(),
                    trans.n_states()
                ),
            ));
        }
        if positions.len() != 2 * m {
            return Err(Error::arg(
                "positions",
                format!(
                    "expected {m} x 2 state positions, got {} values",
                    positions.len()
                ),
            ));
        }
        ensure_finite("positions", &positions)?;
        if weights.is_empty() || weights.len() % m != 0 {
            return Err(Error::arg(
                "weights",
                format!(
                    "expected {m} rows of at least one value, got {} values",
                    weights.len()
                ),
            ));
        }
        ensure_finite("weights", &weights)?;
        if lag > MAX_LAG {
            return Err(Error::arg(
                "lag",
                format!("expected a lag of at most {MAX_LAG} frames, got {lag}"),
            ));
        }
        check_log_prior(&log_prior, cells.n_cells())?;
        match &model {
            EmissionModel::Paper {
                log_pi,
                floor,
                sign,
            } => {
                if log_pi.len() != m {
                    return Err(Error::arg(
                        "log_pi",
                        format!("expected {m} entries, got {}", log_pi.len()),
                    ));
                }
                check_log_table("log_pi", log_pi, m)?;
                check_floor(*floor)?;
                if !(*sign == 1.0 || *sign == -1.0) {
                    return Err(Error::arg("sign", format!("expected +1 or -1, got {sign}")));
                }
                if cells.size != 1 {
                    return Err(Error::arg(
                        "cell_size",
                        "the paper's emission lives on the chain's own states: expected 1",
                    ));
                }
            }
            EmissionModel::Likelihood(em) => {
                ensure_positive("variance", em.variance, "variance")?;
                if let Some(a) = &em.amplitude {
                    if a.n_states() != m {
                        return Err(Error::arg(
                            "scales",
                            format!("expected {m} entries, got {}", a.n_states()),
                        ));
                    }
                }
            }
        }
        let n_meas = weights.len() / m;
        let c = cells.n_cells();
        Ok(OnlineHmm {
            trans,
            weights: Blocked::new(&weights, n_meas),
            n_meas,
            model,
            cells,
            positions,
            lag,
            log_prior,
            window: VecDeque::with_capacity((lag + 1).min(1024)),
            frame: 0,
            log_likelihood: 0.0,
            work: vec![0.0; c],
            beta: vec![0.0; c],
            next: vec![0.0; c],
            proj: vec![0.0; m],
            fine: vec![0.0; m],
            active_beta: Vec::new(),
            active_next: Vec::new(),
            active_gamma: Vec::new(),
            u: vec![0.0; c],
            smoothed: Vec::new(),
        })
    }

    pub fn n_meas(&self) -> usize {
        self.n_meas
    }
    pub fn cells(&self) -> &Cells {
        &self.cells
    }
    pub fn frames_seen(&self) -> usize {
        self.frame
    }
    pub fn log_likelihood(&self) -> f64 {
        self.log_likelihood
    }
    pub fn lag(&self) -> usize {
        self.lag
    }

    /// Starts over; `log_prior` replaces the first frame's prior when given.
    pub fn reset(&mut self, log_prior: Option<Vec<f64>>) -> Result<()> {
        if let Some(p) = log_prior {
            check_log_prior(&p, self.trans.n_states())?;
            self.log_prior = p;
        }
        self.window.clear();
        self.frame = 0;
        self.log_likelihood = 0.0;
        Ok(())
    }

    /// The frame's cell log-emissions into `slot.log_em` and the states' shares into
    /// `slot.within` (projections in `self.proj`).
    fn log_emission(&mut self, y: &[f64], slot: &mut Slot) {
        self.weights.apply(y, &mut self.proj);
        let x = &mut self.proj;
        match &self.model {
            EmissionModel::Paper {
                log_pi,
                floor,
                sign,
            } => {
                // Cells of one state (checked at construction).
                emission::log_frame(x, &mut slot.log_em, log_pi, *floor, *sign);
                return;
            }
            EmissionModel::Likelihood(em) => em.log_emission(x),
        }
        if self.cells.size == 1 {
            slot.log_em.copy_from_slice(x);
        } else {
            self.cells.aggregate(x, &mut slot.log_em);
            slot.within.copy_from_slice(x);
        }
    }

    /// The estimate from a distribution over the cells `p` and the frame's shares.
    fn estimate(&mut self, frame: usize, p: &[f64], within: &[f64]) -> Estimate {
        let q = if self.cells.size == 1 {
            p
        } else {
            self.cells.expand(p, within, &mut self.fine);
            &self.fine
        };
        let (state, _) = first_max(q.iter().copied());
        let (mean, spread) = mean_and_spread(q, &self.positions);
        Estimate {
            frame,
            state,
            mean,
            spread,
        }
    }

    fn new_slot(&self) -> Slot {
        let (c, m) = (self.cells.n_cells(), self.cells.n_states());
        let fine = if self.cells.size == 1 { 0 } else { m };
        Slot {
            alpha: vec![0.0; c],
            e: vec![0.0; c],
            top: 0.0,
            log_em: vec![0.0; c],
            within: vec![0.0; fine],
            active: Vec::new(),
            dropped: 0.0,
        }
    }

    /// Adds frame y_t; returns the filtered estimate of frame t and, once t >= lag, the
    /// fixed-lag smoothed estimate of frame t - lag.
    pub fn update(&mut self, y: &[f64]) -> Result<(Estimate, Option<Estimate>)> {
        if y.len() != self.n_meas {
            return Err(Error::arg(
                "y",
                format!("expected {} measurements, got {}", self.n_meas, y.len()),
            ));
        }
        ensure_finite("y", y)?;
        // The oldest frame's buffers are reused once the window is full.
        let mut slot = if self.window.len() > self.lag {
            self.window
                .pop_front()
                .ok_or_else(|| Error::arg("lag", "empty window"))?
        } else {
            self.new_slot()
        };
        self.log_emission(y, &mut slot);
        slot.top = scaled_emission(&slot.log_em, &mut slot.e)?;
        let ll = if self.frame == 0 {
            first_frame(&self.log_prior, &slot.log_em, &mut slot.alpha)?
        } else {
            // With lag 0 the recycled slot is the previous frame itself: its alpha is read
            // into the prediction before the new one overwrites it.
            let prev = self.window.back().map_or(&slot.alpha, |p| &p.alpha);
            predict(FAST, &self.trans, prev, &slot.e, &mut self.work);
            // Online there is no going back: a step that offline would send the
            // sequence to the next tier keeps its own log-space result.
            absorb(
                FAST,
                &self.work,
                &slot.e,
                slot.top,
                &slot.log_em,
                &mut slot.alpha,
            )?
            .0
        };
        self.log_likelihood += ll;
        slot.activate();
        let filtered = self.estimate(self.frame, &slot.alpha, &slot.within);
        self.window.push_back(slot);
        self.frame += 1;
        let smoothed = if self.window.len() == self.lag + 1 {
            let mut out = std::mem::take(&mut self.smoothed);
            self.smooth_window(0, false, &mut out);
            let last = out.pop();
            self.smoothed = out;
            last
        } else {
            None
        };
        Ok((filtered, smoothed))
    }

    /// Smoothed estimates, given every frame seen, of the window's frames from the newest
    /// back to the `from`-th oldest (`all`) or of that one only, by one backward pass,
    /// into `out`, newest first: on the active states when their checks pass, else over
    /// every state.
    fn smooth_window(&mut self, from: usize, all: bool, out: &mut Vec<Estimate>) {
        out.clear();
        if !self.smooth_active(from, all, |e| out.push(e)) {
            out.clear();
            self.smooth_dense(from, all, |e| out.push(e));
        }
    }

    /// [`Self::smooth_dense`] on the active states of the window's filtered distributions
    /// (`sparse`'s backward step): a path through a frame's other states carries at most its
    /// `dropped` mass, and `sparse::combine_active` checks, frame by frame, that this stays
    /// under `PRUNE_TOL` of the posterior's normaliser. False, after whatever it emitted,
    /// when a check fails.
    fn smooth_active(&mut self, from: usize, all: bool, mut emit: impl FnMut(Estimate)) -> bool {
        let n = self.window.len();
        let Some(newest) = self.window.back() else {
            return true;
        };
        let first = self.frame - n;
        let mut beta = std::mem::take(&mut self.active_beta);
        beta.clear();
        beta.resize(newest.active.len(), 1.0);
        let mut next = std::mem::take(&mut self.active_next);
        let mut gamma = std::mem::take(&mut self.active_gamma);
        let mut g = std::mem::take(&mut self.work);
        // beta off the active states is at most this (1 at the newest frame).
        let mut bound = 1.0;
        let mut ok = true;
        for k in (from..n).rev() {
            let slot = &self.window[k];
            if k + 1 < n {
                let later = &self.window[k + 1];
                let e = |i: usize| later.e[i];
                let (states, before) = (&later.active, &slot.active);
                match retreat_active(
                    &self.trans,
                    states,
                    &beta,
                    e,
                    before,
                    &mut self.u,
                    &mut next,
                ) {
                    Some(b) => bound = b,
                    None => {
                        ok = false;
                        break;
                    }
                }
                std::mem::swap(&mut beta, &mut next);
            }
            let alpha = slot.active.iter().map(|&i| slot.alpha[i]);
            if combine_active(alpha, &beta, slot.dropped, bound, &mut gamma).is_none() {
                ok = false;
                break;
            }
            if !all && k != from {
                continue;
            }
            g.fill(0.0);
            for (&i, &v) in slot.active.iter().zip(&gamma) {
                g[i] = v;
            }
            let within = std::mem::take(&mut self.window[k].within);
            emit(self.estimate(first + k, &g, &within));
            self.window[k].within = within;
        }
        self.active_beta = beta;
        self.active_next = next;
        self.active_gamma = gamma;
        self.work = g;
        ok
    }

    /// [`Self::smooth_window`] over every state, with `scaled`'s dense steps.
    fn smooth_dense(&mut self, from: usize, all: bool, mut emit: impl FnMut(Estimate)) {
        let n = self.window.len();
        let first = self.frame - n;
        let mut beta = std::mem::take(&mut self.beta);
        let mut next = std::mem::take(&mut self.next);
        let mut g = std::mem::take(&mut self.work);
        beta.fill(1.0);
        for k in (from..n).rev() {
            if k + 1 < n {
                std::mem::swap(&mut beta, &mut next);
                let s = &self.window[k + 1];
                // A step past trust still gives the best available message.
                let em = FrameEmission {
                    e: &s.e,
                    top: s.top,
                    log_em: &s.log_em,
                };
                let alpha = &self.window[k].alpha;
                retreat(FAST, &self.trans, &next, em, alpha, &mut g, &mut beta);
            }
            if !all && k != from {
                continue;
            }
            let alpha = &self.window[k].alpha;
            g.copy_from_slice(alpha);
            if combine(FAST, &mut g, &beta).is_none() {
                // A thin overlap: the same product in log space, exact for these vectors.
                for ((gi, &a), &b) in g.iter_mut().zip(alpha).zip(beta.iter()) {
                    *gi = a.ln() + b.ln();
                }
                // No overlap at all (no message survived): the filtered estimate.
                if from_log(&mut g).is_err() {
                    g.copy_from_slice(alpha);
                }
            }
            let within = std::mem::take(&mut self.window[k].within);
            emit(self.estimate(first + k, &g, &within));
            self.window[k].within = within;
        }
        self.beta = beta;
        self.next = next;
        self.work = g;
    }

    /// Smoothed estimates of the frames still in the window (those not yet returned as
    /// smoothed), oldest first: at the end of a sequence, or with lag >= T.
    pub fn flush(&mut self) -> Vec<Estimate> {
        let skip = usize::from(self.window.len() == self.lag + 1);
        let mut out = Vec::with_capacity(self.window.len());
        self.smooth_window(skip, true, &mut out);
        out.reverse();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hmm::scaled::PRUNE_TOL;
    use crate::mesh::ring_disk;

    /// A disk of 16 sensors on the rim, each state's unit response a bump around its
    /// centroid, a sharp profiled likelihood (variance 1e-3) and the Gaussian motion model.
    fn tracker(lag: usize) -> (OnlineHmm, Vec<[f64; 2]>) {
        let mesh = ring_disk(8, 16).unwrap();
        let c = mesh.centroids();
        let sensors: Vec<[f64; 2]> = (0..16)
            .map(|j| {
                let a = j as f64 * std::f64::consts::TAU / 16.0;
                [a.cos(), a.sin()]
            })
            .collect();
        let mut weights = Vec::new();
        for p in &c {
            let row: Vec<f64> = sensors.iter().map(|s| bump(p, s)).collect();
            let norm = row.iter().map(|v| v * v).sum::<f64>().sqrt();
            weights.extend(row.iter().map(|v| v / norm));
        }
        let m = c.len();
        let model = EmissionModel::Likelihood(StateEmission::new(1e-3, None, 1.0).unwrap());
        let trans = Transition::gaussian(&mesh, 0.1, 3.0).unwrap();
        let prior = vec![-(m as f64).ln(); m];
        let positions = c.iter().flatten().copied().collect();
        let cells = Cells::new(1, vec![0.0; m]).unwrap();
        let h = OnlineHmm::new(trans, weights, model, positions, lag, prior, cells).unwrap();
        (h, sensors)
    }

    fn bump(p: &[f64; 2], s: &[f64; 2]) -> f64 {
        (-((p[0] - s[0]).powi(2) + (p[1] - s[1]).powi(2)) / 0.3).exp()
    }

    /// The window's backward pass on the active states against the same pass over every
    /// state, frame by frame, on a target circling slowly and then jumping across the disk
    /// (where the checks must send some windows to the dense pass). The checks bound the
    /// mass the active pass leaves out to PRUNE_TOL per frame of the window: the mean moves
    /// by at most that mass times the disk's diameter 2, the variance by that mass times 4
    /// (so the spread by its square root).
    #[test]
    fn active_window_equals_the_dense_one() {
        for lag in [1, 4, 10] {
            let (mut h, sensors) = tracker(lag);
            let (mut active, mut dense) = (0, 0);
            let mass = (lag + 1) as f64 * PRUNE_TOL;
            for t in 0..90 {
                let a = 0.04 * t as f64 + if t >= 60 { 3.0 } else { 0.0 };
                let p = [0.6 * a.cos(), 0.6 * a.sin()];
                let y: Vec<f64> = sensors
                    .iter()
                    .enumerate()
                    .map(|(j, s)| 2.0 * bump(&p, s) + 0.01 * ((t * 16 + j) as f64 * 0.7).sin())
                    .collect();
                let (_, smoothed) = h.update(&y).unwrap();
                let Some(got) = smoothed else { continue };
                let mut a_est = None;
                let ok = h.smooth_active(0, false, |e| a_est = Some(e));
                let mut d_est = None;
                h.smooth_dense(0, false, |e| d_est = Some(e));
                let d = d_est.unwrap();
                if !ok {
                    dense += 1;
                    assert_eq!(got, d, "a refused window is the dense pass's");
                    continue;
                }
                active += 1;
                let a = a_est.unwrap();
                assert_eq!(got, a);
                assert_eq!((a.frame, a.state), (d.frame, d.state));
                for k in 0..2 {
                    assert!(
                        (a.mean[k] - d.mean[k]).abs() <= 2.0 * mass,
                        "lag {lag}, t {t}"
                    );
                }
                let dv = (a.spread.powi(2) - d.spread.powi(2)).abs();
                assert!(dv <= 4.0 * mass, "lag {lag}, t {t}: {dv:e}");
            }
            assert!(
                active > 40 && dense > 0,
                "lag {lag}: {active} active, {dense} dense"
            );
            // An empty window has nothing to smooth.
            h.reset(None).unwrap();
            assert!(h.flush().is_empty());
        }
    }
}
