//! The per-arena distance curriculum, driven by a scripted run of successes and failures.

mod common;

use std::collections::VecDeque;

use common::{batch, step, walk_away, walk_to_target};
use forage_sim::{BatchConfig, CurriculumConfig, CurriculumMode, StepBuffers};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Plays `trials` trials in a one-arena batch, succeeding where `plan` says so (walking to the
/// target) and failing otherwise (walking away until the clock runs out). Returns the target
/// distance of every trial, first to last.
fn play(mode: CurriculumMode, plan: &[bool]) -> Vec<f32> {
    let mut b = batch(BatchConfig {
        num_arenas: 1,
        curriculum: mode,
        ..BatchConfig::default()
    });
    let mut out = StepBuffers::new(1);
    let mut distances = vec![b.arenas()[0].target_distance()];
    for (trial, &succeed) in plan.iter().enumerate() {
        loop {
            let arena = &b.arenas()[0];
            let action = if succeed {
                walk_to_target(arena)
            } else {
                walk_away(arena)
            };
            step(&mut b, &[action], &mut out);
            if out.done(0) {
                assert_eq!(
                    out.success[0] == 1,
                    succeed,
                    "trial {trial} went against the plan"
                );
                break;
            }
        }
        distances.push(b.arenas()[0].target_distance());
    }
    distances.pop();
    distances
}

/// The rule, written independently: the last 15 trials since the distance last grew, a mean
/// of at least 0.7 over a full window grows it by 0.05, up to 5.
fn expected(plan: &[bool]) -> Vec<f32> {
    let mut steps = 0;
    let mut window = VecDeque::new();
    let mut out = Vec::new();
    for &success in plan {
        out.push((1.0 + 0.05 * steps as f32).min(5.0));
        window.push_back(success);
        if window.len() > 15 {
            window.pop_front();
        }
        let wins = window.iter().filter(|s| **s).count();
        if window.len() == 15 && wins * 10 >= 15 * 7 {
            steps += 1;
            window.clear();
        }
    }
    out
}

#[test]
fn distance_grows_by_a_twentieth_exactly_when_the_fifteen_trial_rule_says() {
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    // 75% successes: windows land on both sides of 0.7 (11 of 15 grows, 10 does not).
    let plan: Vec<bool> = (0..160).map(|_| rng.random_bool(0.75)).collect();
    let got = play(CurriculumMode::default(), &plan);
    let want = expected(&plan);
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert!(
            (g - w).abs() < 1e-5,
            "trial {i}: distance {g}, rule says {w}"
        );
    }
    let grown = (want.last().unwrap() - 1.0) / 0.05;
    assert!(
        grown >= 3.0,
        "the plan should grow the distance several times, grew {grown}"
    );
    // ...and hold it on some windows too: not every block of 15 passed.
    assert!(grown < (plan.len() / 15) as f32);
}

#[test]
fn ten_of_fifteen_never_grows_eleven_of_fifteen_does() {
    let ten: Vec<bool> = (0..45).map(|i| i % 3 != 0).collect();
    assert!(play(CurriculumMode::default(), &ten)
        .iter()
        .all(|d| *d == 1.0));
    let mut eleven = vec![false; 4];
    eleven.extend([true; 11]);
    eleven.push(true);
    let d = play(CurriculumMode::default(), &eleven);
    assert_eq!(d[14], 1.0);
    assert!((d[15] - 1.05).abs() < 1e-6, "{d:?}");
}

#[test]
fn evaluation_mode_never_moves_the_distance() {
    let plan = vec![true; 40];
    let d = play(CurriculumMode::Evaluation { distance: 2.5 }, &plan);
    assert!(d.iter().all(|d| *d == 2.5), "{d:?}");
}

#[test]
fn arenas_keep_their_own_curriculum() {
    let mode = CurriculumMode::Training(CurriculumConfig::default());
    let mut b = batch(BatchConfig {
        num_arenas: 2,
        curriculum: mode,
        ..BatchConfig::default()
    });
    let mut out = StepBuffers::new(2);
    // Arena 0 always succeeds, arena 1 always fails.
    let mut trials = [0u64; 2];
    while trials[0] < 30 {
        let actions = [walk_to_target(&b.arenas()[0]), walk_away(&b.arenas()[1])];
        step(&mut b, &actions, &mut out);
        for (i, count) in trials.iter_mut().enumerate() {
            *count += u64::from(out.done(i));
        }
    }
    assert!((b.arenas()[0].target_distance() - 1.10).abs() < 1e-6);
    assert_eq!(b.arenas()[1].target_distance(), 1.0);
}
