//! Physics-and-rules throughput (`cargo bench --bench physics`).
//!
//! - `batch_step`: one decision of every arena of an [`ArenaBatch`], random actions, the
//!   default scene (160 trees), by arena count and thread count. Throughput is decisions.
//! - `layout`: why the batch shares one immutable rapier world: 64 arenas, one decision
//!   (5 ticks) each, through the batch's sweep against the shared world, against a rapier
//!   world per arena (same trunks and walls, a dynamic capsule with locked rotations driven by
//!   `set_linvel`) stepped by `PhysicsPipeline`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use forage_sim::scene::{SceneConfig, SceneLayout};
use forage_sim::{ArenaBatch, BatchConfig, StepBuffers};
use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rapier3d::prelude::*;
use std::time::Duration;

fn random_actions(n: usize, sets: usize) -> Vec<[f32; 3]> {
    let mut rng = Pcg64Mcg::seed_from_u64(3);
    (0..n * sets)
        .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..=1.0)))
        .collect()
}

fn batch_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("batch_step");
    group
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500));
    for n in [1usize, 64, 1024] {
        for threads in [1usize, 2] {
            let mut batch = ArenaBatch::new(BatchConfig {
                num_arenas: n,
                threads,
                ..BatchConfig::default()
            })
            .unwrap();
            let actions = random_actions(n, 16);
            let mut out = StepBuffers::new(n);
            let mut k = 0;
            group.throughput(Throughput::Elements(n as u64));
            group.bench_function(BenchmarkId::new(format!("threads{threads}"), n), |b| {
                b.iter(|| {
                    let set = &actions[(k % 16) * n..][..n];
                    batch.step(set, &mut out.as_outputs()).unwrap();
                    k += 1;
                })
            });
        }
    }
    group.finish();
}

/// A world per arena, as a straightforward port of the Unity scene would have it.
struct DynamicArena {
    world: PhysicsWorld,
    agent: RigidBodyHandle,
    yaw: f32,
}

impl DynamicArena {
    fn new(layout: &SceneLayout) -> Self {
        let mut world = PhysicsWorld::new();
        world.integration_parameters.dt = 0.02;
        for tree in &layout.trees {
            world.insert_collider(forage_sim::physics::trunk_collider(tree), None);
        }
        world.insert_collider(
            ColliderBuilder::cuboid(3000.0, 0.1, 3000.0).translation(Vec3::new(0.0, -0.1, 0.0)),
            None,
        );
        let body = RigidBodyBuilder::dynamic()
            .translation(Vec3::new(0.0, 0.5, 0.0))
            .lock_rotations()
            .gravity_scale(0.0);
        let (agent, _) = world.insert(body, ColliderBuilder::capsule_y(0.15, 0.25));
        DynamicArena {
            world,
            agent,
            yaw: 0.0,
        }
    }

    fn decide(&mut self, action: [f32; 3]) {
        for _ in 0..5 {
            self.yaw += action[2] * 10f32.to_radians() * 0.02;
            let (f, r) = (
                Vec3::new(self.yaw.cos(), 0.0, self.yaw.sin()),
                Vec3::new(-self.yaw.sin(), 0.0, self.yaw.cos()),
            );
            self.world.bodies[self.agent].set_linvel((r * action[0] + f * action[1]) * 1.5, true);
            self.world.step();
        }
    }
}

fn layout(c: &mut Criterion) {
    let n = 64;
    let mut group = c.benchmark_group("layout");
    group
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500));
    group.throughput(Throughput::Elements(n as u64));
    let actions = random_actions(n, 16);

    let mut batch = ArenaBatch::new(BatchConfig {
        num_arenas: n,
        ..BatchConfig::default()
    })
    .unwrap();
    let mut out = StepBuffers::new(n);
    let mut k = 0;
    group.bench_function("shared_world_sweep", |b| {
        b.iter(|| {
            batch
                .step(&actions[(k % 16) * n..][..n], &mut out.as_outputs())
                .unwrap();
            k += 1;
        })
    });

    let map = SceneLayout::generate(&SceneConfig::default(), 0);
    let mut arenas: Vec<DynamicArena> = (0..n).map(|_| DynamicArena::new(&map)).collect();
    let mut k = 0;
    group.bench_function("world_per_arena_dynamic_body", |b| {
        b.iter(|| {
            for (arena, action) in arenas.iter_mut().zip(&actions[(k % 16) * n..][..n]) {
                arena.decide(*action);
            }
            k += 1;
        })
    });
    group.finish();
}

criterion_group!(benches, batch_step, layout);
criterion_main!(benches);
