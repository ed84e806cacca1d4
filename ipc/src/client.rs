//! The client's side: reads each step's frames and results in place from shared memory and
//! writes its actions into a loaned sample.

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;

use crate::channel::{
    self, failed, node, wait_for, Ipc, IpcFailure, Listener, Notifier, Publisher, Services,
    Subscriber, WaitEnd, CLIENT_ROLE, SERVER_ROLE,
};
use crate::protocol::{
    ActionLayout, Header, MessageKind, RejectReason, Shape, StepLayout, StepView, ACTION_DIMS,
    ALIGN, MAGIC, PROTOCOL_VERSION,
};

/// Why a client could not connect.
#[derive(Debug, thiserror::Error)]
pub enum ConnectError {
    /// The run name cannot name services.
    #[error(transparent)]
    RunName(#[from] channel::RunNameError),
    /// No simulator answered in time.
    #[error(
        "no simulator answered on run {run:?} within {waited:?}: start one with \
         `forage-sim serve --run {run}` (or pass the same --run to both)"
    )]
    NoServer {
        /// The run.
        run: String,
        /// How long the client waited.
        waited: Duration,
    },
    /// The simulator speaks another protocol version.
    #[error("the simulator speaks protocol version {server}, this client version {client}")]
    Version {
        /// The server's version.
        server: u32,
        /// Ours.
        client: u32,
    },
    /// The simulator serves another number of arenas.
    #[error("the simulator serves {server} arenas, this client expects {expected}")]
    ArenaCount {
        /// The server's count.
        server: u32,
        /// What the client asked for.
        expected: usize,
    },
    /// A message that is not of this protocol (another program on the same service?).
    #[error("a message on run {run:?} is not a forage message (magic {magic:#x})")]
    Foreign {
        /// The run.
        run: String,
        /// The magic found.
        magic: u32,
    },
    /// SIGINT or SIGTERM arrived.
    #[error("asked to stop")]
    Terminated,
    /// iceoryx2 failed.
    #[error("shared memory set-up for run {run:?} failed: {failure}")]
    Ipc {
        /// The run.
        run: String,
        /// What iceoryx2 refused.
        #[source]
        failure: IpcFailure,
    },
}

/// Why a step could not be received.
#[derive(Debug, thiserror::Error)]
pub enum RecvError {
    /// The simulator's process died or shut down.
    #[error("the simulator (pid {pid}) is gone")]
    ServerGone {
        /// Its process id.
        pid: u32,
    },
    /// The simulator said goodbye: it shut down cleanly (SIGINT, SIGTERM, `--max-steps`).
    #[error("the simulator (pid {pid}) shut down")]
    ServerStopped {
        /// Its process id.
        pid: u32,
    },
    /// The simulator refused our last actions.
    #[error("the simulator refused the actions: {why}")]
    Refused {
        /// What it said.
        why: String,
    },
    /// A message of another shape or version (the simulator was replaced?).
    #[error("unexpected message from the simulator: {0}")]
    Protocol(String),
    /// SIGINT or SIGTERM arrived.
    #[error("asked to stop")]
    Terminated,
    /// iceoryx2 failed.
    #[error("shared memory failed: {0}")]
    Ipc(#[from] IpcFailure),
}

/// Why actions could not be sent.
#[derive(Debug, thiserror::Error)]
pub enum SendError {
    /// Not one action per arena.
    #[error("{got} actions, expected one per arena ({expected})")]
    ActionCount {
        /// Actions given.
        got: usize,
        /// Arenas served.
        expected: usize,
    },
    /// An action was NaN or infinite (checked here, before the simulator sees it).
    #[error("arena {arena}'s action {action:?} is not finite")]
    NonFinite {
        /// The arena.
        arena: usize,
        /// Its action.
        action: [f32; ACTION_DIMS],
    },
    /// iceoryx2 failed.
    #[error("shared memory failed: {0}")]
    Ipc(#[from] IpcFailure),
}

/// Settings of a client, built by [`ClientBuilder`].
pub struct ClientBuilder {
    run: String,
    expected_arenas: usize,
    timeout: Duration,
    spin: bool,
    version: u32,
    flags: u32,
}

impl ClientBuilder {
    /// A client of run `run`.
    pub fn new(run: &str) -> ClientBuilder {
        ClientBuilder {
            run: run.to_string(),
            expected_arenas: 0,
            timeout: Duration::from_secs(30),
            spin: false,
            version: PROTOCOL_VERSION,
            flags: 0,
        }
    }

