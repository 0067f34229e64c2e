//! A picture of what training sees: several augmentation draws of some samples, one row
//! per draw (left view, right view, disparity in KITTI colours).

use crate::colormap::colorize_disparity;
use crate::error::{DataError, Result};
use crate::image_io::RgbImage;
use crate::loader::augmented_views;
use crate::sample::StereoSample;

use super::Augmentation;

/// Pixels of background between the tiles.
const GAP: usize = 4;

/// `rows` draws of `augment` (draw `k` on sample `k % samples.len()`, seeded by `(seed,
/// k)`), each cropped to `crop` as training does; disparities coloured up to `max_disp`
/// (pixels without ground truth black).
pub fn draw_grid(
    samples: &[StereoSample],
    augment: &Augmentation,
    crop: Option<(usize, usize)>,
    seed: u64,
    rows: usize,
    max_disp: f32,
) -> Result<RgbImage> {
    if samples.is_empty() || rows == 0 {
        return Err(DataError::Invalid(
            "a grid needs at least one sample and one row".into(),
        ));
    }
    let tiles = (0..rows)
        .map(|k| {
            let sample = &samples[k % samples.len()];
            let views = augmented_views(sample, crop, augment, &[seed, 0x6_71D, k as u64])?;
            let (w, h) = (views.left.width, views.left.height);
            let disparity = match &views.disparity {
                Some(d) => {
                    let shown: Vec<f32> = d
                        .data
                        .iter()
                        .map(|&v| if v > 0.0 { v } else { f32::NAN })
                        .collect();
                    colorize_disparity(&shown, w, h, max_disp)
                }
                None => RgbImage {
                    width: w,
                    height: h,
                    data: vec![0; w * h * 3],
                },
            };
            Ok([views.left, views.right, disparity])
        })
        .collect::<Result<Vec<_>>>()?;
    let tile_w = tiles.iter().flatten().map(|t| t.width).max().unwrap_or(0);
    let tile_h = tiles.iter().flatten().map(|t| t.height).max().unwrap_or(0);
    let width = 3 * tile_w + 2 * GAP;
    let height = rows * tile_h + (rows - 1) * GAP;
    let mut out = RgbImage {
        width,
        height,
        data: vec![255; width * height * 3],
    };
    for (row, images) in tiles.iter().enumerate() {
        for (col, tile) in images.iter().enumerate() {
            let (x0, y0) = (col * (tile_w + GAP), row * (tile_h + GAP));
            for y in 0..tile.height {
                let src = &tile.data[y * tile.width * 3..(y + 1) * tile.width * 3];
                let start = ((y0 + y) * width + x0) * 3;
                out.data[start..start + src.len()].copy_from_slice(src);
            }
        }
    }
    Ok(out)
}
