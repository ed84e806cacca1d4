//! Trunks and walls stop the agent; it never leaves the walled area; nothing tunnels.

mod common;

use common::{batch, step};
use forage_sim::scene::SceneConfig;
use forage_sim::{BatchConfig, CurriculumMode, StepBuffers, TaskConfig};
use glam::{Vec2, Vec3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Trials that never time out, so a test can walk as long as it likes.
fn endless_task() -> TaskConfig {
    TaskConfig {
        trial_timeout_seconds: 1.0e7,
        max_episode_ticks: u32::MAX,
        ..TaskConfig::default()
    }
}

fn boxed_in(half: f32, thickness: f32, trees: usize) -> SceneConfig {
    SceneConfig {
        tree_count: trees,
        tree_radius: half,
        tree_spacing: 1.0,
        clearing_min: Vec2::new(-1.0, -1.0),
        clearing_max: Vec2::new(1.5, 1.0),
        wall_x: Vec2::new(-half, half),
        wall_z: Vec2::new(-half, half),
        wall_thickness: thickness,
        ..SceneConfig::default()
    }
}

#[test]
fn a_wall_stops_the_agent_where_its_capsule_meets_the_face() {
    let task = TaskConfig {
        start_yaw_deg: 90.0, // facing +z, the target (at x = 1) passes 1 unit aside
        ..endless_task()
    };
    let mut b = batch(BatchConfig {
        num_arenas: 1,
        task,
        scene: boxed_in(4.0, 10.0, 0),
        curriculum: CurriculumMode::Evaluation { distance: 1.0 },
        ..BatchConfig::default()
    });
    let mut out = StepBuffers::new(1);
    for _ in 0..100 {
        step(&mut b, &[[0.0, 1.0, 0.0]], &mut out);
        assert!(!out.done(0));
    }
    let p = b.arenas()[0].position();
    // Face at z = 4, capsule radius 0.25, controller skin 0.01.
    assert!((3.70..=3.75).contains(&p.z), "stopped at {p}");
    assert!(p.x.abs() < 1e-4, "slid sideways to {p}");
}

#[test]
fn a_thin_wall_stops_an_agent_moving_ten_units_a_tick() {
    let task = TaskConfig {
        start_yaw_deg: 90.0,
        move_speed: 500.0,
        ..endless_task()
    };
    let scene = SceneConfig {
        tree_count: 0,
        wall_z: Vec2::new(-50.0, 2.0),
        wall_thickness: 0.02,
        ..SceneConfig::default()
    };
    let mut b = batch(BatchConfig {
        num_arenas: 1,
        task,
        scene,
        curriculum: CurriculumMode::Evaluation { distance: 1.0 },
        ..BatchConfig::default()
    });
    let mut out = StepBuffers::new(1);
    for _ in 0..10 {
        step(&mut b, &[[0.0, 1.0, 0.0]], &mut out);
        let z = b.arenas()[0].position().z;
        assert!(z <= 2.0 - 0.25, "tunnelled to z = {z}");
    }
    assert!(b.arenas()[0].position().z > 1.7);
}

#[test]
fn a_trunk_stops_an_agent_walking_into_it() {
    let mut b = batch(BatchConfig {
        num_arenas: 1,
        task: endless_task(),
        ..BatchConfig::default()
    });
    let tree = *b.layouts()[0]
        .trees
        .iter()
        .min_by(|a, b| a.base.length().total_cmp(&b.base.length()))
        .unwrap();
    let axis = Vec2::new(tree.base.x, tree.base.z);
    let away = (-axis).normalize();
    let from = axis + away * 3.0;
    let yaw = (-away.y).atan2(-away.x);
    b.place_agent(0, from.x, from.y, yaw);
    let contact = tree.trunk_radius + b.config().task.body.agent_radius;
    let mut out = StepBuffers::new(1);
    let mut closest = f32::INFINITY;
    for _ in 0..60 {
        step(&mut b, &[[0.0, 1.0, 0.0]], &mut out);
        let p = b.arenas()[0].position();
        let d = Vec2::new(p.x, p.z).distance(axis);
        assert!(d >= contact - 1e-3, "inside the trunk: {d} < {contact}");
        closest = closest.min(d);
    }
    // Head-on against a round, frictionless trunk the agent stops at its surface and then,
    // the balance being unstable, slides around it; walking through it would pass the axis.
    assert!(
        closest <= contact + 0.01,
        "never reached the trunk: {closest}"
    );
}

#[test]
fn random_walks_in_a_dense_walled_forest_never_pass_a_trunk_or_a_wall() {
    let half = 8.0;
    let n = 8;
    let mut b = batch(BatchConfig {
        num_arenas: n,
        seed: 3,
        task: TaskConfig {
            // One unit a tick: twice the capsule's width, so only sweeping can stop it.
            move_speed: 50.0,
            yaw_speed_deg: 90.0,
            ..endless_task()
        },
        scene: boxed_in(half, 1.0, 60),
        curriculum: CurriculumMode::Evaluation { distance: 1.0 },
        ..BatchConfig::default()
    });
    let trees = b.layouts()[0].trees.clone();
    assert!(
        trees.len() > 30,
        "dense forest expected, got {}",
        trees.len()
    );
    let radius = b.config().task.body.agent_radius;
    // Never past the contact surface, beyond float rounding.
    let limit = half - radius + 1e-4;
    let mut rng = Pcg64Mcg::seed_from_u64(99);
    let mut out = StepBuffers::new(n);
    let mut actions = vec![[0.0f32; 3]; n];
    let mut touched_walls = 0;
    for k in 0..20_000 {
        if k % 20 == 0 {
            for a in &mut actions {
                *a = std::array::from_fn(|_| rng.random_range(-1.0..=1.0));
            }
        }
        step(&mut b, &actions, &mut out);
        for arena in b.arenas() {
            let p: Vec3 = arena.position();
            assert!(
                p.x.abs() <= limit && p.z.abs() <= limit,
                "left the walls: {p}"
            );
            touched_walls += usize::from(p.x.abs() > limit - 0.05 || p.z.abs() > limit - 0.05);
            for t in &trees {
                let d = Vec2::new(p.x - t.base.x, p.z - t.base.z).length();
                assert!(d >= t.trunk_radius + radius - 1e-4, "inside a trunk at {p}");
            }
        }
    }
    assert!(
        touched_walls > 0,
        "the walk never reached a wall: the test proves nothing"
    );
}
