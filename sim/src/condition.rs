//! Perturbation conditions of Track 1 and the schedule that assigns them to arenas.

use serde::{Deserialize, Serialize};

/// A visual perturbation, with the code the competition build uses for it.
///
/// The simulation only carries the condition; the renderer draws it and the evaluation groups
/// results by it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum Condition {
    /// Unperturbed (training and evaluation).
    Normal = 0,
    /// A box of drifting white fog (training and evaluation).
    Fog = 1,
    /// Floating blob particles between agent and target (held out).
    Clutter = 2,
    /// The frame modulated by animated noise, terrain hidden (held out).
    Contrast = 4,
    /// A random-dot kinematogram mask over the frame (held out).
    Rdk = 5,
}

impl Condition {
    /// Every condition, in code order.
    pub const ALL: [Condition; 5] = [
        Condition::Normal,
        Condition::Fog,
        Condition::Clutter,
        Condition::Contrast,
        Condition::Rdk,
    ];

    /// The competition's numeric code.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The condition with this code, if there is one (codes 0, 1, 2, 4, 5).
    pub fn from_code(code: u8) -> Option<Condition> {
        Condition::ALL.into_iter().find(|c| c.code() == code)
    }

    /// Lower-case name as the command line spells it.
    pub fn name(self) -> &'static str {
        match self {
            Condition::Normal => "normal",
            Condition::Fog => "fog",
            Condition::Clutter => "clutter",
            Condition::Contrast => "contrast",
            Condition::Rdk => "rdk",
        }
    }

    /// Parses a name (`normal`, `fog`, `clutter`, `contrast`, `rdk`) or a numeric code.
    pub fn parse(text: &str) -> Option<Condition> {
        let text = text.trim().to_ascii_lowercase();
        Condition::ALL
            .into_iter()
            .find(|c| c.name() == text)
            .or_else(|| text.parse::<u8>().ok().and_then(Condition::from_code))
    }

    /// Whether Track 1 holds this condition out of training (it counts towards MSR).
    pub fn is_held_out(self) -> bool {
        matches!(
            self,
            Condition::Clutter | Condition::Contrast | Condition::Rdk
        )
    }
}

impl std::fmt::Display for Condition {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How arenas get their condition.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum ConditionSchedule {
    /// Every arena, every trial, the same condition.
    Fixed(Condition),
    /// Arena `i` keeps `list[i % list.len()]` for the whole run: how the training builds are
    /// alternated (one Unity instance per condition), and how an evaluation batch holds every
    /// condition at once.
    PerArena(Vec<Condition>),
    /// Each arena walks through the list one trial at a time, arena `i` starting at
    /// `list[i % list.len()]`.
    PerTrial(Vec<Condition>),
}

impl Default for ConditionSchedule {
    /// `Fixed(Normal)`.
    fn default() -> Self {
        ConditionSchedule::Fixed(Condition::Normal)
    }
}

/// A `--condition` value that names no condition and no schedule.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error(
    "condition {0:?} is unknown: expected normal, fog, clutter, contrast, rdk, a comma-separated \
     list of them, or mixed"
)]
pub struct UnknownCondition(pub String);

impl ConditionSchedule {
    /// The schedule a command line names: one condition for every arena (by name or code);
    /// a comma-separated list, taken in turn over the arenas (`normal,fog`: the Track 1
    /// training conditions, half the arenas each); or `mixed`, all five in turn.
    pub fn parse(name: &str) -> Result<ConditionSchedule, UnknownCondition> {
        if name.trim().eq_ignore_ascii_case("mixed") {
            return Ok(ConditionSchedule::PerArena(Condition::ALL.to_vec()));
        }
        let list = name
            .split(',')
            .map(|part| Condition::parse(part).ok_or_else(|| UnknownCondition(part.to_string())))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(match list.as_slice() {
            [one] => ConditionSchedule::Fixed(*one),
            _ => ConditionSchedule::PerArena(list),
        })
    }

    /// The list behind the schedule (one element for `Fixed`).
    pub fn conditions(&self) -> &[Condition] {
        match self {
            ConditionSchedule::Fixed(c) => std::slice::from_ref(c),
            ConditionSchedule::PerArena(list) | ConditionSchedule::PerTrial(list) => list,
        }
    }

    /// The condition of arena `arena` on its `trial`-th trial (0-based).
    ///
    /// The list must not be empty (the batch checks it when it is built).
    pub fn condition_for(&self, arena: usize, trial: u64) -> Condition {
        match self {
            ConditionSchedule::Fixed(c) => *c,
            ConditionSchedule::PerArena(list) => list[arena % list.len()],
            ConditionSchedule::PerTrial(list) => {
                let start = (arena % list.len()) as u64;
                list[((start + trial) % list.len() as u64) as usize]
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedules_parse_from_names_lists_and_mixed() {
        use ConditionSchedule::*;
        assert_eq!(ConditionSchedule::parse("fog"), Ok(Fixed(Condition::Fog)));
        assert_eq!(
            ConditionSchedule::parse("normal, fog"),
            Ok(PerArena(vec![Condition::Normal, Condition::Fog]))
        );
        assert_eq!(
            ConditionSchedule::parse("MIXED"),
            Ok(PerArena(Condition::ALL.to_vec()))
        );
        assert_eq!(
            ConditionSchedule::parse("normal,smoke"),
            Err(UnknownCondition("smoke".into()))
        );
    }

    #[test]
    fn codes_round_trip_and_gap_at_three() {
        for c in Condition::ALL {
            assert_eq!(Condition::from_code(c.code()), Some(c));
            assert_eq!(Condition::parse(c.name()), Some(c));
        }
        assert_eq!(Condition::from_code(3), None);
        assert_eq!(Condition::parse("4"), Some(Condition::Contrast));
        assert_eq!(Condition::parse("smoke"), None);
    }

    #[test]
    fn schedules_assign_as_documented() {
        let both = vec![Condition::Normal, Condition::Fog];
        let per_arena = ConditionSchedule::PerArena(both.clone());
        assert_eq!(per_arena.condition_for(0, 7), Condition::Normal);
        assert_eq!(per_arena.condition_for(3, 0), Condition::Fog);
        assert_eq!(per_arena.condition_for(3, 9), Condition::Fog);
        let per_trial = ConditionSchedule::PerTrial(both);
        assert_eq!(per_trial.condition_for(0, 0), Condition::Normal);
        assert_eq!(per_trial.condition_for(0, 1), Condition::Fog);
        assert_eq!(per_trial.condition_for(1, 0), Condition::Fog);
        assert_eq!(per_trial.condition_for(1, 1), Condition::Normal);
    }
}
