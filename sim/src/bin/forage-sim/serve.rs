//! `forage-sim [--envs N]`'s flags (the loop itself is the library's `forage_sim::serve`),
//! `forage-sim client`, a random-action client that measures a server, and `bench --ipc`.

use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use forage_ipc::{ClientBuilder, RecvError};
use forage_sim::bench::RenderBenchResult;
use forage_sim::render::{BackendChoice, RenderConfig, RendererChoice};
use forage_sim::serve::ServeConfig;
use forage_sim::wanderer::Wanderer;
use forage_sim::{ConditionSchedule, CurriculumMode};

/// What `forage-sim` serves.
#[derive(clap::Args, Clone)]
pub struct ServeArgs {
    /// Number of arenas.
    #[arg(long, default_value_t = 64)]
    pub envs: usize,
    /// ReceivedStep seed (arena i gets seed + i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// normal, fog, clutter, contrast, rdk, or mixed.
    #[arg(long, default_value = "normal")]
    pub condition: String,
    /// Run name: services are `forage/<run>/...`, so several pairs can share a host.
    #[arg(long, default_value = "forage")]
    pub run: String,
    /// Hold every target at this distance, as an evaluation does (the competition scores at 5)
    /// [default: the training curriculum grows it].
    #[arg(long)]
    pub distance: Option<f32>,
    /// Physics threads.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Poll instead of sleeping on events (lowest latency; keeps a core busy).
    #[arg(long)]
    pub spin: bool,
    /// Renderer: auto (wgpu on a GPU, the CPU renderer otherwise), cpu or wgpu.
    #[arg(long, value_enum, default_value_t = RendererChoice::Auto)]
    pub renderer: RendererChoice,
    /// Adapter choice of the wgpu renderer.
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    pub backend: BackendChoice,
    /// Serve the arenas in this many equal parts that take turns (2: the simulator steps one
    /// part while the client works on the other); 1 is lock-step.
    #[arg(long, default_value_t = 1)]
    pub split: usize,
    /// Stop after this many batch steps of all arenas (all clients together); 0: serve until
    /// stopped.
    #[arg(long, default_value_t = 0)]
    pub max_steps: u64,
    /// No progress lines.
    #[arg(long)]
    pub quiet: bool,
}

impl ServeArgs {
    /// The library's [`ServeConfig`] for these flags, rendering as `base` says otherwise.
    fn config(&self, base: &RenderConfig) -> Result<ServeConfig> {
        Ok(ServeConfig {
            arenas: self.envs,
            seed: self.seed,
            conditions: ConditionSchedule::parse(&self.condition).context("--condition")?,
            curriculum: match self.distance {
                Some(distance) if distance.is_finite() && distance > 0.0 => {
                    CurriculumMode::Evaluation { distance }
                }
                Some(distance) => bail!("--distance {distance}: expected a positive number"),
                None => CurriculumMode::default(),
            },
            run: self.run.clone(),
            threads: self.threads,
            spin: self.spin,
            render: RenderConfig {
                renderer: self.renderer,
                backend: self.backend,
                ..base.clone()
            },
            parts: self.split,
            max_steps: self.max_steps,
            progress: !self.quiet,
        })
    }
}

/// `forage-sim [--envs N]`: serves until SIGINT/SIGTERM (or `--max-steps`).
pub fn run_serve(args: &ServeArgs, base: &RenderConfig) -> Result<()> {
    forage_sim::serve::serve(&args.config(base)?)?;
    Ok(())
}

/// A client that answers every step with seeded random actions.
#[derive(clap::Args)]
pub struct ClientArgs {
    /// Send random actions (the only mode so far; kept explicit for later ones).
    #[arg(long)]
    pub random: bool,
    /// Run name of the server.
    #[arg(long, default_value = "forage")]
    pub run: String,
    /// Arenas expected (0: whatever the server serves).
    #[arg(long, default_value_t = 0)]
    pub envs: usize,
    /// Seconds to run (0: until the server goes or SIGINT).
    #[arg(long, default_value_t = 0.0)]
    pub seconds: f64,
    /// Seconds to wait for a server.
    #[arg(long, default_value_t = 30.0)]
    pub connect_timeout: f64,
    /// Action seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Poll instead of sleeping on events.
    #[arg(long)]
    pub spin: bool,
    /// Claim this protocol version in the handshake (tests of the refusal).
    #[arg(long, hide = true)]
    pub protocol_version: Option<u32>,
    /// Send one NaN action first (tests of the refusal).
    #[arg(long, hide = true)]
    pub send_nan: bool,
    /// Print one JSON line (shared/DESIGN.md §6) and nothing else on stdout.
    #[arg(long)]
    pub json: bool,
}

