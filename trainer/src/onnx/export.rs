//! The ML-Agents 2.0 actor interface around a forage policy.
//!
//! - Input `obs_0`, float `[batch, 1, 86, 155]`: the camera's grey levels in [0, 1] (pixel / 255),
//!   as ML-Agents feeds a visual observation. forage's observation scaling or running
//!   normalisation follows as constants (`Mul`, `Add`).
//! - Outputs, in order: `version_number` [1] = 3, `memory_size` [1] = 0,
//!   `continuous_actions` [batch, 3] (sampled: mean + std · `RandomNormalLike`),
//!   `continuous_action_output_shape` [1] = 3, `deterministic_continuous_actions` [batch, 3]
//!   (the mean). The constants are initializers behind `Identity` nodes.
//! - Both action outputs go through [`ACTION_TRANSFORM`], `Clip(-1, 1)`: forage's arenas move
//!   the agent by `clip(a, -1, 1)` of the raw Gaussian action, so the build, given the clipped
//!   value, moves it exactly as training did. ML-Agents' own exporter writes
//!   `clamp(a, -3, 3) / 3` because its trainer applies actions that way; with forage's policy
//!   that would shrink every move by 3.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use prost::Message;

use super::graph::{attr_float, attr_int, attr_ints, Graph, Scope};
use super::proto::{
    Dimension, ModelProto, OperatorSetIdProto, StringStringEntryProto, TensorShapeProto,
    TensorTypeProto, TypeProto, ValueInfoProto, FLOAT,
};
use crate::model::{NormScope, ObsNorm, Policy, PolicyConfig, FRAME_VARIANCE_FLOOR, LOCAL_WINDOW};

/// The operator set: ML-Agents 2.0 exports opset 9 (`Clip` with attribute bounds).
pub const OPSET: i64 = 9;
/// The IR version ML-Agents 2.0 writes with opset 9.
pub const IR_VERSION: i64 = 4;
/// What both action outputs apply to the policy's raw action.
pub const ACTION_TRANSFORM: &str = "clip(x, -1, 1)";
/// The graph's outputs, in the order the build reads them.
pub const OUTPUTS: [&str; 5] = [
    "version_number",
    "memory_size",
    "continuous_actions",
    "continuous_action_output_shape",
    "deterministic_continuous_actions",
];
/// ML-Agents' model version for 2.x exports.
const VERSION_NUMBER: f32 = 3.0;

/// Why an export could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The file system failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
}

fn tensor_info(name: &str, dims: &[Option<usize>]) -> ValueInfoProto {
    let dim = dims
        .iter()
        .map(|d| match d {
            Some(n) => Dimension {
                dim_value: Some(*n as i64),
                dim_param: None,
            },
            None => Dimension {
                dim_value: None,
                dim_param: Some("batch".into()),
            },
        })
        .collect();
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto {
                elem_type: FLOAT,
                shape: Some(TensorShapeProto { dim }),
            }),
        }),
    }
}

/// `centred / sqrt(var + FRAME_VARIANCE_FLOOR)`: the last operators of the frame and local
/// standardisations, as `ObsNorm` computes them (`Add` of the floor, `Sqrt`, `Div`).
fn divide_by_deviation(g: &mut Graph, normalizer: &Scope, centred: &str, var: &str) -> String {
    let floor = g.constant(
        normalizer.param("variance_floor"),
        &[1],
        &[FRAME_VARIANCE_FLOOR as f32],
    );
    let floored = g.op(normalizer, "Add", &[var, &floor], vec![]);
    let std = g.op(normalizer, "Sqrt", &[&floored], vec![]);
    g.op(normalizer, "Div", &[centred, &std], vec![])
}

/// The ONNX model of `policy` (built as `config`) with its observation statistics `norm`;
/// `metadata` goes into the file's metadata (checkpoint, step).
pub fn export<B: Backend>(
    policy: &Policy<B>,
    config: &PolicyConfig,
    norm: &ObsNorm,
    metadata: &[(&str, String)],
) -> ModelProto {
    export_ensemble(&[(policy, config, norm)], metadata)
}

