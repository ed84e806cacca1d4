//! `forage-sim [--envs N]`: the simulator as a shared-memory server, and `forage-sim client`,
//! a random-action client that measures it.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use forage_ipc::{ClientBuilder, RecvError, ServeError, ServerBuilder, Shape};
use forage_sim::render::{BackendChoice, RenderConfig, Renderer};
use forage_sim::snapshot::Wanderer;
use forage_sim::{ArenaBatch, BatchConfig, StepError, StepOutputs};

/// What `forage-sim` serves.
#[derive(clap::Args, Clone)]
pub struct ServeArgs {
    /// Number of arenas.
    #[arg(long, default_value_t = 64)]
    pub envs: usize,
    /// Batch seed (arena i gets seed + i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// normal, fog, clutter, contrast, rdk, or mixed.
    #[arg(long, default_value = "normal")]
    pub condition: String,
    /// Run name: services are `forage/<run>/...`, so several pairs can share a host.
    #[arg(long, default_value = "forage")]
    pub run: String,
    /// Physics threads.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Poll instead of sleeping on events (lowest latency; keeps a core busy).
    #[arg(long)]
    pub spin: bool,
    /// Adapter choice.
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    pub backend: BackendChoice,
    /// Stop after this many served decisions (all clients together); 0: serve until stopped.
    #[arg(long, default_value_t = 0)]
    pub max_steps: u64,
    /// No progress lines.
    #[arg(long)]
    pub quiet: bool,
}

/// Serves clients one after another until SIGINT/SIGTERM (or `--max-steps`).
pub fn run_serve(args: &ServeArgs) -> Result<()> {
    let config = BatchConfig {
        num_arenas: args.envs,
        seed: args.seed,
        conditions: super::schedule(&args.condition)?,
        threads: args.threads,
        ..BatchConfig::default()
    };
    let mut batch = ArenaBatch::new(config).context("the arena batch")?;
    let camera = &batch.config().task.camera;
    let shape = Shape {
        arenas: args.envs,
        height: camera.height as usize,
        width: camera.width as usize,
    };
    let mut renderer = Renderer::new(
        RenderConfig {
            backend: args.backend,
            ..RenderConfig::default()
        },
        &batch,
    )
    .context("the renderer")?;
    let mut server = ServerBuilder::new(&args.run, shape)
        .spin(args.spin)
        .create()?;
    eprintln!(
        "forage-sim: serving {} arenas on run {:?} (renderer: {}); waiting for a client",
        args.envs,
        args.run,
        renderer.adapter().name
    );
    let mut served = 0u64;
    loop {
        let pid = match server.accept() {
            Ok(pid) => pid,
            Err(ServeError::Terminated) => break,
            Err(e) => return Err(e).context("waiting for a client"),
        };
        eprintln!("forage-sim: client {pid} connected");
        // The first observation: the batch as it stands.
        server.publish(|slots| {
            for (slot, arena) in slots.condition.iter_mut().zip(batch.arenas()) {
                *slot = arena.condition().code();
            }
            renderer.render(&batch, slots.frames)
        })??;
        let mut window = (Instant::now(), 0u64);
        loop {
            let actions = match server.recv_actions() {
                Ok(a) => a,
                Err(ServeError::Terminated) => {
                    server.say_goodbye();
                    return Ok(());
                }
                Err(e @ (ServeError::ClientGone { .. } | ServeError::ClientRefused { .. })) => {
                    eprintln!("forage-sim: {e}; waiting for another client");
                    break;
                }
                Err(e) => return Err(e.into()),
            };
            let stepped = server.publish(|slots| -> Result<()> {
                let mut out = StepOutputs {
                    rewards: slots.rewards,
                    terminated: slots.terminated,
                    truncated: slots.truncated,
                    success: slots.success,
                    condition: slots.condition,
                    episode_return: slots.episode_return,
                    episode_length: slots.episode_length,
                };
                batch.step(actions.actions(), &mut out)?;
                renderer.render(&batch, slots.frames)?;
                Ok(())
            })?;
            drop(actions);
            if let Err(e) = stepped {
                // A bad action changes nothing (the batch checks all before it steps any):
                // the client is told, the batch waits for the next one.
                if let Some(&StepError::NonFiniteAction { arena, .. }) = e.downcast_ref() {
                    let refusal = server.refuse_actions(arena)?;
                    eprintln!("forage-sim: {refusal}; waiting for another client");
                    break;
                }
                return Err(e);
            }
            served += 1;
            window.1 += 1;
            let elapsed = window.0.elapsed();
            if !args.quiet && elapsed >= Duration::from_secs(5) {
                eprintln!(
                    "forage-sim: step {} of client {pid}, {:.0} decisions/s",
                    server.step(),
                    (window.1 * args.envs as u64) as f64 / elapsed.as_secs_f64()
                );
                window = (Instant::now(), 0);
            }
            if args.max_steps > 0 && served >= args.max_steps {
                server.say_goodbye();
                return Ok(());
            }
        }
    }
    server.say_goodbye();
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
    let n = client.shape().arenas;
    eprintln!(
        "forage-sim client: connected to run {:?} ({} arenas, server pid {})",
        args.run,
        n,
        client.server_pid()
    );
    let mut walker = Wanderer::new(n, args.seed);
    let first = client.recv()?;
    drop(first);
    if args.send_nan {
        let mut actions = walker.actions().to_vec();
        actions[n - 1][0] = f32::NAN;
        client.send_unchecked(&actions)?;
        let err = client
            .recv()
            .err()
            .context("the server took a NaN action")?;
        anyhow::bail!(err);
    }
    let start = Instant::now();
    let limit = (args.seconds > 0.0).then(|| Duration::from_secs_f64(args.seconds));
    let mut latencies_us = Vec::with_capacity(1 << 16);
    let mut steps = 0u64;
    loop {
        let sent = Instant::now();
        client.send(walker.actions())?;
        match client.recv() {
            Ok(batch) => drop(batch),
            Err(RecvError::Terminated) => break,
            Err(e) => return Err(e.into()),
        }
        latencies_us.push(sent.elapsed().as_secs_f64() * 1e6);
        steps += 1;
        if limit.is_some_and(|l| start.elapsed() >= l) || client.termination_requested() {
            break;
        }
    }
    let secs = start.elapsed().as_secs_f64();
    latencies_us.sort_by(f64::total_cmp);
    let pct = |p: f64| latencies_us[((latencies_us.len() - 1) as f64 * p) as usize];
    let sps = (steps * n as u64) as f64 / secs;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "bench": "ipc", "envs": n, "sps": sps, "steps": steps,
                "p50_us": pct(0.5), "p99_us": pct(0.99), "spin": args.spin,
            })
        );
    } else {
        println!(
            "{n} arenas: {steps} steps in {secs:.2} s, {sps:.0} decisions/s; round trip p50 {:.0} us, p99 {:.0} us",
            pct(0.5),
            pct(0.99)
        );
    }
    Ok(())
}
