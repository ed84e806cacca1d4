//! `forage-train eval` as a real process, on the checkpoints of a real (tiny) run.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

fn forage_train() -> Command {
    let path = escargot::CargoBuild::new()
        .bin("forage-train")
        .current_release()
        .run()
        .expect("building forage-train")
        .path()
        .to_path_buf();
    Command::new(path)
}

/// Two checkpoints: 4 arenas, 2 updates of 32 decisions, a checkpoint after each.
fn tiny_run(out: &Path) {
    let status = forage_train()
        .args(["--envs", "4", "--buffer-size", "32", "--batch-size", "16"])
        .args([
            "--num-epoch",
            "1",
            "--seed",
            "5",
            "--quiet",
            "--steps",
            "64",
        ])
        .args(["--checkpoint-interval", "32", "--keep-checkpoints", "0"])
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .status()
        .expect("forage-train runs");
    assert!(status.success());
}

fn eval(args: &[&str], checkpoint: &Path) -> Output {
    forage_train()
        .arg("eval")
        .arg("--checkpoint")
        .arg(checkpoint)
        .args(args)
        .args(["--arenas-per-condition", "1", "--distance", "1"])
        .output()
        .expect("forage-train eval runs")
}

fn json_lines(output: &Output) -> Vec<serde_json::Value> {
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

#[test]
fn scores_every_condition_reproducibly_and_ranks_a_runs_checkpoints() {
    let run: PathBuf =
        std::env::temp_dir().join(format!("forage-eval-test-{}", std::process::id()));
    tiny_run(&run);

    // The newest checkpoint, all five conditions. (An untrained policy that stands still
    // stops the trial clock, so its episodes last to the 1,000-decision cap: one each.)
    let one = ["--json", "--episodes", "1"];
    let first = json_lines(&eval(&one, &run));
    let report = &first[0];
    assert_eq!(report["step"], 64);
    let rows = report["conditions"].as_array().expect("conditions");
    let names: Vec<&str> = rows
        .iter()
        .map(|r| r["condition"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["normal", "fog", "clutter", "contrast", "rdk"]);
    assert!(rows.iter().all(|r| r["episodes"] == 1));
    // The leaderboard's fields: ASR the mean of the five rates, MSR the least.
    let rates: Vec<f64> = (0..5)
        .map(|i| rows[i]["success_rate"].as_f64().unwrap())
        .collect();
    let asr = rates.iter().sum::<f64>() / 5.0;
    let msr = rates.iter().copied().fold(f64::INFINITY, f64::min);
    assert!((report["overall_rate"].as_f64().unwrap() - asr).abs() < 1e-12);
    assert_eq!(report["min_rate"].as_f64().unwrap(), msr);
    let worst = report["worst_condition"].as_str().unwrap();
    assert_eq!(rates[names.iter().position(|&n| n == worst).unwrap()], msr);
    assert!((report["score"].as_f64().unwrap() - (asr + msr) / 2.0).abs() < 1e-12);
    assert_eq!(report["all_conditions"], true);
    assert_eq!(report["actions"], "sampled");
    assert_eq!(report["perturbation_profile"], "calibrated");

    // Every checkpoint of the run, in step order; the newest one's report is the same as
    // above (one seed, one report); and the table of the best.
    let all = json_lines(&eval(&[&one[..], &["--all-checkpoints"]].concat(), &run));
    let steps: Vec<u64> = all.iter().map(|r| r["step"].as_u64().unwrap()).collect();
    assert_eq!(steps, [32, 64]);
    let strip = |mut v: serde_json::Value| {
        v.as_object_mut().unwrap().remove("checkpoint");
        v
    };
    assert_eq!(
        strip(all[1].clone()),
        strip(first[0].clone()),
        "one seed gave two reports"
    );
    let table = eval(
        &[
            "--all-checkpoints",
            "--conditions",
            "rdk",
            "--episodes",
            "1",
        ],
        &run,
    );
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(table.status.success() && text.contains("best: "), "{text}");

    // Bad input: a clear message and a failure.
    for (args, needle) in [
        (vec!["--conditions", "smoke"], "\"smoke\" is unknown"),
        (vec!["--episodes", "0"], "expected at least one"),
        (vec!["--distance=-2"], "expected a positive number"),
        (
            vec![
                "--all-checkpoints",
                "--rank-by",
                "training",
                "--conditions",
                "rdk",
            ],
            "none was evaluated",
        ),
    ] {
        let output = forage_train()
            .args(["eval", "--checkpoint"])
            .arg(&run)
            .args(&args)
            .output()
            .expect("forage-train eval runs");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{args:?} succeeded");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
    let file = run.join("checkpoints/step-0000000064.ckpt");
    let output = eval(&["--all-checkpoints", "--episodes", "1"], &file);
    assert!(String::from_utf8_lossy(&output.stderr).contains("needs a run folder"));

    // --look: the contrast arenas drawn without their modulation are other frames, so the
    // same seed's episodes go otherwise (the same look twice goes the same way); the JSON
    // names the file; a key the settings lack is refused by its dotted name.
    let flat = run.join("flat-contrast.yaml");
    std::fs::write(&flat, "strength: {contrast: 0}\n").unwrap();
    let flat = flat.to_str().unwrap();
    let contrast = ["--json", "--episodes", "3", "--conditions", "contrast"];
    let row = |look: Option<&str>| {
        let args = [&contrast[..], &look.map_or(vec![], |f| vec!["--look", f])].concat();
        json_lines(&eval(&args, &run)).remove(0)
    };
    let (default, changed) = (row(None), row(Some(flat)));
    assert_ne!(
        default["conditions"], changed["conditions"],
        "--look left the frames as they were"
    );
    assert_eq!(changed, row(Some(flat)), "one look, one seed, two reports");
    assert_eq!(changed["look_file"], flat);
    assert_eq!(changed["look"]["strength"]["contrast"], 0.0);
    assert_eq!(changed["look"]["perturbations"]["contrast"]["mod_low"], 0.5);
    assert!(default.get("look_file").is_none());
    let typo = run.join("typo.yaml");
    std::fs::write(&typo, "perturbations: {contrast: {mod_lo: 0.7}}\n").unwrap();
    let output = eval(&["--look", typo.to_str().unwrap()], &run);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success()
            && stderr.contains("perturbations.contrast.mod_lo is not a render setting"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&run);
}
