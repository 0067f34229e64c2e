//! Disparity metrics exactly as the stereo literature and the KITTI devkit define them.
//!
//! Only valid ground-truth pixels count: finite and `0 < gt < max_disp` (`max_disp`
//! infinite for the sparse KITTI ground truth, whose every pixel > 0 counts). With
//! `e = |d - gt|`: EPE is the mean of `e`; `>Npx` is the percentage of pixels with `e > N`;
//! D1-all is the percentage with `e > 3` **and** `e > 0.05 gt` (KITTI 2015). Split-level
//! values are pooled: errors and valid-pixel counts are summed over images, then divided.
//! A non-finite prediction at a valid pixel counts as an infinite error.

use serde::Serialize;

use ednet_data::transforms::is_valid_disparity;

/// Sums over valid pixels, from which every metric follows; add images, then read.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ErrorCounts {
    /// Valid ground-truth pixels.
    pub pixels: u64,
    /// Sum of absolute errors.
    pub error_sum: f64,
    /// Pixels with error above 1, 2, 3, 4, 5 px.
    pub over: [u64; 5],
    /// Pixels that are D1 outliers (`e > 3` and `e > 0.05 gt`).
    pub d1_outliers: u64,
}

/// Why two maps cannot be compared.
#[derive(Debug, thiserror::Error)]
#[error("prediction has {prediction} values but ground truth has {ground_truth}: sizes differ")]
pub struct SizeMismatch {
    /// Values in the prediction.
    pub prediction: usize,
    /// Values in the ground truth.
    pub ground_truth: usize,
}

impl ErrorCounts {
    /// The counts of one prediction against its ground truth (same size, row-major).
    pub fn of_image(
        prediction: &[f32],
        ground_truth: &[f32],
        max_disp: f32,
    ) -> Result<Self, SizeMismatch> {
        if prediction.len() != ground_truth.len() {
            return Err(SizeMismatch {
                prediction: prediction.len(),
                ground_truth: ground_truth.len(),
            });
        }
        let mut counts = ErrorCounts::default();
        for (&d, &gt) in prediction.iter().zip(ground_truth) {
            if is_valid_disparity(gt, max_disp) {
                counts.add_pixel(d, gt);
            }
        }
        Ok(counts)
    }

    /// Counts one valid ground-truth pixel and its prediction (a non-finite prediction is an
    /// infinite error).
    pub fn add_pixel(&mut self, prediction: f32, ground_truth: f32) {
        let e = if prediction.is_finite() {
            f64::from((prediction - ground_truth).abs())
        } else {
            f64::INFINITY
        };
        self.pixels += 1;
        self.error_sum += e;
        for (n, over) in self.over.iter_mut().enumerate() {
            if e > (n + 1) as f64 {
                *over += 1;
            }
        }
        if e > 3.0 && e > 0.05 * f64::from(ground_truth) {
            self.d1_outliers += 1;
        }
    }

    /// Adds another image's (or split's) counts.
    pub fn add(&mut self, other: &ErrorCounts) {
        self.pixels += other.pixels;
        self.error_sum += other.error_sum;
        for (a, b) in self.over.iter_mut().zip(other.over) {
            *a += b;
        }
        self.d1_outliers += other.d1_outliers;
    }

    /// The metrics of these counts (`None` values when there is no valid pixel).
    pub fn metrics(&self) -> Metrics {
        let n = self.pixels as f64;
        let pct = |count: u64| (self.pixels > 0).then(|| 100.0 * count as f64 / n);
        Metrics {
            epe: (self.pixels > 0).then(|| self.error_sum / n),
            bad1: pct(self.over[0]),
            bad2: pct(self.over[1]),
            bad3: pct(self.over[2]),
            bad4: pct(self.over[3]),
            bad5: pct(self.over[4]),
            d1_all: pct(self.d1_outliers),
            pixels: self.pixels,
        }
    }
}

/// Metric values: EPE in pixels, the others in percent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Metrics {
    /// End-point error (mean absolute error, px).
    pub epe: Option<f64>,
    /// % of pixels with error > 1 px.
    pub bad1: Option<f64>,
    /// % of pixels with error > 2 px (KITTI 2012 Out-2px).
    pub bad2: Option<f64>,
    /// % of pixels with error > 3 px (KITTI 2012 Out-3px).
    pub bad3: Option<f64>,
    /// % of pixels with error > 4 px.
    pub bad4: Option<f64>,
    /// % of pixels with error > 5 px.
    pub bad5: Option<f64>,
    /// % of D1 outliers (KITTI 2015 D1-all).
    pub d1_all: Option<f64>,
    /// Valid pixels evaluated.
    pub pixels: u64,
}

