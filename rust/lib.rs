//! eittrack-rs: target tracking with electrical impedance tomography.
//!
//! The numeric core, free of Python: meshes, measurement protocols, the FEM forward model
//! and its Jacobian, the one-step reconstruction, and the Kalman and HMM trackers. The
//! `python` feature adds the extension module (`python/`), the only place that knows pyo3.

pub mod error;
pub mod fem;
pub mod mesh;
pub mod protocol;

pub use error::{Error, Result};
pub use fem::ForwardModel;
pub use mesh::Mesh;
pub use protocol::Protocol;
pub mod emission;
pub mod hmm;
pub mod kalman;
pub mod ln;
pub mod online;
pub mod paper_batch;
#[cfg(feature = "python")]
mod python;
pub mod reconstruct;
pub mod simd;
pub mod simulate;
#[cfg(test)]
mod testing;
pub mod transition;
pub mod viterbi;
pub mod viterbi_lanes;
