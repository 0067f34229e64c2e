//! Burn's recorded operations ([`burn_ir::OperationIr`]) as ONNX nodes of the default
//! domain: one Burn operation becomes one ONNX operator (a few become two), constants
//! become initializers. Only what the operations that reach an output need is written.
//! An operation with no lowering here is an error naming it.

mod module_ops;
mod tensor_ops;

use std::collections::{BTreeMap, HashMap, HashSet};

use burn::tensor::{DType, Element, TensorData};
use burn_ir::{BoolOperationIr, IntOperationIr, OperationIr, ScalarIr, TensorId, TensorIr};

use crate::onnx::{self, ElementType};
use crate::protobuf::Message;

/// Why a recorded graph cannot be written as ONNX.
#[derive(Debug, thiserror::Error)]
pub enum LoweringError {
    /// An operation ONNX export does not lower.
    #[error(
        "Burn operation {0} has no ONNX lowering in ednet-export (the network or variant uses \
         an operation the exporter does not know)"
    )]
    Unsupported(String),
    /// A tensor of a type ONNX export does not write.
    #[error("tensor {tensor} has data type {dtype:?}, which ednet-export does not write")]
    DataType {
        /// The tensor.
        tensor: String,
        /// Its type.
        dtype: DType,
    },
    /// A tensor that is neither an input, a constant nor computed.
    #[error("tensor {0} is read before anything produces it")]
    Undefined(String),
}

/// A graph input or output: a recorded float tensor and the name it gets in the file.
#[derive(Debug, Clone)]
pub struct Boundary {
    /// The recorded tensor.
    pub id: TensorId,
    /// The ONNX name.
    pub name: String,
    /// Its shape.
    pub shape: Vec<usize>,
}

/// The ONNX graph of `operations`, reading `inputs`, writing `outputs` (float tensors);
/// `values` are the recorded constants (weights and tensors made from data).
pub fn lower_graph(
    operations: &[OperationIr],
    values: &BTreeMap<TensorId, TensorData>,
    inputs: &[Boundary],
    outputs: &[Boundary],
    opset: i64,
) -> Result<onnx::Graph, LoweringError> {
    let mut lowering = Lowering {
        opset,
        values,
        input_names: inputs.iter().map(|b| (b.id, b.name.clone())).collect(),
        computed: HashSet::new(),
        written_constants: HashSet::new(),
        graph: onnx::Graph::default(),
        counter: 0,
    };
    for input in inputs {
        lowering.graph.inputs.push(onnx::value_info(
            &input.name,
            ElementType::Float,
            &input.shape,
        ));
    }
    let kept = reaching_outputs(operations, outputs);
    for (operation, keep) in operations.iter().zip(kept) {
        if keep {
            lowering.operation(operation)?;
        }
    }
    for output in outputs {
        let source = match lowering.input_names.get(&output.id) {
            Some(name) => name.clone(),
            None if lowering.computed.contains(&output.id) => tensor_name(output.id),
            None => return Err(LoweringError::Undefined(tensor_name(output.id))),
        };
        lowering.node("Identity", vec![source], &output.name, vec![]);
        lowering.graph.outputs.push(onnx::value_info(
            &output.name,
            ElementType::Float,
            &output.shape,
        ));
    }
    Ok(lowering.graph)
}

/// Which operations an output depends on (walking back from the outputs).
fn reaching_outputs(operations: &[OperationIr], outputs: &[Boundary]) -> Vec<bool> {
    let mut needed: HashSet<TensorId> = outputs.iter().map(|b| b.id).collect();
    let mut keep = vec![false; operations.len()];
    for (i, operation) in operations.iter().enumerate().rev() {
        if matches!(operation, OperationIr::Init(_) | OperationIr::Drop(_)) {
            continue;
        }
        if operation.outputs().any(|t| needed.contains(&t.id)) {
            keep[i] = true;
            needed.extend(operation.inputs().map(|t| t.id));
        }
    }
    keep
}

fn element_type(tensor: &TensorIr) -> Result<ElementType, LoweringError> {
    element_of(tensor.dtype).ok_or_else(|| LoweringError::DataType {
        tensor: tensor_name(tensor.id),
        dtype: tensor.dtype,
    })
}

fn element_of(dtype: DType) -> Option<ElementType> {
    match dtype {
        DType::F32 | DType::Flex32 => Some(ElementType::Float),
        DType::I64 => Some(ElementType::Int64),
        DType::I32 => Some(ElementType::Int32),
        DType::Bool(_) => Some(ElementType::Bool),
        _ => None,
    }
}

fn tensor_name(id: TensorId) -> String {
    format!("t{id}")
}

