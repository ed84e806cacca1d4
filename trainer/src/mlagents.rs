//! ML-Agents trainer configs (`forage-train --config FILE.yaml`): the keys of the schema that
//! matter for this task, so that a competitor's starter-kit config runs as it is.
//!
//! ```yaml
//! behaviors:
//!   Mouse:                                  # one behavior; its name is not used
//!     trainer_type: ppo
//!     hyperparameters: {batch_size, buffer_size, learning_rate, learning_rate_schedule,
//!                       beta, epsilon, lambd, num_epoch,
//!                       forage_pixel_noise,   # ours: largest σ of training frames' noise, 0 = off
//!                       forage_random_shift,  # ours: largest shift of training frames, pixels, 0 = off
//!                       forage_impulse_noise, # ours: largest share of pixels set black or white, 0 = off
//!                       forage_gain_jitter,   # ours: largest share of the grey range a frame loses, 0 = off
//!                       forage_cutout,        # ours: longest side of a frame's grey rectangle, pixels, 0 = off
//!                       forage_minibatch_shards} # ours: a minibatch's gradient in that many parts side by side
//!     network_settings: {normalize, hidden_units, num_layers, vis_encode_type,
//!                        forage_model,      # forage_model: ours, picks any forage model
//!                        forage_obs_norm}   # ours: running (the seed's), frame or local
//!     reward_signals: {extrinsic: {gamma, strength}}
//!     max_steps, time_horizon, summary_freq, checkpoint_interval, keep_checkpoints
//! ```
//!
//! Keys ML-Agents has that change nothing here (`threaded`, `env_settings`, …) and keys
//! nobody has are named in warnings; a value of the wrong type or out of range is an error
//! naming the key and what was expected.

use serde::Deserialize;
use serde_yaml_ng::{Mapping, Value};

use crate::model::{ModelKind, NormScope};
use crate::ppo::{
    is_frame_share, LrSchedule, PpoConfig, FRAME_SHARE_EXPECTED, MAX_CUTOUT, MAX_GAIN_JITTER,
    MAX_IMPULSE_NOISE, MAX_PIXEL_NOISE, MAX_RANDOM_SHIFT, MIN_CUTOUT,
};

/// Why a config was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Not YAML.
    #[error("not YAML: {0}")]
    Yaml(#[from] serde_yaml_ng::Error),
    /// A key holds a value it cannot take.
    #[error("{key}: {why}")]
    Value {
        /// Dotted path of the key.
        key: String,
        /// What it holds and what it may hold.
        why: String,
    },
    /// The file has no behavior, or one this trainer cannot run.
    #[error("{0}")]
    Shape(String),
}

/// What a config sets; `None` where it is silent.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrainerSettings {
    /// The behavior's name.
    pub behavior: String,
    /// The network (from `forage_model`, or `vis_encode_type` and `normalize`).
    pub model: Option<ModelKind>,
    /// Whose statistics standardise frames (`forage_obs_norm`, forage's own key).
    pub obs_norm: Option<NormScope>,
    /// Feature width.
    pub hidden_units: Option<usize>,
    /// Samples per gradient step.
    pub batch_size: Option<usize>,
    /// Samples per update.
    pub buffer_size: Option<usize>,
    /// Initial learning rate.
    pub learning_rate: Option<f64>,
    /// Its schedule.
    pub lr_schedule: Option<LrSchedule>,
    /// Entropy bonus coefficient.
    pub beta: Option<f64>,
    /// PPO clip range.
    pub epsilon: Option<f64>,
    /// GAE λ.
    pub lambd: Option<f64>,
    /// Passes over the buffer per update.
    pub num_epoch: Option<usize>,
    /// Discount.
    pub gamma: Option<f64>,
    /// Extrinsic reward scale.
    pub reward_scale: Option<f64>,
    /// Largest σ of the training frames' pixel noise, grey levels (0: none).
    pub pixel_noise: Option<f64>,
    /// Share of the training frames that get the pixel noise, in (0, 1].
    pub pixel_noise_share: Option<f64>,
    /// Largest random shift of the training frames, pixels (0: none).
    pub random_shift: Option<u32>,
    /// Largest share of a training frame's pixels set to black or white (0: none).
    pub impulse_noise: Option<f64>,
    /// Share of the training frames that get the impulse noise, in (0, 1].
    pub impulse_noise_share: Option<f64>,
    /// Largest share of the grey range a training frame's gain jitter takes (0: none).
    pub gain_jitter: Option<f64>,
    /// Share of the training frames that get the gain jitter, in (0, 1].
    pub gain_jitter_share: Option<f64>,
    /// Longest side of a training frame's cutout rectangle, pixels (0: none).
    pub cutout: Option<u32>,
    /// Share of the training frames that get a cutout, in (0, 1].
    pub cutout_share: Option<f64>,
    /// Parts a minibatch's gradient is computed in side by side (1: the whole on one graph).
    pub minibatch_shards: Option<usize>,
    /// Decisions to train for.
    pub max_steps: Option<u64>,
    /// Steps per trajectory segment.
    pub time_horizon: Option<usize>,
    /// Decisions between checkpoints.
    pub checkpoint_interval: Option<u64>,
    /// Checkpoints kept.
    pub keep_checkpoints: Option<usize>,
    /// Keys named for the user: unknown, ignored, or read differently than in ML-Agents.
    pub warnings: Vec<String>,
}

