//! Colour operations on 8-bit RGB with Pillow's arithmetic, as torchvision's functional ops
//! apply them to a PIL image (AANet's `RandomColor` goes through them, so the paper's images
//! were rounded this way).
//!
//! Each operation follows Pillow's C code step by step: `f32` where Pillow computes in
//! `float`, `f64` where it computes in `double`, truncation where it casts to an integer.
//! The facts come from Pillow's `Blend.c`, `Convert.c` and `ImageEnhance.py` and
//! torchvision's `functional_pil.py`; `scripts/make_augment_fixtures.py` checks the result
//! against them.

use crate::image_io::RgbImage;

/// Pillow's RGB to L conversion: ITU-R 601-2 luma with 16-bit fixed-point weights, rounded.
pub fn luma(rgb: &[u8]) -> u8 {
    let weighted = u32::from(rgb[0]) * 19595 + u32::from(rgb[1]) * 38470 + u32::from(rgb[2]) * 7471;
    ((weighted + 0x8000) >> 16) as u8
}

/// One value of `Image.blend(a, b, alpha)`: `a + alpha (b - a)` in `f32`, clipped to
/// `[0, 255]` and truncated.
pub fn blend_value(a: u8, b: u8, alpha: f32) -> u8 {
    let v = f32::from(a) + alpha * (f32::from(b) - f32::from(a));
    if v <= 0.0 {
        0
    } else if v >= 255.0 {
        255
    } else {
        v as u8
    }
}

/// `ImageEnhance.Brightness(image).enhance(factor)`: a blend with black.
pub fn brightness(image: &mut RgbImage, factor: f32) {
    for v in &mut image.data {
        *v = blend_value(0, *v, factor);
    }
}

/// `ImageEnhance.Contrast(image).enhance(factor)`: a blend with a grey image at the rounded
/// mean of the image's luma.
pub fn contrast(image: &mut RgbImage, factor: f32) {
    let pixels = image.data.len() / 3;
    if pixels == 0 {
        return;
    }
    // ImageStat's mean: the histogram's sum over the pixel count, in f64 (exact sums).
    let sum: u64 = image.data.chunks_exact(3).map(|p| u64::from(luma(p))).sum();
    let mean = sum as f64 / pixels as f64;
    let grey = (mean + 0.5) as u8;
    for v in &mut image.data {
        *v = blend_value(grey, *v, factor);
    }
}

/// `ImageEnhance.Color(image).enhance(factor)` (torchvision's `adjust_saturation`): a blend
/// of each pixel with its own luma.
pub fn saturation(image: &mut RgbImage, factor: f32) {
    for p in image.data.chunks_exact_mut(3) {
        let grey = luma(p);
        for v in p {
            *v = blend_value(grey, *v, factor);
        }
    }
}

/// torchvision's `adjust_gamma(image, gamma, gain = 1)` on a PIL image: the lookup table
/// `int(255.999 * (v / 255) ^ gamma)` in `f64`.
pub fn gamma(image: &mut RgbImage, gamma: f64) {
    let table: Vec<u8> = (0..256)
        .map(|v| {
            let scaled = (256.0 - 1e-3) * 1.0 * (f64::from(v) / 255.0).powf(gamma);
            scaled.clamp(0.0, 255.0) as u8
        })
        .collect();
    for v in &mut image.data {
        *v = table[usize::from(*v)];
    }
}

/// The 8-bit step torchvision adds to the hue channel for `hue_factor`: `hue_factor * 255`
/// truncated toward zero, modulo 256 (numpy's cast to `uint8`).
pub fn hue_step(hue_factor: f64) -> u8 {
    ((hue_factor * 255.0) as i32).rem_euclid(256) as u8
}

/// torchvision's `adjust_hue(image, hue_factor)` on a PIL image: to Pillow's 8-bit HSV, the
/// hue channel shifted by [`hue_step`] modulo 256, back to RGB.
pub fn hue(image: &mut RgbImage, hue_factor: f64) {
    let step = hue_step(hue_factor);
    for p in image.data.chunks_exact_mut(3) {
        let (h, s, v) = rgb_to_hsv(p[0], p[1], p[2]);
        let (r, g, b) = hsv_to_rgb(h.wrapping_add(step), s, v);
        p.copy_from_slice(&[r, g, b]);
    }
}

