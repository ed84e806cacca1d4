//! The bytes both sides agree on: one `#[repr(C)]` header and the layout of the arrays after it.
//!
//! A step message is one contiguous, 64-byte-aligned slice of shared memory:
//!
//! | section | type | count |
//! | --- | --- | --- |
//! | [`Header`] | 64 bytes | 1 |
//! | the [`StepColumns`] in field order: rewards, episode returns, episode lengths, curriculum distance, terminated, truncated, success, condition code | f32, f32, u32, f32, u8, u8, u8, u8 | N each |
//! | frames, frame-major, row-major (an `[N, 1, height, width]` u8 tensor) | u8 | N·height·width |
//! | final frames: the view each trial that ended on this step ended on, at its arena's place (Gymnasium's `final_obs`); written only for a client whose hello set [`FINAL_FRAMES`], and only where the trial ended | u8 | N·height·width |
//!
//! Every section starts on a 64-byte boundary. An action message is a [`Header`] followed by
//! N·[`ACTION_DIMS`] f32. Both layouts are computed in one place, [`StepLayout`] and
//! [`ActionLayout`], and both sides use them.

use std::fmt::Debug;

use bytemuck::{Pod, Zeroable};

use crate::columns::{
    ColumnMaker, ColumnVisitor, Slices, SlicesMut, StepBuffers, StepColumns, StepOutputs,
    StepResults,
};

/// First word of every message: "FRG2" little-endian.
pub const MAGIC: u32 = u32::from_le_bytes(*b"FRG2");
/// Bumped whenever a layout or the handshake changes (4: the final frames and `flags`).
pub const PROTOCOL_VERSION: u32 = 4;
/// A [`Header::flags`] bit of a hello: "send me the final frames of ended trials". The
/// server renders each ended trial's last view into the step's final-frames section before it
/// starts the next trial (one more render of the batch on steps where a trial ends).
pub const FINAL_FRAMES: u32 = 1;
/// Floats of one arena's action: `[strafe, forward, yaw]`, as `ArenaBatch::step` takes them.
pub const ACTION_DIMS: usize = 3;
/// Every section of a message starts on this boundary.
pub const ALIGN: usize = 64;

/// What a message is.
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MessageKind {
    /// Client to server: "I am here", with the client's protocol version and expected arena
    /// count (0: any).
    Hello = 1,
    /// Server to client: the observation after a step (or the first one after a hello).
    Step = 2,
    /// Client to server: one action per arena.
    Actions = 3,
    /// Server to client: the hello or the actions were refused; `reason` says why.
    Rejected = 4,
    /// Either way: the sender is shutting down cleanly.
    Goodbye = 5,
}

impl MessageKind {
    /// Its name in [`Description`].
    pub fn name(self) -> &'static str {
        match self {
            MessageKind::Hello => "hello",
            MessageKind::Step => "step",
            MessageKind::Actions => "actions",
            MessageKind::Rejected => "rejected",
            MessageKind::Goodbye => "goodbye",
        }
    }

    /// The kind a header's `kind` field names, if any.
    pub fn from_u32(v: u32) -> Option<MessageKind> {
        Some(match v {
            1 => MessageKind::Hello,
            2 => MessageKind::Step,
            3 => MessageKind::Actions,
            4 => MessageKind::Rejected,
            5 => MessageKind::Goodbye,
            _ => return None,
        })
    }
}

/// Why the server refused a client.
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RejectReason {
    /// The client speaks another protocol version.
    Version = 1,
    /// The client expects another arena count.
    ArenaCount = 2,
    /// An action was NaN or infinite; `detail` is the arena.
    NonFiniteAction = 3,
    /// The action message was malformed (wrong arena count or length).
    BadActions = 4,
}

