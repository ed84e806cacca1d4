//! `forage-sim`: the arena simulator's command line. With no subcommand it serves its arenas
//! over shared memory (`forage-sim --envs 64`).

mod serve;

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use forage_sim::bench::{self, RenderWork};
use forage_sim::render::{
    list_adapters, resolve, AdapterSummary, BackendChoice, PerturbationLook, PerturbationProfile,
    RenderConfig, Renderer, RendererChoice,
};
use forage_sim::snapshot::{contact_sheet, write_gif};
use forage_sim::wanderer::Wanderer;
use forage_sim::{
    ArenaBatch, BatchConfig, Condition, ConditionSchedule, CurriculumMode, StepBuffers,
};

#[derive(Parser)]
#[command(
    name = "forage-sim",
    version,
    about = "Batched arenas of the Mouse vs. AI foraging task; with no subcommand, serves them \
             over shared memory"
)]
struct Cli {
    /// Threads the renderer may use (default: every core): the CPU renderer's pool, and Mesa's
    /// rasteriser under wgpu (LP_NUM_THREADS), so that simulator and trainer can share a small
    /// machine. No effect on a GPU's own threads.
    #[arg(long, global = true)]
    render_threads: Option<usize>,
    /// The perturbations' look: calibrated to the competition's build, or harsh (forage's
    /// first look: white fog, contrast that inverts and all but erases the image).
    #[arg(long, global = true, value_enum, default_value_t = PerturbationProfile::Calibrated)]
    perturbation_profile: PerturbationProfile,
    /// A YAML (or JSON) file of render settings that replace the profile's, only the keys it
    /// names: e.g. `perturbations: {contrast: {mod_low: 0.75}}` or `strength: {contrast:
    /// 0.5}` (see `forage-train eval --look`).
    #[arg(long, global = true)]
    look: Option<std::path::PathBuf>,
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    serve: serve::ServeArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Throughput: physics and rules alone, or (--render) the renderer and the whole step.
    Bench(BenchArgs),
    /// The graphics adapters found, the one `--backend` picks, and the renderer `auto` takes.
    Info {
        /// Adapter choice.
        #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
        backend: BackendChoice,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// A PNG contact sheet of every arena's view after some seeded random decisions.
    Snapshot(SnapshotArgs),
    /// An animated GIF of one arena walking about.
    Record(RecordArgs),
    /// Serve the arenas over shared memory (the same as no subcommand).
    Serve(serve::ServeArgs),
    /// A client of a running server: random actions, decisions/s and round-trip latency.
    Client(serve::ClientArgs),
    /// The shared-memory protocol for a batch as JSON (constants, header fields, message
    /// sections, service names): what clients in other languages read it by.
    Protocol {
        /// Arenas in the batch.
        #[arg(long, default_value_t = 64)]
        envs: usize,
    },
}

#[derive(clap::Args)]
struct BenchArgs {
    /// Measure the renderer (frames/s per condition, the empty pass, the whole step).
    #[arg(long)]
    render: bool,
    /// Measure the simulator serving a random client in another process over shared memory,
    /// beside the in-process step [default envs: 16,64,256].
    #[arg(long, conflicts_with = "render")]
    ipc: bool,
    /// With --ipc: serve in this many parts that take turns (see `forage-sim --split`).
    #[arg(long, default_value_t = 1)]
    split: usize,
    /// With --ipc: both sides poll instead of sleeping on events.
    #[arg(long)]
    spin: bool,
    /// Arena counts, comma-separated [default: 1,16,64,256,1024; with --render 1,16,64,256].
    #[arg(long, value_delimiter = ',')]
    envs: Option<Vec<usize>>,
    /// Physics thread counts, comma-separated (with --render: the step's, first value).
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    threads: Vec<usize>,
    /// Conditions for --render, comma-separated names.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "normal,fog,clutter,contrast,rdk"
    )]
    conditions: Vec<String>,
    /// Renderers for --render and --ipc, comma-separated (auto, cpu, wgpu): with several,
    /// each measurement is made on each, side by side.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "auto")]
    renderer: Vec<RendererChoice>,
    /// Adapter choice of the wgpu renderer.
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    backend: BackendChoice,
    /// Seconds timed per measurement (plus a tenth as warm-up).
    #[arg(long, default_value_t = 1.0)]
    seconds: f64,
    /// Print one JSON object per line (shared/DESIGN.md §6) and nothing else on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct SnapshotArgs {
    /// Number of arenas (tiles).
    #[arg(long, default_value_t = 16)]
    envs: usize,
    /// normal, fog, clutter, contrast, rdk, a comma-separated list (arena i gets the i-th, in
    /// turn), or mixed (all five).
    #[arg(long, default_value = "normal")]
    condition: String,
    /// Batch seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Seeded random decisions before the picture.
    #[arg(long, default_value_t = 10)]
    steps: usize,
    /// Fix the target distance (evaluation mode) instead of the training curriculum's d = 1.
    #[arg(long)]
    distance: Option<f32>,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// Renderer.
    #[arg(long, value_enum, default_value_t = RendererChoice::Auto)]
    renderer: RendererChoice,
    /// Adapter choice of the wgpu renderer.
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    backend: BackendChoice,
}

