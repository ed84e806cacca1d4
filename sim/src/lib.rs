//! The arenas of the Mouse vs. AI visual foraging task, stepped many at a time.
//!
//! A map ([`scene`]) is plain data; its trunks and walls form one immutable rapier world
//! ([`physics`]); each [`Arena`] moves its agent through that world by the competition build's
//! rules ([`config::TaskConfig`]), keeps its own curriculum ([`curriculum`]) and carries a
//! perturbation [`Condition`]; an [`ArenaBatch`] steps them all in parallel into caller-owned
//! buffers ([`StepOutputs`]).

pub mod arena;
pub mod batch;
pub mod bench;
pub mod camera;
pub mod condition;
pub mod config;
pub mod curriculum;
pub mod error;
pub mod outputs;
pub mod physics;
pub mod render;
pub mod scene;
pub mod serve;
pub mod snapshot;
pub mod wanderer;

pub use arena::Arena;
pub use batch::{ArenaBatch, BatchState};
pub use condition::{Condition, ConditionSchedule, UnknownCondition};
pub use config::{BatchConfig, LayoutMode, TaskConfig, MAX_ARENAS};
pub use curriculum::{CurriculumConfig, CurriculumMode};
pub use error::{BatchError, StepError};
pub use outputs::{StepBuffers, StepColumns, StepOutputs, StepResults};
