//! A training run from its first update to its end: PPO iterations until the run's length,
//! a deadline or a signal; each update logged (`progress.csv`, TensorBoard, a progress bar or
//! line) and the run checkpointed on schedule. Over IPC a simulator that dies is waited for,
//! its partial rollout dropped, and the run goes on with the next one. `forage-train` and
//! each phase of `forage-train track1` run through [`run`].

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use burn::tensor::backend::AutodiffBackend;
use forage_ipc::RecvError;
use indicatif::{ProgressBar, ProgressStyle};

use crate::checkpoint::{self, CheckpointError};
use crate::env::{EnvError, IpcEnv, VecEnv};
use crate::tensorboard::EventWriter;
use crate::train::{IterationStats, TrainError, Trainer};

/// When checkpoints are written; the run's last update always writes one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CheckpointSchedule {
    /// Every this many decisions, at least 1 (counted from step 0, so a resumed run keeps
    /// its grid).
    Every(u64),
    /// This many over the run, at least 1, evenly: in time towards the deadline when there
    /// is one (or in decisions towards the run's decision cap, when that is further
    /// along), in decisions towards `max_steps` otherwise.
    Evenly(u32),
}

/// How a run goes.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Run folder: `progress.csv`, TensorBoard event files, `checkpoints/`.
    pub out: PathBuf,
    /// When to checkpoint. Default every 20,000 decisions.
    pub checkpoints: CheckpointSchedule,
    /// How many of the newest checkpoints are kept (0: all). Default 5.
    pub keep_checkpoints: usize,
    /// Stop before this instant, with a checkpoint: after the last update that the run's
    /// speed so far says ends before it. After every update the learning rate's schedule is
    /// re-aimed at it: `max_steps` becomes the decisions so far plus what that speed gives in
    /// the time left, so a linear schedule falls to 0 at the deadline whatever the
    /// machine's speed. Default none.
    pub deadline: Option<Instant>,
    /// End the run after the update that reaches this many decisions (counted as
    /// `trainer.step`, so a resumed run counts its earlier ones), also before a deadline:
    /// whichever comes first ends it. The learning rate's schedule is aimed at the earlier
    /// of the two, and [`CheckpointSchedule::Evenly`] follows whichever is further along.
    /// Without a deadline it caps `max_steps`. Default none.
    pub decision_cap: Option<u64>,
    /// Over IPC: the run name and how long to wait for a new simulator when the one serving
    /// dies or shuts down. Default none: the loss ends the run with its error.
    pub reconnect: Option<(String, Duration)>,
    /// Append to the folder's `progress.csv` (a resumed run). Default false.
    pub append: bool,
    /// A line per update instead of a progress bar (also without a terminal). Default false.
    pub quiet: bool,
    /// Starts every log line. Default `forage-train`.
    pub label: String,
}

impl RunOptions {
    /// The defaults, writing into `out`.
    pub fn new(out: impl Into<PathBuf>) -> Self {
        RunOptions {
            out: out.into(),
            checkpoints: CheckpointSchedule::Every(20_000),
            keep_checkpoints: 5,
            deadline: None,
            decision_cap: None,
            reconnect: None,
            append: false,
            quiet: false,
            label: "forage-train".into(),
        }
    }
}

/// How a run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunEnd {
    /// It reached `max_steps` (or its decision cap).
    Done,
    /// Its deadline came.
    Deadline,
    /// A signal stopped it.
    Stopped,
}

/// Why a run stopped early.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A checkpoint schedule of 0 decisions or 0 checkpoints.
    #[error("a checkpoint schedule of {0:?}: expected at least 1")]
    Schedule(CheckpointSchedule),
    /// An update failed.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// A checkpoint could not be written.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// A log file could not be opened or written.
    #[error("{path}: {source}")]
    Log {
        /// The file or folder.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// `progress.csv` could not be written.
    #[error("{path}: {source}")]
    Csv {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: csv::Error,
    },
    /// The simulator died and none came back in time.
    #[error("reconnecting to forage-sim on run {run:?} (checkpoint {} written): {source}", checkpoint.display())]
    Reconnect {
        /// The run name waited on.
        run: String,
        /// The checkpoint written before giving up.
        checkpoint: PathBuf,
        /// Why no simulator was reached.
        source: EnvError,
    },
}

