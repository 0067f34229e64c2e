//! ONNX's messages (`onnx.proto`): models, graphs, nodes, attributes, tensors and value
//! infos, built on [`Message`]. Field numbers are those of ONNX's `onnx.proto`.

use crate::protobuf::Message;

/// ONNX tensor element types (`TensorProto.DataType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ElementType {
    /// `FLOAT`.
    Float = 1,
    /// `INT32`.
    Int32 = 6,
    /// `INT64`.
    Int64 = 7,
    /// `BOOL`.
    Bool = 9,
}

/// A node attribute (`AttributeProto`).
pub fn attribute_int(name: &str, value: i64) -> Message {
    let mut m = Message::new();
    m.string(1, name).int(20, 2).int(3, value);
    m
}

/// A list-of-integers attribute.
pub fn attribute_ints(name: &str, values: &[i64]) -> Message {
    let mut m = Message::new();
    m.string(1, name).int(20, 7).ints(8, values);
    m
}

/// A float attribute.
pub fn attribute_float(name: &str, value: f32) -> Message {
    let mut m = Message::new();
    m.string(1, name).int(20, 1).float(2, value);
    m
}

/// A string attribute.
pub fn attribute_string(name: &str, value: &str) -> Message {
    let mut m = Message::new();
    m.string(1, name).int(20, 3).bytes(4, value.as_bytes());
    m
}

/// A tensor attribute (`Constant`'s and `ConstantOfShape`'s `value`).
pub fn attribute_tensor(name: &str, value: &Message) -> Message {
    let mut m = Message::new();
    m.string(1, name).int(20, 4).message(5, value);
    m
}

/// A tensor (`TensorProto`) named `name` with little-endian `raw_data`.
pub fn tensor(name: &str, element: ElementType, dims: &[usize], raw_data: &[u8]) -> Message {
    let mut m = Message::new();
    for &d in dims {
        m.int(1, d as i64);
    }
    m.int(2, element as i64).string(8, name).bytes(9, raw_data);
    m
}

/// A node (`NodeProto`).
pub fn node(
    op_type: &str,
    name: &str,
    inputs: &[String],
    outputs: &[String],
    attributes: &[Message],
) -> Message {
    let mut m = Message::new();
    for input in inputs {
        m.string(1, input);
    }
    for output in outputs {
        m.string(2, output);
    }
    m.string(3, name).string(4, op_type);
    for attribute in attributes {
        m.message(5, attribute);
    }
    m
}

/// A graph input or output (`ValueInfoProto`) of a fixed shape.
pub fn value_info(name: &str, element: ElementType, dims: &[usize]) -> Message {
    let mut shape = Message::new();
    for &d in dims {
        let mut dim = Message::new();
        dim.int(1, d as i64);
        shape.message(1, &dim);
    }
    let mut tensor_type = Message::new();
    tensor_type.int(1, element as i64).message(2, &shape);
    let mut type_proto = Message::new();
    type_proto.message(1, &tensor_type);
    let mut m = Message::new();
    m.string(1, name).message(2, &type_proto);
    m
}

/// Everything a model file holds.
#[derive(Debug, Default)]
pub struct Graph {
    /// Nodes in a topological order.
    pub nodes: Vec<Message>,
    /// Constant tensors (weights and operator arguments).
    pub initializers: Vec<Message>,
    /// Graph inputs.
    pub inputs: Vec<Message>,
    /// Graph outputs.
    pub outputs: Vec<Message>,
}

/// The ONNX IR version that goes with operator set `opset` of the default domain.
pub fn ir_version(opset: i64) -> i64 {
    match opset {
        ..=17 => 8,
        18..=20 => 9,
        _ => 10,
    }
}

/// The bytes of a model file (`ModelProto`) of `graph` at operator set `opset`.
pub fn model_bytes(graph: Graph, name: &str, opset: i64, producer_version: &str) -> Vec<u8> {
    let mut g = Message::new();
    for n in &graph.nodes {
        g.message(1, n);
    }
    g.string(2, name);
    for t in &graph.initializers {
        g.message(5, t);
    }
    for i in &graph.inputs {
        g.message(11, i);
    }
    for o in &graph.outputs {
        g.message(12, o);
    }
    let mut opset_id = Message::new();
    opset_id.string(1, "").int(2, opset);
    let mut model = Message::new();
    model
        .int(1, ir_version(opset))
        .string(2, "ednet-export")
        .string(3, producer_version)
        .message(8, &opset_id)
        .message(7, &g);
    model.into_bytes()
}
