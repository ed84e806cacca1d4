//! Collision of the agent with the static scene: a kinematic capsule swept through a rapier
//! world by shape casts.
//!
//! Why one static world shared by every arena rather than a world per arena: the map is the
//! same in every arena, only the agent and the target differ. Trunks and walls go once into a
//! rapier world whose BVH is built at start and never changes; each arena sweeps its agent
//! through that world with read-only queries, so all arenas step in parallel with no locking,
//! and a 4096-arena batch holds one copy of the map. `benches/physics.rs` (group `layout`)
//! measures it against a world per arena stepped by rapier's `PhysicsPipeline`.
//!
//! Why a slide loop of our own over the query pipeline's `cast_shape` rather than rapier's
//! `KinematicCharacterController`: pressed head-on against a wall, the controller drifted
//! sideways (3.7 units in one tick at 10 units a tick) and crept into thin walls, which
//! `tests/collisions.rs` catches. Here every translation is the exact time of impact of a sweep
//! minus a skin, so the capsule can never end a tick deeper in an obstacle than it began, at
//! any speed or time step.
//!
//! The ground is the [`Relief`](crate::scene::Relief) height field, which the agent follows
//! exactly: with gentle hills and no jumping, a ground collider would only add shape casts.

use glam::Vec3;
use rapier3d::parry::query::ShapeCastOptions;
use rapier3d::prelude::{
    Capsule, ColliderBuilder, EventHandler, PhysicsHooks, PhysicsWorld, Pose, QueryFilter,
};
use serde::{Deserialize, Serialize};

use crate::scene::{SceneLayout, Wall};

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

/// Gap the sweep leaves between the capsule and what it hits, so that the next sweep starts
/// outside the obstacle.
const SKIN: f32 = 1.0e-3;

/// Sweeps per tick: the first move, then up to two slides along what it hit (a corner).
const MAX_SWEEPS: usize = 3;

/// The fixed colliders of one map and the agent's shape.
pub struct StaticWorld {
    world: PhysicsWorld,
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
        // The walls enclose the map, so their inner faces are all the agent can meet: half
        // spaces, whose sweeps are exact. A box thousands of units long is not: the GJK sweep
        // of a capsule against it stopped 0.17 units late (its error scales with the shape).
        for wall in &layout.walls {
            let inward = inward_normal(wall, layout);
            let face = wall.centre + inward * wall.half_extents.dot(inward.abs());
            world.insert_collider(
                ColliderBuilder::halfspace(rapier3d::na::Unit::new_unchecked(inward)).translation(face),
                None,
            );
        }
        // One collision pass builds the broad phase's BVH; nothing moves in this world after.
        world.detect_collisions(&() as &dyn PhysicsHooks, &() as &dyn EventHandler);
        StaticWorld {
            world,
            agent_shape: Capsule::new_y(body.agent_half_height, body.agent_radius),
        }
    }

    /// Moves an agent whose capsule is centred at `position` by `desired` (horizontal), sliding
    /// along whatever it touches; returns the new centre.
    pub fn move_agent(&self, position: Vec3, desired: Vec3) -> Vec3 {
        let queries = self
            .world
            .query_pipeline_with_filter(QueryFilter::default().exclude_sensors());
        let mut position = position;
        let mut remaining = desired;
        for _ in 0..MAX_SWEEPS {
            let length = remaining.length();
            if length <= 1.0e-7 {
                break;
            }
            let direction = remaining / length;
            let hit = queries.cast_shape(
                &Pose::from_translation(position),
                direction,
                &self.agent_shape,
                ShapeCastOptions {
                    max_time_of_impact: length,
                    target_distance: 0.0,
                    stop_at_penetration: true,
                    compute_impact_geometry_on_penetration: true,
                },
            );
            let Some((_, hit)) = hit else {
                position += remaining;
                break;
            };
            let travel = (hit.time_of_impact - SKIN).max(0.0);
            position += direction * travel;
            // Slide: keep the part of what is left that does not push into the obstacle.
            let normal = hit.normal1.with_y(0.0).normalize_or_zero();
            remaining = direction * (length - travel);
            let into = remaining.dot(normal);
            if into < 0.0 {
                remaining -= normal * into;
            }
        }
        position
    }

    /// Number of colliders (trunks and walls).
    pub fn collider_count(&self) -> usize {
        self.world.colliders.len()
    }
}

/// The unit normal of `wall`'s face towards the middle of the map.
fn inward_normal(wall: &Wall, layout: &SceneLayout) -> Vec3 {
    let middle: Vec3 = layout.walls.iter().map(|w| w.centre).sum::<Vec3>() / 4.0;
    let to_middle = (middle - wall.centre).with_y(0.0);
    // The wall's thin axis is the one it faces along.
    if wall.half_extents.x < wall.half_extents.z {
        Vec3::X * to_middle.x.signum()
    } else {
        Vec3::Z * to_middle.z.signum()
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
        let p = world.move_agent(Vec3::new(0.0, 0.5, 0.0), Vec3::new(0.03, 0.0, 0.0));
        assert!((p - Vec3::new(0.03, 0.5, 0.0)).length() < 1e-6, "{p}");
    }
}
