//! Per-sample transforms: validity, random crops, ImageNet normalisation, padding to a
//! multiple of 64 and the matching crop back.

use rand::Rng;

use crate::disparity::DisparityMap;
use crate::error::{DataError, Result};
use crate::image_io::RgbImage;

/// ImageNet channel means (RGB) on values in `[0, 1]`.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB) on values in `[0, 1]`.
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Whether a ground-truth value counts for the loss and the metrics: finite and
/// `0 < gt < max_disp`. KITTI's invalid 0 and Middlebury's `+inf` are both rejected.
pub fn is_valid_disparity(gt: f32, max_disp: f32) -> bool {
    gt.is_finite() && gt > 0.0 && gt < max_disp
}

/// The validity mask of a ground-truth map (see [`is_valid_disparity`]).
pub fn valid_mask(gt: &DisparityMap, max_disp: f32) -> Vec<bool> {
    gt.data
        .iter()
        .map(|&d| is_valid_disparity(d, max_disp))
        .collect()
}

/// A rectangular window of an image, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CropWindow {
    /// First row.
    pub top: usize,
    /// First column.
    pub left: usize,
    /// Number of rows.
    pub height: usize,
    /// Number of columns.
    pub width: usize,
}

impl CropWindow {
    /// A uniformly random `height x width` window inside an `image_height x image_width`
    /// image. The same window is applied to both views and the disparity.
    pub fn random(
        rng: &mut impl Rng,
        image_height: usize,
        image_width: usize,
        height: usize,
        width: usize,
    ) -> Result<Self> {
        if height == 0 || width == 0 || height > image_height || width > image_width {
            return Err(DataError::Invalid(format!(
                "cannot crop {height} x {width} (h x w) from an image of {image_height} x {image_width}"
            )));
        }
        Ok(CropWindow {
            top: rng.random_range(0..=image_height - height),
            left: rng.random_range(0..=image_width - width),
            height,
            width,
        })
    }
}

impl CropWindow {
    /// The window moved by `rows` (down when positive), kept inside an image of
    /// `image_height` rows.
    pub fn shifted_rows(self, rows: isize, image_height: usize) -> Self {
        let last_top = image_height.saturating_sub(self.height) as isize;
        CropWindow {
            top: (self.top as isize + rows).clamp(0, last_top) as usize,
            ..self
        }
    }
}

/// Crops interleaved rows of `channels` values per pixel.
fn crop_interleaved<T: Copy>(data: &[T], width: usize, channels: usize, win: CropWindow) -> Vec<T> {
    let mut out = Vec::with_capacity(win.height * win.width * channels);
    for y in win.top..win.top + win.height {
        let start = (y * width + win.left) * channels;
        out.extend_from_slice(&data[start..start + win.width * channels]);
    }
    out
}

impl CropWindow {
    /// An error unless the window lies inside a `width x height` image.
    fn check_inside(&self, width: usize, height: usize) -> Result<()> {
        let fits = self
            .top
            .checked_add(self.height)
            .is_some_and(|b| b <= height)
            && self
                .left
                .checked_add(self.width)
                .is_some_and(|r| r <= width);
        if fits {
            Ok(())
        } else {
            Err(DataError::Invalid(format!(
                "crop window {} x {} (w x h) at column {}, row {} does not fit in a {} x {} \
                 image",
                self.width, self.height, self.left, self.top, width, height
            )))
        }
    }
}

/// The pixels of `image` inside `win`; an error when the window does not lie inside it.
pub fn crop_rgb(image: &RgbImage, win: CropWindow) -> Result<RgbImage> {
    win.check_inside(image.width, image.height)?;
    Ok(RgbImage {
        width: win.width,
        height: win.height,
        data: crop_interleaved(&image.data, image.width, 3, win),
    })
}

