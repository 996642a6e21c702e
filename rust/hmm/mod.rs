//! The hidden Markov model over mesh elements: sparse transitions, decoding (Viterbi, one
//! sequence or several in lockstep), forward-backward marginals (log space, and scaled
//! linear space with a log-space fallback), the emissions (the multi-target tracker's scan
//! for one more target among them), and online (fixed-lag) tracking.

pub mod amplitude;
pub mod cells;
pub mod emission;
pub mod forward_backward;
pub mod fused;
pub mod gaussian;
pub mod joint_fit;
pub mod mixture;
pub mod one_more;
pub mod online;
pub mod scaled;
mod sparse;
pub mod transition;
pub mod viterbi;
pub mod viterbi_blocks;
pub mod viterbi_lanes;
