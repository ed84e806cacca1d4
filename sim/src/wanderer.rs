//! Seeded random actions for benchmarks, the random IPC client, snapshots and tests: an agent
//! that wanders with purpose.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Seeded random actions that wander with purpose: mostly forward, turning slowly, each held
/// for a few decisions.
pub struct Wanderer {
    rng: Pcg64Mcg,
    held: Vec<[f32; 3]>,
    decisions: u64,
}

impl Wanderer {
    /// Actions for `n` arenas from `seed`.
    pub fn new(n: usize, seed: u64) -> Wanderer {
        Wanderer {
            rng: Pcg64Mcg::seed_from_u64(seed ^ 0x5eed),
            held: vec![[0.0; 3]; n],
            decisions: 0,
        }
    }

    /// The next decision's actions.
    pub fn actions(&mut self) -> &[[f32; 3]] {
        if self.decisions.is_multiple_of(5) {
            for a in &mut self.held {
                *a = [
                    self.rng.random_range(-0.5..=0.5),
                    self.rng.random_range(-0.2..=1.0),
                    self.rng.random_range(-1.0..=1.0),
                ];
            }
        }
        self.decisions += 1;
        &self.held
    }
}
