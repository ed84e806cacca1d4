//! ML-Agents trainer configs (`forage-train --config FILE.yaml`): the keys of the schema that
//! matter for this task, so that a competitor's starter-kit config runs as it is.
//!
//! ```yaml
//! behaviors:
//!   Mouse:                                  # one behavior; its name is not used
//!     trainer_type: ppo
//!     hyperparameters: {batch_size, buffer_size, learning_rate, learning_rate_schedule,
//!                       beta, epsilon, lambd, num_epoch}
//!     network_settings: {normalize, hidden_units, num_layers, vis_encode_type,
//!                        forage_model}      # forage_model: ours, picks any forage model
//!     reward_signals: {extrinsic: {gamma, strength}}
//!     max_steps, time_horizon, summary_freq, checkpoint_interval, keep_checkpoints
//! ```
//!
//! Keys ML-Agents has that change nothing here (`threaded`, `env_settings`, …) and keys
//! nobody has are named in warnings; a value of the wrong type or out of range is an error
//! naming the key and what was expected.

use serde_yaml_ng::Value;

use crate::model::ModelKind;
use crate::ppo::LrSchedule;

/// Why a config was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Not YAML.
    #[error("not YAML: {0}")]
    Yaml(#[from] serde_yaml_ng::Error),
    /// A key holds a value it cannot take.
    #[error("{key}: {value} is invalid: expected {expected}")]
    Value {
        /// Dotted path of the key.
        key: String,
        /// What it holds.
        value: String,
        /// What it may hold.
        expected: String,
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

/// Keys of a behavior that ML-Agents knows and that do nothing here.
const IGNORED: &[&str] = &[
    "threaded",
    "init_path",
    "even_checkpoints",
    "self_play",
    "behavioral_cloning",
    "checkpoint_settings",
];

struct Reader<'a> {
    warnings: &'a mut Vec<String>,
}

impl Reader<'_> {
    /// The entries of mapping `value` at `path`, warning about each key not in `known`.
    fn mapping<'v>(
        &mut self,
        path: &str,
        value: &'v Value,
        known: &[&str],
    ) -> Result<Vec<(String, &'v Value)>, ConfigError> {
        let Value::Mapping(map) = value else {
            return Err(invalid(path, value, "a mapping"));
        };
        let mut entries = Vec::new();
        for (k, v) in map {
            let key = k.as_str().map(str::to_string).unwrap_or_else(|| show(k));
            if known.contains(&key.as_str()) {
                entries.push((key, v));
            } else if IGNORED.contains(&key.as_str()) {
                self.warnings.push(format!(
                    "{path}.{key}: ignored (it changes nothing in forage)"
                ));
            } else {
                self.warnings
                    .push(format!("{path}.{key}: unknown key, ignored"));
            }
        }
        Ok(entries)
    }
}

fn show(value: &Value) -> String {
    serde_yaml_ng::to_string(value)
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| format!("{value:?}"))
}

fn invalid(key: &str, value: &Value, expected: &str) -> ConfigError {
    ConfigError::Value {
        key: key.to_string(),
        value: show(value),
        expected: expected.to_string(),
    }
}

fn count(key: &str, value: &Value) -> Result<usize, ConfigError> {
    match value.as_u64() {
        Some(n) if n > 0 => Ok(n as usize),
        _ => Err(invalid(key, value, "a whole number of at least 1")),
    }
}

fn steps(key: &str, value: &Value) -> Result<u64, ConfigError> {
    // ML-Agents configs write large counts as floats too (`max_steps: 1.75e6`).
    match value.as_u64().or_else(|| {
        value
            .as_f64()
            .filter(|f| f.fract() == 0.0 && *f >= 1.0 && *f < 1e18)
            .map(|f| f as u64)
    }) {
        Some(n) if n > 0 => Ok(n),
        _ => Err(invalid(key, value, "a whole number of at least 1")),
    }
}

fn number(
    key: &str,
    value: &Value,
    range: std::ops::RangeInclusive<f64>,
) -> Result<f64, ConfigError> {
    match value.as_f64() {
        Some(x) if x.is_finite() && range.contains(&x) => Ok(x),
        _ => Err(invalid(
            key,
            value,
            &format!("a number in [{}, {}]", range.start(), range.end()),
        )),
    }
}

