//! `ednet-export`: EDNet as an ONNX model for deployment runtimes (ONNX Runtime, OpenVINO,
//! TensorRT).
//!
//! The network is not described a second time: its eval-mode forward pass runs once on
//! Burn's capture device (`burn-capture`), which records every tensor operation as Burn's IR
//! instead of computing it, and [`lower`] writes those operations as standard ONNX operators
//! of the default domain. On the capture device the network takes Burn's own operations, not
//! the CPU kernels of `ednet-backend`, so none of them reaches the file.
//!
//! - [`protobuf`]: the wire format; [`onnx`]: ONNX's messages.
//! - [`lower`]: Burn's recorded operations as ONNX nodes.
//! - [`export_onnx`]: a network to the bytes of an `.onnx` file.

pub mod lower;
pub mod onnx;
pub mod protobuf;

use std::ops::RangeInclusive;

use burn::backend::Capture;
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use burn_ir::TensorId;
use ednet_model::EdNet;

use lower::{Boundary, LoweringError, lower_graph};

/// The operator set written unless another is asked for.
pub const DEFAULT_OPSET: i64 = 17;

/// The operator sets the lowering is written for (`GridSample` needs 16).
pub const SUPPORTED_OPSETS: RangeInclusive<i64> = 16..=20;

/// The spatial multiple the exported network's input size must have (EDNet's encoder).
pub const SIZE_MULTIPLE: usize = 64;

/// Why a network could not be exported.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// An input size that is not a positive multiple of 64.
    #[error(
        "--{name} {value}: the exported input size must be a positive multiple of {SIZE_MULTIPLE} \
         (pad or crop the images to it, as ednet-infer pads them)"
    )]
    Size {
        /// `height` or `width`.
        name: &'static str,
        /// The value given.
        value: usize,
    },
    /// An operator set the lowering is not written for.
    #[error("--opset {0}: operator sets 16 to 20 are supported")]
    Opset(i64),
    /// Recording the forward pass failed.
    #[error("recording the network's forward pass: {0}")]
    Capture(String),
    /// A recorded operation has no ONNX form.
    #[error(transparent)]
    Lowering(#[from] LoweringError),
}

/// The exported graph's input size and operator set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExportOptions {
    /// Input height, a multiple of 64.
    pub height: usize,
    /// Input width, a multiple of 64.
    pub width: usize,
    /// ONNX operator set of the default domain ([`SUPPORTED_OPSETS`]).
    pub opset: i64,
}

impl ExportOptions {
    /// Checks the sizes and the operator set.
    pub fn validate(&self) -> Result<(), ExportError> {
        for (name, value) in [("height", self.height), ("width", self.width)] {
            if value == 0 || value % SIZE_MULTIPLE != 0 {
                return Err(ExportError::Size { name, value });
            }
        }
        if !SUPPORTED_OPSETS.contains(&self.opset) {
            return Err(ExportError::Opset(self.opset));
        }
        Ok(())
    }
}

/// The ONNX file of `model`'s eval-mode forward pass at `options`' size, weights embedded:
/// inputs `left` and `right`, float32 `[1, 3, H, W]`, ImageNet-normalised as `ednet-infer`
/// feeds the network; output `disparity`, float32 `[1, H, W]`, the full-resolution
/// prediction in pixels.
pub fn export_onnx(model: &EdNet, options: &ExportOptions) -> Result<Vec<u8>, ExportError> {
    options.validate()?;
    let (h, w) = (options.height, options.width);
    let device = Device::capture();
    let mut boundary = None;
    let captured = device
        .capture_scope(|scope| {
            let model = model.clone().to_device(&device);
            let view =
                || Tensor::<4>::from_data(TensorData::zeros::<f32, _>([1, 3, h, w]), &device);
            let (left, right) = (view(), view());
            let (left_id, right_id) = (capture_id(&left), capture_id(&right));
            let disparity = model.forward(left, right).reshape([1, h, w]);
            let output_id = capture_id(&disparity);
            boundary = Some((left_id, right_id, output_id));
            match (left_id, right_id, output_id) {
                (Some(l), Some(r), Some(o)) => scope.complete([l, r], [o]),
                _ => scope.complete([], []),
            }
        })
        .map_err(|e| ExportError::Capture(e.to_string()))?;
    let Some((Some(left), Some(right), Some(output))) = boundary else {
        return Err(ExportError::Capture(
            "a tensor of the forward pass is not on the capture device".into(),
        ));
    };
    let view = |id, name: &str| Boundary {
        id,
        name: name.into(),
        shape: vec![1, 3, h, w],
    };
    let inputs = [view(left, "left"), view(right, "right")];
    let outputs = [Boundary {
        id: output,
        name: "disparity".into(),
        shape: vec![1, h, w],
    }];
    let graph = lower_graph(
        &captured.graph.operations,
        &captured.values,
        &inputs,
        &outputs,
        options.opset,
    )?;
    Ok(onnx::model_bytes(
        graph,
        "ednet",
        options.opset,
        env!("CARGO_PKG_VERSION"),
    ))
}

/// The capture session's id of `tensor`, `None` when it lives on another device.
fn capture_id<const D: usize>(tensor: &Tensor<D>) -> Option<TensorId> {
    tensor
        .clone()
        .try_into_primitive::<Capture>()
        .ok()
        .map(|primitive| primitive.id())
}
