//! The seed's Track 1 recipe as one command within a time budget (`forage-train track1`):
//! phase 1 (the seed's backbone, `simple-norm`) on normal and fog, its checkpoints
//! evaluated; phase 2 (`simple-glu-norm`) from the phase-1 checkpoint chosen on normal + fog,
//! its checkpoints evaluated; then `report.md` with the checkpoint each protocol chooses.
//!
//! The budget is wall-clock time by default: each phase trains until its deadline, its
//! learning rate re-aimed after every update so that the linear schedule reaches 0 there
//! ([`crate::session::RunOptions::deadline`]), and phase 2 gets what is left of its share
//! once phase 1's evaluations have shown what an evaluation costs on this machine. Or it is
//! a count of training decisions ([`Budget::Decisions`]), which the clock does not touch:
//! the same seed then gives the same run on any machine.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

use burn::tensor::backend::AutodiffBackend;
use forage_sim::render::{PerturbationLook, PerturbationProfile, RenderConfig};
use forage_sim::{BatchConfig, Condition, ConditionSchedule, CurriculumMode};
use serde::{Deserialize, Serialize};

use crate::checkpoint::{self, CheckpointError};
use crate::env::{EnvError, InProcessEnv, VecEnv};
use crate::eval::{
    evaluate_ensemble, ActionMode, EvalConfig, EvalError, EvalReport, Member, StaticName,
};
use crate::mlagents::{self, ConfigError, TrainerSettings};
use crate::model::{GluStart, ModelKind, NormScope, PolicyConfig};
use crate::ppo::PpoConfig;
use crate::session::{self, CheckpointSchedule, RunEnd, RunError, RunOptions};
use crate::train::{TrainError, Trainer};

mod summary;
pub use summary::summary;

/// The recipe's settings (`trainer/configs/track1.yaml`); every key is optional and its
/// default is stated on its line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Recipe {
    /// Phase 1's ML-Agents config, relative to the recipe file. Default
    /// `track1-phase1.yaml`.
    pub phase1: PathBuf,
    /// Phase 2's ML-Agents config, relative to the recipe file. Default
    /// `track1-phase2.yaml`.
    pub phase2: PathBuf,
    /// Share of the budget phase 1 trains for. Default 0.6.
    pub phase1_share: f64,
    /// Share of the budget phase 2 trains for at most (less when evaluations take longer
    /// than planned); 0 runs phase 1 alone (the one-phase ablation). Default 0.33. The rest
    /// is evaluation (an evaluation of 100 episodes per condition took 8–9 s on 2 cores: 14
    /// of them, under 3% of an hour).
    pub phase2_share: f64,
    /// The decisions phase 1 trains at most (to the end of the update that reaches them),
    /// under either budget: under a time budget the phase ends at this count or at its
    /// deadline, whichever comes first, and its learning rate falls to 0 at the earlier
    /// (the held-out conditions peak at a count of decisions, not at a share of the hour: a
    /// faster machine would only fit the pair for longer); under `--decisions` the phase
    /// gets the smaller of this and its share. Default none: its share of the budget alone.
    pub phase1_decisions: Option<u64>,
    /// Phase 2's, likewise. Default none.
    pub phase2_decisions: Option<u64>,
    /// Arenas trained on, in this process. Default 16 (the seed's 8-16 Unity instances: each
    /// arena keeps its own curriculum, which needs 80 × 15 trials of its own to reach d = 5,
    /// so 64 arenas held phase 1 at d = 2.9 for a 30-minute run where 16 reached 5).
    pub arenas: usize,
    /// Training conditions, taken in turn over the arenas; only normal and fog are allowed
    /// (the held-out three never reach training). Default `normal,fog`.
    pub conditions: String,
    /// Checkpoints per phase, evenly in time. Default 5.
    pub checkpoints_per_phase: u32,
    /// Evaluation episodes per condition. Default 100.
    pub eval_episodes: usize,
    /// Evaluation arenas per condition. Default 10.
    pub eval_arenas_per_condition: usize,
    /// Seed of the evaluation arenas (`eval_seed` + arena id) and its action noise; must not
    /// overlap the training arenas' seeds. Default 1,000,000.
    pub eval_seed: u64,
    /// How phase 2 starts the GLU block phase 1 did not have: `fresh` (orthogonal, the
    /// seed's) or `near-identity` (phase 1's policy carries over). Default `near-identity`.
    pub glu_start: GluStart,
    /// Protocol (a) takes the earliest checkpoint whose normal + fog success is within this
    /// of the best checkpoint's: an early stop once the training pair is solved, since
    /// training on longer only fits the pair (seed 1's held-out conditions fell from 50% to
    /// 10% while the pair stayed at 100%). 0 takes the earliest of the best. Default 0.01
    /// (2 episodes in 200).
    pub pair_tolerance: f64,
    /// Independent phase-1 runs, trained one after another: member k (from 1) takes seed
    /// S + k − 1 for its weights, its sampling and its arenas, so it is the one-member run
    /// of `--seed S+k-1`. Their checkpoints at the same position (the i-th of each) act as
    /// one agent, the average of their means (`eval --with`, `export --with`), and the
    /// protocols choose among those ensembles; each member's own checkpoints are reported
    /// beside them. Each member gets `1 / members` of phase 1's time (`phase1_share`) or of
    /// a `--decisions` budget. Above 1 only with `phase2_share: 0`. Default 1 (README: two
    /// members of seeds 3-7 raised (a) from 0.821 to 0.877 over ten pairs).
    pub members: u32,
}

impl Default for Recipe {
    fn default() -> Self {
        Recipe {
            phase1: "track1-phase1.yaml".into(),
            phase2: "track1-phase2.yaml".into(),
            phase1_share: 0.6,
            phase2_share: 0.33,
            phase1_decisions: None,
            phase2_decisions: None,
            arenas: 16,
            conditions: "normal,fog".into(),
            checkpoints_per_phase: 5,
            eval_episodes: 100,
            eval_arenas_per_condition: 10,
            eval_seed: 1_000_000,
            glu_start: GluStart::NearIdentity,
            pair_tolerance: 0.01,
            members: 1,
        }
    }
}