impl TrainerSettings {
    /// `ppo` with the settings that have no `forage-train` flag of their own: the
    /// learning-rate schedule, β, ε, λ, γ, the reward scale, the time horizon, the
    /// augmentations (pixel noise, random shift, impulse noise, gain jitter, cutout) and the minibatch's shards.
    pub fn apply_unflagged(&self, mut ppo: PpoConfig) -> PpoConfig {
        if let Some(v) = self.lr_schedule {
            ppo.lr_schedule = v;
        }
        ppo.beta = self.beta.unwrap_or(ppo.beta);
        ppo.epsilon = self.epsilon.unwrap_or(ppo.epsilon);
        ppo.lambd = self.lambd.unwrap_or(ppo.lambd);
        ppo.gamma = self.gamma.unwrap_or(ppo.gamma);
        ppo.reward_scale = self.reward_scale.unwrap_or(ppo.reward_scale);
        ppo.time_horizon = self.time_horizon.unwrap_or(ppo.time_horizon);
        if let Some(sigma) = self.pixel_noise {
            ppo.pixel_noise = (sigma > 0.0).then_some(sigma);
        }
        if let Some(share) = self.pixel_noise_share {
            ppo.pixel_noise_share = (share < 1.0).then_some(share);
        }
        if let Some(shift) = self.random_shift {
            ppo.random_shift = (shift > 0).then_some(shift);
        }
        if let Some(share) = self.impulse_noise {
            ppo.impulse_noise = (share > 0.0).then_some(share);
        }
        if let Some(share) = self.impulse_noise_share {
            ppo.impulse_noise_share = (share < 1.0).then_some(share);
        }
        if let Some(loss) = self.gain_jitter {
            ppo.gain_jitter = (loss > 0.0).then_some(loss);
        }
        if let Some(share) = self.gain_jitter_share {
            ppo.gain_jitter_share = (share < 1.0).then_some(share);
        }
        if let Some(side) = self.cutout {
            ppo.cutout = (side > 0).then_some(side);
        }
        if let Some(share) = self.cutout_share {
            ppo.cutout_share = (share < 1.0).then_some(share);
        }
        if let Some(shards) = self.minibatch_shards {
            ppo.minibatch_shards = PpoConfig::shards_setting(shards);
        }
        ppo
    }

    /// `ppo` with every PPO setting the config gives ([`Self::apply_unflagged`], and the
    /// buffer, batch, epochs, learning rate and run length).
    pub fn apply(&self, ppo: PpoConfig) -> PpoConfig {
        let mut ppo = self.apply_unflagged(ppo);
        ppo.buffer_size = self.buffer_size.unwrap_or(ppo.buffer_size);
        ppo.batch_size = self.batch_size.unwrap_or(ppo.batch_size);
        ppo.num_epoch = self.num_epoch.unwrap_or(ppo.num_epoch);
        ppo.learning_rate = self.learning_rate.unwrap_or(ppo.learning_rate);
        ppo.max_steps = self.max_steps.unwrap_or(ppo.max_steps);
        ppo
    }
}

/// Keys of a behavior that ML-Agents knows and that do nothing here.
const IGNORED: &[&str] = &[
    "threaded",
    "init_path",
    "even_checkpoints",
    "self_play",
    "behavioral_cloning",
    "checkpoint_settings",
];

/// Top-level keys of ML-Agents' schema besides `behaviors`: forage sets these things up itself.
const TOP_LEVEL: &[&str] = &[
    "env_settings",
    "engine_settings",
    "environment_parameters",
    "torch_settings",
    "checkpoint_settings",
    "default_settings",
];

// The schema, as serde reads it. Keys not named here reach `serde_ignored` and become
// warnings; each value type below checks its value and says what it expected.

#[derive(Deserialize)]
struct ConfigFile {
    behaviors: Option<Mapping>,
}

#[derive(Default, Deserialize)]
#[serde(default)]
struct Behavior {
    trainer_type: Option<Ppo>,
    hyperparameters: Hyperparameters,
    network_settings: NetworkSettings,
    reward_signals: RewardSignals,
    max_steps: Option<Steps>,
    time_horizon: Option<Count>,
    summary_freq: Option<Steps>,
    checkpoint_interval: Option<Steps>,
    keep_checkpoints: Option<Keep>,
}

