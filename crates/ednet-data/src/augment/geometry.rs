//! Geometric operations on views and disparity maps: flips, the eraser's rectangles and
//! resizing (bilinear for images and dense maps, nearest-position for sparse maps).

use crate::disparity::DisparityMap;
use crate::image_io::RgbImage;

/// Reverses the order of the rows of a `width`-wide map of `channels` values per pixel.
fn flip_rows<T: Copy>(data: &mut [T], width: usize, channels: usize) {
    let row = width * channels;
    if row == 0 {
        return;
    }
    let rows = data.len() / row;
    for y in 0..rows / 2 {
        let (top, bottom) = data.split_at_mut((rows - 1 - y) * row);
        top[y * row..(y + 1) * row].swap_with_slice(&mut bottom[..row]);
    }
}

/// Mirrors each row of a `width`-wide map of `channels` values per pixel.
fn mirror_rows<T: Copy>(data: &mut [T], width: usize, channels: usize) {
    if width == 0 {
        return;
    }
    for row in data.chunks_exact_mut(width * channels) {
        for x in 0..width / 2 {
            let (a, b) = (x * channels, (width - 1 - x) * channels);
            for c in 0..channels {
                row.swap(a + c, b + c);
            }
        }
    }
}

/// The image upside down.
pub fn flip_vertical(image: &mut RgbImage) {
    flip_rows(&mut image.data, image.width, 3);
}

/// The disparity map upside down (disparities are horizontal, so values are unchanged).
pub fn flip_disparity_vertical(map: &mut DisparityMap) {
    flip_rows(&mut map.data, map.width, 1);
}

/// The image mirrored left to right.
pub fn mirror(image: &mut RgbImage) {
    mirror_rows(&mut image.data, image.width, 3);
}

/// The disparity map mirrored left to right.
pub fn mirror_disparity(map: &mut DisparityMap) {
    mirror_rows(&mut map.data, map.width, 1);
}

/// The image moved down by `rows` (up when negative), the edge rows repeated into the
/// uncovered part.
pub fn shift_rows(image: &mut RgbImage, rows: isize) {
    let (w, h) = (image.width, image.height);
    if rows == 0 || h == 0 {
        return;
    }
    let source = image.data.clone();
    for y in 0..h {
        let from = (y as isize - rows).clamp(0, h as isize - 1) as usize;
        image.data[y * w * 3..(y + 1) * w * 3]
            .copy_from_slice(&source[from * w * 3..(from + 1) * w * 3]);
    }
}

/// A rectangle of pixels, clipped to its image when filled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    /// First column.
    pub left: usize,
    /// First row.
    pub top: usize,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
}

/// The mean of each channel over the image, truncated to 8 bits (the eraser's fill colour).
pub fn mean_colour(image: &RgbImage) -> [u8; 3] {
    let pixels = (image.data.len() / 3).max(1) as f64;
    let mut sums = [0u64; 3];
    for p in image.data.chunks_exact(3) {
        for c in 0..3 {
            sums[c] += u64::from(p[c]);
        }
    }
    sums.map(|s| (s as f64 / pixels) as u8)
}

/// Fills the part of `rect` inside the image with `colour`.
pub fn fill(image: &mut RgbImage, rect: Rect, colour: [u8; 3]) {
    let right = rect.left.saturating_add(rect.width).min(image.width);
    let bottom = rect.top.saturating_add(rect.height).min(image.height);
    for y in rect.top.min(bottom)..bottom {
        for x in rect.left.min(right)..right {
            let i = (y * image.width + x) * 3;
            image.data[i..i + 3].copy_from_slice(&colour);
        }
    }
}

/// The output size of a resize by `(scale_x, scale_y)`: each side rounded, at least 1.
pub fn scaled_size(width: usize, height: usize, scale_x: f64, scale_y: f64) -> (usize, usize) {
    let side = |n: usize, s: f64| ((n as f64 * s).round() as usize).max(1);
    (side(width, scale_x), side(height, scale_y))
}

