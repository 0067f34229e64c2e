//! The burn-flex operations behind [`super`]: forward passes and input gradients with
//! [`conv_forward`](crate::kernels::conv::forward), weight gradients with
//! [`weight_grad`](crate::kernels::conv::weight_grad), recorded as autodiff operations on autodiff tensors.
//!
//! Every map here is a plain convolution of some tensor with some kernel:
//! - a convolution's forward, and a transposed convolution's input gradient (the adjoint of a
//!   transposed convolution is the convolution with the same kernel, stride and padding);
//! - at stride 1, a transposed convolution's forward and a convolution's input gradient: the
//!   convolution with the kernel's two channel axes swapped and its taps flipped, padded by
//!   `dilation * (k - 1) - padding`.
//!
//! The strided transposed cases (a transposed convolution's forward, a convolution's input
//! gradient) are the strided convolution's adjoint, [`conv_adjoint`](crate::kernels::conv::adjoint);
//! only 3-D ones strided in depth stay with Burn's kernels.
//!
//! Each entry point returns the caller's input tensor in `Err` when it does not apply (another
//! backend, a dtype other than f32), so that the caller can run the layer's own `forward`.
#![allow(clippy::result_large_err)]

use burn::backend::Flex;
use burn::backend::TensorMetadata;
use burn::backend::ops::ModuleOps;
use burn::tensor::ops::{ConvOptions, ConvTransposeOptions};
use burn::tensor::{Shape, Tensor, TensorData};
use burn_autodiff::NodeId;
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::checkpoint::strategy::NoCheckpointing;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops, OpsKind};
use burn_flex::FlexTensor;

use crate::kernels::conv::adjoint;
use crate::kernels::conv::forward::{ForwardKernel, conv_forward_with, forward_kernel};
use crate::kernels::conv::geometry::ConvGeometry;
use crate::kernels::conv::weight_grad::conv_weight_grad;
use crate::kernels::conv::winograd::TileSize;
use crate::kernels::flex::operand::{Ad, AdTensor, Operand, operand};
use crate::kernels::pointwise::build;
use crate::kernels::timings::timed;

/// Stride, padding (before, after) and dilation of a convolution, spatial axes as (depth,
/// height, width).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Hyper {
    stride: [usize; 3],
    padding: [(usize, usize); 3],
    dilation: [usize; 3],
}

impl Hyper {
    fn of_conv<const N: usize>(options: &ConvOptions<N>) -> Self {
        Hyper {
            stride: lift(options.stride, 1),
            padding: lift(options.padding, (0, 0)),
            dilation: lift(options.dilation, 1),
        }
    }

    /// The convolution that computes the adjoint of a transposed convolution (its input
    /// gradient) with the same kernel.
    fn of_transpose_adjoint(options: &ConvTransposeOptions<2>) -> Self {
        Hyper {
            stride: lift(options.stride, 1),
            padding: lift(options.padding.map(|p| (p, p)), (0, 0)),
            dilation: lift(options.dilation, 1),
        }
    }

    /// At stride 1, the convolution with the swapped and flipped kernel that computes the
    /// transpose of this one (`extra_after`: a transposed convolution's output padding);
    /// `None` when strided or when a padding exceeds the kernel's reach.
    fn flipped(&self, kernel: [usize; 3], extra_after: [usize; 3]) -> Option<Self> {
        if self.stride != [1, 1, 1] {
            return None;
        }
        let mut padding = [(0, 0); 3];
        for axis in 0..3 {
            let reach = self.dilation[axis] * (kernel[axis] - 1);
            padding[axis] = (
                reach.checked_sub(self.padding[axis].0)?,
                (reach + extra_after[axis]).checked_sub(self.padding[axis].1)?,
            );
        }
        Some(Hyper { padding, ..*self })
    }
}

