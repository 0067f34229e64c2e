//! Tensor operations (Burn's base, numeric and float operations) as ONNX nodes.

use burn_ir::{
    BaseOperationIr, FloatOperationIr, GridSamplePaddingModeIr, InterpolateModeIr,
    NumericOperationIr, ScalarIr,
};

use super::{Lowering, LoweringError, dims_i64, unsupported_in};
use crate::onnx;

impl Lowering<'_> {
    pub(super) fn base(&mut self, op: &BaseOperationIr) -> Result<(), LoweringError> {
        match op {
            BaseOperationIr::Reshape(op) => self.reshape(&op.input, &op.out),
            BaseOperationIr::SwapDims(op) => {
                let mut perm: Vec<usize> = (0..op.input.shape.len()).collect();
                perm.swap(op.dim1, op.dim2);
                self.transpose(&op.input, &perm, &op.out)
            }
            BaseOperationIr::Permute(op) => self.transpose(&op.input, &op.axes, &op.out),
            BaseOperationIr::Expand(op) => {
                let x = self.name(&op.input)?;
                let shape = self.int64s(&dims_i64(&op.out.shape));
                self.emit("Expand", vec![x, shape], &op.out, vec![]);
                Ok(())
            }
            BaseOperationIr::Slice(op) => {
                let dims = op.tensor.shape.to_vec();
                let (mut starts, mut ends, mut axes, mut steps) = (vec![], vec![], vec![], vec![]);
                for (axis, range) in op.ranges.iter().enumerate() {
                    if range.step <= 0 {
                        return Err(LoweringError::Unsupported(format!(
                            "Slice with step {}",
                            range.step
                        )));
                    }
                    let size = dims[axis] as i64;
                    let resolve = |i: isize| {
                        let i = i as i64;
                        if i < 0 {
                            (i + size).max(0)
                        } else {
                            i.min(size)
                        }
                    };
                    starts.push(resolve(range.start));
                    ends.push(range.end.map_or(size, resolve));
                    axes.push(axis as i64);
                    steps.push(range.step as i64);
                }
                let x = self.name(&op.tensor)?;
                let inputs = vec![
                    x,
                    self.int64s(&starts),
                    self.int64s(&ends),
                    self.int64s(&axes),
                    self.int64s(&steps),
                ];
                self.emit("Slice", inputs, &op.out, vec![]);
                Ok(())
            }
            BaseOperationIr::Cat(op) => {
                let inputs = op
                    .tensors
                    .iter()
                    .map(|t| self.name(t))
                    .collect::<Result<Vec<_>, _>>()?;
                self.emit(
                    "Concat",
                    inputs,
                    &op.out,
                    vec![onnx::attribute_int("axis", op.dim as i64)],
                );
                Ok(())
            }
            BaseOperationIr::Cast(op) => self.cast(&op.input, &op.out),
            BaseOperationIr::Zeros(op) | BaseOperationIr::Empty(op) => {
                self.filled(&ScalarIr::Float(0.0), &op.out)
            }
            BaseOperationIr::Ones(op) => self.filled(&ScalarIr::Float(1.0), &op.out),
            BaseOperationIr::MaskWhere(op) => {
                let mask = self.name(&op.mask)?;
                let value = self.name(&op.value)?;
                let tensor = self.name(&op.tensor)?;
                self.emit("Where", vec![mask, value, tensor], &op.out, vec![]);
                Ok(())
            }
            BaseOperationIr::MaskFill(op) => {
                let mask = self.name(&op.mask)?;
                let value = self.scalar_like(&op.value, &op.tensor)?;
                let tensor = self.name(&op.tensor)?;
                self.emit("Where", vec![mask, value, tensor], &op.out, vec![]);
                Ok(())
            }
            BaseOperationIr::Equal(op) => self.compare("Equal", &op.lhs, &op.rhs, &op.out, false),
            BaseOperationIr::NotEqual(op) => self.compare("Equal", &op.lhs, &op.rhs, &op.out, true),
            BaseOperationIr::EqualElem(op) => {
                self.compare_scalar("Equal", &op.lhs, &op.rhs, &op.out, false)
            }
            BaseOperationIr::NotEqualElem(op) => {
                self.compare_scalar("Equal", &op.lhs, &op.rhs, &op.out, true)
            }
            BaseOperationIr::RepeatDim(op) => {
                let x = self.name(&op.tensor)?;
                let mut repeats = vec![1i64; op.tensor.shape.len()];
                repeats[op.dim] = op.times as i64;
                let repeats = self.int64s(&repeats);
                self.emit("Tile", vec![x, repeats], &op.out, vec![]);
                Ok(())
            }
            BaseOperationIr::Select(op) => {
                let (x, indices) = (self.name(&op.tensor)?, self.name(&op.indices)?);
                let axis = onnx::attribute_int("axis", op.dim as i64);
                self.emit("Gather", vec![x, indices], &op.out, vec![axis]);
                Ok(())
            }
            BaseOperationIr::Gather(op) => {
                let (x, indices) = (self.name(&op.tensor)?, self.name(&op.indices)?);
                let axis = onnx::attribute_int("axis", op.dim as i64);
                self.emit("GatherElements", vec![x, indices], &op.out, vec![axis]);
                Ok(())
            }
            other => Err(unsupported_in("Base", other)),
        }
    }

    pub(super) fn numeric(&mut self, op: &NumericOperationIr) -> Result<(), LoweringError> {
        use NumericOperationIr as N;
        match op {
            N::Add(op) => self.binary("Add", &op.lhs, &op.rhs, &op.out),
            N::Sub(op) => self.binary("Sub", &op.lhs, &op.rhs, &op.out),
            N::Mul(op) => self.binary("Mul", &op.lhs, &op.rhs, &op.out),
            N::Div(op) => self.binary("Div", &op.lhs, &op.rhs, &op.out),
            N::Powi(op) => self.binary("Pow", &op.lhs, &op.rhs, &op.out),
            N::AddScalar(op) => self.binary_scalar("Add", &op.lhs, &op.rhs, &op.out),
            N::SubScalar(op) => self.binary_scalar("Sub", &op.lhs, &op.rhs, &op.out),
            N::MulScalar(op) => self.binary_scalar("Mul", &op.lhs, &op.rhs, &op.out),
            N::DivScalar(op) => self.binary_scalar("Div", &op.lhs, &op.rhs, &op.out),
            N::PowiScalar(op) => self.binary_scalar("Pow", &op.lhs, &op.rhs, &op.out),
            N::ClampMin(op) => self.binary_scalar("Max", &op.lhs, &op.rhs, &op.out),
            N::ClampMax(op) => self.binary_scalar("Min", &op.lhs, &op.rhs, &op.out),
            N::Clamp(op) => {
                let x = self.name(&op.tensor)?;
                let min = self.scalar_like(&op.min, &op.tensor)?;
                let max = self.scalar_like(&op.max, &op.tensor)?;
                self.emit("Clip", vec![x, min, max], &op.out, vec![]);
                Ok(())
            }
            N::Abs(op) => self.unary("Abs", &op.input, &op.out),
            N::Neg(op) => self.unary("Neg", &op.input, &op.out),
            N::Sign(op) => self.unary("Sign", &op.input, &op.out),
            N::Full(op) => self.filled(&op.value, &op.out),
            N::MeanDim(op) => self.reduce("ReduceMean", &op.input, &[op.axis], &op.out),
            N::SumDim(op) => self.reduce("ReduceSum", &op.input, &[op.axis], &op.out),
            N::SumDims(op) => self.reduce("ReduceSum", &op.input, &op.axes, &op.out),
            N::ProdDim(op) => self.reduce("ReduceProd", &op.input, &[op.axis], &op.out),
            N::MaxDim(op) => self.reduce("ReduceMax", &op.input, &[op.axis], &op.out),
            N::MinDim(op) => self.reduce("ReduceMin", &op.input, &[op.axis], &op.out),
            N::Mean(op) => self.reduce_all("ReduceMean", &op.input, &op.out),
            N::Sum(op) => self.reduce_all("ReduceSum", &op.input, &op.out),
            N::Prod(op) => self.reduce_all("ReduceProd", &op.input, &op.out),
            N::Max(op) => self.reduce_all("ReduceMax", &op.input, &op.out),
            N::Min(op) => self.reduce_all("ReduceMin", &op.input, &op.out),
            N::ArgMax(op) => self.arg("ArgMax", &op.input, op.axis, &op.out),
            N::ArgMin(op) => self.arg("ArgMin", &op.input, op.axis, &op.out),
            N::Greater(op) => self.compare("Greater", &op.lhs, &op.rhs, &op.out, false),
            N::GreaterEqual(op) => self.compare("GreaterOrEqual", &op.lhs, &op.rhs, &op.out, false),
            N::Lower(op) => self.compare("Less", &op.lhs, &op.rhs, &op.out, false),
            N::LowerEqual(op) => self.compare("LessOrEqual", &op.lhs, &op.rhs, &op.out, false),
            N::GreaterElem(op) => self.compare_scalar("Greater", &op.lhs, &op.rhs, &op.out, false),
            N::GreaterEqualElem(op) => {
                self.compare_scalar("GreaterOrEqual", &op.lhs, &op.rhs, &op.out, false)
            }
            N::LowerElem(op) => self.compare_scalar("Less", &op.lhs, &op.rhs, &op.out, false),
            N::LowerEqualElem(op) => {
                self.compare_scalar("LessOrEqual", &op.lhs, &op.rhs, &op.out, false)
            }
            other => Err(unsupported_in("Numeric", other)),
        }
    }

    pub(super) fn float(&mut self, op: &FloatOperationIr) -> Result<(), LoweringError> {
        use FloatOperationIr as F;
        match op {
            F::Exp(op) => self.unary("Exp", &op.input, &op.out),
            F::Log(op) => self.unary("Log", &op.input, &op.out),
            F::Sqrt(op) => self.unary("Sqrt", &op.input, &op.out),
            F::Tanh(op) => self.unary("Tanh", &op.input, &op.out),
            F::Erf(op) => self.unary("Erf", &op.input, &op.out),
            F::Cos(op) => self.unary("Cos", &op.input, &op.out),
            F::Sin(op) => self.unary("Sin", &op.input, &op.out),
            F::Floor(op) => self.unary("Floor", &op.input, &op.out),
            F::Ceil(op) => self.unary("Ceil", &op.input, &op.out),
            F::Round(op) => self.unary("Round", &op.input, &op.out),
            F::Recip(op) => self.unary("Reciprocal", &op.input, &op.out),
            F::PowfScalar(op) => self.binary_scalar("Pow", &op.lhs, &op.rhs, &op.out),
            F::Powf(op) => self.binary("Pow", &op.lhs, &op.rhs, &op.out),
            F::Matmul(op) => self.binary("MatMul", &op.lhs, &op.rhs, &op.out),
            F::IntoInt(op) => self.cast(&op.input, &op.out),
            F::GridSample2d(op) => {
                let mode = match (op.options.mode.clone(), self.opset >= 20) {
                    (InterpolateModeIr::Bilinear, true) => "linear",
                    (InterpolateModeIr::Bilinear, false) => "bilinear",
                    (InterpolateModeIr::Nearest, _) => "nearest",
                    (other, _) => {
                        return Err(LoweringError::Unsupported(format!(
                            "GridSample2d with mode {other:?}"
                        )));
                    }
                };
                let padding = match op.options.padding_mode {
                    GridSamplePaddingModeIr::Zeros => "zeros",
                    GridSamplePaddingModeIr::Border => "border",
                    GridSamplePaddingModeIr::Reflection => "reflection",
                };
                let (x, grid) = (self.name(&op.tensor)?, self.name(&op.grid)?);
                let attributes = vec![
                    onnx::attribute_string("mode", mode),
                    onnx::attribute_string("padding_mode", padding),
                    onnx::attribute_int("align_corners", i64::from(op.options.align_corners)),
                ];
                self.emit("GridSample", vec![x, grid], &op.out, attributes);
                Ok(())
            }
            other => Err(unsupported_in("Float", other)),
        }
    }
}
