//! One arena: its agent, target, trial clock, curriculum and the step of one decision.

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::camera::{forward, right};
use crate::condition::{Condition, ConditionSchedule};
use crate::config::TaskConfig;
use crate::curriculum::{Curriculum, CurriculumMode};
use crate::physics::{touches_target, StaticWorld};
use crate::scene::SceneLayout;

/// Everything a decision reads besides the arena itself; shared by all arenas of a batch.
pub(crate) struct StepContext<'a> {
    pub task: &'a TaskConfig,
    pub curriculum: &'a CurriculumMode,
    pub conditions: &'a ConditionSchedule,
    pub layouts: &'a [SceneLayout],
    pub worlds: &'a [StaticWorld],
}

/// How a decision ended for one arena.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct DecisionResult {
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
    pub success: bool,
    /// Return and length of the episode that ended on this decision.
    pub finished: Option<(f32, u32)>,
}

/// The state of one arena. Read it through the accessors; only [`ArenaBatch`](crate::ArenaBatch)
/// changes it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Arena {
    index: usize,
    seed: u64,
    layout: usize,
    rng: Pcg64Mcg,
    position: Vec3,
    yaw: f32,
    target: Vec3,
    trial_clock: f64,
    episode_ticks: u32,
    episode_decisions: u32,
    episode_return: f32,
    trials: u64,
    decisions: u64,
    condition: Condition,
    curriculum: Curriculum,
}

impl Arena {
    pub(crate) fn new(index: usize, seed: u64, layout: usize, ctx: &StepContext) -> Arena {
        let mut arena = Arena {
            index,
            seed,
            layout,
            rng: Pcg64Mcg::seed_from_u64(seed),
            position: Vec3::ZERO,
            yaw: 0.0,
            target: Vec3::ZERO,
            trial_clock: 0.0,
            episode_ticks: 0,
            episode_decisions: 0,
            episode_return: 0.0,
            trials: 0,
            decisions: 0,
            condition: Condition::Normal,
            curriculum: Curriculum::new(ctx.curriculum),
        };
        arena.start_trial(ctx);
        arena
    }

    /// Id of the arena in its run: its place in the batch plus the batch's `first_arena`.
    pub fn index(&self) -> usize {
        self.index
    }
    /// Seed the arena's trials are drawn from (batch seed + id).
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// Index of the arena's map in [`ArenaBatch::layouts`](crate::ArenaBatch::layouts).
    pub fn layout(&self) -> usize {
        self.layout
    }
    /// The agent's origin: on the ground's vertical, at eye height.
    pub fn position(&self) -> Vec3 {
        self.position
    }
    /// Heading in radians (0 faces +x, positive turns right towards +z).
    pub fn yaw(&self) -> f32 {
        self.yaw
    }
    /// Centre of the target's sphere.
    pub fn target(&self) -> Vec3 {
        self.target
    }
    /// Perturbation of the current trial.
    pub fn condition(&self) -> Condition {
        self.condition
    }
    /// Target distance of the current trial (the curriculum's distance).
    pub fn target_distance(&self) -> f32 {
        self.curriculum.distance()
    }
    /// The arena's curriculum state.
    pub fn curriculum(&self) -> &Curriculum {
        &self.curriculum
    }
    /// Trial clock of the current trial, seconds.
    pub fn trial_clock(&self) -> f64 {
        self.trial_clock
    }
    /// Physics ticks of the current episode.
    pub fn episode_ticks(&self) -> u32 {
        self.episode_ticks
    }
    /// Trials finished so far.
    pub fn trials(&self) -> u64 {
        self.trials
    }
    /// Decisions stepped since the batch was built or reset (drives animated perturbations).
    pub fn decisions(&self) -> u64 {
        self.decisions
    }

    pub(crate) fn place_agent(&mut self, ctx: &StepContext, x: f32, z: f32, yaw: f32) {
        self.position = ground_point(ctx, self.layout, x, z, ctx.task.camera.eye_height);
        self.yaw = yaw;
    }

