//! Collision of the agent with the static scene, through rapier's kinematic character
//! controller.
//!
//! Why one static world shared by every arena rather than a world per arena: the map is the
//! same in every arena, only the agent and the target differ. Trunks and walls go once into a
//! rapier world whose BVH is built at start and never changes; each arena moves its agent with
//! [`KinematicCharacterController::move_shape`], a read-only query against that world, so all
//! arenas step in parallel with no locking, and a 4096-arena batch holds one copy of the map.
//! Measured against a world per arena stepped by the `PhysicsPipeline` (see
//! `benches/physics.rs`, group `layout`), it is several times faster. The ground is the
//! [`Relief`](crate::scene::Relief) height field, which the agent follows exactly: with gentle
//! hills and no jumping, a ground collider would only add shape casts.

use glam::Vec3;
use rapier3d::control::{CharacterLength, KinematicCharacterController};
use rapier3d::prelude::{
    Capsule, ColliderBuilder, EventHandler, PhysicsHooks, PhysicsWorld, Pose, QueryFilter,
};
use serde::{Deserialize, Serialize};

use crate::scene::SceneLayout;

/// The agent's body and the target's sensor volume.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BodyConfig {
    /// Radius of the agent's upright capsule. Default 0.25.
    pub agent_radius: f32,
    /// Half the length of the capsule's straight part. Default 0.15.
    pub agent_half_height: f32,
    /// Radius of the target's sphere. Default 0.3.
    pub target_radius: f32,
    /// Height of the target's centre above the ground. Default 0.5.
    pub target_height: f32,
}

impl Default for BodyConfig {
    fn default() -> Self {
        Self {
            agent_radius: 0.25,
            agent_half_height: 0.15,
            target_radius: 0.3,
            target_height: 0.5,
        }
    }
}

/// The fixed colliders of one map and the controller that moves agents among them.
pub struct StaticWorld {
    world: PhysicsWorld,
    controller: KinematicCharacterController,
    agent_shape: Capsule,
}

impl StaticWorld {
    /// Builds the colliders of `layout`: a cylinder per trunk, a box per wall.
    pub fn new(layout: &SceneLayout, body: &BodyConfig) -> StaticWorld {
        let mut world = PhysicsWorld::new();
        for tree in &layout.trees {
            let half = tree.trunk_height * 0.5;
            world.insert_collider(
                ColliderBuilder::cylinder(half, tree.trunk_radius)
                    .translation(tree.base + Vec3::Y * half),
                None,
            );
        }
        for wall in &layout.walls {
            world.insert_collider(
                ColliderBuilder::cuboid(
                    wall.half_extents.x,
                    wall.half_extents.y,
                    wall.half_extents.z,
                )
                .translation(wall.centre),
                None,
            );
        }
        // One collision pass builds the broad phase's BVH; nothing moves in this world after.
        world.detect_collisions(&() as &dyn PhysicsHooks, &() as &dyn EventHandler);
        let controller = KinematicCharacterController {
            up: Vec3::Y,
            offset: CharacterLength::Absolute(0.01),
            slide: true,
            autostep: None,
            snap_to_ground: None,
            ..KinematicCharacterController::default()
        };
        StaticWorld {
            world,
            controller,
            agent_shape: Capsule::new_y(body.agent_half_height, body.agent_radius),
        }
    }

    /// Moves an agent whose capsule is centred at `position` by `desired` (horizontal), sliding
    /// along whatever it touches; returns the new centre. The shape cast sweeps the whole
    /// motion, so no speed or time step can tunnel through a trunk or a wall.
    pub fn move_agent(&self, dt: f32, position: Vec3, desired: Vec3) -> Vec3 {
        let queries = self
            .world
            .query_pipeline_with_filter(QueryFilter::default().exclude_sensors());
        let movement = self.controller.move_shape(
            dt,
            &queries,
            &self.agent_shape,
            &Pose::from_translation(position),
            desired,
            |_| {},
        );
        position + movement.translation
    }

    /// Number of colliders (trunks and walls).
    pub fn collider_count(&self) -> usize {
        self.world.colliders.len()
    }
}

/// Whether the agent's capsule (centred at `agent`) touches the target sphere: the test a
/// rapier sensor runs in its narrow phase, done in closed form because the target is the one
/// per-arena object and the shared world stays immutable.
pub fn touches_target(body: &BodyConfig, agent: Vec3, target: Vec3) -> bool {
    let below = agent - Vec3::Y * body.agent_half_height;
    let above = agent + Vec3::Y * body.agent_half_height;
    let t = (target.y - below.y) / (above.y - below.y).max(f32::EPSILON);
    let closest = below.lerp(above, t.clamp(0.0, 1.0));
    closest.distance_squared(target) <= (body.agent_radius + body.target_radius).powi(2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{SceneConfig, SceneLayout};

    #[test]
    fn sensor_touch_is_the_sum_of_radii() {
        let body = BodyConfig::default();
        let agent = Vec3::new(0.0, 0.5, 0.0);
        assert!(touches_target(&body, agent, Vec3::new(0.54, 0.5, 0.0)));
        assert!(!touches_target(&body, agent, Vec3::new(0.56, 0.5, 0.0)));
        // Above the capsule's top cap the distance is measured from the cap's centre.
        assert!(!touches_target(
            &body,
            agent,
            Vec3::new(0.0, 0.5 + 0.15 + 0.56, 0.0)
        ));
    }

    #[test]
    fn free_motion_is_exact() {
        let layout = SceneLayout::generate(&SceneConfig::default(), 0);
        let world = StaticWorld::new(&layout, &BodyConfig::default());
        assert_eq!(world.collider_count(), layout.trees.len() + 4);
        let p = world.move_agent(0.02, Vec3::new(0.0, 0.5, 0.0), Vec3::new(0.03, 0.0, 0.0));
        assert!((p - Vec3::new(0.03, 0.5, 0.0)).length() < 1e-6, "{p}");
    }
}
