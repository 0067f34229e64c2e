//! Synthetic stereo scenes with exact ground truth.
//!
//! A scene is a stack of textured planar layers: a slanted background that covers the
//! whole frame and a few objects (rectangles and ellipses) in front of it, each with its own
//! disparity plane `d(x, y) = d0 + gx (x - cx) + gy (y - cy)` inside a disparity band that
//! is above the bands of every layer behind it, so that nearer layers always have larger
//! disparities. The texture of a layer is a continuous function of left-image coordinates.
//!
//! The left view shows, at each pixel, the nearest layer whose shape covers it. The right
//! view is rendered from the same layers: at right pixel `xr`, a layer is seen at the left
//! coordinate `x` solving `x - d(x, y) = xr`, and shows the texture it has there. Hence
//! `right(y, x - d(y, x)) = left(y, x)` exactly wherever the left pixel is visible in the
//! right view, which is what a stereo network learns to invert. Pixels that are hidden in
//! the right view by a nearer layer, or that leave its frame, are reported as occluded.

use rand::Rng;

use crate::disparity::DisparityMap;
use crate::image_io::RgbImage;
use crate::seed::{rng_for, splitmix64};

/// One rendered stereo pair and its exact left ground truth.
#[derive(Debug, Clone)]
pub struct SyntheticPair {
    /// Left view.
    pub left: RgbImage,
    /// Right view.
    pub right: RgbImage,
    /// Left disparity of every pixel (dense, exact).
    pub disparity: DisparityMap,
    /// `true` where the left pixel is not visible in the right view.
    pub occluded: Vec<bool>,
    /// Layer index of each left pixel (0 = background, larger = nearer object).
    pub layer: Vec<u8>,
}

#[derive(Debug, Clone, Copy)]
enum Shape {
    Everywhere,
    Rect { x0: f32, y0: f32, x1: f32, y1: f32 },
    Ellipse { cx: f32, cy: f32, rx: f32, ry: f32 },
}