/// Pooled and per-image metrics over a split.
#[derive(Debug, Clone, Default)]
pub struct MetricsAccumulator {
    total: ErrorCounts,
    per_image: Vec<(String, ErrorCounts)>,
}

impl MetricsAccumulator {
    /// Adds one image.
    pub fn add_image(
        &mut self,
        name: &str,
        prediction: &[f32],
        ground_truth: &[f32],
        max_disp: f32,
    ) -> Result<(), SizeMismatch> {
        let counts = ErrorCounts::of_image(prediction, ground_truth, max_disp)?;
        self.total.add(&counts);
        self.per_image.push((name.to_string(), counts));
        Ok(())
    }

    /// Pooled metrics: errors and counts summed over all images, then divided.
    pub fn pooled(&self) -> Metrics {
        self.total.metrics()
    }

    /// Metrics of each image, in the order added.
    pub fn per_image(&self) -> Vec<(String, Metrics)> {
        self.per_image
            .iter()
            .map(|(n, c)| (n.clone(), c.metrics()))
            .collect()
    }

    /// Number of images added.
    pub fn images(&self) -> usize {
        self.per_image.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_by_hand_with_masks_inf_and_sparse_zeros() {
        // gt: 0 (KITTI hole), inf (Middlebury hole), 200 (>= max_disp), then four valid pixels.
        let gt = [0.0, f32::INFINITY, 200.0, 10.0, 20.0, 100.0, 50.0];
        let pred = [5.0, 5.0, 5.0, 10.5, 22.0, 103.5, 54.0];
        // Valid errors: 0.5, 2.0, 3.5, 4.0.
        let m = ErrorCounts::of_image(&pred, &gt, 192.0).unwrap().metrics();
        assert_eq!(m.pixels, 4);
        assert!((m.epe.unwrap() - 10.0 / 4.0).abs() < 1e-12);
        assert_eq!(m.bad1, Some(75.0));
        assert_eq!(m.bad2, Some(50.0));
        assert_eq!(m.bad3, Some(50.0));
        // D1: 3.5 > 3 but 3.5 < 0.05 * 100 = 5, so not an outlier; 4.0 > 3 and 4 > 2.5: outlier.
        assert_eq!(m.d1_all, Some(25.0));
    }

    #[test]
    fn the_five_percent_rule_at_its_boundary() {
        // gt 100: the D1 threshold is max(3, 5) = 5 px; an error of exactly 5 is not an outlier.
        let d1 = |pred: f32, gt: f32| {
            ErrorCounts::of_image(&[pred], &[gt], 192.0)
                .unwrap()
                .d1_outliers
        };
        assert_eq!(d1(105.0, 100.0), 0);
        assert_eq!(d1(105.01, 100.0), 1);
        // gt 40: 5 % is 2 px, so the 3 px rule decides; exactly 3 is not an outlier.
        assert_eq!(d1(43.0, 40.0), 0);
        assert_eq!(d1(43.01, 40.0), 1);
        // > 3px is strict too.
        assert_eq!(
            ErrorCounts::of_image(&[13.0], &[10.0], 192.0).unwrap().over[2],
            0
        );
    }

    #[test]
    fn pooled_is_not_the_mean_of_per_image_values() {
        let mut acc = MetricsAccumulator::default();
        // Image a: one valid pixel with error 4. Image b: three valid pixels with error 0.
        acc.add_image("a", &[14.0, 0.0], &[10.0, 0.0], 192.0)
            .unwrap();
        acc.add_image("b", &[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0], 192.0)
            .unwrap();
        let pooled = acc.pooled();
        assert_eq!(pooled.pixels, 4);
        assert_eq!(pooled.epe, Some(1.0));
        assert_eq!(pooled.bad3, Some(25.0));
        let per = acc.per_image();
        assert_eq!(per[0].1.epe, Some(4.0));
        assert_eq!(per[1].1.epe, Some(0.0));
        // The mean of per-image EPEs would be 2.0.
        assert_ne!(pooled.epe, Some((4.0 + 0.0) / 2.0));
        assert_eq!(acc.images(), 2);
    }

    #[test]
    fn no_valid_pixel_and_non_finite_predictions() {
        let m = ErrorCounts::of_image(&[1.0], &[0.0], 192.0)
            .unwrap()
            .metrics();
        assert_eq!((m.pixels, m.epe, m.d1_all), (0, None, None));
        let m = ErrorCounts::of_image(&[f32::NAN, 5.0], &[5.0, 5.0], 192.0)
            .unwrap()
            .metrics();
        assert_eq!(m.epe, Some(f64::INFINITY));
        assert_eq!(m.bad1, Some(50.0));
        assert!(ErrorCounts::of_image(&[1.0], &[1.0, 2.0], 192.0).is_err());
    }
}