#[derive(Default, Deserialize)]
#[serde(default)]
struct Hyperparameters {
    batch_size: Option<Count>,
    buffer_size: Option<Count>,
    learning_rate: Option<Unit>,
    learning_rate_schedule: Option<Schedule>,
    beta: Option<Unit>,
    epsilon: Option<Unit>,
    lambd: Option<Unit>,
    num_epoch: Option<Count>,
    forage_pixel_noise: Option<GreyLevels>,
    forage_pixel_noise_share: Option<Share>,
    forage_random_shift: Option<ShiftPixels>,
    forage_impulse_noise: Option<PixelShare>,
    forage_impulse_noise_share: Option<Share>,
    forage_gain_jitter: Option<RangeShare>,
    forage_gain_jitter_share: Option<Share>,
    forage_cutout: Option<CutoutPixels>,
    forage_cutout_share: Option<Share>,
    forage_minibatch_shards: Option<Count>,
    beta_schedule: Option<Value>,
    epsilon_schedule: Option<Value>,
}

#[derive(Default, Deserialize)]
#[serde(default)]
struct NetworkSettings {
    normalize: Option<bool>,
    hidden_units: Option<Count>,
    num_layers: Option<Count>,
    vis_encode_type: Option<Encoder>,
    forage_model: Option<ForageModel>,
    forage_obs_norm: Option<NormScope>,
    memory: Option<Value>,
    goal_conditioning_type: Option<Value>,
    deterministic: Option<Value>,
}

#[derive(Default, Deserialize)]
#[serde(default)]
struct RewardSignals {
    extrinsic: Extrinsic,
}

#[derive(Default, Deserialize)]
#[serde(default)]
struct Extrinsic {
    gamma: Option<Unit>,
    strength: Option<Strength>,
    network_settings: Option<Value>,
}

/// A value refused: shows it and what was expected.
#[derive(Debug)]
struct Invalid(String);

impl std::fmt::Display for Invalid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

fn invalid(value: &Value, expected: &str) -> Invalid {
    Invalid(format!("{} is invalid: expected {expected}", show(value)))
}

fn show(value: &Value) -> String {
    serde_yaml_ng::to_string(value)
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| format!("{value:?}"))
}

/// A whole number of at least 1.
#[derive(Deserialize)]
#[serde(try_from = "Value")]
struct Count(usize);
impl TryFrom<Value> for Count {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        match v.as_u64() {
            Some(n) if n > 0 => Ok(Count(n as usize)),
            _ => Err(invalid(&v, "a whole number of at least 1")),
        }
    }
}

/// A count of decisions: ML-Agents configs write large ones as floats too (`1.75e6`).
#[derive(Deserialize)]
#[serde(try_from = "Value")]
struct Steps(u64);
impl TryFrom<Value> for Steps {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        let whole = v.as_u64().or_else(|| {
            v.as_f64()
                .filter(|f| f.fract() == 0.0 && *f >= 1.0 && *f < 1e18)
                .map(|f| f as u64)
        });
        match whole {
            Some(n) if n > 0 => Ok(Steps(n)),
            _ => Err(invalid(&v, "a whole number of at least 1")),
        }
    }
}

/// Checkpoints kept: a whole number, 0 for all.
#[derive(Deserialize)]
#[serde(try_from = "Value")]
struct Keep(usize);
impl TryFrom<Value> for Keep {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        v.as_u64()
            .map(|n| Keep(n as usize))
            .ok_or_else(|| invalid(&v, "a whole number (0: keep all)"))
    }
}

/// A number in [lo, hi].
fn number_in(v: &Value, lo: f64, hi: f64) -> Result<f64, Invalid> {
    match v.as_f64() {
        Some(x) if x.is_finite() && (lo..=hi).contains(&x) => Ok(x),
        _ => Err(invalid(v, &format!("a number in [{lo}, {hi}]"))),
    }
}

/// A number in [0, 1] (rates, coefficients, γ, λ).
#[derive(Deserialize)]
#[serde(try_from = "Value")]
struct Unit(f64);
impl TryFrom<Value> for Unit {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        number_in(&v, 0.0, 1.0).map(Unit)
    }
}

/// A pixel noise σ in grey levels, in [0, MAX_PIXEL_NOISE] (0: none).
#[derive(Deserialize)]
#[serde(try_from = "Value")]
struct GreyLevels(f64);
impl TryFrom<Value> for GreyLevels {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        number_in(&v, 0.0, MAX_PIXEL_NOISE).map(GreyLevels)
    }
}

