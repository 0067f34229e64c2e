//! Fast operations on the CPU backend, each with Burn's signature and Burn's result.
//!
//! Burn's generic convolution backward computes the weight gradient as another convolution whose
//! kernel is the whole output gradient, which burn-flex runs slowly (the largest
//! share of a training step). The convolutions here compute exactly what `burn::tensor::module::conv2d` (and
//! `conv3d`, `conv_transpose2d`) computes; on burn-flex f32 tensors they run im2col + matrix
//! products ([`conv::forward`]), and on autodiff burn-flex tensors they record an operation
//! whose backward computes the weight gradient as tiled im2col + matrix products
//! ([`conv::weight_grad`]). Batch normalisation, rectifiers and bias are fused, multi-threaded passes.
//! On every other backend, and for grouped convolutions, each function calls Burn's own (2-D
//! and 3-D convolutions with a one-channel output's strides made plain,
//! [`crate::ops::restride_single_channel`]).

mod buffers;
pub mod conv;
#[cfg(feature = "flex")]
mod flex;
pub mod pointwise;
pub mod simd;
#[cfg(test)]
mod test_support;
pub mod timings;
pub mod volume;

#[cfg(any(test, feature = "testing"))]
use std::cell::Cell;

use burn::tensor::Tensor;
use burn::tensor::module::BatchNormTrainOutput;
use burn::tensor::ops::{ConvOptions, ConvTransposeOptions};

#[cfg(any(test, feature = "testing"))]
thread_local! {
    /// Whether this thread's calls go to Burn's own operations ([`with_burn_ops`]).
    static BURN_OPS_ONLY: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with this module's burn-flex kernels switched off on the calling thread: every
/// function here then calls Burn's own operation, as it does on other backends. This gives a
/// second CPU implementation of every operation (other blocking, other summation order) to
/// measure how far two correct f32 computations of the same network differ. A nested call
/// and a panic inside `f` restore the previous setting; other threads are not affected.
/// Test builds only (the `testing` feature): a release build has no switch to read.
#[cfg(any(test, feature = "testing"))]
pub fn with_burn_ops<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            BURN_OPS_ONLY.with(|only| only.set(self.0));
        }
    }
    let _restore = Restore(BURN_OPS_ONLY.with(|only| only.replace(true)));
    f()
}

/// Whether the calling thread is inside [`with_burn_ops`] (always `false` without the
/// `testing` feature).
#[inline]
pub fn burn_ops_only() -> bool {
    #[cfg(any(test, feature = "testing"))]
    {
        BURN_OPS_ONLY.with(Cell::get)
    }
    #[cfg(not(any(test, feature = "testing")))]
    {
        false
    }
}

/// `burn::tensor::module::conv2d`, with the fast forward and gradients where they apply
/// (burn-flex f32 tensors, one group).
pub fn conv2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    options: ConvOptions<2>,
) -> Tensor<4> {
    #[cfg(feature = "flex")]
    let x = if options.groups == 1 {
        match flex::conv::conv2d(x, weight.clone(), options.clone()) {
            Ok(y) => return add_bias(y, bias),
            Err(x) => x,
        }
    } else {
        x
    };
    crate::ops::restride_single_channel(burn::tensor::module::conv2d(x, weight, bias, options))
}

/// `burn::tensor::module::conv3d`, with the fast forward and gradients where they apply.
pub fn conv3d(
    x: Tensor<5>,
    weight: Tensor<5>,
    bias: Option<Tensor<1>>,
    options: ConvOptions<3>,
) -> Tensor<5> {
    #[cfg(feature = "flex")]
    let x = if options.groups == 1 {
        match flex::conv::conv3d(x, weight.clone(), options.clone()) {
            Ok(y) => return add_bias(y, bias),
            Err(x) => x,
        }
    } else {
        x
    };
    crate::ops::restride_single_channel(burn::tensor::module::conv3d(x, weight, bias, options))
}

