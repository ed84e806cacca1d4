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
//! `tests/collisions.rs` catches. Here each tick sweeps the capsule along its motion, stops it
//! a skin short of the first hit, slides the rest along the surface (at most three sweeps),
//! and, on ticks that touched something, pushes it back out to the skin with a distance query
//! (GJK sweeps have a tolerance that otherwise lets a grazing capsule creep in by millimetres).
//! A whole motion is swept, so no speed or time step tunnels.
//!
//! The ground is the [`Relief`](crate::scene::Relief) height field, which the agent follows
//! exactly: with gentle hills and no jumping, a ground collider would only add shape casts.

use glam::Vec3;
use rapier3d::parry::bounding_volume::BoundingVolume;
use rapier3d::parry::query::ShapeCastOptions;
use rapier3d::prelude::{
    Capsule, ColliderBuilder, EventHandler, PhysicsHooks, PhysicsWorld, Pose, QueryFilter,
    QueryPipeline, Shape,
};
use serde::{Deserialize, Serialize};

use crate::scene::{SceneLayout, Tree};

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
const SKIN: f32 = 0.01;

/// Sweeps per tick: the first move, then up to two slides along what it hit (a corner).
const MAX_SWEEPS: usize = 3;

/// Longest wall collider; longer walls are split.
const WALL_SEGMENT: f32 = 20.0;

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
            world.insert_collider(trunk_collider(tree), None);
        }
        // A box thousands of units long sweeps badly: the GJK sweep of the capsule against it
        // stopped 0.17 units late (its error scales with the shape). Walls go in as segments
        // no longer than WALL_SEGMENT, which sweep exactly and which the BVH never visits
        // unless the agent is near them (half spaces, exact too, have unbounded boxes that
        // every query visits: 35% slower).
        for wall in &layout.walls {
            let long = if wall.half_extents.x > wall.half_extents.z {
                Vec3::X
            } else {
                Vec3::Z
            };
            let length = 2.0 * wall.half_extents.dot(long);
            let pieces = (length / WALL_SEGMENT).ceil().max(1.0) as usize;
            let piece = length / pieces as f32;
            let half = wall.half_extents - long * (wall.half_extents.dot(long) - piece * 0.5);
            for i in 0..pieces {
                let centre = wall.centre + long * (-0.5 * length + (i as f32 + 0.5) * piece);
                world.insert_collider(
                    ColliderBuilder::cuboid(half.x, half.y, half.z).translation(centre),
                    None,
                );
            }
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
        let mut touched = false;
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
            touched = true;
            position += direction * travel;
            // Slide: keep the part of what is left that does not push into the obstacle.
            let normal = hit.normal1.with_y(0.0).normalize_or_zero();
            remaining = direction * (length - travel);
            let into = remaining.dot(normal);
            if into < 0.0 {
                remaining -= normal * into;
            }
        }
        if touched {
            position = self.keep_skin(&queries, position);
        }
        position
    }

    /// Pushes a capsule that ends a tick closer than [`SKIN`] to an obstacle back out to it.
    ///
    /// Sweeps are GJK iterations with a tolerance: sliding along a wall, a capsule grazing it
    /// crept 3 mm in over 20,000 decisions. A distance query after any tick that touched
    /// something removes the drift; a tick that touched nothing skips it.
    fn keep_skin(&self, queries: &QueryPipeline, mut position: Vec3) -> Vec3 {
        for _ in 0..2 {
            let pose = Pose::from_translation(position);
            let reach = self.agent_shape.compute_aabb(&pose).loosened(SKIN);
            let mut pushed = false;
            for (_, collider) in queries.intersect_aabb_conservative(reach) {
                let Ok(Some(contact)) = rapier3d::parry::query::contact(
                    &pose,
                    &self.agent_shape,
                    collider.position(),
                    collider.shape(),
                    SKIN,
                ) else {
                    continue;
                };
                if contact.dist < SKIN {
                    // normal1 points from the agent into the obstacle.
                    let out = -contact.normal1.with_y(0.0).normalize_or_zero();
                    position += out * (SKIN - contact.dist);
                    pushed = true;
                }
            }
            if !pushed {
                break;
            }
        }
        position
    }

    /// Number of colliders (trunks and walls).
    pub fn collider_count(&self) -> usize {
        self.world.colliders.len()
    }
}

/// The collider of a tree's trunk: an upright cylinder standing on the tree's base.
pub fn trunk_collider(tree: &Tree) -> ColliderBuilder {
    let half = tree.trunk_height * 0.5;
    ColliderBuilder::cylinder(half, tree.trunk_radius).translation(tree.base + Vec3::Y * half)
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
        assert!(world.collider_count() > layout.trees.len() + 4);
        let p = world.move_agent(Vec3::new(0.0, 0.5, 0.0), Vec3::new(0.03, 0.0, 0.0));
        assert!((p - Vec3::new(0.03, 0.5, 0.0)).length() < 1e-6, "{p}");
    }
}
