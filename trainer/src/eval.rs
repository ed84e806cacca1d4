//! Track 1 evaluation: a policy at a fixed target distance (the competition's d = 5) on every
//! condition at once, scored as the competition's leaderboard scores it.
//!
//! All conditions share one batch: arena `i` keeps condition `conditions[i % C]` for the
//! whole evaluation, and each arena counts its first `episodes / arenas_per_condition`
//! episodes only, so quick episodes (successes or failures) do not crowd out slow ones.
//! Arenas are seeded `seed + arena id`, the policy's normalisation statistics are frozen, and
//! actions are sampled from the policy's Gaussian by a generator seeded with `seed` (the
//! build runs a submission on ML-Agents' `continuous_actions`, a sampled action), or are its
//! mean with [`ActionMode::Mean`]: the same checkpoint and seed give the same table.
//!
//! The score ([`Track1Score`]) is the leaderboard's: ASR the mean success rate over the five
//! conditions (`overall_rate`), MSR the lowest one (`min_rate`, naming `worst_condition`),
//! score ½·ASR + ½·MSR.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use forage_sim::render::RenderConfig;
use forage_sim::{BatchConfig, Condition, ConditionSchedule, CurriculumMode};
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::augment;
use crate::env::{EnvError, InProcessEnv, VecEnv};
use crate::model::{ObsNorm, Policy};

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
    /// How actions come from the policy. Default [`ActionMode::Sampled`], as the build acts.
    pub actions: ActionMode,
    /// The renderer. Default [`RenderConfig::default`].
    pub render: RenderConfig,
    /// Failed episodes kept frame by frame, per condition: the first to end among the
    /// counted ones ([`EvalReport::failures`]). Default 0 (the loop then keeps nothing).
    pub record_failures: usize,
    /// A corruption of every frame the policy sees. Default `None` (the frames as rendered).
    pub stress: Option<FrameStress>,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            episodes: 100,
            conditions: Condition::ALL.to_vec(),
            arenas_per_condition: 10,
            distance: 5.0,
            seed: 0,
            actions: ActionMode::Sampled,
            render: RenderConfig::default(),
            record_failures: 0,
            stress: None,
        }
    }
}

impl EvalConfig {
    /// Arenas stepped together: every condition's.
    pub fn arenas(&self) -> usize {
        self.conditions.len() * self.arenas_per_condition
    }
}

/// A corruption of every frame a policy sees in an evaluation, made by one of the
/// training-time augmentations ([`crate::augment`]) on every frame, its strength drawn per
/// frame from zero to `max` as in training: a stress test of the training conditions (normal,
/// fog) that uses none of the held-out generators
/// ([`crate::augment::HELD_OUT_GENERATORS`]), so a competitor who holds the held-out set out
/// can run it. Written `pixel-noise:32`, `impulse-noise:0.05` or `gain-jitter:0.5`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "max")]
pub enum FrameStress {
    /// Gaussian pixel noise, σ ~ U(0, max) grey levels ([`crate::augment::add_pixel_noise`]).
    PixelNoise(f32),
    /// Impulse noise on a share ~ U(0, max) of the pixels
    /// ([`crate::augment::add_impulse_noise`]).
    ImpulseNoise(f64),
    /// Gain jitter, a gain ~ U(1 − max, 1) ([`crate::augment::add_gain_jitter`]).
    GainJitter(f64),
}

impl FrameStress {
    /// What [`FrameStress::from_str`] reads back.
    pub fn name(&self) -> String {
        match self {
            FrameStress::PixelNoise(max) => format!("pixel-noise:{max}"),
            FrameStress::ImpulseNoise(max) => format!("impulse-noise:{max}"),
            FrameStress::GainJitter(max) => format!("gain-jitter:{max}"),
        }
    }

    /// Corrupts `frames` (`[frames, pixels]` u8, frame-major) in place.
    pub fn apply(&self, frames: &mut [u8], pixels: usize, rng: &mut impl Rng) {
        match *self {
            FrameStress::PixelNoise(max) => augment::add_pixel_noise(frames, pixels, max, 1.0, rng),
            FrameStress::ImpulseNoise(max) => {
                augment::add_impulse_noise(frames, pixels, max, 1.0, rng)
            }
            FrameStress::GainJitter(max) => augment::add_gain_jitter(frames, pixels, max, 1.0, rng),
        }
    }
}

