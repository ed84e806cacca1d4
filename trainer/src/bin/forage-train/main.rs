//! `forage-train`: PPO on the forage arenas, in this process (`--envs 64`) or against a
//! running `forage-sim` over shared memory (`--ipc`). The backend is named here alone.

mod bench;
mod eval;
mod export;
mod neural;

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use burn::backend::{Autodiff, NdArray};
use clap::{Parser, Subcommand};
use forage_sim::render::{
    BackendChoice, PerturbationLook, PerturbationProfile, RenderConfig, RendererChoice,
};
use forage_sim::{BatchConfig, ConditionSchedule, CurriculumMode};
use forage_train::checkpoint;
use forage_train::env::{InProcessEnv, IpcEnv, VecEnv};
use forage_train::mlagents::{self, TrainerSettings};
use forage_train::model::{GluStart, ModelKind, NormScope, PolicyConfig, POLICY_HEAD_GAIN};
use forage_train::ppo::shards::DEFAULT_MINIBATCH_SHARDS;
use forage_train::ppo::PpoConfig;
use forage_train::session::{self, CheckpointSchedule, RunEnd, RunOptions};
use forage_train::train::Trainer;

/// The training backend: burn's ndarray CPU backend under autodiff.
type Backend = Autodiff<NdArray>;

/// burn allocates every intermediate tensor afresh. glibc hands blocks of this size out as new
/// mappings and unmaps them on free, so each forward page-faults through megabytes; mimalloc
/// keeps and reuses them (`forage-train bench`: forward of 64 ~12 → ~8 ms, train step ~78 →
/// ~67 ms on 2 cores).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(name = "forage-train", version, about = "PPO for the forage arenas")]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    train: TrainArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Every model with its parameter count.
    Models,
    /// Speed: forward and train step per model, and the split of a PPO iteration.
    Bench(bench::BenchArgs),
    /// Track 1 evaluation of a checkpoint (or of every checkpoint of a run) at d = 5.
    Eval(eval::EvalArgs),
    /// A step-0 checkpoint of a freshly initialised network: evaluate or export it before
    /// training (a random-policy baseline, a check of the submission path).
    Init(InitArgs),
    /// A checkpoint as the ONNX file the competition's build loads (ML-Agents 2.0's interface).
    Export(export::ExportArgs),
    /// Track 2: how well a model's encoder predicts recorded neurons, as the organisers score
    /// it (`neural --checkpoint C --data a.npz`), and `neural synth` for a synthetic session.
    Neural(neural::NeuralArgs),
    /// The seed's Track 1 recipe within a time budget: phase 1, phase 2 from phase 1's
    /// checkpoint chosen on normal + fog, every checkpoint evaluated, DIR/report.md.
    Track1(Track1Args),
    /// The track1 recipe over several runs (one per seed): each run's chosen checkpoints
    /// (by the current rules), each protocol's mean and spread, the best run.
    Track1Summary(Track1SummaryArgs),
    /// Learning curves of a run (success, return, curriculum distance, decisions/s) as a PNG.
    Plot(PlotArgs),
    /// The uniform average of the weights of checkpoints of one network (e.g. a run's last
    /// few) as a checkpoint, with the last file's counters and statistics: evaluate or export
    /// it as any other.
    Average(AverageArgs),
    /// What checkpoint files hold: the model, counters, parameter count and a fingerprint of
    /// the weights (equal for equal weights, whichever process wrote the file).
    Inspect(InspectArgs),
}

#[derive(clap::Args)]
struct AverageArgs {
    /// Checkpoint files, of one model and normalisation scope.
    #[arg(required = true)]
    checkpoints: Vec<PathBuf>,
    /// The averaged checkpoint to write.
    #[arg(long)]
    out: PathBuf,
}

