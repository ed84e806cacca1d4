//! Generalised advantage estimation over a rollout of `steps × arenas`, time-major.

/// What one rollout step recorded for one arena.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepRecord {
    /// Reward of the decision.
    pub reward: f32,
    /// Value estimate of the observation the decision was taken on.
    pub value: f32,
    /// The episode ended at this decision (the next observation is a new episode's).
    pub done: bool,
    /// It ended by truncation (time limit), not by the task: bootstrap instead of zero.
    pub truncated: bool,
}

/// The discounting of [`gae`].
#[derive(Clone, Copy, Debug)]
pub struct Discount {
    /// γ.
    pub gamma: f32,
    /// GAE's λ.
    pub lambda: f32,
    /// Steps after which a trajectory is cut (ML-Agents' time_horizon).
    pub time_horizon: usize,
}

/// Advantages and returns (`advantage + value`) of a rollout.
///
/// `records` is `[steps, arenas]` time-major; `last_values` the values of the observations
/// after the last step. Every `time_horizon` steps a trajectory is cut (ML-Agents): the
/// advantage does not flow across the cut, and the value of the observation there
/// bootstraps it. A truncated episode bootstraps with the value of its last observation
/// (the one after it is a new episode's, by auto-reset).
pub fn gae(
    records: &[StepRecord],
    last_values: &[f32],
    arenas: usize,
    discount: Discount,
    advantages: &mut [f32],
    returns: &mut [f32],
) {
    let steps = records.len() / arenas;
    assert_eq!(records.len(), steps * arenas, "records are steps × arenas");
    assert_eq!(advantages.len(), records.len());
    assert_eq!(returns.len(), records.len());
    let Discount {
        gamma,
        lambda,
        time_horizon,
    } = discount;
    for (a, &last_value) in last_values.iter().enumerate().take(arenas) {
        let mut next_advantage = 0.0f32;
        for t in (0..steps).rev() {
            let i = t * arenas + a;
            let r = &records[i];
            let cut = (t + 1) % time_horizon == 0;
            let next_value = if t + 1 == steps {
                last_value
            } else {
                records[i + arenas].value
            };
            let (bootstrap, carry) = if r.done {
                (if r.truncated { r.value } else { 0.0 }, 0.0)
            } else if cut {
                (next_value, 0.0)
            } else {
                (next_value, next_advantage)
            };
            let delta = r.reward + gamma * bootstrap - r.value;
            next_advantage = delta + gamma * lambda * carry;
            advantages[i] = next_advantage;
            returns[i] = next_advantage + r.value;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn d(gamma: f32, lambda: f32, time_horizon: usize) -> Discount {
        Discount {
            gamma,
            lambda,
            time_horizon,
        }
    }

    fn rec(reward: f32, value: f32, done: bool) -> StepRecord {
        StepRecord {
            reward,
            value,
            done,
            truncated: false,
        }
    }

    #[test]
    fn matches_a_hand_computed_example() {
        // One arena, three steps, the episode ends at the second; γ = 0.9, λ = 0.5.
        let records = [
            rec(1.0, 0.5, false),
            rec(2.0, 1.0, true),
            rec(0.0, 0.2, false),
        ];
        let (mut adv, mut ret) = ([0.0; 3], [0.0; 3]);
        gae(&records, &[0.4], 1, d(0.9, 0.5, 64), &mut adv, &mut ret);
        // t = 2: δ = 0 + 0.9·0.4 − 0.2 = 0.16.
        // t = 1: done, δ = 2 − 1 = 1; nothing flows back from t = 2.
        // t = 0: δ = 1 + 0.9·1.0 − 0.5 = 1.4; A = 1.4 + 0.45·1 = 1.85.
        let want = [1.85, 1.0, 0.16];
        for (a, w) in adv.iter().zip(want) {
            assert!((a - w).abs() < 1e-6, "{adv:?}");
        }
        assert!((ret[0] - 2.35).abs() < 1e-6);
    }

    #[test]
    fn a_cut_bootstraps_and_a_truncation_uses_its_own_value() {
        // Horizon 1: every step is cut; A = r + γ V(next) − V.
        let records = [rec(1.0, 0.5, false), rec(0.0, 2.0, false)];
        let (mut adv, mut ret) = ([0.0; 2], [0.0; 2]);
        gae(&records, &[3.0], 1, d(0.5, 1.0, 1), &mut adv, &mut ret);
        assert_eq!(adv, [1.0 + 0.5 * 2.0 - 0.5, 0.5 * 3.0 - 2.0]);
        let truncated = [StepRecord {
            truncated: true,
            ..rec(1.0, 4.0, true)
        }];
        let (mut adv, mut ret) = ([0.0; 1], [0.0; 1]);
        gae(&truncated, &[100.0], 1, d(0.5, 1.0, 64), &mut adv, &mut ret);
        assert_eq!(adv, [1.0 + 0.5 * 4.0 - 4.0]);
    }

    #[test]
    fn arenas_are_independent_in_time_major_order() {
        let records = [rec(1.0, 0.0, false), rec(0.0, 0.0, false)]; // 1 step, 2 arenas
        let (mut adv, mut ret) = ([0.0; 2], [0.0; 2]);
        gae(
            &records,
            &[0.0, 10.0],
            2,
            d(0.5, 1.0, 64),
            &mut adv,
            &mut ret,
        );
        assert_eq!(adv, [1.0, 5.0]);
    }
}
