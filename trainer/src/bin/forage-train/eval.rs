//! `forage-train eval`: the Track 1 table of a checkpoint, or the ranking of a run's.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use burn::tensor::backend::AutodiffBackend;
use forage_sim::render::{
    BackendChoice, PerturbationLook, PerturbationProfile, RenderConfig, RendererChoice,
};
use forage_sim::Condition;
use forage_train::checkpoint;
use forage_train::eval::{evaluate_ensemble, ActionMode, EvalConfig, EvalReport, FrameStress};

/// What `--all-checkpoints` ranks by.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RankBy {
    /// The leaderboard's Track 1 score, ½·ASR + ½·MSR over the conditions evaluated.
    Score,
    /// The mean success rate on normal and fog, for a competitor who holds nothing out.
    Training,
}

#[derive(clap::Args)]
pub struct EvalArgs {
    /// A checkpoint file, or a run folder (its newest checkpoint; each of them with
    /// --all-checkpoints).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Episodes per condition (rounded up to a multiple of --arenas-per-condition).
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// `all`, or a comma-separated list of normal, fog, clutter, contrast, rdk.
    #[arg(long, default_value = "all")]
    conditions: String,
    /// Arenas per condition, all conditions in one batch.
    #[arg(long, default_value_t = 10)]
    arenas_per_condition: usize,
    /// Target distance (the competition scores at 5).
    #[arg(long, default_value_t = 5.0)]
    distance: f32,
    /// Arena seeds are seed + arena id.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Actions: sampled from the policy's Gaussian (as the competition's build acts, seeded
    /// by --seed) or its mean.
    #[arg(long, value_enum, default_value_t = ActionMode::Sampled)]
    actions: ActionMode,
    /// Rank every checkpoint of the run folder (the best is often not the last).
    #[arg(long)]
    all_checkpoints: bool,
    /// What --all-checkpoints ranks by: the leaderboard's score, or the training pair's
    /// (normal, fog) mean success rate.
    #[arg(long, value_enum, default_value_t = RankBy::Score)]
    rank_by: RankBy,
    /// One JSON object per checkpoint instead of tables.
    #[arg(long)]
    json: bool,
    /// Renderer: auto, cpu or wgpu.
    #[arg(long, value_enum, default_value_t = RendererChoice::Auto)]
    renderer: RendererChoice,
    /// Adapter of the wgpu renderer.
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    backend: BackendChoice,
    /// The perturbations' look: calibrated to the competition's build, or harsh (forage's
    /// first look, for reproducing earlier tables).
    #[arg(long, value_enum, default_value_t = PerturbationProfile::Calibrated)]
    perturbation_profile: PerturbationProfile,
    /// A YAML (or JSON) file of render settings that replace the profile's, only the keys it
    /// names: e.g. `perturbations: {contrast: {mod_low: 0.75}}` or `strength: {contrast:
    /// 0.5}`, to sweep one perturbation's parameter (a robustness curve) without a rebuild.
    #[arg(long)]
    look: Option<PathBuf>,
    /// Keep this many failed episodes per condition as pictures in --record-dir: a GIF, a
    /// PNG sheet of every frame and a CSV of the actions each (the first to end).
    #[arg(
        long,
        default_value_t = 0,
        requires = "record_dir",
        conflicts_with = "all_checkpoints"
    )]
    record_failures: usize,
    /// Folder of the recorded failures.
    #[arg(long)]
    record_dir: Option<PathBuf>,
    /// Corrupt every frame the policy sees with a training-time augmentation at this
    /// maximum, drawn per frame: pixel-noise:SIGMA, impulse-noise:SHARE or gain-jitter:LOSS
    /// (a stress test of normal and fog that uses no held-out generator).
    #[arg(long)]
    stress: Option<FrameStress>,
    /// Further checkpoints (files or run folders, repeatable) that act with --checkpoint as
    /// one ensemble: each sees the same frames through its own statistics, and the arenas
    /// act on the average of the members' means (and standard deviations).
    #[arg(
        long = "with",
        value_name = "CHECKPOINT",
        conflicts_with = "all_checkpoints"
    )]
    with: Vec<PathBuf>,
}

fn conditions(list: &str) -> Result<Vec<Condition>> {
    if list.trim().eq_ignore_ascii_case("all") {
        return Ok(Condition::ALL.to_vec());
    }
    list.split(',')
        .map(|name| {
            Condition::parse(name).with_context(|| {
                format!(
                    "--conditions: {name:?} is unknown: expected all, or a comma-separated list \
                     of normal, fog, clutter, contrast, rdk"
                )
            })
        })
        .collect()
}

/// `path`'s step and report, acting alone or as an ensemble with `with`.
fn one<B: AutodiffBackend>(
    path: &Path,
    with: &[PathBuf],
    config: &EvalConfig,
) -> Result<(u64, EvalReport)> {
    let device = B::Device::default();
    let (policy, meta) = checkpoint::load_policy::<B>(path, &device)?;
    let others = with
        .iter()
        .map(|other| {
            let other = checkpoint::resolve(other)?;
            Ok(checkpoint::load_policy::<B>(&other, &device)?)
        })
        .collect::<Result<Vec<_>>>()?;
    let members: Vec<_> = std::iter::once((&policy, &meta.norm))
        .chain(others.iter().map(|(p, m)| (p, &m.norm)))
        .collect();
    let report = evaluate_ensemble(&members, config, &device)
        .with_context(|| format!("evaluating {}", path.display()))?;
    Ok((meta.step, report))
}