fn average(args: &AverageArgs) -> Result<()> {
    let device = Default::default();
    let mean = forage_train::checkpoint::average::<Backend>(&args.checkpoints, &device)?;
    let optimizer = mean
        .optimizer
        .as_ref()
        .expect("average loads the optimiser");
    forage_train::checkpoint::save(&args.out, &mean.meta, &mean.model, optimizer)?;
    println!(
        "{}: the mean of {} {} checkpoints (counters and statistics of {}, step {})",
        args.out.display(),
        args.checkpoints.len(),
        mean.meta.model.kind.name(),
        args.checkpoints
            .last()
            .expect("clap requires one")
            .display(),
        mean.meta.step
    );
    Ok(())
}

#[derive(clap::Args)]
struct InspectArgs {
    /// Checkpoint files.
    #[arg(required = true)]
    checkpoints: Vec<PathBuf>,
    /// One JSON array of every file's settings, counters and fingerprint, in place of a line
    /// per file.
    #[arg(long)]
    json: bool,
}

fn inspect(args: &InspectArgs) -> Result<()> {
    let device = Default::default();
    let inspected = args
        .checkpoints
        .iter()
        .map(|path| checkpoint::inspect::<Backend>(path, &device))
        .collect::<Result<Vec<_>, _>>()?;
    if args.json {
        println!("{}", serde_json::to_string(&inspected)?);
        return Ok(());
    }
    for file in &inspected {
        let meta = &file.meta;
        println!(
            "{}: {} ({} statistics), step {} (update {}), {:.1} min of training, {} episodes, \
             {} parameters, weights fnv1a {}",
            file.path.display(),
            meta.model.kind.name(),
            meta.norm.scope.name(),
            meta.step,
            meta.iteration,
            meta.wall_seconds / 60.0,
            meta.episode_count,
            file.parameters,
            file.weights_fnv1a
        );
    }
    Ok(())
}

#[derive(clap::Args)]
struct InitArgs {
    /// The network.
    #[arg(long, value_enum, default_value_t = ModelKind::SimpleGluNorm)]
    model: ModelKind,
    /// Seed of the weights.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Whose statistics standardise frames (models that normalise): running (the seed's) or
    /// each frame's own.
    #[arg(long, value_enum, default_value_t = NormScope::Running)]
    obs_norm: NormScope,
    /// Orthogonal gain of the policy head (CleanRL's 0.01 starts every action near 0; a
    /// larger one gives an untrained agent that moves).
    #[arg(long, default_value_t = POLICY_HEAD_GAIN)]
    policy_head_gain: f64,
    /// The checkpoint file.
    #[arg(long)]
    out: PathBuf,
}

fn init(args: &InitArgs) -> Result<()> {
    if !(args.policy_head_gain.is_finite() && args.policy_head_gain >= 0.0) {
        bail!(
            "--policy-head-gain {}: expected a finite number ≥ 0",
            args.policy_head_gain
        );
    }
    let device = Default::default();
    let model = PolicyConfig::new(args.model);
    let camera = forage_sim::camera::CameraConfig::default();
    let frame = [camera.height as usize, camera.width as usize];
    let ppo = PpoConfig::new();
    let mut trainer = Trainer::<Backend>::new(model, ppo, 1, frame, args.seed, &device)?
        .with_norm_scope(args.obs_norm)?;
    // The head is built with gain POLICY_HEAD_GAIN; orthogonal weights scale linearly.
    trainer.scale_policy_head(args.policy_head_gain / POLICY_HEAD_GAIN);
    trainer.save(&args.out, None)?;
    println!(
        "{}: untrained {} (seed {}, policy head gain {}), step 0",
        args.out.display(),
        args.model.name(),
        args.seed,
        args.policy_head_gain
    );
    Ok(())
}

