//! eittrack-rs: target tracking with electrical impedance tomography.
//!
//! The numeric core, free of Python: meshes, measurement protocols, the FEM forward model
//! and its Jacobian, the one-step reconstruction, and the Kalman and HMM trackers. The
//! `python` feature adds the extension module (`python/`), the only place that knows pyo3.
//!
//! - `mesh`, `protocol`: geometry, electrodes, drive and measurement pairs;
//! - `fem`: P1 assembly, point and complete electrode models, Jacobian, dictionary;
//! - `reconstruct`: the one-step regularised reconstruction H;
//! - `kalman`: the Kalman filter over element conductivities;
//! - `hmm`: transitions, Viterbi (one sequence and lockstep lanes), forward-backward,
//!   emissions, online tracking;
//! - `sim`: simulated noisy frames, and the paper's trackers fused with the simulation;
//! - `threads`: the one thread setting and the package's rayon pool.

pub mod dense;
pub mod error;
pub mod exp;
pub mod fem;
pub mod hmm;
pub mod kalman;
pub mod ln;
pub mod mesh;
pub mod protocol;
#[cfg(feature = "python")]
mod python;
pub mod reconstruct;
pub mod sim;
pub mod simd;
#[cfg(test)]
mod testing;
pub mod threads;

pub use error::{Error, Result};
pub use fem::ForwardModel;
pub use mesh::Mesh;
pub use protocol::Protocol;
