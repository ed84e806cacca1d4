//! ONNX export of a policy in the interface the competition's build loads (ML-Agents 2.0.1
//! through Barracuda 2.0; `shared/DESIGN.md` §7).
//!
//! burn has no ONNX export: [`proto`] holds the few `onnx.proto` messages as prost structs,
//! [`graph`] turns burn modules into operators (each model's `onnx` method sits beside its
//! `forward`), and [`export`] wraps the actor in ML-Agents' inputs, outputs and constants.

mod export;
mod graph;
mod probe;
pub mod proto;

pub use export::{
    export, export_ensemble, write, ExportError, ACTION_TRANSFORM, IR_VERSION, OPSET, OUTPUTS,
};
pub use graph::{attr_float, attr_int, attr_ints, Graph, Scope};
pub use probe::{write_probe, ProbeError};
