//! The burn-flex operations behind [`super::batch_norm_train`], [`super::batch_norm`] and the
//! rectifiers: the [`pointwise`](crate::kernels::pointwise) kernels on plain tensors, recorded as
//! autodiff operations (one node each, with its own backward) on autodiff tensors.
//!
//! Each entry point returns its input in `Err` when it does not apply (another backend, a dtype
//! other than f32), so that the caller can run Burn's own operation.
#![allow(clippy::result_large_err)]

use burn::backend::AutodiffBackend;
use burn::backend::Flex;
use burn::backend::TensorMetadata;
use burn::tensor::module::BatchNormTrainOutput;
use burn::tensor::{Shape, Tensor, TensorData};
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::checkpoint::strategy::NoCheckpointing;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops, OpsKind};
use burn_flex::FlexTensor;

use crate::kernels::flex::operand::{Ad, Operand, kind, operand, plain, tracked};
use crate::kernels::pointwise::{
    Planes, add_channel_bias, batch_norm_backward, channel_moments, channel_sums, inv_std,
    normalising_affine, rectify, rectify_backward, scale_shift, scale_shift_in_place,
};
use crate::kernels::timings::timed;

/// The contiguous f32 values of a burn-flex tensor.
fn values(t: &FlexTensor) -> FlexTensor {
    t.to_contiguous()
}

fn slice(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().expect("contiguous f32")
}

fn tensor(values: Vec<f32>, shape: Shape) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

/// The timings label of a pointwise `op` on a tensor of `shape`, e.g. `batch norm 32 channels
/// at 48x96x320`.
fn label(op: &str, shape: &Shape) -> String {
    let sizes: Vec<String> = (2..shape.num_dims())
        .map(|i| shape[i].to_string())
        .collect();
    format!("{op} {} channels at {}", shape[1], sizes.join("x"))
}

/// The `[batch, channels, plane]` layout of a shape of rank >= 2.
fn planes(shape: &Shape) -> Planes {
    Planes {
        batch: shape[0],
        channels: shape[1],
        plane: (2..shape.num_dims()).map(|i| shape[i]).product(),
    }
}

/// A leaky rectifier (`slope` 0: a ReLU), computed in place when `x`'s buffer is not shared;
/// `Err(x)` when `x` is not a burn-flex f32 tensor.
pub(in crate::kernels) fn rectifier<const D: usize>(
    x: Tensor<D>,
    slope: f32,
) -> Result<Tensor<D>, Tensor<D>> {
    // In place: a buffer shared with another tensor is copied first (copy on write).
    let forward = |x: FlexTensor| {
        let shape = x.shape();
        timed(
            || label("rectifier", &shape),
            || {
                let mut y = x.to_contiguous();
                drop(x);
                rectify(y.storage_mut::<f32>(), slope);
                y
            },
        )
    };
    match kind(&x) {
        Some(false) => {
            let x = x.try_into_primitive::<Flex>().expect("checked");
            Ok(Tensor::from_primitive::<Flex>(forward(x)))
        }
        Some(true) => {
            let x = x.try_into_primitive::<Ad>().expect("checked");
            let node = x.node();
            let out = match RectifierBackward
                .prepare::<NoCheckpointing>([node])
                .compute_bound()
                .stateful()
            {
                OpsKind::Tracked(prep) => {
                    let y = forward(x.into_primitive());
                    prep.finish((y.clone(), slope), y)
                }
                OpsKind::UnTracked(prep) => prep.finish(forward(x.into_primitive())),
            };
            Ok(Tensor::from_primitive::<Ad>(out))
        }
        None => Err(x),
    }
}

/// The backward of [`rectifier`], from its saved output.
#[derive(Debug)]
struct RectifierBackward;

impl Backward<Flex, 1> for RectifierBackward {
    type State = (FlexTensor, f32);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = values(&grads.consume::<Flex>(&ops.node));
        let [parent] = ops.parents;
        if let Some(node) = parent {
            let (y, slope) = ops.state;
            let dx = rectify_backward(slice(&y), slice(&grad), slope);
            grads.register::<Flex>(node.id, tensor(dx, y.shape()));
        }
    }
}