    /// Ask for the final frames of ended trials (`ReceivedStep::final_frames`; costs the
    /// server one more render on steps where a trial ends). Default false.
    pub fn final_frames(mut self, on: bool) -> Self {
        self.flags = if on { crate::protocol::FINAL_FRAMES } else { 0 };
        self
    }

    /// Arenas the client expects; 0 accepts any. Default 0.
    pub fn expected_arenas(mut self, n: usize) -> Self {
        self.expected_arenas = n;
        self
    }

    /// How long to wait for a simulator. Default 30 s.
    pub fn timeout(mut self, timeout: Duration) -> Self {
        self.timeout = timeout;
        self
    }

    /// Poll instead of sleeping on events. Default off.
    pub fn spin(mut self, spin: bool) -> Self {
        self.spin = spin;
        self
    }

    /// Claims another protocol version in the hello (tests of the refusal use it).
    #[doc(hidden)]
    pub fn protocol_version(mut self, version: u32) -> Self {
        self.version = version;
        self
    }

    /// Connects: opens the run's services, says hello until the simulator answers, and
    /// checks its answer. The first [`Client::recv`] returns the first observation.
    pub fn connect(self) -> Result<Client, ConnectError> {
        channel::check_run_name(&self.run)?;
        let run = self.run.clone();
        let ipc = |failure: IpcFailure| ConnectError::Ipc {
            run: run.clone(),
            failure,
        };
        let node = node(CLIENT_ROLE).map_err(ipc)?;
        let services = Services::open_or_create(&node, &self.run).map_err(ipc)?;
        let steps = services
            .steps
            .subscriber_builder()
            .create()
            .map_err(|e| ipc(failed("step subscriber")(e)))?;
        let steps_ready = services
            .steps_ready
            .listener_builder()
            .create()
            .map_err(|e| ipc(failed("step listener")(e)))?;
        let actions_ready = services
            .actions_ready
            .notifier_builder()
            .create()
            .map_err(|e| ipc(failed("action notifier")(e)))?;
        // The action publisher's size depends on the server's arena count, which only its
        // answer tells: the hello goes out on a small publisher first.
        let hello_publisher = services
            .actions
            .publisher_builder()
            .initial_max_slice_len(ALIGN)
            .create()
            .map_err(|e| ipc(failed("hello publisher")(e)))?;
        let start = Instant::now();
        let deadline = start + self.timeout;
        let session = new_session();
        let first = loop {
            // Messages sent before the server subscribes are lost: repeat until answered.
            let mut hello = hello_publisher
                .loan_slice(ALIGN)
                .map_err(|e| ipc(failed("hello")(e)))?;
            *bytemuck::from_bytes_mut::<Header>(hello.payload_mut()) = Header {
                version: self.version,
                arena_count: self.expected_arenas as u32,
                flags: self.flags,
                session,
                ..Header::new(MessageKind::Hello)
            };
            hello.send().map_err(|e| ipc(failed("hello")(e)))?;
            let _ = actions_ready.notify();
            let answer = wait_for(
                &node,
                &steps_ready,
                false,
                None,
                Some(Instant::now() + Duration::from_millis(250)),
                || steps.receive().map_err(failed("receive")),
            );
            match answer {
                // An answer to an earlier connection of this process (one the server took
                // from a stale hello): not ours, so say hello again.
                Ok(sample) if answered_session(sample.payload()).is_some_and(|s| s != session) => {
                    continue
                }
                Ok(sample) => break sample,
                Err(WaitEnd::TimedOut) if Instant::now() < deadline => continue,
                Err(WaitEnd::TimedOut) => {
                    return Err(ConnectError::NoServer {
                        run: self.run,
                        waited: start.elapsed(),
                    })
                }
                Err(WaitEnd::Terminated) => return Err(ConnectError::Terminated),
                Err(WaitEnd::PeerGone) => unreachable!("no peer yet"),
                Err(WaitEnd::Failed(e)) => return Err(ipc(e)),
            }
        };
        let bytes = first.payload();
        let header: Header = if bytes.len() < ALIGN {
            <Header as bytemuck::Zeroable>::zeroed()
        } else {
            bytemuck::pod_read_unaligned(&bytes[..ALIGN])
        };
        if header.magic != MAGIC {
            return Err(ConnectError::Foreign {
                run: self.run,
                magic: header.magic,
            });
        }
        if header.version != self.version {
            return Err(ConnectError::Version {
                server: header.version,
                client: self.version,
            });
        }
        if header.kind() == Some(MessageKind::Rejected) {
            return Err(match RejectReason::from_u32(header.reason) {
                Some(RejectReason::ArenaCount) => ConnectError::ArenaCount {
                    server: header.arena_count * header.parts.max(1),
                    expected: self.expected_arenas,
                },
                _ => ConnectError::Version {
                    server: header.version,
                    client: self.version,
                },
            });
        }
        let shape = Shape {
            arenas: header.arena_count as usize,
            height: header.height as usize,
            width: header.width as usize,
        };
        let parts = header.parts.max(1) as usize;
        let action_layout = ActionLayout::new(shape.arenas);
        drop(hello_publisher);
        let actions = services
            .actions
            .publisher_builder()
            .initial_max_slice_len(action_layout.len)
            .create()
            .map_err(|e| ipc(failed("action publisher")(e)))?;
        Ok(Client {
            run: self.run,
            spin: self.spin,
            server: header.pid,
            step_layout: StepLayout::new(shape),
            action_layout,
            parts,
            pending: Some(first),
            last_step: 0,
            last_half: 0,
            steps,
            actions,
            steps_ready,
            actions_ready,
            node,
        })
    }
}

/// The client's end of a run: `recv` a batch, `send` its actions, repeat.
pub struct Client {
    run: String,
    spin: bool,
    server: u32,
    /// The layouts of one message: every arena's in lock-step, one part's in split mode.
    step_layout: StepLayout,
    action_layout: ActionLayout,
    parts: usize,
    /// The first observation, received during the handshake.
    pending: Option<iceoryx2::sample::Sample<Ipc, [u8], ()>>,
    /// Step and part of the last batch received: the next actions answer it.
    last_step: u64,
    last_half: u32,
    steps: Subscriber,
    actions: Publisher,
    steps_ready: Listener,
    actions_ready: Notifier,
    node: Node<Ipc>,
}

/// One step of every arena, read in place from shared memory until dropped.
pub struct ReceivedStep {
    sample: iceoryx2::sample::Sample<Ipc, [u8], ()>,
    layout: StepLayout,
}

impl ReceivedStep {
    /// All sections.
    pub fn view(&self) -> StepView<'_> {
        self.layout.split(self.sample.payload())
    }

