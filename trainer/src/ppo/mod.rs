//! PPO, CleanRL-style: settings ([`PpoConfig`]), advantages ([`gae`]), the loss ([`loss`]),
//! global gradient clipping ([`clip`]) and the learning-rate schedule.

pub mod clip;
pub mod config;
pub mod gae;
pub mod loss;

pub use config::{LrSchedule, PpoConfig};
