//! Building an ONNX graph from burn modules: weights become initializers, each layer one or
//! two operators, named as PyTorch 1.13 names ML-Agents' export (node
//! `/network_body/observation_encoder/processors.0/conv_layers/conv_layers.0/Conv`, weight
//! `network_body.observation_encoder.processors.0.conv_layers.0.weight`).

use std::collections::HashSet;

use burn::module::Param;
use burn::nn::conv::Conv2d;
use burn::nn::Linear;
use burn::prelude::*;

use super::proto::{attribute_type, AttributeProto, NodeProto, TensorProto, FLOAT, INT64};

/// A module's place in the exported names: its dotted parameter path and its node scope.
///
/// PyTorch gives a node scope segment to each module whose `forward` ran, named relative to
/// the nearest such ancestor: a `ModuleList` entry is one segment (`processors.0`), the child
/// of a called `Sequential` is `conv_layers/conv_layers.0`.
#[derive(Clone, Debug, Default)]
pub struct Scope {
    param: String,
    node: String,
}

impl Scope {
    /// The top: no prefix.
    pub fn root() -> Scope {
        Scope::default()
    }

    /// The submodule `name` (a field, or a list entry such as `processors.0`).
    pub fn child(&self, name: &str) -> Scope {
        let param = if self.param.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.param)
        };
        Scope {
            param,
            node: format!("{}/{name}", self.node),
        }
    }

    /// Entry `index` of this (called) `Sequential`.
    pub fn item(&self, index: usize) -> Scope {
        let last = self.param.rsplit('.').next().unwrap_or_default();
        Scope {
            param: format!("{}.{index}", self.param),
            node: format!("{}/{last}.{index}", self.node),
        }
    }

    /// The name of this module's parameter `leaf` (`weight`, `bias`).
    pub fn param(&self, leaf: &str) -> String {
        if self.param.is_empty() {
            leaf.to_string()
        } else {
            format!("{}.{leaf}", self.param)
        }
    }
}

/// Nodes and initializers, appended in topological order.
#[derive(Default)]
pub struct Graph {
    pub(super) nodes: Vec<NodeProto>,
    pub(super) initializers: Vec<TensorProto>,
    node_names: HashSet<String>,
    /// Put before every initializer's and node's name: an ensemble's later members are
    /// written under `ensemble.<i>.` so that their weights do not collide with the first's.
    pub(super) prefix: String,
}

/// The shape and row-major elements of a tensor.
fn elements<B: Backend, const D: usize>(t: Tensor<B, D>) -> (Vec<usize>, Vec<f32>) {
    let dims = t.dims().to_vec();
    let values = t
        .into_data()
        .convert::<f32>()
        .to_vec::<f32>()
        .expect("f32 elements after conversion");
    (dims, values)
}

/// An integer attribute.
pub fn attr_int(name: &str, i: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        i: Some(i),
        r#type: attribute_type::INT,
        ..Default::default()
    }
}

/// A float attribute.
pub fn attr_float(name: &str, f: f32) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        f: Some(f),
        r#type: attribute_type::FLOAT,
        ..Default::default()
    }
}

/// An integer-list attribute.
pub fn attr_ints(name: &str, ints: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        ints: ints.to_vec(),
        r#type: attribute_type::INTS,
        ..Default::default()
    }
}

