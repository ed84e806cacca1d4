//! PPO, CleanRL-style: settings ([`PpoConfig`]), advantages ([`gae`]), the loss ([`loss`]),
//! global gradient clipping ([`clip`]), the optimiser ([`optimizer`]) and the learning-rate
//! schedule.

pub mod clip;
pub mod config;
pub mod gae;
pub mod loss;
pub mod optimizer;

pub use config::{
    is_pixel_noise_share, LrSchedule, PpoConfig, MAX_PIXEL_NOISE, MAX_RANDOM_SHIFT,
    PIXEL_NOISE_SHARE_EXPECTED,
};
pub use optimizer::{policy_adam, PolicyAdam};