#[derive(clap::Args)]
struct RecordArgs {
    /// Simulated seconds to record (10 decisions a second).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// normal, fog, clutter, contrast or rdk.
    #[arg(long, default_value = "normal")]
    condition: String,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output GIF.
    #[arg(long)]
    out: PathBuf,
    /// Renderer.
    #[arg(long, value_enum, default_value_t = RendererChoice::Auto)]
    renderer: RendererChoice,
    /// Adapter choice of the wgpu renderer.
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    backend: BackendChoice,
}

fn main() -> Result<()> {
    forage_sim::render::quiet_headless_mesa();
    let cli = Cli::parse();
    let threads = match cli.render_threads {
        Some(0) => bail!("--render-threads 0 is invalid: expected at least 1 thread"),
        Some(threads) => {
            // Read by Mesa when the first device opens; no other thread runs yet.
            std::env::set_var("LP_NUM_THREADS", threads.to_string());
            threads
        }
        None => RenderConfig::default().threads,
    };
    let mut base = RenderConfig {
        threads,
        perturbations: PerturbationLook::of(cli.perturbation_profile),
        ..RenderConfig::default()
    };
    if let Some(look) = &cli.look {
        base = base
            .with_overrides_from(look)
            .with_context(|| format!("--look {}", look.display()))?;
    }
    let render = |renderer: RendererChoice, backend: BackendChoice| RenderConfig {
        renderer,
        backend,
        ..base.clone()
    };
    match cli.command {
        None => serve::run_serve(&cli.serve, &base),
        Some(Command::Serve(args)) => serve::run_serve(&args, &base),
        Some(Command::Client(args)) => serve::run_client(&args),
        Some(Command::Bench(args)) if args.render => run_render_bench(&args, &base),
        Some(Command::Bench(args)) if args.ipc => serve::run_ipc_bench(&serve::IpcBench {
            envs: args.envs.clone().unwrap_or_else(|| vec![16, 64, 256]),
            threads: *args.threads.first().context("--threads needs a value")?,
            render_threads: cli.render_threads,
            split: args.split,
            spin: args.spin,
            renderers: args.renderer.clone(),
            backend: args.backend,
            seconds: duration(args.seconds)?.as_secs_f64(),
            json: args.json,
        }),
        Some(Command::Bench(args)) => run_physics_bench(&args),
        Some(Command::Info { backend, json }) => run_info(backend, json),
        Some(Command::Protocol { envs }) => {
            let camera = forage_sim::camera::CameraConfig::default();
            let shape = forage_ipc::Shape {
                arenas: envs,
                height: camera.height as usize,
                width: camera.width as usize,
            };
            println!(
                "{}",
                serde_json::to_string_pretty(&forage_ipc::Description::new(shape))?
            );
            Ok(())
        }
        Some(Command::Snapshot(args)) => run_snapshot(&args, render(args.renderer, args.backend)),
        Some(Command::Record(args)) => run_record(&args, render(args.renderer, args.backend)),
    }
}

