//! Simulated data for the paper's experiment: noisy difference frames, and the paper's three
//! trackers run fused with that simulation so that no frame is stored.

pub mod frames;
pub mod fused;