/// Pillow's RGB to HSV conversion (`rgb2hsv`), every channel in `0..=255`.
pub fn rgb_to_hsv(r: u8, g: u8, b: u8) -> (u8, u8, u8) {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    if max == min {
        return (0, 0, max);
    }
    let range = f32::from(max - min);
    let s = range / f32::from(max);
    let rc = f32::from(max - r) / range;
    let gc = f32::from(max - g) / range;
    let bc = f32::from(max - b) / range;
    // `float h` assigned from float or double expressions.
    let h: f32 = if r == max {
        bc - gc
    } else if g == max {
        (2.0 + f64::from(rc) - f64::from(bc)) as f32
    } else {
        (4.0 + f64::from(gc) - f64::from(rc)) as f32
    };
    let h = ((f64::from(h) / 6.0 + 1.0) % 1.0) as f32;
    let to_byte = |x: f32| ((f64::from(x) * 255.0) as i32).clamp(0, 255) as u8;
    (to_byte(h), to_byte(s), max)
}

/// Pillow's HSV to RGB conversion (`hsv2rgb`).
pub fn hsv_to_rgb(h: u8, s: u8, v: u8) -> (u8, u8, u8) {
    if s == 0 {
        return (v, v, v);
    }
    let sector = f64::from(h) * 6.0 / 255.0;
    let i = sector.floor() as i32;
    let f = (sector - f64::from(i as f32)) as f32;
    let fs = (f64::from(s) / 255.0) as f32;
    let (fs, f, value) = (f64::from(fs), f64::from(f), f64::from(v));
    let to_byte = |x: f64| (x.round() as i32).clamp(0, 255) as u8;
    let p = to_byte(value * (1.0 - fs));
    let q = to_byte(value * (1.0 - fs * f));
    let t = to_byte(value * (1.0 - fs * (1.0 - f)));
    match i % 6 {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(data: Vec<u8>) -> RgbImage {
        RgbImage {
            width: data.len() / 3,
            height: 1,
            data,
        }
    }

    #[test]
    fn luma_weights_are_pillows_rounded_fixed_point() {
        // (255 * 19595 + 0x8000) >> 16 = 76 (0.299 * 255 = 76.2); pure white stays 255.
        assert_eq!(luma(&[255, 0, 0]), 76);
        assert_eq!(luma(&[0, 255, 0]), 150);
        assert_eq!(luma(&[0, 0, 255]), 29);
        assert_eq!(luma(&[255, 255, 255]), 255);
        // 10 * 19595 + 20 * 38470 + 30 * 7471 = 1_189_480; + 32_768 = 1_222_248; >> 16 = 18.
        assert_eq!(luma(&[10, 20, 30]), 18);
    }

    #[test]
    fn blend_truncates_and_clips() {
        // 100 * 1.5 = 150; 101 * 0.5 = 50.5 -> 50; 200 * 2 clips at 255.
        assert_eq!(blend_value(0, 100, 1.5), 150);
        assert_eq!(blend_value(0, 101, 0.5), 50);
        assert_eq!(blend_value(0, 200, 2.0), 255);
        // 128 + 1.2 * (10 - 128) = -13.6 clips at 0.
        assert_eq!(blend_value(128, 10, 1.2), 0);
    }

    #[test]
    fn contrast_blends_with_the_rounded_mean_luma() {
        // Lumas 0 and 255: mean 127.5 rounds to 128; 128 + 0.5 * (255 - 128) = 191.5 -> 191.
        let mut im = image(vec![0, 0, 0, 255, 255, 255]);
        contrast(&mut im, 0.5);
        assert_eq!(im.data, vec![64, 64, 64, 191, 191, 191]);
    }

    #[test]
    fn gamma_table_is_torchvisions() {
        let mut im = image(vec![0, 128, 255]);
        gamma(&mut im, 2.0);
        // 255.999 * (128 / 255)^2 = 64.50 -> 64.
        assert_eq!(im.data, vec![0, 64, 255]);
    }

    #[test]
    fn hue_step_wraps_like_numpys_uint8_cast() {
        assert_eq!(hue_step(0.1), 25);
        assert_eq!(hue_step(-0.1), 231);
        assert_eq!(hue_step(0.0), 0);
    }

    #[test]
    fn hsv_round_trip_of_primaries_and_greys() {
        assert_eq!(rgb_to_hsv(255, 0, 0), (0, 255, 255));
        assert_eq!(rgb_to_hsv(0, 255, 0), (85, 255, 255));
        assert_eq!(rgb_to_hsv(0, 0, 255), (170, 255, 255));
        assert_eq!(rgb_to_hsv(7, 7, 7), (0, 0, 7));
        for rgb in [(255, 0, 0), (0, 255, 0), (0, 0, 255), (7, 7, 7)] {
            let (h, s, v) = rgb_to_hsv(rgb.0, rgb.1, rgb.2);
            assert_eq!(hsv_to_rgb(h, s, v), rgb);
        }
    }
}
