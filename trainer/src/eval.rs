//! Track 1 evaluation: a policy at a fixed target distance (the competition's d = 5) on every
//! condition at once, scored as the competition scores it.
//!
//! All conditions share one batch: arena `i` keeps condition `conditions[i % C]` for the
//! whole evaluation, and each arena counts its first `episodes / arenas_per_condition`
//! episodes only, so quick episodes (successes or failures) do not crowd out slow ones.
//! Arenas are seeded `seed + arena id`, the policy's normalisation statistics are frozen, and
//! actions are the policy's mean unless `stochastic`: the same checkpoint and seed give the
//! same table.

use burn::prelude::*;
use forage_sim::render::RenderConfig;
use forage_sim::{BatchConfig, Condition, ConditionSchedule, CurriculumMode};
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;
use serde::Serialize;

use crate::env::{EnvError, InProcessEnv, VecEnv};
use crate::model::{ObsNorm, Policy};
use crate::train::frames_tensor;

/// What to evaluate on.
#[derive(Clone, Debug)]
pub struct EvalConfig {
    /// Episodes per condition (rounded up to a multiple of `arenas_per_condition`).
    /// Default 100.
    pub episodes: usize,
    /// The conditions. Default all five.
    pub conditions: Vec<Condition>,
    /// Arenas per condition. Default 10.
    pub arenas_per_condition: usize,
    /// Target distance. Default 5 (the competition's).
    pub distance: f32,
    /// Arena seeds are `seed + arena id`; the action noise is seeded by it too. Default 0.
    pub seed: u64,
    /// Sample actions from the policy's Gaussian instead of taking its mean. Default false.
    pub stochastic: bool,
    /// The renderer. Default [`RenderConfig::default`].
    pub render: RenderConfig,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            episodes: 100,
            conditions: Condition::ALL.to_vec(),
            arenas_per_condition: 10,
            distance: 5.0,
            seed: 0,
            stochastic: false,
            render: RenderConfig::default(),
        }
    }
}

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A setting is out of range.
    #[error("bad evaluation setting: {0}")]
    Config(String),
    /// The arenas or the renderer failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The policy produced a non-finite action.
    #[error("the policy produced a non-finite action mean")]
    NonFinite,
}

/// One condition's episodes.
#[derive(Clone, Debug, Serialize)]
pub struct ConditionScore {
    /// Its name.
    pub condition: &'static str,
    /// Whether Track 1 holds it out of training (it counts towards MSR).
    pub held_out: bool,
    /// Episodes counted.
    pub episodes: usize,
    /// Of which ended at the target.
    pub successes: usize,
    /// `successes / episodes`.
    pub success_rate: f64,
    /// Mean episode return.
    pub mean_return: f64,
    /// Mean episode length in decisions.
    pub mean_length: f64,
}

/// The table and the scores.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// Target distance.
    pub distance: f32,
    /// One row per condition, in the order asked for.
    pub conditions: Vec<ConditionScore>,
    /// Mean success rate over the training conditions (normal, fog) evaluated.
    pub asr: Option<f64>,
    /// Mean success rate over the held-out conditions (clutter, contrast, RDK) evaluated.
    pub msr: Option<f64>,
    /// ½·ASR + ½·MSR, when both are there.
    pub track1: Option<f64>,
    /// Decisions stepped (all arenas).
    pub decisions: u64,
}

impl EvalReport {
    /// A plain-text table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "{:<10} {:>9} {:>9} {:>8} {:>12} {:>12}\n",
            "condition", "episodes", "successes", "success", "mean return", "mean length"
        );
        for c in &self.conditions {
            s += &format!(
                "{:<10} {:>9} {:>9} {:>7.1}% {:>12.2} {:>12.1}{}\n",
                c.condition,
                c.episodes,
                c.successes,
                100.0 * c.success_rate,
                c.mean_return,
                c.mean_length,
                if c.held_out { "  (held out)" } else { "" }
            );
        }
        let pct = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{:.1}%", 100.0 * v));
        s += &format!(
            "ASR (normal, fog) {}   MSR (held out) {}   Track 1 = ½·ASR + ½·MSR {}\n",
            pct(self.asr),
            pct(self.msr),
            self.track1.map_or("-".to_string(), |v| format!("{:.4}", v))
        );
        s
    }
}

/// Per-arena tally of its counted episodes.
#[derive(Clone, Default)]
struct Tally {
    episodes: usize,
    successes: usize,
    return_sum: f64,
    length_sum: u64,
    /// Decisions of the episode under way.
    running: u64,
}

