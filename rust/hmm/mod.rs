//! The hidden Markov model over mesh elements: sparse transitions, decoding (Viterbi, one
//! sequence or several in lockstep), forward-backward marginals, the emissions, and online
//! (fixed-lag) tracking.

pub mod emission;
pub mod forward_backward;
pub mod online;
pub mod transition;
pub mod viterbi;
pub mod viterbi_lanes;
