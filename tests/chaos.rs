//! Chaos: `forage-sim` and `forage-train --ipc` as real processes over real shared memory,
//! under 20 SIGKILLs at seeded random moments, to either one. A killed simulator is started
//! again (the trainer waits for it, `--reconnect-timeout`); a killed trainer is started again
//! with `--resume`. Afterwards every checkpoint loads, the last one is at least as far as the
//! run had got before the last kill, the logs name each fault, and no shared-memory file of
//! the run is left once both have stopped.

mod common;

use std::collections::BTreeSet;
use std::fs::OpenOptions;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use forage_train::checkpoint;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use common::process::{binary, inspect, run_name, Killed};

const FAULTS: usize = 20;
/// Long enough for a loaded 2-core machine to start a process and reconnect.
const PATIENCE: Duration = Duration::from_secs(120);

/// iceoryx2's files on this machine (shared memory and its records), but the node counter
/// every user shares.
fn iceoryx_files() -> BTreeSet<PathBuf> {
    let mut files = BTreeSet::new();
    let mut dirs = vec![PathBuf::from("/dev/shm"), PathBuf::from("/tmp/iceoryx2")];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                dirs.push(path);
            } else if path.to_string_lossy().contains("iox2_")
                && !path.to_string_lossy().ends_with("global_mgmt")
            {
                files.insert(path);
            }
        }
    }
    files
}

fn appending(log: &Path) -> std::fs::File {
    OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .unwrap()
}

fn start_sim(run: &str, log: &Path) -> Killed {
    Killed::new(
        Command::new(binary("forage-sim"))
            .args(["--envs", "4", "--seed", "1", "--run", run, "--quiet"])
            .stdout(Stdio::null())
            .stderr(appending(log))
            .spawn()
            .expect("starting forage-sim"),
    )
}

/// A trainer far longer than the test, a checkpoint every 2 updates; `--resume` once the
/// run folder has one.
fn start_trainer(run: &str, out: &Path, log: &Path) -> Killed {
    let mut cmd = Command::new(binary("forage-train"));
    cmd.args([
        "--ipc",
        "--run",
        run,
        "--quiet",
        "--reconnect-timeout",
        "120",
    ])
    .args([
        "--buffer-size",
        "32",
        "--batch-size",
        "16",
        "--num-epoch",
        "1",
    ])
    .args(["--steps", "100000000", "--checkpoint-interval", "64"])
    .arg("--out")
    .arg(out);
    if !checkpoint::list(out).is_empty() {
        cmd.arg("--resume").arg(out);
    }
    Killed::new(
        cmd.stdout(Stdio::null())
            .stderr(appending(log))
            .spawn()
            .expect("starting forage-train"),
    )
}

fn count(log: &Path, needle: &str) -> usize {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .matches(needle)
        .count()
}

/// Waits until `log` holds `needle` more than `before` times.
fn wait_for_more(log: &Path, needle: &str, before: usize) {
    let start = std::time::Instant::now();
    while count(log, needle) <= before {
        assert!(
            start.elapsed() < PATIENCE,
            "no new {needle:?} in {}: {}",
            log.display(),
            std::fs::read_to_string(log).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn newest_step(out: &Path) -> u64 {
    checkpoint::list(out)
        .last()
        .map(|p| {
            let name = p.file_stem().unwrap().to_string_lossy().to_string();
            name.trim_start_matches("step-").parse().unwrap()
        })
        .unwrap_or(0)
}

fn kill(process: &mut Killed) {
    process.0.kill().unwrap();
    process.0.wait().unwrap();
}

#[test]
fn a_run_survives_twenty_kills_of_either_process() {
    let before = iceoryx_files();
    let began = std::time::Instant::now();
    let run = run_name("chaos");
    let base = std::env::temp_dir().join(&run);
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).unwrap();
    let (out, sim_log, train_log) = (
        base.join("run"),
        base.join("sim.log"),
        base.join("train.log"),
    );
    let mut sim = start_sim(&run, &sim_log);
    let mut trainer = start_trainer(&run, &out, &train_log);
    // A first checkpoint, so that a killed trainer has something to resume.
    wait_for_more(&train_log, "forage-train: step", 2);
    let start = std::time::Instant::now();
    while checkpoint::list(&out).is_empty() {
        assert!(start.elapsed() < PATIENCE, "no first checkpoint");
        std::thread::sleep(Duration::from_millis(20));
    }

    let mut schedule = Pcg64Mcg::seed_from_u64(16);
    let (mut sim_kills, mut trainer_kills) = (Vec::new(), Vec::new());
    let mut reached = 0;
    for fault in 0..FAULTS {
        std::thread::sleep(Duration::from_millis(schedule.random_range(50..1500)));
        reached = newest_step(&out);
        if schedule.random_bool(0.5) {
            let (pid, reconnects) = (sim.0.id(), count(&train_log, "reconnected"));
            kill(&mut sim);
            sim_kills.push(pid);
            sim = start_sim(&run, &sim_log);
            wait_for_more(&train_log, "reconnected", reconnects);
        } else {
            let pid = trainer.0.id();
            kill(&mut trainer);
            trainer_kills.push(pid);
            trainer = start_trainer(&run, &out, &train_log);
            let connected = format!("client {} connected", trainer.0.id());
            wait_for_more(&sim_log, &connected, 0);
        }
        eprintln!(
            "fault {fault} at {:.1} s: {} sim, {} trainer kills; checkpoint at step {reached}",
            began.elapsed().as_secs_f64(),
            sim_kills.len(),
            trainer_kills.len()
        );
    }
    // One more update after the last fault, then both stop cleanly.
    let updates = count(&train_log, "forage-train: step");
    wait_for_more(&train_log, "forage-train: step", updates);
    Command::new("kill")
        .args(["-TERM", &trainer.0.id().to_string()])
        .status()
        .unwrap();
    let status = trainer.0.wait().unwrap();
    assert!(status.success(), "the trainer's exit: {status}");
    Command::new("kill")
        .args(["-TERM", &sim.0.id().to_string()])
        .status()
        .unwrap();
    sim.0.wait().unwrap();

    let train_text = std::fs::read_to_string(&train_log).unwrap();
    let sim_text = std::fs::read_to_string(&sim_log).unwrap();
    assert!(
        !sim_kills.is_empty() && !trainer_kills.is_empty(),
        "the schedule hit one side only"
    );
    for pid in &sim_kills {
        let named = format!("the simulator (pid {pid}) is gone");
        assert!(train_text.contains(&named), "no {named:?} in: {train_text}");
    }
    for pid in &trainer_kills {
        let named = format!("the client (pid {pid}) is gone");
        assert!(sim_text.contains(&named), "no {named:?} in: {sim_text}");
    }
    assert!(train_text.contains("partial rollout is dropped"));
    // Every checkpoint loads: header, checksum, settings and weights (`forage-train inspect`).
    let all = checkpoint::list(&out);
    inspect(&all);
    assert!(
        newest_step(&out) >= reached,
        "the last checkpoint is at step {}, the run had reached {reached}",
        newest_step(&out)
    );
    let left: Vec<_> = iceoryx_files().difference(&before).cloned().collect();
    assert!(left.is_empty(), "shared-memory files left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&base);
}