impl std::str::FromStr for FrameStress {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        const EXPECTED: &str = "expected pixel-noise:SIGMA (grey levels in (0, 255]), \
            impulse-noise:SHARE (in (0, 1]) or gain-jitter:LOSS (in (0, 1))";
        let (kind, max) = text
            .split_once(':')
            .ok_or_else(|| format!("stress {text:?}: {EXPECTED}"))?;
        let max: f64 = max
            .trim()
            .parse()
            .map_err(|_| format!("stress {text:?}: {max:?} is not a number; {EXPECTED}"))?;
        let stress = match kind.trim() {
            "pixel-noise" if max > 0.0 && max <= 255.0 => FrameStress::PixelNoise(max as f32),
            "impulse-noise" if max > 0.0 && max <= 1.0 => FrameStress::ImpulseNoise(max),
            "gain-jitter" if max > 0.0 && max < 1.0 => FrameStress::GainJitter(max),
            _ => return Err(format!("stress {text:?}: {EXPECTED}")),
        };
        Ok(stress)
    }
}

/// Added to an evaluation's seed for its stress's generator, so a stress leaves the arenas
/// and the sampled actions of the same seed as they were.
const STRESS_STREAM: u64 = 0x5752_e55e_d000_0001;

/// How an evaluation turns the policy's Gaussian into actions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ActionMode {
    /// Mean plus std times seeded normal noise: what the competition's build does with an
    /// ONNX agent's `continuous_actions`, so the comparable figure.
    #[default]
    Sampled,
    /// The mean alone (often a little better, and not what the leaderboard measured).
    Mean,
}

impl ActionMode {
    /// Its name on the command line and in tables.
    pub fn name(self) -> &'static str {
        match self {
            ActionMode::Sampled => "sampled",
            ActionMode::Mean => "mean",
        }
    }
}

/// The leaderboard's Track 1 summary of per-condition success rates (the organisers' files:
/// `overall_rate`, `min_rate`, `worst_type`, `score`; the winner's row 0.968, 0.94, 0.954).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Track1Score {
    /// ASR: the mean of the conditions' success rates (each condition counts once, whatever
    /// its episodes).
    pub overall_rate: f64,
    /// MSR: the lowest condition's success rate.
    pub min_rate: f64,
    /// The condition with `min_rate` (the first in table order on a tie).
    #[serde(deserialize_with = "condition_name")]
    pub worst_condition: StaticName,
    /// ½·ASR + ½·MSR.
    pub score: f64,
    /// Whether all five conditions were evaluated: only then is this the leaderboard's figure.
    pub all_conditions: bool,
}

impl Track1Score {
    /// The summary of `(condition, success rate)` rows; `None` for no rows.
    pub fn of(rates: &[(Condition, f64)]) -> Option<Track1Score> {
        let (&(first, _), _) = rates.split_first()?;
        let overall_rate = rates.iter().map(|(_, r)| r).sum::<f64>() / rates.len() as f64;
        let (worst, min_rate) =
            rates.iter().fold(
                (first, f64::INFINITY),
                |(w, m), &(c, r)| {
                    if r < m {
                        (c, r)
                    } else {
                        (w, m)
                    }
                },
            );
        Some(Track1Score {
            overall_rate,
            min_rate,
            worst_condition: worst.name(),
            score: 0.5 * overall_rate + 0.5 * min_rate,
            all_conditions: Condition::ALL
                .iter()
                .all(|c| rates.iter().any(|(r, _)| r == c)),
        })
    }
}

/// The mean success rate over the training pair (normal, fog) evaluated: what a competitor
/// without a held-out set can rank checkpoints by. Not a Track 1 figure.
pub fn training_rate(rates: &[(Condition, f64)]) -> Option<f64> {
    let training: Vec<f64> = rates
        .iter()
        .filter(|(c, _)| !c.is_held_out())
        .map(|&(_, r)| r)
        .collect();
    (!training.is_empty()).then(|| training.iter().sum::<f64>() / training.len() as f64)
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
    /// A recorded episode could not be written.
    #[error("writing {path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
}

/// One condition's episodes.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ConditionScore {
    /// Its name.
    #[serde(deserialize_with = "condition_name")]
    pub condition: StaticName,
    /// Whether Track 1 holds it out of training.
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

/// A name from a fixed set (a condition's, a model's) in a saved report. The alias keeps
/// serde from borrowing it from the input (it does so for a field written `&str`, which
/// would tie a report to the text it was read from); the field's `deserialize_with` finds
/// the static spelling instead.
pub type StaticName = &'static str;

/// A condition's name read back (a saved report's) as [`Condition::name`] spells it.
fn condition_name<'de, D: serde::Deserializer<'de>>(d: D) -> Result<StaticName, D::Error> {
    let text = String::deserialize(d)?;
    Condition::parse(&text).map(Condition::name).ok_or_else(|| {
        serde::de::Error::custom(format!(
            "{text:?} is not a condition: expected normal, fog, clutter, contrast or rdk"
        ))
    })
}