impl Shape {
    fn contains(&self, x: f32, y: f32) -> bool {
        match *self {
            Shape::Everywhere => true,
            Shape::Rect { x0, y0, x1, y1 } => x >= x0 && x < x1 && y >= y0 && y < y1,
            Shape::Ellipse { cx, cy, rx, ry } => {
                let (u, v) = ((x - cx) / rx, (y - cy) / ry);
                u * u + v * v <= 1.0
            }
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Layer {
    shape: Shape,
    /// Disparity plane: d = d0 + gx * (x - cx) + gy * (y - cy).
    d0: f32,
    gx: f32,
    gy: f32,
    cx: f32,
    cy: f32,
    texture_seed: u64,
    base: [f32; 3],
    contrast: f32,
}

impl Layer {
    fn disparity(&self, x: f32, y: f32) -> f32 {
        self.d0 + self.gx * (x - self.cx) + self.gy * (y - self.cy)
    }

    /// The left-image column at which this layer is seen from right column `xr` on row `y`.
    fn left_column_for(&self, xr: f32, y: f32) -> f32 {
        // x - (d0 + gx (x - cx) + gy (y - cy)) = xr  =>  x (1 - gx) = xr + d0 - gx cx + gy (y - cy)
        (xr + self.d0 - self.gx * self.cx + self.gy * (y - self.cy)) / (1.0 - self.gx)
    }

    fn color(&self, x: f32, y: f32) -> [f32; 3] {
        let mut out = [0f32; 3];
        for (c, value) in out.iter_mut().enumerate() {
            let mut noise = 0.0;
            let mut weight_sum = 0.0;
            for (octave, cell) in [3.0f32, 7.0, 17.0, 41.0].into_iter().enumerate() {
                let w = 1.0 / (1.0 + octave as f32 * 0.5);
                let s = self.texture_seed ^ ((c as u64) << 40) ^ ((octave as u64) << 48);
                noise += w * value_noise(s, x / cell, y / cell);
                weight_sum += w;
            }
            let v = self.base[c] + self.contrast * (noise / weight_sum - 0.5);
            *value = v.clamp(0.0, 1.0);
        }
        out
    }
}

/// Hash of an integer lattice point to `[0, 1)`.
fn lattice(seed: u64, ix: i64, iy: i64) -> f32 {
    let h = splitmix64(seed ^ splitmix64(ix as u64 ^ splitmix64(iy as u64)));
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Bilinear value noise: continuous in both coordinates.
fn value_noise(seed: u64, u: f32, v: f32) -> f32 {
    let (fu, fv) = (u.floor(), v.floor());
    let (tu, tv) = (u - fu, v - fv);
    let (iu, iv) = (fu as i64, fv as i64);
    let a = lattice(seed, iu, iv);
    let b = lattice(seed, iu + 1, iv);
    let c = lattice(seed, iu, iv + 1);
    let d = lattice(seed, iu + 1, iv + 1);
    let top = a + (b - a) * tu;
    let bottom = c + (d - c) * tu;
    top + (bottom - top) * tv
}

/// The disparity range of scenes of a given width: up to ~18 % of the width, so that a
/// 960-pixel-wide scene stays below the usual `max_disp` of 192.
fn disparity_range(width: usize) -> (f32, f32) {
    let w = width as f32;
    (1.0 + 0.01 * w, (0.18 * w).max(4.0))
}

fn random_scene(seed: u64, width: usize, height: usize) -> Vec<Layer> {
    let mut rng = rng_for(&[seed, 0x5C3E]);
    let (w, h) = (width as f32, height as f32);
    let objects = rng.random_range(3..=6usize);
    let (lo, hi) = disparity_range(width);
    let band = (hi - lo) / (objects + 1) as f32;
    let mut layers = Vec::with_capacity(objects + 1);
    for k in 0..=objects {
        let band_lo = lo + band * k as f32;
        let center = band_lo + band * rng.random_range(0.35..0.65f32);
        let room = (band * 0.3)
            .min(center - band_lo)
            .min(band_lo + band - center);
        // Slopes small enough that the plane stays inside its band over the whole frame.
        let gx = rng.random_range(-1.0..1.0f32) * room / w;
        let gy = rng.random_range(-1.0..1.0f32) * room / h;
        let shape = if k == 0 {
            Shape::Everywhere
        } else {
            let cx = rng.random_range(0.1..0.9f32) * w;
            let cy = rng.random_range(0.1..0.9f32) * h;
            let rx = rng.random_range(0.08..0.3f32) * w;
            let ry = rng.random_range(0.08..0.35f32) * h;
            if rng.random_bool(0.5) {
                Shape::Rect {
                    x0: cx - rx,
                    y0: cy - ry,
                    x1: cx + rx,
                    y1: cy + ry,
                }
            } else {
                Shape::Ellipse { cx, cy, rx, ry }
            }
        };
        layers.push(Layer {
            shape,
            d0: center,
            gx,
            gy,
            cx: w / 2.0,
            cy: h / 2.0,
            texture_seed: rng.random(),
            base: [
                rng.random_range(0.2..0.8),
                rng.random_range(0.2..0.8),
                rng.random_range(0.2..0.8),
            ],
            contrast: rng.random_range(0.6..1.2),
        });
    }
    layers
}

/// The nearest layer covering left point (x, y).
fn top_layer_left(layers: &[Layer], x: f32, y: f32) -> usize {
    (0..layers.len())
        .rev()
        .find(|&k| layers[k].shape.contains(x, y))
        .unwrap_or(0)
}

/// The nearest layer seen at right point (xr, y), and the left column it is seen at.
fn top_layer_right(layers: &[Layer], xr: f32, y: f32) -> (usize, f32) {
    for k in (1..layers.len()).rev() {
        let x = layers[k].left_column_for(xr, y);
        if layers[k].shape.contains(x, y) {
            return (k, x);
        }
    }
    (0, layers[0].left_column_for(xr, y))
}

fn to_u8(v: f32) -> u8 {
    (v * 255.0).round().clamp(0.0, 255.0) as u8
}

/// Renders the stereo pair of scene `seed` at `width x height`.
pub fn render_pair(seed: u64, width: usize, height: usize) -> SyntheticPair {
    let layers = random_scene(seed, width, height);
    let n = width * height;
    let mut left = vec![0u8; n * 3];
    let mut right = vec![0u8; n * 3];
    let mut disparity = vec![0f32; n];
    let mut occluded = vec![false; n];
    let mut layer_map = vec![0u8; n];
    for yi in 0..height {
        let y = yi as f32;
        for xi in 0..width {
            let x = xi as f32;
            let i = yi * width + xi;
            let k = top_layer_left(&layers, x, y);
            let d = layers[k].disparity(x, y);
            let color = layers[k].color(x, y);
            left[i * 3..i * 3 + 3].copy_from_slice(&color.map(to_u8));
            disparity[i] = d;
            layer_map[i] = k as u8;
            let xr = x - d;
            occluded[i] = xr < 0.0 || top_layer_right(&layers, xr, y).0 != k;

            let (kr, xl) = top_layer_right(&layers, x, y);
            let color_r = layers[kr].color(xl, y);
            right[i * 3..i * 3 + 3].copy_from_slice(&color_r.map(to_u8));
        }
    }
    SyntheticPair {
        left: RgbImage {
            width,
            height,
            data: left,
        },
        right: RgbImage {
            width,
            height,
            data: right,
        },
        disparity: DisparityMap {
            width,
            height,
            data: disparity,
        },
        occluded,
        layer: layer_map,
    }
}

/// A mildly blurred copy of an image (a 3x3 kernel mixing 40 % of the neighbourhood into
/// each pixel), standing in for the motion blur and defocus of Scene Flow's final pass.
pub fn final_pass(image: &RgbImage) -> RgbImage {
    let (w, h) = (image.width, image.height);
    let mut out = image.data.clone();
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                let mut sum = 0u32;
                let mut count = 0u32;
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (yy, xx) = (y as i64 + dy, x as i64 + dx);
                        if yy >= 0 && xx >= 0 && (yy as usize) < h && (xx as usize) < w {
                            sum += u32::from(image.data[((yy as usize) * w + xx as usize) * 3 + c]);
                            count += 1;
                        }
                    }
                }
                let own = f32::from(image.data[(y * w + x) * 3 + c]);
                let mean = sum as f32 / count as f32;
                out[(y * w + x) * 3 + c] = (0.6 * own + 0.4 * mean).round() as u8;
            }
        }
    }
    RgbImage {
        width: w,
        height: h,
        data: out,
    }
}

