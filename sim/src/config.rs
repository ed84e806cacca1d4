//! Every number of the task, as a config field whose doc line states its default
//! (`shared/DESIGN.md` §2 has where each comes from).

use glam::Vec2;
use serde::{Deserialize, Serialize};

use crate::camera::CameraConfig;
use crate::condition::ConditionSchedule;
use crate::curriculum::CurriculumMode;
use crate::error::BatchError;
use crate::physics::BodyConfig;
use crate::scene::SceneConfig;

/// The most arenas one batch may hold.
pub const MAX_ARENAS: usize = 4096;

/// The rules of one trial: motion, clock, rewards.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskConfig {
    /// Seconds of one physics tick. Default 0.02 (50 Hz).
    pub tick_seconds: f32,
    /// Physics ticks per decision. Default 5 (10 decisions per simulated second).
    pub decision_period: u32,
    /// Units per second at a strafe or forward action of 1. Default 1.5.
    pub move_speed: f32,
    /// Degrees per second at a yaw action of 1. Default 10.
    pub yaw_speed_deg: f32,
    /// Where every trial starts (x, z); the eye is `camera.eye_height` above the ground. Default (0, 0).
    pub start: Vec2,
    /// Heading at the start of every trial, degrees (0 faces +x). Default 0.
    pub start_yaw_deg: f32,
    /// The target's z is U(-1, 1) times this times the distance. Default 0.5.
    pub target_lateral_fraction: f32,
    /// Reward of every decision that does not reach the target. Default -1.
    pub step_reward: f32,
    /// Reward of the decision that reaches the target (instead of `step_reward`). Default 20.
    pub success_reward: f32,
    /// Seconds of trial clock before a trial times out. Default 5.
    pub trial_timeout_seconds: f32,
    /// The clock slows while the agent is within this distance of the start. Default 0.5.
    pub near_origin_radius: f32,
    /// How much the clock slows near the start (rate 1 - this). Default 0.5.
    pub near_origin_slowdown: f32,
    /// How much more the clock slows while the target is in the camera's view frustum
    /// (both slow-downs together: stopped). Default 0.5.
    pub in_view_slowdown: f32,
    /// Physics ticks after which an episode is truncated. Default 5000.
    pub max_episode_ticks: u32,
    /// The first-person camera. Default [`CameraConfig::default`].
    pub camera: CameraConfig,
    /// Agent and target shapes. Default [`BodyConfig::default`].
    pub body: BodyConfig,
}

impl Default for TaskConfig {
    fn default() -> Self {
        Self {
            tick_seconds: 0.02,
            decision_period: 5,
            move_speed: 1.5,
            yaw_speed_deg: 10.0,
            start: Vec2::ZERO,
            start_yaw_deg: 0.0,
            target_lateral_fraction: 0.5,
            step_reward: -1.0,
            success_reward: 20.0,
            trial_timeout_seconds: 5.0,
            near_origin_radius: 0.5,
            near_origin_slowdown: 0.5,
            in_view_slowdown: 0.5,
            max_episode_ticks: 5000,
            camera: CameraConfig::default(),
            body: BodyConfig::default(),
        }
    }
}

/// Whether every arena shares one map.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum LayoutMode {
    /// One map for the whole batch, as the competition has (default).
    #[default]
    Shared,
    /// Arena `i` gets the map of scene seed + `i` (one collision world per arena).
    PerArena,
}

/// A batch of arenas: how many, how seeded, how stepped.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BatchConfig {
    /// Number of arenas, 1 to [`MAX_ARENAS`]. Default 64.
    pub num_arenas: usize,
    /// Arena `i` draws its trials from seed `seed + i`. Default 0.
    pub seed: u64,
    /// Id of the first arena: this batch holds arenas `first_arena ..` of a larger run, each
    /// with the seed, map and condition it has there (split mode steps a run as two such
    /// batches). Default 0.
    #[serde(default)]
    pub first_arena: usize,
    /// Threads that step the arenas (1: the caller's thread alone). Default 1.
    pub threads: usize,
    /// Trial rules. Default [`TaskConfig::default`].
    pub task: TaskConfig,
    /// Training curriculum or fixed evaluation distance. Default training from d = 1.
    pub curriculum: CurriculumMode,
    /// Which perturbation each arena carries. Default `Fixed(Normal)`.
    pub conditions: ConditionSchedule,
    /// The map. Default [`SceneConfig::default`].
    pub scene: SceneConfig,
    /// One map for all, or one per arena. Default `Shared`.
    pub layout: LayoutMode,
}

