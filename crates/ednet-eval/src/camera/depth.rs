//! Depth maps and point clouds from a disparity map and a [`Calibration`]: the depth as PFM
//! (the baseline's unit) and as a 16-bit PNG in millimetres, and a binary PLY of coloured
//! points.

use std::path::Path;

use ednet_data::disparity::{DisparityMap, write_disparity};
use ednet_data::fs::write_file_atomically;
use ednet_data::image_io::{RgbImage, write_gray16_png};

use super::calibration::Calibration;

/// A map of depths in a calibration's unit, `+inf` where a pixel has none (the same grid as
/// a disparity map).
pub type DepthMap = DisparityMap;

/// The depth of every pixel of `disparity`, in the calibration's unit; pixels that are not
/// `valid` (`None`: every pixel is) or whose `d + doffs <= 0` are `+inf`.
pub fn depth_map(
    disparity: &DisparityMap,
    calibration: &Calibration,
    valid: Option<&[bool]>,
) -> DepthMap {
    let data = disparity
        .data
        .iter()
        .enumerate()
        .map(|(i, &d)| {
            let usable = valid.is_none_or(|v| v[i]);
            usable
                .then(|| calibration.depth(d))
                .flatten()
                .map_or(f32::INFINITY, |z| z as f32)
        })
        .collect();
    DisparityMap {
        width: disparity.width,
        height: disparity.height,
        data,
    }
}

/// A depth in millimetres as a 16-bit PNG value: `round(z * mm per unit)`, 0 where the depth
/// is invalid or does not fit (0 or above 65535 mm).
pub fn depth_png_value(z: f32, millimetres_per_unit: f64) -> u16 {
    if !z.is_finite() {
        return 0;
    }
    let mm = (f64::from(z) * millimetres_per_unit).round();
    if (1.0..=65535.0).contains(&mm) {
        mm as u16
    } else {
        0
    }
}

/// Writes `PREFIX-depth.pfm` (the depths, `+inf` invalid) and `PREFIX-depth.png` (16-bit
/// millimetres, 0 invalid) of `depth`, atomically.
pub fn write_depth(
    pfm: &Path,
    png: &Path,
    depth: &DisparityMap,
    calibration: &Calibration,
) -> ednet_data::Result<()> {
    write_disparity(pfm, depth)?;
    let mm = calibration.unit.millimetres();
    let values: Vec<u16> = depth.data.iter().map(|&z| depth_png_value(z, mm)).collect();
    write_gray16_png(png, depth.width, depth.height, &values)
}

/// Which pixels become points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointSelection {
    /// Every `step`-th row and column (rows and columns 0, step, 2 step, ...).
    pub step: usize,
    /// Points deeper than this are left out (`None`: none is).
    pub max_depth: Option<f64>,
}

impl Default for PointSelection {
    fn default() -> Self {
        Self {
            step: 1,
            max_depth: None,
        }
    }
}

/// One point of a cloud: its position (the baseline's unit) and the left view's colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// `X, Y, Z`: X right, Y down, Z forward from the left camera.
    pub position: [f32; 3],
    /// The pixel's colour in the left view.
    pub colour: [u8; 3],
}

/// The points of the selected pixels with a finite depth in `depth` (see [`depth_map`]),
/// row by row.
pub fn point_cloud(
    depth: &DisparityMap,
    left: &RgbImage,
    calibration: &Calibration,
    selection: PointSelection,
) -> Vec<Point> {
    let step = selection.step.max(1);
    let mut points = Vec::new();
    for v in (0..depth.height).step_by(step) {
        for u in (0..depth.width).step_by(step) {
            let i = v * depth.width + u;
            let z = depth.data[i];
            if !z.is_finite() || selection.max_depth.is_some_and(|m| f64::from(z) > m) {
                continue;
            }
            let [x, y, z] = calibration.point(u, v, f64::from(z));
            let c = &left.data[i * 3..i * 3 + 3];
            points.push(Point {
                position: [x as f32, y as f32, z as f32],
                colour: [c[0], c[1], c[2]],
            });
        }
    }
    points
}

/// The bytes of a binary little-endian PLY of `points`: vertex properties `float x, y, z,
/// uchar red, green, blue`.
pub fn encode_ply(points: &[Point]) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by ednet-infer\n\
         element vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        points.len()
    );
    let mut bytes = Vec::with_capacity(header.len() + points.len() * 15);
    bytes.extend_from_slice(header.as_bytes());
    for p in points {
        for c in p.position {
            bytes.extend_from_slice(&c.to_le_bytes());
        }
        bytes.extend_from_slice(&p.colour);
    }
    bytes
}

