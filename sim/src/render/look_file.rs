//! Render settings changed from a file (`--look FILE` of `forage-sim` and `forage-train
//! eval`): a YAML (or JSON) document naming only the [`RenderConfig`] keys to change, so that
//! a perturbation's parameter can be swept, and a robustness curve drawn, without a rebuild:
//!
//! ```yaml
//! perturbations:
//!   contrast: {mod_low: 0.75, keep_ground: true}
//! strength: {contrast: 0.5}
//! ```
//!
//! Keys the settings do not have, values of the wrong type and values out of range are
//! refused by their dotted name, so a typo never leaves a sweep measuring the default.

use std::path::{Path, PathBuf};

use serde_yaml_ng::{Mapping, Value};

use super::config::RenderConfig;

/// Why a look file was refused.
#[derive(Debug, thiserror::Error)]
pub enum LookFileError {
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the system said.
        #[source]
        source: std::io::Error,
    },
    /// Not YAML, or not a mapping of settings.
    #[error("{0}")]
    Document(String),
    /// A key the render settings do not have.
    #[error("{key} is not a render setting: expected one of {expected}")]
    UnknownKey {
        /// Its dotted path.
        key: String,
        /// The keys its mapping has.
        expected: String,
    },
    /// A value of the wrong type, or out of range.
    #[error("{key}: {why}")]
    Value {
        /// Its dotted path.
        key: String,
        /// What it holds and what it may hold.
        why: String,
    },
}

impl RenderConfig {
    /// These settings with the keys `document` gives replaced and every other kept; an
    /// empty document changes nothing. The renderer and adapter choices are not settings a
    /// file can give (they stay as they are).
    pub fn with_overrides(&self, document: &str) -> Result<RenderConfig, LookFileError> {
        let overrides: Value = serde_yaml_ng::from_str(document)
            .map_err(|e| LookFileError::Document(format!("not YAML: {e}")))?;
        let overrides = match overrides {
            Value::Null => return Ok(self.clone()),
            Value::Mapping(m) => m,
            other => {
                return Err(LookFileError::Document(format!(
                    "expected a mapping of render settings (e.g. `strength: {{contrast: 0.5}}`), \
                     got {}",
                    kind(&other)
                )))
            }
        };
        for key in ["threads", "prepare_threads"] {
            if overrides.contains_key(key) {
                return Err(LookFileError::Value {
                    key: key.into(),
                    why: "the renderer's thread budget is the command line's (--render-threads), \
                          not a look's"
                        .into(),
                });
            }
        }
        let sets_sun = overrides.contains_key("sun_direction");
        let mut merged = serde_yaml_ng::to_value(self)
            .map_err(|e| LookFileError::Document(format!("the settings themselves: {e}")))?;
        let Value::Mapping(base) = &mut merged else {
            unreachable!("RenderConfig serialises as a mapping");
        };
        merge(base, overrides, "")?;
        let mut config: RenderConfig =
            serde_path_to_error::deserialize(merged).map_err(|e| LookFileError::Value {
                key: e.path().to_string(),
                why: e.inner().to_string(),
            })?;
        config.renderer = self.renderer;
        config.backend = self.backend;
        config.check()?;
        // The renderers take the sun's direction as a unit vector (one the file does not
        // set stays as it is, bit for bit).
        if sets_sun {
            config.sun_direction = config.sun_direction.normalize();
        }
        Ok(config)
    }

