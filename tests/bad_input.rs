//! Bad input gets a clear error naming the value and what was expected, and changes nothing.

mod common;

use std::process::Command;

use common::{batch, step};
use forage_sim::{
    ArenaBatch, BatchConfig, BatchError, StepBuffers, StepError, TaskConfig, MAX_ARENAS,
};

fn with_arenas(n: usize) -> BatchConfig {
    BatchConfig {
        num_arenas: n,
        ..BatchConfig::default()
    }
}

#[test]
fn arena_counts_outside_one_to_4096_are_refused() {
    for n in [0, MAX_ARENAS + 1, 100_000] {
        let err = ArenaBatch::new(with_arenas(n)).err().expect("refused");
        assert_eq!(
            err,
            BatchError::ArenaCount {
                requested: n,
                max: 4096
            }
        );
        let text = err.to_string();
        assert!(
            text.contains(&n.to_string()) && text.contains("1 to 4096"),
            "{text}"
        );
    }
    assert!(ArenaBatch::new(with_arenas(1)).is_ok());
}

#[test]
fn a_zero_decision_period_or_thread_count_is_refused() {
    let config = BatchConfig {
        task: TaskConfig {
            decision_period: 0,
            ..TaskConfig::default()
        },
        ..BatchConfig::default()
    };
    let err = ArenaBatch::new(config).err().unwrap();
    assert_eq!(err, BatchError::ZeroDecisionPeriod);
    assert!(err.to_string().contains("decision period 0"));
    let err = ArenaBatch::new(BatchConfig {
        threads: 0,
        ..BatchConfig::default()
    })
    .err()
    .unwrap();
    assert_eq!(err, BatchError::ZeroThreads);
}

#[test]
fn out_of_range_parameters_name_the_field() {
    let config = BatchConfig {
        task: TaskConfig {
            tick_seconds: f32::NAN,
            ..TaskConfig::default()
        },
        ..BatchConfig::default()
    };
    let text = ArenaBatch::new(config).err().unwrap().to_string();
    assert!(
        text.contains("task.tick_seconds") && text.contains("above 0"),
        "{text}"
    );
}

#[test]
fn a_nan_or_infinite_action_names_the_arena_and_moves_nothing() {
    let mut b = batch(with_arenas(8));
    let mut out = StepBuffers::new(8);
    step(&mut b, &[[0.5, 1.0, 0.2]; 8], &mut out);
    let before: Vec<_> = b
        .arenas()
        .iter()
        .map(|a| (a.position(), a.yaw(), a.episode_ticks()))
        .collect();
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut actions = [[0.0, 1.0, 0.0]; 8];
        actions[3][2] = bad;
        let err = b.step(&actions, &mut out.as_outputs()).unwrap_err();
        // NaN is not equal to itself: compare the bits.
        let StepError::NonFiniteAction { arena, action } = err.clone() else {
            panic!("{err}")
        };
        assert_eq!(
            (arena, action.map(f32::to_bits)),
            (3, actions[3].map(f32::to_bits))
        );
        assert!(err.to_string().contains("arena 3"), "{err}");
    }
    let after: Vec<_> = b
        .arenas()
        .iter()
        .map(|a| (a.position(), a.yaw(), a.episode_ticks()))
        .collect();
    assert_eq!(before, after, "a refused step moved an arena");
}

#[test]
fn wrong_action_count_or_output_length_is_refused() {
    let mut b = batch(with_arenas(4));
    let mut out = StepBuffers::new(4);
    let err = b.step(&[[0.0; 3]; 3], &mut out.as_outputs()).unwrap_err();
    assert_eq!(
        err,
        StepError::ActionCount {
            got: 3,
            expected: 4
        }
    );
    let mut short = StepBuffers::new(4);
    short.episode_length.pop();
    let err = b.step(&[[0.0; 3]; 4], &mut short.as_outputs()).unwrap_err();
    assert_eq!(
        err,
        StepError::OutputLength {
            buffer: "episode_length",
            got: 3,
            expected: 4
        }
    );
}

#[test]
fn out_of_range_actions_are_clipped_not_refused() {
    let mut wild = batch(with_arenas(1));
    let mut unit = batch(with_arenas(1));
    let mut out = StepBuffers::new(1);
    step(&mut wild, &[[-7.0, 30.0, 2.0]], &mut out);
    step(&mut unit, &[[-1.0, 1.0, 1.0]], &mut out);
    assert_eq!(wild.arenas()[0].position(), unit.arenas()[0].position());
    assert_eq!(wild.arenas()[0].yaw(), unit.arenas()[0].yaw());
}

