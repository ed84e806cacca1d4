//! forage-train: PPO in burn for the forage arenas, in-process or over shared memory.
//!
//! - [`model`]: the seed paper's networks ([`model::PolicyConfig::init`]).
//!
//! burn 0.21 is used, not 0.22: 0.22 drops the `B: Backend` type parameter of modules, and
//! the design names the backend in `main` alone (`forage-train` picks `Autodiff<NdArray>`).

pub mod augment;
pub mod checkpoint;
pub mod env;
pub mod eval;
pub mod mlagents;
pub mod model;
pub mod neural;
pub mod onnx;
pub mod plot;
pub mod ppo;
pub mod session;
pub mod tensorboard;
pub mod track1;
pub mod train;
