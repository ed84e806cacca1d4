//! Same seed and actions, same trajectories, bit for bit, whatever the thread count.

mod common;

use common::{batch, step};
use forage_sim::{ArenaBatch, BatchConfig, Condition, ConditionSchedule, StepBuffers};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Everything observable about a batch after a step, as exact bits.
fn snapshot(b: &ArenaBatch, out: &StepBuffers) -> Vec<u64> {
    let mut v = Vec::new();
    for a in b.arenas() {
        let p = a.position();
        let t = a.target();
        v.extend(
            [p.x, p.y, p.z, a.yaw(), t.x, t.z, a.target_distance()].map(|x| u64::from(x.to_bits())),
        );
        v.extend([
            a.trial_clock().to_bits(),
            a.trials(),
            u64::from(a.episode_ticks()),
        ]);
    }
    v.extend(out.rewards.iter().map(|r| u64::from(r.to_bits())));
    v.extend(out.episode_return.iter().map(|r| u64::from(r.to_bits())));
    v.extend(out.episode_length.iter().map(|&l| u64::from(l)));
    v.extend(
        out.terminated
            .iter()
            .chain(&out.truncated)
            .chain(&out.condition)
            .map(|&x| u64::from(x)),
    );
    v
}

/// Arenas per batch: the smallest batch that `ArenaBatch` hands to its pool (two tasks of 16),
/// so the 2- and 3-thread batches really step in parallel (asserted through `threads_used`).
const N: usize = 32;

fn config(threads: usize, seed: u64) -> BatchConfig {
    BatchConfig {
        num_arenas: N,
        seed,
        threads,
        conditions: ConditionSchedule::PerTrial(vec![Condition::Normal, Condition::Fog]),
        ..BatchConfig::default()
    }
}

#[test]
fn same_seed_and_actions_agree_bit_for_bit_over_five_thousand_decisions() {
    let mut batches = [
        batch(config(1, 11)),
        batch(config(1, 11)),
        batch(config(2, 11)),
        batch(config(3, 11)),
    ];
    let used: Vec<usize> = batches.iter().map(ArenaBatch::threads_used).collect();
    assert_eq!(used, [1, 1, 2, 3], "the pools do not run");
    let mut outs: Vec<StepBuffers> = (0..batches.len()).map(|_| StepBuffers::new(N)).collect();
    let mut rng = Pcg64Mcg::seed_from_u64(1);
    let mut actions = vec![[0.0f32; 3]; N];
    let mut ended = 0;
    for k in 0..5_000 {
        // Hold each random action for a few decisions so that agents get somewhere.
        if k % 8 == 0 {
            for a in &mut actions {
                *a = std::array::from_fn(|_| rng.random_range(-1.0..=1.0));
                a[1] = a[1].abs();
            }
        }
        for (b, out) in batches.iter_mut().zip(&mut outs) {
            step(b, &actions, out);
        }
        let reference = snapshot(&batches[0], &outs[0]);
        for (i, (b, out)) in batches.iter().zip(&outs).enumerate().skip(1) {
            assert!(
                snapshot(b, out) == reference,
                "batch {i} diverged at decision {k}"
            );
        }
        ended += outs[0].terminated.iter().filter(|t| **t == 1).count();
    }
    assert!(
        ended > 100,
        "only {ended} trials ended: the run explored too little"
    );
}

#[test]
fn arena_seeds_are_base_plus_index() {
    let a = batch(config(1, 100));
    let b = batch(config(1, 95));
    // Arena 0 of seed 100 is arena 5 of seed 95.
    assert_eq!(a.arenas()[0].seed(), 100);
    assert_eq!(a.arenas()[0].target(), b.arenas()[5].target());
    assert_ne!(a.arenas()[0].target(), a.arenas()[1].target());
}

#[test]
fn reset_replays_the_same_run() {
    let mut b = batch(config(2, 4));
    assert_eq!(b.threads_used(), 2, "the pool does not run");
    let mut out = StepBuffers::new(N);
    let actions = vec![[0.3, 1.0, -0.2]; N];
    let mut first = Vec::new();
    for _ in 0..300 {
        step(&mut b, &actions, &mut out);
        first.push(snapshot(&b, &out));
    }
    b.reset();
    for (k, want) in first.iter().enumerate() {
        step(&mut b, &actions, &mut out);
        assert!(
            &snapshot(&b, &out) == want,
            "diverged after reset at decision {k}"
        );
    }
}

#[test]
fn a_saved_state_continues_exactly_through_json() {
    let config = BatchConfig {
        num_arenas: 6,
        seed: 21,
        ..BatchConfig::default()
    };
    let mut rng = Pcg64Mcg::seed_from_u64(4);
    let actions: Vec<Vec<[f32; 3]>> = (0..120)
        .map(|_| {
            (0..6)
                .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..=1.0)))
                .collect()
        })
        .collect();
    let mut a = batch(config.clone());
    let mut out = StepBuffers::new(6);
    for act in &actions[..60] {
        step(&mut a, act, &mut out);
    }
    let saved = serde_json::to_string(&a.state()).unwrap();
    let mut b = batch(config.clone());
    b.restore(serde_json::from_str(&saved).unwrap()).unwrap();
    let mut out_b = StepBuffers::new(6);
    for act in &actions[60..] {
        step(&mut a, act, &mut out);
        step(&mut b, act, &mut out_b);
        assert_eq!(snapshot(&a, &out), snapshot(&b, &out_b));
    }
    // A state of other seeds is refused, naming the arena.
    let mut other = batch(BatchConfig { seed: 22, ..config });
    let err = other
        .restore(serde_json::from_str(&saved).unwrap())
        .unwrap_err()
        .to_string();
    assert!(err.contains("arena 0 was saved with seed 21"), "{err}");
}
