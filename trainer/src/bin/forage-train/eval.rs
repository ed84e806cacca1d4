//! `forage-train eval`: the Track 1 table of a checkpoint, or the ranking of a run's.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use burn::tensor::backend::AutodiffBackend;
use forage_sim::render::{BackendChoice, RenderConfig, RendererChoice};
use forage_sim::Condition;
use forage_train::checkpoint;
use forage_train::eval::{evaluate, EvalConfig, EvalReport};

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
    /// Sample actions from the policy instead of taking its mean.
    #[arg(long)]
    stochastic: bool,
    /// Rank every checkpoint of the run folder (the best is often not the last).
    #[arg(long)]
    all_checkpoints: bool,
    /// One JSON object per checkpoint instead of tables.
    #[arg(long)]
    json: bool,
    /// Renderer: auto, cpu or wgpu.
    #[arg(long, value_enum, default_value_t = RendererChoice::Auto)]
    renderer: RendererChoice,
    /// Adapter of the wgpu renderer.
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    backend: BackendChoice,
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

fn one<B: AutodiffBackend>(path: &Path, config: &EvalConfig) -> Result<(u64, EvalReport)> {
    let device = B::Device::default();
    let (policy, meta) = checkpoint::load_policy::<B>(path, &device)?;
    let report = evaluate(&policy, &meta.norm, config, &device)
        .with_context(|| format!("evaluating {}", path.display()))?;
    Ok((meta.step, report))
}

fn json_line(path: &Path, step: u64, report: &EvalReport) -> Result<String> {
    let mut value = serde_json::to_value(report)?;
    value["checkpoint"] = path.display().to_string().into();
    value["step"] = step.into();
    Ok(serde_json::to_string(&value)?)
}

/// The number a run's checkpoints are ranked by: the Track 1 score, or the mean success rate
/// when only one side of it was evaluated.
fn rank_score(report: &EvalReport) -> f64 {
    report.track1.unwrap_or_else(|| {
        let n = report.conditions.len().max(1) as f64;
        report
            .conditions
            .iter()
            .map(|c| c.success_rate)
            .sum::<f64>()
            / n
    })
}

pub fn run<B: AutodiffBackend>(args: &EvalArgs) -> Result<()> {
    let config = EvalConfig {
        episodes: args.episodes,
        conditions: conditions(&args.conditions)?,
        arenas_per_condition: args.arenas_per_condition,
        distance: args.distance,
        seed: args.seed,
        stochastic: args.stochastic,
        render: RenderConfig {
            renderer: args.renderer,
            backend: args.backend,
            ..RenderConfig::default()
        },
    };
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
        let (step, report) = one::<B>(path, &config)?;
        let score = rank_score(&report);
        if args.json {
            println!("{}", json_line(path, step, &report)?);
        } else if args.all_checkpoints {
            let rates: Vec<String> = report
                .conditions
                .iter()
                .map(|c| format!("{} {:.0}%", c.condition, 100.0 * c.success_rate))
                .collect();
            println!(
                "step {step:>9}  {}  score {score:.4}  ({:.0} s)",
                rates.join("  "),
                started.elapsed().as_secs_f64()
            );
        } else {
            println!(
                "{} (step {step}), d = {}, {} episodes per condition, {} actions, seed {}:",
                path.display(),
                config.distance,
                report.conditions.first().map_or(0, |c| c.episodes),
                if config.stochastic { "sampled" } else { "mean" },
                config.seed
            );
            print!("{}", report.table());
        }
        if best.as_ref().is_none_or(|b| score > b.0) {
            best = Some((score, path.clone(), step, report));
        }
    }
    if let (true, false, Some((score, path, step, report))) =
        (args.all_checkpoints, args.json, best)
    {
        println!("best: {} (step {step}, score {score:.4})", path.display());
        print!("{}", report.table());
    }
    Ok(())
}
