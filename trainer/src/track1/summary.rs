//! `forage-train track1-summary RUN...`: the recipe's result over several runs (one per seed),
//! read back from their `report.json`: each run's two chosen checkpoints, then the mean and
//! spread of each protocol's score and the best run's worst condition.
//!
//! The checkpoints are chosen again by the current [`choose`] with each run's own recipe, so
//! runs written under an older rule are compared under one; where the choice differs from the
//! one the run's `report.md` made, the table says so.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::{choose, pct, Evaluated, Protocol, Track1Error, Track1Report};
use crate::eval::EvalReport;

impl Track1Report {
    /// Reads a run's `report.json`: `path` is the run folder or the file itself.
    pub fn load(path: &Path) -> Result<Track1Report, Track1Error> {
        let file = if path.is_dir() {
            path.join("report.json")
        } else {
            path.to_path_buf()
        };
        let text = std::fs::read_to_string(&file).map_err(|source| Track1Error::Io {
            path: file.clone(),
            source,
        })?;
        let report: Track1Report =
            serde_json::from_str(&text).map_err(|e| Track1Error::Report {
                path: file.clone(),
                why: format!("{e}: expected the report.json that forage-train track1 writes"),
            })?;
        let recorded = [report.chosen_training_pair.0, report.chosen_leaderboard.0];
        if report.checkpoints.is_empty() || recorded.iter().any(|&i| i >= report.checkpoints.len())
        {
            return Err(Track1Error::Report {
                path: file,
                why: format!(
                    "{} checkpoints and chosen indices {recorded:?}: expected at least one \
                     checkpoint and indices among them",
                    report.checkpoints.len()
                ),
            });
        }
        Ok(report)
    }

    /// The checkpoint `protocol` chooses by the current rule, with its harsh-look evaluation
    /// where the run made one of it (it made one for each checkpoint it chose).
    fn rechosen(&self, protocol: Protocol) -> (usize, Option<&EvalReport>) {
        let index = choose(&self.checkpoints, protocol, self.recipe.pair_tolerance)
            .expect("load refuses a report without checkpoints");
        let harsh = [&self.chosen_training_pair, &self.chosen_leaderboard]
            .into_iter()
            .find(|(i, _)| *i == index)
            .map(|(_, report)| report);
        (index, harsh)
    }

    /// The index the run's own report chose for `protocol`.
    fn recorded(&self, protocol: Protocol) -> usize {
        match protocol {
            Protocol::TrainingPair => self.chosen_training_pair.0,
            Protocol::Leaderboard => self.chosen_leaderboard.0,
        }
    }
}