fn dims_i64(dims: &[usize]) -> Vec<i64> {
    dims.iter().map(|&d| d as i64).collect()
}

/// The values of `data`, converted to `E`, as little-endian bytes.
fn le_bytes<E: Element, const N: usize>(data: &TensorData, encode: fn(E) -> [u8; N]) -> Vec<u8> {
    let converted = data.clone().convert::<E>();
    let values = converted
        .as_slice::<E>()
        .expect("converted to the element type");
    values.iter().flat_map(|&v| encode(v)).collect()
}

/// The little-endian bytes of `data` as ONNX element type `element`.
fn raw_bytes(data: &TensorData, element: ElementType) -> Vec<u8> {
    match element {
        ElementType::Float => le_bytes(data, f32::to_le_bytes),
        ElementType::Int64 => le_bytes(data, i64::to_le_bytes),
        ElementType::Int32 => le_bytes(data, i32::to_le_bytes),
        ElementType::Bool => le_bytes(data, |b: bool| [u8::from(b)]),
    }
}

/// A scalar as the little-endian bytes of one `element`.
fn scalar_bytes(value: &ScalarIr, element: ElementType) -> Vec<u8> {
    let float = match *value {
        ScalarIr::Float(v) => v,
        ScalarIr::Int(v) => v as f64,
        ScalarIr::UInt(v) => v as f64,
        ScalarIr::Bool(v) => f64::from(u8::from(v)),
    };
    match element {
        ElementType::Float => (float as f32).to_le_bytes().to_vec(),
        ElementType::Int64 => (float as i64).to_le_bytes().to_vec(),
        ElementType::Int32 => (float as i32).to_le_bytes().to_vec(),
        ElementType::Bool => vec![u8::from(float != 0.0)],
    }
}

struct Lowering<'a> {
    opset: i64,
    values: &'a BTreeMap<TensorId, TensorData>,
    input_names: HashMap<TensorId, String>,
    /// Tensors an emitted node produces.
    computed: HashSet<TensorId>,
    /// Constants already written as initializers.
    written_constants: HashSet<TensorId>,
    graph: onnx::Graph,
    counter: usize,
}