impl RejectReason {
    /// Its name in [`Description`].
    pub fn name(self) -> &'static str {
        match self {
            RejectReason::Version => "version",
            RejectReason::ArenaCount => "arena_count",
            RejectReason::NonFiniteAction => "non_finite_action",
            RejectReason::BadActions => "bad_actions",
        }
    }

    /// The reason a header's `reason` field names, if any.
    pub fn from_u32(v: u32) -> Option<RejectReason> {
        Some(match v {
            1 => RejectReason::Version,
            2 => RejectReason::ArenaCount,
            3 => RejectReason::NonFiniteAction,
            4 => RejectReason::BadActions,
            _ => return None,
        })
    }
}

/// The header every message starts with (64 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
pub struct Header {
    /// [`MAGIC`].
    pub magic: u32,
    /// [`PROTOCOL_VERSION`] of the sender.
    pub version: u32,
    /// A [`MessageKind`].
    pub kind: u32,
    /// Arenas in the batch (for a hello: the count the client expects, 0 for any).
    pub arena_count: u32,
    /// Frame height in rows.
    pub height: u32,
    /// Frame width in pixels.
    pub width: u32,
    /// Decisions the server has stepped since it started serving this client (0: the first
    /// observation); an action message repeats the step it answers.
    pub step: u64,
    /// The sender's process id (the peer watches it for liveness).
    pub pid: u32,
    /// A [`RejectReason`] (0 unless `kind` is `Rejected`).
    pub reason: u32,
    /// More about the reason (the arena of a non-finite action, the server's arena count).
    pub detail: u32,
    /// Which part of the arenas this message carries (0 in lock-step): part `h` holds arenas
    /// `h * arena_count ..` of the run.
    pub part: u32,
    /// Parts the run's arenas are served in: 1 in lock-step, 2 in split mode (`--split 2`),
    /// where the simulator steps one part while the client works on the other.
    pub parts: u32,
    /// Bits such as [`FINAL_FRAMES`]: in a hello, what the client asks for; in a step, what
    /// the server fills.
    pub flags: u32,
    /// In a hello: the connection's id, drawn anew by the client for each connection (0 from
    /// a client that draws none); the server echoes it in every message to that connection.
    /// A hello from the connected process with another session is a new connection of that
    /// process, not a repeat.
    pub session: u32,
    /// Zero; room for a field of later versions.
    pub reserved: u32,
}

impl Header {
    /// A header of `kind` from this process, everything else zero.
    pub fn new(kind: MessageKind) -> Header {
        Header {
            magic: MAGIC,
            version: PROTOCOL_VERSION,
            kind: kind as u32,
            pid: std::process::id(),
            ..Header::zeroed()
        }
    }

    /// The message kind, if the header names a known one.
    pub fn kind(&self) -> Option<MessageKind> {
        MessageKind::from_u32(self.kind)
    }
}

const _: () = assert!(std::mem::size_of::<Header>() == ALIGN);

macro_rules! header_fields {
    ($($field:ident: $dtype:literal $(* $count:literal)?),* $(,)?) => {
        /// The header's fields with their offsets, for clients in other languages.
        pub fn header_fields() -> Vec<Section> {
            vec![$(Section {
                name: stringify!($field),
                dtype: $dtype,
                offset: std::mem::offset_of!(Header, $field),
                count: 1 $(* $count)?,
            }),*]
        }
    };
}
header_fields!(
    magic: "u32", version: "u32", kind: "u32", arena_count: "u32", height: "u32",
    width: "u32", step: "u64", pid: "u32", reason: "u32", detail: "u32", part: "u32",
    parts: "u32", flags: "u32", session: "u32", reserved: "u32",
);