/// Mean and sample standard deviation (0 for one value).
fn mean_sd(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 {
        values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

fn checkpoint_label(row: &Evaluated) -> String {
    let ensemble = match row.with.len() {
        0 => String::new(),
        others => format!("ensemble of {}, ", others + 1),
    };
    format!(
        "{ensemble}phase {} step {} (min {:.1})",
        row.phase, row.step, row.minutes
    )
}

/// The markdown table over `runs` (each a run folder or report path, and its report).
/// Panics on no runs.
pub fn summary(runs: &[(PathBuf, Track1Report)]) -> String {
    assert!(!runs.is_empty(), "a summary of no runs");
    let mut s = String::new();
    let mut notes = Vec::new();
    let mut scores: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    let protocols = [Protocol::TrainingPair, Protocol::Leaderboard];
    for (protocol, scores) in protocols.iter().zip(&mut scores) {
        let _ = writeln!(
            s,
            "### {}\n\n| run | seed | minutes | decisions | checkpoint | normal | fog | clutter \
             | contrast | rdk | ASR | MSR | score | harsh look |\n| --- | ---: | ---: | ---: | --- \
             | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
            protocol.label()
        );
        for (path, run) in runs {
            let (index, harsh) = run.rechosen(*protocol);
            let row = &run.checkpoints[index];
            let recorded = run.recorded(*protocol);
            if recorded != index {
                let old = &run.checkpoints[recorded];
                notes.push(format!(
                    "- {}: its report.md chose {} for protocol {} under an older rule (score \
                     {:.3}).",
                    path.display(),
                    checkpoint_label(old),
                    protocol.letter(),
                    old.report.track1.score
                ));
            }
            let t = &row.report.track1;
            let _ = write!(
                s,
                "| {} | {} | {:.1} | {} | {}{} |",
                path.display(),
                run.seed,
                run.wall_seconds / 60.0,
                run.phases.iter().map(|p| p.decisions).sum::<u64>(),
                checkpoint_label(row),
                if recorded != index { " *" } else { "" },
            );
            for c in &row.report.conditions {
                let _ = write!(s, " {} |", pct(c.success_rate));
            }
            let _ = writeln!(
                s,
                " {} | {} {} | {:.3} | {} |",
                pct(t.overall_rate),
                pct(t.min_rate),
                t.worst_condition,
                t.score,
                harsh.map_or("not measured".into(), |h| format!("{:.3}", h.track1.score)),
            );
            scores.push(t.score);
        }
        let (mean, sd) = mean_sd(scores);
        let (lo, hi) = scores
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            });
        let _ = writeln!(
            s,
            "\nScore over {} runs: mean **{mean:.3}**, standard deviation {sd:.3}, range \
             {lo:.3}–{hi:.3}.\n",
            scores.len()
        );
    }
    let best = runs
        .iter()
        .map(|(path, run)| {
            (
                path,
                run,
                &run.checkpoints[run.rechosen(Protocol::Leaderboard).0],
            )
        })
        .max_by(|a, b| a.2.report.track1.score.total_cmp(&b.2.report.track1.score))
        .expect("at least one run");
    let _ = writeln!(
        s,
        "Best run by protocol (b): {} (seed {}), score {:.3}, worst condition {} at {}.",
        best.0.display(),
        best.1.seed,
        best.2.report.track1.score,
        best.2.report.track1.worst_condition,
        pct(best.2.report.track1.min_rate)
    );
    if !notes.is_empty() {
        let _ = writeln!(
            s,
            "\n\\* chosen again by the current rules (protocol (a): the earliest checkpoint \
             within the recipe's pair_tolerance of the best normal + fog success):\n{}",
            notes.join("\n")
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::super::tests::row;
    use super::*;

    fn run(seed: u64, rows: Vec<Evaluated>, recorded: [usize; 2]) -> Track1Report {
        let harsh = |i: usize| rows[i].report.clone();
        Track1Report {
            budget: super::super::Budget::Minutes(60.0),
            wall_seconds: 3420.0,
            seed,
            recipe: Default::default(),
            cores: 2,
            phases: Vec::new(),
            phase2_skipped: None,
            eval_seconds: 8.0,
            member_checkpoints: Vec::new(),
            chosen_training_pair: (recorded[0], harsh(recorded[0])),
            chosen_leaderboard: (recorded[1], harsh(recorded[1])),
            checkpoints: rows,
        }
    }

    #[test]
    fn the_summary_rechooses_by_the_current_rule_and_says_where_it_differs() {
        let seed1 = run(
            1,
            vec![
                row(1, [1.0, 1.0, 0.9, 0.6, 0.6], [-7.0, -7.0]),
                row(2, [1.0, 1.0, 0.9, 0.2, 0.2], [-5.0, -5.0]),
            ],
            // An older rule's (a): the later, higher-return checkpoint.
            [1, 0],
        );
        let seed2 = run(
            2,
            vec![
                row(1, [0.5, 0.5, 0.5, 0.4, 0.4], [-9.0, -9.0]),
                row(2, [1.0, 1.0, 1.0, 0.8, 0.8], [-5.0, -5.0]),
            ],
            [1, 1],
        );
        let text = summary(&[("runs/s1".into(), seed1), ("runs/s2".into(), seed2)]);
        // (a): seed 1's step 1 (0.5·0.82 + 0.5·0.6 = 0.71), seed 2's step 2 (0.5·0.92 + 0.4 = 0.86).
        assert!(
            text.contains("mean **0.785**, standard deviation 0.106, range 0.710–0.860"),
            "{text}"
        );
        assert!(text.contains("phase 1 step 1 (min 1.0) *"), "{text}");
        assert!(
            text.contains("runs/s1: its report.md chose phase 1 step 2 (min 2.0)"),
            "{text}"
        );
        assert!(text.contains("Best run by protocol (b): runs/s2 (seed 2), score 0.860"));
        // Both chosen checkpoints of seed 1 were evaluated under the harsh look by the run.
        assert!(!text.contains("not measured"), "{text}");
    }

    #[test]
    fn a_report_that_is_not_one_is_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("forage-summary-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("report.json");
        std::fs::write(&file, "{\"seed\": 1}").unwrap();
        let why = Track1Report::load(&dir).unwrap_err().to_string();
        assert!(
            why.contains("report.json") && why.contains("expected the report.json"),
            "{why}"
        );
        let mut bad = run(1, vec![row(1, [1.0; 5], [0.0, 0.0])], [0, 0]);
        bad.chosen_leaderboard.0 = 3;
        std::fs::write(&file, serde_json::to_string(&bad).unwrap()).unwrap();
        let why = Track1Report::load(&file).unwrap_err().to_string();
        assert!(why.contains("indices [0, 3]"), "{why}");
        let good = run(1, vec![row(1, [1.0; 5], [0.0, 0.0])], [0, 0]);
        std::fs::write(&file, serde_json::to_string(&good).unwrap()).unwrap();
        assert_eq!(Track1Report::load(&dir).unwrap().checkpoints.len(), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