#[derive(clap::Args)]
struct Track1Args {
    /// The whole budget in minutes, training and evaluation.
    #[arg(long, default_value_t = 60.0)]
    minutes: f64,
    /// A budget of training decisions instead of time, split between the phases by their
    /// shares (evaluation on top): the same seed then gives the same run on any machine.
    #[arg(long, conflicts_with = "minutes")]
    decisions: Option<u64>,
    /// Seed of the weights, the action sampling and the training arenas (seed + arena id).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output folder: phase1/, phase2/, report.md, report.json [default: runs/track1-seed-S].
    #[arg(long)]
    out: Option<PathBuf>,
    /// The recipe (YAML); its phase configs are read beside it.
    #[arg(long, default_value = "trainer/configs/track1.yaml")]
    recipe: PathBuf,
    /// Replaces the recipe's evaluation episodes per condition (a quick look; the report's
    /// figures are then not the 100-episode ones).
    #[arg(long)]
    eval_episodes: Option<usize>,
    /// Replaces the recipe's training arena count.
    #[arg(long)]
    arenas: Option<usize>,
    /// No progress bar (one line per update instead; also without a terminal).
    #[arg(long)]
    quiet: bool,
}

fn track1(args: &Track1Args) -> Result<()> {
    use forage_train::track1::{self, Budget, Recipe, Track1Options};
    let budget = match args.decisions {
        Some(0) => bail!("--decisions 0: expected at least 1 training decision"),
        Some(decisions) => Budget::Decisions(decisions),
        None if !(args.minutes.is_finite() && args.minutes > 0.0) => bail!(
            "--minutes {}: expected a number of minutes above 0",
            args.minutes
        ),
        None => Budget::Minutes(args.minutes),
    };
    let mut recipe = Recipe::load(&args.recipe)?;
    recipe.eval_episodes = args.eval_episodes.unwrap_or(recipe.eval_episodes);
    recipe.arenas = args.arenas.unwrap_or(recipe.arenas);
    recipe
        .check()
        .map_err(|why| anyhow::anyhow!("{why} (after the command line's replacements)"))?;
    let options = Track1Options {
        budget,
        seed: args.seed,
        out: args
            .out
            .clone()
            .unwrap_or_else(|| PathBuf::from(format!("runs/track1-seed-{}", args.seed))),
        recipe_path: args.recipe.clone(),
        recipe,
        quiet: args.quiet,
    };
    let device = Default::default();
    let report = track1::run::<Backend>(&options, &device)?;
    for (label, (index, _)) in [
        ("(a) normal + fog", report.chosen_training_pair),
        ("(b) Track 1 score", report.chosen_leaderboard),
    ] {
        let row = &report.checkpoints[index];
        println!(
            "{label}: {}phase {} step {}: {}",
            row.ensemble_prefix(),
            row.phase,
            row.step,
            row.report.track1_line()
        );
    }
    println!("{}", options.out.join("report.md").display());
    Ok(())
}

#[derive(clap::Args)]
struct Track1SummaryArgs {
    /// Run folders of `forage-train track1` (or their report.json files).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Also write the table to this markdown file.
    #[arg(long)]
    out: Option<PathBuf>,
}

fn track1_summary(args: &Track1SummaryArgs) -> Result<()> {
    use forage_train::track1::{summary, Track1Report};
    let runs = args
        .runs
        .iter()
        .map(|path| Ok((path.clone(), Track1Report::load(path)?)))
        .collect::<Result<Vec<_>>>()?;
    let text = summary(&runs);
    print!("{text}");
    if let Some(out) = &args.out {
        std::fs::write(out, &text).with_context(|| format!("writing --out {}", out.display()))?;
    }
    Ok(())
}

#[derive(clap::Args)]
struct PlotArgs {
    /// A run folder (its progress.csv) or a progress.csv file.
    run: PathBuf,
    /// The PNG [default: curves.png in the run folder].
    #[arg(long)]
    out: Option<PathBuf>,
    /// A TrueType font for the labels [default: DejaVu Sans or another common one].
    #[arg(long)]
    font: Option<PathBuf>,
}

fn plot(args: &PlotArgs) -> Result<()> {
    let csv = if args.run.is_dir() {
        args.run.join("progress.csv")
    } else {
        args.run.clone()
    };
    let folder = csv
        .parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
    let png = args
        .out
        .clone()
        .unwrap_or_else(|| folder.join("curves.png"));
    let title = format!("forage-train: {}", folder.display());
    forage_train::plot::plot(&csv, &png, &title, args.font.as_deref())?;
    println!("{}", png.display());
    Ok(())
}

