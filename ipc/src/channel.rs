//! The iceoryx2 services of one run, opened the same way by both sides, and the waiting that
//! notices a dead peer.

use std::time::{Duration, Instant};

use iceoryx2::node::{NodeView, NodeWaitFailure};
use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::prelude::*;

/// The iceoryx2 service type: inter-process, one thread per port.
pub type Ipc = ipc::Service;
pub(crate) type Publisher = iceoryx2::port::publisher::Publisher<Ipc, [u8], ()>;
pub(crate) type Subscriber = iceoryx2::port::subscriber::Subscriber<Ipc, [u8], ()>;
pub(crate) type Notifier = iceoryx2::port::notifier::Notifier<Ipc>;
pub(crate) type Listener = iceoryx2::port::listener::Listener<Ipc>;

/// Node name of a server (`forage-sim`): a peer looks for it by this name and pid.
pub const SERVER_ROLE: &str = "forage-sim";
/// Node name of a client.
pub const CLIENT_ROLE: &str = "forage-client";

/// How long a side waits in silence before it checks that its peer still lives.
pub const LIVENESS_CHECK: Duration = Duration::from_millis(200);
/// Longest sleep of one wait on an event (so that signals and liveness are seen in time).
const WAIT_SLICE: Duration = Duration::from_millis(100);

/// Why a run name cannot name services.
#[derive(Debug, thiserror::Error)]
#[error(
    "run name {name:?} is not usable: expected 1 to 64 characters of letters, digits, '-' or '_'"
)]
pub struct RunNameError {
    /// The name given.
    pub name: String,
}

/// An iceoryx2 call that failed: which one, and iceoryx2's own typed error (the `source`,
/// which a caller can downcast to the iceoryx2 type it names).
#[derive(Debug, thiserror::Error)]
#[error("{what}: {source}")]
pub struct IpcFailure {
    /// What was being done ("loan of a step message", "service forage/run/steps").
    pub what: String,
    /// iceoryx2's error.
    #[source]
    pub source: Box<dyn std::error::Error + Send + Sync>,
}

/// The `map_err` of an iceoryx2 call: its error as an [`IpcFailure`] of `what`.
pub(crate) fn failed<E: std::error::Error + Send + Sync + 'static>(
    what: impl Into<String>,
) -> impl FnOnce(E) -> IpcFailure {
    let what = what.into();
    move |e| IpcFailure {
        what,
        source: Box::new(e),
    }
}

/// Checks a run name: letters, digits, `-` and `_`, 1 to 64 of them.
pub fn check_run_name(name: &str) -> Result<(), RunNameError> {
    let ok = (1..=64).contains(&name.len())
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(())
    } else {
        Err(RunNameError {
            name: name.to_string(),
        })
    }
}

/// Service name of `what` in run `run`.
fn service_name(run: &str, what: &str) -> Result<ServiceName, IpcFailure> {
    let name = format!("forage/{run}/{what}");
    ServiceName::new(&name).map_err(failed(format!("service name {name}")))
}

/// Silences iceoryx2's warning about a missing config file (it prints one per process) and
/// its other chatter below errors; `IOX2_LOG_LEVEL` still overrides.
pub(crate) fn quiet_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// The node of one side, named after its role so that the other side can find it.
pub(crate) fn node(role: &str) -> Result<Node<Ipc>, IpcFailure> {
    quiet_logs();
    let name = NodeName::new(role).map_err(failed(format!("node name {role}")))?;
    let node = NodeBuilder::new()
        .name(&name)
        .create::<Ipc>()
        .map_err(failed(format!("node {role}")))?;
    remove_dead_nodes();
    Ok(node)
}

/// Removes what processes that died (SIGKILL included) left in shared memory.
pub(crate) fn remove_dead_nodes() {
    let _ = Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            let _ = view.try_remove_stale_resources();
        }
        CallbackProgression::Continue
    });
}

/// Whether the process `pid` holds a live iceoryx2 node named `role`.
pub(crate) fn peer_alive(role: &str, pid: u32) -> bool {
    let mut alive = false;
    let mut dead = false;
    let _ = Node::<Ipc>::list(Config::global_config(), |state| {
        match &state {
            NodeState::Alive(view) => {
                if let Some(d) = view.details() {
                    if d.process_id().value() as u32 == pid && d.name().as_str() == role {
                        alive = true;
                        return CallbackProgression::Stop;
                    }
                }
            }
            NodeState::Dead(_) => dead = true,
            _ => {}
        }
        CallbackProgression::Continue
    });
    if dead {
        remove_dead_nodes();
    }
    alive
}

/// The services of a run by role, and their names under `forage/<run>/`.
pub const SERVICES: [(&str, &str); 4] = [
    ("steps", "steps"),
    ("actions", "actions"),
    ("steps_ready", "steps-ready"),
    ("actions_ready", "actions-ready"),
];

/// The four services of a run: steps and actions (publish-subscribe over byte slices aligned
/// to 64), and an event for each so that the reader can sleep until there is something.
pub(crate) struct Services {
    pub steps: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], ()>,
    pub actions: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], ()>,
    pub steps_ready: iceoryx2::service::port_factory::event::PortFactory<Ipc>,
    pub actions_ready: iceoryx2::service::port_factory::event::PortFactory<Ipc>,
}