/// What a random-action client measured.
pub struct Measured {
    /// Action messages answered.
    pub steps: u64,
    /// Seconds timed.
    pub seconds: f64,
    /// Decisions per second, all arenas.
    pub sps: f64,
    /// Round trip of one message (send to the next batch), microseconds.
    pub p50_us: f64,
    /// Likewise, 99th percentile.
    pub p99_us: f64,
}

/// A client's random actions: answers every batch with seeded random walks of all arenas.
struct RandomDriver {
    walker: Wanderer,
    /// The current decision of every arena (both parts in split mode).
    actions: Vec<[f32; 3]>,
    /// Part of the batch received last and not answered yet.
    part: usize,
}

impl RandomDriver {
    /// Receives the first batch; nothing is answered until [`RandomDriver::run`].
    fn new(client: &mut forage_ipc::Client, seed: u64) -> Result<RandomDriver> {
        let arenas = client.shape().arenas * client.parts();
        let part = client.recv()?.part();
        Ok(RandomDriver {
            walker: Wanderer::new(arenas, seed),
            actions: vec![[0.0; 3]; arenas],
            part,
        })
    }

    /// Answers batches for `limit` (`None`: until the server goes or SIGINT), after `warmup`
    /// untimed. It stops with a batch received and unanswered, so the server waits idle.
    fn run(
        &mut self,
        client: &mut forage_ipc::Client,
        warmup: Duration,
        limit: Option<Duration>,
    ) -> Result<Measured> {
        let part = client.shape().arenas;
        let mut latencies_us = Vec::with_capacity(1 << 16);
        let mut steps = 0u64;
        let warm = Instant::now();
        let mut start = None;
        loop {
            if self.part == 0 {
                self.actions.copy_from_slice(self.walker.actions());
            }
            let sent = Instant::now();
            client.send(&self.actions[self.part * part..(self.part + 1) * part])?;
            match client.recv() {
                Ok(batch) => self.part = batch.part(),
                Err(RecvError::Terminated) => break,
                Err(e) => return Err(e.into()),
            }
            let Some(start) = start else {
                if warm.elapsed() >= warmup {
                    start = Some(Instant::now());
                }
                continue;
            };
            latencies_us.push(sent.elapsed().as_secs_f64() * 1e6);
            steps += 1;
            if limit.is_some_and(|l| start.elapsed() >= l) || client.termination_requested() {
                break;
            }
        }
        let seconds = start.map_or(0.0, |s| s.elapsed().as_secs_f64());
        if latencies_us.is_empty() {
            anyhow::bail!("no step was timed: the server went away during the warm-up");
        }
        latencies_us.sort_by(f64::total_cmp);
        let pct = |p: f64| latencies_us[((latencies_us.len() - 1) as f64 * p) as usize];
        Ok(Measured {
            steps,
            seconds,
            sps: (steps * part as u64) as f64 / seconds,
            p50_us: pct(0.5),
            p99_us: pct(0.99),
        })
    }
}