/// Why the recipe did not run to its report.
#[derive(Debug, thiserror::Error)]
pub enum Track1Error {
    /// The recipe file or a value in it is wrong.
    #[error("{}: {why}", path.display())]
    Recipe {
        /// The recipe file.
        path: PathBuf,
        /// What is wrong and what was expected.
        why: String,
    },
    /// A phase's ML-Agents config was refused.
    #[error("{}: {source}", path.display())]
    PhaseConfig {
        /// The config file.
        path: PathBuf,
        /// Why.
        source: ConfigError,
    },
    /// A saved `report.json` is not one.
    #[error("{}: {why}", path.display())]
    Report {
        /// The file.
        path: PathBuf,
        /// What is wrong and what was expected.
        why: String,
    },
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// The training arenas could not be built.
    #[error("the training arenas: {0}")]
    Env(#[from] EnvError),
    /// Phase 2 could not start from phase 1's checkpoint.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// A phase's run failed.
    #[error(transparent)]
    Run(#[from] RunError),
    /// A checkpoint could not be read.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// A checkpoint could not be evaluated.
    #[error("evaluating {}: {source}", path.display())]
    Eval {
        /// The checkpoint.
        path: PathBuf,
        /// Why.
        source: EvalError,
    },
    /// A phase's settings do not make a trainer.
    #[error("{}: {source}", path.display())]
    Phase {
        /// The phase's config file.
        path: PathBuf,
        /// Why.
        source: TrainError,
    },
    /// The training seed's arenas would be evaluated on.
    #[error("{0}")]
    Seeds(String),
    /// The output folder already holds a run's checkpoints.
    #[error("{} already holds checkpoints of an earlier run: expected a new --out folder", .0.display())]
    NotEmpty(PathBuf),
    /// A phase ended without a checkpoint, or stopped.
    #[error("{0}")]
    Phase1(String),
}

impl Recipe {
    /// Reads and checks a recipe file.
    pub fn load(path: &Path) -> Result<Recipe, Track1Error> {
        let text = std::fs::read_to_string(path).map_err(|source| Track1Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let recipe: Recipe = serde_yaml_ng::from_str(&text).map_err(|e| Track1Error::Recipe {
            path: path.to_path_buf(),
            why: e.to_string(),
        })?;
        recipe.check().map_err(|why| Track1Error::Recipe {
            path: path.to_path_buf(),
            why,
        })?;
        Ok(recipe)
    }

    /// What is wrong with the values, if anything.
    pub fn check(&self) -> Result<(), String> {
        let share = |name: &str, v: f64, zero_allowed: bool| {
            if v.is_finite() && (v > 0.0 || (zero_allowed && v == 0.0)) && v < 1.0 {
                Ok(())
            } else if zero_allowed {
                Err(format!(
                    "{name}: {v} is invalid: expected a share from 0 (no phase 2) to below 1"
                ))
            } else {
                Err(format!(
                    "{name}: {v} is invalid: expected a share between 0 and 1"
                ))
            }
        };
        share("phase1_share", self.phase1_share, false)?;
        share("phase2_share", self.phase2_share, true)?;
        if !(self.pair_tolerance.is_finite() && (0.0..=1.0).contains(&self.pair_tolerance)) {
            return Err(format!(
                "pair_tolerance: {} is invalid: expected a success rate between 0 and 1",
                self.pair_tolerance
            ));
        }
        if self.phase1_share + self.phase2_share >= 1.0 {
            return Err(format!(
                "phase1_share {} + phase2_share {} leave no time to evaluate: expected a sum \
                 below 1",
                self.phase1_share, self.phase2_share
            ));
        }
        if self.members == 0 {
            return Err("members: 0 is invalid: expected at least 1 run of phase 1".into());
        }
        if self.members > 1 && self.phase2_share > 0.0 {
            return Err(format!(
                "members: {} with phase2_share {}: an ensemble of phase-1 runs has no phase 2 \
                 (which member would it start from?): expected members: 1 or phase2_share: 0",
                self.members, self.phase2_share
            ));
        }
        for phase in [1, 2] {
            if self.cap(phase) == Some(0) {
                return Err(format!(
                    "phase{phase}_decisions: 0 is invalid: expected at least 1 decision, or \
                     null for no cap"
                ));
            }
        }
        for (name, v) in [
            ("arenas", self.arenas),
            ("eval_episodes", self.eval_episodes),
            ("eval_arenas_per_condition", self.eval_arenas_per_condition),
            ("checkpoints_per_phase", self.checkpoints_per_phase as usize),
        ] {
            if v == 0 {
                return Err(format!("{name}: 0 is invalid: expected at least 1"));
            }
        }
        let schedule =
            ConditionSchedule::parse(&self.conditions).map_err(|e| format!("conditions: {e}"))?;
        if let Some(held) = schedule.conditions().iter().find(|c| c.is_held_out()) {
            return Err(format!(
                "conditions: {:?} includes {}, which Track 1 holds out: expected normal and fog \
                 only",
                self.conditions,
                held.name()
            ));
        }
        Ok(())
    }

    /// Phase 1's or phase 2's decision cap.
    fn cap(&self, phase: u8) -> Option<u64> {
        match phase {
            1 => self.phase1_decisions,
            _ => self.phase2_decisions,
        }
    }

    /// The evaluation arenas' seeds, `[first, end)` (saturating at u64::MAX).
    fn eval_seeds(&self) -> [u64; 2] {
        let arenas = eval_config(self, PerturbationProfile::Calibrated).arenas() as u64;
        [self.eval_seed, self.eval_seed.saturating_add(arenas)]
    }

    /// The training arenas' seeds for `seed`, every member's, `[first, end)` (saturating at
    /// u64::MAX).
    fn train_seeds(&self, seed: u64) -> [u64; 2] {
        let last_member = seed.saturating_add(u64::from(self.members) - 1);
        [seed, last_member.saturating_add(self.arenas as u64)]
    }
}

/// Which checkpoint a protocol chooses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Protocol {
    /// (a): on normal + fog alone, what a competitor without the held-out set can do: the
    /// earliest checkpoint within the recipe's `pair_tolerance` of the best success on the
    /// pair.
    TrainingPair,
    /// (b): on the full Track 1 score, what the seed did with the leaderboard. Ties go to
    /// the higher ASR, then the later checkpoint.
    Leaderboard,
}

impl Protocol {
    /// `(a)` or `(b)`.
    pub fn letter(self) -> &'static str {
        match self {
            Protocol::TrainingPair => "(a)",
            Protocol::Leaderboard => "(b)",
        }
    }

    /// How the report labels it.
    pub fn label(self) -> &'static str {
        match self {
            Protocol::TrainingPair => "(a) chosen on normal + fog only",
            Protocol::Leaderboard => {
                "(b) chosen on the full Track 1 score (held-out conditions seen)"
            }
        }
    }

    /// The numbers (b) compares, first to last; NaN (nothing measured) counts as the least.
    fn leaderboard_key(report: &EvalReport) -> [f64; 2] {
        [report.track1.score, report.track1.overall_rate].map(|k| {
            if k.is_nan() {
                f64::NEG_INFINITY
            } else {
                k
            }
        })
    }
}

/// One evaluated checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Evaluated {
    /// 1 or 2.
    pub phase: u8,
    /// The file (an ensemble's first member's).
    pub path: PathBuf,
    /// The other members' checkpoints at the same position, where this row is an ensemble
    /// of several (`eval --checkpoint PATH --with ...`); empty for one checkpoint.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub with: Vec<PathBuf>,
    /// Its decisions within its phase (an ensemble's first member's).
    pub step: u64,
    /// Minutes from the recipe's start to the checkpoint's writing (an ensemble's: to its
    /// last member's).
    pub minutes: f64,
    /// Its Track 1 evaluation (calibrated look, sampled actions).
    pub report: EvalReport,
}

impl Evaluated {
    /// Its checkpoints: `path`, then `with`.
    pub fn files(&self) -> Vec<&Path> {
        std::iter::once(self.path.as_path())
            .chain(self.with.iter().map(PathBuf::as_path))
            .collect()
    }

    /// `the ensemble of N members at ` for an ensemble, nothing for one checkpoint: what the
    /// report and the command's closing lines put before `phase P step S`.
    pub fn ensemble_prefix(&self) -> String {
        match self.with.len() {
            0 => String::new(),
            others => format!("the ensemble of {} members at ", others + 1),
        }
    }

    /// How `forage-train eval` and `export` name it: `--checkpoint PATH [--with P2]...`.
    pub fn flags(&self) -> String {
        let mut flags = format!("--checkpoint {}", self.path.display());
        for other in &self.with {
            flags += &format!(" --with {}", other.display());
        }
        flags
    }
}

/// The index of the checkpoint `protocol` chooses among `rows` (in time order);
/// `pair_tolerance` is protocol (a)'s (see [`Recipe::pair_tolerance`]). `None` only when
/// `rows` is empty.
pub fn choose(rows: &[Evaluated], protocol: Protocol, pair_tolerance: f64) -> Option<usize> {
    match protocol {
        Protocol::TrainingPair => {
            let rate = |row: &Evaluated| row.report.training_rate.filter(|r| !r.is_nan());
            match rows.iter().filter_map(rate).max_by(f64::total_cmp) {
                // Nothing measured on the pair: nothing to stop on, so the last.
                None => rows.len().checked_sub(1),
                Some(best) => rows
                    .iter()
                    .position(|row| rate(row).is_some_and(|r| r >= best - pair_tolerance - 1e-12)),
            }
        }
        // Equals on every key go to the later checkpoint.
        Protocol::Leaderboard => (0..rows.len()).rev().fold(None, |best: Option<usize>, i| {
            let better = best.is_none_or(|b| {
                let (k, kb) = (
                    Protocol::leaderboard_key(&rows[i].report),
                    Protocol::leaderboard_key(&rows[b].report),
                );
                k.iter()
                    .zip(&kb)
                    .map(|(x, y)| x.total_cmp(y))
                    .find(|o| o.is_ne())
                    .is_some_and(|o| o.is_gt())
            });
            if better {
                Some(i)
            } else {
                best
            }
        }),
    }
}