    /// [`Self::with_overrides`] of the file at `path`.
    pub fn with_overrides_from(&self, path: &Path) -> Result<RenderConfig, LookFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| LookFileError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        self.with_overrides(&text)
    }

    /// Every value is finite and within what the renderer draws sensibly (a look file's
    /// values, and any settings a renderer is built with). The error names the key.
    pub fn check(&self) -> Result<(), LookFileError> {
        let (p, s) = (&self.perturbations, &self.strength);
        let unit = [
            ("strength.fog", s.fog),
            ("strength.clutter", s.clutter),
            ("strength.contrast", s.contrast),
            ("strength.rdk", s.rdk),
            ("perturbations.fog.grey", p.fog.grey),
            ("perturbations.contrast.mod_low", p.contrast.mod_low),
            ("perturbations.contrast.mod_high", p.contrast.mod_high),
            ("perturbations.rdk.coherence", p.rdk.coherence),
            ("perturbations.rdk.density", p.rdk.density),
            ("distance_fog.grey", self.distance_fog.grey),
            ("target.grey", self.target.grey),
            ("target.smoothness", self.target.smoothness),
            ("target.reflected", self.target.reflected),
        ];
        for (key, v) in unit {
            if !(0.0..=1.0).contains(&v) {
                return Err(out_of_range(key, v, "a value in [0, 1]"));
            }
        }
        let non_negative = [
            ("perturbations.fog.density", p.fog.density),
            ("perturbations.fog.puff_frequency", p.fog.puff_frequency),
            (
                "perturbations.contrast.frames_per_second",
                p.contrast.frames_per_second,
            ),
            ("sun_intensity", self.sun_intensity),
            ("ambient", self.ambient),
            ("tree_view_distance", self.tree_view_distance),
            ("distance_fog.start", self.distance_fog.start),
            ("distance_fog.end", self.distance_fog.end),
        ];
        for (key, v) in non_negative {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(out_of_range(key, v, "a finite value ≥ 0"));
            }
        }
        if !p.fog.drift.is_finite() {
            let why = "a finite speed (either sign)";
            return Err(out_of_range("perturbations.fog.drift", p.fog.drift, why));
        }
        for (i, v) in p.contrast.cell_px.iter().enumerate() {
            if !(*v > 0.0 && v.is_finite()) {
                let key = format!("perturbations.contrast.cell_px[{i}]");
                return Err(out_of_range(&key, *v, "a finite width > 0 pixels"));
            }
        }
        let vectors = [
            ("perturbations.fog.centre", p.fog.centre),
            ("perturbations.fog.half_extents", p.fog.half_extents),
            ("sun_direction", self.sun_direction),
        ];
        for (key, v) in vectors {
            if !v.is_finite() {
                return Err(LookFileError::Value {
                    key: key.into(),
                    why: format!(
                        "{:?} is out of range: expected finite components",
                        v.to_array()
                    ),
                });
            }
        }
        if self.sun_direction.length() < 1e-6 {
            return Err(LookFileError::Value {
                key: "sun_direction".into(),
                why: "[0, 0, 0] has no direction: expected a non-zero vector (it is normalised)"
                    .into(),
            });
        }
        let fog = &self.distance_fog;
        if fog.start >= fog.end {
            return Err(LookFileError::Value {
                key: "distance_fog".into(),
                why: format!(
                    "start {} is not below end {}: expected start < end (a start beyond the \
                     camera's far plane, {}, turns the fog off)",
                    fog.start,
                    fog.end,
                    crate::camera::CameraConfig::default().far
                ),
            });
        }
        if p.contrast.mod_low > p.contrast.mod_high {
            return Err(LookFileError::Value {
                key: "perturbations.contrast".into(),
                why: format!(
                    "mod_low {} is above mod_high {}: expected mod_low ≤ mod_high",
                    p.contrast.mod_low, p.contrast.mod_high
                ),
            });
        }
        Ok(())
    }
}

fn out_of_range(key: &str, value: f32, expected: &str) -> LookFileError {
    LookFileError::Value {
        key: key.into(),
        why: format!("{value} is out of range: expected {expected}"),
    }
}

/// `overrides` written over `base`, mapping by mapping; a key `base` lacks is refused.
fn merge(base: &mut Mapping, overrides: Mapping, prefix: &str) -> Result<(), LookFileError> {
    for (key, value) in overrides {
        let name = match &key {
            Value::String(s) => s.clone(),
            other => {
                return Err(LookFileError::Document(format!(
                    "{}: keys are names, got {}",
                    if prefix.is_empty() { "(top)" } else { prefix },
                    kind(other)
                )))
            }
        };
        let path = if prefix.is_empty() {
            name.clone()
        } else {
            format!("{prefix}.{name}")
        };
        let Some(slot) = base.get_mut(&key) else {
            let expected = base
                .keys()
                .filter_map(Value::as_str)
                .collect::<Vec<_>>()
                .join(", ");
            return Err(LookFileError::UnknownKey {
                key: path,
                expected,
            });
        };
        match (slot, value) {
            (Value::Mapping(inner), Value::Mapping(value)) => merge(inner, value, &path)?,
            (slot @ Value::Mapping(_), value) => {
                return Err(LookFileError::Value {
                    key: path,
                    why: format!(
                        "expected a mapping of its keys ({}), got {}",
                        slot.as_mapping()
                            .into_iter()
                            .flat_map(|m| m.keys().filter_map(Value::as_str))
                            .collect::<Vec<_>>()
                            .join(", "),
                        kind(&value)
                    ),
                })
            }
            (slot, value) => *slot = value,
        }
    }
    Ok(())
}

