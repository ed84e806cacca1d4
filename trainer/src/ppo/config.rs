//! Every PPO setting, named; the defaults are the seed's Track 1 table.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

/// How the learning rate moves over the run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LrSchedule {
    /// Linearly from `learning_rate` at step 0 to 0 at `max_steps`.
    Linear,
    /// `learning_rate` throughout.
    Constant,
}

/// The strongest pixel noise a run may ask for (grey levels): beyond it the noise swamps the
/// frame (σ a quarter of the grey range).
pub const MAX_PIXEL_NOISE: f64 = 64.0;

/// The largest random shift a run may ask for (pixels): DrQ shifts 84-pixel frames by up to
/// 4; 16 is a fifth of the 86-row frame, past which a shift stops being a small jitter.
pub const MAX_RANDOM_SHIFT: u32 = 16;

/// The largest impulse noise a run may ask for (share of a frame's pixels): beyond half the
/// pixels the frame is more noise than picture.
pub const MAX_IMPULSE_NOISE: f64 = 0.5;

/// The largest gain jitter a run may ask for (the share of the grey range a frame may lose):
/// past 0.9 a frame could be squeezed into 26 grey levels, more quantisation than picture.
pub const MAX_GAIN_JITTER: f64 = 0.9;

/// The largest cutout a run may ask for (the longest side of the rectangle, pixels): RAD's
/// cutout-color draws sides up to 30 on 84-pixel frames; past 43, half the 86-row frame, a
/// cutout hides more of the view than it leaves.
pub const MAX_CUTOUT: u32 = 43;

/// The smallest largest side of a cutout (pixels): its rectangles' sides start at 4, past
/// RDK's 3-pixel dots, a held-out condition's generator.
pub const MIN_CUTOUT: u32 = 12;

/// What a share of the frames ([`PpoConfig::pixel_noise_share`],
/// [`PpoConfig::impulse_noise_share`], [`PpoConfig::gain_jitter_share`],
/// [`PpoConfig::cutout_share`]) must be, in the words of an error message.
pub const FRAME_SHARE_EXPECTED: &str = "a share above 0 and at most 1";

/// Whether `share` is a valid share of the frames: above 0 (a share of 0 is no noise, said by
/// leaving the noise out) and at most 1 (every frame).
pub fn is_frame_share(share: f64) -> bool {
    share > 0.0 && share <= 1.0
}

