//! Where a step writes its results: caller-owned struct-of-arrays columns, one slot per
//! arena, so the IPC layer can hand in slices of a shared-memory sample and nothing is copied.
//! The columns are defined once, in `forage_ipc::columns`, the crate both sides share.

pub use forage_ipc::columns::{StepBuffers, StepColumns, StepOutputs, StepResults};