/// One member's part of the graph: its normalisation of `obs_0` and its network, up to the
/// action mean (`[batch, 3]`, the returned name).
fn member_mean<B: Backend>(g: &mut Graph, policy: &Policy<B>, norm: &ObsNorm) -> String {
    let root = Scope::root();
    // obs_0 is pixel / 255; forage's networks see a·pixel + b.
    let normalizer = root
        .child("network_body")
        .child("observation_encoder")
        .child("normalizer");
    let x = match (norm.enabled, norm.scope) {
        (false, _) => "obs_0".to_string(),
        (true, NormScope::Running) => {
            let (a, b) = norm.frame_affine(|| unreachable!("running statistics"));
            let scale = g.constant(normalizer.param("scale"), &[1], &[a * 255.0]);
            let shift = g.constant(normalizer.param("shift"), &[1], &[b]);
            let scaled = g.op(&normalizer, "Mul", &["obs_0", &scale], vec![]);
            g.op(&normalizer, "Add", &[&scaled, &shift], vec![])
        }
        (true, NormScope::Frame) => {
            // (x - mean) / sqrt(var + floor) per frame; the frames have one channel, so
            // GlobalAveragePool is the frame's mean.
            let mean = g.op(&normalizer, "GlobalAveragePool", &["obs_0"], vec![]); // [batch, 1, 1, 1]
            let centred = g.op(&normalizer, "Sub", &["obs_0", &mean], vec![]);
            let squares = g.op(&normalizer, "Mul", &[&centred, &centred], vec![]);
            let var = g.op(&normalizer, "GlobalAveragePool", &[&squares], vec![]);
            divide_by_deviation(g, &normalizer, &centred, &var)
        }
        (true, NormScope::Local) => {
            // (x - mean) / sqrt(var + floor) over each pixel's LOCAL_WINDOW² neighbourhood,
            // the border's pixels outside the frame not counted (count_include_pad 0).
            let k = LOCAL_WINDOW as i64;
            let pool = || {
                vec![
                    attr_ints("kernel_shape", &[k, k]),
                    attr_ints("pads", &[k / 2; 4]),
                    attr_ints("strides", &[1, 1]),
                    attr_int("count_include_pad", 0),
                ]
            };
            let mean = g.op(&normalizer, "AveragePool", &["obs_0"], pool()); // [batch, 1, h, w]
            let squares = g.op(&normalizer, "Mul", &["obs_0", "obs_0"], vec![]);
            let mean_square = g.op(&normalizer, "AveragePool", &[&squares], pool());
            let mean_squared = g.op(&normalizer, "Mul", &[&mean, &mean], vec![]);
            let var = g.op(&normalizer, "Sub", &[&mean_square, &mean_squared], vec![]);
            // E[x²] - E[x]² can fall a rounding below 0 on a flat patch.
            let var = g.op(&normalizer, "Relu", &[&var], vec![]);
            let centred = g.op(&normalizer, "Sub", &["obs_0", &mean], vec![]);
            divide_by_deviation(g, &normalizer, &centred, &var)
        }
    };

    policy.onnx_mean(g, &x) // [batch, 3]
}

