//! The simulator's side: publishes every step into loaned shared memory, reads the client's
//! actions in place.

use std::time::Duration;

use iceoryx2::prelude::*;

use crate::channel::{
    self, failed, node, wait_for, Ipc, IpcFailure, Listener, Notifier, Publisher, Services,
    Subscriber, WaitEnd, CLIENT_ROLE, SERVER_ROLE,
};
use crate::protocol::{
    ActionLayout, Header, MessageKind, RejectReason, Shape, StepLayout, StepSlots, ACTION_DIMS,
    PROTOCOL_VERSION,
};

/// Why a server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServerCreateError {
    /// The run name cannot name services.
    #[error(transparent)]
    RunName(#[from] channel::RunNameError),
    /// The shape is empty.
    #[error("a batch of {0:?} is empty: expected at least one arena of at least one pixel")]
    EmptyShape(Shape),
    /// The arenas cannot be split into equal parts.
    #[error("{arenas} arenas cannot be served in {parts} equal parts: expected a part count of 1 or more that divides the arena count")]
    UnevenSplit {
        /// Arenas of the run.
        arenas: usize,
        /// Parts asked for.
        parts: usize,
    },
    /// iceoryx2 refused a node, service or port.
    #[error("shared memory set-up for run {run:?} failed: {failure}")]
    Ipc {
        /// The run.
        run: String,
        /// What iceoryx2 refused.
        #[source]
        failure: IpcFailure,
    },
}

/// Why serving stopped.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The client's process died or disconnected; the server can wait for another.
    #[error("the client (pid {pid}) is gone")]
    ClientGone {
        /// Its process id.
        pid: u32,
    },
    /// The client sent something the server refused (it was told why); wait for another.
    #[error("refused the client (pid {pid}): {why}")]
    ClientRefused {
        /// Its process id.
        pid: u32,
        /// What was wrong.
        why: String,
    },
    /// SIGINT or SIGTERM arrived.
    #[error("asked to stop")]
    Terminated,
    /// iceoryx2 failed.
    #[error("shared memory failed: {0}")]
    Ipc(#[from] IpcFailure),
}

/// Messages the server set aside without an answer since they were last taken
/// ([`Server::take_ignored`]): they name no client to tell, so the simulator logs them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct IgnoredMessages {
    /// Shorter than a header.
    pub short: u64,
    /// Not starting with [`MAGIC`](crate::protocol::MAGIC).
    pub foreign: u64,
    /// Naming no known message kind.
    pub unknown_kind: u64,
    /// From a process that is not the connected client, or other than a hello while no
    /// client is connected (a stale message of a previous client, say).
    pub stranger: u64,
}

impl IgnoredMessages {
    /// Messages ignored in all.
    pub fn total(&self) -> u64 {
        self.short + self.foreign + self.unknown_kind + self.stranger
    }
}

impl std::fmt::Display for IgnoredMessages {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let parts = [
            (self.short, "shorter than a header"),
            (self.foreign, "not forage messages (wrong magic)"),
            (self.unknown_kind, "of an unknown kind"),
            (self.stranger, "from no connected client"),
        ];
        write!(
            f,
            "ignored {} messages on the action service:",
            self.total()
        )?;
        let mut first = true;
        for (count, what) in parts.into_iter().filter(|(count, _)| *count > 0) {
            write!(f, "{} {count} {what}", if first { "" } else { "," })?;
            first = false;
        }
        Ok(())
    }
}

/// What [`Server::wait_message`] took off the action service.
enum Incoming {
    /// A message with a readable forage header.
    Message(Header, iceoryx2::sample::Sample<Ipc, [u8], ()>),
    /// One that was counted in [`IgnoredMessages`] and dropped.
    Ignored,
}

/// Settings of a server, built by [`ServerBuilder`].
pub struct ServerBuilder {
    run: String,
    shape: Shape,
    spin: bool,
    parts: usize,
}

impl ServerBuilder {
    /// A server for run `run` (services `forage/<run>/...`) of batches shaped `shape`.
    pub fn new(run: &str, shape: Shape) -> ServerBuilder {
        ServerBuilder {
            run: run.to_string(),
            shape,
            spin: false,
            parts: 1,
        }
    }

    /// Serves the arenas in `parts` equal parts, one message each, in turn (EnvPool's
    /// `batch_size < num_envs`): the simulator steps one part while the client works on
    /// another. Default 1 (lock-step: every arena in every message).
    pub fn split(mut self, parts: usize) -> Self {
        self.parts = parts;
        self
    }

    /// Poll instead of sleeping on events: lowest latency, one core busy. Default off.
    pub fn spin(mut self, spin: bool) -> Self {
        self.spin = spin;
        self
    }