/// `y + bias` (bias per channel, axis 1), added in place when `y`'s buffer is not shared;
/// `Err(y)` unless both are burn-flex f32 tensors of the same kind (plain or autodiff).
pub(in crate::kernels) fn add_bias<const D: usize>(
    y: Tensor<D>,
    bias: &Tensor<1>,
) -> Result<Tensor<D>, Tensor<D>> {
    let add = |y: &mut FlexTensor, bias: &FlexTensor| {
        let shape = y.shape();
        timed(
            || label("bias", &shape),
            || {
                let bias = values(bias);
                add_channel_bias(y.storage_mut::<f32>(), &planes(&shape), slice(&bias));
            },
        )
    };
    match (kind(&y), operand(bias)) {
        (Some(false), Some(Operand::Plain(b))) => {
            let mut y = y
                .try_into_primitive::<Flex>()
                .expect("checked")
                .to_contiguous();
            add(&mut y, &b);
            Ok(Tensor::from_primitive::<Flex>(y))
        }
        (Some(true), Some(Operand::Tracked(b))) => {
            let y = y.try_into_primitive::<Ad>().expect("checked");
            let nodes = [y.node(), b.node()];
            let mut out = y.into_primitive().to_contiguous();
            add(&mut out, b.primitive());
            let out = match BiasBackward
                .prepare::<NoCheckpointing>(nodes)
                .compute_bound()
                .stateful()
            {
                OpsKind::Tracked(prep) => prep.finish((), out),
                OpsKind::UnTracked(prep) => prep.finish(out),
            };
            Ok(Tensor::from_primitive::<Ad>(out))
        }
        _ => Err(y),
    }
}

/// The backward of [`add_bias`]: the gradient passes to `y` unchanged; the bias's is its
/// per-channel sum.
#[derive(Debug)]
struct BiasBackward;

impl Backward<Flex, 2> for BiasBackward {
    type State = ();

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = values(&grads.consume::<Flex>(&ops.node));
        let [y_node, bias_node] = ops.parents;
        if let Some(node) = bias_node {
            let layout = planes(&grad.shape());
            let sums = channel_sums(slice(&grad), &layout);
            grads.register::<Flex>(node.id, tensor(sums, Shape::new([layout.channels])));
        }
        if let Some(node) = y_node {
            grads.register::<Flex>(node.id, grad);
        }
    }
}

/// Inference-mode batch normalisation with given statistics, in place where `x`'s buffer is not
/// shared; `Err(x)` unless every tensor is a
/// plain burn-flex f32 tensor (on autodiff devices Burn's own operation runs).
pub(in crate::kernels) fn batch_norm<const D: usize>(
    x: Tensor<D>,
    [gamma, beta, mean, variance]: [&Tensor<1>; 4],
    epsilon: f64,
) -> Result<Tensor<D>, Tensor<D>> {
    let values_of = |t: &Tensor<1>| plain(t).map(|p| values(&p));
    let (Some(false), Some(g), Some(b), Some(m), Some(v)) = (
        kind(&x),
        values_of(gamma),
        values_of(beta),
        values_of(mean),
        values_of(variance),
    ) else {
        return Err(x);
    };
    let (scale, shift) = normalising_affine(slice(&g), slice(&b), slice(&m), slice(&v), epsilon);
    let x = x.try_into_primitive::<Flex>().expect("checked");
    let shape = x.shape();
    let y = timed(
        || label("batch norm", &shape),
        || {
            // In place unless the buffer is shared (copy on write).
            let mut y = values(&x);
            drop(x);
            scale_shift_in_place(y.storage_mut::<f32>(), &planes(&shape), &scale, &shift);
            y
        },
    );
    Ok(Tensor::from_primitive::<Flex>(y))
}

/// Training-mode batch normalisation with the batch's own statistics on autodiff burn-flex
/// tensors (one recorded operation); `Err(x)` otherwise.
pub(in crate::kernels) fn batch_norm_train<const D: usize>(
    x: Tensor<D>,
    gamma: &Tensor<1>,
    beta: &Tensor<1>,
    epsilon: f64,
) -> Result<BatchNormTrainOutput<D>, Tensor<D>> {
    let (Some(xt), Some(g), Some(b)) = (tracked(&x), tracked(gamma), tracked(beta)) else {
        return Err(x);
    };
    let xv = values(xt.primitive());
    let shape = xv.shape();
    let layout = planes(&shape);
    let (mean, variance) = channel_moments(slice(&xv), &layout);
    let gamma_values = values(g.primitive());
    let (scale, shift) = normalising_affine(
        slice(&gamma_values),
        slice(&values(b.primitive())),
        &mean,
        &variance,
        epsilon,
    );
    let y = tensor(scale_shift(slice(&xv), &layout, &scale, &shift), shape);
    let channels = Shape::new([layout.channels]);
    let statistic = |v: &[f32]| {
        Tensor::from_primitive::<Ad>(Ad::from_inner(tensor(v.to_vec(), channels.clone())))
    };
    let (mean_out, variance_out) = (statistic(&mean), statistic(&variance));
    let output = match BatchNormBackward
        .prepare::<NoCheckpointing>([xt.node(), g.node(), b.node()])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => {
            let inv: Vec<f32> = variance.iter().map(|v| inv_std(*v, epsilon)).collect();
            prep.finish((xv, gamma_values, mean, inv), y)
        }
        OpsKind::UnTracked(prep) => prep.finish(y),
    };
    Ok(BatchNormTrainOutput {
        output: Tensor::from_primitive::<Ad>(output),
        mean: mean_out,
        variance: variance_out,
    })
}