/// The ONNX model of an ensemble (`eval --with`): each member's normalisation and network
/// on the same `obs_0`, the action mean the average of theirs and the log-std the log of
/// their standard deviations' average, as [`crate::eval::evaluate_ensemble`] acts. The
/// first member keeps ML-Agents' names; member i after it is written under
/// `ensemble.<i>.`. One member is [`export`]'s file, bit for bit. The members must share
/// the first one's frame size and action count (panics otherwise: the callers check).
pub fn export_ensemble<B: Backend>(
    members: &[(&Policy<B>, &PolicyConfig, &ObsNorm)],
    metadata: &[(&str, String)],
) -> ModelProto {
    let config = members[0].1;
    let mut g = Graph::default();
    let root = Scope::root();
    let mut means = Vec::with_capacity(members.len());
    for (i, (policy, member, norm)) in members.iter().enumerate() {
        assert_eq!(
            (member.height, member.width, member.action_dims),
            (config.height, config.width, config.action_dims),
            "ensemble member {i}: another frame size or action count than the first's"
        );
        g.prefix = if i == 0 {
            String::new()
        } else {
            format!("ensemble.{i}.")
        };
        means.push(member_mean(&mut g, policy, norm));
    }
    g.prefix = String::new();
    let ensemble = root.child("ensemble");
    let sum = means[1..].iter().fold(means[0].clone(), |sum, m| {
        g.op(&ensemble, "Add", &[&sum, m], vec![])
    });
    let mean = if means.len() == 1 {
        sum
    } else {
        let share = g.constant(ensemble.param("share"), &[1], &[1.0 / means.len() as f32]);
        g.op(&ensemble, "Mul", &[&sum, &share], vec![])
    }; // [batch, 3]
    let dist = root.child("action_model").child("_continuous_distribution");
    let dims = config.action_dims;
    let policies: Vec<_> = members.iter().map(|(p, _, _)| *p).collect();
    let log_std = crate::eval::ensemble_log_std(&policies);
    let log_sigma = g.constant(dist.param("log_sigma"), &[1, dims], &log_std);
    // ML-Agents broadcasts the log-std to the batch as mu · 0 + log_sigma.
    let zero = g.constant(dist.param("zero"), &[1], &[0.0]);
    let zeros = g.op(&dist, "Mul", &[&mean, &zero], vec![]);
    let log_sigma = g.op(&dist, "Add", &[&zeros, &log_sigma], vec![]);
    let std = g.op(&dist, "Exp", &[&log_sigma], vec![]);
    let noise = g.op(
        &dist,
        "RandomNormalLike",
        &[&mean],
        vec![
            attr_int("dtype", FLOAT as i64),
            attr_float("mean", 0.0),
            attr_float("scale", 1.0),
        ],
    );
    let spread = g.op(&dist, "Mul", &[&std, &noise], vec![]);
    let sample = g.op(&dist, "Add", &[&mean, &spread], vec![]);
    let actions = root.child("action_model");
    let clip = || vec![attr_float("min", -1.0), attr_float("max", 1.0)];
    g.op_into(&actions, "Clip", &[&sample], clip(), "continuous_actions");
    g.op_into(
        &actions,
        "Clip",
        &[&mean],
        clip(),
        "deterministic_continuous_actions",
    );
    for (output, value) in [
        ("version_number", VERSION_NUMBER),
        ("memory_size", 0.0),
        ("continuous_action_output_shape", dims as f32),
    ] {
        let constant = g.constant(format!("{output}_value"), &[1], &[value]);
        g.op_into(&root, "Identity", &[&constant], vec![], output);
    }

    let [h, w] = [config.height, config.width];
    let output_dims = |name: &str| match name {
        "continuous_actions" | "deterministic_continuous_actions" => vec![None, Some(dims)],
        _ => vec![Some(1)],
    };
    let graph = super::proto::GraphProto {
        node: g.nodes,
        name: "forage policy".into(),
        initializer: g.initializers,
        input: vec![tensor_info("obs_0", &[None, Some(1), Some(h), Some(w)])],
        output: OUTPUTS
            .iter()
            .map(|name| tensor_info(name, &output_dims(name)))
            .collect(),
    };
    let kinds: Vec<&str> = members.iter().map(|(_, c, _)| c.kind.name()).collect();
    let mut props = vec![
        ("forage.model", kinds.join(" + ")),
        ("forage.action_transform", ACTION_TRANSFORM.to_string()),
        ("forage.observation", "obs_0 = pixel / 255".to_string()),
    ];
    props.extend(metadata.iter().map(|(k, v)| (*k, v.clone())));
    ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        producer_name: "forage".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: format!(
            "forage {} policy in ML-Agents 2.0's actor interface; actions {ACTION_TRANSFORM}",
            kinds.join(" + ")
        ),
        graph: Some(graph),
        metadata_props: props
            .into_iter()
            .map(|(key, value)| StringStringEntryProto {
                key: key.into(),
                value,
            })
            .collect(),
    }
}

