//! Online HMM tracking: the filtered estimate of each new frame and the fixed-lag smoothed
//! estimate of the frame `lag` steps back, without re-decoding the history.

use crate::error::{ensure_finite, Error, Result};
use crate::hmm::emission;
use crate::hmm::forward_backward::{backward_message, check_log_prior, forward_step, normalise};
use crate::hmm::transition::Transition;
use std::collections::VecDeque;

/// How a frame becomes log-emissions: the rows of `weights` (M x n) applied to y, then
/// either the paper's normalised positive part (`Paper`) or the profiled Gaussian
/// log-likelihood with the given variance (`Likelihood`).
pub enum EmissionModel {
    Paper {
        log_pi: Vec<f64>,
        floor: f64,
        sign: f64,
    },
    Likelihood {
        variance: f64,
    },
}

/// A state estimate: the most probable state and the posterior mean position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub frame: usize,
    pub state: usize,
    pub mean: [f64; 2],
}

pub struct OnlineHmm {
    trans: Transition,
    weights: Vec<f64>,
    n_meas: usize,
    model: EmissionModel,
    positions: Vec<[f64; 2]>,
    lag: usize,
    log_prior: Vec<f64>,
    /// Filtered log-marginals of the last lag + 1 frames, oldest first.
    alphas: VecDeque<Vec<f64>>,
    /// Log-emissions of the same frames.
    emissions: VecDeque<Vec<f64>>,
    frame: usize,
    log_likelihood: f64,
    scratch: Vec<f64>,
}

impl OnlineHmm {
    pub fn new(
        trans: Transition,
        weights: Vec<f64>,
        model: EmissionModel,
        positions: Vec<[f64; 2]>,
        lag: usize,
        log_prior: Vec<f64>,
    ) -> Result<Self> {
        let m = trans.n_states();
        if positions.len() != m {
            return Err(Error::arg(
                "positions",
                format!("expected {m} state positions"),
            ));
        }
        if weights.is_empty() || weights.len() % m != 0 {
            return Err(Error::arg("weights", format!("expected {m} rows")));
        }
        ensure_finite("weights", &weights)?;
        check_log_prior(&log_prior, m)?;
        if let EmissionModel::Paper { log_pi, floor, .. } = &model {
            if log_pi.len() != m {
                return Err(Error::arg("log_pi", format!("expected {m} entries")));
            }
            if !(*floor > 0.0 && *floor < 1.0) {
                return Err(Error::arg(
                    "floor",
                    format!("expected 0 < floor < 1, got {floor}"),
                ));
            }
        }
        if let EmissionModel::Likelihood { variance } = model {
            if !(variance.is_finite() && variance > 0.0) {
                return Err(Error::arg(
                    "variance",
                    format!("expected > 0, got {variance}"),
                ));
            }
        }
        let n_meas = weights.len() / m;
        Ok(OnlineHmm {
            trans,
            weights,
            n_meas,
            model,
            positions,
            lag,
            log_prior,
            alphas: VecDeque::with_capacity(lag + 1),
            emissions: VecDeque::with_capacity(lag + 1),
            frame: 0,
            log_likelihood: 0.0,
            scratch: vec![0.0; 2 * m],
        })
    }

    pub fn n_meas(&self) -> usize {
        self.n_meas
    }
    pub fn frames_seen(&self) -> usize {
        self.frame
    }
    pub fn log_likelihood(&self) -> f64 {
        self.log_likelihood
    }

    /// Starts over; `log_prior` replaces the first frame's prior when given.
    pub fn reset(&mut self, log_prior: Option<Vec<f64>>) -> Result<()> {
        if let Some(p) = log_prior {
            check_log_prior(&p, self.trans.n_states())?;
            self.log_prior = p;
        }
        self.alphas.clear();
        self.emissions.clear();
        self.frame = 0;
        self.log_likelihood = 0.0;
        Ok(())
    }