fn forage_sim() -> Command {
    let bin = escargot::CargoBuild::new()
        .bin("forage-sim")
        .current_release()
        .run()
        .expect("forage-sim builds");
    bin.command()
}

#[test]
fn the_command_line_refuses_bad_values_with_a_message_and_a_non_zero_exit() {
    let look = std::env::temp_dir().join(format!("forage-look-{}.yaml", std::process::id()));
    std::fs::write(&look, "perturbations: {contrast: {mod_high: 2}}\n").unwrap();
    let look = look.to_str().unwrap().to_string();
    for (args, needle) in [
        (vec!["bench", "--envs", "0"], "arena count 0"),
        (vec!["bench", "--envs", "5000"], "arena count 5000"),
        (vec!["bench", "--threads", "0"], "thread count 0"),
        (vec!["bench", "--seconds", "0"], "--seconds 0"),
        (vec!["bench", "--envs", "ten"], "invalid value 'ten'"),
        (vec!["--render-threads", "0", "bench"], "--render-threads 0"),
        (
            vec!["--envs", "5", "--split", "2"],
            "--split 2 does not divide --envs 5",
        ),
        (
            vec!["--envs", "4", "--split", "0"],
            "--split 0 does not divide --envs 4",
        ),
        (
            vec!["snapshot", "--condition", "smoke", "--out", "x.png"],
            "condition \"smoke\" is unknown: expected normal, fog",
        ),
        (
            vec!["snapshot", "--renderer", "gpu", "--out", "x.png"],
            "invalid value 'gpu' for '--renderer",
        ),
        (
            vec!["--look", look.as_str(), "snapshot", "--out", "x.png"],
            "perturbations.contrast.mod_high: 2 is out of range: expected a value in [0, 1]",
        ),
        (
            vec![
                "--look",
                "/nonexistent/look.yaml",
                "snapshot",
                "--out",
                "x.png",
            ],
            "reading /nonexistent/look.yaml",
        ),
    ] {
        let output = forage_sim().args(&args).output().expect("forage-sim runs");
        assert!(!output.status.success(), "{args:?} succeeded");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
        // Refused before any work: nothing on stdout (no half-printed table or JSON line).
        assert!(
            output.stdout.is_empty(),
            "{args:?} printed {}",
            String::from_utf8_lossy(&output.stdout)
        );
    }
    let _ = std::fs::remove_file(&look);
}

#[test]
fn the_json_benchmark_prints_only_json_lines() {
    let output = forage_sim()
        .args([
            "bench",
            "--envs",
            "1,4",
            "--threads",
            "1",
            "--seconds",
            "0.05",
            "--json",
        ])
        .output()
        .expect("forage-sim runs");
    assert!(output.status.success());
    let stdout = String::from_utf8(output.stdout).unwrap();
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    assert_eq!(lines.len(), 2);
    for (line, envs) in lines.iter().zip([1, 4]) {
        assert_eq!(line["bench"], "physics");
        assert_eq!(line["envs"], envs);
        assert_eq!(line["threads"], 1);
        assert!(line["sps"].as_f64().unwrap() > 0.0);
    }
}

#[test]
fn the_json_render_benchmark_names_each_renderer() {
    let output = forage_sim()
        .args([
            "bench",
            "--render",
            "--renderer",
            "cpu,wgpu",
            "--envs",
            "2",
            "--conditions",
            "normal",
            "--seconds",
            "0.05",
            "--json",
        ])
        .output()
        .expect("forage-sim runs");
    assert!(output.status.success(), "{output:?}");
    let stdout = String::from_utf8(output.stdout).unwrap();
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    // Per renderer: the empty pass, the condition, the step.
    let seen: Vec<(String, String)> = lines
        .iter()
        .map(|l| {
            (
                l["renderer"].as_str().unwrap().to_string(),
                l["bench"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let want: Vec<(String, String)> = ["cpu", "wgpu"]
        .iter()
        .flat_map(|r| {
            ["render-empty", "render", "step"]
                .iter()
                .map(move |b| (r.to_string(), b.to_string()))
        })
        .collect();
    assert_eq!(seen, want);
    for line in &lines {
        assert_eq!(line["envs"], 2);
        assert!(line["sps"].as_f64().unwrap() > 0.0);
    }
    assert_eq!(lines[0]["backend"], "native");
}