/// `burn::tensor::module::conv_transpose2d`, with the fast forward and gradients where they
/// apply.
pub fn conv_transpose2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    options: ConvTransposeOptions<2>,
) -> Tensor<4> {
    #[cfg(feature = "flex")]
    let x = if options.groups == 1 {
        match flex::conv::conv_transpose2d(x, weight.clone(), options.clone()) {
            Ok(y) => return add_bias(y, bias),
            Err(x) => x,
        }
    } else {
        x
    };
    burn::tensor::module::conv_transpose2d(x, weight, bias, options)
}

/// The correlation cost volume `corr[n, d, y, x] = mean_c(left[n, c, y, x] * right[n, c, y,
/// x - d])` for `x >= d`, 0 for `x < d`, `d = 0 .. levels - 1` (`[N, C, H, W] x 2 -> [N, levels,
/// H, W]`), as one operation with its own backward on burn-flex f32 tensors
/// ([`volume::correlation`]). `Err((left, right))` on every other backend and dtype, and for inputs of
/// two shapes: the caller then builds the volume from Burn's operations.
#[allow(clippy::result_large_err)]
pub fn correlation_volume(
    left: Tensor<4>,
    right: Tensor<4>,
    levels: usize,
) -> Result<Tensor<4>, (Tensor<4>, Tensor<4>)> {
    #[cfg(feature = "flex")]
    return flex::cost_volume::correlation_volume(left, right, levels);
    #[cfg(not(feature = "flex"))]
    {
        let _ = levels;
        Err((left, right))
    }
}

/// `conv3d(V, weight)` with a 3 x 3 x 3 kernel, padding 1, stride 1 and no bias, where `V` is
/// the concatenation volume of `left` and `right` (`[N, C, H, W]` each) over `levels` levels:
/// `[N, out, levels, H, W]`, computed without building `V` ([`volume::concatenation`]; 24x fewer
/// multiply-adds at 24 levels), with its gradients on autodiff tensors. burn-flex f32
/// tensors (all plain or all autodiff) only: `Err((left, right))` on other backends, dtypes
/// and shapes, where the caller convolves the built volume.
#[allow(clippy::result_large_err)]
pub fn concatenation_volume_conv3d(
    left: Tensor<4>,
    right: Tensor<4>,
    weight: &Tensor<5>,
    levels: usize,
) -> Result<Tensor<5>, (Tensor<4>, Tensor<4>)> {
    #[cfg(feature = "flex")]
    return flex::cost_volume::concatenation_volume_conv3d(left, right, weight, levels);
    #[cfg(not(feature = "flex"))]
    {
        let _ = (weight, levels);
        Err((left, right))
    }
}

/// `burn::tensor::module::batch_norm_train`: batch normalisation with the batch's own
/// statistics, as one fused, multi-threaded operation (and one backward) on autodiff burn-flex
/// tensors; Burn's own everywhere else.
pub fn batch_norm_train<const D: usize>(
    x: Tensor<D>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    epsilon: f64,
) -> BatchNormTrainOutput<D> {
    #[cfg(feature = "flex")]
    let x = match flex::pointwise::batch_norm_train(x, &gamma, &beta, epsilon) {
        Ok(result) => return result,
        Err(x) => x,
    };
    burn::tensor::module::batch_norm_train(x, gamma, beta, epsilon)
}

/// `burn::tensor::module::batch_norm`: batch normalisation with given statistics, one fused,
/// multi-threaded pass on plain burn-flex tensors; Burn's own everywhere else.
pub fn batch_norm<const D: usize>(
    x: Tensor<D>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    mean: Tensor<1>,
    variance: Tensor<1>,
    epsilon: f64,
) -> Tensor<D> {
    #[cfg(feature = "flex")]
    let x = match flex::pointwise::batch_norm(x, [&gamma, &beta, &mean, &variance], epsilon) {
        Ok(y) => return y,
        Err(x) => x,
    };
    burn::tensor::module::batch_norm(x, gamma, beta, mean, variance, epsilon)
}