/// Source positions and weights of a bilinear resize along one axis with pixel centres at
/// `i + 0.5` (the convention of OpenCV's `INTER_LINEAR` and PyTorch's `align_corners =
/// False`): for each output index, the two source indices (clamped at the border) and the
/// weight of the second.
fn bilinear_taps(source: usize, target: usize, scale: f64) -> Vec<(usize, usize, f32)> {
    (0..target)
        .map(|i| {
            let x = ((i as f64 + 0.5) / scale - 0.5).max(0.0);
            let x0 = (x.floor() as usize).min(source - 1);
            let x1 = (x0 + 1).min(source - 1);
            (x0, x1, (x - x0 as f64) as f32)
        })
        .collect()
}

/// Bilinear resize of `channels`-valued pixels; `finish` turns each interpolated value
/// into the output type.
fn resize_bilinear<T: Copy, U>(
    data: &[T],
    (width, height, channels): (usize, usize, usize),
    (out_width, out_height): (usize, usize),
    (scale_x, scale_y): (f64, f64),
    value: impl Fn(T) -> f32,
    finish: impl Fn(f32) -> U,
) -> Vec<U> {
    let xs = bilinear_taps(width, out_width, scale_x);
    let ys = bilinear_taps(height, out_height, scale_y);
    let at = |x: usize, y: usize, c: usize| value(data[(y * width + x) * channels + c]);
    let mut out = Vec::with_capacity(out_width * out_height * channels);
    for &(y0, y1, wy) in &ys {
        for &(x0, x1, wx) in &xs {
            for c in 0..channels {
                let top = at(x0, y0, c) + wx * (at(x1, y0, c) - at(x0, y0, c));
                let bottom = at(x0, y1, c) + wx * (at(x1, y1, c) - at(x0, y1, c));
                out.push(finish(top + wy * (bottom - top)));
            }
        }
    }
    out
}

/// The image resized by `(scale_x, scale_y)` to [`scaled_size`], bilinearly, rounded to
/// 8 bits.
pub fn resize_image(image: &RgbImage, scale_x: f64, scale_y: f64) -> RgbImage {
    let (width, height) = scaled_size(image.width, image.height, scale_x, scale_y);
    let data = resize_bilinear(
        &image.data,
        (image.width, image.height, 3),
        (width, height),
        (scale_x, scale_y),
        f32::from,
        |v| v.round().clamp(0.0, 255.0) as u8,
    );
    RgbImage {
        width,
        height,
        data,
    }
}

/// A dense disparity map resized like its image: interpolated bilinearly and multiplied by
/// `scale_x` (disparities are horizontal distances).
pub fn resize_dense_disparity(map: &DisparityMap, scale_x: f64, scale_y: f64) -> DisparityMap {
    let (width, height) = scaled_size(map.width, map.height, scale_x, scale_y);
    let factor = scale_x as f32;
    let data = resize_bilinear(
        &map.data,
        (map.width, map.height, 1),
        (width, height),
        (scale_x, scale_y),
        |d| d,
        |d| d * factor,
    );
    DisparityMap {
        width,
        height,
        data,
    }
}