    /// Opens the run's shared memory (removing what dead processes left there).
    pub fn create(self) -> Result<Server, ServerCreateError> {
        channel::check_run_name(&self.run)?;
        if self.shape.arenas == 0 || self.shape.height == 0 || self.shape.width == 0 {
            return Err(ServerCreateError::EmptyShape(self.shape));
        }
        if self.parts == 0 || !self.shape.arenas.is_multiple_of(self.parts) {
            return Err(ServerCreateError::UnevenSplit {
                arenas: self.shape.arenas,
                parts: self.parts,
            });
        }
        let part = Shape {
            arenas: self.shape.arenas / self.parts,
            ..self.shape
        };
        let run = self.run.clone();
        let ipc = |failure: IpcFailure| ServerCreateError::Ipc {
            run: run.clone(),
            failure,
        };
        let node = node(SERVER_ROLE).map_err(ipc)?;
        let services = Services::open_or_create(&node, &self.run).map_err(ipc)?;
        let step_layout = StepLayout::new(part);
        let action_layout = ActionLayout::new(part.arenas);
        let steps = services
            .steps
            .publisher_builder()
            .initial_max_slice_len(step_layout.len)
            .create()
            .map_err(|e| ipc(failed("step publisher")(e)))?;
        let actions = services
            .actions
            .subscriber_builder()
            .create()
            .map_err(|e| ipc(failed("action subscriber")(e)))?;
        let steps_ready = services
            .steps_ready
            .notifier_builder()
            .create()
            .map_err(|e| ipc(failed("step notifier")(e)))?;
        let actions_ready = services
            .actions_ready
            .listener_builder()
            .create()
            .map_err(|e| ipc(failed("action listener")(e)))?;
        Ok(Server {
            run: self.run,
            spin: self.spin,
            step_layout,
            action_layout,
            parts: self.parts,
            client: None,
            client_flags: 0,
            client_session: 0,
            step: 0,
            part_steps: vec![0; self.parts],
            awaiting: vec![false; self.parts],
            ignored: IgnoredMessages::default(),
            steps,
            actions,
            steps_ready,
            actions_ready,
            node,
        })
    }
}

/// The simulator's end of a run.
pub struct Server {
    run: String,
    spin: bool,
    /// The layouts of one part's messages (every arena's in lock-step).
    step_layout: StepLayout,
    action_layout: ActionLayout,
    parts: usize,
    /// The connected client's pid.
    client: Option<u32>,
    /// What the current client's hello asked for (its `flags`, of those this server knows).
    client_flags: u32,
    /// The current client's connection id (its hello's `session`).
    client_session: u32,
    /// Action messages taken from the current client.
    step: u64,
    /// Per part: decisions stepped for the current client.
    part_steps: Vec<u64>,
    /// Per part: published and waiting for the client's actions.
    awaiting: Vec<bool>,
    /// Set aside since [`Server::take_ignored`] last took them.
    ignored: IgnoredMessages,
    steps: Publisher,
    actions: Subscriber,
    steps_ready: Notifier,
    actions_ready: Listener,
    node: Node<Ipc>,
}

/// A client's actions, read in place from shared memory until dropped.
pub struct Actions {
    sample: iceoryx2::sample::Sample<Ipc, [u8], ()>,
    layout: ActionLayout,
    part: usize,
}

impl Actions {
    /// The part of the arenas these actions are for (0 in lock-step).
    pub fn part(&self) -> usize {
        self.part
    }

    /// One action per arena.
    pub fn actions(&self) -> &[[f32; ACTION_DIMS]] {
        self.layout.split(self.sample.payload()).1
    }
}

impl Server {
    /// The run name.
    pub fn run(&self) -> &str {
        &self.run
    }

    /// The shape of the whole run.
    pub fn shape(&self) -> Shape {
        Shape {
            arenas: self.step_layout.shape.arenas * self.parts,
            ..self.step_layout.shape
        }
    }

    /// The shape of one message: the whole run in lock-step, one part in split mode.
    pub fn part_shape(&self) -> Shape {
        self.step_layout.shape
    }

    /// Parts the arenas are served in (1: lock-step).
    pub fn parts(&self) -> usize {
        self.parts
    }

    /// The connected client's process id.
    pub fn client(&self) -> Option<u32> {
        self.client
    }

    /// Whether the current client asked for the final frames of ended trials (its hello's
    /// [`FINAL_FRAMES`](crate::FINAL_FRAMES) flag): the step messages then carry them.
    pub fn wants_final_frames(&self) -> bool {
        self.client_flags & crate::protocol::FINAL_FRAMES != 0
    }

