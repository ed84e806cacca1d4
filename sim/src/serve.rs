//! The simulator as a shared-memory server: its arenas stepped and rendered straight into the
//! loaned samples of a [`forage_ipc::Server`], one client after another.
//!
//! `forage-sim [--envs N]` parses its flags into a [`ServeConfig`] and calls [`serve`]; a test
//! or another program can run the same loop on a thread of its own.
//!
//! ```no_run
//! use forage_sim::serve::{serve, ServeConfig};
//! let summary = serve(&ServeConfig { arenas: 16, run: "mine".into(), ..ServeConfig::default() })?;
//! println!("{} decisions served", summary.decisions);
//! # Ok::<(), forage_sim::serve::ServeLoopError>(())
//! ```

use std::time::{Duration, Instant};

use forage_ipc::{ServeError, ServerBuilder, ServerCreateError, Shape, StepSlots};

use crate::render::{RenderConfig, RenderError, Renderer};
use crate::{ArenaBatch, BatchConfig, BatchError, ConditionSchedule, CurriculumMode, StepError};

/// What [`serve`] serves. Every field's default is the `forage-sim` flag's.
#[derive(Clone, Debug)]
pub struct ServeConfig {
    /// Arenas. Default 64.
    pub arenas: usize,
    /// ReceivedStep seed (arena i gets seed + i). Default 0.
    pub seed: u64,
    /// The arenas' conditions. Default: all normal.
    pub conditions: ConditionSchedule,
    /// The target distance: grown by the training curriculum, or fixed (evaluation).
    /// Default [`CurriculumMode::default`] (training).
    pub curriculum: CurriculumMode,
    /// Run name: the services are `forage/<run>/...`. Default `forage`.
    pub run: String,
    /// Physics threads. Default 1.
    pub threads: usize,
    /// Poll instead of sleeping on events. Default false.
    pub spin: bool,
    /// The renderer (backend, threads, perturbations' look). Default: [`RenderConfig`]'s.
    pub render: RenderConfig,
    /// Parts the arenas are served in, taking turns (1: lock-step). Default 1.
    pub parts: usize,
    /// Stop after this many batch steps of all arenas, all clients together (0: serve until
    /// SIGINT/SIGTERM). Default 0.
    pub max_steps: u64,
    /// Progress lines on stderr every 5 s, and a line per client. Default true.
    pub progress: bool,
}

impl Default for ServeConfig {
    fn default() -> Self {
        ServeConfig {
            arenas: 64,
            seed: 0,
            conditions: ConditionSchedule::default(),
            curriculum: CurriculumMode::default(),
            run: "forage".into(),
            threads: 1,
            spin: false,
            render: RenderConfig::default(),
            parts: 1,
            max_steps: 0,
            progress: true,
        }
    }
}