/// Runs `policy` (with its frozen statistics `norm`) as `config` says.
pub fn evaluate<B: Backend>(
    policy: &Policy<B>,
    norm: &ObsNorm,
    config: &EvalConfig,
    device: &B::Device,
) -> Result<EvalReport, EvalError> {
    let c = config.conditions.len();
    let per_condition = config.arenas_per_condition;
    if c == 0 || per_condition == 0 || config.episodes == 0 {
        return Err(EvalError::Config(format!(
            "{} conditions, {} arenas per condition, {} episodes: expected at least one of each",
            c, per_condition, config.episodes
        )));
    }
    if !(config.distance.is_finite() && config.distance > 0.0) {
        return Err(EvalError::Config(format!(
            "distance {}: expected a positive number",
            config.distance
        )));
    }
    let per_arena = config.episodes.div_ceil(per_condition);
    let arenas = c * per_condition;
    let mut env = InProcessEnv::new(
        BatchConfig {
            num_arenas: arenas,
            seed: config.seed,
            conditions: ConditionSchedule::PerArena(config.conditions.clone()),
            curriculum: CurriculumMode::Evaluation {
                distance: config.distance,
            },
            ..BatchConfig::default()
        },
        config.render.clone(),
    )?;
    let frame = env.frame_size();
    let std: Vec<f32> = policy
        .log_std
        .val()
        .into_data()
        .to_vec::<f32>()
        .expect("f32 log-std")
        .iter()
        .map(|l| l.exp())
        .collect();
    let mut rng = Pcg64Mcg::seed_from_u64(config.seed);
    let mut tallies = vec![Tally::default(); arenas];
    let mut actions = vec![[0.0f32; 3]; arenas];
    let mut decisions = 0u64;
    while tallies.iter().any(|t| t.episodes < per_arena) {
        let x = frames_tensor::<B>(norm, env.observe().frames, frame, device);
        let (mean, _) = policy.forward(x);
        let mean: Vec<f32> = mean.into_data().to_vec().expect("f32 means");
        if mean.iter().any(|m| !m.is_finite()) {
            return Err(EvalError::NonFinite);
        }
        for (i, a) in actions.iter_mut().enumerate() {
            for d in 0..3 {
                let noise = if config.stochastic {
                    std[d] * rng.sample::<f32, _>(StandardNormal)
                } else {
                    0.0
                };
                a[d] = (mean[i * 3 + d] + noise).clamp(-1.0, 1.0);
            }
        }
        env.step(&actions)?;
        decisions += arenas as u64;
        let obs = env.observe();
        for (i, t) in tallies.iter_mut().enumerate() {
            t.running += 1;
            if obs.terminated[i] == 0 && obs.truncated[i] == 0 {
                continue;
            }
            if t.episodes < per_arena {
                t.episodes += 1;
                t.successes += usize::from(obs.success[i] != 0);
                t.return_sum += f64::from(obs.episode_return[i]);
                t.length_sum += t.running;
            }
            t.running = 0;
        }
    }
    let conditions: Vec<ConditionScore> = config
        .conditions
        .iter()
        .enumerate()
        .map(|(k, &condition)| {
            let mine = tallies.iter().skip(k).step_by(c);
            let (mut episodes, mut successes, mut ret, mut len) = (0, 0, 0.0, 0);
            for t in mine {
                episodes += t.episodes;
                successes += t.successes;
                ret += t.return_sum;
                len += t.length_sum;
            }
            ConditionScore {
                condition: condition.name(),
                held_out: condition.is_held_out(),
                episodes,
                successes,
                success_rate: successes as f64 / episodes as f64,
                mean_return: ret / episodes as f64,
                mean_length: len as f64 / episodes as f64,
            }
        })
        .collect();
    let mean_of = |held_out: bool| {
        let rates: Vec<f64> = conditions
            .iter()
            .filter(|c| c.held_out == held_out)
            .map(|c| c.success_rate)
            .collect();
        (!rates.is_empty()).then(|| rates.iter().sum::<f64>() / rates.len() as f64)
    };
    let (asr, msr) = (mean_of(false), mean_of(true));
    Ok(EvalReport {
        distance: config.distance,
        conditions,
        asr,
        msr,
        track1: asr.zip(msr).map(|(a, m)| 0.5 * a + 0.5 * m),
        decisions,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{ModelKind, PolicyConfig};
    use burn::backend::NdArray;

    fn quick(seed: u64, conditions: Vec<Condition>) -> EvalConfig {
        EvalConfig {
            episodes: 1,
            conditions,
            arenas_per_condition: 1,
            distance: 1.0,
            seed,
            ..EvalConfig::default()
        }
    }

    #[test]
    fn counts_every_condition_and_repeats_for_a_seed() {
        let device = Default::default();
        let policy = PolicyConfig::new(ModelKind::Simple).init::<NdArray>(&device);
        let norm = ObsNorm::new(false);
        let config = quick(3, vec![Condition::Normal, Condition::Clutter]);
        let a = evaluate(&policy, &norm, &config, &device).unwrap();
        assert_eq!(a.conditions.len(), 2);
        assert!(a.conditions.iter().all(|c| c.episodes == 1));
        assert!(!a.conditions[0].held_out && a.conditions[1].held_out);
        let (asr, msr) = (a.asr.unwrap(), a.msr.unwrap());
        assert_eq!(a.track1, Some(0.5 * asr + 0.5 * msr));
        let b = evaluate(&policy, &norm, &config, &device).unwrap();
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
    }

    #[test]
    fn refuses_empty_settings() {
        let device = Default::default();
        let policy = PolicyConfig::new(ModelKind::Simple).init::<NdArray>(&device);
        let norm = ObsNorm::new(false);
        let mut config = quick(0, vec![]);
        assert!(matches!(
            evaluate(&policy, &norm, &config, &device),
            Err(EvalError::Config(_))
        ));
        config.conditions = vec![Condition::Fog];
        config.distance = f32::NAN;
        assert!(matches!(
            evaluate(&policy, &norm, &config, &device),
            Err(EvalError::Config(_))
        ));
    }
}