/// A share of the frames, above 0 and at most 1.
#[derive(Deserialize)]
#[serde(try_from = "Value")]
struct Share(f64);
impl TryFrom<Value> for Share {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        match v.as_f64() {
            Some(x) if is_frame_share(x) => Ok(Share(x)),
            _ => Err(invalid(&v, FRAME_SHARE_EXPECTED)),
        }
    }
}

/// A share of a frame's pixels, in [0, MAX_IMPULSE_NOISE] (0: none).
#[derive(Deserialize)]
#[serde(try_from = "Value")]
struct PixelShare(f64);
impl TryFrom<Value> for PixelShare {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        number_in(&v, 0.0, MAX_IMPULSE_NOISE).map(PixelShare)
    }
}

/// A share of the grey range, in [0, MAX_GAIN_JITTER] (0: none).
#[derive(Deserialize)]
#[serde(try_from = "Value")]
struct RangeShare(f64);
impl TryFrom<Value> for RangeShare {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        number_in(&v, 0.0, MAX_GAIN_JITTER).map(RangeShare)
    }
}

/// A random shift in whole pixels, in [0, MAX_RANDOM_SHIFT] (0: none).
#[derive(Deserialize)]
#[serde(try_from = "Value")]
struct ShiftPixels(u32);
impl TryFrom<Value> for ShiftPixels {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        match v.as_u64() {
            Some(n) if n <= MAX_RANDOM_SHIFT as u64 => Ok(ShiftPixels(n as u32)),
            _ => Err(invalid(
                &v,
                &format!("a whole number of pixels in [0, {MAX_RANDOM_SHIFT}]"),
            )),
        }
    }
}

/// A cutout's longest side in whole pixels: 0 (none) or in [MIN_CUTOUT, MAX_CUTOUT].
#[derive(Deserialize)]
#[serde(try_from = "Value")]
struct CutoutPixels(u32);
impl TryFrom<Value> for CutoutPixels {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        match v.as_u64() {
            Some(n) if n == 0 || (MIN_CUTOUT as u64..=MAX_CUTOUT as u64).contains(&n) => {
                Ok(CutoutPixels(n as u32))
            }
            _ => Err(invalid(
                &v,
                &format!("0 or a whole number of pixels in [{MIN_CUTOUT}, {MAX_CUTOUT}]"),
            )),
        }
    }
}

/// A reward scale in [0, 10⁶].
#[derive(Deserialize)]
#[serde(try_from = "Value")]
struct Strength(f64);
impl TryFrom<Value> for Strength {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        number_in(&v, 0.0, 1e6).map(Strength)
    }
}

/// `trainer_type: ppo`, the only trainer forage has.
#[derive(Deserialize)]
#[serde(try_from = "Value")]
struct Ppo;
impl TryFrom<Value> for Ppo {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        match v.as_str() {
            Some("ppo") => Ok(Ppo),
            _ => Err(invalid(&v, "ppo (the only trainer forage has)")),
        }
    }
}

#[derive(Deserialize)]
#[serde(try_from = "Value")]
struct Schedule(LrSchedule);
impl TryFrom<Value> for Schedule {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        match v.as_str() {
            Some("linear") => Ok(Schedule(LrSchedule::Linear)),
            Some("constant") => Ok(Schedule(LrSchedule::Constant)),
            _ => Err(invalid(&v, "linear or constant")),
        }
    }
}

/// ML-Agents' `vis_encode_type`, of those forage builds.
#[derive(Clone, Copy, Deserialize, PartialEq)]
#[serde(try_from = "Value")]
enum Encoder {
    Simple,
    NatureCnn,
    Resnet,
}
impl TryFrom<Value> for Encoder {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        match v.as_str() {
            Some("simple") => Ok(Encoder::Simple),
            Some("nature_cnn") => Ok(Encoder::NatureCnn),
            Some("resnet") => Ok(Encoder::Resnet),
            _ => Err(invalid(&v, "simple, nature_cnn or resnet")),
        }
    }
}

/// `forage_model` (ours): any forage model by name.
#[derive(Deserialize)]
#[serde(try_from = "Value")]
struct ForageModel(ModelKind);
impl TryFrom<Value> for ForageModel {
    type Error = Invalid;
    fn try_from(v: Value) -> Result<Self, Invalid> {
        let name = v.as_str().unwrap_or_default();
        ModelKind::ALL
            .into_iter()
            .find(|m| m.name() == name)
            .map(ForageModel)
            .ok_or_else(|| {
                invalid(
                    &v,
                    "simple, simple-norm, simple-glu, simple-glu-norm, resnet-glu or nature",
                )
            })
    }
}