/// Why phase 2 does not run in a one-phase recipe.
const ONE_PHASE: &str = "the recipe's phase2_share is 0 (phase 1 alone)";

/// Phase 2's training time: its share of the budget, or less if the time to the deadline,
/// less the evaluations still to come at `eval_seconds` each, is shorter. Otherwise why
/// phase 2 does not run: a share of zero (the one-phase recipe), under a quarter of its
/// share left, or the evaluations' cost unknown.
pub fn phase2_time(
    share: Duration,
    left: Duration,
    evaluations_after: u32,
    eval_seconds: f64,
) -> Result<Duration, String> {
    if share.is_zero() {
        return Err(ONE_PHASE.into());
    }
    if !(eval_seconds.is_finite() && eval_seconds >= 0.0) {
        return Err("phase 1's evaluations left no measure of their cost".into());
    }
    let evals = Duration::from_secs_f64(eval_seconds * f64::from(evaluations_after));
    let time = share.min(left.saturating_sub(evals));
    if time >= share / 4 {
        Ok(time)
    } else {
        Err(format!(
            "under a quarter of its share was left after phase 1's evaluations ({eval_seconds:.0} s \
             each)"
        ))
    }
}

/// What the recipe's shares divide between the phases.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Budget {
    /// Wall-clock minutes, training and evaluation: each phase trains until its deadline
    /// (or its decision cap, `phase1_decisions`, if that comes first), its learning rate
    /// re-aimed at the earlier, so without a cap how many decisions a phase gets (and so its
    /// checkpoints) follows the machine's speed; phase 2 gets what phase 1's evaluations
    /// leave of its share.
    Minutes(f64),
    /// Training decisions, split between the phases by their shares (evaluation comes on
    /// top); each phase's learning rate falls to 0 at its own count. Nothing follows the
    /// clock, so a seed gives the same checkpoints and scores, bit for bit, on any
    /// machine: a rerun separates what a choice does from what the clock did.
    Decisions(u64),
}

impl Budget {
    /// The wall-clock budget, if it is one.
    pub fn time(self) -> Option<Duration> {
        match self {
            Budget::Minutes(m) => Some(Duration::from_secs_f64(m * 60.0)),
            Budget::Decisions(_) => None,
        }
    }

    /// How the command line says it: `--minutes 60` or `--decisions 1000000`.
    pub fn flag(self) -> String {
        match self {
            Budget::Minutes(m) => format!("--minutes {m}"),
            Budget::Decisions(n) => format!("--decisions {n}"),
        }
    }
}

/// Reads a report's budget, also as reports before [`Budget::Decisions`] wrote it (a
/// number of minutes under `budget_minutes`).
fn budget_read<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Budget, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Written {
        Minutes(f64),
        Budget(Budget),
    }
    Ok(match Written::deserialize(d)? {
        Written::Minutes(m) => Budget::Minutes(m),
        Written::Budget(b) => b,
    })
}

/// Each phase's decisions (each member's, where the recipe has several) under a budget of
/// `total` training decisions: the members share them equally; phase 1 gets
/// `phase1_share / (phase1_share + phase2_share)` of them, phase 2 the rest (none in a
/// one-phase recipe), each at most its cap (`phase1_decisions`, `phase2_decisions`).
pub fn phase_decisions(total: u64, recipe: &Recipe) -> [u64; 2] {
    let total = (total / u64::from(recipe.members.max(1))).max(1);
    let whole = recipe.phase1_share + recipe.phase2_share;
    let first = ((total as f64 * recipe.phase1_share / whole).round() as u64).clamp(1, total);
    let capped = |n: u64, phase: u8| recipe.cap(phase).map_or(n, |cap| n.min(cap));
    [capped(first, 1), capped(total - first, 2)]
}

/// What the command was asked.
#[derive(Clone, Debug)]
pub struct Track1Options {
    /// The whole budget: time (training and evaluation) or training decisions.
    pub budget: Budget,
    /// Seed of the weights, the sampling and the training arenas (`seed` + arena id).
    pub seed: u64,
    /// Output folder: `phase1/`, `phase2/`, `report.md`, `report.json`.
    pub out: PathBuf,
    /// The recipe file (its phase configs are read relative to it).
    pub recipe_path: PathBuf,
    /// Its contents.
    pub recipe: Recipe,
    /// A line per update instead of a progress bar.
    pub quiet: bool,
}

/// One phase as it ran.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PhaseRun {
    /// 1 or 2.
    pub phase: u8,
    /// Which of the recipe's members it trained (from 1; reports before members say
    /// nothing: 1).
    #[serde(default = "first_member")]
    pub member: u32,
    /// Its seed: the run's `--seed` + member − 1 (reports before members say nothing: the
    /// run's).
    #[serde(default)]
    pub seed: Option<u64>,
    /// The network.
    #[serde(deserialize_with = "model_name")]
    pub model: StaticName,
    /// Whose statistics standardised its frames (for models that normalise); reports
    /// written before it was a choice say nothing: they ran the running statistics.
    #[serde(default)]
    pub obs_norm: NormScope,
    /// Its PPO settings (the learning rate as configured; its schedule ran to the deadline).
    pub ppo: PpoConfig,
    /// What it started from: `None` for fresh weights.
    pub init_from: Option<PathBuf>,
    /// Seconds trained.
    pub seconds: f64,
    /// Decisions trained.
    pub decisions: u64,
    /// What ended it: `done` at its count of decisions, `deadline` at its time (reports
    /// written before the phases had a cap say nothing).
    #[serde(default)]
    pub ended: Option<RunEnd>,
}

fn first_member() -> u32 {
    1
}

/// How the log and the report name a phase's run: `phase 1`, or `phase 1 member 2` in a
/// recipe of several members.
fn stage_name(phase: u8, member: u32, members: u32) -> String {
    match members {
        1 => format!("phase {phase}"),
        _ => format!("phase {phase} member {member}"),
    }
}

/// The folder a phase's run (of one member) writes: `phase1`, `phase2`, `phase1-member2`...
pub fn phase_folder(phase: u8, member: u32) -> String {
    match member {
        1 => format!("phase{phase}"),
        _ => format!("phase{phase}-member{member}"),
    }
}

/// A model's name read back (a saved report's) as [`ModelKind::name`] spells it.
fn model_name<'de, D: serde::Deserializer<'de>>(d: D) -> Result<StaticName, D::Error> {
    ModelKind::deserialize(d).map(ModelKind::name)
}

/// Everything the report says (`report.json`; [`Track1Report::load`] reads it back).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Track1Report {
    /// The budget (`budget_minutes`, a number, in reports written before decisions could
    /// be one).
    #[serde(alias = "budget_minutes", deserialize_with = "budget_read")]
    pub budget: Budget,
    /// Seconds the whole recipe took.
    pub wall_seconds: f64,
    /// The training seed.
    pub seed: u64,
    /// The recipe.
    pub recipe: Recipe,
    /// Cores of the machine.
    pub cores: usize,
    /// The phases that ran.
    pub phases: Vec<PhaseRun>,
    /// Why phase 2 did not run, if it did not.
    pub phase2_skipped: Option<String>,
    /// Every candidate's evaluation, in time order: each checkpoint's, or where the recipe
    /// has several members each position's ensemble (the i-th checkpoint of every member).
    /// The protocols choose among these.
    pub checkpoints: Vec<Evaluated>,
    /// Where the recipe has several members, each member's checkpoints evaluated alone
    /// (`member_checkpoints[k]` is member k + 1's); empty otherwise.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub member_checkpoints: Vec<Vec<Evaluated>>,
    /// Seconds one evaluation took, on average.
    pub eval_seconds: f64,
    /// Protocol (a)'s choice: index into `checkpoints`, and its evaluation under the harsh
    /// look.
    pub chosen_training_pair: (usize, EvalReport),
    /// Protocol (b)'s choice, likewise.
    pub chosen_leaderboard: (usize, EvalReport),
}

