//! `forage-train neural`: Track 2's score of a checkpoint on recording sessions, and
//! `forage-train neural synth`: a synthetic session to score.

use std::path::PathBuf;

use anyhow::{bail, Result};
use burn::tensor::backend::AutodiffBackend;
use forage_sim::render::{RenderConfig, RendererChoice};
use forage_train::checkpoint;
use forage_train::model::{ModelKind, ObsNorm, Policy, PolicyConfig};
use forage_train::neural::{self, ReadoutConfig, Session, SynthConfig};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct NeuralArgs {
    #[command(subcommand)]
    command: Option<NeuralCommand>,
    #[command(flatten)]
    score: ScoreArgs,
}

#[derive(clap::Subcommand)]
enum NeuralCommand {
    /// Write a synthetic session: frames forage renders along a random walk, spikes a known
    /// function of one layer of a model (plus Poisson noise), a few blackout stretches.
    Synth(SynthArgs),
}

#[derive(clap::Args)]
struct ScoreArgs {
    /// The model: a checkpoint file or a run folder (its newest checkpoint).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// A session (.npz in the competition's format); repeat for several.
    #[arg(long = "data")]
    data: Vec<PathBuf>,
    /// Only these layers (comma-separated names) [default: every layer].
    #[arg(long)]
    layers: Option<String>,
    /// Fit on the features as they are, without the sparse random projection.
    #[arg(long)]
    no_projection: bool,
    /// Seed of the projections (fold f: seed + f).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// One JSON object instead of tables.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct SynthArgs {
    /// The session file.
    #[arg(long)]
    out: PathBuf,
    /// Neurons.
    #[arg(long, default_value_t = 200)]
    neurons: usize,
    /// 100 ms bins.
    #[arg(long, default_value_t = 2000)]
    bins: usize,
    /// Seed of the walk, the weights, the spikes and the blackouts.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The model whose layer drives the spikes: a checkpoint [default: an untrained --model].
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// The untrained model, when no --checkpoint is given (weights seeded by --seed).
    #[arg(long, value_enum, default_value_t = ModelKind::SimpleGluNorm)]
    model: ModelKind,
    /// The layer that drives the spikes.
    #[arg(long, default_value = "dense.1")]
    layer: String,
    /// Mean spikes per bin.
    #[arg(long, default_value_t = 2.0)]
    rate: f64,
    /// Renderer of the frames: auto, cpu or wgpu.
    #[arg(long, value_enum, default_value_t = RendererChoice::Auto)]
    renderer: RendererChoice,
}

pub fn run<B: AutodiffBackend>(args: &NeuralArgs) -> Result<()> {
    match &args.command {
        Some(NeuralCommand::Synth(s)) => synth::<B>(s),
        None => score::<B>(&args.score),
    }
}

type Inner<B> = <B as AutodiffBackend>::InnerBackend;

fn model<B: AutodiffBackend>(
    checkpoint: &Option<PathBuf>,
    untrained: ModelKind,
    seed: u64,
    device: &B::Device,
) -> Result<(Policy<Inner<B>>, ObsNorm, String)> {
    Ok(match checkpoint {
        Some(given) => {
            let path = checkpoint::resolve(given)?;
            let (policy, meta) = checkpoint::load_policy::<B>(&path, device)?;
            let name = format!(
                "{} ({} at step {})",
                meta.model.kind.name(),
                path.display(),
                meta.step
            );
            (policy, meta.norm, name)
        }
        None => {
            let policy = PolicyConfig::new(untrained)
                .with_seed(seed)
                .init::<Inner<B>>(device);
            let name = format!("untrained {} (seed {seed})", untrained.name());
            (policy, ObsNorm::new(untrained.normalises()), name)
        }
    })
}

