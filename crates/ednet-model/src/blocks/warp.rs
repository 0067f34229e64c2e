//! Differentiable horizontal warp of the right image by a left disparity map.

use burn::tensor::ops::{GridSampleOptions, GridSamplePaddingMode, InterpolateMode};
use burn::tensor::{Tensor, TensorData};
use ednet_backend::ops::stack_last;

/// `out[n, c, y, x] = right[n, c, y, x - disp[n, 0, y, x]]`, linearly interpolated along `x`,
/// with border padding and pixel-exact coordinates (PyTorch `grid_sample` with
/// `align_corners = true`). Gradients reach both `right` and `disp`.
///
/// `right: [N, C, H, W]`, `disp: [N, 1, H, W]` (in pixels of this resolution).
pub fn warp_right_to_left(right: Tensor<4>, disp: Tensor<4>) -> Tensor<4> {
    let [n, _, h, w] = right.dims();
    let device = right.device();
    // Normalised pixel-centre coordinates: -1 at column 0, +1 at column w - 1.
    let norm = |i: usize, size: usize| {
        if size > 1 {
            2.0 * i as f32 / (size - 1) as f32 - 1.0
        } else {
            0.0
        }
    };
    let xs: Vec<f32> = (0..w).map(|x| norm(x, w)).collect();
    let ys: Vec<f32> = (0..h).map(|y| norm(y, h)).collect();
    let base_x = Tensor::<4>::from_data(TensorData::new(xs, [1, 1, 1, w]), &device);
    let grid_y =
        Tensor::<4>::from_data(TensorData::new(ys, [1, 1, h, 1]), &device).expand([n, 1, h, w]);
    let scale = if w > 1 { 2.0 / (w - 1) as f64 } else { 0.0 };
    let grid_x = base_x - disp.mul_scalar(scale);
    // [N, H, W, 2] with (x, y) in the last axis, built contiguous: CubeCL's grid sampling
    // reads a permuted grid as if it were contiguous.
    let grid = stack_last(vec![grid_x.squeeze_dim(1), grid_y.squeeze_dim(1)]);
    let options = GridSampleOptions::new(InterpolateMode::Bilinear)
        .with_padding_mode(GridSamplePaddingMode::Border)
        .with_align_corners(true);
    right.grid_sample_2d(grid, options)
}
