//! The burn-flex operations behind [`super::correlation_volume`] (the
//! [`correlation`](super::correlation) kernels on plain tensors, recorded as one autodiff
//! operation with its own backward on autodiff tensors) and
//! [`super::concatenation_volume_conv3d`] (plain tensors only).
#![allow(clippy::result_large_err)]

use burn::backend::Flex;
use burn::backend::TensorMetadata;
use burn::tensor::{Tensor, TensorData};
use burn_autodiff::NodeId;
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::checkpoint::strategy::NoCheckpointing;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops, OpsKind};
use burn_flex::FlexTensor;

use super::correlation::{CorrelationShape, correlation_backward, correlation_forward};
use super::flex_operand::{Ad, Operand, operand, plain};
use super::volume_conv::{VolumeConvShape, concatenation_volume_conv3d as volume_conv};

/// The sizes of correlating `left` with `right` over `levels`; `None` unless both are 4-D of
/// one shape.
fn shape_of(left: &FlexTensor, right: &FlexTensor, levels: usize) -> Option<CorrelationShape> {
    let (ls, rs) = (left.shape(), right.shape());
    (ls.num_dims() == 4 && ls == rs).then(|| CorrelationShape {
        batch: ls[0],
        channels: ls[1],
        height: ls[2],
        width: ls[3],
        levels,
    })
}

fn contiguous(t: &FlexTensor) -> FlexTensor {
    t.to_contiguous()
}

fn slice(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().expect("contiguous f32")
}

/// The volume of two plain tensors of shape `s`.
fn forward(s: &CorrelationShape, left: &FlexTensor, right: &FlexTensor) -> FlexTensor {
    let (left, right) = (contiguous(left), contiguous(right));
    let volume = correlation_forward(s, slice(&left), slice(&right));
    let shape = vec![s.batch, s.levels, s.height, s.width];
    FlexTensor::from_data(TensorData::new(volume, shape))
}

/// The correlation volume of two burn-flex f32 tensors of the same kind (plain or autodiff)
/// and shape; `Err((left, right))` otherwise.
pub(super) fn correlation_volume(
    left: Tensor<4>,
    right: Tensor<4>,
    levels: usize,
) -> Result<Tensor<4>, (Tensor<4>, Tensor<4>)> {
    match (operand(&left), operand(&right)) {
        (Some(Operand::Plain(l)), Some(Operand::Plain(r))) => match shape_of(&l, &r, levels) {
            Some(s) => Ok(Tensor::from_primitive::<Flex>(forward(&s, &l, &r))),
            None => Err((left, right)),
        },
        (Some(Operand::Tracked(l)), Some(Operand::Tracked(r))) => {
            let Some(s) = shape_of(l.primitive(), r.primitive(), levels) else {
                return Err((left, right));
            };
            let out = match CorrelationBackward
                .prepare::<NoCheckpointing>([l.node(), r.node()])
                .compute_bound()
                .stateful()
            {
                OpsKind::Tracked(mut prep) => {
                    let (l_state, r_state) = (prep.checkpoint(&l), prep.checkpoint(&r));
                    let volume = forward(&s, l.primitive(), r.primitive());
                    prep.finish((l_state, r_state, s), volume)
                }
                OpsKind::UnTracked(prep) => prep.finish(forward(&s, l.primitive(), r.primitive())),
            };
            Ok(Tensor::from_primitive::<Ad>(out))
        }
        _ => Err((left, right)),
    }
}

/// The backward of [`correlation_volume`], from its saved inputs.
#[derive(Debug)]
struct CorrelationBackward;

impl Backward<Flex, 2> for CorrelationBackward {
    type State = (NodeId, NodeId, CorrelationShape);

    fn backward(
        self,
        ops: Ops<Self::State, 2>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let grad = contiguous(&grads.consume::<Flex>(&ops.node));
        let (l_id, r_id, s) = ops.state;
        let left = contiguous(&checkpointer.retrieve_node_output::<FlexTensor>(l_id));
        let right = contiguous(&checkpointer.retrieve_node_output::<FlexTensor>(r_id));
        let (dl, dr) = correlation_backward(&s, slice(&left), slice(&right), slice(&grad));
        let [l_node, r_node] = ops.parents;
        let features = vec![s.batch, s.channels, s.height, s.width];
        for (node, values) in [(l_node, dl), (r_node, dr)] {
            if let Some(node) = node {
                let t = FlexTensor::from_data(TensorData::new(values, features.clone()));
                grads.register::<Flex>(node.id, t);
            }
        }
    }
}

/// The first 3-D convolution of the squeezed volume of `left` and `right` (plain burn-flex
/// f32 tensors of one shape `[N, C, H, W]`, a `[out, 2C, 3, 3, 3]` weight);
/// `Err((left, right))` otherwise.
pub(super) fn concatenation_volume_conv3d(
    left: Tensor<4>,
    right: Tensor<4>,
    weight: &Tensor<5>,
    levels: usize,
) -> Result<Tensor<5>, (Tensor<4>, Tensor<4>)> {
    let (Some(l), Some(r), Some(w)) = (plain(&left), plain(&right), plain(weight)) else {
        return Err((left, right));
    };
    let Some(features) = shape_of(&l, &r, levels) else {
        return Err((left, right));
    };
    let ws = w.shape();
    let kernel_fits =
        ws.num_dims() == 5 && ws[1] == 2 * features.channels && (2..5).all(|axis| ws[axis] == 3);
    if !kernel_fits {
        return Err((left, right));
    }
    let s = VolumeConvShape {
        batch: features.batch,
        channels: features.channels,
        height: features.height,
        width: features.width,
        levels,
        out_channels: ws[0],
    };
    drop((left, right));
    let (l, r, w) = (contiguous(&l), contiguous(&r), contiguous(&w));
    let out = volume_conv(&s, slice(&l), slice(&r), slice(&w));
    let shape = vec![s.batch, s.out_channels, levels, s.height, s.width];
    Ok(Tensor::from_primitive::<Flex>(FlexTensor::from_data(
        TensorData::new(out, shape),
    )))
}