/// The table and the scores.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvalReport {
    /// Target distance.
    pub distance: f32,
    /// One row per condition, in the order asked for.
    pub conditions: Vec<ConditionScore>,
    /// How actions were drawn.
    pub actions: ActionMode,
    /// The leaderboard's ASR, MSR and score over the conditions evaluated.
    #[serde(flatten)]
    pub track1: Track1Score,
    /// [`training_rate`]: normal and fog only (not a Track 1 figure).
    pub training_rate: Option<f64>,
    /// Decisions stepped (all arenas).
    pub decisions: u64,
    /// The failed episodes kept ([`EvalConfig::record_failures`]), in the order they ended.
    #[serde(skip)]
    pub failures: Vec<RecordedEpisode>,
}

/// One failed episode as the agent saw and acted on it.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedEpisode {
    /// Its condition.
    pub condition: Condition,
    /// The arena it ran in (its seed is the evaluation's seed + this).
    pub arena: usize,
    /// Frame rows and columns.
    pub frame_size: [usize; 2],
    /// Each decision's frame (`[decisions, h, w]` bytes), the one the action was chosen on.
    pub frames: Vec<u8>,
    /// Each decision's action as sent (`[strafe, forward, yaw]`, clipped).
    pub actions: Vec<[f32; 3]>,
}

impl RecordedEpisode {
    /// Writes it into `dir` as `<condition>-arena<N>.gif` (the frames at 10 a second, 3×),
    /// `.png` (every frame on one sheet, in reading order) and `.csv` (decision, strafe,
    /// forward, yaw). Returns the GIF's path.
    pub fn write(&self, dir: &Path) -> Result<PathBuf, EvalError> {
        let [h, w] = self.frame_size;
        let stem = dir.join(format!("{}-arena{:02}", self.condition.name(), self.arena));
        let at = |ext: &str| stem.with_extension(ext);
        let failed = |path: PathBuf| {
            move |e: &dyn std::fmt::Display| EvalError::Write {
                path,
                reason: e.to_string(),
            }
        };
        std::fs::create_dir_all(dir).map_err(|e| failed(dir.to_path_buf())(&e))?;
        let (wu, hu) = (w as u32, h as u32);
        forage_sim::snapshot::write_gif(&at("gif"), &self.frames, wu, hu, 3, 100)
            .map_err(|e| failed(at("gif"))(&e))?;
        forage_sim::snapshot::contact_sheet(&self.frames, wu, hu)
            .save(at("png"))
            .map_err(|e| failed(at("png"))(&e))?;
        let write_actions = || -> Result<(), csv::Error> {
            let mut csv = csv::Writer::from_path(at("csv"))?;
            csv.write_record(["decision", "strafe", "forward", "yaw"])?;
            for (i, [s, f, y]) in self.actions.iter().enumerate() {
                csv.serialize((i, s, f, y))?;
            }
            csv.flush()?;
            Ok(())
        };
        write_actions().map_err(|e| failed(at("csv"))(&e))?;
        Ok(at("gif"))
    }
}

impl EvalReport {
    /// One line: each condition's success rate, then ASR, MSR and the score.
    pub fn track1_line(&self) -> String {
        let rates: Vec<String> = self
            .conditions
            .iter()
            .map(|c| format!("{} {:.0}%", c.condition, 100.0 * c.success_rate))
            .collect();
        format!(
            "{}  ASR {:.1}%  MSR {:.1}%  score {:.4}",
            rates.join("  "),
            100.0 * self.track1.overall_rate,
            100.0 * self.track1.min_rate,
            self.track1.score
        )
    }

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
        let t = &self.track1;
        s += &format!(
            "{} ({} actions): ASR {:.1}%   MSR {:.1}% ({})   score ½·ASR + ½·MSR {:.4}\n",
            if t.all_conditions {
                "Track 1"
            } else {
                "over these conditions only, not Track 1"
            },
            self.actions.name(),
            100.0 * t.overall_rate,
            100.0 * t.min_rate,
            t.worst_condition,
            t.score
        );
        if let Some(r) = self.training_rate {
            s += &format!("training pair (normal, fog) mean {:.1}%\n", 100.0 * r);
        }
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

/// What chooses the evaluated arenas' actions each decision.
pub trait Actor {
    /// One action per arena of `env` (in [-1, 1]), given its current observation.
    fn act(&mut self, env: &InProcessEnv, actions: &mut [[f32; 3]]) -> Result<(), EvalError>;
}

/// A trained policy, or an ensemble of them, as [`evaluate`] runs it: the mean action (of
/// one policy, or the average of several members' means), plus (sampled mode) the standard
/// deviation (the members' average) times normal noise from a generator seeded by the
/// evaluation's seed.
struct PolicyActor<'a, B: Backend> {
    members: &'a [Member<'a, B>],
    mode: ActionMode,
    std: Vec<f32>,
    rng: Pcg64Mcg,
    /// The stress with its own generator, and the frames it corrupts (a copy: the arenas'
    /// own frames stay as rendered, for the recordings).
    stress: Option<(FrameStress, Pcg64Mcg, Vec<u8>)>,
    /// The members' summed means, reused every decision.
    mean: Vec<f32>,
    device: &'a B::Device,
}

