//! The self-supervised photometric loss: fine-tuning on a camera's own pairs, which have no
//! ground truth.
//!
//! For each output scale `s` the prediction (in full-resolution pixels) is bilinearly
//! upsampled to the input size (`align_corners = false`) and the right view is warped by it
//! (`warp(I_R)(u, v) = I_R(u - d, v)`, linear along the row, [`warp_right_to_left`]). With
//! the views in `[0, 1]` (the batch's ImageNet normalisation undone):
//!
//! ```text
//! L = sum_s lambda_s * ( P_s + beta * S_s )
//! P_s = mean over the batch's pixels whose warp lands inside the right view
//!       (0 <= u - d <= W - 1) of
//!       mean over channels of [ alpha * clamp((1 - SSIM) / 2, 0, 1) + (1 - alpha) * |I_L - warp(I_R)| ]
//! S_s = mean |dx d~| * exp(-mean_c |dx I_L|) + mean |dy d~| * exp(-mean_c |dy I_L|)
//! ```
//!
//! SSIM is taken per channel over 3 x 3 windows, each mean a 3 x 3 average pool with stride 1
//! and padding 1 that averages only the pixels inside the image (`count_include_pad =
//! false`): `SSIM = (2 mu_x mu_y + C1)(2 s_xy + C2) / ((mu_x^2 + mu_y^2 + C1)(s_x^2 + s_y^2 + C2))`
//! with `s_x^2 = pool(x^2) - mu_x^2`, `s_xy = pool(x y) - mu_x mu_y`. `d~ = d / (mean(d) +
//! 1e-7)`, the mean per image; `dx`, `dy` forward differences, averaged over the pixels
//! where they exist. The inside mask carries no gradient.

use burn::tensor::module::avg_pool2d;
use burn::tensor::ops::AvgPoolOptions;
use burn::tensor::{Tensor, TensorData};
use ednet_data::transforms::{IMAGENET_MEAN, IMAGENET_STD};
use ednet_model::blocks::warp::warp_right_to_left;

use crate::loss::{ScaleWeights, upsample_to};

/// The loss's constants (`[loss]` keys `alpha`, `smoothness`, `ssim_c1`, `ssim_c2`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhotometricConstants {
    /// The SSIM term's share of the per-pixel error (the rest is L1).
    pub alpha: f64,
    /// `beta`, the weight of the edge-aware smoothness.
    pub smoothness: f64,
    /// SSIM's `C1`.
    pub ssim_c1: f64,
    /// SSIM's `C2`.
    pub ssim_c2: f64,
}

impl Default for PhotometricConstants {
    fn default() -> Self {
        Self {
            alpha: 0.85,
            smoothness: 1e-3,
            ssim_c1: 0.01 * 0.01,
            ssim_c2: 0.03 * 0.03,
        }
    }
}

impl PhotometricConstants {
    /// Why these constants cannot be used, if they cannot: `alpha` in `[0, 1]`, the others
    /// finite and non-negative (`C1`, `C2` positive).
    pub fn problem(&self) -> Option<String> {
        if !(0.0..=1.0).contains(&self.alpha) {
            return Some(format!("loss.alpha = {}: must be in [0, 1]", self.alpha));
        }
        if !(self.smoothness.is_finite() && self.smoothness >= 0.0) {
            return Some(format!(
                "loss.smoothness = {}: must be a non-negative number",
                self.smoothness
            ));
        }
        for (key, c) in [("ssim_c1", self.ssim_c1), ("ssim_c2", self.ssim_c2)] {
            if !(c.is_finite() && c > 0.0) {
                return Some(format!("loss.{key} = {c}: must be positive"));
            }
        }
        None
    }
}

/// A batch's normalised views (`[N, 3, H, W]`, ImageNet mean and deviation) back in `[0, 1]`.
pub fn unit_range(view: Tensor<4>) -> Tensor<4> {
    let device = view.device();
    let per_channel = |values: [f32; 3]| {
        Tensor::<4>::from_data(TensorData::new(values.to_vec(), [1, 3, 1, 1]), &device)
    };
    view * per_channel(IMAGENET_STD) + per_channel(IMAGENET_MEAN)
}

/// The 3 x 3 mean of each pixel's neighbourhood inside the image.
fn local_mean(x: Tensor<4>) -> Tensor<4> {
    let options = AvgPoolOptions::new([3, 3])
        .with_stride([1, 1])
        .with_padding([1, 1])
        .with_count_include_pad(false);
    avg_pool2d(x, options)
}