impl Default for BatchConfig {
    fn default() -> Self {
        Self {
            num_arenas: 64,
            seed: 0,
            first_arena: 0,
            threads: 1,
            task: TaskConfig::default(),
            curriculum: CurriculumMode::default(),
            conditions: ConditionSchedule::default(),
            scene: SceneConfig::default(),
            layout: LayoutMode::default(),
        }
    }
}

impl BatchConfig {
    /// Checks every field a batch relies on; the error names the field, its value and what is
    /// accepted.
    pub fn validate(&self) -> Result<(), BatchError> {
        if self.num_arenas == 0 || self.num_arenas > MAX_ARENAS {
            return Err(BatchError::ArenaCount {
                requested: self.num_arenas,
                max: MAX_ARENAS,
            });
        }
        if self.first_arena + self.num_arenas > MAX_ARENAS {
            return Err(BatchError::ArenaCount {
                requested: self.first_arena + self.num_arenas,
                max: MAX_ARENAS,
            });
        }
        if self.threads == 0 {
            return Err(BatchError::ZeroThreads);
        }
        let t = &self.task;
        if t.decision_period == 0 {
            return Err(BatchError::ZeroDecisionPeriod);
        }
        if t.max_episode_ticks == 0 {
            return invalid("task.max_episode_ticks", 0.0, "at least 1");
        }
        positive("task.tick_seconds", t.tick_seconds)?;
        positive("task.trial_timeout_seconds", t.trial_timeout_seconds)?;
        positive("task.body.agent_radius", t.body.agent_radius)?;
        positive("task.body.target_radius", t.body.target_radius)?;
        positive("task.camera.vertical_fov_deg", t.camera.vertical_fov_deg)?;
        non_negative("task.move_speed", t.move_speed)?;
        non_negative("task.yaw_speed_deg", t.yaw_speed_deg)?;
        non_negative("task.near_origin_radius", t.near_origin_radius)?;
        fraction("task.near_origin_slowdown", t.near_origin_slowdown)?;
        fraction("task.in_view_slowdown", t.in_view_slowdown)?;
        finite("task.step_reward", t.step_reward)?;
        finite("task.success_reward", t.success_reward)?;
        finite("task.start_yaw_deg", t.start_yaw_deg)?;
        finite("task.target_lateral_fraction", t.target_lateral_fraction)?;
        if self.conditions.conditions().is_empty() {
            return Err(BatchError::NoConditions);
        }
        match &self.curriculum {
            CurriculumMode::Training(c) => {
                positive("curriculum.start_distance", c.start_distance)?;
                non_negative("curriculum.step", c.step)?;
                if c.max_distance.is_nan() || c.max_distance < c.start_distance {
                    return invalid(
                        "curriculum.max_distance",
                        c.max_distance as f64,
                        "at least curriculum.start_distance",
                    );
                }
                if c.window == 0 || c.window > crate::curriculum::MAX_WINDOW {
                    return invalid("curriculum.window", c.window as f64, "1 to 64 trials");
                }
                fraction("curriculum.threshold", c.threshold)?;
            }
            CurriculumMode::Evaluation { distance } => positive("curriculum.distance", *distance)?,
        }
        Ok(())
    }
}

fn invalid(field: &'static str, value: f64, expected: &'static str) -> Result<(), BatchError> {
    Err(BatchError::InvalidParameter {
        field,
        value,
        expected,
    })
}

fn finite(field: &'static str, v: f32) -> Result<(), BatchError> {
    if v.is_finite() {
        Ok(())
    } else {
        invalid(field, v as f64, "a finite number")
    }
}

fn positive(field: &'static str, v: f32) -> Result<(), BatchError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        invalid(field, v as f64, "a finite number above 0")
    }
}

fn non_negative(field: &'static str, v: f32) -> Result<(), BatchError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        invalid(field, v as f64, "a finite number of at least 0")
    }
}

fn fraction(field: &'static str, v: f32) -> Result<(), BatchError> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        invalid(field, v as f64, "a number from 0 to 1")
    }
}