fn duration(seconds: f64) -> Result<Duration> {
    if !(seconds.is_finite() && seconds > 0.0) {
        bail!("--seconds {seconds} is invalid: expected a number above 0");
    }
    Ok(Duration::from_secs_f64(seconds))
}

fn run_physics_bench(args: &BenchArgs) -> Result<()> {
    let duration = duration(args.seconds)?;
    let envs = args
        .envs
        .clone()
        .unwrap_or_else(|| vec![1, 16, 64, 256, 1024]);
    // Every setting checked before the table's header, so a refusal prints nothing.
    for (&n, &threads) in envs
        .iter()
        .flat_map(|n| args.threads.iter().map(move |t| (n, t)))
    {
        BatchConfig {
            num_arenas: n,
            threads,
            ..BatchConfig::default()
        }
        .validate()
        .with_context(|| format!("benchmark of {n} arenas on {threads} threads"))?;
    }
    if !args.json {
        println!(
            "physics + rules, random actions, default scene, {:.1} s each",
            args.seconds
        );
        println!(
            "{:>6} {:>8} {:>14} {:>14} {:>16}",
            "envs", "threads", "decisions/s", "batch steps/s", "us/decision/thr"
        );
        println!("(threads: those the steps ran on, \"1 of 2\" where a batch under 32 arenas steps on one)");
    }
    for &n in &envs {
        for &threads in &args.threads {
            let r = bench::physics(n, threads, duration)
                .with_context(|| format!("benchmark of {n} arenas on {threads} threads"))?;
            if args.json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                let threads = if r.threads == r.threads_requested {
                    r.threads.to_string()
                } else {
                    format!("{} of {}", r.threads, r.threads_requested)
                };
                println!(
                    "{:>6} {:>8} {:>14.0} {:>14.1} {:>16.2}",
                    r.envs, threads, r.sps, r.batch_steps_per_s, r.us_per_decision_thread
                );
            }
        }
    }
    Ok(())
}