/// PPO settings.
#[derive(Config, Debug)]
pub struct PpoConfig {
    /// Adam's step size at the start. Default 9e-5.
    #[config(default = 9e-5)]
    pub learning_rate: f64,
    /// Learning-rate schedule. Default linear to 0.
    #[config(default = "LrSchedule::Linear")]
    pub lr_schedule: LrSchedule,
    /// Decisions (all arenas) of the run: the end of the schedule. Default 1,750,000.
    #[config(default = 1_750_000)]
    pub max_steps: u64,
    /// Samples per gradient step. Default 128.
    #[config(default = 128)]
    pub batch_size: usize,
    /// Samples collected per update (arenas × rollout length). Default 4096.
    #[config(default = 4096)]
    pub buffer_size: usize,
    /// Passes over the buffer per update. Default 3.
    #[config(default = 3)]
    pub num_epoch: usize,
    /// Entropy bonus β. Default 0.005.
    #[config(default = 0.005)]
    pub beta: f64,
    /// Clip range ε of the ratio (and of the value change). Default 0.2.
    #[config(default = 0.2)]
    pub epsilon: f64,
    /// GAE λ. Default 0.95.
    #[config(default = 0.95)]
    pub lambd: f64,
    /// Discount γ. Default 0.99.
    #[config(default = 0.99)]
    pub gamma: f64,
    /// Steps after which a trajectory is cut and bootstrapped with the value there
    /// (ML-Agents' time_horizon). Default 64.
    #[config(default = 64)]
    pub time_horizon: usize,
    /// Weight of the value loss. Default 0.5.
    #[config(default = 0.5)]
    pub value_coef: f64,
    /// Global gradient-norm bound (over all parameters together); 0 turns clipping off.
    /// Default 0.5.
    #[config(default = 0.5)]
    pub max_grad_norm: f64,
    /// Adam's ε. Default 1e-5.
    #[config(default = 1e-5)]
    pub adam_epsilon: f64,
    /// Normalise advantages per minibatch. Default on.
    #[config(default = true)]
    pub normalize_advantages: bool,
    /// Clip the value loss around the rollout's values. Default on.
    #[config(default = true)]
    pub clip_value_loss: bool,
    /// Scale of the extrinsic reward (ML-Agents' `strength`). Default 1.
    #[config(default = 1.0)]
    pub reward_scale: f64,
    /// Training frames' additive Gaussian noise ([`crate::augment`]): the largest σ in grey
    /// levels (of 255), each frame drawing its own σ uniformly below it. Default none: frames
    /// as rendered. (An `Option` so that checkpoints written before it load.)
    pub pixel_noise: Option<f64>,
    /// The share of training frames that get [`Self::pixel_noise`], each frame drawing
    /// whether it does; in (0, 1]. Default none: every frame.
    pub pixel_noise_share: Option<f64>,
    /// Training frames' random shift ([`crate::augment`]): the largest offset in pixels, in x
    /// and in y, each frame drawing its own. Default none (an `Option`, as `pixel_noise`).
    pub random_shift: Option<u32>,
    /// Training frames' impulse (salt-and-pepper) noise ([`crate::augment`]): the largest
    /// share of a frame's pixels set to black or white, each frame drawing its own share
    /// uniformly below it; in (0, [`MAX_IMPULSE_NOISE`]]. Default none (an `Option`, as
    /// `pixel_noise`).
    pub impulse_noise: Option<f64>,
    /// The share of training frames that get [`Self::impulse_noise`], each frame drawing
    /// whether it does; in (0, 1]. Default none: every frame.
    pub impulse_noise_share: Option<f64>,
    /// Training frames' gain jitter ([`crate::augment`]): the largest share `q` of the grey
    /// range a frame's intensities lose, each frame drawing its gain `g` uniformly in
    /// `[1 - q, 1]` and its offset so that `g·x + b` stays in [0, 255]; in (0,
    /// [`MAX_GAIN_JITTER`]]. Default none (an `Option`, as `pixel_noise`).
    pub gain_jitter: Option<f64>,
    /// The share of training frames that get [`Self::gain_jitter`], each frame drawing
    /// whether it does; in (0, 1]. Default none: every frame.
    pub gain_jitter_share: Option<f64>,
    /// Training frames' cutout ([`crate::augment::add_cutout`], RAD's cutout-color): the
    /// longest side in pixels of the one rectangle each drawn frame gets, filled with one
    /// uniform grey; each side uniform from a third of it (rounded up) to it; in [12,
    /// [`MAX_CUTOUT`]]. Default none (an `Option`, as `pixel_noise`).
    pub cutout: Option<u32>,
    /// The share of training frames that get [`Self::cutout`], each frame drawing whether it
    /// does; in (0, 1]. Default none: every frame.
    pub cutout_share: Option<f64>,
    /// Parts each minibatch is split into for its gradient ([`super::shards`]): computed side
    /// by side on separate autodiff graphs and summed, each loss weighted by its share of the
    /// samples; from 1 to `batch_size`. The gradient is the whole minibatch's; only the
    /// order of floating-point sums changes, so a run with 2 differs in its bits (not in its
    /// statistics) from one with 1. Default none: 1, the whole minibatch on one graph.
    pub minibatch_shards: Option<usize>,
}

impl PpoConfig {
    /// A shard count as [`Self::minibatch_shards`] holds it: 1, the default, as none.
    pub fn shards_setting(shards: usize) -> Option<usize> {
        (shards > 1).then_some(shards)
    }

    /// The learning rate after `step` decisions.
    pub fn learning_rate_at(&self, step: u64) -> f64 {
        match self.lr_schedule {
            LrSchedule::Constant => self.learning_rate,
            LrSchedule::Linear => {
                let left = 1.0 - step as f64 / self.max_steps.max(1) as f64;
                self.learning_rate * left.clamp(0.0, 1.0)
            }
        }
    }