impl Lowering<'_> {
    /// The ONNX name of `tensor`, writing it as an initializer the first time a recorded
    /// constant is read.
    fn name(&mut self, tensor: &TensorIr) -> Result<String, LoweringError> {
        if let Some(name) = self.input_names.get(&tensor.id) {
            return Ok(name.clone());
        }
        let name = tensor_name(tensor.id);
        if self.computed.contains(&tensor.id) || self.written_constants.contains(&tensor.id) {
            return Ok(name);
        }
        let Some(data) = self.values.get(&tensor.id) else {
            return Err(LoweringError::Undefined(name));
        };
        let element = element_type(tensor)?;
        let bytes = raw_bytes(data, element);
        self.graph
            .initializers
            .push(onnx::tensor(&name, element, &tensor.shape, &bytes));
        self.written_constants.insert(tensor.id);
        Ok(name)
    }

    fn fresh(&mut self, what: &str) -> String {
        self.counter += 1;
        format!("{what}_{}", self.counter)
    }

    /// A 1-D int64 initializer.
    fn int64s(&mut self, values: &[i64]) -> String {
        let name = self.fresh("const_i64");
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.graph.initializers.push(onnx::tensor(
            &name,
            ElementType::Int64,
            &[values.len()],
            &bytes,
        ));
        name
    }

    /// A 0-D initializer of `value` in `tensor`'s element type.
    fn scalar_like(
        &mut self,
        value: &ScalarIr,
        tensor: &TensorIr,
    ) -> Result<String, LoweringError> {
        let element = element_type(tensor)?;
        let name = self.fresh("const_scalar");
        let bytes = scalar_bytes(value, element);
        self.graph
            .initializers
            .push(onnx::tensor(&name, element, &[], &bytes));
        Ok(name)
    }

    /// Appends a node writing `output` (a fresh name or a tensor's).
    fn node(&mut self, op_type: &str, inputs: Vec<String>, output: &str, attributes: Vec<Message>) {
        let name = self.fresh(op_type);
        self.graph.nodes.push(onnx::node(
            op_type,
            &name,
            &inputs,
            &[output.to_string()],
            &attributes,
        ));
    }

    /// Appends a node computing `out`.
    fn emit(
        &mut self,
        op_type: &str,
        inputs: Vec<String>,
        out: &TensorIr,
        attributes: Vec<Message>,
    ) {
        self.node(op_type, inputs, &tensor_name(out.id), attributes);
        self.computed.insert(out.id);
    }

    fn unary(
        &mut self,
        op_type: &str,
        input: &TensorIr,
        out: &TensorIr,
    ) -> Result<(), LoweringError> {
        let x = self.name(input)?;
        self.emit(op_type, vec![x], out, vec![]);
        Ok(())
    }

    fn binary(
        &mut self,
        op_type: &str,
        lhs: &TensorIr,
        rhs: &TensorIr,
        out: &TensorIr,
    ) -> Result<(), LoweringError> {
        let (a, b) = (self.name(lhs)?, self.name(rhs)?);
        self.emit(op_type, vec![a, b], out, vec![]);
        Ok(())
    }

    fn binary_scalar(
        &mut self,
        op_type: &str,
        lhs: &TensorIr,
        rhs: &ScalarIr,
        out: &TensorIr,
    ) -> Result<(), LoweringError> {
        let a = self.name(lhs)?;
        let b = self.scalar_like(rhs, lhs)?;
        self.emit(op_type, vec![a, b], out, vec![]);
        Ok(())
    }

    /// `op_type` comparing `lhs` with a scalar, then `Not` when `negate`.
    fn compare_scalar(
        &mut self,
        op_type: &str,
        lhs: &TensorIr,
        rhs: &ScalarIr,
        out: &TensorIr,
        negate: bool,
    ) -> Result<(), LoweringError> {
        let a = self.name(lhs)?;
        let b = self.scalar_like(rhs, lhs)?;
        self.compare_names(op_type, a, b, out, negate);
        Ok(())
    }

    fn compare(
        &mut self,
        op_type: &str,
        lhs: &TensorIr,
        rhs: &TensorIr,
        out: &TensorIr,
        negate: bool,
    ) -> Result<(), LoweringError> {
        let (a, b) = (self.name(lhs)?, self.name(rhs)?);
        self.compare_names(op_type, a, b, out, negate);
        Ok(())
    }

    fn compare_names(&mut self, op_type: &str, a: String, b: String, out: &TensorIr, negate: bool) {
        if negate {
            let inner = self.fresh("compared");
            self.node(op_type, vec![a, b], &inner, vec![]);
            self.emit("Not", vec![inner], out, vec![]);
        } else {
            self.emit(op_type, vec![a, b], out, vec![]);
        }
    }

    /// A reduction over `axes` keeping them as size 1 (Burn's `*_dim`), then a reshape to
    /// `out`'s shape (Burn's full reductions give `[1]`).
    fn reduce(
        &mut self,
        op_type: &str,
        input: &TensorIr,
        axes: &[usize],
        out: &TensorIr,
    ) -> Result<(), LoweringError> {
        let x = self.name(input)?;
        let axes = dims_i64(axes);
        let keeps_rank = out.shape.len() == input.shape.len();
        let target = if keeps_rank {
            tensor_name(out.id)
        } else {
            self.fresh("reduced")
        };
        // ReduceSum takes its axes as an input from opset 13, the others from opset 18.
        let axes_as_input = op_type == "ReduceSum" || self.opset >= 18;
        let keepdims = onnx::attribute_int("keepdims", 1);
        if axes_as_input {
            let axes = self.int64s(&axes);
            self.node(op_type, vec![x, axes], &target, vec![keepdims]);
        } else {
            let attributes = vec![onnx::attribute_ints("axes", &axes), keepdims];
            self.node(op_type, vec![x], &target, attributes);
        }
        if keeps_rank {
            self.computed.insert(out.id);
        } else {
            let shape = self.int64s(&dims_i64(&out.shape));
            self.emit("Reshape", vec![target, shape], out, vec![]);
        }
        Ok(())
    }

    /// A reduction over every axis (Burn's full reductions, `[1]`).
    fn reduce_all(
        &mut self,
        op_type: &str,
        input: &TensorIr,
        out: &TensorIr,
    ) -> Result<(), LoweringError> {
        let axes: Vec<usize> = (0..input.shape.len()).collect();
        self.reduce(op_type, input, &axes, out)
    }

    /// `ArgMax` / `ArgMin` along `axis`, keeping it (Burn's `argmax(dim)`).
    fn arg(
        &mut self,
        op_type: &str,
        input: &TensorIr,
        axis: usize,
        out: &TensorIr,
    ) -> Result<(), LoweringError> {
        let x = self.name(input)?;
        let attributes = vec![
            onnx::attribute_int("axis", axis as i64),
            onnx::attribute_int("keepdims", 1),
        ];
        self.emit(op_type, vec![x], out, attributes);
        Ok(())
    }

    /// An operator with one `axis` attribute (`Softmax`, `LogSoftmax`).
    fn along_axis(
        &mut self,
        op_type: &str,
        input: &TensorIr,
        axis: usize,
        out: &TensorIr,
    ) -> Result<(), LoweringError> {
        let x = self.name(input)?;
        self.emit(
            op_type,
            vec![x],
            out,
            vec![onnx::attribute_int("axis", axis as i64)],
        );
        Ok(())
    }

    fn reshape(&mut self, input: &TensorIr, out: &TensorIr) -> Result<(), LoweringError> {
        let x = self.name(input)?;
        let shape = self.int64s(&dims_i64(&out.shape));
        self.emit("Reshape", vec![x, shape], out, vec![]);
        Ok(())
    }

    fn transpose(
        &mut self,
        input: &TensorIr,
        perm: &[usize],
        out: &TensorIr,
    ) -> Result<(), LoweringError> {
        let x = self.name(input)?;
        self.emit(
            "Transpose",
            vec![x],
            out,
            vec![onnx::attribute_ints("perm", &dims_i64(perm))],
        );
        Ok(())
    }

    /// A tensor of `out`'s shape filled with `value`.
    fn filled(&mut self, value: &ScalarIr, out: &TensorIr) -> Result<(), LoweringError> {
        let element = element_type(out)?;
        let shape = self.int64s(&dims_i64(&out.shape));
        let fill = onnx::tensor("value", element, &[1], &scalar_bytes(value, element));
        self.emit(
            "ConstantOfShape",
            vec![shape],
            out,
            vec![onnx::attribute_tensor("value", &fill)],
        );
        Ok(())
    }

    fn operation(&mut self, operation: &OperationIr) -> Result<(), LoweringError> {
        match operation {
            OperationIr::BaseFloat(op) | OperationIr::BaseInt(op) | OperationIr::BaseBool(op) => {
                self.base(op)
            }
            OperationIr::NumericFloat(_, op) | OperationIr::NumericInt(_, op) => self.numeric(op),
            OperationIr::Float(_, op) => self.float(op),
            OperationIr::Module(op) => self.module(op),
            OperationIr::Activation(op) => self.activation(op),
            OperationIr::Int(IntOperationIr::IntoFloat(op))
            | OperationIr::Bool(BoolOperationIr::IntoFloat(op))
            | OperationIr::Bool(BoolOperationIr::IntoInt(op)) => self.cast(&op.input, &op.out),
            OperationIr::Int(IntOperationIr::Matmul(op)) => {
                self.binary("MatMul", &op.lhs, &op.rhs, &op.out)
            }
            OperationIr::Bool(BoolOperationIr::Not(op)) => self.unary("Not", &op.input, &op.out),
            OperationIr::Bool(BoolOperationIr::And(op)) => {
                self.binary("And", &op.lhs, &op.rhs, &op.out)
            }
            OperationIr::Bool(BoolOperationIr::Or(op)) => {
                self.binary("Or", &op.lhs, &op.rhs, &op.out)
            }
            OperationIr::Bool(BoolOperationIr::Xor(op)) => {
                self.binary("Xor", &op.lhs, &op.rhs, &op.out)
            }
            OperationIr::Init(_) | OperationIr::Drop(_) => Ok(()),
            other => Err(unsupported(other)),
        }
    }

    fn cast(&mut self, input: &TensorIr, out: &TensorIr) -> Result<(), LoweringError> {
        let x = self.name(input)?;
        let to = element_type(out)? as i64;
        self.emit("Cast", vec![x], out, vec![onnx::attribute_int("to", to)]);
        Ok(())
    }
}

/// The name of an enum variant, from its `Debug` form (`Random(RandomOpIr { .. })` ->
/// `Random`).
fn variant_name(op: &impl std::fmt::Debug) -> String {
    let text = format!("{op:?}");
    text.split(['(', ' ', '{'])
        .next()
        .unwrap_or_default()
        .to_string()
}

fn unsupported_in(category: &str, op: &impl std::fmt::Debug) -> LoweringError {
    LoweringError::Unsupported(format!("{category}::{}", variant_name(op)))
}

/// An operation outside the categories lowered here, named by its first two variant levels
/// (`Custom::...`, `Int::BitwiseAnd`).
fn unsupported(op: &OperationIr) -> LoweringError {
    let text = format!("{op:?}");
    let mut levels = text.split(['(', ' ', '{', ',']).filter(|s| !s.is_empty());
    let outer = levels.next().unwrap_or_default();
    let inner = levels.next().unwrap_or_default();
    LoweringError::Unsupported(format!("{outer}::{inner}"))
}