/// A phase's settings from its ML-Agents config.
fn phase_settings(path: &Path) -> Result<(TrainerSettings, ModelKind), Track1Error> {
    let text = std::fs::read_to_string(path).map_err(|source| Track1Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let settings = mlagents::parse(&text).map_err(|source| Track1Error::PhaseConfig {
        path: path.to_path_buf(),
        source,
    })?;
    let model = settings.model.ok_or_else(|| Track1Error::Recipe {
        path: path.to_path_buf(),
        why: "no network: expected network_settings.forage_model or vis_encode_type".into(),
    })?;
    Ok((settings, model))
}

/// The evaluation every checkpoint gets.
fn eval_config(recipe: &Recipe, profile: PerturbationProfile) -> EvalConfig {
    EvalConfig {
        episodes: recipe.eval_episodes,
        conditions: Condition::ALL.to_vec(),
        arenas_per_condition: recipe.eval_arenas_per_condition,
        distance: 5.0,
        seed: recipe.eval_seed,
        actions: ActionMode::Sampled,
        render: RenderConfig {
            perturbations: PerturbationLook::of(profile),
            ..RenderConfig::default()
        },
        record_failures: 0,
        stress: None,
    }
}

/// Evaluates one checkpoint, or several as one ensemble (`eval --with`); returns the
/// first's step.
fn evaluate_files<B: AutodiffBackend>(
    paths: &[&Path],
    config: &EvalConfig,
    device: &B::Device,
) -> Result<(u64, EvalReport), Track1Error> {
    let loaded = paths
        .iter()
        .map(|path| checkpoint::load_policy::<B>(path, device))
        .collect::<Result<Vec<_>, _>>()?;
    let members: Vec<Member<'_, B::InnerBackend>> = loaded
        .iter()
        .map(|(policy, meta)| (policy, &meta.norm))
        .collect();
    let report =
        evaluate_ensemble(&members, config, device).map_err(|source| Track1Error::Eval {
            path: paths.first().map_or_else(PathBuf::new, |p| p.to_path_buf()),
            source,
        })?;
    Ok((loaded.first().map_or(0, |(_, meta)| meta.step), report))
}

/// Minutes from `start` to the file's last change.
fn minutes_since(start: SystemTime, path: &Path) -> f64 {
    std::fs::metadata(path)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.duration_since(start).ok())
        .map_or(f64::NAN, |d| d.as_secs_f64() / 60.0)
}

/// The training runs in order, as (phase, member): phase 1 of every member, or phase 1
/// then phase 2 of the one member.
fn stages(recipe: &Recipe) -> Vec<(u8, u32)> {
    if recipe.members > 1 {
        (1..=recipe.members).map(|member| (1, member)).collect()
    } else if recipe.phase2_share > 0.0 {
        vec![(1, 1), (2, 1)]
    } else {
        vec![(1, 1)]
    }
}

