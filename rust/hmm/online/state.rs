//! Pickling: what an `OnlineHmm` has taken from its frames, and the tracker carried on to it.

use super::{OnlineHmm, Slot};
use crate::error::{Error, Result};
use crate::hmm::online::EmissionModel;
use crate::hmm::scaled::scaled_emission;
use crate::hmm::transition::Transition;
use std::collections::VecDeque;

/// What an `OnlineHmm` has taken from its frames since the last reset: with the
/// constructor's arguments (the accessors below), enough to rebuild a tracker that continues
/// exactly as the original would (pickling).
#[derive(Debug, Clone, PartialEq)]
pub struct OnlineState {
    /// Filtered marginals (each summing to 1) of the frames in the window, oldest first.
    pub alphas: Vec<Vec<f64>>,
    /// Log-emissions of the same frames (their scaled emissions are recomputed from them,
    /// exactly as `update` computed them).
    pub emissions: Vec<Vec<f64>>,
    /// The states' shares of their cells in the same frames (empty rows for cells of one).
    pub withins: Vec<Vec<f64>>,
    /// Frames seen since the last reset.
    pub frame: usize,
    pub log_likelihood: f64,
}

impl OnlineHmm {
    pub fn transition(&self) -> &Transition {
        &self.trans
    }
    /// The (M x n) weights, row-major.
    pub fn weights(&self) -> Vec<f64> {
        self.weights.to_rows()
    }
    pub fn model(&self) -> &EmissionModel {
        &self.model
    }
    /// The (M x 2) state positions, row-major.
    pub fn positions(&self) -> &[f64] {
        &self.positions
    }
    /// The first frame's prior (the constructor's, or the last `reset`'s).
    pub fn log_prior(&self) -> &[f64] {
        &self.log_prior
    }

    pub fn state(&self) -> OnlineState {
        OnlineState {
            alphas: self.window.iter().map(|s| s.alpha.clone()).collect(),
            emissions: self.window.iter().map(|s| s.log_em.clone()).collect(),
            withins: self.window.iter().map(|s| s.within.clone()).collect(),
            frame: self.frame,
            log_likelihood: self.log_likelihood,
        }
    }

    /// Carries the tracker on to `state` (from `state()` of a tracker built with the same
    /// arguments). A window that `update` could not have left (its length is
    /// min(frame, lag + 1)), rows of the wrong length, marginals that are not finite and
    /// non-negative, log-emissions that are NaN or +inf are refused.
    pub fn restore(&mut self, state: OnlineState) -> Result<()> {
        let (m, lag) = (self.trans.n_states(), self.lag);
        let fine = if self.cells.size == 1 {
            0
        } else {
            self.cells.n_states()
        };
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
        }
        if state.withins.len() != expected || state.withins.iter().any(|r| r.len() != fine) {
            return Err(Error::arg(
                "withins",
                format!("expected {expected} rows of {fine} shares"),
            ));
        }
        if let Some(v) = state
            .alphas
            .iter()
            .flatten()
            .find(|v| !(v.is_finite() && **v >= 0.0))
        {
            return Err(Error::arg(
                "alphas",
                format!("expected finite non-negative probabilities, got {v}"),
            ));
        }
        if let Some(v) = state
            .emissions
            .iter()
            .flatten()
            .find(|v| v.is_nan() || **v == f64::INFINITY)
        {
            return Err(Error::arg(
                "emissions",
                format!("expected log-probabilities (< +inf, not NaN), got {v}"),
            ));
        }
        if !state.log_likelihood.is_finite() {
            return Err(Error::arg(
                "log_likelihood",
                format!("expected a finite value, got {}", state.log_likelihood),
            ));
        }
        let mut window = VecDeque::with_capacity(expected);
        let rows = state.alphas.into_iter().zip(state.emissions);
        for ((alpha, log_em), within) in rows.zip(state.withins) {
            let mut e = vec![0.0; m];
            let top = scaled_emission(&log_em, &mut e)?;
            let mut slot = Slot {
                alpha,
                e,
                top,
                log_em,
                within,
                active: Vec::new(),
                dropped: 0.0,
            };
            slot.activate();
            window.push_back(slot);
        }
        self.window = window;
        self.frame = state.frame;
        self.log_likelihood = state.log_likelihood;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hmm::amplitude::StateEmission;
    use crate::hmm::cells::Cells;
    use crate::mesh::ring_disk;

    fn tracker(lag: usize) -> OnlineHmm {
        let mesh = ring_disk(3, 8).unwrap();
        let m = mesh.n_elements();
        let weights = (0..m * 5).map(|k| ((k * 7919) % 13) as f64 - 6.0).collect();
        let model = EmissionModel::Likelihood(StateEmission::new(2.0, None, 1.0).unwrap());
        let trans = Transition::neighbour(&mesh);
        let prior = vec![-(m as f64).ln(); m];
        let positions = mesh.centroids().into_iter().flatten().collect();
        let cells = Cells::new(1, vec![0.0; m]).unwrap();
        OnlineHmm::new(trans, weights, model, positions, lag, prior, cells).unwrap()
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