    /// Every frame, `[arenas, height, width]` u8, frame-major.
    pub fn frames(&self) -> &[u8] {
        self.view().frames
    }

    /// The final frames of the trials that ended on this step, at their arenas' places, when
    /// the client asked for them ([`ClientBuilder::final_frames`]); `None` otherwise. Only the
    /// arenas whose `terminated` or `truncated` is set hold one.
    pub fn final_frames(&self) -> Option<&[u8]> {
        let view = self.view();
        (view.header.flags & crate::protocol::FINAL_FRAMES != 0).then_some(view.final_frames)
    }

    /// The per-arena results of the step.
    pub fn columns(&self) -> crate::StepResults<'_> {
        self.view().columns
    }

    /// The step counter of this batch's part (0: the first observation).
    pub fn step(&self) -> u64 {
        self.view().header.step
    }

    /// The part of the run's arenas this batch holds (0 in lock-step): part `h` holds arenas
    /// `h * shape().arenas ..`.
    pub fn part(&self) -> usize {
        self.view().header.part as usize
    }

    /// The batch shape.
    pub fn shape(&self) -> Shape {
        self.layout.shape
    }
}

impl Client {
    /// Connects to run `run` with default settings (see [`ClientBuilder`]).
    pub fn connect(run: &str) -> Result<Client, ConnectError> {
        ClientBuilder::new(run).connect()
    }

