//! `forage-train` as a real process: in-process and over shared memory against a real
//! `forage-sim`, the same seed giving the same first iterations.

mod common;

use std::process::{Command, Stdio};

use common::process::binary;

/// A small run: 4 arenas, 2 updates of 32 decisions (`--steps` in `extra` changes that).
fn train(out: &std::path::Path, extra: &[&str]) {
    let steps: &[&str] = if extra.contains(&"--steps") {
        &[]
    } else {
        &["--steps", "64"]
    };
    let status = Command::new(binary("forage-train"))
        .args(["--envs", "4", "--buffer-size", "32", "--batch-size", "16"])
        .args(["--num-epoch", "2", "--seed", "3", "--quiet"])
        .args(steps)
        .arg("--out")
        .arg(out)
        .args(extra)
        .stdout(Stdio::null())
        .status()
        .expect("forage-train runs");
    assert!(status.success(), "forage-train {extra:?}: {status}");
}

/// progress.csv without the columns that measure time (the curriculum distance included:
/// over IPC it comes from the server).
fn learning_columns(out: &std::path::Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(out.join("progress.csv")).expect("progress.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let keep: Vec<usize> = header
        .iter()
        .enumerate()
        .filter(|(_, h)| !h.contains("second"))
        .map(|(i, _)| i)
        .collect();
    lines
        .map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            keep.iter().map(|&i| cells[i].to_string()).collect()
        })
        .collect()
}

