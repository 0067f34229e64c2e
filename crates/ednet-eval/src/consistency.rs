//! Left-right consistency: the right view's disparity from the mirrored pair, and which left
//! pixels the two disparities agree on.
//!
//! Mirroring both views and swapping them turns the right view into the left view of a pair
//! with the same geometry, so the same network predicts its disparity; mirroring that
//! prediction back gives `d_R` on the right view's pixels. A left pixel `(u, v)` is
//! consistent when `|d_L(u, v) - d_R(u - round(d_L(u, v)), v)| <= T`; a pixel whose match
//! falls outside the right view, or whose disparities are not finite, is not.

use burn::tensor::Device;
use ednet_data::augment::geometry::{mirror, mirror_disparity};
use ednet_data::disparity::DisparityMap;
use ednet_data::image_io::RgbImage;
use ednet_model::EdNet;

use crate::devkit::fill_holes;
use crate::inference::{InferenceError, predict_pair};

/// The right view's disparity: the network on the mirrored, swapped pair, mirrored back.
pub fn predict_right_disparity(
    model: &EdNet,
    left: &RgbImage,
    right: &RgbImage,
    device: &Device,
) -> Result<DisparityMap, InferenceError> {
    let (mut new_left, mut new_right) = (right.clone(), left.clone());
    mirror(&mut new_left);
    mirror(&mut new_right);
    let mut disparity = predict_pair(model, &new_left, &new_right, device)?;
    mirror_disparity(&mut disparity);
    Ok(disparity)
}

/// Whether each left pixel's disparity agrees with the right view's within `threshold`
/// pixels (row-major, `left`'s size; `right` must have the same size).
pub fn consistency_mask(left: &DisparityMap, right: &DisparityMap, threshold: f32) -> Vec<bool> {
    assert_eq!(
        (left.width, left.height),
        (right.width, right.height),
        "one size for both disparity maps"
    );
    let width = left.width as i64;
    left.data
        .iter()
        .enumerate()
        .map(|(i, &d)| {
            if !d.is_finite() {
                return false;
            }
            let (v, u) = (i / left.width, (i % left.width) as i64);
            let matched = u - d.round() as i64;
            if !(0..width).contains(&matched) {
                return false;
            }
            let d_right = right.data[v * left.width + matched as usize];
            d_right.is_finite() && (d - d_right).abs() <= threshold
        })
        .collect()
}

/// The confidence picture's values: 255 where consistent, 0 where not.
pub fn confidence_values(mask: &[bool]) -> Vec<u8> {
    mask.iter().map(|&c| if c { 255 } else { 0 }).collect()
}

/// `disparity` with its inconsistent pixels filled as the KITTI devkit fills holes: from the
/// smaller (background) of the nearest consistent neighbours on the row, rows extrapolated
/// outwards, then columns ([`fill_holes`]); a map without a consistent pixel becomes the
/// devkit's invalid value, -1.
pub fn fill_inconsistent(disparity: &DisparityMap, mask: &[bool]) -> DisparityMap {
    let mut data: Vec<f32> = disparity
        .data
        .iter()
        .zip(mask)
        .map(|(&d, &consistent)| if consistent { d } else { f32::NAN })
        .collect();
    fill_holes(&mut data, disparity.width, disparity.height);
    DisparityMap {
        width: disparity.width,
        height: disparity.height,
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(width: usize, data: Vec<f32>) -> DisparityMap {
        DisparityMap {
            width,
            height: data.len() / width,
            data,
        }
    }

    #[test]
    fn each_left_pixel_is_checked_against_the_right_pixel_it_matches() {
        // One row of 6: a constant disparity of 2 on both views, except where noted.
        let left = map(6, vec![2.0, 2.0, 2.0, 2.4, 2.0, f32::NAN]);
        let right = map(6, vec![2.0, 5.0, 2.0, 2.0, 2.0, 2.0]);
        let mask = consistency_mask(&left, &right, 1.0);
        // u = 0, 1: u - 2 < 0, outside the right view. u = 2 matches 0 (2 vs 2); u = 3:
        // round(2.4) = 2, matches 1 (2.4 vs 5: off); u = 4 matches 2; u = 5 is NaN.
        assert_eq!(mask, vec![false, false, true, false, true, false]);
        assert_eq!(confidence_values(&mask), vec![0, 0, 255, 0, 255, 0]);
        // The threshold is inclusive (u = 2, 3); 2.5 rounds away from zero, to 3, so u = 3
        // matches 0 (2.5 vs 3.5), not 1 (2.5 vs 0).
        let left = map(4, vec![0.0, 0.0, 0.0, 2.5]);
        let right = map(4, vec![3.5, 0.0, 1.0, 0.0]);
        assert_eq!(
            consistency_mask(&left, &right, 1.0),
            vec![false, true, true, true]
        );
    }

    /// The right view's true disparity from the left view's: each left pixel forward-warped to
    /// `u - round(d)`, the nearest (largest disparity) winning; pixels no left pixel reaches
    /// are unknown (NaN).
    fn right_from_left(left: &DisparityMap) -> DisparityMap {
        let mut right = vec![f32::NAN; left.data.len()];
        for (i, &d) in left.data.iter().enumerate() {
            let (v, u) = (i / left.width, (i % left.width) as i64);
            let target = u - d.round() as i64;
            if (0..left.width as i64).contains(&target) {
                let slot = &mut right[v * left.width + target as usize];
                if slot.is_nan() || d > *slot {
                    *slot = d;
                }
            }
        }
        map(left.width, right)
    }

    #[test]
    fn a_synthetic_scene_s_occluded_pixels_fail_the_check_and_the_rest_pass() {
        let (mut occluded, mut occluded_flagged, mut visible, mut visible_passed) = (0, 0, 0, 0);
        for seed in 0..6 {
            let pair = ednet_data::synth::render_pair(seed, 160, 96);
            let left = &pair.disparity;
            let mask = consistency_mask(left, &right_from_left(left), 1.0);
            for (i, &consistent) in mask.iter().enumerate() {
                let u = (i % left.width) as i64;
                if u - (left.data[i].round() as i64) < 0 {
                    assert!(!consistent, "pixel {i} matches outside the right view");
                    continue;
                }
                if pair.occluded[i] {
                    occluded += 1;
                    occluded_flagged += usize::from(!consistent);
                } else {
                    visible += 1;
                    visible_passed += usize::from(consistent);
                }
            }
        }
        assert!(
            occluded > 100,
            "the scenes have occluded bands ({occluded} pixels)"
        );
        assert!(
            occluded_flagged as f64 >= 0.9 * occluded as f64,
            "{occluded_flagged} of {occluded} occluded pixels flagged"
        );
        assert!(
            visible_passed as f64 >= 0.98 * visible as f64,
            "{visible_passed} of {visible} visible pixels pass"
        );
    }

    #[test]
    fn inconsistent_pixels_take_the_background_neighbour() {
        let disparity = map(5, vec![9.0, 1.0, 1.0, 4.0, 7.0]);
        let mask = [true, false, false, true, false];
        // The run between 9 and 4 takes 4; the last pixel is extrapolated from 4.
        assert_eq!(
            fill_inconsistent(&disparity, &mask).data,
            vec![9.0, 4.0, 4.0, 4.0, 4.0]
        );
    }
}