    /// The run name.
    pub fn run(&self) -> &str {
        &self.run
    }

    /// The shape of one batch: every arena in lock-step, one part in split mode.
    pub fn shape(&self) -> Shape {
        self.step_layout.shape
    }

    /// Parts the run's arenas come in (1: lock-step; 2 with `forage-sim --split 2`, where
    /// batches of the two parts alternate and each `send` answers the last `recv`).
    pub fn parts(&self) -> usize {
        self.parts
    }

    /// The simulator's process id.
    pub fn server_pid(&self) -> u32 {
        self.server
    }

    /// Waits for the next step (the first call: the first observation).
    pub fn recv(&mut self) -> Result<ReceivedStep, RecvError> {
        let sample = match self.pending.take() {
            Some(s) => s,
            None => {
                let steps = &self.steps;
                wait_for(
                    &self.node,
                    &self.steps_ready,
                    self.spin,
                    Some((SERVER_ROLE, self.server)),
                    None,
                    || steps.receive().map_err(failed("receive")),
                )
                .map_err(|end| match end {
                    WaitEnd::PeerGone => RecvError::ServerGone { pid: self.server },
                    WaitEnd::Terminated => RecvError::Terminated,
                    WaitEnd::TimedOut => unreachable!("no deadline"),
                    WaitEnd::Failed(e) => RecvError::Ipc(e),
                })?
            }
        };
        let bytes = sample.payload();
        if bytes.len() < ALIGN {
            return Err(RecvError::Protocol(format!("{} bytes", bytes.len())));
        }
        let header: Header = bytemuck::pod_read_unaligned(&bytes[..ALIGN]);
        match header.kind() {
            Some(MessageKind::Step) => {}
            Some(MessageKind::Goodbye) => return Err(RecvError::ServerStopped { pid: header.pid }),
            Some(MessageKind::Rejected) => {
                return Err(RecvError::Refused {
                    why: match RejectReason::from_u32(header.reason) {
                        Some(RejectReason::NonFiniteAction) => {
                            format!("arena {} got a NaN or infinite action", header.detail)
                        }
                        Some(RejectReason::BadActions) => format!(
                            "a malformed action message (wrong arena count, length or part; \
                             detail {})",
                            header.detail
                        ),
                        _ => format!("reason {} ({})", header.reason, header.detail),
                    },
                })
            }
            other => return Err(RecvError::Protocol(format!("kind {other:?}"))),
        }
        if header.magic != MAGIC
            || header.version != PROTOCOL_VERSION
            || header.arena_count as usize != self.step_layout.shape.arenas
            || bytes.len() != self.step_layout.len
            || header.part as usize >= self.parts
        {
            return Err(RecvError::Protocol(format!(
                "a step of {} arenas (part {} of {}), version {}, {} bytes; expected {} arenas \
                 (parts: {}), version {}, {} bytes",
                header.arena_count,
                header.part,
                header.parts,
                header.version,
                bytes.len(),
                self.step_layout.shape.arenas,
                self.parts,
                PROTOCOL_VERSION,
                self.step_layout.len
            )));
        }
        self.last_step = header.step;
        self.last_half = header.part;
        Ok(ReceivedStep {
            sample,
            layout: self.step_layout,
        })
    }

    /// Writes the actions straight into a loaned sample (`write` fills one per arena, all
    /// zero to start with), checks them and sends them.
    pub fn send_with(
        &mut self,
        write: impl FnOnce(&mut [[f32; ACTION_DIMS]]),
    ) -> Result<(), SendError> {
        self.send_message(MessageKind::Actions, true, write, |_| {})
    }

    /// Sends one action per arena (copied into the loaned sample).
    pub fn send(&mut self, actions: &[[f32; ACTION_DIMS]]) -> Result<(), SendError> {
        if actions.len() != self.action_layout.arenas {
            return Err(SendError::ActionCount {
                got: actions.len(),
                expected: self.action_layout.arenas,
            });
        }
        self.send_with(|slots| slots.copy_from_slice(actions))
    }