/// Everything a client in another language needs to speak the protocol for `shape`: constants,
/// the header's fields, both messages' sections, the service and node names (`{run}` stands
/// for the run name). `forage-sim protocol --json` prints it; the Python package reads it, so
/// no layout is written down twice.
#[derive(Debug, serde::Serialize)]
pub struct Description {
    /// [`MAGIC`].
    pub magic: u32,
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// [`ALIGN`]: payload alignment of the services and of every section.
    pub align: usize,
    /// [`ACTION_DIMS`].
    pub action_dims: usize,
    /// The shape described.
    pub arenas: usize,
    /// Frame rows.
    pub height: usize,
    /// Frame columns.
    pub width: usize,
    /// The header's fields.
    pub header: Vec<Section>,
    /// [`MessageKind`] values by name.
    pub kinds: Vec<(&'static str, u32)>,
    /// [`RejectReason`] values by name.
    pub reject_reasons: Vec<(&'static str, u32)>,
    /// [`Header::flags`] bits by name ([`FINAL_FRAMES`]).
    pub flags: Vec<(&'static str, u32)>,
    /// Bytes of a step message.
    pub step_len: usize,
    /// Its sections after the header.
    pub step_sections: Vec<Section>,
    /// Bytes of an action message.
    pub action_len: usize,
    /// Its one section after the header: `actions`, f32, arenas·[`ACTION_DIMS`].
    pub action_sections: Vec<Section>,
    /// Service names by role (`steps`, `actions`, `steps_ready`, `actions_ready`).
    pub services: Vec<(&'static str, String)>,
    /// Node names of the server and of a client.
    pub roles: Vec<(&'static str, &'static str)>,
}

impl Description {
    /// The shape described.
    pub fn shape(&self) -> Shape {
        Shape {
            arenas: self.arenas,
            height: self.height,
            width: self.width,
        }
    }

    /// The protocol of a batch of `shape`.
    pub fn new(shape: Shape) -> Description {
        let step = StepLayout::new(shape);
        let actions = ActionLayout::new(shape.arenas);
        use MessageKind::*;
        use RejectReason::*;
        Description {
            magic: MAGIC,
            version: PROTOCOL_VERSION,
            align: ALIGN,
            action_dims: ACTION_DIMS,
            arenas: shape.arenas,
            height: shape.height,
            width: shape.width,
            header: header_fields(),
            kinds: [Hello, Step, Actions, Rejected, Goodbye]
                .map(|k| (k.name(), k as u32))
                .to_vec(),
            reject_reasons: [Version, ArenaCount, NonFiniteAction, BadActions]
                .map(|r| (r.name(), r as u32))
                .to_vec(),
            flags: vec![("final_frames", FINAL_FRAMES)],
            step_len: step.len,
            step_sections: step.sections(),
            action_len: actions.len,
            action_sections: vec![Section {
                name: "actions",
                dtype: "f32",
                offset: ALIGN,
                count: ACTION_DIMS * shape.arenas,
            }],
            services: crate::channel::SERVICES
                .map(|(role, what)| (role, format!("forage/{{run}}/{what}")))
                .to_vec(),
            roles: vec![
                ("server", crate::channel::SERVER_ROLE),
                ("client", crate::channel::CLIENT_ROLE),
            ],
        }
    }
}

fn align(n: usize) -> usize {
    n.div_ceil(ALIGN) * ALIGN
}

/// The shape of a batch: what both sides must agree on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shape {
    /// Arenas.
    pub arenas: usize,
    /// Frame rows.
    pub height: usize,
    /// Frame columns.
    pub width: usize,
}

/// Byte layout of a step message: the header, the [`StepColumns`] in field order, the frames,
/// each section on an [`ALIGN`] boundary.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StepLayout {
    /// The batch shape.
    pub shape: Shape,
    frames: usize,
    /// Total bytes.
    pub len: usize,
}

/// Cuts the columns' sections off the front of a message, in field order.
struct Carve<B> {
    rest: B,
    arenas: usize,
}

fn column_bytes<T>(arenas: usize) -> usize {
    align(std::mem::size_of::<T>() * arenas)
}

impl<'a> ColumnMaker<SlicesMut<'a>> for Carve<&'a mut [u8]> {
    fn make<T: Pod + Debug + PartialEq>(&mut self, _: &'static str) -> &'a mut [T] {
        let (column, rest) =
            std::mem::take(&mut self.rest).split_at_mut(column_bytes::<T>(self.arenas));
        self.rest = rest;
        &mut bytemuck::cast_slice_mut(column)[..self.arenas]
    }
}

impl<'a> ColumnMaker<Slices<'a>> for Carve<&'a [u8]> {
    fn make<T: Pod + Debug + PartialEq>(&mut self, _: &'static str) -> &'a [T] {
        let (column, rest) = self.rest.split_at(column_bytes::<T>(self.arenas));
        self.rest = rest;
        &bytemuck::cast_slice(column)[..self.arenas]
    }
}

/// One section of a message: where it starts and what it holds.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Section {
    /// The column's name (`frames`, `actions`, a header field's name).
    pub name: &'static str,
    /// Element type: `u8`, `u32`, `u64` or `f32`.
    pub dtype: &'static str,
    /// Byte offset from the message's start.
    pub offset: usize,
    /// Elements.
    pub count: usize,
}

/// Lays the column sections out one after another, after the header.
struct ColumnSections(Vec<Section>, usize);

/// The column sections of a step of `arenas`, and the offset just after them (where the
/// frames start).
fn column_sections(arenas: usize) -> ColumnSections {
    let mut columns = ColumnSections(Vec::new(), ALIGN);
    StepBuffers::new(arenas).columns().visit(&mut columns);
    columns
}
impl ColumnVisitor for ColumnSections {
    fn visit<T: Pod>(&mut self, name: &'static str, column: &[T]) {
        self.0.push(Section {
            name,
            dtype: std::any::type_name::<T>(),
            offset: self.1,
            count: column.len(),
        });
        self.1 += column_bytes::<T>(column.len());
    }
}

impl StepLayout {
    /// The layout for `shape`.
    pub fn new(shape: Shape) -> StepLayout {
        let n = shape.arenas;
        let frames = column_sections(n).1;
        StepLayout {
            shape,
            frames,
            len: frames + 2 * align(n * shape.height * shape.width),
        }
    }