#[test]
fn in_process_and_ipc_runs_with_one_seed_learn_the_same() {
    let base = std::env::temp_dir().join(format!("forage-train-test-{}", std::process::id()));
    let (local, remote) = (base.join("local"), base.join("ipc"));
    train(&local, &[]);

    let run = format!("test-train-{}", std::process::id());
    let mut server = Command::new(binary("forage-sim"))
        .args(["--envs", "4", "--seed", "3", "--run", &run, "--quiet"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("forage-sim starts");
    train(&remote, &["--ipc", "--run", &run]);
    let _ = server.kill();
    let _ = server.wait();

    let (a, b) = (learning_columns(&local), learning_columns(&remote));
    assert_eq!(a.len(), 2, "two updates");
    assert_eq!(a, b, "in-process and IPC runs differ");
    // Both wrote their last checkpoint.
    for out in [&local, &remote] {
        assert!(out.join("checkpoints/step-0000000064.ckpt").is_file());
    }
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn a_sigtermed_ipc_run_writes_a_checkpoint_that_resumes() {
    let base = std::env::temp_dir().join(format!("forage-train-sigterm-{}", std::process::id()));
    let run = format!("test-sigterm-{}", std::process::id());
    let mut server = Command::new(binary("forage-sim"))
        .args(["--envs", "4", "--seed", "3", "--run", &run, "--quiet"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("forage-sim starts");
    let log = base.join("train.log");
    std::fs::create_dir_all(&base).unwrap();
    // A run far longer than the test, with no periodic checkpoint before the signal.
    let mut trainer = Command::new(binary("forage-train"))
        .args(["--ipc", "--run", &run, "--envs", "4", "--buffer-size", "32"])
        .args([
            "--batch-size",
            "16",
            "--num-epoch",
            "1",
            "--seed",
            "3",
            "--quiet",
        ])
        .args(["--steps", "100000000", "--checkpoint-interval", "100000000"])
        .arg("--out")
        .arg(&base)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .expect("forage-train starts");
    // Two updates done (the quiet progress lines), then SIGTERM.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    while std::fs::read_to_string(&log)
        .unwrap_or_default()
        .matches("forage-train: step")
        .count()
        < 2
    {
        assert!(
            std::time::Instant::now() < deadline,
            "no progress: {}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let kill = Command::new("kill")
        .args(["-TERM", &trainer.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let status = trainer.wait().unwrap();
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(status.success(), "exit {status}: {text}");
    let step: u64 = text
        .split("stopped by a signal at step ")
        .nth(1)
        .and_then(|rest| rest.split(';').next())
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("no stop line: {text}"));
    assert!(
        step >= 64,
        "stopped at step {step}, after two updates of 32"
    );
    let checkpoint = base.join(format!("checkpoints/step-{step:010}.ckpt"));
    assert!(checkpoint.is_file(), "no {}", checkpoint.display());
    // The checkpoint loads: a resumed run (on the same server) goes on from that step.
    let resumed = base.join("resumed");
    train(
        &resumed,
        &[
            "--ipc",
            "--run",
            &run,
            "--resume",
            checkpoint.to_str().unwrap(),
            "--steps",
            &(step + 32).to_string(),
        ],
    );
    assert!(resumed
        .join(format!("checkpoints/step-{:010}.ckpt", step + 32))
        .is_file());
    let _ = server.kill();
    let _ = server.wait();
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn a_resumed_run_continues_the_straight_one_exactly() {
    let base = std::env::temp_dir().join(format!("forage-train-resume-{}", std::process::id()));
    let (straight, resumed) = (base.join("straight"), base.join("resumed"));
    train(
        &straight,
        &[
            "--steps",
            "128",
            "--checkpoint-interval",
            "64",
            "--keep-checkpoints",
            "0",
        ],
    );
    let halfway = straight.join("checkpoints/step-0000000064.ckpt");
    assert!(halfway.is_file());
    train(
        &resumed,
        &["--resume", halfway.to_str().unwrap(), "--steps", "128"],
    );
    let (a, b) = (learning_columns(&straight), learning_columns(&resumed));
    assert_eq!(a.len(), 4, "four updates");
    assert_eq!(
        &a[2..],
        &b[..],
        "the resumed updates differ from the straight run's"
    );
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn a_corrupt_checkpoint_is_refused_with_a_message() {
    let dir = std::env::temp_dir().join(format!("forage-train-corrupt-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("checkpoints")).unwrap();
    std::fs::write(
        dir.join("checkpoints/step-0000000010.ckpt"),
        b"FORAGECK\x01\0\0\0short",
    )
    .unwrap();
    let output = Command::new(binary("forage-train"))
        .args([
            "--envs",
            "2",
            "--buffer-size",
            "4",
            "--batch-size",
            "2",
            "--resume",
        ])
        .arg(&dir)
        .output()
        .expect("forage-train runs");
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("truncated or corrupt"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A checkpoint that cannot be written (a file-size limit: what a full disk does to a write)
/// stops the run with the file and the reason; the earlier checkpoint stays as it was and no
/// half-written file is left.
#[test]
fn a_checkpoint_that_cannot_be_written_stops_the_run_and_keeps_the_earlier_ones() {
    use std::os::unix::process::CommandExt;
    let base = std::env::temp_dir().join(format!("forage-train-full-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    train(&base, &[]);
    let folder = base.join("checkpoints");
    let files = |dir: &std::path::Path| -> Vec<(std::path::PathBuf, Vec<u8>)> {
        let mut all: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .map(|p| {
                let bytes = std::fs::read(&p).unwrap();
                (p, bytes)
            })
            .collect();
        all.sort();
        all
    };
    let before = files(&folder);
    assert_eq!(before.len(), 1, "{before:?}");
    let limit = before[0].1.len() as u64 / 2;
    let mut resumed = Command::new(binary("forage-train"));
    resumed
        .args([
            "--envs", "4", "--seed", "3", "--steps", "128", "--quiet", "--resume",
        ])
        .arg(&base)
        .stdout(Stdio::null());
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        resumed.pre_exec(move || {
            // A write past the limit fails with EFBIG instead of killing the process.
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            let rlimit = libc::rlimit {
                rlim_cur: limit,
                rlim_max: limit,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &rlimit) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let output = resumed.output().expect("forage-train runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(
        stderr.contains("step-0000000128.ckpt") && stderr.contains("File too large"),
        "{stderr}"
    );
    assert_eq!(
        files(&folder),
        before,
        "the earlier checkpoint changed or a file was left"
    );
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn phase_two_starts_from_a_phase_one_checkpoint() {
    let base = std::env::temp_dir().join(format!("forage-train-phases-{}", std::process::id()));
    let (phase1, phase2) = (base.join("phase1"), base.join("phase2"));
    train(&phase1, &["--model", "simple-norm", "--steps", "32"]);
    let output = Command::new(binary("forage-train"))
        .args([
            "--envs",
            "4",
            "--buffer-size",
            "32",
            "--batch-size",
            "16",
            "--quiet",
        ])
        .args(["--steps", "32", "--model", "simple-glu-norm", "--init-from"])
        .arg(&phase1)
        .arg("--out")
        .arg(&phase2)
        .output()
        .expect("forage-train runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(
        stderr.contains("simple-glu-norm starts from")
            && stderr.contains("encoder, policy head, value head, log-std, normalisation"),
        "{stderr}"
    );
    // Another encoder family: refused, with both models named.
    let output = Command::new(binary("forage-train"))
        .args([
            "--envs",
            "4",
            "--buffer-size",
            "32",
            "--steps",
            "32",
            "--model",
            "nature",
        ])
        .arg("--init-from")
        .arg(&phase1)
        .arg("--out")
        .arg(base.join("refused"))
        .output()
        .expect("forage-train runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains("nature cannot start from simple-norm"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn an_ml_agents_config_sets_the_run_and_flags_win() {
    let base = std::env::temp_dir().join(format!("forage-train-config-{}", std::process::id()));
    std::fs::create_dir_all(&base).unwrap();
    let config = base.join("starter.yaml");
    std::fs::write(
        &config,
        "behaviors:\n  Mouse:\n    trainer_type: ppo\n    hyperparameters:\n      \
         batch_size: 8\n      buffer_size: 32\n      beta: 0.01\n      num_epoch: 1\n      \
         forage_pixel_noise: 4\n      forage_random_shift: 2\n      forage_minibatch_shards: 4\n    \
         network_settings:\n      normalize: true\n      vis_encode_type: simple\n    \
         max_steps: 64\n    time_horizon: 16\n    threaded: true\n",
    )
    .unwrap();
    let run = base.join("run");
    let output = Command::new(binary("forage-train"))
        .args(["--envs", "4", "--quiet", "--batch-size", "16", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(&run)
        .output()
        .expect("forage-train runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(stderr.contains("threaded: ignored"), "{stderr}");
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert_eq!(written["model"]["kind"], "simple-norm");
    let ppo = &written["ppo"];
    assert_eq!(
        (ppo["buffer_size"].as_u64(), ppo["max_steps"].as_u64()),
        (Some(32), Some(64))
    );
    assert_eq!(
        (ppo["time_horizon"].as_u64(), ppo["beta"].as_f64()),
        (Some(16), Some(0.01))
    );
    assert_eq!(ppo["batch_size"], 16, "the flag beats the file");
    assert_eq!(ppo["pixel_noise"], 4.0, "forage's own key reaches the run");
    assert_eq!(ppo["random_shift"], 2, "forage's own key reaches the run");
    assert_eq!(
        ppo["minibatch_shards"], 4,
        "the file beats the flag's default"
    );

    // A refused run: its stderr, after checking the exit status.
    let refused = |args: &[&std::ffi::OsStr]| -> String {
        let output = Command::new(binary("forage-train"))
            .args(["--envs", "4"])
            .args(args)
            .arg("--out")
            .arg(&run)
            .output()
            .expect("forage-train runs");
        assert!(!output.status.success());
        String::from_utf8_lossy(&output.stderr).into_owned()
    };
    let stderr = refused(&["--minibatch-shards".as_ref(), "0".as_ref()]);
    assert!(
        stderr.contains("--minibatch-shards 0 is invalid"),
        "{stderr}"
    );

    std::fs::write(
        &config,
        "behaviors:\n  Mouse:\n    trainer_type: ppo\n    max_steps: -5\n",
    )
    .unwrap();
    let stderr = refused(&["--config".as_ref(), config.as_os_str()]);
    assert!(
        stderr.contains("behaviors.Mouse.max_steps: -5 is invalid"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&base);
}