impl Services {
    /// Opens the run's services, creating those that do not exist yet.
    pub fn open_or_create(node: &Node<Ipc>, run: &str) -> Result<Services, IpcFailure> {
        let pubsub = |what: &str| {
            node.service_builder(&service_name(run, what)?)
                .publish_subscribe::<[u8]>()
                // Clients in other languages open it with these same settings.
                .payload_alignment(Alignment::new(crate::protocol::ALIGN).expect("power of two"))
                // Nothing sent before a peer subscribes is kept: the handshake comes first.
                .history_size(0)
                .subscriber_max_buffer_size(2)
                .max_publishers(4)
                .max_subscribers(4)
                .open_or_create()
                .map_err(failed(format!("service forage/{run}/{what}")))
        };
        let event = |what: &str| {
            node.service_builder(&service_name(run, what)?)
                .event()
                .max_notifiers(4)
                .max_listeners(4)
                .open_or_create()
                .map_err(failed(format!("service forage/{run}/{what}")))
        };
        let [steps, actions, steps_ready, actions_ready] = SERVICES.map(|(_, what)| what);
        Ok(Services {
            steps: pubsub(steps)?,
            actions: pubsub(actions)?,
            steps_ready: event(steps_ready)?,
            actions_ready: event(actions_ready)?,
        })
    }
}

/// What ended a wait without a message.
pub(crate) enum WaitEnd {
    /// The peer's process is gone.
    PeerGone,
    /// SIGINT or SIGTERM arrived.
    Terminated,
    /// The deadline passed.
    TimedOut,
    /// iceoryx2 failed.
    Failed(IpcFailure),
}

/// Waits until `poll` yields something: on the listener (or spinning, with `spin`), checking
/// the peer (`role`, `pid`; none before the handshake) after every `LIVENESS_CHECK` of silence.
pub(crate) fn wait_for<T>(
    node: &Node<Ipc>,
    listener: &Listener,
    spin: bool,
    peer: Option<(&str, u32)>,
    deadline: Option<Instant>,
    mut poll: impl FnMut() -> Result<Option<T>, IpcFailure>,
) -> Result<T, WaitEnd> {
    let mut quiet_since = Instant::now();
    loop {
        if let Some(found) = poll().map_err(WaitEnd::Failed)? {
            return Ok(found);
        }
        if spin {
            std::hint::spin_loop();
        } else {
            match listener.timed_wait(|_| {}, WAIT_SLICE) {
                Ok(_) => {}
                // A signal interrupts the wait: SIGINT/SIGTERM end it, others do not.
                Err(ListenerWaitError::InterruptSignal) => {
                    if termination_requested(node) {
                        return Err(WaitEnd::Terminated);
                    }
                }
                Err(e) => return Err(WaitEnd::Failed(failed("wait on an event")(e))),
            }
        }
        let now = Instant::now();
        if now.duration_since(quiet_since) >= LIVENESS_CHECK {
            quiet_since = now;
            if termination_requested(node) {
                return Err(WaitEnd::Terminated);
            }
            if let Some((role, pid)) = peer {
                if !peer_alive(role, pid) {
                    // A peer that said goodbye and exited between the poll above and this
                    // check left its last message behind: read it rather than report a death.
                    // (A crashed peer's leftovers were just removed; its last step, if any,
                    // may be gone, and its death is reported as before.)
                    if let Some(found) = poll().map_err(WaitEnd::Failed)? {
                        return Ok(found);
                    }
                    return Err(WaitEnd::PeerGone);
                }
            }
            if deadline.is_some_and(|d| now >= d) {
                return Err(WaitEnd::TimedOut);
            }
        }
    }
}

/// Whether SIGINT or SIGTERM asked this process to stop.
pub(crate) fn termination_requested(node: &Node<Ipc>) -> bool {
    matches!(
        node.wait(Duration::ZERO),
        Err(NodeWaitFailure::TerminationRequest | NodeWaitFailure::Interrupt)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_message_a_gone_peer_left_behind_is_read_not_reported_as_its_death() {
        let node = node("forage-wait-test").unwrap();
        let services =
            Services::open_or_create(&node, &format!("wait-test-{}", std::process::id())).unwrap();
        let listener = services.steps_ready.listener_builder().create().unwrap();
        // No node has this role, so the peer is gone at the first liveness check; the message
        // shows up only once that check is due, as a goodbye sent just before the peer's exit
        // does: only a poll after the check can see it.
        let gone_peer = Some(("forage-no-such-role", std::process::id()));
        let mut first_poll = None;
        // Waiting on the listener (not spinning), the polls fall 100 ms apart, the check
        // right after one: no poll but the check's own lands between the check's being due
        // and the check.
        let got = wait_for(&node, &listener, false, gone_peer, None, || {
            let since = *first_poll.get_or_insert_with(Instant::now);
            Ok((since.elapsed() >= LIVENESS_CHECK).then_some("goodbye"))
        });
        assert!(
            matches!(got, Ok("goodbye")),
            "the message was lost to the death check"
        );
    }
}
