//! Where a step writes its results: caller-owned struct-of-arrays slices, one slot per arena,
//! so the IPC layer can hand in slices of a shared-memory sample and nothing is copied.

use crate::error::StepError;

/// One step's results, borrowed from the caller.
///
/// On the step a trial ends, `reward`, `terminated`, `truncated`, `success`, `episode_return`
/// and `episode_length` describe the trial that ended, while the arena has already reset:
/// `condition` (and the pose the renderer reads next) belong to the new trial.
pub struct StepOutputs<'a> {
    /// Reward of this decision.
    pub rewards: &'a mut [f32],
    /// 1 when the trial ended by reaching the target or by timing out.
    pub terminated: &'a mut [u8],
    /// 1 when the episode hit the tick cap.
    pub truncated: &'a mut [u8],
    /// 1 when the trial ended by reaching the target.
    pub success: &'a mut [u8],
    /// Condition code (0, 1, 2, 4, 5) of the arena's current trial.
    pub condition: &'a mut [u8],
    /// Sum of the ended episode's rewards; 0 while it runs.
    pub episode_return: &'a mut [f32],
    /// Decisions of the ended episode; 0 while it runs.
    pub episode_length: &'a mut [u32],
}

impl StepOutputs<'_> {
    pub(crate) fn check_len(&self, expected: usize) -> Result<(), StepError> {
        let lens = [
            ("rewards", self.rewards.len()),
            ("terminated", self.terminated.len()),
            ("truncated", self.truncated.len()),
            ("success", self.success.len()),
            ("condition", self.condition.len()),
            ("episode_return", self.episode_return.len()),
            ("episode_length", self.episode_length.len()),
        ];
        for (buffer, got) in lens {
            if got != expected {
                return Err(StepError::OutputLength {
                    buffer,
                    got,
                    expected,
                });
            }
        }
        Ok(())
    }
}

/// Owned output buffers for in-process use.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepBuffers {
    /// See [`StepOutputs::rewards`].
    pub rewards: Vec<f32>,
    /// See [`StepOutputs::terminated`].
    pub terminated: Vec<u8>,
    /// See [`StepOutputs::truncated`].
    pub truncated: Vec<u8>,
    /// See [`StepOutputs::success`].
    pub success: Vec<u8>,
    /// See [`StepOutputs::condition`].
    pub condition: Vec<u8>,
    /// See [`StepOutputs::episode_return`].
    pub episode_return: Vec<f32>,
    /// See [`StepOutputs::episode_length`].
    pub episode_length: Vec<u32>,
}

impl StepBuffers {
    /// Zeroed buffers for `n` arenas.
    pub fn new(n: usize) -> Self {
        Self {
            rewards: vec![0.0; n],
            terminated: vec![0; n],
            truncated: vec![0; n],
            success: vec![0; n],
            condition: vec![0; n],
            episode_return: vec![0.0; n],
            episode_length: vec![0; n],
        }
    }

    /// The buffers as the slices a step writes into.
    pub fn as_outputs(&mut self) -> StepOutputs<'_> {
        StepOutputs {
            rewards: &mut self.rewards,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            success: &mut self.success,
            condition: &mut self.condition,
            episode_return: &mut self.episode_return,
            episode_length: &mut self.episode_length,
        }
    }

    /// Whether arena `i`'s episode ended on the last step.
    pub fn done(&self, i: usize) -> bool {
        self.terminated[i] != 0 || self.truncated[i] != 0
    }
}