#[derive(clap::Args)]
struct TrainArgs {
    /// Arenas, stepped in this process (ignored with --ipc, where the server decides).
    #[arg(long, default_value_t = 64)]
    envs: usize,
    /// Train against a running `forage-sim` over shared memory.
    #[arg(long)]
    ipc: bool,
    /// Run name of the server (with --ipc).
    #[arg(long, default_value = "forage")]
    run: String,
    /// With --ipc: seconds to wait for a new simulator on the same run when the one serving
    /// dies or shuts down; the lost one's partial rollout is dropped, not trained on (0: exit
    /// at once).
    #[arg(long, default_value_t = 60, value_name = "SECONDS")]
    reconnect_timeout: u64,
    /// The network.
    #[arg(long, value_enum, default_value_t = ModelKind::SimpleGluNorm)]
    model: ModelKind,
    /// Whose statistics standardise frames (models that normalise): running (the seed's:
    /// one mean and deviation over all pixels trained on) or each frame's own (blind to a
    /// frame's brightness and contrast).
    #[arg(long, value_enum, default_value_t = NormScope::Running)]
    obs_norm: NormScope,
    /// Decisions to train for (all arenas together); the learning rate reaches 0 there. With
    /// --resume: the checkpoint's run length unless given.
    #[arg(long, default_value_t = 1_750_000)]
    steps: u64,
    /// Seed of the weights, the action sampling and (in-process) the arenas.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Run folder: progress.csv, TensorBoard event files, config.json, checkpoints/
    /// [default: runs/forage; with --resume, the checkpoint's run folder].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in this folder (or from this checkpoint file).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// An ML-Agents trainer config (YAML): its behavior's hyperparameters, network settings,
    /// reward signal, max_steps, time_horizon and checkpoint keys; flags given here win.
    #[arg(long, conflicts_with = "resume")]
    config: Option<PathBuf>,
    /// Start a new run from the weights of this checkpoint (file or run folder) where the
    /// networks share parts: phase 2 of the seed's recipe, e.g. `--model simple-glu-norm
    /// --init-from runs/phase1` after a `simple-norm` run. Counters, Adam and the learning
    /// rate start anew.
    #[arg(long, conflicts_with = "resume")]
    init_from: Option<PathBuf>,
    /// With --init-from, how a GLU block the checkpoint lacks starts: fresh (orthogonal, the
    /// seed's) or near-identity (the checkpoint's policy carries over).
    #[arg(long, value_enum, default_value_t = GluStart::Fresh, requires = "init_from")]
    glu_start: GluStart,
    /// Decisions between checkpoints.
    #[arg(long, default_value_t = 20_000)]
    checkpoint_interval: u64,
    /// Checkpoints kept (0: all).
    #[arg(long, default_value_t = 5)]
    keep_checkpoints: usize,
    /// Samples per PPO update (a multiple of the arena count).
    #[arg(long)]
    buffer_size: Option<usize>,
    /// Samples per gradient step.
    #[arg(long)]
    batch_size: Option<usize>,
    /// Passes over the buffer per update.
    #[arg(long)]
    num_epoch: Option<usize>,
    /// Initial learning rate.
    #[arg(long)]
    learning_rate: Option<f64>,
    /// Parts each minibatch's gradient is computed in side by side, summed (1: the whole
    /// minibatch on one autodiff graph). The same gradient up to the order of floating-point
    /// sums; 2 trains ~20% more decisions a second on 2 cores (README, "Speed of the train
    /// step"). Over a config's `forage_minibatch_shards` when given; on `--resume`, replaces
    /// the run's.
    #[arg(long, default_value_t = DEFAULT_MINIBATCH_SHARDS)]
    minibatch_shards: usize,
    /// Condition of the in-process arenas: normal, fog, clutter, contrast, rdk, a list taken
    /// in turn over the arenas (normal,fog: the Track 1 training pair), or mixed (all five).
    #[arg(long, default_value = "normal")]
    condition: String,
    /// Fix the target distance of the in-process arenas (no curriculum), e.g. 1 for an easy
    /// task or 5 as the competition scores.
    #[arg(long)]
    distance: Option<f32>,
    /// Physics threads of the in-process arenas.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Renderer of the in-process arenas: auto (wgpu on a GPU, the CPU renderer otherwise),
    /// cpu or wgpu.
    #[arg(long, value_enum, default_value_t = RendererChoice::Auto)]
    renderer: RendererChoice,
    /// Threads of the in-process renderer (default: every core).
    #[arg(long)]
    render_threads: Option<usize>,
    /// Adapter of the in-process wgpu renderer.
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    backend: BackendChoice,
    /// The perturbations' look in the in-process arenas: calibrated to the competition's
    /// build, or harsh (forage's first look). Over --ipc the simulator's flag decides.
    #[arg(long, value_enum, default_value_t = PerturbationProfile::Calibrated)]
    perturbation_profile: PerturbationProfile,
    /// The 2-core CI mode: 8 arenas, small buffers, a short run, modest thread counts.
    #[arg(long)]
    ci: bool,
    /// No progress bar (one line per update instead; also without a terminal).
    #[arg(long)]
    quiet: bool,
}

