//! PPO learns: on the easy setting (target fixed at d = 1, 8 arenas) the success rate of the
//! last 100 episodes after a short run is clearly above that of the same run with a learning
//! rate of 1e-12 (an untrained policy, measured over the same span, so that the early episodes,
//! which are the quick successes, weigh the same in both).

use std::process::{Command, Stdio};

/// The success rate of the last 100 episodes of a seeded run at d = 1.
fn success_after(steps: u64, learning_rate: f64, epochs: usize) -> f64 {
    let train = escargot::CargoBuild::new()
        .bin("forage-train")
        .current_release()
        .run()
        .expect("building forage-train");
    let out = std::env::temp_dir().join(format!(
        "forage-learning-{}-{learning_rate}",
        std::process::id()
    ));
    let status = Command::new(train.path())
        .args(["--envs", "8", "--distance", "1", "--seed", "1", "--quiet"])
        .args(["--buffer-size", "512", "--batch-size", "128"])
        .args(["--steps", &steps.to_string()])
        .args(["--num-epoch", &epochs.to_string()])
        .args(["--learning-rate", &learning_rate.to_string()])
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .expect("forage-train runs");
    assert!(status.success(), "forage-train failed: {status}");
    let csv = std::fs::read_to_string(out.join("progress.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "success_rate").unwrap();
    let last = lines.last().expect("at least one update");
    let _ = std::fs::remove_dir_all(&out);
    last.split(',').nth(col).unwrap().parse().unwrap()
}

#[test]
fn a_short_run_at_distance_one_raises_the_success_rate() {
    let steps = 6144;
    let untrained = success_after(steps, 1e-12, 1);
    let trained = success_after(steps, 3e-4, 3);
    eprintln!(
        "success rate of the last 100 episodes: untrained {untrained:.2}, trained {trained:.2}"
    );
    assert!(
        trained >= untrained + 0.15 && trained >= 0.85,
        "success rate: untrained {untrained:.2}, trained {trained:.2}"
    );
}