/// Writes `model` to `path` atomically (a temporary file beside it, then a rename).
pub fn write(model: &ModelProto, path: &Path) -> Result<(), ExportError> {
    let io = |source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    };
    let tmp = path.with_extension("onnx.tmp");
    std::fs::write(&tmp, model.encode_to_vec()).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use burn::backend::NdArray;

    use super::*;
    use crate::model::ModelKind;
    use crate::onnx::proto::{AttributeProto, NodeProto, TensorProto};

    /// Operators Barracuda 2.0 imports (its `ONNXModelImporter`), of those an export may use.
    const BARRACUDA_OPS: [&str; 20] = [
        "Conv",
        "Gemm",
        "MatMul",
        "Relu",
        "LeakyRelu",
        "Sigmoid",
        "Softmax",
        "Exp",
        "Mul",
        "Add",
        "Sub",
        "Div",
        "Clip",
        "Reshape",
        "Flatten",
        "RandomNormalLike",
        "Identity",
        "GlobalAveragePool",
        "AveragePool",
        "Sqrt",
    ];

    fn exported(kind: ModelKind) -> ModelProto {
        exported_scoped(kind, NormScope::Running)
    }

    fn exported_scoped(kind: ModelKind, scope: NormScope) -> ModelProto {
        let config = PolicyConfig::new(kind);
        let policy = config.init::<NdArray>(&Default::default());
        let mut norm = ObsNorm::new(kind.normalises()).with_scope(scope);
        norm.update(&[10, 200, 30, 90]);
        let model = export(&policy, &config, &norm, &[("forage.step", "7".into())]);
        // What a reader gets back from the bytes.
        ModelProto::decode(model.encode_to_vec().as_slice()).expect("decodes")
    }

    fn dims(info: &ValueInfoProto) -> Vec<String> {
        let tensor = info.r#type.as_ref().unwrap().tensor_type.as_ref().unwrap();
        assert_eq!(tensor.elem_type, FLOAT, "{}", info.name);
        let shape = tensor.shape.as_ref().unwrap();
        shape
            .dim
            .iter()
            .map(|d| match (&d.dim_value, &d.dim_param) {
                (Some(v), None) => v.to_string(),
                (None, Some(p)) => p.clone(),
                other => panic!("{}: dimension {other:?}", info.name),
            })
            .collect()
    }

    fn floats(t: &TensorProto) -> Vec<f32> {
        t.raw_data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect()
    }

    fn attr<'a>(attrs: &'a [AttributeProto], name: &str) -> &'a AttributeProto {
        attrs.iter().find(|a| a.name == name).unwrap()
    }

    #[test]
    fn the_file_has_ml_agents_inputs_outputs_and_constants() {
        let model = exported(ModelKind::SimpleGluNorm);
        assert_eq!((model.ir_version, model.opset_import[0].version), (4, 9));
        let graph = model.graph.as_ref().unwrap();
        assert_eq!(graph.input.len(), 1, "obs_0 only");
        assert_eq!(graph.input[0].name, "obs_0");
        assert_eq!(dims(&graph.input[0]), ["batch", "1", "86", "155"]);
        let outputs: Vec<_> = graph.output.iter().map(|o| o.name.as_str()).collect();
        assert_eq!(outputs, OUTPUTS);
        for o in &graph.output {
            let expected = if o.name.ends_with("continuous_actions") {
                vec!["batch", "3"]
            } else {
                vec!["1"]
            };
            assert_eq!(dims(o), expected, "{}", o.name);
        }
        // Each constant output is an Identity of an initializer with the interface's value.
        let init = |name: &str| graph.initializer.iter().find(|t| t.name == name);
        for (output, value) in [
            ("version_number", 3.0),
            ("memory_size", 0.0),
            ("continuous_action_output_shape", 3.0),
        ] {
            let node = graph.node.iter().find(|n| n.output == [output]).unwrap();
            assert_eq!(node.op_type, "Identity");
            assert_eq!(floats(init(&node.input[0]).unwrap()), [value], "{output}");
        }
        for output in ["continuous_actions", "deterministic_continuous_actions"] {
            let node = graph.node.iter().find(|n| n.output == [output]).unwrap();
            assert_eq!(node.op_type, "Clip", "{output}: {ACTION_TRANSFORM}");
            assert_eq!(attr(&node.attribute, "min").f, Some(-1.0));
            assert_eq!(attr(&node.attribute, "max").f, Some(1.0));
        }
        let meta: Vec<_> = model
            .metadata_props
            .iter()
            .map(|p| p.key.as_str())
            .collect();
        assert!(meta.contains(&"forage.step"), "{meta:?}");
    }

    #[test]
    fn every_model_is_a_topological_graph_of_barracuda_operators_named_as_ml_agents() {
        let scoped = [NormScope::Frame, NormScope::Local].map(|scope| {
            let kind = ModelKind::SimpleGluNorm;
            (kind, exported_scoped(kind, scope))
        });
        let models = ModelKind::ALL.map(|kind| (kind, exported(kind)));
        for (kind, model) in models.iter().chain(&scoped) {
            let graph = model.graph.as_ref().unwrap();
            let mut known: HashSet<&str> =
                graph.initializer.iter().map(|t| t.name.as_str()).collect();
            known.insert("obs_0");
            for node in &graph.node {
                assert!(
                    BARRACUDA_OPS.contains(&node.op_type.as_str()),
                    "{kind:?}: {}",
                    node.op_type
                );
                for input in &node.input {
                    assert!(
                        known.contains(input.as_str()),
                        "{kind:?}: {} reads {input} before it is made",
                        node.name
                    );
                }
                for output in &node.output {
                    assert!(known.insert(output), "{kind:?}: {output} made twice");
                }
                if node.op_type == "Gemm" {
                    assert_eq!(attr(&node.attribute, "transB").i, Some(1), "{}", node.name);
                }
            }
            for output in OUTPUTS {
                assert!(known.contains(output), "{kind:?}: no {output}");
            }
            let init = |name: &str| graph.initializer.iter().find(|t| t.name == name);
            let mu = init("action_model._continuous_distribution.mu.weight").unwrap();
            assert_eq!(mu.dims, [3, 256], "{kind:?}: PyTorch's [out, in]");
            let encoder = "network_body.observation_encoder.processors.0";
            assert!(
                graph
                    .initializer
                    .iter()
                    .any(|t| t.name.starts_with(encoder)),
                "{kind:?}: no {encoder}.*"
            );
            let glu = init("network_body._body_endoder.seq_layers.0.weight");
            assert_eq!(glu.is_some(), kind.has_glu(), "{kind:?}");
            let normalizer = init("network_body.observation_encoder.normalizer.scale")
                .or_else(|| init("network_body.observation_encoder.normalizer.variance_floor"));
            assert_eq!(normalizer.is_some(), kind.normalises(), "{kind:?}");
        }
    }

    #[test]
    fn the_normalisation_folds_into_a_scale_and_a_shift_of_obs_0() {
        let model = exported(ModelKind::SimpleNorm);
        let graph = model.graph.unwrap();
        let mut norm = ObsNorm::new(true);
        norm.update(&[10, 200, 30, 90]);
        let (a, b) = norm.frame_affine(|| unreachable!());
        let value = |name: &str| floats(graph.initializer.iter().find(|t| t.name == name).unwrap());
        let prefix = "network_body.observation_encoder.normalizer";
        assert_eq!(value(&format!("{prefix}.scale")), [a * 255.0]);
        assert_eq!(value(&format!("{prefix}.shift")), [b]);
        let first = &graph.node[0];
        assert_eq!(
            (first.op_type.as_str(), first.input[0].as_str()),
            ("Mul", "obs_0")
        );
    }

    #[test]
    fn frame_scoped_normalisation_is_each_frames_mean_and_deviation_from_obs_0() {
        let graph = exported_scoped(ModelKind::SimpleGluNorm, NormScope::Frame)
            .graph
            .unwrap();
        let ops: Vec<&str> = graph.node[..7].iter().map(|n| n.op_type.as_str()).collect();
        assert_eq!(
            ops,
            [
                "GlobalAveragePool",
                "Sub",
                "Mul",
                "GlobalAveragePool",
                "Add",
                "Sqrt",
                "Div"
            ]
        );
        assert_eq!(graph.node[0].input, ["obs_0"]);
        // The encoder reads the quotient.
        assert_eq!(graph.node[7].input[0], graph.node[6].output[0]);
        let floor = graph
            .initializer
            .iter()
            .find(|t| t.name == "network_body.observation_encoder.normalizer.variance_floor")
            .unwrap();
        assert_eq!(floats(floor), [FRAME_VARIANCE_FLOOR as f32]);
    }

    #[test]
    fn locally_scoped_normalisation_pools_each_pixels_window_from_obs_0() {
        let graph = exported_scoped(ModelKind::SimpleGluNorm, NormScope::Local)
            .graph
            .unwrap();
        let pools: Vec<&NodeProto> = graph
            .node
            .iter()
            .filter(|n| n.op_type == "AveragePool")
            .collect();
        assert_eq!(pools.len(), 2);
        assert_eq!(pools[0].input, ["obs_0"]);
        let k = LOCAL_WINDOW as i64;
        for pool in pools {
            assert_eq!(attr(&pool.attribute, "kernel_shape").ints, [k, k]);
            assert_eq!(attr(&pool.attribute, "pads").ints, [k / 2; 4]);
            assert_eq!(attr(&pool.attribute, "count_include_pad").i, Some(0));
        }
        let divide = graph.node.iter().position(|n| n.op_type == "Div").unwrap();
        assert_eq!(
            graph.node[divide + 1].input[0],
            graph.node[divide].output[0]
        );
    }
}