    fn log_emission(&self, y: &[f64]) -> Result<Vec<f64>> {
        let x: Vec<f64> = self
            .weights
            .chunks(self.n_meas)
            .map(|w| w.iter().zip(y).map(|(a, b)| a * b).sum())
            .collect();
        match &self.model {
            EmissionModel::Paper {
                log_pi,
                floor,
                sign,
            } => {
                let mut out = vec![0.0; x.len()];
                emission::paper_log_emission(&x, &mut out, x.len(), log_pi, *floor, *sign)?;
                Ok(out)
            }
            EmissionModel::Likelihood { variance } => Ok(x
                .iter()
                .map(|v| {
                    let p = v.max(0.0);
                    p * p * 0.5 / variance
                })
                .collect()),
        }
    }

    fn estimate(&self, frame: usize, log_p: &[f64]) -> Estimate {
        let (mut state, mut best) = (0, f64::NEG_INFINITY);
        let mut mean = [0.0; 2];
        for (i, (&l, pos)) in log_p.iter().zip(&self.positions).enumerate() {
            if l > best {
                best = l;
                state = i;
            }
            let p = l.exp();
            mean[0] += p * pos[0];
            mean[1] += p * pos[1];
        }
        Estimate { frame, state, mean }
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
        let em = self.log_emission(y)?;
        let mut alpha = match self.alphas.back() {
            Some(prev) => prev.clone(),
            None => self.log_prior.clone(),
        };
        let ll = if self.frame == 0 {
            for (a, &e) in alpha.iter_mut().zip(&em) {
                *a += e;
            }
            normalise(&mut alpha)?
        } else {
            forward_step(&self.trans, &mut alpha, &em, &mut self.scratch)?
        };
        self.log_likelihood += ll;
        let filtered = self.estimate(self.frame, &alpha);
        self.alphas.push_back(alpha);
        self.emissions.push_back(em);
        if self.alphas.len() > self.lag + 1 {
            self.alphas.pop_front();
            self.emissions.pop_front();
        }
        self.frame += 1;
        let smoothed = if self.alphas.len() == self.lag + 1 {
            Some(self.smoothed(0))
        } else {
            None
        };
        Ok((filtered, smoothed))
    }

    /// The smoothed estimate of the k-th oldest frame in the window, given every frame seen.
    fn smoothed(&self, k: usize) -> Estimate {
        let m = self.trans.n_states();
        let later: Vec<f64> = self
            .emissions
            .iter()
            .skip(k + 1)
            .flatten()
            .copied()
            .collect();
        let mut g = self.alphas[k].clone();
        if !later.is_empty() {
            let beta = backward_message(&later, &self.trans);
            for (gi, b) in g.iter_mut().zip(beta) {
                *gi += b;
            }
        }
        // The window's alpha was normalised, so normalisation cannot fail here.
        let _ = normalise(&mut g[..m]);
        let first = self.frame - self.alphas.len();
        self.estimate(first + k, &g)
    }

    /// Smoothed estimates of the frames still in the window (those not yet returned as
    /// smoothed), oldest first: at the end of a sequence, or with lag >= T.
    pub fn flush(&self) -> Vec<Estimate> {
        let skip = usize::from(self.alphas.len() == self.lag + 1);
        (skip..self.alphas.len())
            .map(|k| self.smoothed(k))
            .collect()
    }
}

/// What an `OnlineHmm` has taken from its frames since the last reset: with the
/// constructor's arguments (the accessors below), enough to rebuild a tracker that continues
/// exactly as the original would (pickling).
#[derive(Debug, Clone, PartialEq)]
pub struct OnlineState {
    /// Filtered log-marginals of the frames in the window, oldest first.
    pub alphas: Vec<Vec<f64>>,
    /// Log-emissions of the same frames.
    pub emissions: Vec<Vec<f64>>,
    /// Frames seen since the last reset.
    pub frame: usize,
    pub log_likelihood: f64,
}

impl OnlineHmm {
    pub fn transition(&self) -> &Transition {
        &self.trans
    }
    /// The (M x n) weights, row-major.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }
    pub fn model(&self) -> &EmissionModel {
        &self.model
    }
    pub fn positions(&self) -> &[[f64; 2]] {
        &self.positions
    }
    pub fn lag(&self) -> usize {
        self.lag
    }
    /// The first frame's prior (the constructor's, or the last `reset`'s).
    pub fn log_prior(&self) -> &[f64] {
        &self.log_prior
    }

