//! The autodiff operations behind [`super`]: Burn's forward and input-gradient kernels on
//! burn-flex, with the weight gradient from [`weight_grad`](super::weight_grad).
//!
//! Each entry point returns the caller's input tensor in `Err` when it does not apply, so that
//! the caller can run the layer's own `forward` on it.
#![allow(clippy::result_large_err)]

use burn::backend::TensorMetadata;
use burn::backend::ops::ModuleOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Flex};
use burn::tensor::ops::{ConvOptions, ConvTransposeOptions};
use burn::tensor::{DType, Shape, Tensor, TensorData};
use burn_autodiff::NodeId;
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::checkpoint::strategy::NoCheckpointing;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops, OpsKind};
use burn_flex::FlexTensor;

use super::weight_grad::{ConvGeometry, conv_weight_grad};

/// The autodiff backend these operations are written for.
type Ad = Autodiff<Flex>;
type AdTensor = FloatTensor<Ad>;

/// Both tensors as burn-flex autodiff primitives, or `x` back when either is not one.
fn primitives<const D: usize>(
    x: Tensor<D>,
    weight: Tensor<D>,
) -> Result<(AdTensor, AdTensor), Tensor<D>> {
    let Ok(xp) = x.clone().try_into_primitive::<Ad>() else {
        return Err(x);
    };
    let Ok(wp) = weight.try_into_primitive::<Ad>() else {
        return Err(x);
    };
    if xp.primitive().dtype() != DType::F32 || wp.primitive().dtype() != DType::F32 {
        return Err(x);
    }
    Ok((xp, wp))
}

/// A 2-D convolution without bias; `Err(x)` when the tensors are not burn-flex autodiff f32
/// tensors.
pub(super) fn conv2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    options: ConvOptions<2>,
) -> Result<Tensor<4>, Tensor<4>> {
    let (x, weight) = primitives(x, weight)?;
    let out = record::<Conv2dBackward>(x, weight, options, |x, w, o| Flex::conv2d(x, w, None, o));
    Ok(Tensor::from_primitive::<Ad>(out))
}

/// A 3-D convolution without bias; `Err(x)` as for [`conv2d`].
pub(super) fn conv3d(
    x: Tensor<5>,
    weight: Tensor<5>,
    options: ConvOptions<3>,
) -> Result<Tensor<5>, Tensor<5>> {
    let (x, weight) = primitives(x, weight)?;
    let out = record::<Conv3dBackward>(x, weight, options, |x, w, o| Flex::conv3d(x, w, None, o));
    Ok(Tensor::from_primitive::<Ad>(out))
}

/// A 2-D transposed convolution without bias; `Err(x)` as for [`conv2d`].
pub(super) fn conv_transpose2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    options: ConvTransposeOptions<2>,
) -> Result<Tensor<4>, Tensor<4>> {
    let (x, weight) = primitives(x, weight)?;
    let out = record::<ConvTranspose2dBackward>(x, weight, options, |x, w, o| {
        Flex::conv_transpose2d(x, w, None, o)
    });
    Ok(Tensor::from_primitive::<Ad>(out))
}

/// A backward step of a two-input (x, weight) operation whose options are `Self::Options`.
trait ConvBackward: Backward<Flex, 2, State = (NodeId, NodeId, Self::Options)> + Default {
    type Options: Clone + Send + std::fmt::Debug + 'static;
}

/// Runs `forward` and records it with backward `B` when either input is tracked.
fn record<B: ConvBackward>(
    x: AdTensor,
    weight: AdTensor,
    options: B::Options,
    forward: impl FnOnce(FlexTensor, FlexTensor, B::Options) -> FlexTensor,
) -> AdTensor {
    match B::default()
        .prepare::<NoCheckpointing>([x.node(), weight.node()])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(mut prep) => {
            let x_state = prep.checkpoint(&x);
            let weight_state = prep.checkpoint(&weight);
            let out = forward(x.into_primitive(), weight.into_primitive(), options.clone());
            prep.finish((x_state, weight_state, options), out)
        }
        OpsKind::UnTracked(prep) => prep.finish(forward(
            x.into_primitive(),
            weight.into_primitive(),
            options,
        )),
    }
}

/// The saved input and weight of a recorded operation, and the gradient of its output.
fn saved<S>(
    ops: &Ops<(NodeId, NodeId, S), 2>,
    grads: &mut Gradients,
    checkpointer: &mut Checkpointer,
) -> (FlexTensor, FlexTensor, FlexTensor) {
    let grad = grads.consume::<Flex>(&ops.node);
    let x = checkpointer.retrieve_node_output::<FlexTensor>(ops.state.0);
    let weight = checkpointer.retrieve_node_output::<FlexTensor>(ops.state.1);
    (x, weight, grad)
}

