//! One environment interface over two transports: the arenas in this process
//! ([`InProcessEnv`]) or a `forage-sim` server over shared memory ([`IpcEnv`]). Both give the
//! same observations for the same seed and actions, so a run does not depend on which.

use std::time::Duration;

use forage_ipc::{Client, ClientBuilder, ReceivedStep};
use forage_sim::render::{RenderConfig, Renderer};
use forage_sim::{ArenaBatch, BatchConfig, StepBuffers, StepResults};

/// Why an environment failed.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The arenas could not be built.
    #[error("the arena batch: {0}")]
    ReceivedStep(#[from] forage_sim::BatchError),
    /// The renderer could not start or render.
    #[error("the renderer: {0}")]
    Render(#[from] forage_sim::render::RenderError),
    /// The batch refused a step.
    #[error("the step: {0}")]
    Step(#[from] forage_sim::StepError),
    /// No connection to the simulator.
    #[error(transparent)]
    Connect(#[from] forage_ipc::ConnectError),
    /// The simulator went away or refused a message.
    #[error(transparent)]
    Recv(#[from] forage_ipc::RecvError),
    /// Actions could not be sent.
    #[error(transparent)]
    Send(#[from] forage_ipc::SendError),
    /// A checkpoint's arena state is unreadable.
    #[error("the arena state in the checkpoint: {0}")]
    State(String),
    /// The server serves its arenas in parts; the trainer steps them all at once.
    #[error(
        "the simulator serves its arenas in {0} parts (--split); forage-train --ipc needs a \
         lock-step server (forage-sim without --split)"
    )]
    Split(usize),
}

/// What the last step left: the new observation and the step's results, one per arena.
/// On the first observation the results are zero.
pub struct Observation<'a> {
    /// `[arenas, height, width]` u8, frame-major.
    pub frames: &'a [u8],
    /// The step's per-arena results (rewards, ends of trials, conditions, distances).
    pub columns: StepResults<'a>,
}

/// N arenas stepped together, EnvPool-style: auto-reset, seed = base + arena id.
pub trait VecEnv {
    /// Arenas.
    fn num_envs(&self) -> usize;
    /// Frame `[height, width]`.
    fn frame_size(&self) -> [usize; 2];
    /// The current observation (after the last [`VecEnv::step`]).
    fn observe(&self) -> Observation<'_>;
    /// One decision per arena: `[strafe, forward, yaw]`, each in [-1, 1].
    fn step(&mut self, actions: &[[f32; 3]]) -> Result<(), EnvError>;
    /// Mean curriculum distance over the arenas (the step's distance column).
    fn curriculum_distance(&self) -> f32 {
        let distance = self.observe().columns.distance;
        distance.iter().sum::<f32>() / distance.len().max(1) as f32
    }
    /// The arenas' state as JSON, where this side owns it (in-process; over IPC the server
    /// does), for checkpoints.
    fn save_state(&self) -> Option<String> {
        None
    }
    /// Puts back a [`VecEnv::save_state`] (nothing where there is none).
    fn restore_state(&mut self, _state: &str) -> Result<(), EnvError> {
        Ok(())
    }
    /// Whether SIGINT or SIGTERM asked the run to stop (seen where a signal handler is
    /// installed: over IPC, iceoryx2's).
    fn stop_requested(&self) -> bool {
        false
    }
}

/// The arenas and their renderer in this process.
pub struct InProcessEnv {
    batch: ArenaBatch,
    renderer: Renderer,
    frames: Vec<u8>,
    out: StepBuffers,
}

impl InProcessEnv {
    /// The arenas (their poses and targets: what a scripted actor reads).
    pub fn batch(&self) -> &ArenaBatch {
        &self.batch
    }

    /// Builds the batch and renders its first observation.
    pub fn new(config: BatchConfig, render: RenderConfig) -> Result<Self, EnvError> {
        let batch = ArenaBatch::new(config)?;
        let mut renderer = Renderer::new(render, &batch)?;
        let mut frames = vec![0u8; batch.len() * renderer.frame_bytes()];
        renderer.render(&batch, &mut frames)?;
        let mut out = StepBuffers::new(batch.len());
        batch.observe(&mut out.as_outputs())?;
        Ok(InProcessEnv {
            batch,
            renderer,
            frames,
            out,
        })
    }
}

impl VecEnv for InProcessEnv {
    fn num_envs(&self) -> usize {
        self.batch.len()
    }

    fn frame_size(&self) -> [usize; 2] {
        let c = &self.batch.config().task.camera;
        [c.height as usize, c.width as usize]
    }

    fn observe(&self) -> Observation<'_> {
        Observation {
            frames: &self.frames,
            columns: self.out.columns(),
        }
    }

    fn step(&mut self, actions: &[[f32; 3]]) -> Result<(), EnvError> {
        self.batch.step(actions, &mut self.out.as_outputs())?;
        self.renderer.render(&self.batch, &mut self.frames)?;
        Ok(())
    }

    fn save_state(&self) -> Option<String> {
        Some(serde_json::to_string(&self.batch.state()).expect("arena state serialises"))
    }

    fn restore_state(&mut self, state: &str) -> Result<(), EnvError> {
        let state = serde_json::from_str(state).map_err(|e| EnvError::State(e.to_string()))?;
        self.batch.restore(state)?;
        self.batch.observe(&mut self.out.as_outputs())?;
        self.renderer.render(&self.batch, &mut self.frames)?;
        Ok(())
    }
}

/// A running `forage-sim` over shared memory: observations are read in place from the
/// loaned sample, actions written into one.
pub struct IpcEnv {
    client: Client,
    current: Option<ReceivedStep>,
    /// Latched: iceoryx2 reports a signal to one query only.
    stop: std::cell::Cell<bool>,
}

impl IpcEnv {
    /// Connects to run `run` (waiting up to `timeout`), expecting `arenas` (0: any).
    pub fn connect(run: &str, arenas: usize, timeout: Duration) -> Result<Self, EnvError> {
        let mut client = ClientBuilder::new(run)
            .expected_arenas(arenas)
            .timeout(timeout)
            .connect()?;
        if client.parts() != 1 {
            return Err(EnvError::Split(client.parts()));
        }
        let current = Some(client.recv()?);
        let env = IpcEnv {
            client,
            current,
            stop: Default::default(),
        };
        // The first query installs iceoryx2's SIGINT/SIGTERM handler.
        env.stop_requested();
        Ok(env)
    }

    /// The process id of the simulator serving this env.
    pub fn server_pid(&self) -> u32 {
        self.client.server_pid()
    }
}

impl VecEnv for IpcEnv {
    fn num_envs(&self) -> usize {
        self.client.shape().arenas
    }

    fn frame_size(&self) -> [usize; 2] {
        let s = self.client.shape();
        [s.height, s.width]
    }

    fn observe(&self) -> Observation<'_> {
        let view = self
            .current
            .as_ref()
            .expect("a batch is held between steps")
            .view();
        Observation {
            frames: view.frames,
            columns: view.columns,
        }
    }

    fn step(&mut self, actions: &[[f32; 3]]) -> Result<(), EnvError> {
        // The sample goes back to the simulator before it may render the next step into it.
        self.current = None;
        self.client.send(actions)?;
        self.current = Some(self.client.recv()?);
        Ok(())
    }

    fn stop_requested(&self) -> bool {
        if !self.stop.get() && self.client.termination_requested() {
            self.stop.set(true);
        }
        self.stop.get()
    }
}