/// The last `N` of three axes' values taken from `values`, the others `fill`.
fn lift<T: Copy, const N: usize>(values: [T; N], fill: T) -> [T; 3] {
    let mut out = [fill; 3];
    out[3 - N..].copy_from_slice(&values);
    out
}

/// Spatial sizes of a 4-D or 5-D shape as (depth, height, width).
fn spatial(shape: &Shape) -> [usize; 3] {
    match shape.num_dims() {
        4 => [1, shape[2], shape[3]],
        _ => [shape[2], shape[3], shape[4]],
    }
}

/// The geometry of convolving `x` (shape `x`) with a kernel `[out, in, k...]` of shape `w`.
fn geometry(x: &Shape, w: &Shape, h: &Hyper) -> Option<ConvGeometry> {
    let input = spatial(x);
    let kernel = spatial(w);
    let mut output = [0; 3];
    for axis in 0..3 {
        let padded = input[axis] + h.padding[axis].0 + h.padding[axis].1;
        let reach = h.dilation[axis] * (kernel[axis] - 1) + 1;
        output[axis] = padded.checked_sub(reach)? / h.stride[axis] + 1;
    }
    Some(ConvGeometry {
        batch: x[0],
        in_channels: x[1],
        out_channels: w[0],
        input,
        output,
        kernel,
        stride: h.stride,
        padding: h.padding.map(|p| p.0),
        dilation: h.dilation,
    })
}

/// `x` convolved with `w` (`[out, in, k...]`): the output of [`conv_forward_with`], with
/// F(4 x 4, 3 x 3) Winograd where `large_tiles` (operations no gradient is taken of).
fn convolve(x: &FlexTensor, w: &FlexTensor, h: &Hyper, large_tiles: bool) -> FlexTensor {
    let g = geometry(&x.shape(), &w.shape(), h).expect("kernel larger than the padded input");
    let (xc, wc) = (x.to_contiguous(), w.to_contiguous());
    let label = || {
        let kernel = match forward_kernel(&g, large_tiles) {
            ForwardKernel::Winograd(TileSize::Four) => "Winograd F(4x4, 3x3)",
            ForwardKernel::Winograd(TileSize::Two) => "Winograd F(2x2, 3x3)",
            ForwardKernel::DepthSlices => "by depth slice",
            ForwardKernel::DepthWinograd => "Winograd F(4x4, 3x3) by depth slice",
            ForwardKernel::Im2col => "im2col",
        };
        format!("conv {}: {kernel}", describe(&g, g.output))
    };
    let y = timed(label, || {
        conv_forward_with(
            &g,
            xc.as_slice::<f32>().expect("contiguous f32"),
            wc.as_slice::<f32>().expect("contiguous f32"),
            large_tiles,
        )
    });
    let mut shape = vec![g.batch, g.out_channels];
    shape.extend_from_slice(if x.shape().num_dims() == 4 {
        &g.output[1..]
    } else {
        &g.output[..]
    });
    FlexTensor::from_data(TensorData::new(y, shape))
}

/// `Ci->Co KxK stride S at HxW` of a convolution, at spatial size `at` (2-D sizes without
/// their depth of 1; one stride where every axis has it).
fn describe(g: &ConvGeometry, at: [usize; 3]) -> String {
    let two_d = g.input[0] == 1 && g.kernel[0] == 1 && at[0] == 1 && g.stride[0] == 1;
    let sizes = |v: [usize; 3]| {
        let v = if two_d { &v[1..] } else { &v[..] };
        v.iter().map(usize::to_string).collect::<Vec<_>>().join("x")
    };
    let stride = match g.stride {
        [s, h, w] if h == w && (two_d || s == h) => h.to_string(),
        other => sizes(other),
    };
    format!(
        "{}->{} {} stride {stride} at {}",
        g.in_channels,
        g.out_channels,
        sizes(g.kernel),
        sizes(at)
    )
}