fn main() -> Result<()> {
    forage_sim::render::quiet_headless_mesa();
    let matches = <Cli as clap::CommandFactory>::command().get_matches();
    let cli =
        <Cli as clap::FromArgMatches>::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    single_threaded_matrix_products();
    // A flag on the command line beats the --config file; a default does not.
    let given = |id: &str| matches.value_source(id) == Some(clap::parser::ValueSource::CommandLine);
    match cli.command {
        Some(Command::Models) => models(),
        Some(Command::Bench(args)) => bench::run::<Backend>(&args),
        Some(Command::Eval(args)) => eval::run::<Backend>(&args),
        Some(Command::Export(args)) => export::run::<Backend>(&args),
        Some(Command::Init(args)) => init(&args),
        Some(Command::Neural(args)) => neural::run::<Backend>(&args),
        Some(Command::Plot(args)) => plot(&args),
        Some(Command::Track1(args)) => track1(&args),
        Some(Command::Track1Summary(args)) => track1_summary(&args),
        Some(Command::Average(args)) => average(&args),
        Some(Command::Inspect(args)) => inspect(&args),
        None => train(cli.train, &given),
    }
}

/// matrixmultiply (under burn-ndarray and our convolution kernel) starts its own threads for
/// large products, on top of rayon's pool that already runs the samples in parallel: on two
/// cores the two pools only preempt each other (train step ~108 → ~89 ms with one thread
/// each). Read once, at the first product; a value the user set is kept.
fn single_threaded_matrix_products() {
    if std::env::var_os("MATMUL_NUM_THREADS").is_none() {
        std::env::set_var("MATMUL_NUM_THREADS", "1");
    }
}

fn models() -> Result<()> {
    use burn::module::Module;
    let device = Default::default();
    println!("{:<16} {:>12}  description", "model", "parameters");
    for kind in ModelKind::ALL {
        let n = PolicyConfig::new(kind)
            .init::<NdArray>(&device)
            .num_params();
        let about = clap::ValueEnum::to_possible_value(&kind)
            .and_then(|v| v.get_help().map(|h| h.to_string()))
            .unwrap_or_default();
        println!("{:<16} {:>12}  {}", kind.name(), n, about);
    }
    Ok(())
}

