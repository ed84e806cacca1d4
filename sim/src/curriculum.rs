//! The target-distance curriculum each arena keeps for itself, as each Unity instance does.

use serde::{Deserialize, Serialize};

/// The most trials a success window can hold; the window lives inline in the arena state so
/// that recording a trial never allocates.
pub const MAX_WINDOW: usize = 64;

/// Parameters of the distance curriculum.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurriculumConfig {
    /// Target distance of the first trial. Default 1.0.
    pub start_distance: f32,
    /// How much the distance grows when the rule fires. Default 0.05.
    pub step: f32,
    /// The distance never grows past this. Default 5.0.
    pub max_distance: f32,
    /// Number of most recent trials the success mean is taken over. Default 15.
    pub window: usize,
    /// The distance grows when the window is full and its success mean is at least this.
    /// Default 0.7.
    pub threshold: f32,
}

impl Default for CurriculumConfig {
    fn default() -> Self {
        Self {
            start_distance: 1.0,
            step: 0.05,
            max_distance: 5.0,
            window: 15,
            threshold: 0.7,
        }
    }
}

/// Training grows the distance; evaluation holds it fixed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum CurriculumMode {
    /// The distance grows per arena by the rule of [`CurriculumConfig`].
    Training(CurriculumConfig),
    /// The distance stays fixed (the competition evaluates at 5).
    Evaluation {
        /// The fixed target distance.
        distance: f32,
    },
}

impl Default for CurriculumMode {
    /// Training with the default [`CurriculumConfig`].
    fn default() -> Self {
        CurriculumMode::Training(CurriculumConfig::default())
    }
}

/// One arena's curriculum state: its distance and the outcome of its recent trials.
///
/// The rule: after each trial, once the window holds `window` trials and their success mean is
/// at least `threshold`, the distance grows by `step` (capped at `max_distance`) and the window
/// is emptied, so the next growth is earned by `window` trials at the new distance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Curriculum {
    distance: f32,
    /// Growth steps taken so far: the distance is recomputed from it, so that 80 steps of 0.05
    /// land on 5.0 exactly instead of accumulating rounding error.
    steps_taken: u32,
    #[serde(with = "outcome_bits")]
    outcomes: [bool; MAX_WINDOW],
    len: usize,
    next: usize,
    successes: usize,
}

/// The window's outcomes as the bits of one u64 (serde's arrays stop at 32).
mod outcome_bits {
    use super::MAX_WINDOW;
    use serde::{Deserialize, Deserializer, Serializer};

    const _: () = assert!(MAX_WINDOW <= 64);

    pub fn serialize<S: Serializer>(o: &[bool; MAX_WINDOW], s: S) -> Result<S::Ok, S::Error> {
        let bits = o
            .iter()
            .enumerate()
            .fold(0u64, |acc, (i, &b)| acc | ((b as u64) << i));
        s.serialize_u64(bits)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[bool; MAX_WINDOW], D::Error> {
        let bits = u64::deserialize(d)?;
        Ok(std::array::from_fn(|i| bits >> i & 1 == 1))
    }
}

impl Curriculum {
    /// A curriculum at the mode's starting distance.
    pub fn new(mode: &CurriculumMode) -> Self {
        let distance = match mode {
            CurriculumMode::Training(config) => config.start_distance,
            CurriculumMode::Evaluation { distance } => *distance,
        };
        Self {
            distance,
            steps_taken: 0,
            outcomes: [false; MAX_WINDOW],
            len: 0,
            next: 0,
            successes: 0,
        }
    }

    /// The target distance of the next trial.
    pub fn distance(&self) -> f32 {
        self.distance
    }

    /// Success mean of the trials in the window (0 when it is empty).
    pub fn success_mean(&self) -> f32 {
        if self.len == 0 {
            0.0
        } else {
            self.successes as f32 / self.len as f32
        }
    }

    /// Number of trials currently in the window.
    pub fn window_len(&self) -> usize {
        self.len
    }

    /// Records a finished trial; returns whether the distance grew.
    pub fn record(&mut self, mode: &CurriculumMode, success: bool) -> bool {
        let CurriculumMode::Training(config) = mode else {
            return false;
        };
        let window = config.window;
        if self.len == window {
            if self.outcomes[self.next] {
                self.successes -= 1;
            }
        } else {
            self.len += 1;
        }
        self.outcomes[self.next] = success;
        self.successes += usize::from(success);
        self.next = (self.next + 1) % window;

        let full = self.len == window;
        // Compare counts, not float means: 11/15 >= 0.7 must not depend on rounding.
        let enough = self.successes as f64 >= f64::from(config.threshold) * window as f64 - 1e-9;
        if !(full && enough) || self.distance >= config.max_distance {
            return false;
        }
        self.steps_taken += 1;
        self.distance = (config.start_distance + config.step * self.steps_taken as f32)
            .min(config.max_distance);
        self.len = 0;
        self.next = 0;
        self.successes = 0;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grows_only_on_a_full_window_at_threshold() {
        let mode = CurriculumMode::default();
        let mut c = Curriculum::new(&mode);
        // 10 successes of 15 is 0.667 < 0.7: no growth however long it goes on.
        for i in 0..60 {
            assert!(!c.record(&mode, i % 3 != 0), "trial {i}");
        }
        assert_eq!(c.distance(), 1.0);
    }

    #[test]
    fn distance_is_capped_and_exact() {
        let mode = CurriculumMode::default();
        let mut c = Curriculum::new(&mode);
        for _ in 0..(15 * 200) {
            c.record(&mode, true);
        }
        assert_eq!(c.distance(), 5.0);
    }
}