/// The weight gradient from [`conv_weight_grad`]: `source` is the unfolded tensor, `grad` the
/// one playing the output gradient, `geometry` their shapes.
fn weight_grad(
    source: &FlexTensor,
    grad: &FlexTensor,
    geometry: &ConvGeometry,
    shape: Shape,
) -> FlexTensor {
    let source = source.to_contiguous();
    let grad = grad.to_contiguous();
    let values = conv_weight_grad(
        geometry,
        source.as_slice::<f32>().expect("contiguous f32"),
        grad.as_slice::<f32>().expect("contiguous f32"),
    );
    FlexTensor::from_data(TensorData::new(values, shape))
}

/// Spatial sizes of a 4-D or 5-D shape as (depth, height, width).
fn spatial(shape: &Shape) -> [usize; 3] {
    match shape.num_dims() {
        4 => [1, shape[2], shape[3]],
        _ => [shape[2], shape[3], shape[4]],
    }
}

/// The last `N` of three axes' values filled from `values`, the others `fill`.
fn lift<const N: usize>(values: [usize; N], fill: usize) -> [usize; 3] {
    let mut out = [fill; 3];
    out[3 - N..].copy_from_slice(&values);
    out
}

/// Geometry of a convolution of `x` giving `dy` with `weight`'s kernel.
fn conv_geometry<const N: usize>(
    x: &Shape,
    dy: &Shape,
    weight: &Shape,
    options: &ConvOptions<N>,
) -> ConvGeometry {
    ConvGeometry {
        batch: x[0],
        in_channels: x[1],
        out_channels: dy[1],
        input: spatial(x),
        output: spatial(dy),
        kernel: spatial(weight),
        stride: lift(options.stride, 1),
        padding: lift(options.padding.map(|p| p.0), 0),
        dilation: lift(options.dilation, 1),
    }
}

macro_rules! conv_backward {
    ($name:ident, $options:ty, $x_backward:ident) => {
        #[derive(Debug, Default)]
        struct $name;

        impl ConvBackward for $name {
            type Options = $options;
        }

        impl Backward<Flex, 2> for $name {
            type State = (NodeId, NodeId, $options);

            fn backward(
                self,
                ops: Ops<Self::State, 2>,
                grads: &mut Gradients,
                checkpointer: &mut Checkpointer,
            ) {
                let (x, weight, grad) = saved(&ops, grads, checkpointer);
                let [x_node, weight_node] = ops.parents;
                let options = ops.state.2;
                if let Some(node) = weight_node {
                    let geometry =
                        conv_geometry(&x.shape(), &grad.shape(), &weight.shape(), &options);
                    let dw = weight_grad(&x, &grad, &geometry, weight.shape());
                    grads.register::<Flex>(node.id, dw);
                }
                if let Some(node) = x_node {
                    grads.register::<Flex>(node.id, Flex::$x_backward(x, weight, grad, options));
                }
            }
        }
    };
}

conv_backward!(Conv2dBackward, ConvOptions<2>, conv2d_x_backward);
conv_backward!(Conv3dBackward, ConvOptions<3>, conv3d_x_backward);

#[derive(Debug, Default)]
struct ConvTranspose2dBackward;

impl ConvBackward for ConvTranspose2dBackward {
    type Options = ConvTransposeOptions<2>;
}

impl Backward<Flex, 2> for ConvTranspose2dBackward {
    type State = (NodeId, NodeId, ConvTransposeOptions<2>);

    fn backward(
        self,
        ops: Ops<Self::State, 2>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let (x, weight, grad) = saved(&ops, grads, checkpointer);
        let [x_node, weight_node] = ops.parents;
        let options = ops.state.2;
        if let Some(node) = weight_node {
            // The adjoint of a transposed convolution is a convolution of the output gradient
            // with the same kernel, stride, padding and dilation: its "output" is x.
            let (xs, gs) = (x.shape(), grad.shape());
            let geometry = ConvGeometry {
                batch: xs[0],
                in_channels: gs[1],
                out_channels: xs[1],
                input: spatial(&gs),
                output: spatial(&xs),
                kernel: spatial(&weight.shape()),
                stride: lift(options.stride, 1),
                padding: lift(options.padding, 0),
                dilation: lift(options.dilation, 1),
            };
            let dw = weight_grad(&grad, &x, &geometry, weight.shape());
            grads.register::<Flex>(node.id, dw);
        }
        if let Some(node) = x_node {
            grads.register::<Flex>(
                node.id,
                Flex::conv_transpose2d_x_backward(weight, grad, options),
            );
        }
    }
}