/// Reads `value` as a `T`: the dotted path of a refused value (under `at`) in the error,
/// every key the schema does not name in `ignored`.
fn read<T: serde::de::DeserializeOwned>(
    at: &str,
    value: Value,
    ignored: &mut Vec<String>,
) -> Result<T, ConfigError> {
    let mut track = serde_path_to_error::Track::new();
    let tracked = serde_path_to_error::Deserializer::new(value, &mut track);
    serde_ignored::deserialize(tracked, |path| ignored.push(path.to_string())).map_err(
        |e: serde_yaml_ng::Error| {
            let path = track.path().to_string();
            ConfigError::Value {
                key: if path == "." || path.is_empty() {
                    at.to_string()
                } else {
                    format!("{at}.{path}")
                },
                why: e.to_string(),
            }
        },
    )
}

/// Reads an ML-Agents trainer config.
pub fn parse(text: &str) -> Result<TrainerSettings, ConfigError> {
    let root: Value = serde_yaml_ng::from_str(text)?;
    let mut warnings = Vec::new();
    let mut top_ignored = Vec::new();
    let file: ConfigFile = read("(top level)", root, &mut top_ignored)?;
    for key in top_ignored {
        warnings.push(if TOP_LEVEL.contains(&key.as_str()) {
            format!("{key}: ignored (forage sets up its own arenas and engine)")
        } else {
            format!("(top level).{key}: unknown key, ignored")
        });
    }
    let Some(behaviors) = file.behaviors else {
        return Err(ConfigError::Shape(
            "no `behaviors:` mapping: expected behaviors: {NAME: {trainer_type: ppo, ...}}".into(),
        ));
    };
    let mut names = behaviors.into_iter();
    let Some((name, behavior)) = names.next() else {
        return Err(ConfigError::Shape("`behaviors:` is empty".into()));
    };
    let mut out = TrainerSettings {
        behavior: name.as_str().map_or_else(|| show(&name), str::to_string),
        ..TrainerSettings::default()
    };
    for (other, _) in names {
        warnings.push(format!(
            "behaviors.{}: a second behavior, ignored (the arenas have one agent kind; {} is used)",
            show(&other),
            out.behavior
        ));
    }
    let b = format!("behaviors.{}", out.behavior);
    let mut ignored = Vec::new();
    let behavior: Behavior = read(&b, behavior, &mut ignored)?;
    for path in ignored {
        let last = path.rsplit('.').next().unwrap_or(&path);
        warnings.push(if IGNORED.contains(&last) && !path.contains('.') {
            format!("{b}.{path}: ignored (it changes nothing in forage)")
        } else {
            format!("{b}.{path}: unknown key, ignored")
        });
    }

    let h = behavior.hyperparameters;
    out.batch_size = h.batch_size.map(|c| c.0);
    out.buffer_size = h.buffer_size.map(|c| c.0);
    out.learning_rate = h.learning_rate.map(|u| u.0);
    out.lr_schedule = h.learning_rate_schedule.map(|s| s.0);
    out.beta = h.beta.map(|u| u.0);
    out.epsilon = h.epsilon.map(|u| u.0);
    out.lambd = h.lambd.map(|u| u.0);
    out.num_epoch = h.num_epoch.map(|c| c.0);
    out.pixel_noise = h.forage_pixel_noise.map(|g| g.0);
    out.pixel_noise_share = h.forage_pixel_noise_share.map(|s| s.0);
    out.random_shift = h.forage_random_shift.map(|p| p.0);
    out.impulse_noise = h.forage_impulse_noise.map(|s| s.0);
    out.impulse_noise_share = h.forage_impulse_noise_share.map(|s| s.0);
    out.gain_jitter = h.forage_gain_jitter.map(|s| s.0);
    out.gain_jitter_share = h.forage_gain_jitter_share.map(|s| s.0);
    out.cutout = h.forage_cutout.map(|p| p.0);
    out.cutout_share = h.forage_cutout_share.map(|s| s.0);
    out.minibatch_shards = h.forage_minibatch_shards.map(|c| c.0);
    for (key, set) in [
        ("beta_schedule", h.beta_schedule.is_some()),
        ("epsilon_schedule", h.epsilon_schedule.is_some()),
    ] {
        if set {
            warnings.push(format!(
                "{b}.hyperparameters.{key}: forage keeps beta and epsilon constant; ignored"
            ));
        }
    }
    let r = behavior.reward_signals.extrinsic;
    out.gamma = r.gamma.map(|u| u.0);
    out.reward_scale = r.strength.map(|s| s.0);
    if r.network_settings.is_some() {
        warnings.push(format!(
            "{b}.reward_signals.extrinsic.network_settings: ignored"
        ));
    }
    out.max_steps = behavior.max_steps.map(|s| s.0);
    out.time_horizon = behavior.time_horizon.map(|c| c.0);
    out.checkpoint_interval = behavior.checkpoint_interval.map(|s| s.0);
    out.keep_checkpoints = behavior.keep_checkpoints.map(|k| k.0);
    if behavior.summary_freq.is_some() {
        warnings.push(format!(
            "{b}.summary_freq: forage writes progress.csv and TensorBoard every update (every \
             buffer_size decisions)"
        ));
    }

    let n = behavior.network_settings;
    let at = format!("{b}.network_settings");
    out.hidden_units = n.hidden_units.map(|c| c.0);
    if let Some(Count(layers)) = n.num_layers {
        if layers != 1 {
            warnings.push(format!(
                "{at}.num_layers: {layers}: forage's encoders end in one dense layer (the \
                 seed's tables); ignored"
            ));
        }
    }
    if n.memory.is_some() {
        warnings.push(format!(
            "{at}.memory: forage's models have no recurrent memory; ignored"
        ));
    }
    for (key, set) in [
        ("goal_conditioning_type", n.goal_conditioning_type.is_some()),
        ("deterministic", n.deterministic.is_some()),
    ] {
        if set {
            warnings.push(format!("{at}.{key}: ignored"));
        }
    }
    out.obs_norm = n.forage_obs_norm;
    let forage_model = n.forage_model.map(|m| m.0);
    out.model = match (forage_model, n.vis_encode_type) {
        (Some(model), _) => Some(model),
        (None, Some(encoder)) => Some(match (encoder, n.normalize.unwrap_or(false)) {
            (Encoder::Simple, false) => ModelKind::Simple,
            (Encoder::Simple, true) => ModelKind::SimpleNorm,
            (Encoder::NatureCnn, _) => ModelKind::Nature,
            (Encoder::Resnet, _) => {
                warnings.push(format!(
                    "{at}.vis_encode_type: resnet is read as the seed's resnet-glu (ML-Agents' \
                     IMPALA ResNet is not built)"
                ));
                ModelKind::ResnetGlu
            }
        }),
        (None, None) => n.normalize.map(|norm| {
            if norm {
                ModelKind::SimpleNorm
            } else {
                ModelKind::Simple
            }
        }),
    };
    if let (Some(model), Some(norm), true) = (out.model, n.normalize, forage_model.is_some()) {
        if model.normalises() != norm {
            warnings.push(format!(
                "{at}.normalize: {norm}, but forage_model {} {} normalise",
                model.name(),
                if model.normalises() {
                    "does"
                } else {
                    "does not"
                }
            ));
        }
    }
    out.warnings = warnings;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const STARTER_KIT: &str = r#"
behaviors:
  My Behavior:
    trainer_type: ppo
    hyperparameters:
      batch_size: 128
      buffer_size: 4096
      learning_rate: 3.0e-4
      beta: 5.0e-3
      epsilon: 0.2
      lambd: 0.95
      num_epoch: 3
      learning_rate_schedule: linear
    network_settings:
      normalize: false
      hidden_units: 256
      num_layers: 2
      vis_encode_type: nature_cnn
    reward_signals:
      extrinsic:
        gamma: 0.99
        strength: 1.0
      curiosity:
        strength: 0.02
    keep_checkpoints: 5
    checkpoint_interval: 500000
    max_steps: 5.0e6
    time_horizon: 64
    summary_freq: 10000
    threaded: true
    colour: blue
torch_settings:
  device: cpu
"#;

    #[test]
    fn reads_a_starter_kit_config_and_names_what_it_ignores() {
        let s = parse(STARTER_KIT).unwrap();
        assert_eq!(s.behavior, "My Behavior");
        assert_eq!(s.model, Some(ModelKind::Nature));
        assert_eq!(
            (s.batch_size, s.buffer_size, s.num_epoch, s.time_horizon),
            (Some(128), Some(4096), Some(3), Some(64))
        );
        assert_eq!(s.learning_rate, Some(3e-4));
        assert_eq!(s.lr_schedule, Some(LrSchedule::Linear));
        assert_eq!(
            (s.beta, s.epsilon, s.lambd),
            (Some(5e-3), Some(0.2), Some(0.95))
        );
        assert_eq!((s.gamma, s.reward_scale), (Some(0.99), Some(1.0)));
        assert_eq!(s.max_steps, Some(5_000_000));
        assert_eq!(
            (s.checkpoint_interval, s.keep_checkpoints),
            (Some(500_000), Some(5))
        );
        let w = s.warnings.join("\n");
        for needle in [
            "num_layers: 2",
            "summary_freq",
            "threaded: ignored",
            "colour: unknown key",
            "behaviors.My Behavior.reward_signals.curiosity: unknown key",
            "torch_settings: ignored",
        ] {
            assert!(w.contains(needle), "no warning about {needle}:\n{w}");
        }
    }

    #[test]
    fn bad_values_are_errors_that_name_the_key() {
        for (from, to, needle) in [
            (
                "batch_size: 128",
                "batch_size: -4",
                "hyperparameters.batch_size: -4 is invalid",
            ),
            (
                "learning_rate_schedule: linear",
                "learning_rate_schedule: cubic",
                "linear or constant",
            ),
            ("trainer_type: ppo", "trainer_type: sac", "expected ppo"),
            ("gamma: 0.99", "gamma: 1.5", "gamma: 1.5 is invalid"),
            (
                "vis_encode_type: nature_cnn",
                "vis_encode_type: match3",
                "simple, nature_cnn or resnet",
            ),
        ] {
            let text = STARTER_KIT.replace(from, to);
            let err = parse(&text).unwrap_err().to_string();
            assert!(err.contains(needle), "{to}: {err}");
        }
        // The whole message: the key's full path, the value, what was expected.
        let err = parse(&STARTER_KIT.replace("batch_size: 128", "batch_size: -4")).unwrap_err();
        assert_eq!(
            err.to_string(),
            "behaviors.My Behavior.hyperparameters.batch_size: -4 is invalid: expected a whole \
             number of at least 1"
        );
        assert!(matches!(parse("behaviors: {}"), Err(ConfigError::Shape(_))));
        assert!(matches!(parse("[1, 2"), Err(ConfigError::Yaml(_))));
    }

    #[test]
    fn the_shipped_configs_read_cleanly() {
        for (text, model, buffer, lr, epochs, noise_share) in [
            (
                include_str!("../configs/track1-phase1.yaml"),
                ModelKind::SimpleNorm,
                4096,
                9e-5,
                6,
                Some(0.5),
            ),
            (
                include_str!("../configs/track1-phase2.yaml"),
                ModelKind::SimpleGluNorm,
                4096,
                9e-5,
                3,
                Some(0.5),
            ),
            (
                include_str!("../configs/track2.yaml"),
                ModelKind::ResnetGlu,
                1024,
                9e-6,
                3,
                None,
            ),
        ] {
            let s = parse(text).unwrap();
            assert_eq!(s.warnings, Vec::<String>::new(), "{model:?}");
            assert_eq!(
                (s.model, s.buffer_size, s.learning_rate),
                (Some(model), Some(buffer), Some(lr))
            );
            assert_eq!(
                (s.batch_size, s.num_epoch, s.time_horizon),
                (Some(128), Some(epochs), Some(64)),
                "{model:?}"
            );
            assert_eq!(s.pixel_noise_share, noise_share, "{model:?}");
        }
    }

    #[test]
    fn normalize_picks_the_simple_variant_and_forage_model_wins() {
        let norm = STARTER_KIT
            .replace("normalize: false", "normalize: true")
            .replace("nature_cnn", "simple");
        assert_eq!(parse(&norm).unwrap().model, Some(ModelKind::SimpleNorm));
        let ours = norm.replace(
            "      vis_encode_type: simple",
            "      vis_encode_type: simple\n      forage_model: simple-glu-norm",
        );
        assert_eq!(parse(&ours).unwrap().model, Some(ModelKind::SimpleGluNorm));
    }

    /// The starter kit with `key: value` added as the line after `after` (a key of its own
    /// mapping, as `lambd: 0.95`), at that line's indentation.
    fn starter_kit_with(after: &str, key: &str, value: &str) -> String {
        let at = STARTER_KIT
            .find(after)
            .expect("the starter kit has the line");
        let indent = &STARTER_KIT[STARTER_KIT[..at].rfind('\n').unwrap() + 1..at];
        let end = at + after.len();
        format!(
            "{}\n{indent}{key}: {value}{}",
            &STARTER_KIT[..end],
            &STARTER_KIT[end..]
        )
    }

    #[test]
    fn forage_obs_norm_names_the_normalisations_scope() {
        let with = |value: &str| starter_kit_with("normalize: false", "forage_obs_norm", value);
        assert_eq!(parse(STARTER_KIT).unwrap().obs_norm, None);
        assert_eq!(
            parse(&with("frame")).unwrap().obs_norm,
            Some(NormScope::Frame)
        );
        assert_eq!(
            parse(&with("running")).unwrap().obs_norm,
            Some(NormScope::Running)
        );
        let err = parse(&with("pixel")).unwrap_err().to_string();
        assert!(err.contains("pixel") && err.contains("frame"), "{err}");
    }

    /// One of forage's own hyperparameter keys: a value it takes (and what that sets), the
    /// value that leaves the setting off, values it refuses and the words the refusal names.
    struct KeyCase {
        key: &'static str,
        takes: (&'static str, f64),
        off: &'static str,
        refuses: &'static [&'static str],
        expected: &'static str,
        /// A config with the setting already on, so `off` must clear it.
        on: fn() -> PpoConfig,
        read: fn(&PpoConfig) -> Option<f64>,
    }

    const KEYS: &[KeyCase] = &[
        KeyCase {
            key: "forage_pixel_noise",
            takes: ("8", 8.0),
            off: "0",
            refuses: &["70", "-1"],
            expected: "[0, 64]",
            on: || PpoConfig::new().with_pixel_noise(Some(3.0)),
            read: |c| c.pixel_noise,
        },
        KeyCase {
            key: "forage_pixel_noise_share",
            takes: ("0.5", 0.5),
            off: "1",
            refuses: &["0", "1.5", "-0.2", "half"],
            expected: "above 0 and at most 1",
            on: || PpoConfig::new().with_pixel_noise_share(Some(0.9)),
            read: |c| c.pixel_noise_share,
        },
        KeyCase {
            key: "forage_random_shift",
            takes: ("4", 4.0),
            off: "0",
            refuses: &["17", "2.5", "-1"],
            expected: "[0, 16]",
            on: || PpoConfig::new().with_random_shift(Some(2)),
            read: |c| c.random_shift.map(f64::from),
        },
        KeyCase {
            key: "forage_impulse_noise",
            takes: ("0.1", 0.1),
            off: "0",
            refuses: &["0.7"],
            expected: "[0, 0.5]",
            on: || PpoConfig::new().with_impulse_noise(Some(0.3)),
            read: |c| c.impulse_noise,
        },
        KeyCase {
            key: "forage_impulse_noise_share",
            takes: ("0.5", 0.5),
            off: "1",
            refuses: &["0", "1.5"],
            expected: "above 0 and at most 1",
            on: || PpoConfig::new().with_impulse_noise_share(Some(0.9)),
            read: |c| c.impulse_noise_share,
        },
        KeyCase {
            key: "forage_gain_jitter",
            takes: ("0.5", 0.5),
            off: "0",
            refuses: &["0.95", "-0.1"],
            expected: "[0, 0.9]",
            on: || PpoConfig::new().with_gain_jitter(Some(0.3)),
            read: |c| c.gain_jitter,
        },
        KeyCase {
            key: "forage_gain_jitter_share",
            takes: ("0.5", 0.5),
            off: "1",
            refuses: &["0", "1.5"],
            expected: "above 0 and at most 1",
            on: || PpoConfig::new().with_gain_jitter_share(Some(0.9)),
            read: |c| c.gain_jitter_share,
        },
        KeyCase {
            key: "forage_cutout",
            takes: ("30", 30.0),
            off: "0",
            refuses: &["11", "44", "2.5", "-1"],
            expected: "[12, 43]",
            on: || PpoConfig::new().with_cutout(Some(20)),
            read: |c| c.cutout.map(f64::from),
        },
        KeyCase {
            key: "forage_cutout_share",
            takes: ("0.5", 0.5),
            off: "1",
            refuses: &["0", "1.5"],
            expected: "above 0 and at most 1",
            on: || PpoConfig::new().with_cutout_share(Some(0.9)),
            read: |c| c.cutout_share,
        },
        KeyCase {
            key: "forage_minibatch_shards",
            takes: ("2", 2.0),
            off: "1",
            refuses: &["0", "1.5"],
            expected: "at least 1",
            on: || PpoConfig::new().with_minibatch_shards(Some(4)),
            read: |c| c.minibatch_shards.map(|n| n as f64),
        },
    ];

    #[test]
    fn each_forage_key_sets_its_setting_its_off_value_clears_it_and_bad_values_name_the_range() {
        for case in KEYS {
            let with = |value: &str| starter_kit_with("lambd: 0.95", case.key, value);
            let set = |value: &str| {
                let settings = parse(&with(value)).unwrap();
                let about_it = settings.warnings.iter().any(|w| w.contains(case.key));
                assert!(!about_it, "{}: {:?}", case.key, settings.warnings);
                (case.read)(&settings.apply_unflagged((case.on)()))
            };
            let (value, setting) = case.takes;
            assert_eq!(set(value), Some(setting), "{} = {value}", case.key);
            assert_eq!(set(case.off), None, "{} = {}", case.key, case.off);
            let without = parse(STARTER_KIT)
                .unwrap()
                .apply_unflagged(PpoConfig::new());
            assert_eq!((case.read)(&without), None, "{} unset", case.key);
            for bad in case.refuses {
                let err = parse(&with(bad)).unwrap_err().to_string();
                assert!(
                    err.contains(case.key) && err.contains(bad) && err.contains(case.expected),
                    "{} = {bad}: {err}",
                    case.key
                );
            }
        }
    }
}