/// The `progress.csv` and TensorBoard writers of a run folder.
struct Logs {
    csv: csv::Writer<std::fs::File>,
    csv_path: PathBuf,
    events: EventWriter,
}

impl Logs {
    fn open(out: &Path, append: bool) -> Result<Logs, RunError> {
        std::fs::create_dir_all(out).map_err(log_error(out))?;
        let csv_path = out.join("progress.csv");
        let append = append && csv_path.exists();
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(append)
            .write(true)
            .truncate(!append)
            .open(&csv_path)
            .map_err(log_error(&csv_path))?;
        let csv = csv::WriterBuilder::new()
            .has_headers(!append)
            .from_writer(file);
        let events = EventWriter::create(out).map_err(log_error(out))?;
        Ok(Logs {
            csv,
            csv_path,
            events,
        })
    }

    fn write(&mut self, stats: &IterationStats) -> Result<(), RunError> {
        self.csv.serialize(stats).map_err(|source| RunError::Csv {
            path: self.csv_path.clone(),
            source,
        })?;
        self.csv.flush().map_err(log_error(&self.csv_path))?;
        self.events
            .scalars(stats.step, &stats.scalars())
            .map_err(log_error(self.events.path()))
    }
}

/// The error of a failed write to the log file `path`.
fn log_error(path: &Path) -> impl FnOnce(std::io::Error) -> RunError {
    let path = path.to_path_buf();
    move |source| RunError::Log { path, source }
}

/// Which update is due a checkpoint.
struct Due {
    schedule: CheckpointSchedule,
    started: Instant,
    first_step: u64,
    /// Towards a deadline, the decision count that also ends the run, if any.
    cap: Option<u64>,
    next: u64,
}

/// The first multiple of `every` after `step`.
fn next_multiple(step: u64, every: u64) -> u64 {
    (step / every + 1) * every
}

impl Due {
    fn new(schedule: CheckpointSchedule, step: u64, started: Instant, cap: Option<u64>) -> Due {
        let next = match schedule {
            CheckpointSchedule::Every(every) => next_multiple(step, every),
            CheckpointSchedule::Evenly(_) => 1,
        };
        Due {
            schedule,
            started,
            first_step: step,
            cap,
            next,
        }
    }

    /// Whether the update that reached `step` at `now` writes a checkpoint (and moves the
    /// mark past it: an update that spans several marks writes one checkpoint).
    fn now(&mut self, step: u64, max_steps: u64, deadline: Option<Instant>, now: Instant) -> bool {
        match self.schedule {
            CheckpointSchedule::Every(every) => {
                let reached = step >= self.next;
                if reached {
                    self.next = next_multiple(step, every);
                }
                reached
            }
            CheckpointSchedule::Evenly(n) => {
                let by_decisions = |end: u64| {
                    let whole = end.saturating_sub(self.first_step).max(1);
                    step.saturating_sub(self.first_step) as f64 / whole as f64
                };
                let done = match deadline {
                    Some(deadline) => {
                        let whole = deadline.saturating_duration_since(self.started);
                        let by_time = now.saturating_duration_since(self.started).as_secs_f64()
                            / whole.as_secs_f64().max(1e-9);
                        // The run ends at whichever comes first, so its marks follow
                        // whichever is further along.
                        self.cap
                            .map_or(by_time, |cap| by_time.max(by_decisions(cap)))
                    }
                    None => by_decisions(max_steps),
                };
                let marks = done * f64::from(n);
                let reached = marks >= self.next as f64;
                if reached {
                    self.next = marks.floor() as u64 + 1;
                }
                reached
            }
        }
    }
}

/// The update's line: speed, learning and the curriculum.
pub fn progress_line(s: &IterationStats) -> String {
    format!(
        "{:.0} steps/s | return {:.2} | success {:.0}% | d {:.2} | kl {:.4} | ev {:.2}",
        s.steps_per_second,
        s.mean_return,
        s.success_rate * 100.0,
        s.curriculum_distance,
        s.approx_kl,
        s.explained_variance
    )
}