/// `weight` with its two channel axes swapped and its taps flipped on every spatial axis:
/// `out[b, a, k] = weight[a, b, K - 1 - k]` (taps as one flat index).
fn swap_and_flip(weight: FlexTensor) -> FlexTensor {
    let shape = weight.shape();
    let (a_len, b_len) = (shape[0], shape[1]);
    let taps: usize = (2..shape.num_dims()).map(|i| shape[i]).product();
    let weight = weight.to_contiguous();
    let w = weight.as_slice::<f32>().expect("contiguous f32");
    // SAFETY: each row `b` is written whole, `a_len` runs of `taps` values.
    let out = unsafe {
        build(w.len(), a_len * taps, 1, |b, row| {
            for a in 0..a_len {
                let src = &w[(a * b_len + b) * taps..][..taps];
                for (dst, value) in row[a * taps..][..taps].iter_mut().zip(src.iter().rev()) {
                    dst.write(*value);
                }
            }
        })
    };
    let mut dims: Vec<usize> = (0..shape.num_dims()).map(|i| shape[i]).collect();
    dims.swap(0, 1);
    FlexTensor::from_data(TensorData::new(out, dims))
}

/// The kernel size of a `[a, b, k...]` weight as (depth, height, width).
fn kernel_of(weight: &FlexTensor) -> [usize; 3] {
    spatial(&weight.shape())
}

/// A convolution's forward.
fn conv_nd_forward<const N: usize, const LARGE_TILES: bool>(
    x: FlexTensor,
    weight: FlexTensor,
    options: ConvOptions<N>,
) -> FlexTensor {
    convolve(&x, &weight, &Hyper::of_conv(&options), LARGE_TILES)
}

/// A transposed convolution's forward: a convolution at stride 1, the strided adjoint
/// ([`conv_adjoint`]) otherwise, Burn's own where that does not apply.
fn transposed_forward<const LARGE_TILES: bool>(
    x: FlexTensor,
    weight: FlexTensor,
    options: ConvTransposeOptions<2>,
) -> FlexTensor {
    let adjoint = Hyper::of_transpose_adjoint(&options);
    let extra = lift(options.padding_out, 0);
    match adjoint.flipped(kernel_of(&weight), extra) {
        Some(h) => convolve(&x, &swap_and_flip(weight), &h, LARGE_TILES),
        None => {
            let output = transposed_size(&x.shape(), kernel_of(&weight), &options);
            strided_adjoint(&x, &weight, &adjoint, output, options.groups)
                .unwrap_or_else(|| Flex::conv_transpose2d(x, weight, None, options))
        }
    }
}

/// The spatial output size of a 2-D transposed convolution of `x` (as depth, height, width).
fn transposed_size(x: &Shape, kernel: [usize; 3], options: &ConvTransposeOptions<2>) -> [usize; 3] {
    let size = |i: usize| {
        ((x[i + 2] - 1) * options.stride[i]
            + options.dilation[i] * (kernel[i + 1] - 1)
            + 1
            + options.padding_out[i])
            .saturating_sub(2 * options.padding[i])
    };
    [1, size(0), size(1)]
}