/// The values of `map` inside `win`; an error when the window does not lie inside it.
pub fn crop_disparity(map: &DisparityMap, win: CropWindow) -> Result<DisparityMap> {
    win.check_inside(map.width, map.height)?;
    Ok(DisparityMap {
        width: win.width,
        height: win.height,
        data: crop_interleaved(&map.data, map.width, 1, win),
    })
}

/// Converts 8-bit RGB to planar (`3 x H x W`) float values, ImageNet-normalised:
/// `(v / 255 - mean[c]) / std[c]`.
pub fn normalize_imagenet(image: &RgbImage) -> Vec<f32> {
    let plane = image.width * image.height;
    let mut out = vec![0f32; 3 * plane];
    for (i, px) in image.data.chunks_exact(3).enumerate() {
        for c in 0..3 {
            out[c * plane + i] = (f32::from(px[c]) / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    out
}

/// How much an image is padded: rows added above, columns added on the right.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Padding {
    /// Rows of zeros added above the image.
    pub top: usize,
    /// Columns of zeros added on the right.
    pub right: usize,
}

impl Padding {
    /// The padding that brings `height x width` up to the next multiple of `multiple`
    /// (64 for EDNet), added at the top and on the right.
    pub fn to_multiple(height: usize, width: usize, multiple: usize) -> Self {
        let up = |v: usize| v.div_ceil(multiple) * multiple - v;
        Padding {
            top: up(height),
            right: up(width),
        }
    }
}

/// Pads planar `channels x height x width` data with zeros at the top and on the right.
/// Returns the padded data; its size is `(height + top) x (width + right)`.
pub fn pad_planar(
    data: &[f32],
    channels: usize,
    height: usize,
    width: usize,
    pad: Padding,
) -> Vec<f32> {
    assert_eq!(data.len(), channels * height * width);
    let (ph, pw) = (height + pad.top, width + pad.right);
    let mut out = vec![0f32; channels * ph * pw];
    for c in 0..channels {
        for y in 0..height {
            let src = &data[(c * height + y) * width..][..width];
            let dst = (c * ph + y + pad.top) * pw;
            out[dst..dst + width].copy_from_slice(src);
        }
    }
    out
}

/// Undoes [`pad_planar`]: from padded `channels x padded_height x padded_width` data, keeps
/// the original rows (below the top padding) and columns (left of the right padding).
/// Works for a zero padding too (it then copies everything).
pub fn unpad_planar(
    data: &[f32],
    channels: usize,
    padded_height: usize,
    padded_width: usize,
    pad: Padding,
) -> Vec<f32> {
    assert_eq!(data.len(), channels * padded_height * padded_width);
    let (h, w) = (padded_height - pad.top, padded_width - pad.right);
    let mut out = Vec::with_capacity(channels * h * w);
    for c in 0..channels {
        for y in pad.top..padded_height {
            out.extend_from_slice(&data[(c * padded_height + y) * padded_width..][..w]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn validity_rule() {
        let max = 192.0;
        assert!(!is_valid_disparity(0.0, max));
        assert!(!is_valid_disparity(-1.0, max));
        assert!(!is_valid_disparity(f32::INFINITY, max));
        assert!(!is_valid_disparity(f32::NAN, max));
        assert!(!is_valid_disparity(192.0, max));
        assert!(is_valid_disparity(191.99, max));
        assert!(is_valid_disparity(1.0 / 256.0, max));
    }

    #[test]
    fn random_crop_is_inside_and_deterministic() {
        let mut a = ChaCha8Rng::seed_from_u64(5);
        let mut b = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..200 {
            let w = CropWindow::random(&mut a, 540, 960, 320, 640).unwrap();
            assert_eq!(w, CropWindow::random(&mut b, 540, 960, 320, 640).unwrap());
            assert!(w.top + 320 <= 540 && w.left + 640 <= 960);
        }
        let full = CropWindow::random(&mut a, 4, 4, 4, 4).unwrap();
        assert_eq!((full.top, full.left), (0, 0));
        let err = CropWindow::random(&mut a, 375, 1242, 384, 512)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("384 x 512") && err.contains("375 x 1242"),
            "{err}"
        );
    }

    #[test]
    fn crop_takes_the_same_window_from_image_and_disparity() {
        // Pixel (y, x) holds value 10 y + x in every channel and in the disparity.
        let (h, w) = (5, 7);
        let rgb = RgbImage {
            width: w,
            height: h,
            data: (0..h * w)
                .flat_map(|i| [(10 * (i / w) + i % w) as u8; 3])
                .collect(),
        };
        let disp = DisparityMap {
            width: w,
            height: h,
            data: (0..h * w).map(|i| (10 * (i / w) + i % w) as f32).collect(),
        };
        let win = CropWindow {
            top: 1,
            left: 2,
            height: 3,
            width: 4,
        };
        let c = crop_rgb(&rgb, win).unwrap();
        let d = crop_disparity(&disp, win).unwrap();
        for y in 0..3 {
            for x in 0..4 {
                let expect = 10 * (y + 1) + x + 2;
                assert_eq!(d.get(y, x), expect as f32);
                assert_eq!(c.data[(y * 4 + x) * 3 + 2], expect as u8);
            }
        }
    }

    #[test]
    fn imagenet_normalisation_by_hand() {
        let img = RgbImage {
            width: 2,
            height: 1,
            data: vec![255, 0, 51, 0, 255, 102],
        };
        let n = normalize_imagenet(&img);
        let expect = [
            (1.0 - 0.485) / 0.229,
            (0.0 - 0.485) / 0.229,
            (0.0 - 0.456) / 0.224,
            (1.0 - 0.456) / 0.224,
            (0.2 - 0.406) / 0.225,
            (0.4 - 0.406) / 0.225,
        ];
        for (a, b) in n.iter().zip(expect) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn padding_amounts() {
        assert_eq!(
            Padding::to_multiple(375, 1242, 64),
            Padding { top: 9, right: 38 }
        );
        assert_eq!(
            Padding::to_multiple(384, 1280, 64),
            Padding { top: 0, right: 0 }
        );
        assert_eq!(
            Padding::to_multiple(540, 960, 64),
            Padding { top: 36, right: 0 }
        );
        assert_eq!(
            Padding::to_multiple(1, 65, 64),
            Padding { top: 63, right: 63 }
        );
    }

    #[test]
    fn pad_then_unpad_round_trips_including_zero_padding() {
        for (h, w) in [(3usize, 5usize), (64, 128), (70, 64), (1, 1)] {
            let c = 2;
            let data: Vec<f32> = (0..c * h * w).map(|i| i as f32 + 0.5).collect();
            let pad = Padding::to_multiple(h, w, 64);
            let padded = pad_planar(&data, c, h, w, pad);
            let (ph, pw) = (h + pad.top, w + pad.right);
            assert_eq!((ph % 64, pw % 64), (0, 0));
            // Padding sits at the top and on the right, and is zero.
            for ch in 0..c {
                for y in 0..ph {
                    for x in 0..pw {
                        let v = padded[(ch * ph + y) * pw + x];
                        if y < pad.top || x >= w {
                            assert_eq!(v, 0.0);
                        } else {
                            assert_eq!(v, data[(ch * h + y - pad.top) * w + x]);
                        }
                    }
                }
            }
            assert_eq!(unpad_planar(&padded, c, ph, pw, pad), data);
        }
    }

    #[test]
    fn a_window_outside_the_image_is_an_error_naming_both_sizes() {
        let rgb = RgbImage {
            width: 4,
            height: 3,
            data: vec![0; 36],
        };
        let win = CropWindow {
            top: 1,
            left: 2,
            height: 3,
            width: 2,
        };
        let err = crop_rgb(&rgb, win).unwrap_err().to_string();
        assert!(
            err.contains("2 x 3") && err.contains("4 x 3 image"),
            "{err}"
        );
        let huge = CropWindow {
            top: usize::MAX,
            ..win
        };
        assert!(crop_rgb(&rgb, huge).is_err());
    }
}
