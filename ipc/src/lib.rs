//! Zero-copy shared memory between `forage-sim` and its clients (the trainer, benchmarks).
//!
//! The simulator publishes every step as one iceoryx2 sample: a [`protocol::Header`], the
//! per-arena results, then every frame, laid out by [`protocol::StepLayout`]. It renders
//! straight into the loaned sample; the client reads it in place ([`ReceivedStep`]) and writes its
//! actions into a loaned sample of its own ([`Client::send_with`]). Nothing is serialised.
//!
//! A run (`--run NAME`, default `forage`) owns four services, `forage/<run>/steps`,
//! `.../actions`, `.../steps-ready` and `.../actions-ready`; runs with different names never
//! see each other. Readers sleep on the events (or spin, with `spin(true)`).
//!
//! The handshake: the client subscribes, then says hello until the server answers with the
//! first observation (iceoryx2 drops what is sent before a peer subscribes). The answer's
//! header carries the protocol version and the shape; a mismatch is a clear
//! [`ConnectError`]. Either side notices a dead peer (SIGKILL included, which iceoryx2 does
//! not report by itself) by checking that the peer's node is alive after
//! [`channel::LIVENESS_CHECK`] of silence, and removes what dead processes left in shared
//! memory when it starts.

pub mod channel;
pub mod client;
pub mod columns;
pub mod protocol;
pub mod server;

pub use client::{Client, ClientBuilder, ConnectError, ReceivedStep, RecvError, SendError};
pub use columns::{StepBuffers, StepColumns, StepOutputs, StepResults};
pub use protocol::{
    Description, Shape, StepSlots, StepView, ACTION_DIMS, FINAL_FRAMES, PROTOCOL_VERSION,
};
pub use server::{Actions, IgnoredMessages, ServeError, Server, ServerBuilder, ServerCreateError};