/// The measured client: decisions/s and round-trip latency.
pub fn run_client(args: &ClientArgs) -> Result<()> {
    if !args.random {
        anyhow::bail!("forage-sim client needs --random (the only action source so far)");
    }
    let mut builder = ClientBuilder::new(&args.run)
        .expected_arenas(args.envs)
        .spin(args.spin)
        .timeout(Duration::from_secs_f64(args.connect_timeout.max(0.0)));
    if let Some(v) = args.protocol_version {
        builder = builder.protocol_version(v);
    }
    let mut client = builder.connect()?;
    let n = client.shape().arenas * client.parts();
    eprintln!(
        "forage-sim client: connected to run {:?} ({} arenas in {} part(s), server pid {})",
        args.run,
        n,
        client.parts(),
        client.server_pid()
    );
    if args.send_nan {
        drop(client.recv()?);
        let mut actions = vec![[0.0f32; 3]; client.shape().arenas];
        actions[client.shape().arenas - 1][0] = f32::NAN;
        client.send_unchecked(&actions)?;
        let err = client
            .recv()
            .err()
            .context("the server took a NaN action")?;
        anyhow::bail!(err);
    }
    let limit = (args.seconds > 0.0).then(|| Duration::from_secs_f64(args.seconds));
    let m = RandomDriver::new(&mut client, args.seed)?.run(&mut client, Duration::ZERO, limit)?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "bench": "ipc", "envs": n, "sps": m.sps, "steps": m.steps,
                "p50_us": m.p50_us, "p99_us": m.p99_us, "spin": args.spin,
                "split": client.parts(),
            })
        );
    } else {
        println!(
            "{n} arenas: {} messages in {:.2} s, {:.0} decisions/s; round trip p50 {:.0} us, p99 {:.0} us",
            m.steps, m.seconds, m.sps, m.p50_us, m.p99_us
        );
    }
    Ok(())
}

/// `forage-sim bench --ipc`: the server as a child process and a random client here, beside
/// the in-process step (physics, render, readback) of the same arenas.
pub struct IpcBench {
    /// Arena counts.
    pub envs: Vec<usize>,
    /// Physics threads of the server and of the in-process step.
    pub threads: usize,
    /// Parts the server serves in (1: lock-step).
    pub split: usize,
    /// Both sides poll instead of sleeping.
    pub spin: bool,
    /// The renderer's threads, if set (`--render-threads`).
    pub render_threads: Option<usize>,
    /// Renderers, measured one after another.
    pub renderers: Vec<RendererChoice>,
    /// Adapter choice of the wgpu renderer.
    pub backend: BackendChoice,
    /// Seconds timed per measurement.
    pub seconds: f64,
    /// JSON lines only.
    pub json: bool,
}

/// Turns of in-process and IPC measurement per arena count.
const ROUNDS: usize = 3;

/// A server child, stopped when dropped.
struct ServerChild(std::process::Child);