    /// Checks the settings against `arenas`; the message names the field and what it needs.
    pub fn validate(&self, arenas: usize) -> Result<(), String> {
        let positive = [
            ("learning_rate", self.learning_rate),
            ("gamma", self.gamma),
            ("adam_epsilon", self.adam_epsilon),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} = {v}: expected a number above 0"));
            }
        }
        for (name, v) in [
            ("lambd", self.lambd),
            ("gamma", self.gamma),
            ("epsilon", self.epsilon),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("{name} = {v}: expected a number in [0, 1]"));
            }
        }
        for (name, v) in [
            ("beta", self.beta),
            ("value_coef", self.value_coef),
            ("max_grad_norm", self.max_grad_norm),
            ("reward_scale", self.reward_scale),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} = {v}: expected a number of 0 or more"));
            }
        }
        // The noises and the gain jitter: a strength within its bound, and a share of the frames only
        // beside a strength.
        for (name, strength, max, unit) in [
            (
                "pixel_noise",
                self.pixel_noise,
                MAX_PIXEL_NOISE,
                "a σ in grey levels",
            ),
            (
                "impulse_noise",
                self.impulse_noise,
                MAX_IMPULSE_NOISE,
                "a share of the pixels",
            ),
            (
                "gain_jitter",
                self.gain_jitter,
                MAX_GAIN_JITTER,
                "a share of the grey range",
            ),
        ] {
            if let Some(v) = strength {
                if !(v > 0.0 && v <= max) {
                    return Err(format!(
                        "{name} = {v}: expected {unit} above 0 and at most {max}"
                    ));
                }
            }
        }
        for (name, share, noise, noise_set, what) in [
            (
                "pixel_noise_share",
                self.pixel_noise_share,
                "pixel_noise",
                self.pixel_noise.is_some(),
                "a noise σ",
            ),
            (
                "impulse_noise_share",
                self.impulse_noise_share,
                "impulse_noise",
                self.impulse_noise.is_some(),
                "a share of the pixels",
            ),
            (
                "gain_jitter_share",
                self.gain_jitter_share,
                "gain_jitter",
                self.gain_jitter.is_some(),
                "a share of the grey range",
            ),
            (
                "cutout_share",
                self.cutout_share,
                "cutout",
                self.cutout.is_some(),
                "a cutout's side",
            ),
        ] {
            if let Some(share) = share {
                if !is_frame_share(share) {
                    return Err(format!("{name} = {share}: expected {FRAME_SHARE_EXPECTED}"));
                }
                if !noise_set {
                    return Err(format!(
                        "{name} = {share} without {noise}: expected {what} too"
                    ));
                }
            }
        }
        if let Some(shift) = self.random_shift {
            if !(1..=MAX_RANDOM_SHIFT).contains(&shift) {
                return Err(format!(
                    "random_shift = {shift}: expected a whole number of pixels from 1 to \
                     {MAX_RANDOM_SHIFT}"
                ));
            }
        }
        if let Some(side) = self.cutout {
            if !(MIN_CUTOUT..=MAX_CUTOUT).contains(&side) {
                return Err(format!(
                    "cutout = {side}: expected a whole number of pixels from {MIN_CUTOUT} to {MAX_CUTOUT}"
                ));
            }
        }
        if self.batch_size == 0 || self.num_epoch == 0 || self.time_horizon == 0 {
            return Err("batch_size, num_epoch and time_horizon must be at least 1".into());
        }
        if self.buffer_size == 0 || !self.buffer_size.is_multiple_of(arenas) {
            return Err(format!(
                "buffer_size = {}: expected a multiple of the arena count ({arenas})",
                self.buffer_size
            ));
        }
        if self.batch_size > self.buffer_size {
            return Err(format!(
                "batch_size = {} exceeds buffer_size = {}",
                self.batch_size, self.buffer_size
            ));
        }
        if let Some(shards) = self.minibatch_shards {
            if !(1..=self.batch_size).contains(&shards) {
                return Err(format!(
                    "minibatch_shards = {shards}: expected a whole number from 1 to batch_size \
                     ({})",
                    self.batch_size
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_learning_rate_falls_linearly_to_zero_at_max_steps() {
        let c = PpoConfig::new().with_max_steps(1000);
        assert_eq!(c.learning_rate_at(0), 9e-5);
        assert!((c.learning_rate_at(250) - 6.75e-5).abs() < 1e-12);
        assert_eq!(c.learning_rate_at(1000), 0.0);
        assert_eq!(c.learning_rate_at(5000), 0.0);
        let constant = c.with_lr_schedule(LrSchedule::Constant);
        assert_eq!(constant.learning_rate_at(900), 9e-5);
    }

    #[test]
    fn a_config_written_before_the_augmentations_reads_as_without_them() {
        let mut json: serde_json::Value = serde_json::to_value(
            PpoConfig::new()
                .with_pixel_noise(Some(5.0))
                .with_random_shift(Some(3))
                .with_impulse_noise(Some(0.1))
                .with_gain_jitter(Some(0.4))
                .with_cutout(Some(20))
                .with_minibatch_shards(Some(2)),
        )
        .unwrap();
        assert_eq!(json["gain_jitter"], 0.4);
        assert_eq!(json["pixel_noise"], 5.0);
        assert_eq!(json["random_shift"], 3);
        assert_eq!(json["impulse_noise"], 0.1);
        assert_eq!(json["minibatch_shards"], 2);
        assert_eq!(json["cutout"], 20);
        for key in [
            "pixel_noise",
            "pixel_noise_share",
            "random_shift",
            "impulse_noise",
            "impulse_noise_share",
            "gain_jitter",
            "gain_jitter_share",
            "cutout",
            "cutout_share",
            "minibatch_shards",
        ] {
            json.as_object_mut().unwrap().remove(key);
        }
        let old: PpoConfig = serde_json::from_value(json).unwrap();
        assert_eq!(old.pixel_noise, None);
        assert_eq!(old.pixel_noise_share, None);
        assert_eq!(old.random_shift, None);
        assert_eq!(old.impulse_noise, None);
        assert_eq!(old.impulse_noise_share, None);
        assert_eq!(old.gain_jitter, None);
        assert_eq!(old.gain_jitter_share, None);
        assert_eq!(old.cutout, None);
        assert_eq!(old.cutout_share, None);
        assert_eq!(old.minibatch_shards, None);
        assert_eq!(old.learning_rate, 9e-5);
    }

    #[test]
    fn bad_settings_name_the_field() {
        let c = PpoConfig::new();
        assert!(c.validate(64).is_ok());
        assert!(c.validate(60).unwrap_err().contains("buffer_size = 4096"));
        let e = PpoConfig::new().with_gamma(1.5).validate(64).unwrap_err();
        assert!(e.contains("gamma = 1.5"), "{e}");
        for case in BOUNDED {
            for &value in case.refused {
                let e = (case.set)(value).validate(64).unwrap_err();
                assert!(e.contains(&format!("{} = {value}", case.field)), "{e}");
            }
            for &value in case.taken {
                let config = (case.set)(value);
                assert!(config.validate(64).is_ok(), "{} = {value}", case.field);
            }
        }
        for (share, base) in [
            (
                PpoConfig::new().with_pixel_noise_share(Some(0.5)),
                "pixel_noise",
            ),
            (
                PpoConfig::new().with_impulse_noise_share(Some(0.5)),
                "impulse_noise",
            ),
            (
                PpoConfig::new().with_gain_jitter_share(Some(0.5)),
                "gain_jitter",
            ),
            (PpoConfig::new().with_cutout_share(Some(0.5)), "cutout"),
        ] {
            let e = share.validate(64).unwrap_err();
            assert!(e.contains(&format!("without {base}")), "{e}");
        }
    }

    /// A setting with bounds: the values `validate` refuses (naming `field = value`) and
    /// some it takes. `set` turns on what a share needs beside it.
    struct Bounded {
        field: &'static str,
        set: fn(f64) -> PpoConfig,
        refused: &'static [f64],
        taken: &'static [f64],
    }

    const BOUNDED: &[Bounded] = &[
        Bounded {
            field: "pixel_noise",
            set: |v| PpoConfig::new().with_pixel_noise(Some(v)),
            refused: &[0.0, -2.0, 65.0, f64::NAN],
            taken: &[8.0, 64.0],
        },
        Bounded {
            field: "pixel_noise_share",
            set: |v| {
                PpoConfig::new()
                    .with_pixel_noise(Some(8.0))
                    .with_pixel_noise_share(Some(v))
            },
            refused: &[0.0, 1.5, f64::NAN],
            taken: &[0.5, 1.0],
        },
        Bounded {
            field: "random_shift",
            set: |v| PpoConfig::new().with_random_shift(Some(v as u32)),
            refused: &[0.0, 17.0],
            taken: &[1.0, 16.0],
        },
        Bounded {
            field: "cutout",
            set: |v| PpoConfig::new().with_cutout(Some(v as u32)),
            refused: &[0.0, 11.0, 44.0],
            taken: &[12.0, 30.0, 43.0],
        },
        Bounded {
            field: "cutout_share",
            set: |v| {
                PpoConfig::new()
                    .with_cutout(Some(30))
                    .with_cutout_share(Some(v))
            },
            refused: &[0.0, 1.5, f64::NAN],
            taken: &[0.5, 1.0],
        },
        Bounded {
            field: "impulse_noise",
            set: |v| PpoConfig::new().with_impulse_noise(Some(v)),
            refused: &[0.0, 0.6, f64::NAN],
            taken: &[0.1, 0.5],
        },
        Bounded {
            field: "impulse_noise_share",
            set: |v| {
                PpoConfig::new()
                    .with_impulse_noise(Some(0.1))
                    .with_impulse_noise_share(Some(v))
            },
            refused: &[0.0, 1.5],
            taken: &[0.5],
        },
        Bounded {
            field: "gain_jitter",
            set: |v| PpoConfig::new().with_gain_jitter(Some(v)),
            refused: &[0.0, 0.95, f64::NAN],
            taken: &[0.3, 0.9],
        },
        Bounded {
            field: "gain_jitter_share",
            set: |v| {
                PpoConfig::new()
                    .with_gain_jitter(Some(0.9))
                    .with_gain_jitter_share(Some(v))
            },
            refused: &[0.0, 1.5],
            taken: &[0.5],
        },
        Bounded {
            field: "minibatch_shards",
            set: |v| PpoConfig::new().with_minibatch_shards(Some(v as usize)),
            refused: &[0.0, 129.0],
            taken: &[1.0, 2.0, 128.0],
        },
    ];
}