/// A sparse disparity map (0 = no value) resized without inventing values: each valid
/// pixel moves to the output pixel nearest its scaled centre, its value multiplied by
/// `scale_x`; where several land on one pixel the last in row-major order stays; every
/// other pixel is 0. The count of valid pixels never grows.
pub fn resize_sparse_disparity(map: &DisparityMap, scale_x: f64, scale_y: f64) -> DisparityMap {
    let (width, height) = scaled_size(map.width, map.height, scale_x, scale_y);
    let mut data = vec![0f32; width * height];
    let factor = scale_x as f32;
    let target = |i: usize, scale: f64, size: usize| {
        let t = ((i as f64 + 0.5) * scale - 0.5).round();
        (t >= 0.0 && t < size as f64).then_some(t as usize)
    };
    for y in 0..map.height {
        let Some(ty) = target(y, scale_y, height) else {
            continue;
        };
        for x in 0..map.width {
            let d = map.data[y * map.width + x];
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            if let Some(tx) = target(x, scale_x, width) {
                data[ty * width + tx] = d * factor;
            }
        }
    }
    DisparityMap {
        width,
        height,
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(width: usize, height: usize) -> RgbImage {
        RgbImage {
            width,
            height,
            data: (0..width * height * 3).map(|i| (i % 251) as u8).collect(),
        }
    }

    #[test]
    fn flips_match_index_loops_and_undo_themselves() {
        let image = ramp(5, 3);
        let mut flipped = image.clone();
        flip_vertical(&mut flipped);
        let mut mirrored = image.clone();
        mirror(&mut mirrored);
        for y in 0..3 {
            for x in 0..5 {
                for c in 0..3 {
                    let at = |im: &RgbImage, x: usize, y: usize| im.data[(y * 5 + x) * 3 + c];
                    assert_eq!(at(&flipped, x, y), at(&image, x, 2 - y));
                    assert_eq!(at(&mirrored, x, y), at(&image, 4 - x, y));
                }
            }
        }
        flip_vertical(&mut flipped);
        mirror(&mut mirrored);
        assert_eq!(flipped, image);
        assert_eq!(mirrored, image);
    }

    #[test]
    fn a_row_shift_moves_rows_and_repeats_the_edge() {
        let image = ramp(3, 4);
        let row = |im: &RgbImage, y: usize| im.data[y * 9..(y + 1) * 9].to_vec();
        let mut down = image.clone();
        shift_rows(&mut down, 1);
        assert_eq!(row(&down, 0), row(&image, 0));
        for y in 1..4 {
            assert_eq!(row(&down, y), row(&image, y - 1));
        }
        let mut up = image.clone();
        shift_rows(&mut up, -2);
        assert_eq!([row(&up, 0), row(&up, 1)], [row(&image, 2), row(&image, 3)]);
        assert_eq!([row(&up, 2), row(&up, 3)], [row(&image, 3), row(&image, 3)]);
    }

    #[test]
    fn fill_is_clipped_to_the_image() {
        let mut image = ramp(4, 4);
        let before = image.clone();
        let rect = Rect {
            left: 2,
            top: 3,
            width: 10,
            height: 10,
        };
        fill(&mut image, rect, [1, 2, 3]);
        for y in 0..4 {
            for x in 0..4 {
                let i = (y * 4 + x) * 3;
                let inside = x >= 2 && y >= 3;
                let expected = if inside {
                    &[1, 2, 3][..]
                } else {
                    &before.data[i..i + 3]
                };
                assert_eq!(&image.data[i..i + 3], expected);
            }
        }
    }

    #[test]
    fn bilinear_upscale_by_two_matches_hand_computed_values() {
        // One row 0, 100: output centres at source -0.25, 0.25, 0.75, 1.25 -> 0, 25, 75, 100.
        let map = DisparityMap {
            width: 2,
            height: 1,
            data: vec![0.0, 100.0],
        };
        let out = resize_dense_disparity(&map, 2.0, 1.0);
        assert_eq!((out.width, out.height), (4, 1));
        assert_eq!(out.data, vec![0.0, 50.0, 150.0, 200.0]);
    }

    #[test]
    fn sparse_resize_moves_values_and_never_adds_any() {
        let mut data = vec![0f32; 6 * 4];
        data[5] = 10.0; // (x 5, y 0)
        data[6 + 2] = 20.0; // (x 2, y 1)
        data[3 * 6] = 30.0; // (x 0, y 3)
        let map = DisparityMap {
            width: 6,
            height: 4,
            data,
        };
        let out = resize_sparse_disparity(&map, 1.5, 1.5);
        assert_eq!((out.width, out.height), (9, 6));
        let valid: Vec<(usize, f32)> = out
            .data
            .iter()
            .enumerate()
            .filter(|(_, d)| **d > 0.0)
            .map(|(i, d)| (i, *d))
            .collect();
        // (5.5 * 1.5 - 0.5) = 7.75 -> 8; (0.5 * 1.5 - 0.5) = 0.25 -> 0; 2 -> 3.25 -> 3,
        // 1 -> 1.75 -> 2; 3 -> 4.75 -> 5.
        assert_eq!(valid, vec![(8, 15.0), (2 * 9 + 3, 30.0), (5 * 9, 45.0)]);
    }
}
