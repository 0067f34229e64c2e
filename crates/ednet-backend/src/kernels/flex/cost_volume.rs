//! The burn-flex operations behind [`super::correlation_volume`] (the
//! [`correlation`](crate::kernels::volume::correlation) kernels on plain tensors, recorded as one autodiff
//! operation with its own backward on autodiff tensors) and
//! [`super::concatenation_volume_conv3d`] (partial-map convolutions, then one
//! [`combine`](crate::kernels::volume::concatenation::combine) operation with its own backward).
#![allow(clippy::result_large_err)]

use burn::backend::Flex;
use burn::backend::TensorMetadata;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Tensor, TensorData};
use burn_autodiff::NodeId;
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::checkpoint::strategy::NoCheckpointing;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops, OpsKind};
use burn_flex::FlexTensor;

use crate::kernels::flex::operand::{Ad, Operand, kind, operand};
use crate::kernels::timings::timed;
use crate::kernels::volume::concatenation::{self, VolumeConvShape};
use crate::kernels::volume::correlation::{
    CorrelationShape, correlation_backward, correlation_forward,
};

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
    let label = || {
        let (c, l, h, w) = (s.channels, s.levels, s.height, s.width);
        format!("correlation volume {c} channels, {l} levels at {h}x{w}")
    };
    let volume = timed(label, || {
        correlation_forward(s, slice(&left), slice(&right))
    });
    let shape = vec![s.batch, s.levels, s.height, s.width];
    FlexTensor::from_data(TensorData::new(volume, shape))
}

/// The correlation volume of two burn-flex f32 tensors of the same kind (plain or autodiff)
/// and shape; `Err((left, right))` otherwise.
pub(in crate::kernels) fn correlation_volume(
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

/// The first 3-D convolution of the squeezed volume of `left` and `right` (burn-flex f32
/// tensors of one kind and shape `[N, C, H, W]`, a `[out, 2C, 3, 3, 3]` weight of the same
/// kind), as the two partial-map convolutions (Burn-op kernels, so that autodiff carries
/// the weight's gradient back to it) and one [`combine`](concatenation::combine) operation;
/// `Err((left, right))` otherwise.
pub(in crate::kernels) fn concatenation_volume_conv3d(
    left: Tensor<4>,
    right: Tensor<4>,
    weight: &Tensor<5>,
    levels: usize,
) -> Result<Tensor<5>, (Tensor<4>, Tensor<4>)> {
    let kinds = [kind(&left), kind(&right), kind(weight)];
    let same_kind = kinds[0].is_some() && kinds.iter().all(|k| *k == kinds[0]);
    let [n, c, h, w] = left.dims();
    let [o, wc, kd, kh, kw] = weight.dims();
    let fits = right.dims() == [n, c, h, w] && wc == 2 * c && [kd, kh, kw] == [3, 3, 3];
    if !same_kind || !fits {
        return Err((left, right));
    }
    let s = VolumeConvShape {
        batch: n,
        channels: c,
        height: h,
        width: w,
        levels,
        out_channels: o,
    };
    // Burn's operations on the weight: `[9 * out, C, 3, 1]`, channels `(kd, kx, out)`:
    // `kernel[(kd * 3 + kx) * out + o, c, ky] = weight[o, half * C + c, kd, ky, kx]`.
    let kernel = |half: usize| {
        weight
            .clone()
            .narrow(1, half * c, c)
            .permute([2, 4, 0, 1, 3])
            .reshape([9 * o, c, 3, 1])
    };
    let options = ConvOptions::new([1, 1], [1, 0], [1, 1], 1);
    let p = crate::kernels::conv2d(left, kernel(0), None, options.clone());
    let q = crate::kernels::conv2d(right, kernel(1), None, options);
    Ok(combine(p, q, s))
}

/// [`concatenation::combine`] of the partial maps `p` and `q` (burn-flex f32 tensors of one
/// kind), recorded with its backward when tracked.
fn combine(p: Tensor<4>, q: Tensor<4>, s: VolumeConvShape) -> Tensor<5> {
    let output = |p: &FlexTensor, q: &FlexTensor| {
        let (p, q) = (contiguous(p), contiguous(q));
        let label = || {
            let (o, l, h, w) = (s.out_channels, s.levels, s.height, s.width);
            format!(
                "concatenation volume conv {o} channels, {l} levels at {h}x{w}: partial maps summed"
            )
        };
        let out = timed(label, || concatenation::combine(&s, slice(&p), slice(&q)));
        let shape = vec![s.batch, s.out_channels, s.levels, s.height, s.width];
        FlexTensor::from_data(TensorData::new(out, shape))
    };
    match (operand(&p), operand(&q)) {
        (Some(Operand::Tracked(p)), Some(Operand::Tracked(q))) => {
            let out = match CombineBackward
                .prepare::<NoCheckpointing>([p.node(), q.node()])
                .compute_bound()
                .stateful()
            {
                OpsKind::Tracked(prep) => prep.finish(s, output(p.primitive(), q.primitive())),
                OpsKind::UnTracked(prep) => prep.finish(output(p.primitive(), q.primitive())),
            };
            Tensor::from_primitive::<Ad>(out)
        }
        (Some(Operand::Plain(p)), Some(Operand::Plain(q))) => {
            Tensor::from_primitive::<Flex>(output(&p, &q))
        }
        _ => unreachable!("the partial maps are burn-flex f32 tensors of their inputs' kind"),
    }
}

/// The backward of [`combine`]: the partial maps' gradients from the output's.
#[derive(Debug)]
struct CombineBackward;

impl Backward<Flex, 2> for CombineBackward {
    type State = VolumeConvShape;

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = contiguous(&grads.consume::<Flex>(&ops.node));
        let s = ops.state;
        let (dp, dq) = concatenation::combine_backward(&s, slice(&grad));
        let maps = vec![s.batch, 9 * s.out_channels, s.height, s.width];
        for (node, values) in ops.parents.into_iter().zip([dp, dq]) {
            if let Some(node) = node {
                let t = FlexTensor::from_data(TensorData::new(values, maps.clone()));
                grads.register::<Flex>(node.id, t);
            }
        }
    }
}
