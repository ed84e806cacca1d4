//! Rewards, success, the trial clock and its slow-downs, truncation.

mod common;

use common::{batch, step};
use forage_sim::{BatchConfig, CurriculumMode, StepBuffers, TaskConfig};

fn eval_at(distance: f32, num_arenas: usize, task: TaskConfig) -> BatchConfig {
    BatchConfig {
        num_arenas,
        seed: 7,
        curriculum: CurriculumMode::Evaluation { distance },
        task,
        ..BatchConfig::default()
    }
}

#[test]
#[allow(clippy::needless_range_loop)] // i indexes five parallel buffers
fn walking_straight_reaches_a_target_at_one_and_pays_twenty_on_that_decision() {
    let task = TaskConfig::default();
    let n = 16;
    let mut b = batch(eval_at(1.0, n, task.clone()));
    let targets: Vec<_> = b.arenas().iter().map(|a| a.target()).collect();
    // The lateral offsets differ by seed and stay within 0.5 d.
    assert!(targets.iter().all(|t| t.z.abs() <= 0.5 && t.x == 1.0));
    assert!(targets.windows(2).any(|w| w[0].z != w[1].z));

    // Where the capsule (radius 0.25) first touches the sphere (0.3) walking along +x at
    // 1.5 * 0.02 = 0.03 units a tick: the first tick k with (1 - 0.03 k)^2 + z^2 <= 0.55^2.
    let expected: Vec<u32> = targets
        .iter()
        .map(|t| {
            let k = (1u32..)
                .find(|&k| {
                    let dx = t.x - 0.03 * k as f32;
                    dx * dx + t.z * t.z <= 0.55 * 0.55
                })
                .unwrap();
            k.div_ceil(task.decision_period)
        })
        .collect();

    let mut out = StepBuffers::new(n);
    let mut finished = vec![None; n];
    for decision in 1..=30u32 {
        step(&mut b, &vec![[0.0, 1.0, 0.0]; n], &mut out);
        for i in 0..n {
            if finished[i].is_some() {
                continue;
            }
            if out.success[i] == 1 {
                assert_eq!(out.rewards[i], 20.0, "arena {i}");
                assert_eq!(out.terminated[i], 1);
                assert_eq!(out.truncated[i], 0);
                assert_eq!(out.episode_length[i], decision);
                assert_eq!(out.episode_return[i], 20.0 - (decision - 1) as f32);
                // The arena has already restarted at the origin for its next trial.
                let restarted = &b.arenas()[i];
                assert_eq!(restarted.trials(), 1);
                assert_eq!(restarted.position(), glam::Vec3::new(0.0, 0.5, 0.0));
                assert_eq!(restarted.trial_clock(), 0.0);
                finished[i] = Some(decision);
            } else {
                assert_eq!(out.rewards[i], -1.0, "arena {i} decision {decision}");
                assert_eq!(out.terminated[i] + out.truncated[i], 0);
            }
        }
    }
    let finished: Vec<u32> = finished
        .into_iter()
        .map(|f| f.expect("every arena reached its target"))
        .collect();
    assert_eq!(finished, expected);
}

/// Stands still for up to `limit` decisions and returns the decision the trial ended on and
/// whether it was a timeout (terminated) or the tick cap (truncated).
fn stand_still(task: TaskConfig, limit: u32) -> (u32, bool, bool, f32) {
    let mut b = batch(eval_at(1.0, 1, task));
    let mut out = StepBuffers::new(1);
    for decision in 1..=limit {
        step(&mut b, &[[0.0, 0.0, 0.0]], &mut out);
        assert_eq!(out.success[0], 0);
        if out.done(0) {
            assert_eq!(out.episode_length[0], decision);
            return (
                decision,
                out.terminated[0] == 1,
                out.truncated[0] == 1,
                out.episode_return[0],
            );
        }
    }
    panic!("no end within {limit} decisions");
}

#[test]
fn standing_still_with_no_slowdown_times_out_after_fifty_decisions() {
    let task = TaskConfig {
        near_origin_slowdown: 0.0,
        in_view_slowdown: 0.0,
        ..TaskConfig::default()
    };
    assert_eq!(stand_still(task, 2000), (50, true, false, -50.0));
}

