//! `forage-train track1` as a real process: a small recipe in a one-minute budget runs both
//! phases, evaluates every checkpoint, starts phase 2 from a phase-1 checkpoint, lets each
//! phase's learning rate fall to near 0 at its deadline, passes the recipe's normalisation
//! and GLU start to the phases and writes the report, which `track1-summary` reads back and
//! whose checkpoints `average` averages; a budget of decisions gives the same run twice, bit
//! for bit; two members train one after another, the second the one-member run of the next
//! seed bit for bit, and the protocols choose among their ensembles; bad recipes and budgets
//! are refused by name.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::process::{binary, inspect};

/// A phase config of the seed's shape with a small buffer, so that a minute holds many
/// updates on two cores.
fn phase_config(model: &str) -> String {
    format!(
        "behaviors:\n  Mouse:\n    trainer_type: ppo\n    hyperparameters:\n      \
         batch_size: 32\n      buffer_size: 64\n      learning_rate: 1.0e-4\n      \
         num_epoch: 1\n    network_settings:\n      forage_model: {model}\n      \
         forage_obs_norm: local\n"
    )
}

fn recipe_folder(name: &str, recipe: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("forage-track1-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("one.yaml"), phase_config("simple-norm")).unwrap();
    std::fs::write(dir.join("two.yaml"), phase_config("simple-glu-norm")).unwrap();
    std::fs::write(dir.join("recipe.yaml"), recipe).unwrap();
    dir
}

const SMALL: &str = "phase1: one.yaml\nphase2: two.yaml\narenas: 4\ncheckpoints_per_phase: 2\n\
                     eval_episodes: 2\neval_arenas_per_condition: 1\nphase1_share: 0.5\n\
                     phase2_share: 0.3\nglu_start: near-identity\n";

/// `forage-train track1 BUDGET --seed 5` on `dir`'s recipe, into `dir/<out>`.
fn track1_run(dir: &Path, out: &str, budget: &[&str]) -> std::process::Output {
    Command::new(binary("forage-train"))
        .arg("track1")
        .args(budget)
        .args(["--seed", "5", "--quiet"])
        .arg("--recipe")
        .arg(dir.join("recipe.yaml"))
        .arg("--out")
        .arg(dir.join(out))
        .output()
        .expect("forage-train runs")
}

fn track1(dir: &Path, minutes: &str) -> std::process::Output {
    track1_run(dir, "out", &["--minutes", minutes])
}

/// A run folder that holds phase 1 alone: one phase in the report, every checkpoint of
/// phase 1, no phase-2 folder, and `report.md` saying why phase 2 did not run. Returns
/// the report and `report.md`.
fn assert_phase_1_alone(out: &Path, why: &str) -> (serde_json::Value, String) {
    let report = read_report(out);
    let phases = report["phases"].as_array().unwrap();
    assert_eq!(phases.len(), 1, "{phases:#?}");
    let rows = report["checkpoints"].as_array().unwrap();
    assert!(
        !rows.is_empty() && rows.iter().all(|r| r["phase"] == 1),
        "{rows:#?}"
    );
    assert!(!out.join("phase2").exists(), "a phase-2 folder was made");
    let text = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        text.contains(&format!("Phase 2 did not run: {why}")),
        "{text}"
    );
    (report, text)
}

/// `forage-train track1-summary OUT`'s table; the command must succeed.
fn track1_summary(out: &Path) -> String {
    let summary = Command::new(binary("forage-train"))
        .arg("track1-summary")
        .arg(out)
        .output()
        .expect("forage-train runs");
    assert!(
        summary.status.success(),
        "{}",
        String::from_utf8_lossy(&summary.stderr)
    );
    String::from_utf8_lossy(&summary.stdout).into_owned()
}

/// A run folder's report.json.
fn read_report(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).expect("report.json"))
        .expect("report.json is JSON")
}