/// `activation::relu`, one multi-threaded pass (and one for its gradient) on burn-flex.
pub fn relu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    #[cfg(feature = "flex")]
    let x = match flex::pointwise::rectifier(x, 0.0) {
        Ok(y) => return y,
        Err(x) => x,
    };
    burn::tensor::activation::relu(x)
}

/// `activation::leaky_relu`, one multi-threaded pass (and one for its gradient) on burn-flex
/// when `slope >= 0` (the gradient is read off the output's sign).
pub fn leaky_relu<const D: usize>(x: Tensor<D>, slope: f64) -> Tensor<D> {
    #[cfg(feature = "flex")]
    let x = if slope >= 0.0 {
        match flex::pointwise::rectifier(x, slope as f32) {
            Ok(y) => return y,
            Err(x) => x,
        }
    } else {
        x
    };
    burn::tensor::activation::leaky_relu(x, slope)
}

/// `y + bias` broadcast over every axis but the channels (axis 1): one parallel pass in place
/// on burn-flex (and a per-channel sum for its gradient), a broadcast add elsewhere.
#[cfg(feature = "flex")]
fn add_bias<const D: usize>(y: Tensor<D>, bias: Option<Tensor<1>>) -> Tensor<D> {
    let Some(bias) = bias else {
        return y;
    };
    match flex::pointwise::add_bias(y, &bias) {
        Ok(y) => y,
        Err(y) => {
            let mut shape = [1usize; D];
            shape[1] = bias.dims()[0];
            y + bias.reshape(shape)
        }
    }
}

#[cfg(all(test, feature = "flex"))]
mod tests {
    use super::*;
    use burn::module::Param;
    use burn::nn::conv::{
        Conv2d, Conv2dConfig, Conv3d, Conv3dConfig, ConvTranspose2d, ConvTranspose2dConfig,
    };
    use burn::nn::{PaddingConfig2d, PaddingConfig3d};
    use burn::tensor::{Device, Distribution};

