//! PPO, CleanRL-style: settings ([`PpoConfig`]), advantages ([`gae`]), the loss ([`loss`]),
//! global gradient clipping ([`clip`]), the optimiser ([`optimizer`]), the minibatch's gradient in
//! shards side by side ([`shards`]) and the learning-rate schedule.

pub mod clip;
pub mod config;
pub mod gae;
pub mod loss;
pub mod optimizer;
pub mod shards;

pub use config::{
    is_frame_share, LrSchedule, PpoConfig, FRAME_SHARE_EXPECTED, MAX_CUTOUT, MAX_GAIN_JITTER,
    MAX_IMPULSE_NOISE, MAX_PIXEL_NOISE, MAX_RANDOM_SHIFT, MIN_CUTOUT,
};
pub use optimizer::{policy_adam, PolicyAdam};