/// The adjoint of the strided convolution `h` with kernel `w` (`[out, in, k...]`) applied to
/// `dy`, shaped like that convolution's input of spatial size `input`: a convolution's input
/// gradient, or a transposed convolution's forward. `None` where [`conv_adjoint`] does not
/// apply, and for grouped convolutions.
fn strided_adjoint(
    dy: &FlexTensor,
    w: &FlexTensor,
    h: &Hyper,
    input: [usize; 3],
    groups: usize,
) -> Option<FlexTensor> {
    let (dy_shape, w_shape) = (dy.shape(), w.shape());
    let g = ConvGeometry {
        batch: dy_shape[0],
        in_channels: w_shape[1],
        out_channels: w_shape[0],
        input,
        output: spatial(&dy_shape),
        kernel: spatial(&w_shape),
        stride: h.stride,
        padding: h.padding.map(|p| p.0),
        dilation: h.dilation,
    };
    if groups != 1 || !adjoint::applies(&g) || dy_shape[1] != g.out_channels {
        return None;
    }
    let (dyc, wc) = (dy.to_contiguous(), w.to_contiguous());
    let label = || {
        let reversed = ConvGeometry {
            in_channels: g.out_channels,
            out_channels: g.in_channels,
            ..g
        };
        format!("strided adjoint {}", describe(&reversed, g.output))
    };
    let values = timed(label, || {
        adjoint::conv_adjoint(
            &g,
            dyc.as_slice::<f32>().expect("contiguous f32"),
            wc.as_slice::<f32>().expect("contiguous f32"),
        )
    });
    let mut shape = vec![g.batch, g.in_channels];
    shape.extend_from_slice(if dy_shape.num_dims() == 4 {
        &input[1..]
    } else {
        &input[..]
    });
    Some(FlexTensor::from_data(TensorData::new(values, shape)))
}

/// Both tensors as burn-flex tensors of f32: plain ones, or autodiff ones.
enum Operands {
    Plain(FlexTensor, FlexTensor),
    Tracked(AdTensor, AdTensor),
}

/// The operands, or `x` back when they are not both plain or both autodiff burn-flex f32
/// tensors.
fn operands<const D: usize>(x: Tensor<D>, weight: Tensor<D>) -> Result<Operands, Tensor<D>> {
    match (operand(&x), operand(&weight)) {
        (Some(Operand::Plain(x)), Some(Operand::Plain(w))) => Ok(Operands::Plain(x, w)),
        (Some(Operand::Tracked(x)), Some(Operand::Tracked(w))) => Ok(Operands::Tracked(x, w)),
        _ => Err(x),
    }
}

/// A convolution's forward on burn-flex tensors, given its options.
type Forward<O> = fn(FlexTensor, FlexTensor, O) -> FlexTensor;

/// Runs `inference` on plain operands, and `training` on autodiff ones, recording backward
/// `B` (F(4 x 4, 3 x 3) Winograd runs in the first only).
fn apply<B: ConvBackward, const D: usize>(
    x: Tensor<D>,
    weight: Tensor<D>,
    options: B::Options,
    [inference, training]: [Forward<B::Options>; 2],
) -> Result<Tensor<D>, Tensor<D>> {
    Ok(match operands(x, weight)? {
        Operands::Plain(x, w) => Tensor::from_primitive::<Flex>(inference(x, w, options)),
        Operands::Tracked(x, w) => {
            Tensor::from_primitive::<Ad>(record::<B>(x, w, options, training))
        }
    })
}

/// A 2-D convolution without bias; `Err(x)` when the tensors are not burn-flex f32 tensors.
pub(in crate::kernels) fn conv2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    options: ConvOptions<2>,
) -> Result<Tensor<4>, Tensor<4>> {
    let forward = [conv_nd_forward::<2, true>, conv_nd_forward::<2, false>];
    apply::<Conv2dBackward, 4>(x, weight, options, forward)
}

/// A 3-D convolution without bias; `Err(x)` as for [`conv2d`].
pub(in crate::kernels) fn conv3d(
    x: Tensor<5>,
    weight: Tensor<5>,
    options: ConvOptions<3>,
) -> Result<Tensor<5>, Tensor<5>> {
    let forward = [conv_nd_forward::<3, true>, conv_nd_forward::<3, false>];
    apply::<Conv3dBackward, 5>(x, weight, options, forward)
}

