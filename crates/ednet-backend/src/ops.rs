//! Operations written so that they run, forward and backward, on every backend, where
//! Burn's own version does not.
//!
//! - [`bilinear_resize`]: CubeCL backends (wgpu, vulkan, cuda) have no backward for bilinear
//!   `interpolate`, so training panics in its first backward pass. Here the resize is two
//!   matrix products with fixed interpolation matrices, whose backward every backend has.
//! - [`stack_last`]: CubeCL's `grid_sample_2d` reads its grid as if it were contiguous; a grid
//!   built by stacking planes on the last axis is contiguous on every backend.
//! - [`restride_single_channel`]: on wgpu with fusion and autotuning, a convolution with one
//!   output channel and a tracked weight, followed by a fused chain such as `relu(4 y)`, reads
//!   back shifted and stale values; the same output with its strides made plain is correct.

use burn::tensor::{Device, Tensor, TensorData};

/// The `[out, in]` matrix of 1-D linear interpolation from `input` to `output` samples with
/// `align_corners = false` (PyTorch's and Burn's convention): output `i` samples the input at
/// `(i + 0.5) * input / output - 0.5`, clamped at 0 below and at the last sample above.
pub fn interpolation_matrix(input: usize, output: usize) -> Vec<f32> {
    let mut rows = vec![0.0f32; output * input];
    let scale = input as f64 / output as f64;
    for i in 0..output {
        let source = ((i as f64 + 0.5) * scale - 0.5).max(0.0);
        let below = (source.floor() as usize).min(input - 1);
        let above = (below + 1).min(input - 1);
        let weight_above = (source - below as f64) as f32;
        rows[i * input + below] += 1.0 - weight_above;
        rows[i * input + above] += weight_above;
    }
    rows
}

/// The transposed [`interpolation_matrix`], `[in, out]`, as a contiguous tensor (CubeCL
/// kernels may assume contiguous inputs, so no transposed view is handed to them).
fn transposed_interpolation(input: usize, output: usize, device: &Device) -> Tensor<2> {
    let rows = interpolation_matrix(input, output);
    let transposed = (0..input * output)
        .map(|k| rows[(k % output) * input + k / output])
        .collect::<Vec<f32>>();
    Tensor::from_data(TensorData::new(transposed, [input, output]), device)
}

/// Bilinear resize of `[N, C, H, W]` to `[N, C, h, w]` with `align_corners = false`, values
/// unchanged: `A_h · X · A_wᵀ` with [`interpolation_matrix`] rows. Differentiable on every
/// backend; equal to Burn's bilinear `interpolate` up to f32 rounding.
pub fn bilinear_resize(x: Tensor<4>, [h, w]: [usize; 2]) -> Tensor<4> {
    let [n, c, in_h, in_w] = x.dims();
    if (in_h, in_w) == (h, w) {
        return x;
    }
    let device = x.device();
    // Both products are plain 2-D matrix products (no broadcast batch): rows of the image
    // times `A_wᵀ`, then rows of the transposed result times `A_hᵀ`.
    let width_t = transposed_interpolation(in_w, w, &device);
    let height_t = transposed_interpolation(in_h, h, &device);
    let planes = n * c;
    let wide = x.reshape([planes * in_h, in_w]).matmul(width_t); // [N C H, w]
    let columns = wide
        .reshape([planes, in_h, w])
        .swap_dims(1, 2)
        .reshape([planes * w, in_h]); // [N C w, H]
    columns
        .matmul(height_t) // [N C w, h]
        .reshape([planes, w, h])
        .swap_dims(1, 2)
        .reshape([n, c, h, w])
}

/// `[N, H, W]` planes stacked on a new last axis: `[N, H, W, K]`, contiguous on every backend
/// (a grid for `grid_sample_2d`).
pub fn stack_last(planes: Vec<Tensor<3>>) -> Tensor<4> {
    Tensor::stack(planes, 3)
}

/// `y` (`[N, C, ...]`) with plain row-major strides when it has a single channel, else `y`
/// unchanged; the values are the same. CubeCL's convolutions return a one-channel output as a
/// view of an NHWC result (a unit axis with an unusual stride), and wgpu's fused kernels that
/// consume such a view with a tracked weight upstream read the wrong memory (seen on
/// lavapipe: `relu(4 conv1x1(x))` with its values shifted by three elements).
/// A reshape to `[N, rest]` and back gives the tensor plain strides. On contiguous tensors
/// (every CPU backend) both reshapes are views.
pub fn restride_single_channel<const D: usize>(y: Tensor<D>) -> Tensor<D> {
    let dims = y.dims();
    if D < 3 || dims[1] != 1 {
        return y;
    }
    let rest = dims[2..].iter().product::<usize>();
    y.reshape([dims[0], rest]).reshape(dims)
}