/// One policy of an ensemble, with its own frozen normalisation statistics.
pub type Member<'a, B> = (&'a Policy<B>, &'a ObsNorm);

impl<B: Backend> Actor for PolicyActor<'_, B> {
    fn act(&mut self, env: &InProcessEnv, actions: &mut [[f32; 3]]) -> Result<(), EvalError> {
        let [h, w] = env.frame_size();
        let frames = match &mut self.stress {
            None => env.observe().frames,
            Some((stress, rng, copy)) => {
                copy.clear();
                copy.extend_from_slice(env.observe().frames);
                stress.apply(copy, h * w, rng);
                copy
            }
        };
        ensemble_mean(self.members, frames, [h, w], self.device, &mut self.mean);
        if self.mean.iter().any(|m| !m.is_finite()) {
            return Err(EvalError::NonFinite);
        }
        for (a, mean) in actions.iter_mut().zip(self.mean.chunks_exact(3)) {
            for ((a, mean), std) in a.iter_mut().zip(mean).zip(&self.std) {
                let noise = if self.mode == ActionMode::Sampled {
                    std * self.rng.sample::<f32, _>(StandardNormal)
                } else {
                    0.0
                };
                *a = (mean + noise).clamp(-1.0, 1.0);
            }
        }
        Ok(())
    }
}

impl<'a, B: Backend> PolicyActor<'a, B> {
    /// The actor `config` asks for: its action mode, its seed's generators, its stress.
    fn new(members: &'a [Member<'a, B>], config: &EvalConfig, device: &'a B::Device) -> Self {
        let policies: Vec<_> = members.iter().map(|(p, _)| *p).collect();
        let std = ensemble_std(&policies);
        PolicyActor {
            members,
            mode: config.actions,
            std,
            rng: Pcg64Mcg::seed_from_u64(config.seed),
            stress: config.stress.map(|stress| {
                let rng = Pcg64Mcg::seed_from_u64(config.seed.wrapping_add(STRESS_STREAM));
                (stress, rng, Vec::new())
            }),
            mean: Vec::new(),
            device,
        }
    }
}