    /// Puts the agent at the start and draws a new target at the curriculum's distance
    /// (after a decision that ended a trial, [`ArenaBatch`](crate::ArenaBatch) calls it once
    /// the ended trial's last view has been rendered, if anyone wants that view).
    pub(crate) fn start_trial(&mut self, ctx: &StepContext) {
        let task = ctx.task;
        let d = self.curriculum.distance();
        let lateral = self.rng.random_range(-1.0f32..=1.0) * task.target_lateral_fraction * d;
        self.position = ground_point(
            ctx,
            self.layout,
            task.start.x,
            task.start.y,
            task.camera.eye_height,
        );
        self.yaw = task.start_yaw_deg.to_radians();
        self.target = ground_point(
            ctx,
            self.layout,
            task.start.x + d,
            task.start.y + lateral,
            task.body.target_height,
        );
        self.trial_clock = 0.0;
        self.episode_ticks = 0;
        self.episode_decisions = 0;
        self.episode_return = 0.0;
        self.condition = ctx.conditions.condition_for(self.index, self.trials);
    }

    /// One decision: `decision_period` ticks of motion, sensing and clock, then scoring, then
    /// the end of the trial if it ended (the curriculum learns of it; the arena stays where the
    /// trial ended until [`Arena::start_trial`]). `action` is finite (the batch checked it).
    pub(crate) fn decide(&mut self, ctx: &StepContext, action: [f32; 3]) -> DecisionResult {
        let task = ctx.task;
        let [strafe, ahead, turn] = action.map(|a| a.clamp(-1.0, 1.0));
        let dt = task.tick_seconds;
        let world = &ctx.worlds[self.layout];
        let relief = &ctx.layouts[self.layout].relief;
        let yaw_step = turn * task.yaw_speed_deg.to_radians() * dt;
        let start = ground_point(ctx, self.layout, task.start.x, task.start.y, 0.0);

        // Phase 1: integrate the ticks of this decision.
        let mut success = false;
        let mut timed_out = false;
        let mut truncated = false;
        for _ in 0..task.decision_period {
            self.yaw = wrap_angle(self.yaw + yaw_step);
            let desired =
                (right(self.yaw) * strafe + forward(self.yaw) * ahead) * (task.move_speed * dt);
            if desired != Vec3::ZERO {
                let moved = world.move_agent(self.position, desired);
                self.position = Vec3::new(
                    moved.x,
                    relief.height_at(moved.x, moved.z) + task.camera.eye_height,
                    moved.z,
                );
            }
            self.episode_ticks += 1;

            if touches_target(&task.body, self.position, self.target) {
                success = true;
                break;
            }
            let near = (self.position - start).with_y(0.0).length() < task.near_origin_radius;
            let seen = task.camera.sees_sphere(
                self.position,
                self.yaw,
                self.target,
                task.body.target_radius,
            );
            let rate = (1.0
                - if near { task.near_origin_slowdown } else { 0.0 }
                - if seen { task.in_view_slowdown } else { 0.0 })
            .max(0.0);
            self.trial_clock += f64::from(dt) * f64::from(rate);
            // 0.02 is not exact in f32: 250 ticks sum to 4.9999999 s. A relative margin of 1e-6
            // absorbs that and stays far below one tick.
            if self.trial_clock >= f64::from(task.trial_timeout_seconds) * (1.0 - 1e-6) {
                timed_out = true;
                break;
            }
            if self.episode_ticks >= task.max_episode_ticks {
                truncated = true;
                break;
            }
        }

        // Phase 2: score the decision.
        let reward = if success {
            task.success_reward
        } else {
            task.step_reward
        };
        self.episode_return += reward;
        self.episode_decisions += 1;
        self.decisions += 1;

        // Phase 3: end the trial and teach the curriculum (the next trial starts apart).
        let terminated = success || timed_out;
        let mut finished = None;
        if terminated || truncated {
            finished = Some((self.episode_return, self.episode_decisions));
            self.curriculum.record(ctx.curriculum, success);
            self.trials += 1;
        }
        DecisionResult {
            reward,
            terminated,
            truncated,
            success,
            finished,
        }
    }
}

fn ground_point(ctx: &StepContext, layout: usize, x: f32, z: f32, above: f32) -> Vec3 {
    Vec3::new(x, ctx.layouts[layout].relief.height_at(x, z) + above, z)
}

/// Keeps the heading in (-pi, pi] so that hours of turning lose no precision.
fn wrap_angle(a: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    if a > PI {
        a - TAU
    } else if a <= -PI {
        a + TAU
    } else {
        a
    }
}