/// The learning-rate column of a phase's progress.csv.
fn learning_rates(csv: &Path) -> Vec<f64> {
    let text = std::fs::read_to_string(csv).expect("progress.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let at = header.iter().position(|h| *h == "learning_rate").unwrap();
    lines
        .map(|l| l.split(',').nth(at).unwrap().parse().unwrap())
        .collect()
}

#[test]
fn the_recipe_runs_both_phases_in_its_budget_and_reports_both_protocols() {
    let dir = recipe_folder("small", SMALL);
    let output = track1(&dir, "1");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    let out = dir.join("out");

    let report = read_report(&out);
    let phases = report["phases"].as_array().unwrap();
    assert_eq!(phases.len(), 2, "both phases ran: {stderr}");
    assert_eq!(phases[0]["model"], "simple-norm");
    assert_eq!(phases[1]["model"], "simple-glu-norm");

    // Every checkpoint of both phases is evaluated on all five conditions.
    let rows = report["checkpoints"].as_array().unwrap();
    let on_disk: usize = ["phase1", "phase2"]
        .iter()
        .map(|p| {
            std::fs::read_dir(out.join(p).join("checkpoints"))
                .unwrap()
                .filter(|e| {
                    e.as_ref()
                        .unwrap()
                        .path()
                        .extension()
                        .is_some_and(|x| x == "ckpt")
                })
                .count()
        })
        .sum();
    assert_eq!(rows.len(), on_disk);
    assert!(rows
        .iter()
        .all(|r| r["report"]["conditions"].as_array().unwrap().len() == 5));

    // Phase 2 starts from the earliest phase-1 checkpoint within the default pair_tolerance
    // (1 point) of the best normal + fog success, whatever the held-out three say.
    let pair_rate = |r: &serde_json::Value| {
        r["report"]["conditions"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|c| c["held_out"] == false)
            .map(|c| c["success_rate"].as_f64().unwrap())
            .sum::<f64>()
            / 2.0
    };
    let phase1: Vec<&serde_json::Value> = rows.iter().filter(|r| r["phase"] == 1).collect();
    let best = phase1.iter().map(|r| pair_rate(r)).fold(f64::MIN, f64::max);
    let expected = phase1
        .iter()
        .find(|r| pair_rate(r) >= best - 0.01 - 1e-12)
        .unwrap();
    let from = phases[1]["init_from"]
        .as_str()
        .expect("phase 2 has a start");
    assert_eq!(from, expected["path"].as_str().unwrap(), "{rows:#?}");
    assert!(stderr.contains("phase 2 (simple-glu-norm) starts from"));
    // The recipe's choices reach the phases: each pixel standardised by its neighbourhood
    // in both, phase 2's GLU block started near the identity.
    assert!(
        phases.iter().all(|p| p["obs_norm"] == "local"),
        "{phases:#?}"
    );
    assert!(
        stderr.contains("GLU block started near the identity"),
        "{stderr}"
    );

    // The budget is time: each phase's learning rate falls to near 0 at its deadline.
    assert!(
        phases.iter().all(|p| p["ended"] == "deadline"),
        "{phases:#?}"
    );
    for phase in ["phase1", "phase2"] {
        let lr = learning_rates(&out.join(phase).join("progress.csv"));
        assert!(lr.len() >= 4, "{phase}: {} updates", lr.len());
        let (first, last) = (lr[0], *lr.last().unwrap());
        assert_eq!(first, 1e-4, "{phase} starts at the configured rate");
        assert!(
            last < 0.25 * first,
            "{phase}: {first} at the first of {} updates, {last} at the last",
            lr.len()
        );
    }

    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "(a) chosen on normal + fog only",
        "(b) chosen on the full Track 1 score",
        "## Every checkpoint",
        "success, harsh look",
        "Training-time transformations: none",
        "| each pixel's 9×9 neighbourhood |",
        "its GLU block near the identity",
        "within 1.0 points of the best",
    ] {
        assert!(md.contains(needle), "report.md lacks {needle:?}:\n{md}");
    }

    // track1-summary reads the real report.json back and re-chooses as the run chose.
    let text = track1_summary(&out);
    assert!(text.contains("Score over 1 runs"), "{text}");
    assert!(!text.contains("under an older rule"), "{text}");

    // `average` of phase 1's checkpoints writes one that `eval` takes; phase 1's and
    // phase 2's models do not average, and the refusal names the file.
    let checkpoints = |phase: &str| forage_train::checkpoint::list(&out.join(phase));
    let average = |files: &[PathBuf]| {
        Command::new(binary("forage-train"))
            .arg("average")
            .args(files)
            .arg("--out")
            .arg(dir.join("mean.ckpt"))
            .output()
            .expect("forage-train runs")
    };
    let averaged = average(&checkpoints("phase1"));
    assert!(
        averaged.status.success(),
        "{}",
        String::from_utf8_lossy(&averaged.stderr)
    );
    let eval = Command::new(binary("forage-train"))
        .args([
            "eval",
            "--episodes",
            "1",
            "--arenas-per-condition",
            "1",
            "--json",
        ])
        .arg("--checkpoint")
        .arg(dir.join("mean.ckpt"))
        .output()
        .expect("forage-train runs");
    assert!(
        eval.status.success(),
        "{}",
        String::from_utf8_lossy(&eval.stderr)
    );
    let mixed = [
        checkpoints("phase1")[0].clone(),
        checkpoints("phase2")[0].clone(),
    ];
    let refused = average(&mixed);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        stderr.contains(&*mixed[1].to_string_lossy()) && stderr.contains("simple-glu-norm"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// What each checkpoint of run folder `run` holds but the time it took: its settings and
/// counters (the meta less `wall_seconds`) and its weights' fingerprint, by `forage-train
/// inspect`. (Not the files' bytes: burn writes each parameter's id, drawn anew in every
/// process, into the records.)
fn checkpoint_states(run: &Path) -> Vec<(String, String)> {
    let files = forage_train::checkpoint::list(run);
    assert!(!files.is_empty(), "no checkpoints in {}", run.display());
    inspect(&files)
        .into_iter()
        .map(|mut file| {
            file["meta"]["wall_seconds"] = 0.0.into();
            (
                file["meta"].to_string(),
                file["weights_fnv1a"].as_str().unwrap().to_owned(),
            )
        })
        .collect()
}

#[test]
fn a_decision_budget_gives_the_same_run_twice_and_a_time_budget_capped_at_its_counts_again() {
    let dir = recipe_folder("decisions", SMALL);
    let run = |dir: &Path, out: &str, budget: &[&str]| {
        let output = track1_run(dir, out, budget);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "{stderr}");
        read_report(&dir.join(out))
    };
    let (first, second) = (
        run(&dir, "first", &["--decisions", "1600"]),
        run(&dir, "second", &["--decisions", "1600"]),
    );
    assert_eq!(first["budget"]["decisions"], 1600);
    // Ten minutes, its phases capped at the counts the first run's phases were given (1,000
    // and 600): each ends at its cap long before its deadline (at any speed above about 4
    // decisions/s), with its learning rate aimed at the cap from the first update, so the
    // clock touches nothing here either.
    let capped_dir = recipe_folder(
        "capped",
        &format!("{SMALL}phase1_decisions: 1000\nphase2_decisions: 600\n"),
    );
    let capped = run(&capped_dir, "out", &["--minutes", "10"]);
    let ended = |report: &serde_json::Value| {
        report["phases"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["ended"].as_str().unwrap().to_string())
            .collect::<Vec<_>>()
    };
    assert_eq!(ended(&capped), ["done", "done"], "{capped:#}");
    assert_eq!(ended(&first), ["done", "done"], "{first:#}");

    // Phase 1 gets 0.5 / (0.5 + 0.3) of the decisions and phase 2 the rest, each to the
    // end of the update that reaches its count (rollouts of 64 here).
    let decisions: Vec<u64> = first["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["decisions"].as_u64().unwrap())
        .collect();
    assert_eq!(decisions, [1024, 640], "{first:#}");

    // Nothing follows the clock: the same checkpoints, scores and weights.
    let rows = |report: &serde_json::Value| {
        report["checkpoints"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                // The whole evaluation: every condition's rates, returns and lengths, the
                // score.
                assert!(r["report"]["score"].is_number(), "{r:#}");
                (r["phase"].clone(), r["step"].clone(), r["report"].clone())
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(rows(&first), rows(&second));
    assert_eq!(rows(&first), rows(&capped), "the capped time budget");
    assert_eq!(rows(&first).len(), 4, "two checkpoints a phase");
    for phase in ["phase1", "phase2"] {
        let states = |out: &Path| checkpoint_states(&out.join(phase));
        let first = states(&dir.join("first"));
        assert!(
            first == states(&dir.join("second")),
            "{phase}'s checkpoints differ"
        );
        assert!(
            first == states(&capped_dir.join("out")),
            "{phase}'s checkpoints differ under the capped time budget"
        );
    }
    let md = std::fs::read_to_string(dir.join("first").join("report.md")).unwrap();
    assert!(md.contains("track1 --decisions 1600 --seed 5"), "{md}");
    assert!(md.contains("at the phase's share of the decisions"), "{md}");
    let md = std::fs::read_to_string(capped_dir.join("out").join("report.md")).unwrap();
    assert!(
        md.contains("at the phase's cap of decisions or its deadline, whichever"),
        "{md}"
    );
    assert!(md.contains("| 1024 | its decisions |"), "{md}");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&capped_dir);
}

#[test]
fn a_budget_too_small_for_phase_2_runs_phase_1_and_says_so() {
    // One decision: phase 1 takes it (one update), phase 2 would get none.
    let dir = recipe_folder("one-decision", SMALL);
    let output = track1_run(&dir, "out", &["--decisions", "1"]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert_phase_1_alone(&dir.join("out"), "--decisions 1 leaves it none of them");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bad_recipe_or_budget_is_refused_by_name() {
    let unknown = recipe_folder("unknown", &format!("{SMALL}phase3: three.yaml\n"));
    let output = track1(&unknown, "1");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains("recipe.yaml") && stderr.contains("phase3"),
        "{stderr}"
    );

    let held_out = recipe_folder("held", &format!("{SMALL}conditions: normal,rdk\n"));
    let stderr = String::from_utf8_lossy(&track1(&held_out, "1").stderr).to_string();
    assert!(
        stderr.contains("rdk") && stderr.contains("holds out"),
        "{stderr}"
    );

    let output = track1(&unknown, "0");
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("--minutes 0"));
    for args in [
        &["--decisions", "0"][..],
        &["--decisions", "1000", "--minutes", "5"][..],
    ] {
        let output = track1_run(&unknown, "out", args);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{args:?}");
        assert!(stderr.contains("--decisions"), "{args:?}: {stderr}");
    }
    for dir in [unknown, held_out] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn a_one_phase_recipe_trains_and_reports_phase_1_alone() {
    // phase2_share 0: phase 2's file is never read (it does not exist here).
    let one_phase = "phase1: one.yaml\nphase2: absent.yaml\narenas: 4\n\
                     checkpoints_per_phase: 2\neval_episodes: 2\neval_arenas_per_condition: 1\n\
                     phase1_share: 0.8\nphase2_share: 0\n";
    let dir = recipe_folder("one-phase", one_phase);
    // And its frames shifted, cut out, noisy and squeezed (forage_random_shift, forage_cutout
    // on 40% of them, forage_pixel_noise on 29%, forage_impulse_noise, forage_gain_jitter 0.7
    // on half), which the report
    // must own up to; 0.29 because 0.29 × 100 is 28.999999999999996 in f64 and 0.7 because
    // 1 − 0.7 is 0.30000000000000004, which the report must round.
    let noisy = phase_config("simple-norm").replace(
        "num_epoch: 1\n",
        "num_epoch: 1\n      forage_pixel_noise: 6\n      forage_pixel_noise_share: 0.29\n      \
         forage_random_shift: 3\n      forage_impulse_noise: 0.12\n      \
         forage_gain_jitter: 0.7\n      forage_gain_jitter_share: 0.5\n      \
         forage_cutout: 30\n      forage_cutout_share: 0.4\n",
    );
    std::fs::write(dir.join("one.yaml"), noisy).unwrap();
    let output = track1(&dir, "0.4");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    let (report, text) = assert_phase_1_alone(&dir.join("out"), "the recipe's phase2_share is 0");
    let phases = report["phases"].as_array().unwrap();
    assert!(!text.contains("Phase 2 starts from"), "{text}");
    for named in [
        "transformations: cutout (phase 1 sides 10 to 30 pixels on 40% of the frames;",
        "one grey uniform in [0, 255], its sides uniform in that range",
        "gain jitter (phase 1 a gain down to 0.3 on 50% of the frames;",
        "random shifts (phase 1 up to 3 pixels;",
        "additive Gaussian pixel noise (phase 1 up to σ = 6 grey levels on 29% of the frames;",
        "impulse noise (phase 1 up to 12% of the pixels;",
    ] {
        assert!(text.contains(named), "{named}: {text}");
    }
    assert_eq!(phases[0]["ppo"]["pixel_noise"], 6.0, "{phases:#?}");
    assert_eq!(phases[0]["ppo"]["pixel_noise_share"], 0.29, "{phases:#?}");
    assert_eq!(phases[0]["ppo"]["random_shift"], 3, "{phases:#?}");
    assert_eq!(phases[0]["ppo"]["impulse_noise"], 0.12, "{phases:#?}");
    assert_eq!(phases[0]["ppo"]["gain_jitter"], 0.7, "{phases:#?}");
    assert_eq!(phases[0]["ppo"]["cutout"], 30, "{phases:#?}");
    assert_eq!(phases[0]["ppo"]["cutout_share"], 0.4, "{phases:#?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn two_members_train_one_after_another_and_the_protocols_choose_among_their_ensembles() {
    let members = "phase1: one.yaml\narenas: 4\ncheckpoints_per_phase: 2\neval_episodes: 2\n\
                   eval_arenas_per_condition: 1\nphase1_share: 0.8\nphase2_share: 0\n";
    // Pixel noise, so that each member's augmentation draws are checked too.
    let noisy = phase_config("simple-norm").replace(
        "num_epoch: 1\n",
        "num_epoch: 1\n      forage_pixel_noise: 6\n",
    );
    let dir = recipe_folder("members", &format!("{members}members: 2\n"));
    std::fs::write(dir.join("one.yaml"), &noisy).unwrap();
    let output = track1_run(&dir, "out", &["--decisions", "1600"]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    let out = dir.join("out");
    let report = read_report(&out);

    // Phase 1 twice, member 2 with the next seed, each with half the decisions (800, to the
    // end of the update that reaches them: rollouts of 64).
    let phases = report["phases"].as_array().unwrap();
    let who: Vec<_> = phases
        .iter()
        .map(|p| {
            (
                p["phase"].as_u64().unwrap(),
                p["member"].as_u64().unwrap(),
                p["seed"].as_u64().unwrap(),
                p["decisions"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(who, [(1, 1, 5, 832), (1, 2, 6, 832)], "{phases:#?}");

    // Each member's checkpoints alone; the candidates are each position's ensemble.
    let alone = report["member_checkpoints"].as_array().unwrap();
    assert_eq!(alone.len(), 2);
    let candidates = report["checkpoints"].as_array().unwrap();
    assert_eq!(candidates.len(), 2, "two positions");
    for (i, ensemble) in candidates.iter().enumerate() {
        let (first, second) = (&alone[0][i], &alone[1][i]);
        assert_eq!(ensemble["path"], first["path"]);
        assert_eq!(ensemble["with"], serde_json::json!([second["path"]]));
        assert!(
            second["path"].as_str().unwrap().contains("phase1-member2"),
            "{second:#}"
        );
        assert_ne!(
            ensemble["report"], first["report"],
            "position {i}: the ensemble acts as its first member alone"
        );
        assert_ne!(
            ensemble["report"], second["report"],
            "position {i}: the ensemble acts as its second member alone"
        );
    }

    // Member 2 is the one-member run of seed 6, bit for bit: its weights and its scores.
    let single_dir = recipe_folder("member-alone", &format!("{members}members: 1\n"));
    std::fs::write(single_dir.join("one.yaml"), &noisy).unwrap();
    let single = Command::new(binary("forage-train"))
        .args(["track1", "--decisions", "800", "--seed", "6", "--quiet"])
        .arg("--recipe")
        .arg(single_dir.join("recipe.yaml"))
        .arg("--out")
        .arg(single_dir.join("out"))
        .output()
        .expect("forage-train runs");
    assert!(
        single.status.success(),
        "{}",
        String::from_utf8_lossy(&single.stderr)
    );
    let single_report = read_report(&single_dir.join("out"));
    assert!(single_report.get("member_checkpoints").is_none());
    let scores = |rows: &serde_json::Value| {
        rows.as_array()
            .unwrap()
            .iter()
            .map(|r| (r["step"].clone(), r["report"].clone()))
            .collect::<Vec<_>>()
    };
    assert_eq!(scores(&alone[1]), scores(&single_report["checkpoints"]));
    assert!(
        checkpoint_states(&out.join("phase1-member2"))
            == checkpoint_states(&single_dir.join("out").join("phase1")),
        "member 2's checkpoints differ from seed 6's run"
    );

    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "## Every ensemble: the i-th checkpoint of each of the 2 members",
        "## Each member alone",
        "the ensemble of 2 members at phase 1 step",
        " --with ",
        "Members: 2 runs of phase 1",
        "| 1 (member 2, seed 6) |",
        "phase1-member2/curves.png",
        // The members' one phase config, named once.
        "additive Gaussian pixel noise (phase 1 up to σ = 6 grey levels; each frame",
    ] {
        assert!(md.contains(needle), "report.md lacks {needle:?}:\n{md}");
    }
    assert!(out.join("phase1-member2").join("curves.png").exists());

    // track1-summary reads it back and names the ensembles.
    let text = track1_summary(&out);
    assert!(text.contains("ensemble of 2, phase 1 step"), "{text}");

    // Two members with a phase 2 are refused by name.
    let both = recipe_folder("members-phase2", &format!("{SMALL}members: 2\n"));
    let refused = track1(&both, "1");
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        stderr.contains("members: 2 with phase2_share 0.3"),
        "{stderr}"
    );
    for dir in [dir, single_dir, both] {
        let _ = std::fs::remove_dir_all(dir);
    }
}