    /// Our `conv2d` with the hyper-parameters of a Burn layer with explicit padding (or
    /// `same` padding of a stride-1 `k x k` kernel, `(k - 1) / 2` on every side).
    fn ours_2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
        let [kh, kw] = conv.kernel_size;
        let (top, left, bottom, right) = match conv.padding {
            PaddingConfig2d::Explicit(t, l, b, r) => (t, l, b, r),
            PaddingConfig2d::Same => ((kh - 1) / 2, (kw - 1) / 2, (kh - 1) / 2, (kw - 1) / 2),
            PaddingConfig2d::Valid => (0, 0, 0, 0),
        };
        let options = ConvOptions::new_with_padding(
            conv.stride,
            [(top, bottom), (left, right)],
            conv.dilation,
            conv.groups,
        );
        conv2d(
            x,
            conv.weight.val(),
            conv.bias.as_ref().map(|b| b.val()),
            options,
        )
    }

    /// Our `conv3d` with the hyper-parameters of a Burn layer with explicit padding.
    fn ours_3d(conv: &Conv3d, x: Tensor<5>) -> Tensor<5> {
        let PaddingConfig3d::Explicit(d, h, w) = conv.padding else {
            panic!("the tests use explicit padding");
        };
        let options = ConvOptions::new(conv.stride, [d, h, w], conv.dilation, conv.groups);
        conv3d(
            x,
            conv.weight.val(),
            conv.bias.as_ref().map(|b| b.val()),
            options,
        )
    }

    /// Our `conv_transpose2d` with the hyper-parameters of a Burn layer.
    fn ours_transposed(conv: &ConvTranspose2d, x: Tensor<4>) -> Tensor<4> {
        let options = ConvTransposeOptions::new(
            conv.stride,
            conv.padding,
            conv.padding_out,
            conv.dilation,
            conv.groups,
        );
        conv_transpose2d(
            x,
            conv.weight.val(),
            conv.bias.as_ref().map(|b| b.val()),
            options,
        )
    }

    fn device() -> Device {
        Device::flex().autodiff()
    }

    /// Values and gradients (input, weight, bias) of `ours` and `burns` on the same input and an
    /// output weighting that makes every output element matter differently.
    fn compare<const D: usize>(
        x: Tensor<D>,
        weight: &Param<Tensor<D>>,
        bias: &Param<Tensor<1>>,
        ours: impl Fn(Tensor<D>) -> Tensor<D>,
        burns: impl Fn(Tensor<D>) -> Tensor<D>,
    ) {
        let run = |f: &dyn Fn(Tensor<D>) -> Tensor<D>| {
            let x = x.clone().require_grad();
            let y = f(x.clone());
            let dims = y.dims();
            let count = dims.iter().product::<usize>() as i64;
            let mix = Tensor::<1, burn::tensor::Int>::arange(0..count, &y.device())
                .float()
                .mul_scalar(0.37)
                .sin()
                .reshape(dims);
            let loss = (y.clone() * mix).sum();
            let grads = loss.backward();
            let grad = |t: &Tensor<D>| t.grad(&grads).expect("gradient").into_data();
            (
                y.into_data(),
                grad(&x),
                grad(&weight.val()),
                bias.val().grad(&grads).expect("bias gradient").into_data(),
            )
        };
        let a = run(&ours);
        let b = run(&burns);
        let close = |name: &str, a: &TensorData, b: &TensorData| {
            assert_eq!(a.shape(), b.shape(), "{name} shape");
            let (a, b) = (a.as_slice::<f32>().unwrap(), b.as_slice::<f32>().unwrap());
            let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1.0);
            for (i, (p, q)) in a.iter().zip(b).enumerate() {
                assert!((p - q).abs() <= 2e-5 * scale, "{name}[{i}]: {p} vs {q}");
            }
        };
        close("output", &a.0, &b.0);
        close("input gradient", &a.1, &b.1);
        close("weight gradient", &a.2, &b.2);
        close("bias gradient", &a.3, &b.3);
    }

    use burn::tensor::TensorData;

    fn input<const D: usize>(shape: [usize; D]) -> Tensor<D> {
        Tensor::random(shape, Distribution::Uniform(-1.0, 1.0), &device())
    }

    #[test]
    fn conv2d_matches_burn_forward_and_gradients() {
        device().seed(1);
        for (k, stride, pad, dilation, size) in [
            (3, 1, 1, 1, (13, 17)),
            (3, 2, 1, 1, (16, 20)),
            (7, 2, 3, 1, (19, 23)),
            (3, 1, 2, 2, (11, 14)),
            (1, 1, 0, 1, (9, 9)),
        ] {
            let conv = Conv2dConfig::new([3, 5], [k, k])
                .with_stride([stride, stride])
                .with_dilation([dilation, dilation])
                .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
                .init(&device());
            compare_2d(&conv, input([2, 3, size.0, size.1]));
        }
    }

    /// [`compare`] of our 2-D convolution with Burn's layer.
    fn compare_2d(conv: &Conv2d, x: Tensor<4>) {
        let bias = conv.bias.clone().unwrap();
        compare(
            x,
            &conv.weight,
            &bias,
            |x| ours_2d(conv, x),
            |x| conv.forward(x),
        );
    }

    #[test]
    fn winograd_layers_match_burn_forward_and_gradients() {
        use super::test_support::geometry_2d;
        device().seed(4);
        let (ci, co, size) = (256, 48, (32, 40));
        // The forward, the input gradient (the flipped convolution, Co -> Ci) and the weight
        // gradient of this layer all run as Winograd.
        let forward = geometry_2d(2, ci, co, size, 3, 1, 1, 1);
        let input_grad = geometry_2d(2, co, ci, size, 3, 1, 1, 1);
        assert!(conv::winograd::use_for_forward(&forward));
        assert!(conv::winograd::use_for_forward(&input_grad));
        assert!(conv::winograd::use_for_weight_grad(&forward));
        let conv = Conv2dConfig::new([ci, co], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&device());
        compare_2d(&conv, input([2, ci, size.0, size.1]));
    }

    #[test]
    fn conv3d_matches_burn_forward_and_gradients() {
        device().seed(2);
        let conv = Conv3dConfig::new([4, 3], [3, 3, 3])
            .with_padding(PaddingConfig3d::Explicit(1, 1, 1))
            .init(&device());
        let bias = conv.bias.clone().unwrap();
        let x = input([2, 4, 5, 6, 7]);
        compare(
            x,
            &conv.weight,
            &bias,
            |x| ours_3d(&conv, x),
            |x| conv.forward(x),
        );
    }

    #[test]
    fn depth_sliced_conv3d_matches_burn_forward_and_gradients() {
        device().seed(5);
        // 16 -> 16: the forward, the input gradient and the weight gradient all unfold each
        // depth slice once.
        let conv = Conv3dConfig::new([16, 16], [3, 3, 3])
            .with_padding(PaddingConfig3d::Explicit(1, 1, 1))
            .init(&device());
        let g = conv::ConvGeometry {
            batch: 2,
            in_channels: 16,
            out_channels: 16,
            input: [5, 6, 7],
            output: [5, 6, 7],
            kernel: [3; 3],
            stride: [1; 3],
            padding: [1; 3],
            dilation: [1; 3],
        };
        assert!(conv::depth_slices::applies(&g));
        let bias = conv.bias.clone().unwrap();
        compare(
            input([2, 16, 5, 6, 7]),
            &conv.weight,
            &bias,
            |x| ours_3d(&conv, x),
            |x| conv.forward(x),
        );
    }

    #[test]
    fn small_maps_split_by_channel_match_burn_forward_and_gradients() {
        device().seed(6);
        // 32 -> 64 at 5 x 9, batch 2: two tiles, so the forward splits the output channels
        // between workers and the weight gradient its columns.
        let conv = Conv2dConfig::new([32, 64], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&device());
        compare_2d(&conv, input([2, 32, 5, 9]));
    }

    #[test]
    fn conv_transpose2d_matches_burn_forward_and_gradients() {
        device().seed(3);
        for (k, stride, pad, pad_out) in [(4, 2, 1, 0), (3, 2, 1, 1), (3, 1, 1, 0), (5, 1, 1, 0)] {
            let conv = ConvTranspose2dConfig::new([5, 3], [k, k])
                .with_stride([stride, stride])
                .with_padding([pad, pad])
                .with_padding_out([pad_out, pad_out])
                .init(&device());
            let bias = conv.bias.clone().unwrap();
            let x = input([2, 5, 7, 9]);
            compare(
                x,
                &conv.weight,
                &bias,
                |x| ours_transposed(&conv, x),
                |x| conv.forward(x),
            );
        }
    }

    fn assert_close<const D: usize>(what: &str, ours: Tensor<D>, burns: Tensor<D>) {
        let (ours, burns) = (ours.into_data(), burns.into_data());
        assert_eq!(ours.shape(), burns.shape(), "{what}");
        let (a, b) = (
            ours.as_slice::<f32>().unwrap(),
            burns.as_slice::<f32>().unwrap(),
        );
        for (i, (p, q)) in a.iter().zip(b).enumerate() {
            assert!(
                (p - q).abs() <= 1e-5 * (1.0 + q.abs()),
                "{what} [{i}]: {p} vs {q}"
            );
        }
    }

    #[test]
    fn inference_on_plain_tensors_matches_burn() {
        let device = Device::flex();
        for (k, stride, pad) in [(3, 1, 1), (3, 2, 1), (7, 2, 3), (1, 1, 0), (3, 1, 0)] {
            let conv = Conv2dConfig::new([4, 6], [k, k])
                .with_stride([stride, stride])
                .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
                .init(&device);
            let x = Tensor::<4>::random([2, 4, 13, 11], Distribution::Default, &device);
            assert_close("conv2d", ours_2d(&conv, x.clone()), conv.forward(x));
        }
        for (k, stride, pad, pad_out) in [
            (3, 1, 1, 0),
            (3, 1, 0, 0),
            (1, 1, 0, 0),
            (5, 1, 2, 0),
            (4, 2, 1, 0),
            (3, 2, 1, 1),
        ] {
            let conv = ConvTranspose2dConfig::new([4, 6], [k, k])
                .with_stride([stride, stride])
                .with_padding([pad, pad])
                .with_padding_out([pad_out, pad_out])
                .init(&device);
            let x = Tensor::<4>::random([2, 4, 9, 11], Distribution::Default, &device);
            assert_close(
                "transposed",
                ours_transposed(&conv, x.clone()),
                conv.forward(x),
            );
        }
        let conv = Conv3dConfig::new([3, 2], [3, 3, 3])
            .with_padding(PaddingConfig3d::Explicit(1, 1, 1))
            .init(&device);
        let x = Tensor::<5>::random([1, 3, 4, 6, 5], Distribution::Default, &device);
        assert_close("conv3d", ours_3d(&conv, x.clone()), conv.forward(x));
    }

    #[test]
    fn grouped_convolutions_run_as_burn_runs_them_and_same_padding_matches() {
        let device = Device::flex();
        let grouped = Conv2dConfig::new([4, 6], [3, 3])
            .with_groups(2)
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&device);
        let x = Tensor::<4>::random([1, 4, 6, 7], Distribution::Default, &device);
        assert_eq!(
            ours_2d(&grouped, x.clone()).into_data(),
            grouped.forward(x.clone()).into_data()
        );
        let same = Conv2dConfig::new([4, 6], [3, 3])
            .with_padding(PaddingConfig2d::Same)
            .init(&device);
        assert_close("same", ours_2d(&same, x.clone()), same.forward(x));
    }

    #[test]
    fn kernel_timings_name_each_call_while_recording() {
        use timings::{record_kernel_timings, take_kernel_timings};
        let device = Device::flex();
        let x = Tensor::<4>::random([1, 3, 10, 12], Distribution::Default, &device);
        let w = Tensor::<4>::random([4, 3, 3, 3], Distribution::Default, &device);
        let strided = ConvOptions::new([2, 2], [1, 1], [1, 1], 1);
        let y = Tensor::<4>::random([1, 4, 5, 6], Distribution::Default, &device);
        let transposed = ConvTransposeOptions::new([2, 2], [1, 1], [1, 1], [1, 1], 1);
        let ones = Tensor::<1>::ones([4], &device);
        let run = || {
            let _ = conv2d(x.clone(), w.clone(), None, strided.clone()).into_data();
            let _ = conv_transpose2d(y.clone(), w.clone(), None, transposed.clone()).into_data();
            let [g, b, m, v] = [0.5, 0.1, 0.2, 2.0].map(|c| ones.clone().mul_scalar(c));
            let _ = relu(batch_norm(y.clone(), g, b, m, v, 1e-5)).into_data();
        };
        // Other tests of this binary may run kernels meanwhile: look for these calls alone.
        let labels = [
            "conv 3->4 3x3 stride 2 at 5x6: im2col",
            "strided adjoint 4->3 3x3 stride 2 at 5x6",
            "batch norm 4 channels at 5x6",
            "rectifier 4 channels at 5x6",
        ];
        let ours = |t: &timings::KernelTiming| labels.contains(&t.label.as_str());
        record_kernel_timings(true);
        run();
        record_kernel_timings(false);
        let recorded: Vec<_> = take_kernel_timings().into_iter().filter(ours).collect();
        let names: Vec<&str> = recorded.iter().map(|t| t.label.as_str()).collect();
        assert_eq!(names, labels, "{recorded:?}");
        assert!(recorded.iter().all(|t| t.ms >= 0.0 && t.ms.is_finite()));
        run();
        assert!(
            !take_kernel_timings().iter().any(ours),
            "recorded while off"
        );
    }
}