    fn final_frames(&self) -> usize {
        self.frames + align(self.frame_bytes())
    }

    /// Every section after the header, in order: the columns, then `frames` and
    /// `final_frames` (u8, `arenas·height·width` each). What another language's client reads
    /// the message by (`forage-sim protocol`).
    pub fn sections(&self) -> Vec<Section> {
        let mut sections = column_sections(self.shape.arenas).0;
        sections.push(Section {
            name: "frames",
            dtype: "u8",
            offset: self.frames,
            count: self.frame_bytes(),
        });
        sections.push(Section {
            name: "final_frames",
            dtype: "u8",
            offset: self.final_frames(),
            count: self.frame_bytes(),
        });
        sections
    }

    /// Splits a step message's bytes into its sections, to be written.
    ///
    /// `bytes` must be `len` long and 4-byte aligned (iceoryx2 hands out 64-byte-aligned
    /// payloads; see the services in `server.rs`).
    pub fn split_mut<'a>(&self, bytes: &'a mut [u8]) -> StepSlots<'a> {
        assert_eq!(bytes.len(), self.len, "step message length");
        let (head, rest) = bytes.split_at_mut(ALIGN);
        let (columns, rest) = rest.split_at_mut(self.frames - ALIGN);
        let (frames, final_frames) = rest.split_at_mut(self.final_frames() - self.frames);
        StepSlots {
            header: bytemuck::from_bytes_mut(head),
            columns: StepColumns::build(&mut Carve {
                rest: columns,
                arenas: self.shape.arenas,
            }),
            frames: &mut frames[..self.frame_bytes()],
            final_frames: &mut final_frames[..self.frame_bytes()],
        }
    }

    /// Reads a step message's sections in place.
    pub fn split<'a>(&self, bytes: &'a [u8]) -> StepView<'a> {
        assert_eq!(bytes.len(), self.len, "step message length");
        StepView {
            header: bytemuck::from_bytes(&bytes[..ALIGN]),
            columns: StepColumns::build(&mut Carve {
                rest: &bytes[ALIGN..self.frames],
                arenas: self.shape.arenas,
            }),
            frames: &bytes[self.frames..][..self.frame_bytes()],
            final_frames: &bytes[self.final_frames()..][..self.frame_bytes()],
        }
    }

    fn frame_bytes(&self) -> usize {
        self.shape.arenas * self.shape.height * self.shape.width
    }
}