/// Trains `trainer` on `env` until its `max_steps`, the deadline or a signal.
pub fn run<B: AutodiffBackend>(
    trainer: &mut Trainer<B>,
    env: &mut Box<dyn VecEnv>,
    options: &RunOptions,
) -> Result<RunEnd, RunError> {
    let RunOptions {
        out,
        deadline,
        label,
        ..
    } = options;
    if matches!(
        options.checkpoints,
        CheckpointSchedule::Every(0) | CheckpointSchedule::Evenly(0)
    ) {
        return Err(RunError::Schedule(options.checkpoints));
    }
    let mut logs = Logs::open(out, options.append)?;
    let started = Instant::now();
    let first_step = trainer.step;
    let cap = options.decision_cap;
    if deadline.is_some() {
        // Until the first update has measured the speed, the schedule is aimed at the cap,
        // or stands at its start.
        trainer.ppo.max_steps = cap.unwrap_or(u64::MAX / 2);
    } else if let Some(cap) = cap {
        trainer.ppo.max_steps = trainer.ppo.max_steps.min(cap);
    }
    let quiet = options.quiet || !std::io::IsTerminal::is_terminal(&std::io::stderr());
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(trainer.ppo.max_steps)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} {elapsed_precise} {msg}")
            .expect("a valid template"),
    );
    bar.set_position(trainer.step);
    let mut due = Due::new(options.checkpoints, trainer.step, started, cap);
    if trainer.step >= trainer.ppo.max_steps {
        return Ok(RunEnd::Done);
    }
    loop {
        let stats = match trainer.iterate(env.as_mut()) {
            Ok(stats) => stats,
            Err(TrainError::Env(EnvError::Recv(
                lost @ (RecvError::ServerGone { .. } | RecvError::ServerStopped { .. }),
            ))) if options.reconnect.is_some() => {
                let (run, timeout) = options.reconnect.as_ref().expect("matched above");
                bar.suspend(|| {
                    eprintln!(
                        "{label}: {lost} at step {}; its partial rollout is dropped; waiting up to {} s for a new simulator on run {run:?}",
                        trainer.step,
                        timeout.as_secs()
                    )
                });
                // The same arena count as before, or the same refusal as at the start.
                let ipc = match IpcEnv::connect(run, env.num_envs(), *timeout) {
                    Ok(ipc) => ipc,
                    Err(source) => {
                        // Nothing since the last update is lost: it is written first.
                        let checkpoint = checkpoint::path_for(out, trainer.step);
                        trainer.save(&checkpoint, None)?;
                        return Err(RunError::Reconnect {
                            run: run.clone(),
                            checkpoint,
                            source,
                        });
                    }
                };
                bar.suspend(|| {
                    eprintln!(
                        "{label}: reconnected to the simulator (pid {}); training on from step {}",
                        ipc.server_pid(),
                        trainer.step
                    )
                });
                *env = Box::new(ipc);
                continue;
            }
            // A signal during a wait on the simulator: the rollout so far is dropped, the
            // state before it kept.
            Err(TrainError::Env(EnvError::Recv(RecvError::Terminated))) => {
                trainer.save(&checkpoint::path_for(out, trainer.step), env.save_state())?;
                bar.abandon();
                eprintln!(
                    "{label}: stopped by a signal at step {}; checkpoint written",
                    trainer.step
                );
                return Ok(RunEnd::Stopped);
            }
            Err(e) => return Err(e.into()),
        };
        logs.write(&stats)?;
        // Whether the next update, at this run's speed, would end past the deadline.
        let mut out_of_time = false;
        if let Some(deadline) = deadline {
            let rate = (trainer.step - first_step) as f64 / started.elapsed().as_secs_f64();
            let left = deadline
                .saturating_duration_since(Instant::now())
                .as_secs_f64();
            let reachable = (rate * left) as u64;
            out_of_time = reachable < trainer.ppo.buffer_size as u64;
            trainer.ppo.max_steps = (trainer.step + reachable).min(cap.unwrap_or(u64::MAX));
            bar.set_length(trainer.ppo.max_steps);
        }
        let line = progress_line(&stats);
        bar.set_position(stats.step.min(trainer.ppo.max_steps));
        bar.set_message(line.clone());
        if quiet {
            eprintln!("{label}: step {} {line}", stats.step);
        }
        // A run that reaches its cap with the deadline also near ended at its cap.
        let end = if env.stop_requested() {
            Some(RunEnd::Stopped)
        } else if cap.is_some_and(|cap| trainer.step >= cap) {
            Some(RunEnd::Done)
        } else if out_of_time {
            Some(RunEnd::Deadline)
        } else if trainer.step >= trainer.ppo.max_steps {
            Some(RunEnd::Done)
        } else {
            None
        };
        let now = Instant::now();
        if due.now(trainer.step, trainer.ppo.max_steps, *deadline, now) || end.is_some() {
            trainer.save(&checkpoint::path_for(out, trainer.step), env.save_state())?;
            checkpoint::prune(out, options.keep_checkpoints);
        }
        match end {
            Some(RunEnd::Stopped) => {
                bar.abandon();
                eprintln!(
                    "{label}: stopped by a signal at step {}; checkpoint written",
                    trainer.step
                );
                return Ok(RunEnd::Stopped);
            }
            Some(end) => {
                bar.finish();
                return Ok(end);
            }
            None => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_n_decisions_keeps_the_grid_from_step_zero() {
        let t = Instant::now();
        let mut due = Due::new(CheckpointSchedule::Every(100), 250, t, None);
        assert!(!due.now(290, 1000, None, t));
        assert!(due.now(300, 1000, None, t));
        assert!(!due.now(364, 1000, None, t));
        assert!(due.now(428, 1000, None, t), "past 400");
        assert!(due.now(500, 1000, None, t));
    }

    #[test]
    fn evenly_over_decisions_marks_each_nth_of_the_run() {
        let t = Instant::now();
        let mut due = Due::new(CheckpointSchedule::Evenly(4), 0, t, None);
        let marks: Vec<u64> = (1..=20)
            .map(|i| i * 50)
            .filter(|&s| due.now(s, 1000, None, t))
            .collect();
        assert_eq!(marks, [250, 500, 750, 1000]);
        // An update that spans two marks writes one checkpoint, and the next waits for
        // the next mark.
        let mut due = Due::new(CheckpointSchedule::Evenly(4), 0, t, None);
        assert!(due.now(600, 1000, None, t));
        assert!(!due.now(700, 1000, None, t));
        assert!(due.now(750, 1000, None, t));
    }

    #[test]
    fn evenly_towards_a_deadline_counts_time() {
        let t = Instant::now();
        let deadline = t + Duration::from_secs(200);
        let mut due = Due::new(CheckpointSchedule::Evenly(2), 0, t, None);
        let at = |s: u64| t + Duration::from_secs(s);
        assert!(
            !due.now(1_000_000, 10, Some(deadline), at(99)),
            "decisions do not count"
        );
        assert!(due.now(1, 10, Some(deadline), at(100)));
        assert!(!due.now(2, 10, Some(deadline), at(150)));
        assert!(due.now(3, 10, Some(deadline), at(200)));
    }

    #[test]
    fn evenly_towards_a_deadline_and_a_cap_follows_whichever_is_further_along() {
        let t = Instant::now();
        let deadline = t + Duration::from_secs(200);
        let at = |s: u64| t + Duration::from_secs(s);
        // Counted from the run's first step, 1,000 here, to the cap of 2,000.
        let mut due = Due::new(CheckpointSchedule::Evenly(4), 1_000, t, Some(2_000));
        assert!(
            !due.now(1_200, 10, Some(deadline), at(10)),
            "a fifth, in decisions"
        );
        assert!(
            due.now(1_250, 10, Some(deadline), at(11)),
            "a quarter, in decisions"
        );
        // The run slows down: time overtakes the decisions.
        assert!(!due.now(1_300, 10, Some(deadline), at(99)));
        assert!(due.now(1_310, 10, Some(deadline), at(100)), "half the time");
        assert!(
            due.now(1_750, 10, Some(deadline), at(101)),
            "three quarters, in decisions"
        );
        assert!(due.now(2_000, 10, Some(deadline), at(102)), "the cap");
    }
}