/// Runs the recipe and writes its report; returns what the report says.
pub fn run<B: AutodiffBackend>(
    options: &Track1Options,
    device: &B::Device,
) -> Result<Track1Report, Track1Error> {
    let started = Instant::now();
    let start_time = SystemTime::now();
    let deadline = options.budget.time().map(|budget| started + budget);
    let recipe = &options.recipe;
    let here = options.recipe_path.parent().unwrap_or(Path::new("."));
    let [eval_first, eval_end] = recipe.eval_seeds();
    let [_, train_end] = recipe.train_seeds(options.seed);
    if options.seed < eval_end && eval_first < train_end {
        return Err(Track1Error::Seeds(format!(
            "--seed {}: the training arenas' seeds {}..{} overlap the evaluation's {}..{} \
             (eval_seed in {}): expected a seed that evaluation never uses",
            options.seed,
            options.seed,
            train_end,
            eval_first,
            eval_end,
            options.recipe_path.display()
        )));
    }
    // A one-phase recipe (phase2_share 0) neither reads nor needs phase 2's file.
    let mut phases = vec![phase_settings(&here.join(&recipe.phase1))?];
    if recipe.phase2_share > 0.0 {
        phases.push(phase_settings(&here.join(&recipe.phase2))?);
    }
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| Track1Error::Io { path, source }
    };
    std::fs::create_dir_all(&options.out).map_err(io(&options.out))?;
    let stages = stages(recipe);
    for &(phase, member) in &stages {
        let folder = options.out.join(phase_folder(phase, member));
        if !checkpoint::list(&folder).is_empty() {
            return Err(Track1Error::NotEmpty(folder));
        }
    }

    let calibrated = eval_config(recipe, PerturbationProfile::Calibrated);
    let members = recipe.members as usize;
    // Each member's checkpoints evaluated alone, in time order.
    let mut member_rows: Vec<Vec<Evaluated>> = vec![Vec::new(); members];
    let mut runs: Vec<PhaseRun> = Vec::new();
    let mut eval_seconds_total = 0.0;
    let mut evaluations = 0usize;
    let mut phase2_skipped = (phases.len() == 1).then(|| ONE_PHASE.to_string());
    // The arenas of the member training now: phase 2 goes on in phase 1's arenas (their
    // curricula where phase 1 left them), a new member starts its own.
    let mut env: Option<(u32, Box<dyn VecEnv>)> = None;

    for &(phase, member) in &stages {
        let (settings, model) = &phases[usize::from(phase) - 1];
        let seed = options.seed.saturating_add(u64::from(member) - 1);
        let phase_start = Instant::now();
        let cap = recipe.cap(phase);
        // Either a time to train for or a count of decisions.
        let (train_time, decisions) = match (options.budget, deadline) {
            (Budget::Decisions(total), _) => {
                match phase_decisions(total, recipe)[usize::from(phase) - 1] {
                    // Phase 1 always gets one; a tiny budget can leave phase 2 none.
                    0 => {
                        phase2_skipped = Some(format!(
                            "--decisions {total} leaves it none of them (phase 1 takes at \
                             least one)"
                        ));
                        break;
                    }
                    decisions => (None, Some(decisions)),
                }
            }
            (Budget::Minutes(_), Some(deadline)) => {
                let budget = deadline.saturating_duration_since(started);
                if phase == 1 {
                    let share = recipe.phase1_share / f64::from(recipe.members);
                    (Some(budget.mul_f64(share)), None)
                } else {
                    let per_eval = eval_seconds_total / evaluations.max(1) as f64;
                    // Phase 2's own checkpoints and the two harsh-look evaluations come
                    // after it.
                    match phase2_time(
                        budget.mul_f64(recipe.phase2_share),
                        deadline.saturating_duration_since(Instant::now()),
                        recipe.checkpoints_per_phase + 2,
                        per_eval,
                    ) {
                        Ok(time) => (Some(time), None),
                        Err(why) => {
                            phase2_skipped = Some(why);
                            break;
                        }
                    }
                }
            }
            (Budget::Minutes(_), None) => unreachable!("a time budget has a deadline"),
        };
        let init_from = match phase {
            1 => None,
            _ => {
                let phase1 = &member_rows[0];
                let chosen = choose(phase1, Protocol::TrainingPair, recipe.pair_tolerance)
                    .ok_or_else(|| Track1Error::Phase1("phase 1 wrote no checkpoint".into()))?;
                Some(phase1[chosen].path.clone())
            }
        };
        let mut ppo = settings.apply(PpoConfig::new());
        if let Some(decisions) = decisions {
            ppo.max_steps = decisions;
        }
        let config_path = here.join(if phase == 1 {
            &recipe.phase1
        } else {
            &recipe.phase2
        });
        if env.as_ref().is_none_or(|(of, _)| *of != member) {
            let arenas: Box<dyn VecEnv> = Box::new(InProcessEnv::new(
                BatchConfig {
                    num_arenas: recipe.arenas,
                    seed,
                    conditions: ConditionSchedule::parse(&recipe.conditions)
                        .expect("checked with the recipe"),
                    curriculum: CurriculumMode::default(),
                    ..BatchConfig::default()
                },
                RenderConfig::default(),
            )?);
            env = Some((member, arenas));
        }
        let (_, env) = env.as_mut().expect("built above");
        let mut trainer = Trainer::<B>::new(
            PolicyConfig::new(*model).with_hidden(settings.hidden_units.unwrap_or(256)),
            ppo.clone(),
            recipe.arenas,
            env.frame_size(),
            seed,
            device,
        )
        .and_then(|t| t.with_norm_scope(settings.obs_norm.unwrap_or_default()))
        .map_err(|source| Track1Error::Phase {
            path: config_path,
            source,
        })?;
        if let Some(from) = &init_from {
            let taken = trainer.init_from(from, recipe.glu_start)?;
            eprintln!(
                "track1: phase 2 ({}) starts from {}: {}",
                model.name(),
                from.display(),
                taken.join(", ")
            );
        }
        let out = options.out.join(phase_folder(phase, member));
        let name = stage_name(phase, member, recipe.members);
        eprintln!(
            "track1: {name}: {} on {} arenas ({}, seed {seed}) for {}, run folder {}",
            model.name(),
            recipe.arenas,
            recipe.conditions,
            match (train_time, cap) {
                (Some(time), None) => format!("{:.1} minutes", time.as_secs_f64() / 60.0),
                (Some(time), Some(cap)) => format!(
                    "{cap} decisions or {:.1} minutes, whichever comes first",
                    time.as_secs_f64() / 60.0
                ),
                (None, _) => format!("{} decisions", ppo.max_steps),
            },
            out.display()
        );
        let run_options = RunOptions {
            checkpoints: CheckpointSchedule::Evenly(recipe.checkpoints_per_phase),
            keep_checkpoints: 0,
            deadline: train_time.map(|time| Instant::now() + time),
            decision_cap: cap,
            quiet: options.quiet,
            label: format!("track1 {name}"),
            ..RunOptions::new(&out)
        };
        let ended = session::run(&mut trainer, env, &run_options)?;
        if ended == RunEnd::Stopped {
            return Err(Track1Error::Phase1(format!(
                "{name} was stopped by a signal at step {}",
                trainer.step
            )));
        }
        runs.push(PhaseRun {
            phase,
            member,
            seed: Some(seed),
            model: model.name(),
            obs_norm: trainer.norm.scope,
            ppo,
            init_from,
            seconds: phase_start.elapsed().as_secs_f64(),
            decisions: trainer.step,
            ended: Some(ended),
        });
        for path in checkpoint::list(&out) {
            let eval_start = Instant::now();
            let (step, report) = evaluate_files::<B>(&[&path], &calibrated, device)?;
            eval_seconds_total += eval_start.elapsed().as_secs_f64();
            evaluations += 1;
            eprintln!(
                "track1: {name} step {step}: {} ({:.0} s)",
                report.track1_line(),
                eval_start.elapsed().as_secs_f64()
            );
            member_rows[member as usize - 1].push(Evaluated {
                phase,
                minutes: minutes_since(start_time, &path),
                path,
                with: Vec::new(),
                step,
                report,
            });
        }
    }

    // The candidates: one member's checkpoints, or each position's ensemble.
    let (rows, member_checkpoints) = if members == 1 {
        (member_rows.pop().expect("one member"), Vec::new())
    } else {
        let positions = member_rows.iter().map(Vec::len).min().unwrap_or(0);
        let mut ensembles = Vec::with_capacity(positions);
        for i in 0..positions {
            let at: Vec<&Evaluated> = member_rows.iter().map(|rows| &rows[i]).collect();
            let files: Vec<&Path> = at.iter().map(|row| row.path.as_path()).collect();
            let eval_start = Instant::now();
            let (step, report) = evaluate_files::<B>(&files, &calibrated, device)?;
            eval_seconds_total += eval_start.elapsed().as_secs_f64();
            evaluations += 1;
            eprintln!(
                "track1: ensemble of {members} at checkpoint {} of {positions} (step {step}): \
                 {} ({:.0} s)",
                i + 1,
                report.track1_line(),
                eval_start.elapsed().as_secs_f64()
            );
            ensembles.push(Evaluated {
                phase: 1,
                path: at[0].path.clone(),
                with: at[1..].iter().map(|row| row.path.clone()).collect(),
                step,
                minutes: at.iter().map(|row| row.minutes).fold(f64::NAN, f64::max),
                report,
            });
        }
        (ensembles, member_rows)
    };
    if rows.is_empty() {
        return Err(Track1Error::Phase1(
            "phase 1 wrote no checkpoint to evaluate".into(),
        ));
    }

    let harsh = eval_config(recipe, PerturbationProfile::Harsh);
    let mut chosen: Vec<(usize, EvalReport)> = Vec::new();
    for protocol in [Protocol::TrainingPair, Protocol::Leaderboard] {
        let index = choose(&rows, protocol, recipe.pair_tolerance).expect("rows are not empty");
        let harsh_report = match chosen.iter().find(|(i, _)| *i == index) {
            Some((_, same)) => same.clone(),
            None => evaluate_files::<B>(&rows[index].files(), &harsh, device)?.1,
        };
        chosen.push((index, harsh_report));
    }
    let [chosen_training_pair, chosen_leaderboard]: [(usize, EvalReport); 2] =
        chosen.try_into().expect("two protocols");
    let report = Track1Report {
        budget: options.budget,
        wall_seconds: started.elapsed().as_secs_f64(),
        seed: options.seed,
        recipe: recipe.clone(),
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
        phases: runs,
        phase2_skipped,
        eval_seconds: eval_seconds_total / evaluations.max(1) as f64,
        checkpoints: rows,
        member_checkpoints,
        chosen_training_pair,
        chosen_leaderboard,
    };
    for phase in &report.phases {
        let folder = options.out.join(phase_folder(phase.phase, phase.member));
        let name = stage_name(phase.phase, phase.member, recipe.members);
        let title = format!("forage-train track1: {name} ({})", phase.model);
        if let Err(e) = crate::plot::plot(
            &folder.join("progress.csv"),
            &folder.join("curves.png"),
            &title,
            None,
        ) {
            eprintln!("track1: no curves for {name}: {e}");
        }
    }
    let json = options.out.join("report.json");
    std::fs::write(
        &json,
        serde_json::to_string_pretty(&report).expect("the report serialises"),
    )
    .map_err(io(&json))?;
    let md = options.out.join("report.md");
    std::fs::write(&md, report.markdown(&options.recipe_path)).map_err(io(&md))?;
    Ok(report)
}

/// The Markdown table of evaluated checkpoints, each row led by its `first` column's value
/// (a phase, a member, a position).
fn checkpoint_table<'a, K: std::fmt::Display>(
    first: &str,
    rows: impl Iterator<Item = (K, &'a Evaluated)>,
) -> String {
    let mut s = format!("| {first} | decisions | minute |");
    for c in Condition::ALL {
        s += &format!(" {} |", c.name());
    }
    s += " ASR | MSR | score | normal + fog |\n| ---: | ---: | ---: |";
    s += &" ---: |".repeat(Condition::ALL.len() + 4);
    s += "\n";
    for (key, row) in rows {
        s += &format!("| {key} | {} | {:.1} |", row.step, row.minutes);
        for c in &row.report.conditions {
            s += &format!(" {} |", pct(c.success_rate));
        }
        let t = &row.report.track1;
        s += &format!(
            " {} | {} | {:.3} | {} |\n",
            pct(t.overall_rate),
            pct(t.min_rate),
            t.score,
            row.report.training_rate.map_or("–".into(), pct)
        );
    }
    s
}

