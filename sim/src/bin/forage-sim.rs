//! `forage-sim`: the arena simulator's command line.

use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use forage_sim::bench;

#[derive(Parser)]
#[command(
    name = "forage-sim",
    version,
    about = "Batched arenas of the Mouse vs. AI foraging task"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Decisions per second of the physics and rules alone (no rendering).
    Bench(BenchArgs),
}

#[derive(clap::Args)]
struct BenchArgs {
    /// Arena counts to measure, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,16,64,256,1024")]
    envs: Vec<usize>,
    /// Thread counts to measure, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    threads: Vec<usize>,
    /// Seconds timed per measurement (plus a tenth as warm-up).
    #[arg(long, default_value_t = 1.0)]
    seconds: f64,
    /// Print one JSON object per line (shared/DESIGN.md §6) and nothing else on stdout.
    #[arg(long)]
    json: bool,
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Bench(args) => run_bench(&args),
    }
}

fn run_bench(args: &BenchArgs) -> Result<()> {
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        anyhow::bail!(
            "--seconds {} is invalid: expected a number above 0",
            args.seconds
        );
    }
    let duration = Duration::from_secs_f64(args.seconds);
    if !args.json {
        println!(
            "physics + rules, random actions, default scene, {:.1} s each",
            args.seconds
        );
        println!(
            "{:>6} {:>8} {:>14} {:>14} {:>16}",
            "envs", "threads", "decisions/s", "batch steps/s", "us/decision/thr"
        );
    }
    for &envs in &args.envs {
        for &threads in &args.threads {
            let r = bench::physics(envs, threads, duration)
                .with_context(|| format!("benchmark of {envs} arenas on {threads} threads"))?;
            if args.json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                println!(
                    "{:>6} {:>8} {:>14.0} {:>14.1} {:>16.2}",
                    r.envs, r.threads, r.sps, r.batch_steps_per_s, r.us_per_decision_thread
                );
            }
        }
    }
    Ok(())
}