fn json_line(
    path: &Path,
    step: u64,
    report: &EvalReport,
    args: &EvalArgs,
    render: &RenderConfig,
) -> Result<String> {
    let mut value = serde_json::to_value(report)?;
    value["checkpoint"] = path.display().to_string().into();
    value["step"] = step.into();
    if !args.with.is_empty() {
        value["ensemble_with"] = args
            .with
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .into();
    }
    value["perturbation_profile"] = args.perturbation_profile.name().into();
    if let Some(stress) = &args.stress {
        value["stress"] = stress.name().into();
    }
    if let Some(look) = &args.look {
        // The settings themselves, so that rows of a sweep that rewrote one file differ.
        value["look_file"] = look.display().to_string().into();
        value["look"] = serde_json::json!({
            "perturbations": render.perturbations,
            "strength": render.strength,
        });
    }
    Ok(serde_json::to_string(&value)?)
}

/// The number a run's checkpoints are ranked by.
fn rank_score(report: &EvalReport, by: RankBy) -> Result<f64> {
    match by {
        RankBy::Score => Ok(report.track1.score),
        RankBy::Training => report
            .training_rate
            .context("no training condition (normal, fog) was evaluated"),
    }
}

pub fn run<B: AutodiffBackend>(args: &EvalArgs) -> Result<()> {
    let mut render = RenderConfig {
        renderer: args.renderer,
        backend: args.backend,
        perturbations: PerturbationLook::of(args.perturbation_profile),
        ..RenderConfig::default()
    };
    if let Some(look) = &args.look {
        render = render
            .with_overrides_from(look)
            .with_context(|| format!("--look {}", look.display()))?;
    }
    let config = EvalConfig {
        episodes: args.episodes,
        conditions: conditions(&args.conditions)?,
        arenas_per_condition: args.arenas_per_condition,
        distance: args.distance,
        seed: args.seed,
        actions: args.actions,
        render,
        record_failures: args.record_failures,
        stress: args.stress,
    };
    if args.rank_by == RankBy::Training && config.conditions.iter().all(|c| c.is_held_out()) {
        bail!(
            "--rank-by training needs normal or fog among --conditions {:?}: none was evaluated",
            args.conditions
        );
    }
    let paths = if args.all_checkpoints {
        if !args.checkpoint.is_dir() {
            bail!(
                "--all-checkpoints needs a run folder, got the file {}",
                args.checkpoint.display()
            );
        }
        let all = checkpoint::list(&args.checkpoint);
        if all.is_empty() {
            Err(checkpoint::CheckpointError::Empty(args.checkpoint.clone()))?;
        }
        all
    } else {
        vec![checkpoint::resolve(&args.checkpoint)?]
    };
    let mut best: Option<(f64, PathBuf, u64, EvalReport)> = None;
    for path in &paths {
        let started = std::time::Instant::now();
        let (step, report) = one::<B>(path, &args.with, &config)?;
        let score = rank_score(&report, args.rank_by)?;
        if args.json {
            println!("{}", json_line(path, step, &report, args, &config.render)?);
        } else if args.all_checkpoints {
            println!(
                "step {step:>9}  {}  ({:.0} s)",
                report.track1_line(),
                started.elapsed().as_secs_f64()
            );
        } else {
            println!(
                "{}{} (step {step}), d = {}, {} episodes per condition, {} actions, seed {}, {} \
                 perturbations{}{}:",
                path.display(),
                args.with
                    .iter()
                    .map(|p| format!(" + {}", p.display()))
                    .collect::<String>(),
                config.distance,
                report.conditions.first().map_or(0, |c| c.episodes),
                config.actions.name(),
                config.seed,
                args.perturbation_profile.name(),
                args.look
                    .as_ref()
                    .map_or(String::new(), |f| format!(" as changed by {}", f.display())),
                args.stress.map_or(String::new(), |s| format!(
                    ", every frame under {}",
                    s.name()
                ))
            );
            print!("{}", report.table());
        }
        if let Some(dir) = &args.record_dir {
            for episode in &report.failures {
                let gif = episode.write(dir)?;
                println!(
                    "failed {} episode ({} decisions): {}",
                    episode.condition.name(),
                    episode.actions.len(),
                    gif.display()
                );
            }
        }
        if best.as_ref().is_none_or(|b| score > b.0) {
            best = Some((score, path.clone(), step, report));
        }
    }
    if let (true, false, Some((score, path, step, report))) =
        (args.all_checkpoints, args.json, best)
    {
        let by = match args.rank_by {
            RankBy::Score => "score",
            RankBy::Training => "training-pair rate",
        };
        println!("best: {} (step {step}, {by} {score:.4})", path.display());
        print!("{}", report.table());
    }
    Ok(())
}