fn run_render_bench(args: &BenchArgs, base: &RenderConfig) -> Result<()> {
    let duration = duration(args.seconds)?;
    let envs = args.envs.clone().unwrap_or_else(|| vec![1, 16, 64, 256]);
    let conditions = args
        .conditions
        .iter()
        .map(|c| {
            Condition::parse(c).with_context(|| {
                format!(
                    "--conditions {c} is unknown: expected normal, fog, clutter, contrast or rdk"
                )
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let threads = *args.threads.first().context("--threads needs a value")?;
    let run = |n: usize, renderer: RendererChoice, work: RenderWork, physics: bool| {
        let config = RenderConfig {
            renderer,
            backend: args.backend,
            ..base.clone()
        };
        bench::render(n, threads, work, physics, config, duration)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("{} render benchmark of {n} arenas", renderer.name()))
    };
    let renderers = &args.renderer;
    let mut header_done = false;
    for &n in &envs {
        // One row per measurement, one column per renderer.
        let mut rows: Vec<(String, Vec<f64>)> = Vec::new();
        let mut names = Vec::new();
        for (k, &renderer) in renderers.iter().enumerate() {
            let mut record = |label: String, r: &bench::RenderBenchResult| -> Result<()> {
                if args.json {
                    println!("{}", serde_json::to_string(r)?);
                }
                match rows.iter_mut().find(|(l, _)| *l == label) {
                    Some((_, v)) => v.push(r.sps),
                    None => rows.push((label, vec![r.sps])),
                }
                Ok(())
            };
            let empty = run(n, renderer, RenderWork::Empty, false)?;
            record("empty".into(), &empty)?;
            if names.len() == k {
                names.push(format!("{} ({})", empty.renderer, empty.adapter));
            }
            for &c in &conditions {
                let r = run(n, renderer, RenderWork::Scene(c), false)?;
                record(c.name().into(), &r)?;
            }
            let step = run(n, renderer, RenderWork::Scene(Condition::Normal), true)?;
            record("step".into(), &step)?;
        }
        if args.json {
            continue;
        }
        if !header_done {
            println!(
                "frames/s by renderer, {:.1} s each; step = decisions/s of physics ({threads} \
                 thr) + render into the frame buffer",
                args.seconds
            );
            for (name, choice) in names.iter().zip(renderers) {
                println!("  {:>5}: {name}", choice.name());
            }
            print!("{:>6} {:>10}", "envs", "condition");
            for choice in renderers {
                print!(" {:>12}", choice.name());
            }
            println!();
            header_done = true;
        }
        for (label, values) in &rows {
            print!("{n:>6} {label:>10}");
            for v in values {
                print!(" {v:>12.0}");
            }
            println!();
        }
    }
    Ok(())
}

fn run_info(backend: BackendChoice, json: bool) -> Result<()> {
    let adapters: Vec<AdapterSummary> = list_adapters(BackendChoice::Auto)
        .iter()
        .map(AdapterSummary::from)
        .collect();
    let chosen = list_adapters(backend).first().map(AdapterSummary::from);
    let auto = resolve(RendererChoice::Auto, backend);
    if json {
        println!(
            "{}",
            serde_json::json!({
                "adapters": adapters, "chosen": chosen, "backend": backend, "auto": auto,
            })
        );
        return Ok(());
    }
    println!("adapters found:");
    for a in &adapters {
        println!(
            "  {:<44} {:<7} {:<14} {}",
            a.name, a.backend, a.device_type, a.driver
        );
    }
    if adapters.is_empty() {
        println!("  (none)");
    }
    match chosen {
        Some(a) => println!(
            "--renderer wgpu --backend {backend:?} renders on: {} ({})",
            a.name, a.backend
        ),
        None => println!(
            "--renderer wgpu: {}",
            forage_sim::render::RenderError::NoAdapter { backend }
        ),
    }
    println!(
        "--renderer auto takes {}: {}",
        auto.renderer.name(),
        auto.reason
    );
    Ok(())
}

fn run_snapshot(args: &SnapshotArgs, render: RenderConfig) -> Result<()> {
    let mut batch = ArenaBatch::new(BatchConfig {
        num_arenas: args.envs,
        seed: args.seed,
        conditions: ConditionSchedule::parse(&args.condition).context("--condition")?,
        curriculum: match args.distance {
            Some(distance) => CurriculumMode::Evaluation { distance },
            None => CurriculumMode::default(),
        },
        ..BatchConfig::default()
    })?;
    let mut renderer = Renderer::new(render, &batch)?;
    let mut out = StepBuffers::new(args.envs);
    let mut walker = Wanderer::new(args.envs, args.seed);
    for _ in 0..args.steps {
        batch.step(walker.actions(), &mut out.as_outputs())?;
    }
    let mut frames = vec![0u8; args.envs * renderer.frame_bytes()];
    renderer.render(&batch, &mut frames)?;
    let camera = &batch.config().task.camera;
    contact_sheet(&frames, camera.width, camera.height)
        .save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!(
        "wrote {} ({} tiles, {} on {})",
        args.out.display(),
        args.envs,
        args.condition,
        renderer.info().adapter
    );
    Ok(())
}

fn run_record(args: &RecordArgs, render: RenderConfig) -> Result<()> {
    let steps = (duration(args.seconds)?.as_secs_f64() * 10.0).round() as usize;
    let mut batch = ArenaBatch::new(BatchConfig {
        num_arenas: 1,
        seed: args.seed,
        conditions: ConditionSchedule::parse(&args.condition).context("--condition")?,
        ..BatchConfig::default()
    })?;
    let mut renderer = Renderer::new(render, &batch)?;
    let mut out = StepBuffers::new(1);
    let mut walker = Wanderer::new(1, args.seed);
    let mut frames = vec![0u8; steps * renderer.frame_bytes()];
    for frame in frames.chunks_exact_mut(renderer.frame_bytes()) {
        renderer.render(&batch, frame)?;
        batch.step(walker.actions(), &mut out.as_outputs())?;
    }
    let camera = &batch.config().task.camera;
    write_gif(&args.out, &frames, camera.width, camera.height, 3, 100)
        .with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!("wrote {} ({steps} frames)", args.out.display());
    Ok(())
}