fn synth<B: AutodiffBackend>(args: &SynthArgs) -> Result<()> {
    let device = B::Device::default();
    let (policy, norm, name) = model::<B>(&args.checkpoint, args.model, args.seed, &device)?;
    let config = SynthConfig {
        out: args.out.clone(),
        neurons: args.neurons,
        bins: args.bins,
        seed: args.seed,
        layer: args.layer.clone(),
        rate: args.rate,
        ..SynthConfig::default()
    };
    let render = RenderConfig {
        renderer: args.renderer,
        ..RenderConfig::default()
    };
    let session = neural::synthesize(&policy, &norm, &config, render, &device)?;
    println!(
        "{}: {} bins ({} kept), {} neurons driven by {} of {name}",
        args.out.display(),
        session.bins(),
        session.kept().len(),
        args.neurons,
        args.layer
    );
    Ok(())
}

fn score<B: AutodiffBackend>(args: &ScoreArgs) -> Result<()> {
    let Some(given) = &args.checkpoint else {
        bail!("--checkpoint is required (a checkpoint file or a run folder)");
    };
    if args.data.is_empty() {
        bail!("--data is required: a session .npz (repeat for several)");
    }
    let device = B::Device::default();
    let (policy, norm, name) = model::<B>(&Some(given.clone()), ModelKind::Simple, 0, &device)?;
    let wanted: Option<Vec<String>> = args
        .layers
        .as_ref()
        .map(|l| l.split(',').map(|s| s.trim().to_string()).collect());
    let keep = |layer: &str| wanted.as_ref().is_none_or(|w| w.iter().any(|n| n == layer));
    let config = ReadoutConfig {
        project: !args.no_projection,
        seed: args.seed,
        ..ReadoutConfig::default()
    };
    let mut sessions = Vec::new();
    for path in &args.data {
        let session = Session::load(path)?;
        let needed = config.folds * config.smoothing;
        if session.kept().len() < needed {
            bail!(
                "{}: {} kept bins (of {}), expected at least {needed}: {} folds of at least one \
                 {}-bin smoothing window each",
                path.display(),
                session.kept().len(),
                session.bins(),
                config.folds,
                config.smoothing
            );
        }
        let bar = ProgressBar::new(session.kept().len() as u64);
        if args.json {
            bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
        }
        bar.set_style(
            ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} bins {elapsed}")
                .expect("template"),
        );
        bar.set_prefix(path.display().to_string());
        let scored = neural::score_session(
            &policy,
            &norm,
            &session,
            &config,
            &keep,
            &mut |done, _| bar.set_position(done as u64),
            &device,
        );
        bar.finish_and_clear();
        if scored.layers.is_empty() {
            bail!(
                "--layers {:?} names no layer of {name}",
                args.layers.as_deref().unwrap_or_default()
            );
        }
        if !args.json {
            println!(
                "{} ({} kept bins, {} neurons, {:.1} s, of which the forward {:.1} s):",
                scored.session, scored.bins, scored.neurons, scored.seconds, scored.forward_seconds
            );
            println!(
                "  {:<16} {:>9} {:>6} {:>9} {:>9}",
                "layer", "features", "k", "mean r", "seconds"
            );
            for l in &scored.layers {
                let best = if l.layer == scored.best_layer {
                    "  best"
                } else {
                    ""
                };
                println!(
                    "  {:<16} {:>9} {:>6} {:>9.4} {:>9.2}{best}",
                    l.layer, l.features, l.dims, l.mean_r, l.seconds
                );
            }
        }
        sessions.push(scored);
    }
    let pooled = neural::pool(sessions);
    if args.json {
        let mut value = serde_json::to_value(&pooled)?;
        value["model"] = name.into();
        value["projection"] = (!args.no_projection).into();
        println!("{}", serde_json::to_string(&value)?);
    } else {
        println!(
            "{name}: score {:.4} (mean r over {} neurons of {} sessions, each at its best layer)",
            pooled.score,
            pooled.neurons,
            pooled.sessions.len()
        );
    }
    Ok(())
}