    /// Action messages taken from the current client (batch steps, or part steps in split
    /// mode).
    pub fn step(&self) -> u64 {
        self.step
    }

    /// Waits for a client's hello and accepts it, or refuses it (telling it why) and waits on.
    /// Returns the client's process id; the next call is [`Server::publish`] of the first
    /// observation.
    pub fn accept(&mut self) -> Result<u32, ServeError> {
        self.client = None;
        loop {
            let Incoming::Message(header, _) = self.wait_message(None)? else {
                continue;
            };
            if header.kind() != Some(MessageKind::Hello) {
                self.ignored.stranger += 1;
                continue;
            }
            // The answer, refusal or not, names the connection it answers.
            self.client_session = header.session;
            let refusal = if header.version != PROTOCOL_VERSION {
                Some((RejectReason::Version, header.version))
            } else if header.arena_count != 0 && header.arena_count as usize != self.shape().arenas
            {
                Some((RejectReason::ArenaCount, header.arena_count))
            } else {
                None
            };
            if let Some((reason, detail)) = refusal {
                self.reject(reason, detail)?;
                continue;
            }
            self.client = Some(header.pid);
            self.client_flags = header.flags & crate::protocol::FINAL_FRAMES;
            self.step = 0;
            self.part_steps.fill(0);
            self.awaiting.fill(false);
            return Ok(header.pid);
        }
    }

    /// Loans the next step message of part `part` (0 in lock-step), lets `fill` write its
    /// sections (header fields are set here), sends it and wakes the client. `fill` is where
    /// the simulator steps and renders straight into shared memory.
    ///
    /// # Panics
    /// If `part` is not below [`Server::parts`].
    pub fn publish<E>(
        &mut self,
        part: usize,
        fill: impl FnOnce(&mut StepSlots) -> Result<(), E>,
    ) -> Result<Result<(), E>, ServeError> {
        assert!(part < self.parts, "part {part} of {}", self.parts);
        let header = Header {
            step: self.part_steps[part],
            part: part as u32,
            ..self.header(MessageKind::Step)
        };
        let sent = self.send(header, fill)?;
        if sent.is_ok() {
            self.awaiting[part] = true;
        }
        Ok(sent)
    }

    /// A header of `kind` carrying the served shape.
    fn header(&self, kind: MessageKind) -> Header {
        let shape = self.step_layout.shape;
        Header {
            arena_count: shape.arenas as u32,
            height: shape.height as u32,
            width: shape.width as u32,
            parts: self.parts as u32,
            flags: self.client_flags,
            session: self.client_session,
            ..Header::new(kind)
        }
    }

    /// Loans a step message, lets `fill` write its sections, stamps `header` on it, sends it
    /// and wakes the client. Nothing is sent when `fill` fails.
    fn send<E>(
        &mut self,
        header: Header,
        fill: impl FnOnce(&mut StepSlots) -> Result<(), E>,
    ) -> Result<Result<(), E>, ServeError> {
        let mut sample = self
            .steps
            .loan_slice(self.step_layout.len)
            .map_err(failed("loan of a step message"))?;
        let mut slots = self.step_layout.split_mut(sample.payload_mut());
        if let Err(e) = fill(&mut slots) {
            return Ok(Err(e));
        }
        *slots.header = header;
        sample.send().map_err(failed("send of a step message"))?;
        self.steps_ready
            .notify()
            .map_err(failed("step notification"))?;
        Ok(Ok(()))
    }

    /// Waits for the client's actions for a part it was sent (the step just published, in
    /// lock-step).
    pub fn recv_actions(&mut self) -> Result<Actions, ServeError> {
        let pid = self.client.expect("recv_actions before accept");
        loop {
            let Incoming::Message(header, sample) = self.wait_message(Some(pid))? else {
                continue;
            };
            match header.kind() {
                Some(MessageKind::Actions) if header.pid == pid => {
                    let part = header.part as usize;
                    if let Some((reason, detail, why)) = self.check_actions(&header, &sample) {
                        self.reject(reason, detail)?;
                        self.client = None;
                        return Err(ServeError::ClientRefused { pid, why });
                    }
                    self.step += 1;
                    self.part_steps[part] += 1;
                    self.awaiting[part] = false;
                    return Ok(Actions {
                        sample,
                        layout: self.action_layout,
                        part,
                    });
                }
                Some(MessageKind::Goodbye) if header.pid == pid => {
                    return Err(ServeError::ClientGone { pid })
                }
                // A repeated hello of this connection (sent before it heard the answer).
                Some(MessageKind::Hello)
                    if header.pid == pid && header.session == self.client_session =>
                {
                    continue
                }
                // A new client, or a new connection of this one, while the old one lives:
                // the old one is replaced (the new one repeats its hello until answered).
                Some(MessageKind::Hello) => {
                    return Err(ServeError::ClientGone { pid });
                }
                None => self.ignored.unknown_kind += 1,
                _ => self.ignored.stranger += 1,
            }
        }
    }