/// Why [`serve`] stopped short.
#[derive(Debug, thiserror::Error)]
pub enum ServeLoopError {
    /// `parts` does not divide `arenas`.
    #[error(
        "--split {parts} does not divide --envs {arenas}: expected a part count of 1 or more \
         that divides the arena count"
    )]
    Parts {
        /// Parts asked for.
        parts: usize,
        /// Arenas.
        arenas: usize,
    },
    /// The arenas could not be built.
    #[error("the arena batch: {0}")]
    ReceivedStep(#[from] BatchError),
    /// The renderer could not start or render.
    #[error("the renderer: {0}")]
    Render(#[from] RenderError),
    /// The services could not be created.
    #[error(transparent)]
    Create(#[from] ServerCreateError),
    /// Shared memory failed while serving.
    #[error("serving: {0}")]
    Serve(#[from] ServeError),
    /// A step failed for another reason than a client's bad action.
    #[error("the step: {0}")]
    Step(#[from] StepError),
}

/// What a [`serve`] that ended cleanly did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ServeSummary {
    /// Clients served.
    pub clients: u64,
    /// Decisions stepped, all arenas and clients together.
    pub decisions: u64,
}

/// One part of the served arenas: its batch and its renderer (lock-step has one part).
struct Part {
    batch: ArenaBatch,
    renderer: Renderer,
}

/// Why a part's step failed.
enum PartError {
    Step(StepError),
    Render(RenderError),
}

impl Part {
    /// Writes this part's first observation: its columns and its current frames.
    fn observe(&mut self, slots: &mut StepSlots) -> Result<(), PartError> {
        self.batch
            .observe(&mut slots.columns)
            .map_err(PartError::Step)?;
        self.renderer
            .render(&self.batch, slots.frames)
            .map_err(PartError::Render)
    }

    /// Steps the part with `actions` and renders the result, all straight into `slots`; with
    /// `final_frames`, the view each ended trial ended on goes into the final-frames section
    /// first (a render of the part, before the ended arenas start their next trials).
    fn step(
        &mut self,
        actions: &[[f32; 3]],
        slots: &mut StepSlots,
        final_frames: bool,
    ) -> Result<(), PartError> {
        let ended = self
            .batch
            .step_holding_ends(actions, &mut slots.columns)
            .map_err(PartError::Step)?;
        if ended && final_frames {
            self.renderer
                .render(&self.batch, slots.final_frames)
                .map_err(PartError::Render)?;
        }
        self.batch.start_held_trials(&mut slots.columns);
        self.renderer
            .render(&self.batch, slots.frames)
            .map_err(PartError::Render)
    }
}

impl From<PartError> for ServeLoopError {
    fn from(e: PartError) -> Self {
        match e {
            PartError::Step(e) => ServeLoopError::Step(e),
            PartError::Render(e) => ServeLoopError::Render(e),
        }
    }
}

/// The run's arenas in `config.parts` parts, arena ids (and so seeds, maps and conditions) as
/// in one batch of all of them; the renderers share one device.
fn parts(config: &ServeConfig) -> Result<Vec<Part>, ServeLoopError> {
    if config.parts == 0 || !config.arenas.is_multiple_of(config.parts) {
        return Err(ServeLoopError::Parts {
            parts: config.parts,
            arenas: config.arenas,
        });
    }
    let size = config.arenas / config.parts;
    let mut parts: Vec<Part> = Vec::with_capacity(config.parts);
    for p in 0..config.parts {
        let batch = ArenaBatch::new(BatchConfig {
            num_arenas: size,
            first_arena: p * size,
            seed: config.seed,
            conditions: config.conditions.clone(),
            curriculum: config.curriculum.clone(),
            threads: config.threads,
            ..BatchConfig::default()
        })?;
        let renderer = match parts.first() {
            Some(first) => first.renderer.beside(config.render.clone(), &batch),
            None => Renderer::new(config.render.clone(), &batch),
        }?;
        parts.push(Part { batch, renderer });
    }
    Ok(parts)
}

/// Serves clients one after another until SIGINT/SIGTERM or `max_steps`, then says goodbye.
/// A client that leaves, dies or sends a bad message is logged and the next one served.
pub fn serve(config: &ServeConfig) -> Result<ServeSummary, ServeLoopError> {
    let mut parts = parts(config)?;
    let camera = &parts[0].batch.config().task.camera;
    let shape = Shape {
        arenas: config.arenas,
        height: camera.height as usize,
        width: camera.width as usize,
    };
    let mut server = ServerBuilder::new(&config.run, shape)
        .spin(config.spin)
        .split(config.parts)
        .create()?;
    let log = |line: String| {
        if config.progress {
            eprintln!("forage-sim: {line}");
        }
    };
    let info = parts[0].renderer.info();
    eprintln!(
        "forage-sim: serving {} arenas{} on run {:?} (renderer: {}, {}); waiting for a client",
        config.arenas,
        if config.parts > 1 {
            format!(
                " in {} parts of {}",
                config.parts,
                config.arenas / config.parts
            )
        } else {
            String::new()
        },
        config.run,
        info.renderer,
        info.adapter
    );
    let part_arenas = (config.arenas / config.parts) as u64;
    let mut summary = ServeSummary {
        clients: 0,
        decisions: 0,
    };
    // Messages that name nobody to answer (garbage, strangers) are logged as they come.
    let log_ignored = |server: &mut forage_ipc::Server| {
        if let Some(ignored) = server.take_ignored() {
            eprintln!("forage-sim: {ignored}");
        }
    };
    loop {
        let accepted = server.accept();
        log_ignored(&mut server);
        let pid = match accepted {
            Ok(pid) => pid,
            Err(ServeError::Terminated) => break,
            Err(e) => return Err(e.into()),
        };
        summary.clients += 1;
        eprintln!("forage-sim: client {pid} connected");
        // The first observation of every part: the batch as it stands.
        for (p, part) in parts.iter_mut().enumerate() {
            server.publish(p, |slots| part.observe(slots))??;
        }
        let mut window = (Instant::now(), 0u64);
        loop {
            let received = server.recv_actions();
            log_ignored(&mut server);
            let actions = match received {
                Ok(a) => a,
                Err(ServeError::Terminated) => {
                    server.say_goodbye();
                    return Ok(summary);
                }
                Err(e @ (ServeError::ClientGone { .. } | ServeError::ClientRefused { .. })) => {
                    eprintln!("forage-sim: {e}; waiting for another client");
                    break;
                }
                Err(e) => return Err(e.into()),
            };
            let p = actions.part();
            let part = &mut parts[p];
            let final_frames = server.wants_final_frames();
            let stepped =
                server.publish(p, |slots| part.step(actions.actions(), slots, final_frames))?;
            drop(actions);
            match stepped {
                Ok(()) => {}
                // A bad action changes nothing (the batch checks all before it steps any):
                // the client is told and the next one served.
                Err(PartError::Step(StepError::NonFiniteAction { arena, .. })) => {
                    let refusal = server.refuse_actions(p * part_arenas as usize + arena)?;
                    eprintln!("forage-sim: {refusal}; waiting for another client");
                    break;
                }
                Err(e) => return Err(e.into()),
            }
            summary.decisions += part_arenas;
            window.1 += part_arenas;
            let elapsed = window.0.elapsed();
            if elapsed >= Duration::from_secs(5) {
                log(format!(
                    "step {} of client {pid}, {:.0} decisions/s",
                    server.step(),
                    window.1 as f64 / elapsed.as_secs_f64()
                ));
                window = (Instant::now(), 0);
            }
            if config.max_steps > 0 && summary.decisions >= config.max_steps * config.arenas as u64
            {
                server.say_goodbye();
                return Ok(summary);
            }
        }
    }
    server.say_goodbye();
    Ok(summary)
}