/// The trainer settings of an ML-Agents config; `args` keeps what the command line gave.
fn apply_config(
    path: &Path,
    args: &mut TrainArgs,
    given: &dyn Fn(&str) -> bool,
) -> Result<TrainerSettings> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading --config {}", path.display()))?;
    let s = mlagents::parse(&text).with_context(|| format!("--config {}", path.display()))?;
    for w in &s.warnings {
        eprintln!("forage-train: {}: {w}", path.display());
    }
    if let (Some(model), false) = (s.model, given("model")) {
        args.model = model;
    }
    if let (Some(scope), false) = (s.obs_norm, given("obs_norm")) {
        args.obs_norm = scope;
    }
    if let (Some(steps), false) = (s.max_steps, given("steps")) {
        args.steps = steps;
    }
    if let (Some(every), false) = (s.checkpoint_interval, given("checkpoint_interval")) {
        args.checkpoint_interval = every;
    }
    if let (Some(keep), false) = (s.keep_checkpoints, given("keep_checkpoints")) {
        args.keep_checkpoints = keep;
    }
    args.buffer_size = args.buffer_size.or(s.buffer_size);
    args.batch_size = args.batch_size.or(s.batch_size);
    args.num_epoch = args.num_epoch.or(s.num_epoch);
    args.learning_rate = args.learning_rate.or(s.learning_rate);
    eprintln!(
        "forage-train: {}: behavior {:?}, model {}",
        path.display(),
        s.behavior,
        args.model.name()
    );
    Ok(s)
}