    /// Sends a message with unchecked actions (tests of the server's refusal use it).
    #[doc(hidden)]
    pub fn send_unchecked(&mut self, actions: &[[f32; ACTION_DIMS]]) -> Result<(), SendError> {
        self.send_forged(actions, |_| {})
    }

    /// Sends an action message whose header `forge` may rewrite after it is filled in as
    /// [`Client::send`] would, unchecked (tests of the server's refusals use it).
    #[doc(hidden)]
    pub fn send_forged(
        &mut self,
        actions: &[[f32; ACTION_DIMS]],
        forge: impl FnOnce(&mut Header),
    ) -> Result<(), SendError> {
        self.send_message(
            MessageKind::Actions,
            false,
            |slots| slots.copy_from_slice(actions),
            forge,
        )
    }

    /// Sends the bytes `message` makes of the header [`Client::send`] would stamp, as one
    /// message on the action service, unchecked (tests of hostile input use it). A message
    /// longer than an action message cannot be loaned and fails with [`SendError::Ipc`].
    #[doc(hidden)]
    pub fn send_raw(&mut self, message: impl FnOnce(Header) -> Vec<u8>) -> Result<(), SendError> {
        let bytes = message(self.action_header(MessageKind::Actions));
        let mut sample = self
            .actions
            .loan_slice(bytes.len())
            .map_err(failed("loan of an action message"))?;
        sample.payload_mut().copy_from_slice(&bytes);
        sample.send().map_err(failed("send of an action message"))?;
        self.actions_ready
            .notify()
            .map_err(failed("action notification"))?;
        Ok(())
    }

    /// The header of this client's next message of `kind`.
    fn action_header(&self, kind: MessageKind) -> Header {
        Header {
            arena_count: self.action_layout.arenas as u32,
            step: self.last_step,
            part: self.last_half,
            parts: self.parts as u32,
            ..Header::new(kind)
        }
    }

    /// Loans an action message, lets `write` fill the actions, checks them (with `check`),
    /// stamps the header (then lets `forge` change it: tests only), sends it and wakes the
    /// server.
    fn send_message(
        &mut self,
        kind: MessageKind,
        check: bool,
        write: impl FnOnce(&mut [[f32; ACTION_DIMS]]),
        forge: impl FnOnce(&mut Header),
    ) -> Result<(), SendError> {
        let mut sample = self
            .actions
            .loan_slice(self.action_layout.len)
            .map_err(failed("loan of an action message"))?;
        let (header, actions) = self.action_layout.split_mut(sample.payload_mut());
        write(actions);
        if let Some(arena) = actions
            .iter()
            .position(|a| check && !a.iter().all(|v| v.is_finite()))
        {
            return Err(SendError::NonFinite {
                arena,
                action: actions[arena],
            });
        }
        *header = self.action_header(kind);
        forge(header);
        sample.send().map_err(failed("send of an action message"))?;
        self.actions_ready
            .notify()
            .map_err(failed("action notification"))?;
        Ok(())
    }

    /// Whether SIGINT or SIGTERM asked this process to stop.
    pub fn termination_requested(&self) -> bool {
        channel::termination_requested(&self.node)
    }
}

/// A connection id for a hello: never 0 (which marks a client that draws none), different
/// for each connection of this process and, through the clock, likely of any other.
fn new_session() -> u32 {
    static CONNECTIONS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = CONNECTIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    (nanos ^ n.wrapping_mul(0x9e37_79b9)).max(1)
}

/// The session a server's message answers, if it is a readable forage message.
fn answered_session(bytes: &[u8]) -> Option<u32> {
    if bytes.len() < ALIGN {
        return None;
    }
    let header: Header = bytemuck::pod_read_unaligned(&bytes[..ALIGN]);
    (header.magic == MAGIC).then_some(header.session)
}

impl Drop for Client {
    /// Tells the simulator this client leaves, so it can serve the next one at once.
    fn drop(&mut self) {
        let _ = self.send_message(MessageKind::Goodbye, false, |_| {}, |_| {});
    }
}
