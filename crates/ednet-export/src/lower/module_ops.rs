//! Module operations (convolutions, batch norm, pooling, resizing) and activations as ONNX
//! nodes.

use burn_ir::{ActivationOperationIr, InterpolateModeIr, ModuleOperationIr, ScalarIr, TensorIr};

use super::{Lowering, LoweringError, dims_i64, unsupported_in};
use crate::onnx;
use crate::protobuf::Message;

/// A convolution's attributes: kernel shape (from the weight), strides, pads (ONNX's order:
/// every axis's start, then every axis's end), dilations and groups.
fn conv_attributes(
    weight: &TensorIr,
    stride: &[usize],
    pads: &[usize],
    dilation: &[usize],
    groups: usize,
) -> Vec<Message> {
    vec![
        onnx::attribute_ints("kernel_shape", &dims_i64(&weight.shape[2..])),
        onnx::attribute_ints("strides", &dims_i64(stride)),
        onnx::attribute_ints("pads", &dims_i64(pads)),
        onnx::attribute_ints("dilations", &dims_i64(dilation)),
        onnx::attribute_int("group", groups as i64),
    ]
}

impl Lowering<'_> {
    /// A convolution node (`Conv` or `ConvTranspose`) of data `x`, `weight` and, when
    /// present, `bias`.
    fn convolution(
        &mut self,
        op_type: &str,
        x: &TensorIr,
        weight: &TensorIr,
        bias: &Option<TensorIr>,
        attributes: Vec<Message>,
        out: &TensorIr,
    ) -> Result<(), LoweringError> {
        let mut inputs = vec![self.name(x)?, self.name(weight)?];
        if let Some(bias) = bias {
            inputs.push(self.name(bias)?);
        }
        self.emit(op_type, inputs, out, attributes);
        Ok(())
    }

    pub(super) fn module(&mut self, op: &ModuleOperationIr) -> Result<(), LoweringError> {
        use ModuleOperationIr as M;
        match op {
            M::Conv2d(op) => {
                let o = &op.options;
                let [(top, bottom), (left, right)] = o.padding;
                let pads = [top, left, bottom, right];
                let attributes =
                    conv_attributes(&op.weight, &o.stride, &pads, &o.dilation, o.groups);
                self.convolution("Conv", &op.x, &op.weight, &op.bias, attributes, &op.out)
            }
            M::Conv3d(op) => {
                let o = &op.options;
                let pads: Vec<usize> = o.padding.iter().chain(&o.padding).copied().collect();
                let attributes =
                    conv_attributes(&op.weight, &o.stride, &pads, &o.dilation, o.groups);
                self.convolution("Conv", &op.x, &op.weight, &op.bias, attributes, &op.out)
            }
            M::ConvTranspose2d(op) => {
                let o = &op.options;
                let pads: Vec<usize> = o.padding.iter().chain(&o.padding).copied().collect();
                let mut attributes =
                    conv_attributes(&op.weight, &o.stride, &pads, &o.dilation, o.groups);
                attributes.push(onnx::attribute_ints(
                    "output_padding",
                    &dims_i64(&o.padding_out),
                ));
                self.convolution(
                    "ConvTranspose",
                    &op.x,
                    &op.weight,
                    &op.bias,
                    attributes,
                    &op.out,
                )
            }
            M::BatchNorm(op) => {
                let inputs = vec![
                    self.name(&op.x)?,
                    self.name(&op.gamma)?,
                    self.name(&op.beta)?,
                    self.name(&op.mean)?,
                    self.name(&op.variance)?,
                ];
                let epsilon = match op.epsilon {
                    ScalarIr::Float(e) => e as f32,
                    ScalarIr::Int(e) => e as f32,
                    ScalarIr::UInt(e) => e as f32,
                    ScalarIr::Bool(_) => 0.0,
                };
                let attributes = vec![onnx::attribute_float("epsilon", epsilon)];
                self.emit("BatchNormalization", inputs, &op.out, attributes);
                Ok(())
            }
            M::AvgPool2d(op) => {
                let x = self.name(&op.x)?;
                let [ph, pw] = op.padding;
                let attributes = vec![
                    onnx::attribute_ints("kernel_shape", &dims_i64(&op.kernel_size)),
                    onnx::attribute_ints("strides", &dims_i64(&op.stride)),
                    onnx::attribute_ints("pads", &dims_i64(&[ph, pw, ph, pw])),
                    onnx::attribute_int("count_include_pad", i64::from(op.count_include_pad)),
                    onnx::attribute_int("ceil_mode", i64::from(op.ceil_mode)),
                ];
                self.emit("AveragePool", vec![x], &op.out, attributes);
                Ok(())
            }
            M::Interpolate(op) => {
                let (mode, transform) = match (op.options.mode.clone(), op.options.align_corners) {
                    (InterpolateModeIr::Bilinear, true) => ("linear", "align_corners"),
                    (InterpolateModeIr::Bilinear, false) => ("linear", "half_pixel"),
                    (other, _) => {
                        return Err(LoweringError::Unsupported(format!(
                            "Interpolate with mode {other:?}"
                        )));
                    }
                };
                let x = self.name(&op.x)?;
                let sizes = self.int64s(&dims_i64(&op.out.shape));
                let attributes = vec![
                    onnx::attribute_string("mode", mode),
                    onnx::attribute_string("coordinate_transformation_mode", transform),
                ];
                self.emit(
                    "Resize",
                    vec![x, String::new(), String::new(), sizes],
                    &op.out,
                    attributes,
                );
                Ok(())
            }
            other => Err(unsupported_in("Module", other)),
        }
    }

    pub(super) fn activation(&mut self, op: &ActivationOperationIr) -> Result<(), LoweringError> {
        use ActivationOperationIr as A;
        match op {
            A::Relu(op) => self.unary("Relu", &op.input, &op.out),
            A::Sigmoid(op) => self.unary("Sigmoid", &op.input, &op.out),
            A::LeakyRelu(op) => {
                let x = self.name(&op.lhs)?;
                let alpha = match op.rhs {
                    ScalarIr::Float(a) => a as f32,
                    ScalarIr::Int(a) => a as f32,
                    ScalarIr::UInt(a) => a as f32,
                    ScalarIr::Bool(_) => 0.0,
                };
                let attributes = vec![onnx::attribute_float("alpha", alpha)];
                self.emit("LeakyRelu", vec![x], &op.out, attributes);
                Ok(())
            }
            A::Softmax(op) => self.along_axis("Softmax", &op.input, op.axis, &op.out),
            A::LogSoftmax(op) => self.along_axis("LogSoftmax", &op.input, op.axis, &op.out),
            other => Err(unsupported_in("Activation", other)),
        }
    }
}