/// A percentage with no decimals.
fn pct(rate: f64) -> String {
    format!("{:.0}%", 100.0 * rate)
}

impl Track1Report {
    /// `report.md`.
    pub fn markdown(&self, recipe_path: &Path) -> String {
        let budget = match self.budget {
            Budget::Minutes(m) => format!("{m:.0} minutes"),
            Budget::Decisions(n) => format!("{n} decisions"),
        };
        let mut s = format!(
            "# Track 1 recipe: seed {}, {budget} on {} cores\n\n",
            self.seed, self.cores
        );
        s += &format!(
            "`forage-train track1 {} --seed {} --recipe {}`: wall time {:.1} minutes \
             (training {:.1}, evaluation the rest, {:.0} s per checkpoint). Evaluation: d = 5, \
             {} episodes per condition, sampled actions, arena seeds {}.., the calibrated \
             look; the harsh look beside it for the chosen checkpoints. Score = ½·ASR + ½·MSR \
             (the leaderboard's rule).\n\n",
            self.budget.flag(),
            self.seed,
            recipe_path.display(),
            self.wall_seconds / 60.0,
            self.phases.iter().map(|p| p.seconds).sum::<f64>() / 60.0,
            self.eval_seconds,
            self.recipe.eval_episodes,
            self.recipe.eval_seed,
        );
        for (protocol, (index, harsh)) in [
            (Protocol::TrainingPair, &self.chosen_training_pair),
            (Protocol::Leaderboard, &self.chosen_leaderboard),
        ] {
            let row = &self.checkpoints[*index];
            s += &format!(
                "## {}\n\n{}phase {} step {} ({}), minute {:.1}: **score {:.3}** (ASR {}, MSR {} \
                 {}); harsh look: score {:.3} (ASR {}, MSR {} {}). As one ONNX file: \
                 `forage-train export {} --out agent.onnx`.\n\n",
                protocol.label(),
                row.ensemble_prefix(),
                row.phase,
                row.step,
                row.files()
                    .iter()
                    .map(|f| f.display().to_string())
                    .collect::<Vec<_>>()
                    .join(" + "),
                row.minutes,
                row.report.track1.score,
                pct(row.report.track1.overall_rate),
                pct(row.report.track1.min_rate),
                row.report.track1.worst_condition,
                harsh.track1.score,
                pct(harsh.track1.overall_rate),
                pct(harsh.track1.min_rate),
                harsh.track1.worst_condition,
                row.flags(),
            );
            s += "| condition | held out | episodes | success | mean return | mean length | success, harsh look |\n";
            s += "| --- | --- | ---: | ---: | ---: | ---: | ---: |\n";
            for (c, h) in row.report.conditions.iter().zip(&harsh.conditions) {
                s += &format!(
                    "| {} | {} | {} | {} | {:.2} | {:.1} | {} |\n",
                    c.condition,
                    if c.held_out { "yes" } else { "no" },
                    c.episodes,
                    pct(c.success_rate),
                    c.mean_return,
                    c.mean_length,
                    pct(h.success_rate)
                );
            }
            s += "\n";
        }
        if self.member_checkpoints.is_empty() {
            s += "## Every checkpoint\n\n";
            s += &checkpoint_table("phase", self.checkpoints.iter().map(|r| (r.phase, r)));
        } else {
            s += &format!(
                "## Every ensemble: the i-th checkpoint of each of the {} members, the \
                 protocols' candidates\n\n",
                self.member_checkpoints.len()
            );
            s += &checkpoint_table("checkpoint", (1..).zip(&self.checkpoints));
            s += "\n## Each member alone\n\n";
            s += &checkpoint_table(
                "member",
                self.member_checkpoints
                    .iter()
                    .zip(1..)
                    .flat_map(|(rows, member)| rows.iter().map(move |r| (member, r))),
            );
        }
        s += "\n## Phases\n\n| phase | model | frames standardised by | from | minutes | decisions | ended at | decisions/s | learning rate | buffer | batch | epochs | minibatch shards |\n";
        s += "| ---: | --- | --- | --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |\n";
        for p in &self.phases {
            s += &format!(
                "| {} | {} | {} | {} | {:.1} | {} | {} | {:.0} | {:e} → 0 ({:?}) | {} | {} | {} | {} |\n",
                match self.recipe.members {
                    1 => p.phase.to_string(),
                    _ => format!("{} (member {}, seed {})", p.phase, p.member, p.seed.unwrap_or(self.seed)),
                },
                p.model,
                match p.obs_norm {
                    NormScope::Running => "running statistics",
                    NormScope::Frame => "each frame's own",
                    NormScope::Local => "each pixel's 9×9 neighbourhood",
                },
                p.init_from
                    .as_ref()
                    .map_or("fresh weights".into(), |f| f.display().to_string()),
                p.seconds / 60.0,
                p.decisions,
                match p.ended {
                    Some(RunEnd::Done) => "its decisions",
                    Some(RunEnd::Deadline) => "its deadline",
                    Some(RunEnd::Stopped) => "a signal",
                    None => "–",
                },
                p.decisions as f64 / p.seconds.max(1e-9),
                p.ppo.learning_rate,
                p.ppo.lr_schedule,
                p.ppo.buffer_size,
                p.ppo.batch_size,
                p.ppo.num_epoch,
                p.ppo.minibatch_shards.unwrap_or(1)
            );
        }
        if let Some(why) = &self.phase2_skipped {
            s += &format!("\nPhase 2 did not run: {why}.\n");
        }
        s += "\nCurves: ";
        s += &self
            .phases
            .iter()
            .map(|p| {
                format!(
                    "![{}]({}/curves.png)",
                    stage_name(p.phase, p.member, self.recipe.members),
                    phase_folder(p.phase, p.member)
                )
            })
            .collect::<Vec<_>>()
            .join(" ");
        s += &format!(
            "\n\n## Settings\n\nRecipe ({}): `{}`\n\nTraining conditions: {} only, {} arenas \
             seeded {}..{}; clutter, contrast and RDK are never drawn in training. Training-time \
             transformations: {}{} Within a phase the learning rate falls linearly to 0 {}. \
             Protocol (a) takes \
             the earliest checkpoint whose normal + fog success is within {:.1} points of the \
             best; protocol (b) the best score, ties to the higher ASR.{}{}\n",
            recipe_path.display(),
            serde_json::to_string(&self.recipe).expect("serialises"),
            self.recipe.conditions,
            self.recipe.arenas,
            self.recipe.train_seeds(self.seed)[0],
            self.recipe.train_seeds(self.seed)[1],
            self.transformations(),
            if self.phases.iter().any(|p| p.obs_norm != NormScope::Running) {
                " Frames standardised by their own (or each pixel's neighbourhood's) mean and \
                 deviation are part of the network \
                 (its first operators, in the ONNX file too), not a transformation of the \
                 training data: the same computation on any frame, trained or evaluated, and \
                 no generator of a held-out condition is drawn from."
            } else {
                ""
            },
            match (
                self.budget,
                self.phases
                    .iter()
                    .any(|p| self.recipe.cap(p.phase).is_some())
            ) {
                (Budget::Minutes(_), false) =>
                    "at the phase's deadline (re-aimed after every update \
                                       from the phase's speed so far)",
                (Budget::Minutes(_), true) =>
                    "at the phase's cap of decisions or its deadline, whichever the phase's \
                     speed so far says comes first (re-aimed after every update)",
                (Budget::Decisions(_), _) => "at the phase's share of the decisions",
            },
            100.0 * self.recipe.pair_tolerance,
            if self.phases.iter().any(|p| p.phase == 2) {
                format!(
                    " Phase 2 starts from the phase-1 checkpoint chosen by protocol (a), its GLU \
                     block {}.",
                    match self.recipe.glu_start {
                        GluStart::Fresh => "fresh (orthogonal weights, the seed's)",
                        GluStart::NearIdentity =>
                            "near the identity (phase 1's policy carries over)",
                    }
                )
            } else {
                String::new()
            },
            match self.recipe.members {
                1 => String::new(),
                n => format!(
                    " Members: {n} runs of phase 1, one after another, member k with seed {} + \
                     k − 1 (its weights, its sampling and its arenas: the one-member run of that \
                     seed), each with 1/{n} of phase 1's budget. The i-th checkpoints of all \
                     members act as one agent: each sees the frame through its own \
                     normalisation, the arenas act on the average of their means plus the \
                     average of their standard deviations times one draw of noise \
                     (`forage-train eval --with`); the protocols choose among these \
                     ensembles.",
                    self.seed
                ),
            }
        );
        s
    }