/// The backward of [`batch_norm_train`]: saved input, gamma, batch mean and `1 / std`.
#[derive(Debug)]
struct BatchNormBackward;

impl Backward<Flex, 3> for BatchNormBackward {
    type State = (FlexTensor, FlexTensor, Vec<f32>, Vec<f32>);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = values(&grads.consume::<Flex>(&ops.node));
        let (x, gamma, mean, inv) = ops.state;
        let shape = x.shape();
        let (dx, dgamma, dbeta) = batch_norm_backward(
            slice(&x),
            slice(&grad),
            &planes(&shape),
            slice(&gamma),
            &mean,
            &inv,
        );
        let channels = Shape::new([mean.len()]);
        let [x_node, gamma_node, beta_node] = ops.parents;
        if let Some(node) = x_node {
            grads.register::<Flex>(node.id, tensor(dx, shape));
        }
        if let Some(node) = gamma_node {
            grads.register::<Flex>(node.id, tensor(dgamma, channels.clone()));
        }
        if let Some(node) = beta_node {
            grads.register::<Flex>(node.id, tensor(dbeta, channels));
        }
    }
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};

    fn autodiff() -> Device {
        Device::flex().autodiff()
    }

    /// `sum(y * mix)` with a weighting that makes every output element matter differently.
    fn weighted_sum<const D: usize>(y: Tensor<D>) -> Tensor<1> {
        let dims = y.dims();
        let count = dims.iter().product::<usize>() as i64;
        let mix = Tensor::<1, Int>::arange(0..count, &y.device())
            .float()
            .mul_scalar(0.37)
            .sin()
            .reshape(dims);
        (y * mix).sum()
    }

    fn assert_close(what: &str, ours: TensorData, burns: TensorData, tolerance: f32) {
        assert_eq!(ours.shape(), burns.shape(), "{what} shape");
        let (a, b) = (
            ours.as_slice::<f32>().unwrap(),
            burns.as_slice::<f32>().unwrap(),
        );
        let scale = b.iter().fold(1.0f32, |m, v| m.max(v.abs()));
        for (i, (p, q)) in a.iter().zip(b).enumerate() {
            assert!(
                (p - q).abs() <= tolerance * scale,
                "{what}[{i}]: {p} vs {q}"
            );
        }
    }

    fn batch_norm_train_matches_burn<const D: usize>(shape: [usize; D]) {
        let device = autodiff();
        let channels = shape[1];
        let x = Tensor::<D>::random(shape, Distribution::Uniform(-2.0, 3.0), &device);
        let gamma = Tensor::<1>::random([channels], Distribution::Uniform(0.5, 1.5), &device);
        let beta = Tensor::<1>::random([channels], Distribution::Uniform(-1.0, 1.0), &device);
        let run = |fused: bool| {
            let (x, gamma, beta) = (
                x.clone().require_grad(),
                gamma.clone().require_grad(),
                beta.clone().require_grad(),
            );
            let result = if fused {
                super::batch_norm_train(x.clone(), &gamma, &beta, 1e-5).expect("applies")
            } else {
                burn::tensor::module::batch_norm_train(x.clone(), gamma.clone(), beta.clone(), 1e-5)
            };
            let grads = weighted_sum(result.output.clone()).backward();
            let grad = |t: &Tensor<1>| t.grad(&grads).expect("gradient").into_data();
            [
                result.output.into_data(),
                result.mean.into_data(),
                result.variance.into_data(),
                x.grad(&grads).expect("input gradient").into_data(),
                grad(&gamma),
                grad(&beta),
            ]
        };
        let (ours, burns) = (run(true), run(false));
        let names = ["output", "mean", "variance", "dx", "dgamma", "dbeta"];
        for ((name, a), b) in names.iter().zip(ours).zip(burns) {
            assert_close(name, a, b, 2e-5);
        }
    }

    #[test]
    fn batch_norm_train_matches_burn_in_2d_and_3d() {
        autodiff().seed(11);
        batch_norm_train_matches_burn([2, 3, 9, 13]);
        batch_norm_train_matches_burn([1, 4, 3, 5, 6]);
    }

    #[test]
    fn batch_norm_with_statistics_matches_burn() {
        let device = Device::flex();
        device.seed(12);
        let x = Tensor::<4>::random([2, 3, 7, 5], Distribution::Default, &device);
        let c = |lo, hi| Tensor::<1>::random([3], Distribution::Uniform(lo, hi), &device);
        let (gamma, beta, mean, var) = (c(0.5, 1.5), c(-1.0, 1.0), c(-0.5, 0.5), c(0.1, 2.0));
        let ours = super::batch_norm(x.clone(), [&gamma, &beta, &mean, &var], 1e-5).unwrap();
        let burns = burn::tensor::module::batch_norm(x, gamma, beta, mean, var, 1e-5);
        assert_close("output", ours.into_data(), burns.into_data(), 1e-6);
    }

    #[test]
    fn rectifiers_match_burn_values_and_gradients() {
        let device = autodiff();
        device.seed(13);
        // Uniform values are never exactly 0, where the two conventions may differ.
        let x = Tensor::<4>::random([2, 3, 11, 7], Distribution::Uniform(-1.0, 1.0), &device);
        for slope in [0.0, 0.1] {
            let run = |fused: bool| {
                let x = x.clone().require_grad();
                let y = match (fused, slope) {
                    (true, _) => super::rectifier(x.clone(), slope as f32).expect("applies"),
                    (false, 0.0) => burn::tensor::activation::relu(x.clone()),
                    (false, _) => burn::tensor::activation::leaky_relu(x.clone(), slope),
                };
                let grads = weighted_sum(y.clone()).backward();
                (y.into_data(), x.grad(&grads).expect("gradient").into_data())
            };
            let ((y, dx), (y_burn, dx_burn)) = (run(true), run(false));
            assert_close("output", y, y_burn, 1e-7);
            assert_close("gradient", dx, dx_burn, 1e-7);
        }
    }

    #[test]
    fn rectifiers_leave_shared_buffers_and_views_correct() {
        for device in [Device::flex(), autodiff()] {
            device.seed(15);
            let x = Tensor::<4>::random([2, 3, 6, 5], Distribution::Uniform(-1.0, 1.0), &device);
            let before = x.to_data();
            let expected = burn::tensor::activation::leaky_relu(x.clone(), 0.1).into_data();
            // `x` is still in use: its buffer must not change.
            let y = super::rectifier(x.clone(), 0.1).expect("applies");
            assert_close("output", y.into_data(), expected.clone(), 0.0);
            assert_close("input kept", x.to_data(), before, 0.0);
            // A strided view and a sub-slice of a larger buffer.
            let view = x.clone().swap_dims(2, 3);
            let want = burn::tensor::activation::relu(view.clone()).into_data();
            assert_close(
                "view",
                super::rectifier(view, 0.0).unwrap().into_data(),
                want,
                0.0,
            );
            let part = x.clone().slice([0..1, 1..3, 0..6, 0..5]);
            let want = burn::tensor::activation::relu(part.clone()).into_data();
            assert_close(
                "slice",
                super::rectifier(part, 0.0).unwrap().into_data(),
                want,
                0.0,
            );
        }
    }

    #[test]
    fn bias_matches_burn_and_leaves_shared_buffers_alone() {
        let device = autodiff();
        device.seed(14);
        let y = Tensor::<4>::random([2, 3, 5, 4], Distribution::Default, &device);
        let bias = Tensor::<1>::random([3], Distribution::Default, &device);
        let run = |fused: bool| {
            let (y, bias) = (y.clone().require_grad(), bias.clone().require_grad());
            let out = if fused {
                super::add_bias(y.clone(), &bias).expect("applies")
            } else {
                y.clone() + bias.clone().reshape([1, 3, 1, 1])
            };
            let grads = weighted_sum(out.clone()).backward();
            let dy = y.grad(&grads).expect("y gradient").into_data();
            (
                out.into_data(),
                dy,
                bias.grad(&grads).expect("bias gradient").into_data(),
            )
        };
        let (ours, burns) = (run(true), run(false));
        assert_close("output", ours.0, burns.0, 1e-6);
        assert_close("y gradient", ours.1, burns.1, 1e-6);
        assert_close("bias gradient", ours.2, burns.2, 1e-5);
        // Plain tensors: a buffer that is still referenced elsewhere is copied, not changed.
        let plain = Device::flex();
        let y = Tensor::<4>::ones([1, 2, 3, 3], &plain);
        let kept = y.clone();
        let bias = Tensor::<1>::from_floats([1.0, -1.0], &plain);
        let out = super::add_bias(y, &bias).expect("applies");
        assert_eq!(
            kept.into_data(),
            Tensor::<4>::ones([1, 2, 3, 3], &plain).into_data()
        );
        let expected = Tensor::<4>::ones([1, 2, 3, 3], &plain) + bias.reshape([1, 2, 1, 1]);
        assert_eq!(out.into_data(), expected.into_data());
    }

    #[test]
    fn other_dtypes_are_handed_back() {
        let device = Device::flex();
        let x = Tensor::<2>::ones([2, 3], &device).cast(burn::tensor::DType::F64);
        assert!(super::rectifier(x, 0.0).is_err());
    }
}