#[test]
fn near_the_origin_facing_away_the_clock_runs_at_half_speed() {
    // Facing -x, the target (at x = 1) is behind: only the near-origin slow-down applies.
    let task = TaskConfig {
        start_yaw_deg: 180.0,
        ..TaskConfig::default()
    };
    assert_eq!(stand_still(task, 2000), (100, true, false, -100.0));
}

#[test]
fn target_in_view_alone_halves_the_clock() {
    // No near-origin zone: only the in-view slow-down applies (the target is ahead).
    let task = TaskConfig {
        near_origin_radius: 0.0,
        ..TaskConfig::default()
    };
    assert_eq!(stand_still(task, 2000), (100, true, false, -100.0));
}

#[test]
fn both_slowdowns_stop_the_clock_and_the_tick_cap_truncates() {
    let task = TaskConfig::default();
    // 5000 ticks of 5 per decision.
    assert_eq!(stand_still(task, 2000), (1000, false, true, -1000.0));
}

#[test]
fn other_decision_periods_scale_the_timeout() {
    let task = TaskConfig {
        near_origin_slowdown: 0.0,
        in_view_slowdown: 0.0,
        decision_period: 2,
        ..TaskConfig::default()
    };
    // 5 s / (2 x 0.02 s) = 125 decisions.
    assert_eq!(stand_still(task, 2000).0, 125);
}

#[test]
fn leaving_the_origin_with_the_target_behind_runs_the_clock_at_full_speed() {
    // Facing away from the target (out of view) and walking forward at 0.03 units a tick.
    let task = TaskConfig {
        start_yaw_deg: 180.0,
        ..TaskConfig::default()
    };
    let mut b = batch(eval_at(1.0, 1, task));
    let mut out = StepBuffers::new(1);
    let mut ended = None;
    for decision in 1..=200u32 {
        step(&mut b, &[[0.0, 1.0, 0.0]], &mut out);
        if out.done(0) {
            ended = Some(decision);
            break;
        }
    }
    // Ticks 1..=16 end within 0.5 of the origin (0.48 units): 16 half ticks; then full ticks
    // until 5 s: 250 - 8 = 242 more ticks, 258 in all = decision 52 (ceil(258 / 5)).
    assert_eq!(ended, Some(52));
}

#[test]
fn a_held_end_stays_where_the_trial_ended_until_the_next_trial_starts() {
    let n = 8;
    let (mut held, mut plain) = (
        batch(eval_at(1.0, n, TaskConfig::default())),
        batch(eval_at(1.0, n, TaskConfig::default())),
    );
    let start = held.arenas()[0].position();
    let (mut out, mut plain_out) = (StepBuffers::new(n), StepBuffers::new(n));
    let mut ended_seen = 0;
    for _ in 0..40 {
        let actions: Vec<[f32; 3]> = held.arenas().iter().map(common::walk_to_target).collect();
        let ended = held
            .step_holding_ends(&actions, &mut out.as_outputs())
            .unwrap();
        assert_eq!(ended, (0..n).any(|i| out.done(i)));
        for i in (0..n).filter(|&i| out.done(i)) {
            let arena = &held.arenas()[i];
            // At the target, not back at the start.
            assert!(out.success[i] == 1, "arena {i} walked to its target");
            assert!(
                (arena.position() - start).length() > 0.3,
                "arena {i} is held"
            );
            assert!((arena.position() - arena.target()).length() < 0.6);
            ended_seen += 1;
        }
        held.start_held_trials(&mut out.as_outputs());
        for i in (0..n).filter(|&i| out.done(i)) {
            assert_eq!(held.arenas()[i].position(), start, "arena {i} starts again");
        }
        // The two halves together are `step`: the same arenas, the same columns.
        plain.step(&actions, &mut plain_out.as_outputs()).unwrap();
        assert_eq!(held.state(), plain.state());
        assert_eq!(out.columns(), plain_out.columns());
    }
    assert!(ended_seen >= n, "{ended_seen} trials ended");
}