fn kind(value: &Value) -> &'static str {
    match value {
        Value::Null => "nothing",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Sequence(_) => "a list",
        Value::Mapping(_) => "a mapping",
        Value::Tagged(_) => "a tagged value",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::{PerturbationLook, PerturbationProfile, RendererChoice};

    #[test]
    fn a_document_changes_only_the_keys_it_names() {
        let base = RenderConfig {
            renderer: RendererChoice::Cpu,
            perturbations: PerturbationLook::of(PerturbationProfile::Harsh),
            ..RenderConfig::default()
        };
        let changed = base
            .with_overrides(
                "perturbations:\n  contrast: {mod_low: 0.75, keep_ground: false}\n\
                 strength: {contrast: 0.5}\n",
            )
            .unwrap();
        let mut expected = base.clone();
        expected.perturbations.contrast.mod_low = 0.75;
        expected.perturbations.contrast.keep_ground = false;
        expected.strength.contrast = 0.5;
        assert_eq!(changed, expected);
        // The harsh profile's other contrast values stay (the base, not the defaults).
        assert_eq!(changed.perturbations.contrast.cell_px, [6.0, 6.0]);
        assert_eq!(changed.renderer, RendererChoice::Cpu);
        // JSON is YAML; vectors are lists.
        let json = base
            .with_overrides(r#"{"perturbations": {"fog": {"centre": [1, 2, 3]}}}"#)
            .unwrap();
        assert_eq!(json.perturbations.fog.centre.to_array(), [1.0, 2.0, 3.0]);
        // A sun's direction is made a unit vector, as the renderers take it.
        let sun = base.with_overrides("sun_direction: [0, 2, 0]").unwrap();
        assert_eq!(sun.sun_direction.to_array(), [0.0, 1.0, 0.0]);
        assert_eq!(base.with_overrides("").unwrap(), base);
        assert_eq!(base.with_overrides("# nothing\n").unwrap(), base);
    }

    #[test]
    fn bad_documents_are_refused_by_name() {
        let base = RenderConfig::default();
        let err = |doc: &str| base.with_overrides(doc).unwrap_err().to_string();
        let typo = err("perturbations:\n  contrast: {mod_lo: 0.7}\n");
        assert!(
            typo.starts_with("perturbations.contrast.mod_lo is not a render setting")
                && typo.contains("mod_low"),
            "{typo}"
        );
        let top = err("strenght: {contrast: 0.5}");
        assert!(
            top.contains("strenght is not") && top.contains("strength"),
            "{top}"
        );
        let wrong_type = err("strength: {contrast: half}");
        assert!(wrong_type.starts_with("strength.contrast:"), "{wrong_type}");
        let flat = err("perturbations: 3");
        assert!(
            flat.starts_with("perturbations: expected a mapping"),
            "{flat}"
        );
        let range = err("perturbations: {contrast: {mod_high: 1.5}}");
        assert!(
            range.starts_with("perturbations.contrast.mod_high: 1.5 is out of range"),
            "{range}"
        );
        let fog = err("distance_fog: {start: 900}");
        assert!(
            fog.starts_with("distance_fog: start 900 is not below end 800"),
            "{fog}"
        );
        let metal = err("target: {smoothness: 1.5}");
        assert!(
            metal.starts_with("target.smoothness: 1.5 is out of range"),
            "{metal}"
        );
        let order = err("perturbations: {contrast: {mod_high: 0.4}}");
        assert!(
            order.starts_with("perturbations.contrast: mod_low 0.5 is above mod_high 0.4"),
            "{order}"
        );
        let drift = err("perturbations: {fog: {drift: .nan}}");
        assert!(drift.starts_with("perturbations.fog.drift: NaN"), "{drift}");
        let sun = err("sun_direction: [0, 0, 0]");
        assert!(
            sun.starts_with("sun_direction: [0, 0, 0] has no direction"),
            "{sun}"
        );
        let far = err("perturbations: {fog: {centre: [1, .inf, 0]}}");
        assert!(
            far.starts_with("perturbations.fog.centre: [1.0, inf, 0.0]"),
            "{far}"
        );
        for key in ["threads", "prepare_threads"] {
            let threads = err(&format!("{key}: 3"));
            assert!(threads.contains("--render-threads"), "{threads}");
        }
        let cell = err("perturbations: {contrast: {cell_px: [0, 4]}}");
        assert!(
            cell.starts_with("perturbations.contrast.cell_px[0]"),
            "{cell}"
        );
        assert!(err("[1, 2]").starts_with("expected a mapping"));
        assert!(err("a: [").starts_with("not YAML"));
        let missing = base
            .with_overrides_from(Path::new("/nonexistent/look.yaml"))
            .unwrap_err()
            .to_string();
        assert!(
            missing.starts_with("reading /nonexistent/look.yaml"),
            "{missing}"
        );
    }
}