/// A step message's sections, to be written in place (the server's side).
pub struct StepSlots<'a> {
    /// The header.
    pub header: &'a mut Header,
    /// The per-arena results (what `forage_sim::ArenaBatch::step` writes).
    pub columns: StepOutputs<'a>,
    /// Every frame, frame-major, row-major.
    pub frames: &'a mut [u8],
    /// The final frames of ended trials (see the module's table), same layout.
    pub final_frames: &'a mut [u8],
}

/// A step message's sections, read in place (the client's side).
#[derive(Clone, Copy)]
pub struct StepView<'a> {
    /// The header.
    pub header: &'a Header,
    /// The per-arena results.
    pub columns: StepResults<'a>,
    /// Every frame, frame-major, row-major.
    pub frames: &'a [u8],
    /// The final frames of ended trials, where the header's `flags` has [`FINAL_FRAMES`] and
    /// the arena's trial ended on this step; stale bytes elsewhere.
    pub final_frames: &'a [u8],
}

/// Byte layout of an action message: the header, then `arenas` actions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ActionLayout {
    /// Arenas.
    pub arenas: usize,
    /// Total bytes.
    pub len: usize,
}

impl ActionLayout {
    /// The layout for `arenas` actions.
    pub fn new(arenas: usize) -> ActionLayout {
        ActionLayout {
            arenas,
            len: ALIGN + align(4 * ACTION_DIMS * arenas),
        }
    }