    /// The report's account of what training did to its frames beyond rendering them.
    fn transformations(&self) -> String {
        // Members of a phase train with its one config: named once.
        let per_phase = |what: &dyn Fn(&PpoConfig) -> Option<String>| -> Vec<String> {
            let mut named: Vec<String> = self
                .phases
                .iter()
                .filter_map(|p| what(&p.ppo).map(|w| format!("phase {} {w}", p.phase)))
                .collect();
            named.dedup();
            named
        };
        // A frame-share augmentation's strength, and the share of frames it reaches when that
        // is not all of them.
        let on_share = |strength: String, share: Option<f64>| match share {
            Some(share) => format!("{strength} on {} of the frames", pct(share)),
            None => strength,
        };
        let noisy = per_phase(&|ppo| {
            ppo.pixel_noise.map(|sigma| {
                on_share(
                    format!("up to σ = {sigma} grey levels"),
                    ppo.pixel_noise_share,
                )
            })
        });
        let shifted = per_phase(&|ppo| ppo.random_shift.map(|px| format!("up to {px} pixels")));
        let impulsive = per_phase(&|ppo| {
            ppo.impulse_noise.map(|q| {
                on_share(
                    format!("up to {} of the pixels", pct(q)),
                    ppo.impulse_noise_share,
                )
            })
        });
        let squeezed = per_phase(&|ppo| {
            ppo.gain_jitter.map(|q| {
                // 1 − 0.7 is 0.30000000000000004 in f64: the report rounds it.
                let lowest = ((1.0 - q) * 1000.0).round() / 1000.0;
                on_share(format!("a gain down to {lowest}"), ppo.gain_jitter_share)
            })
        });
        let cut = per_phase(&|ppo| {
            ppo.cutout.map(|side| {
                let sides = crate::augment::cutout_sides(side as usize);
                on_share(
                    format!("sides {} to {} pixels", sides.start(), sides.end()),
                    ppo.cutout_share,
                )
            })
        });
        let mut kinds = Vec::new();
        if !cut.is_empty() {
            kinds.push(format!(
                "cutout ({}; each frame one axis-aligned rectangle of one grey uniform in \
                 [0, 255], its sides uniform in that range, placed uniformly where it fits: \
                 RAD's cutout-color, no lattice or density of small dots, no motion, no 3-D \
                 blob)",
                cut.join(", ")
            ));
        }
        if !squeezed.is_empty() {
            kinds.push(format!(
                "gain jitter ({}; each frame draws its gain uniformly from that to 1 and an \
                 offset that keeps it within [0, 255], one affine map for the whole frame: no \
                 modulation field, cells or flicker, the scene and its ground as rendered)",
                squeezed.join(", ")
            ));
        }
        if !shifted.is_empty() {
            kinds.push(format!(
                "random shifts ({}; each frame moves by its own whole-pixel offset in x and y, \
                 uniform up to that, the edge rows and columns repeated into the gap)",
                shifted.join(", ")
            ));
        }
        if !noisy.is_empty() {
            kinds.push(format!(
                "additive Gaussian pixel noise ({}; each frame draws its σ uniformly below that, \
                 each pixel its own deviate)",
                noisy.join(", ")
            ));
        }
        if !impulsive.is_empty() {
            kinds.push(format!(
                "impulse noise ({}; each frame draws its share uniformly below that, single \
                 pixels at uniform positions set to black or white)",
                impulsive.join(", ")
            ));
        }
        if kinds.is_empty() {
            return "none (no augmentation, no reward shaping beyond the task's).".into();
        }
        format!(
            "{}, drawn every decision anew from the trainer's RNG, and no reward shaping \
             beyond the task's. None of the held-out generators ({}) is drawn from.",
            kinds.join("; "),
            crate::augment::HELD_OUT_GENERATORS
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{ConditionScore, Track1Score};

    pub(super) fn row(step: u64, rates: [f64; 5], returns: [f64; 2]) -> Evaluated {
        let conditions: Vec<ConditionScore> = Condition::ALL
            .iter()
            .zip(rates)
            .enumerate()
            .map(|(i, (c, r))| ConditionScore {
                condition: c.name(),
                held_out: c.is_held_out(),
                episodes: 100,
                successes: (r * 100.0) as usize,
                success_rate: r,
                mean_return: returns.get(i).copied().unwrap_or(0.0),
                mean_length: 30.0,
            })
            .collect();
        let pairs: Vec<(Condition, f64)> = Condition::ALL.iter().copied().zip(rates).collect();
        Evaluated {
            phase: 1,
            path: format!("step-{step}.ckpt").into(),
            with: Vec::new(),
            step,
            minutes: step as f64,
            report: EvalReport {
                distance: 5.0,
                conditions,
                actions: ActionMode::Sampled,
                track1: Track1Score::of(&pairs).unwrap(),
                training_rate: crate::eval::training_rate(&pairs),
                decisions: 0,
                failures: Vec::new(),
            },
        }
    }

    #[test]
    fn protocol_a_never_looks_at_the_held_out_conditions() {
        // Condition order: normal, fog, clutter, contrast, rdk.
        let rows = [
            row(1, [0.9, 0.9, 1.0, 1.0, 1.0], [0.0, 0.0]),
            row(2, [1.0, 0.95, 0.1, 0.0, 0.0], [0.0, 0.0]),
            row(3, [0.8, 0.8, 0.9, 0.9, 0.9], [0.0, 0.0]),
        ];
        assert_eq!(
            choose(&rows, Protocol::TrainingPair, 0.0),
            Some(1),
            "step 2"
        );
        assert_eq!(choose(&rows, Protocol::Leaderboard, 0.0), Some(0), "step 1");
    }

    #[test]
    fn protocol_a_stops_at_the_first_checkpoint_near_the_best_pair() {
        let rows = [
            row(1, [0.9, 0.9, 1.0, 1.0, 1.0], [0.0, 0.0]),
            row(2, [0.99, 1.0, 0.5, 0.5, 0.5], [-9.0, -9.0]),
            row(3, [1.0, 1.0, 0.2, 0.2, 0.2], [-5.0, -5.0]),
            row(4, [1.0, 1.0, 0.1, 0.1, 0.1], [-4.0, -4.0]),
        ];
        let pick = |tolerance| {
            let chosen = choose(&rows, Protocol::TrainingPair, tolerance).unwrap();
            rows[chosen].step
        };
        assert_eq!(pick(0.01), 2, "99.5% is within a point of 100%");
        assert_eq!(
            pick(0.0),
            3,
            "the earliest of the best, whatever the return"
        );
        assert_eq!(pick(1.0), 1);
        // A checkpoint with nothing measured never wins over one with a measure.
        let mut unmeasured = row(1, [1.0, 1.0, 0.0, 0.0, 0.0], [0.0, 0.0]);
        unmeasured.report.training_rate = None;
        let measured = [unmeasured, row(2, [0.1, 0.1, 0.0, 0.0, 0.0], [0.0, 0.0])];
        assert_eq!(
            choose(&measured, Protocol::TrainingPair, 1.0),
            Some(1),
            "step 2"
        );
        assert!(choose(&[], Protocol::TrainingPair, 0.0).is_none());
    }

    #[test]
    fn protocol_b_ties_go_to_the_later_checkpoint() {
        let even = [
            row(1, [1.0, 1.0, 0.5, 0.5, 0.5], [0.0, 0.0]),
            row(2, [1.0, 1.0, 0.5, 0.5, 0.5], [0.0, 0.0]),
        ];
        assert_eq!(choose(&even, Protocol::Leaderboard, 0.0), Some(1), "step 2");
        assert!(choose(&[], Protocol::Leaderboard, 0.0).is_none());
    }

    #[test]
    fn a_decision_budget_splits_by_the_shares() {
        let recipe = Recipe::default(); // 0.6 and 0.33
        assert_eq!(phase_decisions(930, &recipe), [600, 330]);
        assert_eq!(phase_decisions(1_000_000, &recipe), [645_161, 354_839]);
        let one_phase = Recipe {
            phase2_share: 0.0,
            ..Recipe::default()
        };
        assert_eq!(phase_decisions(5000, &one_phase), [5000, 0]);
        assert_eq!(
            phase_decisions(1, &recipe),
            [1, 0],
            "phase 1 trains at least one"
        );
        let capped = |phase1_decisions, phase2_decisions| Recipe {
            phase1_decisions,
            phase2_decisions,
            ..Recipe::default()
        };
        assert_eq!(phase_decisions(930, &capped(Some(500), None)), [500, 330]);
        assert_eq!(phase_decisions(930, &capped(None, Some(30))), [600, 30]);
        assert_eq!(
            phase_decisions(930, &capped(Some(700), Some(400))),
            [600, 330],
            "a cap above the share changes nothing"
        );
    }

    #[test]
    fn a_report_reads_its_budget_also_as_older_reports_wrote_it() {
        #[derive(Deserialize)]
        struct Only {
            #[serde(alias = "budget_minutes", deserialize_with = "budget_read")]
            budget: Budget,
        }
        let read = |json: &str| serde_json::from_str::<Only>(json).unwrap().budget;
        assert_eq!(read(r#"{"budget_minutes": 60.0}"#), Budget::Minutes(60.0));
        for budget in [Budget::Minutes(0.5), Budget::Decisions(123_456)] {
            let json = format!(
                r#"{{"budget": {}}}"#,
                serde_json::to_string(&budget).unwrap()
            );
            assert_eq!(read(&json), budget, "{json}");
        }
    }

    #[test]
    fn phase_2_gets_its_share_or_what_the_evaluations_leave() {
        let min = |m: u64| Duration::from_secs(60 * m);
        assert_eq!(phase2_time(min(12), min(30), 7, 60.0), Ok(min(12)));
        assert_eq!(phase2_time(min(12), min(15), 7, 60.0), Ok(min(8)));
        assert_eq!(phase2_time(min(12), min(10), 7, 60.0), Ok(min(3)));
        let no_measure = phase2_time(min(12), min(30), 7, f64::NAN).unwrap_err();
        assert!(no_measure.contains("no measure"), "{no_measure}");
        let short = phase2_time(min(12), min(9), 7, 60.0).unwrap_err();
        assert!(short.contains("under a quarter"), "{short}");
        let one_phase = phase2_time(Duration::ZERO, min(30), 7, 60.0).unwrap_err();
        assert!(one_phase.contains("phase2_share is 0"), "{one_phase}");
    }

    #[test]
    fn a_recipe_that_trains_on_a_held_out_condition_is_refused() {
        let mut recipe = Recipe::default();
        assert_eq!(recipe.check(), Ok(()));
        recipe.conditions = "normal,contrast".into();
        let why = recipe.check().unwrap_err();
        assert!(
            why.contains("contrast") && why.contains("holds out"),
            "{why}"
        );
        recipe.conditions = "normal".into();
        recipe.phase2_share = 0.5;
        assert!(recipe.check().unwrap_err().contains("no time to evaluate"));
        recipe.phase2_share = 0.0;
        assert_eq!(recipe.check(), Ok(()), "0: phase 1 alone");
        recipe.phase2_share = -0.1;
        assert!(recipe.check().unwrap_err().contains("phase2_share: -0.1"));
        recipe.phase1_share = 0.0;
        assert!(recipe.check().unwrap_err().contains("phase1_share: 0"));
        recipe.phase1_share = 0.6;
        recipe.phase2_share = 0.3;
        recipe.pair_tolerance = f64::NAN;
        assert!(recipe.check().unwrap_err().contains("pair_tolerance: NaN"));
        recipe.pair_tolerance = 0.01;
        recipe.phase2_decisions = Some(1);
        assert_eq!(recipe.check(), Ok(()), "a cap of one decision");
        recipe.phase2_decisions = Some(0);
        assert!(recipe.check().unwrap_err().contains("phase2_decisions: 0"));
        recipe.phase2_decisions = None;
        recipe.phase1_decisions = Some(0);
        assert!(recipe.check().unwrap_err().contains("phase1_decisions: 0"));
        recipe.phase1_decisions = None;
        recipe.members = 0;
        assert!(recipe.check().unwrap_err().contains("members: 0"));
        recipe.members = 2;
        let why = recipe.check().unwrap_err();
        assert!(
            why.contains("members: 2 with phase2_share 0.3"),
            "an ensemble has no phase 2: {why}"
        );
        recipe.phase2_share = 0.0;
        assert_eq!(recipe.check(), Ok(()), "two members of phase 1 alone");
    }

    #[test]
    fn members_share_the_decisions_and_each_takes_the_next_seed() {
        let two = Recipe {
            phase2_share: 0.0,
            members: 2,
            ..Recipe::default()
        };
        assert_eq!(phase_decisions(5000, &two), [2500, 0]);
        assert_eq!(phase_decisions(1, &two), [1, 0], "each trains at least one");
        let capped = Recipe {
            phase1_decisions: Some(629_032),
            ..two.clone()
        };
        assert_eq!(
            phase_decisions(1_400_000, &capped),
            phase_decisions(
                700_000,
                &Recipe {
                    members: 1,
                    ..capped.clone()
                }
            ),
            "each member of --decisions 1400000 is the one-member run of 700000"
        );
        assert_eq!(phase_decisions(1_400_000, &capped), [629_032, 0]);
        // Member k trains seed S + k − 1 on arenas seeded from it: 16 arenas from seed 10
        // and from 11 cover 10..27.
        assert_eq!(Recipe::default().train_seeds(10), [10, 26]);
        assert_eq!(two.train_seeds(10), [10, 27]);
        assert_eq!(
            stages(&two),
            [(1, 1), (1, 2)],
            "phase 1 of each member, no phase 2"
        );
        assert_eq!(stages(&Recipe::default()), [(1, 1), (2, 1)]);
        assert_eq!(
            (phase_folder(1, 1), phase_folder(2, 1), phase_folder(1, 2)),
            ("phase1".into(), "phase2".into(), "phase1-member2".into())
        );
    }

    #[test]
    fn the_shipped_recipe_reads_and_names_its_phases() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
        let recipe = Recipe::load(&dir.join("track1.yaml")).unwrap();
        let (_, one) = phase_settings(&dir.join(&recipe.phase1)).unwrap();
        let (_, two) = phase_settings(&dir.join(&recipe.phase2)).unwrap();
        assert_eq!(
            (one, two),
            (ModelKind::SimpleNorm, ModelKind::SimpleGluNorm)
        );
    }
}