/// Reads an ML-Agents trainer config.
pub fn parse(text: &str) -> Result<TrainerSettings, ConfigError> {
    let root: Value = serde_yaml_ng::from_str(text)?;
    let mut out = TrainerSettings::default();
    let mut warnings = Vec::new();
    let mut r = Reader {
        warnings: &mut warnings,
    };
    let top = r.mapping(
        "(top level)",
        &root,
        &[
            "behaviors",
            "env_settings",
            "engine_settings",
            "environment_parameters",
            "torch_settings",
            "checkpoint_settings",
            "default_settings",
        ],
    )?;
    let mut behaviors = None;
    for (key, value) in top {
        match key.as_str() {
            "behaviors" => behaviors = Some(value),
            other => r.warnings.push(format!(
                "{other}: ignored (forage sets up its own arenas and engine)"
            )),
        }
    }
    let Some(Value::Mapping(behaviors)) = behaviors else {
        return Err(ConfigError::Shape(
            "no `behaviors:` mapping: expected behaviors: {NAME: {trainer_type: ppo, ...}}".into(),
        ));
    };
    let mut names = behaviors.iter();
    let Some((name, behavior)) = names.next() else {
        return Err(ConfigError::Shape("`behaviors:` is empty".into()));
    };
    out.behavior = name.as_str().map_or_else(|| show(name), str::to_string);
    for (other, _) in names {
        r.warnings.push(format!(
            "behaviors.{}: a second behavior, ignored (the arenas have one agent kind; {} is used)",
            show(other),
            out.behavior
        ));
    }
    let b = format!("behaviors.{}", out.behavior);
    let entries = r.mapping(
        &b,
        behavior,
        &[
            "trainer_type",
            "hyperparameters",
            "network_settings",
            "reward_signals",
            "max_steps",
            "time_horizon",
            "summary_freq",
            "checkpoint_interval",
            "keep_checkpoints",
        ],
    )?;
    let (mut normalize, mut encode) = (None, None);
    let mut forage_model = None;
    for (key, value) in entries {
        let at = format!("{b}.{key}");
        match key.as_str() {
            "trainer_type" => {
                if value.as_str() != Some("ppo") {
                    return Err(invalid(&at, value, "ppo (the only trainer forage has)"));
                }
            }
            "max_steps" => out.max_steps = Some(steps(&at, value)?),
            "time_horizon" => out.time_horizon = Some(count(&at, value)?),
            "checkpoint_interval" => out.checkpoint_interval = Some(steps(&at, value)?),
            "keep_checkpoints" => {
                out.keep_checkpoints = Some(
                    value
                        .as_u64()
                        .ok_or_else(|| invalid(&at, value, "a whole number (0: keep all)"))?
                        as usize,
                )
            }
            "summary_freq" => {
                steps(&at, value)?;
                r.warnings.push(format!(
                    "{at}: forage writes progress.csv and TensorBoard every update (every \
                     buffer_size decisions)"
                ));
            }
            "hyperparameters" => {
                let known = [
                    "batch_size",
                    "buffer_size",
                    "learning_rate",
                    "learning_rate_schedule",
                    "beta",
                    "epsilon",
                    "lambd",
                    "num_epoch",
                    "beta_schedule",
                    "epsilon_schedule",
                ];
                for (k, v) in r.mapping(&at, value, &known)? {
                    let at = format!("{at}.{k}");
                    match k.as_str() {
                        "batch_size" => out.batch_size = Some(count(&at, v)?),
                        "buffer_size" => out.buffer_size = Some(count(&at, v)?),
                        "learning_rate" => out.learning_rate = Some(number(&at, v, 0.0..=1.0)?),
                        "learning_rate_schedule" => {
                            out.lr_schedule = Some(match v.as_str() {
                                Some("linear") => LrSchedule::Linear,
                                Some("constant") => LrSchedule::Constant,
                                _ => return Err(invalid(&at, v, "linear or constant")),
                            })
                        }
                        "beta" => out.beta = Some(number(&at, v, 0.0..=1.0)?),
                        "epsilon" => out.epsilon = Some(number(&at, v, 0.0..=1.0)?),
                        "lambd" => out.lambd = Some(number(&at, v, 0.0..=1.0)?),
                        "num_epoch" => out.num_epoch = Some(count(&at, v)?),
                        _ => r.warnings.push(format!(
                            "{at}: forage keeps beta and epsilon constant; ignored"
                        )),
                    }
                }
            }
            "network_settings" => {
                let known = [
                    "normalize",
                    "hidden_units",
                    "num_layers",
                    "vis_encode_type",
                    "forage_model",
                    "memory",
                    "goal_conditioning_type",
                    "deterministic",
                ];
                for (k, v) in r.mapping(&at, value, &known)? {
                    let at = format!("{at}.{k}");
                    match k.as_str() {
                        "normalize" => {
                            normalize = Some(
                                v.as_bool()
                                    .ok_or_else(|| invalid(&at, v, "true or false"))?,
                            )
                        }
                        "hidden_units" => out.hidden_units = Some(count(&at, v)?),
                        "num_layers" => {
                            if count(&at, v)? != 1 {
                                r.warnings.push(format!(
                                    "{at}: {}: forage's encoders end in one dense layer \
                                     (the seed's tables); ignored",
                                    show(v)
                                ));
                            }
                        }
                        "vis_encode_type" => encode = Some((at, v)),
                        "forage_model" => {
                            let name = v.as_str().unwrap_or_default();
                            forage_model = Some(
                                ModelKind::ALL
                                    .into_iter()
                                    .find(|m| m.name() == name)
                                    .ok_or_else(|| {
                                        invalid(
                                            &at,
                                            v,
                                            "simple, simple-norm, simple-glu, simple-glu-norm, \
                                             resnet-glu or nature",
                                        )
                                    })?,
                            )
                        }
                        "memory" => {
                            if !v.is_null() {
                                r.warnings.push(format!(
                                    "{at}: forage's models have no recurrent memory; ignored"
                                ))
                            }
                        }
                        _ => r.warnings.push(format!("{at}: ignored")),
                    }
                }
            }
            "reward_signals" => {
                for (k, v) in r.mapping(&at, value, &["extrinsic"])? {
                    let at = format!("{at}.{k}");
                    for (k, v) in r.mapping(&at, v, &["gamma", "strength", "network_settings"])? {
                        let at = format!("{at}.{k}");
                        match k.as_str() {
                            "gamma" => out.gamma = Some(number(&at, v, 0.0..=1.0)?),
                            "strength" => out.reward_scale = Some(number(&at, v, 0.0..=1e6)?),
                            _ => r.warnings.push(format!("{at}: ignored")),
                        }
                    }
                }
            }
            _ => unreachable!("only known keys are returned"),
        }
    }
    out.model = match (forage_model, encode) {
        (Some(model), _) => Some(model),
        (None, Some((at, v))) => {
            let norm = normalize.unwrap_or(false);
            Some(match (v.as_str(), norm) {
                (Some("simple"), false) => ModelKind::Simple,
                (Some("simple"), true) => ModelKind::SimpleNorm,
                (Some("nature_cnn"), _) => ModelKind::Nature,
                (Some("resnet"), _) => {
                    r.warnings.push(format!(
                        "{at}: resnet is read as the seed's resnet-glu (ML-Agents' IMPALA \
                         ResNet is not built)"
                    ));
                    ModelKind::ResnetGlu
                }
                _ => return Err(invalid(&at, v, "simple, nature_cnn or resnet")),
            })
        }
        (None, None) => normalize.map(|n| {
            if n {
                ModelKind::SimpleNorm
            } else {
                ModelKind::Simple
            }
        }),
    };
    if let (Some(model), Some(norm)) = (out.model, normalize) {
        if model.normalises() != norm && forage_model.is_some() {
            r.warnings.push(format!(
                "{b}.network_settings.normalize: {norm}, but forage_model {} {} normalise",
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
    keep_checkpoints: 5
    checkpoint_interval: 500000
    max_steps: 5.0e6
    time_horizon: 64
    summary_freq: 10000
    threaded: true
    colour: blue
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
        assert!(matches!(parse("behaviors: {}"), Err(ConfigError::Shape(_))));
        assert!(matches!(parse("[1, 2"), Err(ConfigError::Yaml(_))));
    }

    #[test]
    fn the_shipped_configs_read_cleanly() {
        for (text, model, buffer, lr) in [
            (
                include_str!("../configs/track1-phase1.yaml"),
                ModelKind::SimpleNorm,
                4096,
                9e-5,
            ),
            (
                include_str!("../configs/track1-phase2.yaml"),
                ModelKind::SimpleGluNorm,
                4096,
                9e-5,
            ),
            (
                include_str!("../configs/track2.yaml"),
                ModelKind::ResnetGlu,
                1024,
                9e-6,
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
                (Some(128), Some(3), Some(64))
            );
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
}