    /// Header and actions, to be written.
    pub fn split_mut<'a>(&self, bytes: &'a mut [u8]) -> (&'a mut Header, &'a mut [[f32; 3]]) {
        let (head, rest) = bytes.split_at_mut(ALIGN);
        let actions = bytemuck::cast_slice_mut(&mut rest[..4 * ACTION_DIMS * self.arenas]);
        (bytemuck::from_bytes_mut(head), actions)
    }

    /// Header and actions, read in place.
    pub fn split<'a>(&self, bytes: &'a [u8]) -> (&'a Header, &'a [[f32; 3]]) {
        let actions = bytemuck::cast_slice(&bytes[ALIGN..][..4 * ACTION_DIMS * self.arenas]);
        (bytemuck::from_bytes(&bytes[..ALIGN]), actions)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A buffer aligned like iceoryx2's payloads.
    fn aligned(len: usize) -> Vec<u64> {
        vec![0u64; len.div_ceil(8)]
    }

    #[test]
    fn sections_are_aligned_disjoint_and_round_trip() {
        let layout = StepLayout::new(Shape {
            arenas: 5,
            height: 86,
            width: 155,
        });
        // Header, eight column sections of one 64-byte block each (5 arenas), the frames.
        assert_eq!(layout.frames, 9 * ALIGN);
        assert_eq!(layout.len, layout.frames + 2 * align(5 * 86 * 155));

        let mut words = aligned(layout.len);
        let bytes = &mut bytemuck::cast_slice_mut(&mut words)[..layout.len];
        let base = bytes.as_ptr() as usize;
        let slots = layout.split_mut(bytes);
        let starts = [
            slots.columns.rewards.as_ptr() as usize,
            slots.columns.episode_return.as_ptr() as usize,
            slots.columns.episode_length.as_ptr() as usize,
            slots.columns.distance.as_ptr() as usize,
            slots.columns.terminated.as_ptr() as usize,
            slots.columns.truncated.as_ptr() as usize,
            slots.columns.success.as_ptr() as usize,
            slots.columns.condition.as_ptr() as usize,
            slots.frames.as_ptr() as usize,
            slots.final_frames.as_ptr() as usize,
        ]
        .map(|p| p - base);
        let after_frames = 576 + align(5 * 86 * 155);
        assert_eq!(
            starts,
            [64, 128, 192, 256, 320, 384, 448, 512, 576, after_frames]
        );
        // What other languages read by: the same offsets, in the same order.
        let described: Vec<usize> = layout.sections().iter().map(|s| s.offset).collect();
        assert_eq!(described, starts);
        *slots.header = Header::new(MessageKind::Step);
        slots.columns.rewards[4] = 20.0;
        slots.columns.episode_return[0] = -1.5;
        slots.columns.episode_length[2] = 77;
        slots.columns.distance[3] = 4.5;
        slots.columns.terminated[1] = 1;
        slots.columns.truncated[3] = 1;
        slots.columns.success[4] = 1;
        slots.columns.condition[2] = 5;
        slots.frames[5 * 86 * 155 - 1] = 9;
        slots.final_frames[0] = 7;
        let view = layout.split(bytes);
        let c = view.columns;
        assert_eq!(view.header.kind(), Some(MessageKind::Step));
        assert_eq!(c.rewards, &[0.0, 0.0, 0.0, 0.0, 20.0]);
        assert_eq!(c.episode_return[0], -1.5);
        assert_eq!(c.episode_length, &[0, 0, 77, 0, 0]);
        assert_eq!(c.distance, &[0.0, 0.0, 0.0, 4.5, 0.0]);
        assert_eq!(c.terminated, &[0, 1, 0, 0, 0]);
        assert_eq!(c.truncated, &[0, 0, 0, 1, 0]);
        assert_eq!(c.success, &[0, 0, 0, 0, 1]);
        assert_eq!(c.condition, &[0, 0, 5, 0, 0]);
        assert_eq!(view.frames[5 * 86 * 155 - 1], 9);
        assert_eq!(view.frames.len(), 5 * 86 * 155);
        assert_eq!(
            (view.final_frames[0], view.final_frames.len()),
            (7, 5 * 86 * 155)
        );
        assert_eq!(view.frames[0], 0, "the sections do not overlap");
    }

    #[test]
    fn the_described_header_covers_every_byte_in_order() {
        let size = |dtype: &str| match dtype {
            "u32" | "f32" => 4,
            "u64" => 8,
            other => panic!("{other}"),
        };
        let mut at = 0;
        for field in header_fields() {
            assert_eq!(field.offset, at, "{}", field.name);
            at += size(field.dtype) * field.count;
        }
        assert_eq!(at, std::mem::size_of::<Header>());
        let d = Description::new(Shape {
            arenas: 3,
            height: 2,
            width: 2,
        });
        assert_eq!(d.step_len, StepLayout::new(d.shape()).len);
        assert_eq!(d.action_len, ActionLayout::new(3).len);
        assert_eq!(d.kinds.len(), 5);
    }

    #[test]
    fn actions_round_trip() {
        let layout = ActionLayout::new(2);
        let mut words = aligned(layout.len);
        let bytes = &mut bytemuck::cast_slice_mut(&mut words)[..layout.len];
        let (header, actions) = layout.split_mut(bytes);
        *header = Header::new(MessageKind::Actions);
        actions[1] = [0.5, -1.0, 0.0];
        // 2 actions are 24 bytes of a 64-byte section: the rest is padding.
        let (header, actions) = layout.split(bytes);
        assert_eq!(header.kind(), Some(MessageKind::Actions));
        assert_eq!(actions, &[[0.0; 3], [0.5, -1.0, 0.0]]);
    }
}