impl Graph {
    /// A float initializer named `name`.
    pub fn constant(&mut self, name: String, dims: &[usize], values: &[f32]) -> String {
        assert_eq!(
            dims.iter().product::<usize>(),
            values.len(),
            "{name}: shape"
        );
        let name = format!("{}{name}", self.prefix);
        self.initializers.push(TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: FLOAT,
            name: name.clone(),
            raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        });
        name
    }

    /// An int64 initializer named `name` (a `Reshape` target).
    pub fn constant_i64(&mut self, name: String, values: &[i64]) -> String {
        let name = format!("{}{name}", self.prefix);
        self.initializers.push(TensorProto {
            dims: vec![values.len() as i64],
            data_type: INT64,
            name: name.clone(),
            raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        });
        name
    }

    /// Parameter `leaf` of the module at `scope`, as an initializer.
    pub fn weight<B: Backend, const D: usize>(
        &mut self,
        scope: &Scope,
        leaf: &str,
        tensor: Tensor<B, D>,
    ) -> String {
        let (dims, values) = elements(tensor);
        self.constant(scope.param(leaf), &dims, &values)
    }

    /// Operator `op` in `scope` on `inputs`; returns its one output's name
    /// (`<node>_output_0`). Repeats of an operator in one scope are numbered as PyTorch
    /// numbers them (`Mul`, `Mul_1`...).
    pub fn op(
        &mut self,
        scope: &Scope,
        op: &str,
        inputs: &[&str],
        attribute: Vec<AttributeProto>,
    ) -> String {
        self.push(scope, op, inputs, attribute, None)
    }

    /// [`op`](Self::op) with a chosen output name: a graph output.
    pub fn op_into(
        &mut self,
        scope: &Scope,
        op: &str,
        inputs: &[&str],
        attribute: Vec<AttributeProto>,
        output: &str,
    ) -> String {
        self.push(scope, op, inputs, attribute, Some(output))
    }

    fn push(
        &mut self,
        scope: &Scope,
        op: &str,
        inputs: &[&str],
        attribute: Vec<AttributeProto>,
        output: Option<&str>,
    ) -> String {
        let base = format!("{}{}/{op}", self.prefix, scope.node);
        let mut name = base.clone();
        let mut n = 0;
        while !self.node_names.insert(name.clone()) {
            n += 1;
            name = format!("{base}_{n}");
        }
        let output = output.map_or_else(|| format!("{name}_output_0"), str::to_string);
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.clone()],
            name,
            op_type: op.into(),
            attribute,
        });
        output
    }

    /// `Conv` of weight `[out, in, k, k]` (and bias `[out]`), square stride, symmetric
    /// padding.
    pub fn conv<B: Backend>(
        &mut self,
        scope: &Scope,
        x: &str,
        weight: &Param<Tensor<B, 4>>,
        bias: Option<&Param<Tensor<B, 1>>>,
        stride: usize,
        padding: usize,
    ) -> String {
        let [_, _, kh, kw] = weight.val().dims();
        let w = self.weight(scope, "weight", weight.val());
        let mut inputs = vec![x.to_string(), w];
        if let Some(b) = bias {
            inputs.push(self.weight(scope, "bias", b.val()));
        }
        let inputs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        let (s, p) = (stride as i64, padding as i64);
        self.op(
            scope,
            "Conv",
            &inputs,
            vec![
                attr_ints("dilations", &[1, 1]),
                attr_int("group", 1),
                attr_ints("kernel_shape", &[kh as i64, kw as i64]),
                attr_ints("pads", &[p, p, p, p]),
                attr_ints("strides", &[s, s]),
            ],
        )
    }

    /// A burn `Conv2d` (its stride and padding as configured).
    pub fn conv2d<B: Backend>(&mut self, scope: &Scope, x: &str, conv: &Conv2d<B>) -> String {
        let padding = match conv.padding.clone() {
            burn::nn::PaddingConfig2d::Explicit(top, left, bottom, right)
                if top == left && left == bottom && bottom == right =>
            {
                top
            }
            burn::nn::PaddingConfig2d::Valid => 0,
            other => panic!("{other:?}: only symmetric explicit padding exports"),
        };
        let [s, s2] = conv.stride;
        assert_eq!(s, s2, "square strides only");
        self.conv(scope, x, &conv.weight, conv.bias.as_ref(), s, padding)
    }

    /// A burn `Linear` as `Gemm` with `transB = 1` (the weight stored `[out, in]`, as PyTorch
    /// keeps it; burn keeps `[in, out]`).
    pub fn linear<B: Backend>(&mut self, scope: &Scope, x: &str, linear: &Linear<B>) -> String {
        let w = self.weight(scope, "weight", linear.weight.val().transpose());
        let mut inputs = vec![x.to_string(), w];
        if let Some(b) = &linear.bias {
            inputs.push(self.weight(scope, "bias", b.val()));
        }
        let inputs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        self.op(
            scope,
            "Gemm",
            &inputs,
            vec![
                attr_float("alpha", 1.0),
                attr_float("beta", 1.0),
                attr_int("transB", 1),
            ],
        )
    }

    /// `LeakyRelu` of slope `alpha`.
    pub fn leaky_relu(&mut self, scope: &Scope, x: &str, alpha: f64) -> String {
        self.op(
            scope,
            "LeakyRelu",
            &[x],
            vec![attr_float("alpha", alpha as f32)],
        )
    }

    /// Swish `x·σ(x)` as ML-Agents exports it: `Sigmoid`, then `Mul`.
    pub fn swish(&mut self, scope: &Scope, x: &str) -> String {
        let s = self.op(scope, "Sigmoid", &[x], vec![]);
        self.op(scope, "Mul", &[x, &s], vec![])
    }

    /// `[batch, c, h, w]` → `[batch, c·h·w]` (channel-major, as burn's `flatten(1, 3)`), as
    /// ML-Agents' encoders export it: `Reshape` to `[-1, flat]`.
    pub fn flatten(&mut self, scope: &Scope, x: &str, flat: usize) -> String {
        let shape = self.constant_i64(scope.param("flat_shape"), &[-1, flat as i64]);
        self.op(scope, "Reshape", &[x, &shape], vec![])
    }
}