/// The average of the members' action means on `frames` (`size` each), `[arena · 3]`, into
/// `mean` (reused). One member's mean is used as it is (no division), so that a single
/// policy acts bit for bit as before ensembles existed.
pub fn ensemble_mean<B: Backend>(
    members: &[Member<'_, B>],
    frames: &[u8],
    size: [usize; 2],
    device: &B::Device,
    mean: &mut Vec<f32>,
) {
    mean.clear();
    for (policy, norm) in members {
        let x = norm.frames_tensor::<B>(frames, size, device);
        let (member, _) = policy.forward(x);
        let member = member.into_data();
        let member = member.as_slice::<f32>().expect("f32 means");
        if mean.is_empty() {
            mean.extend_from_slice(member);
        } else {
            for (sum, m) in mean.iter_mut().zip(member) {
                *sum += m;
            }
        }
    }
    if members.len() > 1 {
        let n = members.len() as f32;
        mean.iter_mut().for_each(|m| *m /= n);
    }
}

/// The average of `policies`' standard deviations, per action dimension: the spread an
/// ensemble samples with (one policy's own, exactly).
pub fn ensemble_std<B: Backend>(policies: &[&Policy<B>]) -> Vec<f32> {
    let stds: Vec<Vec<f32>> = policies
        .iter()
        .map(|policy| {
            let log_std = policy.log_std.val().into_data();
            let log_std = log_std.as_slice::<f32>().expect("f32 log-std");
            log_std.iter().map(|l| l.exp()).collect()
        })
        .collect();
    match stds.as_slice() {
        [one] => one.clone(),
        _ => (0..stds.first().map_or(0, Vec::len))
            .map(|d| stds.iter().map(|s| s[d]).sum::<f32>() / stds.len() as f32)
            .collect(),
    }
}

/// The log of [`ensemble_std`]: one policy's own log-std, bit for bit (what an export
/// writes for it), several members' the log of their deviations' average.
pub fn ensemble_log_std<B: Backend>(policies: &[&Policy<B>]) -> Vec<f32> {
    match policies {
        [one] => one.log_std.val().into_data().to_vec().expect("f32 log-std"),
        _ => ensemble_std(policies).iter().map(|s| s.ln()).collect(),
    }
}

/// Runs `policy` (with its frozen statistics `norm`) as `config` says.
pub fn evaluate<B: Backend>(
    policy: &Policy<B>,
    norm: &ObsNorm,
    config: &EvalConfig,
    device: &B::Device,
) -> Result<EvalReport, EvalError> {
    evaluate_ensemble(&[(policy, norm)], config, device)
}

/// Runs an ensemble as `config` says: every decision each member sees the same frames
/// through its own statistics, and the arenas act on the average of the members' means
/// (sampled mode: plus the average of their standard deviations times one draw of noise).
/// An empty list is refused.
pub fn evaluate_ensemble<B: Backend>(
    members: &[Member<'_, B>],
    config: &EvalConfig,
    device: &B::Device,
) -> Result<EvalReport, EvalError> {
    if members.is_empty() {
        return Err(EvalError::Config(
            "an ensemble of no policies: expected at least one".into(),
        ));
    }
    evaluate_with(&mut PolicyActor::new(members, config, device), config)
}

/// Runs `actor` as `config` says: the episode quotas, the tallies and the Track 1 score
/// ([`evaluate`] with a policy; tests with scripted actors whose outcomes are known).
pub fn evaluate_with(actor: &mut impl Actor, config: &EvalConfig) -> Result<EvalReport, EvalError> {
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
    let arenas = config.arenas();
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
    let mut tallies = vec![Tally::default(); arenas];
    let mut actions = vec![[0.0f32; 3]; arenas];
    let mut decisions = 0u64;
    // Episodes under way, kept only while a condition still wants failures.
    let [h, w] = env.frame_size();
    let mut under_way: Vec<RecordedEpisode> = (0..arenas)
        .map(|arena| RecordedEpisode {
            condition: config.conditions[arena % c],
            arena,
            frame_size: [h, w],
            frames: Vec::new(),
            actions: Vec::new(),
        })
        .collect();
    let mut failures = Vec::new();
    let mut kept = vec![0usize; c];
    while tallies.iter().any(|t| t.episodes < per_arena) {
        actor.act(&env, &mut actions)?;
        if config.record_failures > 0 {
            let frames = env.observe().frames;
            for (i, episode) in under_way.iter_mut().enumerate() {
                if kept[i % c] < config.record_failures {
                    episode
                        .frames
                        .extend_from_slice(&frames[i * h * w..(i + 1) * h * w]);
                    episode.actions.push(actions[i]);
                }
            }
        }
        env.step(&actions)?;
        decisions += arenas as u64;
        let obs = env.observe().columns;
        for (i, t) in tallies.iter_mut().enumerate() {
            t.running += 1;
            if !obs.done(i) {
                continue;
            }
            let success = obs.success[i] != 0;
            if t.episodes < per_arena {
                t.episodes += 1;
                t.successes += usize::from(success);
                t.return_sum += f64::from(obs.episode_return[i]);
                t.length_sum += t.running;
                let k = i % c;
                if !success && kept[k] < config.record_failures {
                    kept[k] += 1;
                    let episode = &mut under_way[i];
                    failures.push(RecordedEpisode {
                        condition: episode.condition,
                        arena: episode.arena,
                        frame_size: episode.frame_size,
                        frames: std::mem::take(&mut episode.frames),
                        actions: std::mem::take(&mut episode.actions),
                    });
                }
            }
            under_way[i].frames.clear();
            under_way[i].actions.clear();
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
    let rates: Vec<(Condition, f64)> = config
        .conditions
        .iter()
        .zip(&conditions)
        .map(|(&c, score)| (c, score.success_rate))
        .collect();
    Ok(EvalReport {
        distance: config.distance,
        conditions,
        actions: config.actions,
        track1: Track1Score::of(&rates).expect("at least one condition"),
        training_rate: training_rate(&rates),
        decisions,
        failures,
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
        assert_eq!(a.actions, ActionMode::Sampled);
        assert!(!a.track1.all_conditions);
        let b = evaluate(&policy, &norm, &config, &device).unwrap();
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
    }

    #[test]
    fn sampled_actions_differ_from_the_mean_and_repeat_for_a_seed() {
        // An untrained policy seldom reaches the target, so success rates may not tell the
        // modes apart: the episodes' lengths and returns do, through the actions' noise.
        let device = Default::default();
        let policy = PolicyConfig::new(ModelKind::Simple).init::<NdArray>(&device);
        let norm = ObsNorm::new(false);
        let mut config = quick(4, vec![Condition::Normal]);
        config.arenas_per_condition = 4;
        config.episodes = 4;
        let run = |config: &EvalConfig| evaluate(&policy, &norm, config, &device).unwrap();
        let sampled = run(&config);
        assert_eq!(format!("{sampled:?}"), format!("{:?}", run(&config)));
        config.actions = ActionMode::Mean;
        let mean = run(&config);
        assert_ne!(
            format!("{:?}", sampled.conditions),
            format!("{:?}", mean.conditions),
            "sampled actions behaved as the mean"
        );
    }

    /// Mean actions on three normal arenas, and those arenas: one decision's actions depend
    /// on the frames and the policy alone.
    fn three_arenas_mean_actions() -> (EvalConfig, InProcessEnv) {
        let mut config = quick(4, vec![Condition::Normal]);
        config.arenas_per_condition = 3;
        config.actions = ActionMode::Mean;
        let env = InProcessEnv::new(
            BatchConfig {
                num_arenas: 3,
                seed: 4,
                ..BatchConfig::default()
            },
            RenderConfig::default(),
        )
        .unwrap();
        (config, env)
    }

    #[test]
    fn a_stress_changes_what_the_policy_sees_and_repeats_for_a_seed() {
        // Mean actions, so only the frames the policy is given can move them; an untrained
        // policy's episodes all time out alike, so its actions are compared, not its table.
        let device = Default::default();
        let policy = PolicyConfig::new(ModelKind::Simple).init::<NdArray>(&device);
        let norm = ObsNorm::new(false);
        let (mut config, env) = three_arenas_mean_actions();
        let rendered = env.observe().frames.to_vec();
        let act = |config: &EvalConfig| {
            let mut actions = vec![[0.0f32; 3]; 3];
            PolicyActor::new(&[(&policy, &norm)], config, &device)
                .act(&env, &mut actions)
                .unwrap();
            actions
        };
        let plain = act(&config);
        config.stress = Some(FrameStress::PixelNoise(64.0));
        let stressed = act(&config);
        assert_eq!(stressed, act(&config), "the same seed stressed differently");
        assert_ne!(
            plain, stressed,
            "the stressed frames acted as the plain ones"
        );
        assert_eq!(
            env.observe().frames,
            rendered,
            "the stress wrote into the arenas' frames"
        );
    }

    #[test]
    fn an_ensemble_acts_on_its_members_average_mean() {
        // Mean actions: the ensemble's must be the average of what each member alone does on
        // the same frames, and differ from both.
        let device = Default::default();
        let a = PolicyConfig::new(ModelKind::Simple).init::<NdArray>(&device);
        let b = PolicyConfig::new(ModelKind::Simple)
            .with_seed(1)
            .init::<NdArray>(&device);
        let norm = ObsNorm::new(false);
        let (config, env) = three_arenas_mean_actions();
        let act = |members: &[Member<'_, NdArray>]| {
            let mut actions = vec![[0.0f32; 3]; 3];
            PolicyActor::new(members, &config, &device)
                .act(&env, &mut actions)
                .unwrap();
            actions
        };
        let alone_a = act(&[(&a, &norm)]);
        let alone_b = act(&[(&b, &norm)]);
        let both = act(&[(&a, &norm), (&b, &norm)]);
        assert_ne!(alone_a, alone_b, "two fresh policies acted alike");
        for ((x, y), z) in alone_a
            .iter()
            .flatten()
            .zip(alone_b.iter().flatten())
            .zip(both.iter().flatten())
        {
            assert!(
                ((x + y) / 2.0 - z).abs() < 1e-6,
                "ensemble {z} against members {x} and {y}"
            );
        }
        assert_eq!(
            act(&[(&a, &norm), (&a, &norm)]),
            alone_a,
            "a policy twice is itself"
        );
        assert!(matches!(
            evaluate_ensemble::<NdArray>(&[], &config, &device),
            Err(EvalError::Config(_))
        ));
    }

    #[test]
    fn stresses_read_back_their_names_and_refuse_what_is_out_of_range() {
        for stress in [
            FrameStress::PixelNoise(48.0),
            FrameStress::ImpulseNoise(0.1),
            FrameStress::GainJitter(0.8),
        ] {
            assert_eq!(stress.name().parse::<FrameStress>(), Ok(stress));
        }
        for bad in [
            "pixel-noise",
            "pixel-noise:0",
            "pixel-noise:300",
            "impulse-noise:1.5",
            "gain-jitter:1",
            "gain-jitter:x",
            "blur:2",
        ] {
            let err = bad.parse::<FrameStress>().unwrap_err();
            assert!(
                err.contains(bad) && err.contains("expected"),
                "{bad}: {err}"
            );
        }
    }

    #[test]
    fn each_arena_counts_its_quota_of_episodes() {
        // 5 episodes over 2 arenas a condition: 3 each (rounded up), 6 per condition, however
        // many more a quick arena finishes meanwhile.
        let device = Default::default();
        let policy = PolicyConfig::new(ModelKind::Simple).init::<NdArray>(&device);
        let norm = ObsNorm::new(false);
        let mut config = quick(8, vec![Condition::Normal, Condition::Rdk]);
        config.arenas_per_condition = 2;
        config.episodes = 5;
        let report = evaluate(&policy, &norm, &config, &device).unwrap();
        let counted: Vec<usize> = report.conditions.iter().map(|c| c.episodes).collect();
        assert_eq!(counted, [6, 6]);
        for c in &report.conditions {
            assert_eq!(c.success_rate, c.successes as f64 / 6.0);
        }
    }

    /// Walks straight at the target (full speed, no turning) in the conditions of `walk`,
    /// stands still in the others.
    struct Scripted {
        walk: Vec<Condition>,
    }

    impl Actor for Scripted {
        fn act(&mut self, env: &InProcessEnv, actions: &mut [[f32; 3]]) -> Result<(), EvalError> {
            use forage_sim::camera::{forward, right};
            for (a, arena) in actions.iter_mut().zip(env.batch().arenas()) {
                *a = if self.walk.contains(&arena.condition()) {
                    let to = (arena.target() - arena.position()).with_y(0.0).normalize();
                    let (s, f) = (to.dot(right(arena.yaw())), to.dot(forward(arena.yaw())));
                    let scale = 1.0 / s.abs().max(f.abs());
                    [s * scale, f * scale, 0.0]
                } else {
                    [0.0; 3]
                };
            }
            Ok(())
        }
    }

    /// [`Scripted`] for the first `walk_for` decisions, then still everywhere.
    struct WalkThenStand {
        walker: Scripted,
        decisions: usize,
        walk_for: usize,
    }

    impl Actor for WalkThenStand {
        fn act(&mut self, env: &InProcessEnv, actions: &mut [[f32; 3]]) -> Result<(), EvalError> {
            self.decisions += 1;
            if self.decisions <= self.walk_for {
                return self.walker.act(env, actions);
            }
            actions.fill([0.0; 3]);
            Ok(())
        }
    }

    #[test]
    fn failures_are_recorded_frame_by_frame_per_condition_and_only_when_asked() {
        // Normal's arenas walk to the target for their first decisions, then stand still;
        // fog and RDK stand still throughout: every recorded failure is one whole timed-out
        // episode, its frames and actions, never the successes before it.
        let mut config = EvalConfig {
            episodes: 6,
            conditions: vec![Condition::Normal, Condition::Fog, Condition::Rdk],
            arenas_per_condition: 2,
            distance: 1.0,
            seed: 5,
            record_failures: 2,
            ..EvalConfig::default()
        };
        let walk = || WalkThenStand {
            walker: Scripted {
                walk: vec![Condition::Normal],
            },
            decisions: 0,
            walk_for: 6,
        };
        let report = evaluate_with(&mut walk(), &config).unwrap();
        assert!(
            (1..6).contains(&report.conditions[0].successes),
            "normal should succeed, then fail: {:?}",
            report.conditions[0]
        );
        let frame = 86 * 155;
        let per: Vec<(Condition, usize)> = report
            .failures
            .iter()
            .map(|e| (e.condition, e.arena % 3))
            .collect();
        assert_eq!(per.len(), 6, "{per:?}");
        for condition in &config.conditions {
            assert_eq!(per.iter().filter(|(c, _)| c == condition).count(), 2);
        }
        let lengths = report.conditions[1].mean_length;
        for episode in &report.failures {
            assert_eq!(episode.condition, config.conditions[episode.arena % 3]);
            assert_eq!(episode.frames.len(), episode.actions.len() * frame);
            // A failure runs to the time limit: the episode's full length.
            assert_eq!(episode.actions.len() as f64, lengths, "{}", episode.arena);
        }
        // The frames are the arena's own: the first is the arena's first view.
        let first = &report.failures[0];
        let env = InProcessEnv::new(
            BatchConfig {
                num_arenas: config.arenas(),
                seed: config.seed,
                conditions: ConditionSchedule::PerArena(config.conditions.clone()),
                curriculum: CurriculumMode::Evaluation { distance: 1.0 },
                ..BatchConfig::default()
            },
            config.render.clone(),
        )
        .unwrap();
        let view = &env.observe().frames[first.arena * frame..(first.arena + 1) * frame];
        assert_eq!(&first.frames[..frame], view);

        let dir = std::env::temp_dir().join(format!("forage-failures-{}", std::process::id()));
        let gif = first.write(&dir).unwrap();
        for ext in ["gif", "png", "csv"] {
            assert!(gif.with_extension(ext).exists(), "{ext}");
        }
        let csv = std::fs::read_to_string(gif.with_extension("csv")).unwrap();
        assert_eq!(csv.lines().count(), first.actions.len() + 1);
        assert_eq!(csv.lines().next(), Some("decision,strafe,forward,yaw"));
        let second: Vec<f32> = csv
            .lines()
            .nth(2)
            .unwrap()
            .split(',')
            .map(|v| v.parse().unwrap())
            .collect();
        let [s, f, y] = first.actions[1];
        assert_eq!(second, [1.0, s, f, y]);
        // One GIF frame a decision.
        use image::AnimationDecoder;
        let decoder = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(
            std::fs::File::open(&gif).unwrap(),
        ))
        .unwrap();
        assert_eq!(decoder.into_frames().count(), first.actions.len());
        let _ = std::fs::remove_dir_all(&dir);

        config.record_failures = 0;
        assert!(evaluate_with(&mut walk(), &config)
            .unwrap()
            .failures
            .is_empty());
    }

    #[test]
    fn known_outcomes_give_the_exact_asr_msr_and_score() {
        // The competition's d = 5, all five conditions, 3 arenas and 6 episodes each: walking
        // to the target succeeds every time, standing still never does.
        let config = EvalConfig {
            episodes: 6,
            conditions: Condition::ALL.to_vec(),
            arenas_per_condition: 3,
            distance: 5.0,
            seed: 21,
            ..EvalConfig::default()
        };
        let walk = vec![Condition::Normal, Condition::Fog, Condition::Clutter];
        let report = evaluate_with(&mut Scripted { walk }, &config).unwrap();
        let got: Vec<(&str, usize, usize)> = report
            .conditions
            .iter()
            .map(|c| (c.condition, c.episodes, c.successes))
            .collect();
        assert_eq!(
            got,
            [
                ("normal", 6, 6),
                ("fog", 6, 6),
                ("clutter", 6, 6),
                ("contrast", 6, 0),
                ("rdk", 6, 0)
            ]
        );
        let t = &report.track1;
        assert!(
            (t.overall_rate - 0.6).abs() < 1e-12,
            "ASR {}",
            t.overall_rate
        );
        assert_eq!(t.min_rate, 0.0);
        assert_eq!(t.worst_condition, "contrast");
        assert!((t.score - 0.3).abs() < 1e-12, "score {}", t.score);
        assert!(t.all_conditions);
        assert_eq!(report.training_rate, Some(1.0));
    }

    fn rates(table: &[(Condition, f64)]) -> Track1Score {
        Track1Score::of(table).unwrap()
    }

    #[test]
    fn track1_is_the_leaderboards_mean_and_minimum_over_all_five() {
        use Condition::*;
        // The example: the old split (normal+fog against the held-out mean) said 0.80.
        let t = rates(&[
            (Normal, 1.0),
            (Fog, 1.0),
            (Clutter, 0.9),
            (Contrast, 0.06),
            (Rdk, 0.86),
        ]);
        assert!((t.overall_rate - 0.764).abs() < 1e-12, "{t:?}");
        assert_eq!((t.min_rate, t.worst_condition), (0.06, "contrast"));
        assert!((t.score - 0.412).abs() < 1e-12, "{t:?}");
        assert!(t.all_conditions);
        // The winner's leaderboard row: 0.968 and 0.94 give 0.954.
        let t = rates(&[
            (Normal, 1.0),
            (Fog, 0.98),
            (Clutter, 0.96),
            (Contrast, 0.96),
            (Rdk, 0.94),
        ]);
        assert!((t.overall_rate - 0.968).abs() < 1e-12);
        assert_eq!((t.min_rate, t.worst_condition), (0.94, "rdk"));
        assert!((t.score - 0.954).abs() < 1e-12);
        // A tie names the first in table order; a partial table says it is partial.
        let t = rates(&[(Fog, 0.5), (Rdk, 0.5), (Normal, 0.75)]);
        assert_eq!((t.min_rate, t.worst_condition), (0.5, "fog"));
        assert!(!t.all_conditions);
        assert!(Track1Score::of(&[]).is_none());
    }

    #[test]
    fn the_training_pair_rate_ignores_held_out_conditions() {
        use Condition::*;
        let table = [(Normal, 0.9), (Clutter, 0.1), (Fog, 0.7), (Contrast, 0.0)];
        assert!((training_rate(&table).unwrap() - 0.8).abs() < 1e-12);
        assert_eq!(training_rate(&[(Rdk, 1.0)]), None);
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
