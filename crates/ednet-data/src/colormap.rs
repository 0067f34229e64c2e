//! Colour maps for disparity visualisation.

use crate::image_io::RgbImage;

/// Control colours (RGB in [0, 1]) and the relative width of the segment that starts at
/// each, as in the KITTI devkit's disparity colouring: black, blue, magenta, red, ... white.
const KITTI_MAP: [([f32; 3], f32); 8] = [
    ([0.0, 0.0, 0.0], 114.0),
    ([0.0, 0.0, 1.0], 185.0),
    ([1.0, 0.0, 0.0], 114.0),
    ([1.0, 0.0, 1.0], 174.0),
    ([0.0, 1.0, 0.0], 114.0),
    ([0.0, 1.0, 1.0], 185.0),
    ([1.0, 1.0, 0.0], 114.0),
    ([1.0, 1.0, 1.0], 0.0),
];

/// The KITTI-devkit colour of a value in `[0, 1]` (clamped): dark for far (small
/// disparities), bright for near.
pub fn kitti_color(value: f32) -> [u8; 3] {
    let v = if value.is_finite() {
        value.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let total: f32 = KITTI_MAP[..7].iter().map(|(_, w)| w).sum();
    let mut start = 0.0;
    for i in 0..7 {
        let width = KITTI_MAP[i].1 / total;
        if v <= start + width || i == 6 {
            let t = ((v - start) / width).clamp(0.0, 1.0);
            let (a, b) = (KITTI_MAP[i].0, KITTI_MAP[i + 1].0);
            return [0, 1, 2].map(|c| ((a[c] * (1.0 - t) + b[c] * t) * 255.0).round() as u8);
        }
        start += width;
    }
    unreachable!("the last segment always matches")
}

/// A colour image of a disparity map, `max_disp` mapping to white; invalid (non-finite)
/// pixels are black.
pub fn colorize_disparity(data: &[f32], width: usize, height: usize, max_disp: f32) -> RgbImage {
    let mut out = Vec::with_capacity(width * height * 3);
    for &d in data {
        out.extend_from_slice(&if d.is_finite() {
            kitti_color(d / max_disp)
        } else {
            [0, 0, 0]
        });
    }
    RgbImage {
        width,
        height,
        data: out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ends_and_control_points() {
        assert_eq!(kitti_color(0.0), [0, 0, 0]);
        assert_eq!(kitti_color(1.0), [255, 255, 255]);
        assert_eq!(kitti_color(-3.0), [0, 0, 0]);
        assert_eq!(kitti_color(f32::NAN), [0, 0, 0]);
        // The end of the first segment (114 / 1000 of the range) is pure blue.
        assert_eq!(kitti_color(0.114), [0, 0, 255]);
        // Half-way through it: half blue.
        assert_eq!(kitti_color(0.057), [0, 0, 128]);
    }

    #[test]
    fn colour_image_has_the_map_size() {
        let img = colorize_disparity(&[0.0, 192.0, f32::INFINITY, 96.0], 2, 2, 192.0);
        assert_eq!((img.width, img.height, img.data.len()), (2, 2, 12));
        assert_eq!(&img.data[3..6], &[255, 255, 255]);
        assert_eq!(&img.data[6..9], &[0, 0, 0]);
    }
}
