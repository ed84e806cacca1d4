//! The per-arena results of one step, defined once: eight columns, one slot per arena.
//!
//! The simulator's step writes them, the step message carries them, the trainer reads them.
//! [`StepColumns`] is generic over how each column is held ([`Storage`]): owned vectors
//! ([`StepBuffers`], in-process), mutable slices ([`StepOutputs`], what a step writes into,
//! possibly carved out of a shared-memory sample) or shared slices ([`StepResults`], read in
//! place). The field list appears here only, in the struct and in [`StepColumns::build`] /
//! [`StepColumns::visit`]; the message layout ([`crate::protocol::StepLayout`]) is derived from
//! it, in field order.
//!
//! On the step a trial ends, `rewards`, `terminated`, `truncated`, `success`,
//! `episode_return` and `episode_length` describe the trial that ended, while the arena has
//! already reset: `condition` and `distance` (and the pose the renderer reads next) belong to
//! the new trial. On the first observation the results are zero.

use std::fmt::Debug;
use std::marker::PhantomData;

use bytemuck::Pod;

/// How [`StepColumns`] holds each column of `T`.
pub trait Storage {
    /// One column.
    type Column<T: Pod + Debug + PartialEq>: Debug + PartialEq;
}

/// Columns in owned vectors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Owned;
impl Storage for Owned {
    type Column<T: Pod + Debug + PartialEq> = Vec<T>;
}

/// Columns borrowed to be written.
#[derive(Debug, PartialEq)]
pub struct SlicesMut<'a>(PhantomData<&'a mut ()>);
impl<'a> Storage for SlicesMut<'a> {
    type Column<T: Pod + Debug + PartialEq> = &'a mut [T];
}

/// Columns borrowed to be read.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slices<'a>(PhantomData<&'a ()>);
impl<'a> Storage for Slices<'a> {
    type Column<T: Pod + Debug + PartialEq> = &'a [T];
}

/// One step's per-arena results (see the module's doc for which trial each describes).
#[derive(Debug, PartialEq)]
pub struct StepColumns<S: Storage> {
    /// Reward of this decision.
    pub rewards: S::Column<f32>,
    /// Sum of the ended episode's rewards; 0 while it runs.
    pub episode_return: S::Column<f32>,
    /// Decisions of the ended episode; 0 while it runs.
    pub episode_length: S::Column<u32>,
    /// Target distance of the arena's current trial, as its curriculum stands.
    pub distance: S::Column<f32>,
    /// 1 when the trial ended by reaching the target or by timing out.
    pub terminated: S::Column<u8>,
    /// 1 when the episode hit the tick cap.
    pub truncated: S::Column<u8>,
    /// 1 when the trial ended by reaching the target.
    pub success: S::Column<u8>,
    /// Condition code (0, 1, 2, 4, 5) of the arena's current trial.
    pub condition: S::Column<u8>,
}

/// Owned columns for in-process use.
pub type StepBuffers = StepColumns<Owned>;
/// Columns a step writes into, borrowed from the caller.
pub type StepOutputs<'a> = StepColumns<SlicesMut<'a>>;
/// Columns read in place.
pub type StepResults<'a> = StepColumns<Slices<'a>>;

/// Makes one column of each [`StepColumns`] field, in field order ([`StepColumns::build`]).
pub trait ColumnMaker<S: Storage> {
    /// The column named `name`.
    fn make<T: Pod + Debug + PartialEq>(&mut self, name: &'static str) -> S::Column<T>;
}

/// Sees each column of a [`StepColumns`] in field order ([`StepColumns::visit`]).
pub trait ColumnVisitor {
    /// Column `name`.
    fn visit<T: Pod>(&mut self, name: &'static str, column: &[T]);
}

impl<S: Storage> StepColumns<S> {
    /// Every column from `maker`, in field order (the order of the step message's sections).
    pub fn build(maker: &mut impl ColumnMaker<S>) -> Self {
        StepColumns {
            rewards: maker.make("rewards"),
            episode_return: maker.make("episode_return"),
            episode_length: maker.make("episode_length"),
            distance: maker.make("distance"),
            terminated: maker.make("terminated"),
            truncated: maker.make("truncated"),
            success: maker.make("success"),
            condition: maker.make("condition"),
        }
    }
}

impl StepBuffers {
    /// The columns as shared slices.
    pub fn columns(&self) -> StepResults<'_> {
        StepColumns {
            rewards: &self.rewards,
            episode_return: &self.episode_return,
            episode_length: &self.episode_length,
            distance: &self.distance,
            terminated: &self.terminated,
            truncated: &self.truncated,
            success: &self.success,
            condition: &self.condition,
        }
    }
}

impl StepOutputs<'_> {
    /// The columns as shared slices.
    pub fn columns(&self) -> StepResults<'_> {
        StepColumns {
            rewards: self.rewards,
            episode_return: self.episode_return,
            episode_length: self.episode_length,
            distance: self.distance,
            terminated: self.terminated,
            truncated: self.truncated,
            success: self.success,
            condition: self.condition,
        }
    }
}

