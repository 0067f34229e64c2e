//! The multi-scale smooth-L1 loss (paper, Section IV-B).
//!
//! For each scale, the prediction (already in full-resolution pixel units) is bilinearly
//! upsampled to the ground truth's resolution (`align_corners = false`, values unchanged),
//! compared with smooth-L1 (beta 1) on the valid pixels (finite, `0 < gt < max_disp`),
//! averaged over them, weighted, and summed over scales. Upsampling the prediction rather
//! than downsampling the ground truth keeps sparse KITTI holes out of the comparison.

use burn::tensor::{Device, Tensor, TensorData};
use ednet_backend::ops::bilinear_resize;
use ednet_data::transforms::is_valid_disparity;

/// Loss weights of the four outputs (full, 1/2, 1/4, 1/8).
pub type ScaleWeights = [f64; 4];

/// Scene Flow weights of the paper: 1.0, 0.8, 0.8, 0.6.
pub const SCENEFLOW_WEIGHTS: ScaleWeights = [1.0, 0.8, 0.8, 0.6];
/// KITTI fine-tuning weights of the paper: 0.6, 0.8, 0.8, 1.0.
pub const KITTI_WEIGHTS: ScaleWeights = [0.6, 0.8, 0.8, 1.0];

/// Ground truth as the loss uses it: invalid pixels replaced by 0 (so that no infinity
/// enters the graph) and a 0/1 mask of the valid ones.
#[derive(Debug, Clone)]
pub struct MaskedTarget {
    /// `[N, 1, H, W]` ground truth, 0 where invalid.
    pub target: Tensor<4>,
    /// `[N, 1, H, W]` 1 where valid, 0 elsewhere.
    pub mask: Tensor<4>,
    /// Number of valid pixels.
    pub valid: usize,
}

impl MaskedTarget {
    /// From a batch's `N x H x W` ground-truth values.
    pub fn new(values: &[f32], [n, h, w]: [usize; 3], max_disp: f32, device: &Device) -> Self {
        assert_eq!(values.len(), n * h * w, "ground truth size");
        let mut target = Vec::with_capacity(values.len());
        let mut mask = Vec::with_capacity(values.len());
        let mut valid = 0;
        for &v in values {
            let ok = is_valid_disparity(v, max_disp);
            valid += usize::from(ok);
            target.push(if ok { v } else { 0.0 });
            mask.push(if ok { 1.0 } else { 0.0 });
        }
        MaskedTarget {
            target: Tensor::from_data(TensorData::new(target, [n, 1, h, w]), device),
            mask: Tensor::from_data(TensorData::new(mask, [n, 1, h, w]), device),
            valid,
        }
    }
}

/// Mean smooth-L1 (beta 1) over the masked pixels: `0.5 e^2` for `e < 1`, `e - 0.5` otherwise.
pub fn masked_smooth_l1(prediction: Tensor<4>, target: &MaskedTarget) -> Tensor<1> {
    let e = (prediction - target.target.clone()).abs();
    let quadratic = e.clone().powf_scalar(2.0).mul_scalar(0.5);
    let linear = e.clone().sub_scalar(0.5);
    let per_pixel = quadratic.mask_where(e.greater_equal_elem(1.0), linear);
    (per_pixel * target.mask.clone())
        .sum()
        .div_scalar(target.valid.max(1) as f64)
}

/// Bilinear upsampling to `[h, w]` with `align_corners = false`; values unchanged (matrix
/// products, differentiable on every backend: [`bilinear_resize`]).
pub fn upsample_to(t: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    bilinear_resize(t, size)
}

/// The weighted sum over scales of the masked smooth-L1 of each upsampled prediction.
/// `predictions` are full, 1/2, 1/4, 1/8 (`[N, 1, h, w]`).
pub fn multiscale_loss(
    predictions: [Tensor<4>; 4],
    target: &MaskedTarget,
    weights: ScaleWeights,
) -> Tensor<1> {
    let [_, _, h, w] = target.target.dims();
    predictions
        .into_iter()
        .zip(weights)
        .map(|(p, weight)| masked_smooth_l1(upsample_to(p, [h, w]), target).mul_scalar(weight))
        .reduce(|a, b| a + b)
        .expect("four scales")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t4(values: Vec<f32>, shape: [usize; 4]) -> Tensor<4> {
        Tensor::from_data(TensorData::new(values, shape), &Device::flex())
    }

    fn scalar(t: Tensor<1>) -> f64 {
        f64::from(t.into_scalar::<f32>())
    }

    #[test]
    fn smooth_l1_by_hand_with_holes() {
        // gt: valid 10, KITTI hole 0, Middlebury hole inf, out of range 200, valid 5.
        let target = MaskedTarget::new(
            &[10.0, 0.0, f32::INFINITY, 200.0, 5.0, 7.0],
            [1, 2, 3],
            192.0,
            &Device::flex(),
        );
        assert_eq!(target.valid, 3);
        // Errors on valid pixels: 0.5 (quadratic: 0.125), 3 (linear: 2.5), 1 (linear: 0.5).
        let pred = t4(vec![10.5, 99.0, 99.0, 99.0, 8.0, 6.0], [1, 1, 2, 3]);
        let loss = scalar(masked_smooth_l1(pred, &target));
        assert!((loss - (0.125 + 2.5 + 0.5) / 3.0).abs() < 1e-6, "{loss}");
    }

    #[test]
    fn multiscale_weights_and_upsampling_by_hand() {
        // Full-resolution 2 x 4 ground truth, all valid and equal to 4, except one hole.
        let target = MaskedTarget::new(
            &[4.0, 4.0, 4.0, 0.0, 4.0, 4.0, 4.0, 4.0],
            [1, 2, 4],
            192.0,
            &Device::flex(),
        );
        let full = t4(vec![4.0; 8], [1, 1, 2, 4]); // error 0
        // 1/2: one row [2, 6] upsamples (align_corners = false) to [2, 3, 5, 6] on both rows:
        // errors 2, 1, 1, 2 -> smooth-L1 1.5, 0.5, 0.5, 1.5; the hole drops one 1.5.
        let half = t4(vec![2.0, 6.0], [1, 1, 1, 2]);
        let quarter = t4(vec![4.5], [1, 1, 1, 1]); // error 0.5 everywhere -> 0.125
        let eighth = t4(vec![14.0], [1, 1, 1, 1]); // error 10 -> 9.5
        let loss = scalar(multiscale_loss(
            [full, half, quarter, eighth],
            &target,
            SCENEFLOW_WEIGHTS,
        ));
        let half_term = (1.5 + 0.5 + 0.5 + 0.0 + 1.5 + 0.5 + 0.5 + 1.5) / 7.0;
        let expected = 1.0 * 0.0 + 0.8 * half_term + 0.8 * 0.125 + 0.6 * 9.5;
        assert!((loss - expected).abs() < 1e-5, "{loss} vs {expected}");
    }

    #[test]
    fn no_valid_pixel_gives_zero_loss_not_nan() {
        let target = MaskedTarget::new(&[0.0, f32::NAN], [1, 1, 2], 192.0, &Device::flex());
        let loss = scalar(masked_smooth_l1(t4(vec![3.0, 4.0], [1, 1, 1, 2]), &target));
        assert_eq!(loss, 0.0);
    }
}