    pub fn state(&self) -> OnlineState {
        OnlineState {
            alphas: self.alphas.iter().cloned().collect(),
            emissions: self.emissions.iter().cloned().collect(),
            frame: self.frame,
            log_likelihood: self.log_likelihood,
        }
    }

    /// Carries the tracker on to `state` (from `state()` of a tracker built with the same
    /// arguments). A window that `update` could not have left (its length is
    /// min(frame, lag + 1)), rows of the wrong length, NaN or +inf are refused.
    pub fn restore(&mut self, state: OnlineState) -> Result<()> {
        let (m, lag) = (self.trans.n_states(), self.lag);
        let expected = state.frame.min(lag.saturating_add(1));
        for (arg, rows) in [("alphas", &state.alphas), ("emissions", &state.emissions)] {
            if rows.len() != expected {
                return Err(Error::arg(
                    arg,
                    format!(
                        "expected min(frame, lag + 1) = {expected} rows for frame {} and lag \
                         {lag}, got {}",
                        state.frame,
                        rows.len()
                    ),
                ));
            }
            if let Some(r) = rows.iter().find(|r| r.len() != m) {
                return Err(Error::arg(
                    arg,
                    format!("expected rows of {m} states, got {}", r.len()),
                ));
            }
            if let Some(v) = rows
                .iter()
                .flatten()
                .find(|v| v.is_nan() || **v == f64::INFINITY)
            {
                return Err(Error::arg(
                    arg,
                    format!("expected log-probabilities (< +inf, not NaN), got {v}"),
                ));
            }
        }
        if !state.log_likelihood.is_finite() {
            return Err(Error::arg(
                "log_likelihood",
                format!("expected a finite value, got {}", state.log_likelihood),
            ));
        }
        self.alphas = state.alphas.into();
        self.emissions = state.emissions.into();
        self.frame = state.frame;
        self.log_likelihood = state.log_likelihood;
        Ok(())
    }
}

#[cfg(test)]
mod state_tests {
    use super::*;
    use crate::mesh::ring_disk;

    fn tracker(lag: usize) -> OnlineHmm {
        let mesh = ring_disk(3, 8).unwrap();
        let m = mesh.n_elements();
        let weights = (0..m * 5).map(|k| ((k * 7919) % 13) as f64 - 6.0).collect();
        let model = EmissionModel::Likelihood { variance: 2.0 };
        let trans = Transition::neighbour(&mesh);
        let prior = vec![-(m as f64).ln(); m];
        OnlineHmm::new(trans, weights, model, mesh.centroids(), lag, prior).unwrap()
    }

    #[test]
    fn restored_from_its_state_continues_identically() {
        let frames: Vec<Vec<f64>> = (0..9)
            .map(|t| {
                (0..5)
                    .map(|i| ((t * 5 + i) % 7) as f64 * 0.3 - 0.8)
                    .collect()
            })
            .collect();
        for lag in [0, 2, 20] {
            let mut a = tracker(lag);
            for y in &frames[..4] {
                a.update(y).unwrap();
            }
            let mut b = tracker(lag);
            b.restore(a.state()).unwrap();
            assert_eq!(a.state(), b.state());
            for y in &frames[4..] {
                assert_eq!(a.update(y).unwrap(), b.update(y).unwrap());
            }
            assert_eq!(a.flush(), b.flush());
            assert_eq!(a.log_likelihood().to_bits(), b.log_likelihood().to_bits());
        }
    }

    #[test]
    fn a_window_update_could_not_leave_is_refused() {
        let mut a = tracker(1);
        a.update(&[1.0; 5]).unwrap();
        let mut s = a.state();
        s.frame = 5; // two rows expected, one given
        match tracker(1).restore(s) {
            Err(Error::InvalidArgument { arg, .. }) => assert_eq!(arg, "alphas"),
            other => panic!("expected an invalid argument, got {other:?}"),
        }
    }
}