/// Writes [`encode_ply`]'s bytes to `path` atomically.
pub fn write_ply(path: &Path, points: &[Point]) -> ednet_data::Result<()> {
    write_file_atomically(path, &encode_ply(points))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::calibration::LengthUnit;

    fn camera() -> Calibration {
        Calibration {
            focal: 100.0,
            cx: 1.0,
            cy: 0.5,
            baseline: 200.0,
            doffs: 10.0,
            unit: LengthUnit::Millimetre,
            source: crate::camera::calibration::CalibrationSource::Given,
        }
    }

    #[test]
    fn depths_and_points_by_hand() {
        // 3 x 2 pixels; Z = 100 * 200 / (d + 10) mm.
        let disparity = DisparityMap {
            width: 3,
            height: 2,
            data: vec![10.0, 30.0, -10.0, 90.0, f32::NAN, 40.0],
        };
        let depth = depth_map(&disparity, &camera(), None);
        assert_eq!(
            depth.data,
            vec![1000.0, 500.0, f32::INFINITY, 200.0, f32::INFINITY, 400.0]
        );
        let masked = depth_map(
            &disparity,
            &camera(),
            Some(&[true, false, true, true, true, true]),
        );
        assert_eq!(masked.data[1], f32::INFINITY);
        assert_eq!(masked.data[3], 200.0);
        let left = RgbImage {
            width: 3,
            height: 2,
            data: (0..18).collect(),
        };
        let points = point_cloud(&depth, &left, &camera(), PointSelection::default());
        // (u, v) = (0, 0): X = (0 - 1) * 1000 / 100 = -10, Y = (0 - 0.5) * 10 = -5.
        // (1, 0): X = 0, Y = -0.5 * 5 = -2.5. (0, 1): X = -2, Y = 0.5 * 2 = 1.
        // (2, 1): X = 1 * 4 = 4, Y = 2.
        let expected = [
            ([-10.0, -5.0, 1000.0], [0, 1, 2]),
            ([0.0, -2.5, 500.0], [3, 4, 5]),
            ([-2.0, 1.0, 200.0], [9, 10, 11]),
            ([4.0, 2.0, 400.0], [15, 16, 17]),
        ];
        assert_eq!(points.len(), expected.len());
        for (p, (position, colour)) in points.iter().zip(expected) {
            assert_eq!((p.position, p.colour), (position, colour));
        }
        let bounded = PointSelection {
            step: 1,
            max_depth: Some(450.0),
        };
        assert_eq!(point_cloud(&depth, &left, &camera(), bounded).len(), 2);
        let strided = PointSelection {
            step: 2,
            max_depth: None,
        };
        let every_other: Vec<_> = point_cloud(&depth, &left, &camera(), strided)
            .iter()
            .map(|p| p.colour)
            .collect();
        // Pixels (0, 0) and (2, 0); row 1 is skipped.
        assert_eq!(every_other, vec![[0, 1, 2]]);
    }

    #[test]
    fn the_depth_png_holds_millimetres_with_0_for_what_does_not_fit() {
        assert_eq!(depth_png_value(1.2345, 1000.0), 1235);
        assert_eq!(depth_png_value(65.535, 1000.0), 65535);
        assert_eq!(depth_png_value(65.6, 1000.0), 0);
        assert_eq!(depth_png_value(f32::INFINITY, 1.0), 0);
        assert_eq!(depth_png_value(0.2, 1.0), 0);
        assert_eq!(depth_png_value(812.6, 1.0), 813);
    }

    #[test]
    fn the_ply_header_counts_the_vertices_and_each_takes_15_bytes() {
        let points = [Point {
            position: [1.0, -2.0, 3.5],
            colour: [7, 8, 9],
        }; 2];
        let bytes = encode_ply(&points);
        let end = b"end_header\n";
        let at = bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len();
        let header = std::str::from_utf8(&bytes[..at]).unwrap();
        assert!(header.contains("element vertex 2\n"), "{header}");
        assert!(header.starts_with("ply\nformat binary_little_endian 1.0\n"));
        assert_eq!(bytes.len() - at, 30);
        assert_eq!(&bytes[at..at + 4], &1.0f32.to_le_bytes());
        assert_eq!(&bytes[at + 4..at + 8], &(-2.0f32).to_le_bytes());
        assert_eq!(&bytes[at + 12..at + 15], &[7, 8, 9]);
    }
}
