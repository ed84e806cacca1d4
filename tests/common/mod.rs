//! Helpers shared by the integration tests.
#![allow(dead_code)]

pub mod process;

use forage_sim::camera::{forward, right};
use forage_sim::{Arena, ArenaBatch, BatchConfig, StepBuffers};

/// A batch built from `config`, which the test knows to be valid.
pub fn batch(config: BatchConfig) -> ArenaBatch {
    ArenaBatch::new(config).expect("test config is valid")
}

/// The action that walks straight at the arena's target at full speed without turning:
/// the direction expressed in the agent's frame (strafe, forward).
pub fn walk_to_target(arena: &Arena) -> [f32; 3] {
    let to = (arena.target() - arena.position()).with_y(0.0).normalize();
    let (s, f) = (to.dot(right(arena.yaw())), to.dot(forward(arena.yaw())));
    let scale = 1.0 / s.abs().max(f.abs());
    [s * scale, f * scale, 0.0]
}

/// The action that walks straight away from the target.
pub fn walk_away(arena: &Arena) -> [f32; 3] {
    let [s, f, _] = walk_to_target(arena);
    [-s, -f, 0.0]
}

/// Steps one decision and returns the outputs.
pub fn step(batch: &mut ArenaBatch, actions: &[[f32; 3]], out: &mut StepBuffers) {
    batch
        .step(actions, &mut out.as_outputs())
        .expect("valid step");
}