#[cfg(all(test, feature = "flex"))]
mod tests {
    use super::*;
    use burn::tensor::Distribution;
    use burn::tensor::module::interpolate;
    use burn::tensor::ops::{InterpolateMode, InterpolateOptions};

    /// One-channel tensors keep their values and shape, others are returned as they are.
    #[test]
    fn restriding_keeps_values_and_shapes() {
        let device = Device::flex();
        let one = Tensor::<4>::random([2, 1, 3, 5], Distribution::Default, &device);
        let out = restride_single_channel(one.clone());
        assert_eq!(out.dims(), [2, 1, 3, 5]);
        assert_eq!(out.into_data(), one.into_data());
        let five = Tensor::<5>::random([1, 1, 2, 3, 4], Distribution::Default, &device);
        assert_eq!(
            restride_single_channel(five.clone()).into_data(),
            five.into_data()
        );
        let many = Tensor::<4>::random([1, 2, 3, 4], Distribution::Default, &device);
        assert_eq!(
            restride_single_channel(many.clone()).into_data(),
            many.into_data()
        );
    }

    #[test]
    fn interpolation_rows_by_hand() {
        // 2 -> 4 samples: sources -0.25 (clamped to 0), 0.25, 0.75, 1.25 (clamped to 1).
        assert_eq!(
            interpolation_matrix(2, 4),
            vec![1.0, 0.0, 0.75, 0.25, 0.25, 0.75, 0.0, 1.0]
        );
        // 4 -> 2 samples: sources 0.5 and 2.5.
        assert_eq!(
            interpolation_matrix(4, 2),
            vec![0.5, 0.5, 0.0, 0.0, 0.0, 0.0, 0.5, 0.5]
        );
        // Same size: the identity.
        assert_eq!(
            interpolation_matrix(3, 3),
            vec![1., 0., 0., 0., 1., 0., 0., 0., 1.]
        );
    }

    fn burn_resize(x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
        interpolate(
            x,
            InterpolateOptions::new(InterpolateMode::Bilinear)
                .with_align_corners(false)
                .with_output_size(size),
        )
    }

    /// The matrix form equals Burn's bilinear `interpolate` in value and in its gradient.
    #[test]
    fn resize_equals_burns_interpolate_forward_and_backward() {
        let device = Device::flex().autodiff();
        for (from, to) in [([5, 7], [10, 14]), ([8, 16], [64, 128]), ([9, 6], [4, 11])] {
            let x = Tensor::<4>::random([2, 3, from[0], from[1]], Distribution::Default, &device);
            let weights = Tensor::<4>::random([2, 3, to[0], to[1]], Distribution::Default, &device);
            let run = |f: &dyn Fn(Tensor<4>) -> Tensor<4>| {
                let x = x.clone().require_grad();
                let y = f(x.clone());
                let grads = (y.clone() * weights.clone()).sum().backward();
                (y.into_data(), x.grad(&grads).unwrap().into_data())
            };
            let (ours, ours_grad) = run(&|x| bilinear_resize(x, to));
            let (burns, burns_grad) = run(&|x| burn_resize(x, to));
            ours.assert_approx_eq::<f32>(&burns, burn::tensor::Tolerance::absolute(1e-5));
            ours_grad.assert_approx_eq::<f32>(&burns_grad, burn::tensor::Tolerance::absolute(1e-4));
        }
    }

    #[test]
    fn stacked_planes_are_the_last_axis() {
        let device = Device::flex();
        let a = Tensor::<3>::from_floats([[[1.0, 2.0]]], &device);
        let b = Tensor::<3>::from_floats([[[3.0, 4.0]]], &device);
        let grid = stack_last(vec![a, b]);
        assert_eq!(grid.dims(), [1, 1, 2, 2]);
        assert_eq!(
            grid.into_data().try_to_vec::<f32>().unwrap(),
            vec![1.0, 3.0, 2.0, 4.0]
        );
    }
}