/// A 2-D transposed convolution without bias; `Err(x)` as for [`conv2d`].
pub(in crate::kernels) fn conv_transpose2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    options: ConvTransposeOptions<2>,
) -> Result<Tensor<4>, Tensor<4>> {
    let forward = [transposed_forward::<true>, transposed_forward::<false>];
    apply::<ConvTranspose2dBackward, 4>(x, weight, options, forward)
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

/// The weight gradient from [`conv_weight_grad`]: `source` is the unfolded tensor and `grad` the
/// one playing the output gradient of the convolution `h`; `shape` is the weight's.
fn weight_grad(source: &FlexTensor, grad: &FlexTensor, h: &Hyper, shape: Shape) -> FlexTensor {
    let (ss, gs) = (source.shape(), grad.shape());
    let geometry = ConvGeometry {
        batch: ss[0],
        in_channels: ss[1],
        out_channels: gs[1],
        input: spatial(&ss),
        output: spatial(&gs),
        kernel: spatial(&shape),
        stride: h.stride,
        padding: h.padding.map(|p| p.0),
        dilation: h.dilation,
    };
    let (source, grad) = (source.to_contiguous(), grad.to_contiguous());
    let values = conv_weight_grad(
        &geometry,
        source.as_slice::<f32>().expect("contiguous f32"),
        grad.as_slice::<f32>().expect("contiguous f32"),
    );
    FlexTensor::from_data(TensorData::new(values, shape))
}

/// A convolution's input gradient: at stride 1 a convolution of `grad` with the swapped and
/// flipped kernel, the strided adjoint ([`conv_adjoint`]) where it applies, Burn's own
/// otherwise.
fn conv_input_grad<const N: usize>(
    x: FlexTensor,
    weight: FlexTensor,
    grad: FlexTensor,
    options: ConvOptions<N>,
) -> FlexTensor {
    let h = Hyper::of_conv(&options);
    if let Some(flipped) = h.flipped(kernel_of(&weight), [0; 3]) {
        return convolve(&grad, &swap_and_flip(weight), &flipped, false);
    }
    if let Some(dx) = strided_adjoint(&grad, &weight, &h, spatial(&x.shape()), options.groups) {
        return dx;
    }
    if N == 2 {
        let options = ConvOptions::<2>::new_with_padding(
            [options.stride[N - 2], options.stride[N - 1]],
            [options.padding[N - 2], options.padding[N - 1]],
            [options.dilation[N - 2], options.dilation[N - 1]],
            options.groups,
        );
        Flex::conv2d_x_backward(x, weight, grad, options)
    } else {
        let lifted = |v: [usize; N]| lift(v, 1);
        let options = ConvOptions::<3>::new_with_padding(
            lifted(options.stride),
            lift(options.padding, (0, 0)),
            lifted(options.dilation),
            options.groups,
        );
        Flex::conv3d_x_backward(x, weight, grad, options)
    }
}

macro_rules! conv_backward {
    ($name:ident, $n:literal) => {
        #[derive(Debug, Default)]
        struct $name;

        impl ConvBackward for $name {
            type Options = ConvOptions<$n>;
        }

        impl Backward<Flex, 2> for $name {
            type State = (NodeId, NodeId, ConvOptions<$n>);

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
                    let h = Hyper::of_conv(&options);
                    let dw = weight_grad(&x, &grad, &h, weight.shape());
                    grads.register::<Flex>(node.id, dw);
                }
                if let Some(node) = x_node {
                    grads.register::<Flex>(node.id, conv_input_grad(x, weight, grad, options));
                }
            }
        }
    };
}

conv_backward!(Conv2dBackward, 2);
conv_backward!(Conv3dBackward, 3);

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
        let adjoint = Hyper::of_transpose_adjoint(&ops.state.2);
        if let Some(node) = weight_node {
            // The adjoint convolution maps the output gradient to x: its weight gradient,
            // with the output gradient unfolded, is this layer's.
            let dw = weight_grad(&grad, &x, &adjoint, weight.shape());
            grads.register::<Flex>(node.id, dw);
        }
        if let Some(node) = x_node {
            grads.register::<Flex>(node.id, convolve(&grad, &weight, &adjoint, false));
        }
    }
}