    /// What is wrong with an action message of the current client, if anything: every
    /// header field the server reads, checked before use, and the length.
    fn check_actions(
        &self,
        header: &Header,
        sample: &iceoryx2::sample::Sample<Ipc, [u8], ()>,
    ) -> Option<(RejectReason, u32, String)> {
        let part = header.part as usize;
        let expected = self.action_layout.arenas;
        if header.version != PROTOCOL_VERSION {
            return Some((
                RejectReason::Version,
                header.version,
                format!(
                    "actions of protocol version {}, expected {PROTOCOL_VERSION}",
                    header.version
                ),
            ));
        }
        if header.arena_count as usize != expected {
            return Some((
                RejectReason::BadActions,
                header.arena_count,
                format!("{} actions, expected {expected}", header.arena_count),
            ));
        }
        let len = sample.payload().len();
        if len != self.action_layout.len {
            return Some((
                RejectReason::BadActions,
                header.arena_count,
                format!(
                    "an action message of {len} bytes, expected {}",
                    self.action_layout.len
                ),
            ));
        }
        if !self.awaiting.get(part).copied().unwrap_or(false) {
            return Some((
                RejectReason::BadActions,
                header.part,
                format!(
                    "actions for part {part}, which is not waiting for any (parts: {})",
                    self.parts
                ),
            ));
        }
        if header.step != self.part_steps[part] {
            return Some((
                RejectReason::BadActions,
                header.part,
                format!(
                    "actions for step {} of part {part}, which is at step {}",
                    header.step, self.part_steps[part]
                ),
            ));
        }
        None
    }

    /// The messages set aside since the last call, if there were any (the simulator logs
    /// them).
    pub fn take_ignored(&mut self) -> Option<IgnoredMessages> {
        let taken = std::mem::take(&mut self.ignored);
        (taken.total() > 0).then_some(taken)
    }

    /// Tells the client its actions were refused (the batch is left as it was).
    pub fn refuse_actions(&mut self, non_finite_arena: usize) -> Result<ServeError, ServeError> {
        let pid = self.client.take().unwrap_or(0);
        self.reject(RejectReason::NonFiniteAction, non_finite_arena as u32)?;
        Ok(ServeError::ClientRefused {
            pid,
            why: format!("arena {non_finite_arena} got a NaN or infinite action"),
        })
    }

    fn reject(&mut self, reason: RejectReason, detail: u32) -> Result<(), ServeError> {
        let header = Header {
            reason: reason as u32,
            detail,
            ..self.header(MessageKind::Rejected)
        };
        self.send(header, |_| Ok::<(), ()>(()))?
            .expect("an empty fill cannot fail");
        Ok(())
    }

    /// The next message on the action service; one too short to hold a header or without
    /// the magic is counted and set aside.
    fn wait_message(&mut self, peer: Option<u32>) -> Result<Incoming, ServeError> {
        let actions = &self.actions;
        let sample = wait_for(
            &self.node,
            &self.actions_ready,
            self.spin,
            peer.map(|pid| (CLIENT_ROLE, pid)),
            None,
            || actions.receive().map_err(failed("receive")),
        )
        .map_err(|end| match end {
            WaitEnd::PeerGone => ServeError::ClientGone {
                pid: peer.unwrap_or(0),
            },
            WaitEnd::Terminated => ServeError::Terminated,
            WaitEnd::TimedOut => unreachable!("no deadline"),
            WaitEnd::Failed(e) => ServeError::Ipc(e),
        })?;
        let bytes = sample.payload();
        if bytes.len() < crate::protocol::ALIGN {
            self.ignored.short += 1;
            return Ok(Incoming::Ignored);
        }
        // Read, not cast: nothing a sender controls may make the server panic.
        let header: Header = bytemuck::pod_read_unaligned(&bytes[..crate::protocol::ALIGN]);
        if header.magic != crate::protocol::MAGIC {
            self.ignored.foreign += 1;
            return Ok(Incoming::Ignored);
        }
        Ok(Incoming::Message(header, sample))
    }

    /// Tells the client the server is going away.
    pub fn say_goodbye(&mut self) {
        let _ = self.send(self.header(MessageKind::Goodbye), |_| Ok::<(), ()>(()));
        std::thread::sleep(Duration::from_millis(10));
    }

    /// Whether SIGINT or SIGTERM asked this process to stop.
    pub fn termination_requested(&self) -> bool {
        channel::termination_requested(&self.node)
    }
}
