//! Error visualisation: the KITTI devkit's error colours and a 2 x 2 panel of left view,
//! prediction, ground truth and error map.

use ednet_data::image_io::RgbImage;

use crate::colormap::colorize_disparity;

/// The KITTI devkit's error bins: `[lower, upper)` of the normalised error
/// `min(e / 3, 20 * e / gt)` (1 = the D1 outlier threshold) and its colour, blue (small)
/// to red (large).
pub const ERROR_BINS: [(f32, f32, [u8; 3]); 10] = [
    (0.0, 0.0625, [49, 54, 149]),
    (0.0625, 0.125, [69, 117, 180]),
    (0.125, 0.25, [116, 173, 209]),
    (0.25, 0.5, [171, 217, 233]),
    (0.5, 1.0, [224, 243, 248]),
    (1.0, 2.0, [254, 224, 144]),
    (2.0, 4.0, [253, 174, 97]),
    (4.0, 8.0, [244, 109, 67]),
    (8.0, 16.0, [215, 48, 39]),
    (16.0, f32::INFINITY, [165, 0, 38]),
];

/// The colour of a pixel with prediction `d` and valid ground truth `gt`.
pub fn error_color(d: f32, gt: f32) -> [u8; 3] {
    let e = (d - gt).abs();
    let normalised = if e.is_finite() {
        (e / 3.0).min(20.0 * e / gt)
    } else {
        f32::INFINITY
    };
    ERROR_BINS
        .iter()
        .find(|(lo, hi, _)| normalised >= *lo && normalised < *hi)
        .map_or(ERROR_BINS[9].2, |b| b.2)
}

/// The error map of a prediction; pixels without valid ground truth (see
/// [`ednet_data::transforms::is_valid_disparity`]) are black.
pub fn error_image(
    prediction: &[f32],
    ground_truth: &[f32],
    width: usize,
    height: usize,
    max_disp: f32,
) -> RgbImage {
    let data = prediction
        .iter()
        .zip(ground_truth)
        .flat_map(|(&d, &g)| {
            if ednet_data::transforms::is_valid_disparity(g, max_disp) {
                error_color(d, g)
            } else {
                [0, 0, 0]
            }
        })
        .collect();
    RgbImage {
        width,
        height,
        data,
    }
}

/// Copies `src` into `dst` with its top-left corner at `(x0, y0)`.
fn blit(dst: &mut RgbImage, src: &RgbImage, x0: usize, y0: usize) {
    for y in 0..src.height {
        let from = &src.data[y * src.width * 3..(y + 1) * src.width * 3];
        let start = ((y0 + y) * dst.width + x0) * 3;
        dst.data[start..start + from.len()].copy_from_slice(from);
    }
}

/// A 2 x 2 panel: left view | prediction (top), ground truth | error map (bottom). All
/// inputs have the left view's size; invalid ground truth is black in both bottom panels.
pub fn error_panel(
    left: &RgbImage,
    prediction: &[f32],
    ground_truth: &[f32],
    max_disp: f32,
) -> RgbImage {
    let (w, h) = (left.width, left.height);
    let gt_shown: Vec<f32> = ground_truth
        .iter()
        .map(|&g| {
            if ednet_data::transforms::is_valid_disparity(g, max_disp) {
                g
            } else {
                f32::NAN
            }
        })
        .collect();
    let mut out = RgbImage {
        width: 2 * w,
        height: 2 * h,
        data: vec![0; 4 * w * h * 3],
    };
    blit(&mut out, left, 0, 0);
    blit(
        &mut out,
        &colorize_disparity(prediction, w, h, max_disp),
        w,
        0,
    );
    blit(
        &mut out,
        &colorize_disparity(&gt_shown, w, h, max_disp),
        0,
        h,
    );
    blit(
        &mut out,
        &error_image(prediction, ground_truth, w, h, max_disp),
        w,
        h,
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_bins_follow_the_devkit_normalisation() {
        // gt 100: e = 2 -> min(0.667, 0.4) = 0.4 -> bin [0.25, 0.5).
        assert_eq!(error_color(102.0, 100.0), ERROR_BINS[3].2);
        // gt 10: e = 2 -> min(0.667, 4.0) = 0.667 -> bin [0.5, 1).
        assert_eq!(error_color(12.0, 10.0), ERROR_BINS[4].2);
        // Exactly at the D1 threshold (e = 3, e / gt = 5 %): 1.0 starts the first outlier bin.
        assert_eq!(error_color(63.0, 60.0), ERROR_BINS[5].2);
        assert_eq!(error_color(10.0, 10.0), ERROR_BINS[0].2);
        assert_eq!(error_color(f32::NAN, 10.0), ERROR_BINS[9].2);
        assert_eq!(error_color(300.0, 10.0), ERROR_BINS[9].2);
    }

    #[test]
    fn the_panel_places_the_four_views() {
        let left = RgbImage {
            width: 2,
            height: 1,
            data: vec![1, 2, 3, 4, 5, 6],
        };
        let panel = error_panel(&left, &[10.0, 10.0], &[10.0, 0.0], 192.0);
        assert_eq!((panel.width, panel.height), (4, 2));
        let px = |x: usize, y: usize| &panel.data[(y * 4 + x) * 3..(y * 4 + x) * 3 + 3];
        assert_eq!(px(0, 0), [1, 2, 3]);
        assert_eq!(px(1, 0), [4, 5, 6]);
        // Bottom right: an exact pixel, then a pixel without ground truth.
        assert_eq!(px(2, 1), ERROR_BINS[0].2);
        assert_eq!(px(3, 1), [0, 0, 0]);
        // Bottom left: ground truth shown, its hole black.
        assert_eq!(px(1, 1), [0, 0, 0]);
        assert_ne!(px(0, 1), [0, 0, 0]);
    }
}