fn train(mut args: TrainArgs, given: &dyn Fn(&str) -> bool) -> Result<()> {
    let settings = match &args.config.clone() {
        Some(path) => Some(apply_config(path, &mut args, given)?),
        None => None,
    };
    if args.ci {
        // Two cores: few arenas, short rollouts, one epoch; Mesa gets one thread so that
        // the trainer's pool and the rasteriser do not fight over the cores.
        args.envs = args.envs.min(8);
        args.buffer_size.get_or_insert(256);
        args.batch_size.get_or_insert(64);
        args.num_epoch.get_or_insert(1);
        if args.steps == 1_750_000 {
            args.steps = 1024;
        }
        args.checkpoint_interval = args.checkpoint_interval.min(512);
        std::env::set_var("LP_NUM_THREADS", "1");
        args.render_threads.get_or_insert(1);
    }
    if args.minibatch_shards == 0 {
        bail!("--minibatch-shards 0 is invalid: expected at least 1 part");
    }
    if args.envs == 0 {
        bail!("--envs 0 is invalid: expected at least 1 arena");
    }
    if args.checkpoint_interval == 0 {
        bail!("--checkpoint-interval 0 is invalid: expected at least 1 decision");
    }
    let mut env: Box<dyn VecEnv> = if args.ipc {
        let env = IpcEnv::connect(&args.run, 0, Duration::from_secs(60))
            .with_context(|| format!("connecting to forage-sim on run {:?}", args.run))?;
        Box::new(env)
    } else {
        let config = BatchConfig {
            num_arenas: args.envs,
            seed: args.seed,
            threads: args.threads,
            conditions: ConditionSchedule::parse(&args.condition).context("--condition")?,
            curriculum: match args.distance {
                Some(distance) => CurriculumMode::Evaluation { distance },
                None => CurriculumMode::default(),
            },
            ..BatchConfig::default()
        };
        let render = RenderConfig {
            renderer: args.renderer,
            backend: args.backend,
            threads: args
                .render_threads
                .unwrap_or(RenderConfig::default().threads),
            perturbations: PerturbationLook::of(args.perturbation_profile),
            ..RenderConfig::default()
        };
        Box::new(InProcessEnv::new(config, render).context("the in-process arenas")?)
    };
    let arenas = env.num_envs();
    let frame = env.frame_size();
    let device = Default::default();
    let mut trainer = match &args.resume {
        Some(from) => {
            let path = checkpoint::resolve(from)?;
            eprintln!("forage-train: resuming from {}", path.display());
            let mut trainer = Trainer::<Backend>::resume(&path, env.as_mut(), &device)?;
            // The run's own length unless --steps says otherwise (then the learning rate's
            // linear schedule ends at the new length).
            if given("steps") && args.steps != trainer.ppo.max_steps {
                eprintln!(
                    "forage-train: --steps {} replaces the run's {} decisions",
                    args.steps, trainer.ppo.max_steps
                );
                trainer.ppo.max_steps = args.steps;
            }
            if given("minibatch_shards") {
                trainer.ppo.minibatch_shards = PpoConfig::shards_setting(args.minibatch_shards);
                trainer
                    .ppo
                    .validate(arenas)
                    .map_err(|e| anyhow::anyhow!("--minibatch-shards: {e}"))?;
            }
            trainer
        }
        None => {
            let mut ppo = PpoConfig::new().with_max_steps(args.steps);
            if let Some(s) = &settings {
                ppo = s.apply_unflagged(ppo);
            }
            let default_buffer = if arenas * 64 >= 4096 {
                4096
            } else {
                arenas * 64
            };
            ppo.buffer_size = args.buffer_size.unwrap_or(default_buffer.max(arenas));
            ppo.buffer_size -= ppo.buffer_size % arenas;
            if let Some(b) = args.batch_size {
                ppo.batch_size = b;
            }
            ppo.batch_size = ppo.batch_size.min(ppo.buffer_size);
            if let Some(e) = args.num_epoch {
                ppo.num_epoch = e;
            }
            if let Some(lr) = args.learning_rate {
                ppo.learning_rate = lr;
            }
            let from_config = settings.as_ref().and_then(|s| s.minibatch_shards);
            if given("minibatch_shards") || from_config.is_none() {
                ppo.minibatch_shards = PpoConfig::shards_setting(args.minibatch_shards);
            }
            let mut trainer = Trainer::<Backend>::new(
                PolicyConfig::new(args.model).with_hidden(
                    settings
                        .as_ref()
                        .and_then(|s| s.hidden_units)
                        .unwrap_or(256),
                ),
                ppo,
                arenas,
                frame,
                args.seed,
                &device,
            )?
            .with_norm_scope(args.obs_norm)?;
            if let Some(from) = &args.init_from {
                let path = checkpoint::resolve(from)?;
                let taken = trainer.init_from(&path, args.glu_start)?;
                eprintln!(
                    "forage-train: {} starts from {}: {}",
                    args.model.name(),
                    path.display(),
                    taken.join(", ")
                );
            }
            trainer
        }
    };
    let out = match (&args.out, &args.resume) {
        (Some(out), _) => out.clone(),
        (None, Some(r)) if r.is_dir() => r.clone(),
        (None, Some(r)) => r
            .parent()
            .and_then(Path::parent)
            .map_or_else(|| PathBuf::from("runs/forage"), Path::to_path_buf),
        (None, None) => PathBuf::from("runs/forage"),
    };
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(
        out.join("config.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "model": trainer.model_config, "ppo": trainer.ppo, "arenas": arenas,
            "ipc": args.ipc, "seed": args.seed,
        }))?,
    )?;
    let max_steps = trainer.ppo.max_steps;
    eprintln!(
        "forage-train: {} ({} parameters) on {} arenas {}, {} decisions, buffer {}, batch {}, run folder {}",
        trainer.model_config.kind.name(),
        burn::module::Module::num_params(&trainer.model),
        arenas,
        if args.ipc { format!("over shared memory (run {:?})", args.run) } else { "in-process".into() },
        max_steps,
        trainer.ppo.buffer_size,
        trainer.ppo.batch_size,
        out.display()
    );
    let options = RunOptions {
        checkpoints: CheckpointSchedule::Every(args.checkpoint_interval),
        keep_checkpoints: args.keep_checkpoints,
        reconnect: (args.ipc && args.reconnect_timeout > 0).then(|| {
            (
                args.run.clone(),
                Duration::from_secs(args.reconnect_timeout),
            )
        }),
        append: args.resume.is_some(),
        quiet: args.quiet,
        ..RunOptions::new(&out)
    };
    if session::run(&mut trainer, &mut env, &options)? == RunEnd::Done {
        eprintln!(
            "forage-train: done, {} decisions; checkpoints in {}",
            trainer.step,
            out.join("checkpoints").display()
        );
    }
    Ok(())
}