/// KITTI-style sparse ground truth from a synthetic pair: no ground truth in the top quarter
/// (no lidar returns above the horizon) and about 35 % of the remaining pixels dropped at
/// random; `noc` additionally drops occluded pixels. Invalid pixels are 0.
pub fn sparse_ground_truth(
    pair: &SyntheticPair,
    seed: u64,
    non_occluded_only: bool,
) -> DisparityMap {
    let mut rng = rng_for(&[seed, 0xD15F]);
    let (w, h) = (pair.disparity.width, pair.disparity.height);
    let mut data = pair.disparity.data.clone();
    for (i, value) in data.iter_mut().enumerate() {
        let keep_lidar = rng.random_bool(0.65);
        let y = i / w;
        if y < h / 4 || !keep_lidar || (non_occluded_only && pair.occluded[i]) {
            *value = 0.0;
        }
    }
    DisparityMap {
        width: w,
        height: h,
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rendering_is_deterministic_and_seed_dependent() {
        let a = render_pair(11, 96, 64);
        let b = render_pair(11, 96, 64);
        let c = render_pair(12, 96, 64);
        assert_eq!(a.left, b.left);
        assert_eq!(a.right, b.right);
        assert_eq!(a.disparity, b.disparity);
        assert_ne!(a.left, c.left);
    }

    #[test]
    fn right_view_is_the_left_view_shifted_by_the_disparity() {
        for seed in 0..5 {
            let layers = random_scene(seed, 160, 96);
            let pair = render_pair(seed, 160, 96);
            let mut checked = 0;
            for y in 0..96 {
                for x in 0..160 {
                    let i = y * 160 + x;
                    if pair.occluded[i] {
                        continue;
                    }
                    let (xf, yf) = (x as f32, y as f32);
                    let d = pair.disparity.data[i];
                    // The right view's continuous content at x - d is the left pixel's colour.
                    let (k, xl) = top_layer_right(&layers, xf - d, yf);
                    assert_eq!(k, pair.layer[i] as usize);
                    assert!(
                        (xl - xf).abs() < 1e-3,
                        "seed {seed} ({y},{x}): {xl} vs {xf}"
                    );
                    let c = layers[k].color(xl, yf).map(to_u8);
                    let l = &pair.left.data[i * 3..i * 3 + 3];
                    for ch in 0..3 {
                        assert!((c[ch] as i32 - l[ch] as i32).abs() <= 1);
                    }
                    checked += 1;
                }
            }
            assert!(checked > 160 * 96 / 2, "too few visible pixels: {checked}");
        }
    }

    #[test]
    fn disparities_are_positive_below_the_range_and_nearer_layers_are_larger() {
        let pair = render_pair(7, 960, 540);
        let (lo, hi) = disparity_range(960);
        assert!(hi < 192.0);
        let mut by_layer = std::collections::BTreeMap::<u8, (f32, f32)>::new();
        for (i, &d) in pair.disparity.data.iter().enumerate() {
            assert!(d >= lo && d <= hi, "{d}");
            let e = by_layer
                .entry(pair.layer[i])
                .or_insert((f32::MAX, f32::MIN));
            e.0 = e.0.min(d);
            e.1 = e.1.max(d);
        }
        let ranges: Vec<(f32, f32)> = by_layer.values().copied().collect();
        for pair in ranges.windows(2) {
            assert!(pair[0].1 < pair[1].0, "bands overlap: {ranges:?}");
        }
        // Objects occlude: some pixels are hidden in the right view, and the leftmost
        // columns always leave the right frame.
        assert!(pair.occluded.iter().any(|&o| o));
        assert!(pair.occluded[540 / 2 * 960]);
    }

    #[test]
    fn sparse_ground_truth_marks_holes_with_zero() {
        let pair = render_pair(5, 128, 64);
        let occ = sparse_ground_truth(&pair, 5, false);
        let noc = sparse_ground_truth(&pair, 5, true);
        assert!(occ.data[..128 * 16].iter().all(|&v| v == 0.0));
        let valid_occ = occ.data.iter().filter(|&&v| v > 0.0).count();
        let valid_noc = noc.data.iter().filter(|&&v| v > 0.0).count();
        assert!(valid_noc < valid_occ && valid_noc > 0);
        for i in 0..occ.data.len() {
            if noc.data[i] > 0.0 {
                assert_eq!(noc.data[i], occ.data[i]);
                assert!(!pair.occluded[i]);
            }
        }
    }
}