impl Drop for ServerChild {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// SIGKILLs the server and times how long `client` takes to notice (its liveness check of a
/// silent peer): the latency the IPC tests leave to this benchmark instead of asserting it.
fn death_noticed_ms(client: &mut forage_ipc::Client, mut server: ServerChild) -> Result<f64> {
    server.0.kill().context("killing the server")?;
    server.0.wait().context("waiting for the killed server")?;
    let killed = Instant::now();
    let actions = vec![[0.0f32; 3]; client.shape().arenas];
    // A part already published may still be read first (split mode).
    for _ in 0..=client.parts() {
        let _ = client.send(&actions);
        match client.recv() {
            Ok(_) => continue,
            Err(RecvError::ServerGone { .. }) => return Ok(killed.elapsed().as_secs_f64() * 1e3),
            Err(e) => anyhow::bail!("after the server was killed the client got: {e}"),
        }
    }
    anyhow::bail!("the client kept receiving steps from a killed server")
}

/// Runs [`IpcBench`], printing a table (or JSON lines `step` and `ipc`).
pub fn run_ipc_bench(b: &IpcBench) -> Result<()> {
    let duration = Duration::from_secs_f64(b.seconds);
    let exe = std::env::current_exe().context("the path of this forage-sim")?;
    if !b.json {
        println!(
            "simulator and a random client in two processes over shared memory{}{}, against \
             the in-process step; {:.1} s each, {ROUNDS} turns of each, medians",
            if b.split > 1 { ", split" } else { "" },
            if b.spin { ", spinning" } else { "" },
            b.seconds
        );
        println!(
            "{:>6} {:>8} {:>14} {:>14} {:>7} {:>10} {:>10} {:>10}",
            "envs", "renderer", "in-process/s", "ipc/s", "ratio", "p50 us", "p99 us", "death ms"
        );
        println!(
            "(death ms: from a SIGKILL of the server to the client's ServerGone, the liveness \
             check after {} ms of silence)",
            forage_ipc::channel::LIVENESS_CHECK.as_millis()
        );
    }
    let cases = b
        .renderers
        .iter()
        .flat_map(|&r| b.envs.iter().map(move |&n| (r, n)));
    for (renderer, n) in cases {
        let config = RenderConfig {
            renderer,
            backend: b.backend,
            threads: b.render_threads.unwrap_or(RenderConfig::default().threads),
            ..RenderConfig::default()
        };
        let step = |config: RenderConfig| {
            forage_sim::bench::render(
                n,
                b.threads,
                forage_sim::bench::RenderWork::Scene(forage_sim::Condition::Normal),
                true,
                config,
                duration,
            )
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("in-process step of {n} arenas"))
        };
        let run = format!("bench-{}-{}-{n}", std::process::id(), renderer.name());
        let log = std::env::temp_dir().join(format!("forage-{run}.log"));
        let server = ServerChild(
            std::process::Command::new(&exe)
                .args(["serve", "--quiet", "--run", &run])
                .args([
                    "--envs",
                    &n.to_string(),
                    "--threads",
                    &b.threads.to_string(),
                ])
                .args(["--split", &b.split.to_string()])
                .args([
                    "--backend",
                    clap::ValueEnum::to_possible_value(&b.backend)
                        .context("the backend's name")?
                        .get_name(),
                ])
                .args(["--renderer", renderer.name()])
                .args(
                    b.render_threads
                        .iter()
                        .flat_map(|t| ["--render-threads".to_string(), t.to_string()]),
                )
                .args(b.spin.then_some("--spin"))
                .stdout(std::process::Stdio::null())
                .stderr(std::fs::File::create(&log).context("the server's log file")?)
                .spawn()
                .context("starting the server")?,
        );
        let in_log = || format!("(the server's log: {})", log.display());
        let mut client = ClientBuilder::new(&run)
            .spin(b.spin)
            .expected_arenas(n)
            .timeout(Duration::from_secs(120))
            .connect()
            .with_context(|| format!("connecting to the server of {n} arenas {}", in_log()))?;
        let mut driver = RandomDriver::new(&mut client, 1)?;
        // The machine's speed drifts by tens of percent over minutes: the two are measured in
        // turns (the server idles, waiting for actions, while the in-process step runs) and
        // the medians reported.
        let mut rounds = Vec::with_capacity(ROUNDS);
        for _ in 0..ROUNDS {
            let alone = step(config.clone())?;
            let ipc = driver
                .run(&mut client, duration / 10, Some(duration))
                .with_context(|| format!("serving {n} arenas {}", in_log()))?;
            rounds.push((alone, ipc));
        }
        let noticed_ms = death_noticed_ms(&mut client, server)?;
        drop(client);
        let _ = std::fs::remove_file(&log);
        let median = |f: &dyn Fn(&(RenderBenchResult, Measured)) -> f64| {
            let mut v: Vec<f64> = rounds.iter().map(f).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let in_process = median(&|r| r.0.sps);
        let ratio = median(&|r| r.1.sps / r.0.sps);
        let ipc = Measured {
            steps: rounds.iter().map(|r| r.1.steps).sum(),
            seconds: rounds.iter().map(|r| r.1.seconds).sum(),
            sps: median(&|r| r.1.sps),
            p50_us: median(&|r| r.1.p50_us),
            p99_us: median(&|r| r.1.p99_us),
        };
        let before = &rounds[0].0;
        if b.json {
            let mut line = serde_json::to_value(before)?;
            line["sps"] = in_process.into();
            line["ms"] = (n as f64 * 1e3 / in_process).into();
            println!("{line}");
            println!(
                "{}",
                serde_json::json!({
                    "bench": "ipc", "envs": n, "threads": b.threads, "sps": ipc.sps,
                    "p50_us": ipc.p50_us, "p99_us": ipc.p99_us, "ratio": ratio,
                    "split": b.split, "spin": b.spin, "steps": ipc.steps,
                    "renderer": before.renderer, "adapter": before.adapter,
                    "server_death_noticed_ms": noticed_ms,
                })
            );
        } else {
            println!(
                "{n:>6} {:>8} {in_process:>14.0} {:>14.0} {ratio:>7.2} {:>10.0} {:>10.0} {noticed_ms:>10.0}",
                before.renderer, ipc.sps, ipc.p50_us, ipc.p99_us
            );
        }
    }
    Ok(())
}
