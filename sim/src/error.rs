//! One error enum per fallible operation.

use thiserror::Error;

/// Why a batch could not be built ([`ArenaBatch::new`](crate::ArenaBatch::new)).
#[derive(Debug, Error, PartialEq)]
pub enum BatchError {
    /// A saved state does not belong to this batch.
    #[error("the saved arena state does not fit this batch: {why}")]
    StateMismatch {
        /// What differs.
        why: String,
    },
    /// The arena count is outside 1..=max.
    #[error("arena count {requested} is out of range: expected 1 to {max} arenas")]
    ArenaCount {
        /// What was asked for.
        requested: usize,
        /// The largest batch allowed.
        max: usize,
    },
    /// `task.decision_period` is 0.
    #[error("decision period 0 is invalid: expected at least 1 physics tick per decision")]
    ZeroDecisionPeriod,
    /// `threads` is 0.
    #[error("thread count 0 is invalid: expected at least 1 thread")]
    ZeroThreads,
    /// The condition schedule lists no condition.
    #[error("the condition schedule is empty: expected at least one condition")]
    NoConditions,
    /// Some other field is out of range.
    #[error("{field} = {value} is invalid: expected {expected}")]
    InvalidParameter {
        /// The config field, as a path (`task.tick_seconds`).
        field: &'static str,
        /// Its value.
        value: f64,
        /// What the field accepts.
        expected: &'static str,
    },
    /// rayon could not start the stepping threads.
    #[error("could not start {threads} stepping threads: {reason}")]
    ThreadPool {
        /// Threads asked for.
        threads: usize,
        /// rayon's message.
        reason: String,
    },
}

/// Why a step was refused ([`ArenaBatch::step`](crate::ArenaBatch::step)). A refused step
/// changes no arena.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum StepError {
    /// The action slice does not hold one action per arena.
    #[error("got {got} actions for {expected} arenas: expected exactly one [strafe, forward, yaw] per arena")]
    ActionCount {
        /// Actions given.
        got: usize,
        /// Arenas in the batch.
        expected: usize,
    },
    /// An action component is NaN or infinite.
    #[error("action of arena {arena} is {action:?}: expected finite numbers (they are clipped to [-1, 1])")]
    NonFiniteAction {
        /// Index of the arena.
        arena: usize,
        /// The action as given.
        action: [f32; 3],
    },
    /// An output buffer does not hold one slot per arena.
    #[error("output buffer `{buffer}` has {got} slots for {expected} arenas")]
    OutputLength {
        /// Which buffer.
        buffer: &'static str,
        /// Its length.
        got: usize,
        /// Arenas in the batch.
        expected: usize,
    },
}
