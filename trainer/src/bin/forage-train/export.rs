//! `forage-train export`: a checkpoint as the ONNX file the competition's build loads.

use std::path::PathBuf;

use anyhow::{Context, Result};
use burn::tensor::backend::AutodiffBackend;
use forage_sim::render::{RenderConfig, RendererChoice};
use forage_train::model::{ModelKind, ObsNorm, PolicyConfig};
use forage_train::{checkpoint, onnx};

#[derive(clap::Args)]
pub struct ExportArgs {
    /// A checkpoint file, or a run folder (its newest checkpoint).
    #[arg(
        long,
        required_unless_present = "untrained",
        conflicts_with = "untrained"
    )]
    checkpoint: Option<PathBuf>,
    /// Export a freshly initialised network of this model instead (seeded by --seed): to
    /// try the submission path before training.
    #[arg(long, value_enum)]
    untrained: Option<ModelKind>,
    /// Seed of the --untrained network's weights.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Further checkpoints (repeatable) exported with --checkpoint as one ensemble, which
    /// acts as `eval --checkpoint C --with C2` does: the average of the members' means.
    #[arg(long = "with", value_name = "CHECKPOINT", requires = "checkpoint")]
    with: Vec<PathBuf>,
    /// The ONNX file.
    #[arg(long, default_value = "agent.onnx")]
    out: PathBuf,
    /// Also write this .npz: frames rendered by forage and the policy's mean actions on them
    /// (what a test checks an ONNX runtime against).
    #[arg(long)]
    probe: Option<PathBuf>,
    /// Frames in the probe.
    #[arg(long, default_value_t = 64)]
    probe_frames: usize,
    /// Seed of the probe's arenas and walk.
    #[arg(long, default_value_t = 0)]
    probe_seed: u64,
    /// Renderer of the probe frames: auto, cpu or wgpu.
    #[arg(long, value_enum, default_value_t = RendererChoice::Auto)]
    renderer: RendererChoice,
}

pub fn run<B: AutodiffBackend>(args: &ExportArgs) -> Result<()> {
    let device = B::Device::default();
    let (policy, config, norm, source) = match (&args.checkpoint, args.untrained) {
        (Some(given), _) => {
            let path = checkpoint::resolve(given)?;
            let (policy, meta) = checkpoint::load_policy::<B>(&path, &device)?;
            let source = format!("{} at step {}", path.display(), meta.step);
            (policy, meta.model, meta.norm, source)
        }
        (None, Some(kind)) => {
            let config = PolicyConfig::new(kind).with_seed(args.seed);
            let policy = config.init::<B::InnerBackend>(&device);
            let norm = ObsNorm::new(kind.normalises());
            (
                policy,
                config,
                norm,
                format!("untrained, seed {}", args.seed),
            )
        }
        (None, None) => unreachable!("clap requires --checkpoint or --untrained"),
    };
    let mut others = Vec::with_capacity(args.with.len());
    let mut sources = vec![source];
    for given in &args.with {
        let path = checkpoint::resolve(given)?;
        let (other, meta) = checkpoint::load_policy::<B>(&path, &device)?;
        let (mine, theirs) = (
            (config.height, config.width, config.action_dims),
            (meta.model.height, meta.model.width, meta.model.action_dims),
        );
        anyhow::ensure!(
            mine == theirs,
            "--with {}: frames {}×{} and {} actions, expected those of --checkpoint ({}×{}, {})",
            path.display(),
            theirs.1,
            theirs.0,
            theirs.2,
            mine.1,
            mine.0,
            mine.2
        );
        sources.push(format!("{} at step {}", path.display(), meta.step));
        others.push((other, meta.model, meta.norm));
    }
    let source = sources.join(" + ");
    let members: Vec<_> = std::iter::once((&policy, &config, &norm))
        .chain(others.iter().map(|(p, c, n)| (p, c, n)))
        .collect();
    let model = onnx::export_ensemble(&members, &[("forage.source", source.clone())]);
    onnx::write(&model, &args.out)?;
    println!(
        "{}: {} ({source}), actions {}, opset {}",
        args.out.display(),
        members
            .iter()
            .map(|(_, c, _)| c.kind.name())
            .collect::<Vec<_>>()
            .join(" + "),
        onnx::ACTION_TRANSFORM,
        onnx::OPSET
    );
    if let Some(probe) = &args.probe {
        anyhow::ensure!(
            args.probe_frames > 0,
            "--probe-frames 0: expected at least one frame"
        );
        let render = RenderConfig {
            renderer: args.renderer,
            ..RenderConfig::default()
        };
        let members: Vec<_> = members.iter().map(|(p, _, n)| (*p, *n)).collect();
        onnx::write_probe(
            probe,
            &members,
            args.probe_frames,
            args.probe_seed,
            render,
            &device,
        )
        .with_context(|| format!("--probe {}", probe.display()))?;
        println!("{}: {} probe frames", probe.display(), args.probe_frames);
    }
    Ok(())
}