impl Clone for StepResults<'_> {
    fn clone(&self) -> Self {
        *self
    }
}
impl Copy for StepResults<'_> {}

impl StepResults<'_> {
    /// Every column in field order.
    pub fn visit(&self, visitor: &mut impl ColumnVisitor) {
        visitor.visit("rewards", self.rewards);
        visitor.visit("episode_return", self.episode_return);
        visitor.visit("episode_length", self.episode_length);
        visitor.visit("distance", self.distance);
        visitor.visit("terminated", self.terminated);
        visitor.visit("truncated", self.truncated);
        visitor.visit("success", self.success);
        visitor.visit("condition", self.condition);
    }

    /// The first column whose length is not `expected`, with its length.
    pub fn wrong_length(&self, expected: usize) -> Option<(&'static str, usize)> {
        struct Lengths(usize, Option<(&'static str, usize)>);
        impl ColumnVisitor for Lengths {
            fn visit<T: Pod>(&mut self, name: &'static str, column: &[T]) {
                if self.1.is_none() && column.len() != self.0 {
                    self.1 = Some((name, column.len()));
                }
            }
        }
        let mut lengths = Lengths(expected, None);
        self.visit(&mut lengths);
        lengths.1
    }

    /// Whether arena `i`'s episode ended on the last step.
    pub fn done(&self, i: usize) -> bool {
        self.terminated[i] != 0 || self.truncated[i] != 0
    }

    /// The columns of arenas `range` only.
    ///
    /// # Panics
    /// If `range` reaches past the columns.
    pub fn arenas(&self, range: std::ops::Range<usize>) -> Self {
        StepColumns {
            rewards: &self.rewards[range.clone()],
            episode_return: &self.episode_return[range.clone()],
            episode_length: &self.episode_length[range.clone()],
            distance: &self.distance[range.clone()],
            terminated: &self.terminated[range.clone()],
            truncated: &self.truncated[range.clone()],
            success: &self.success[range.clone()],
            condition: &self.condition[range],
        }
    }
}

impl StepBuffers {
    /// Zeroed columns for `n` arenas.
    pub fn new(n: usize) -> Self {
        struct Zeroed(usize);
        impl ColumnMaker<Owned> for Zeroed {
            fn make<T: Pod + Debug + PartialEq>(&mut self, _: &'static str) -> Vec<T> {
                vec![T::zeroed(); self.0]
            }
        }
        StepColumns::build(&mut Zeroed(n))
    }

    /// The columns as the slices a step writes into.
    pub fn as_outputs(&mut self) -> StepOutputs<'_> {
        StepColumns {
            rewards: &mut self.rewards,
            episode_return: &mut self.episode_return,
            episode_length: &mut self.episode_length,
            distance: &mut self.distance,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            success: &mut self.success,
            condition: &mut self.condition,
        }
    }

    /// Whether arena `i`'s episode ended on the last step.
    pub fn done(&self, i: usize) -> bool {
        self.columns().done(i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_column_of_the_wrong_length_is_named() {
        let mut buffers = StepBuffers::new(3);
        assert_eq!(buffers.columns().wrong_length(3), None);
        buffers.success.push(0);
        assert_eq!(buffers.columns().wrong_length(3), Some(("success", 4)));
        assert_eq!(buffers.columns().wrong_length(4), Some(("rewards", 3)));
    }

    #[test]
    fn outputs_write_through_to_the_buffers() {
        let mut buffers = StepBuffers::new(2);
        let out = buffers.as_outputs();
        out.distance[1] = 4.5;
        out.truncated[0] = 1;
        assert_eq!(buffers.distance, vec![0.0, 4.5]);
        assert!(buffers.done(0) && !buffers.done(1));
    }
}