/// Per-pixel, per-channel SSIM of `x` and `y` over 3 x 3 windows.
pub fn ssim(x: Tensor<4>, y: Tensor<4>, c1: f64, c2: f64) -> Tensor<4> {
    let mu_x = local_mean(x.clone());
    let mu_y = local_mean(y.clone());
    let var_x = local_mean(x.clone() * x.clone()) - mu_x.clone() * mu_x.clone();
    let var_y = local_mean(y.clone() * y.clone()) - mu_y.clone() * mu_y.clone();
    let cov = local_mean(x * y) - mu_x.clone() * mu_y.clone();
    let numerator = (mu_x.clone() * mu_y.clone()).mul_scalar(2.0).add_scalar(c1)
        * cov.mul_scalar(2.0).add_scalar(c2);
    let denominator =
        (mu_x.clone() * mu_x + mu_y.clone() * mu_y).add_scalar(c1) * (var_x + var_y).add_scalar(c2);
    numerator / denominator
}

/// 1 where `u - d` lies in `[0, W - 1]`, else 0 (`[N, 1, H, W]`, no gradient).
fn inside_right_view(disparity: &Tensor<4>) -> Tensor<4> {
    let [_, _, _, w] = disparity.dims();
    let device = disparity.device();
    let columns: Vec<f32> = (0..w).map(|u| u as f32).collect();
    let u = Tensor::<4>::from_data(TensorData::new(columns, [1, 1, 1, w]), &device);
    let source = u - disparity.clone().detach();
    let inside = source
        .clone()
        .greater_equal_elem(0.0)
        .bool_and(source.lower_equal_elem((w - 1) as f32));
    inside.float()
}

/// `P_s`: the mean per-pixel error of `left` against the right view warped by `disparity`,
/// over the pixels whose warp lands inside the right view.
fn photometric_error(
    left: &Tensor<4>,
    right: &Tensor<4>,
    disparity: &Tensor<4>,
    constants: &PhotometricConstants,
) -> Tensor<1> {
    let warped = warp_right_to_left(right.clone(), disparity.clone());
    let structure = ssim(
        left.clone(),
        warped.clone(),
        constants.ssim_c1,
        constants.ssim_c2,
    )
    .neg()
    .add_scalar(1.0)
    .mul_scalar(0.5)
    .clamp(0.0, 1.0);
    let absolute = (left.clone() - warped).abs();
    let per_pixel = (structure.mul_scalar(constants.alpha)
        + absolute.mul_scalar(1.0 - constants.alpha))
    .mean_dim(1);
    let mask = inside_right_view(disparity);
    let count = mask.clone().sum().clamp_min(1.0);
    (per_pixel * mask).sum() / count
}

/// Forward differences along `axis` (2: rows, 3: columns), absolute.
fn absolute_gradient(x: Tensor<4>, axis: usize) -> Tensor<4> {
    let size = x.dims()[axis];
    let ahead = x.clone().narrow(axis, 1, size - 1);
    let behind = x.narrow(axis, 0, size - 1);
    (ahead - behind).abs()
}

/// `S_s`: the edge-aware smoothness of `disparity` (divided by its mean per image) against
/// `left`'s edges.
pub fn edge_aware_smoothness(disparity: Tensor<4>, left: &Tensor<4>) -> Tensor<1> {
    let mean = disparity.clone().mean_dims(&[2, 3]);
    let normalised = disparity / mean.add_scalar(1e-7);
    [3, 2]
        .into_iter()
        .map(|axis| {
            let edges = absolute_gradient(left.clone(), axis).mean_dim(1);
            (absolute_gradient(normalised.clone(), axis) * edges.neg().exp()).mean()
        })
        .reduce(|a, b| a + b)
        .expect("two axes")
}

/// `L`: the weighted sum over the four outputs (full, 1/2, 1/4, 1/8, `[N, 1, h, w]`) of the
/// photometric error and `beta` times the smoothness. `left` and `right` are in `[0, 1]`
/// ([`unit_range`]).
pub fn photometric_loss(
    predictions: [Tensor<4>; 4],
    left: &Tensor<4>,
    right: &Tensor<4>,
    weights: ScaleWeights,
    constants: &PhotometricConstants,
) -> Tensor<1> {
    let [_, _, h, w] = left.dims();
    predictions
        .into_iter()
        .zip(weights)
        .map(|(prediction, weight)| {
            let disparity = upsample_to(prediction, [h, w]);
            let photometric = photometric_error(left, right, &disparity, constants);
            let smooth = edge_aware_smoothness(disparity, left);
            (photometric + smooth.mul_scalar(constants.smoothness)).mul_scalar(weight)
        })
        .reduce(|a, b| a + b)
        .expect("four scales")
}
