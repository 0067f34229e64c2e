//! Disparity maps and their two file formats: PFM (float, Scene Flow) and KITTI 16-bit PNG.
//!
//! A [`DisparityMap`] keeps the values exactly as the file states them: KITTI's invalid
//! pixels decode to `0.0` and Middlebury's to `+inf`, and the validity rule of the metrics
//! and the loss ([`crate::transforms::is_valid_disparity`]) rejects both.

use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, ImageBuffer, ImageFormat, Luma};

use crate::error::{DataError, Result};
use crate::fs::{read_file, write_file_atomically};
use crate::pfm::{self, PfmImage};

/// A single-channel disparity map in pixels, rows top-to-bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct DisparityMap {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `height * width` values, row-major.
    pub data: Vec<f32>,
}

impl DisparityMap {
    /// A map of the given size filled with `value`.
    pub fn filled(width: usize, height: usize, value: f32) -> Self {
        DisparityMap {
            width,
            height,
            data: vec![value; width * height],
        }
    }

    /// The value at row `y`, column `x`.
    pub fn get(&self, y: usize, x: usize) -> f32 {
        self.data[y * self.width + x]
    }
}

/// The file format of a disparity map, decided by the file's extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DisparityFormat {
    /// `.pfm`: float32, dense (Scene Flow) or with `+inf` holes (Middlebury, ETH3D).
    Pfm,
    /// `.png`: KITTI 16-bit grey, `value / 256`, 0 = invalid.
    KittiPng,
}

impl DisparityFormat {
    /// The format of `path` from its extension (case-insensitive).
    pub fn from_path(path: &Path) -> Result<Self> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("pfm") => Ok(DisparityFormat::Pfm),
            Some("png") => Ok(DisparityFormat::KittiPng),
            _ => Err(DataError::format(
                path,
                "unknown disparity format: expected a .pfm or a KITTI 16-bit .png file",
            )),
        }
    }
}

/// Reads a disparity map in the format its extension names.
pub fn read_disparity(path: impl AsRef<Path>) -> Result<DisparityMap> {
    let path = path.as_ref();
    match DisparityFormat::from_path(path)? {
        DisparityFormat::Pfm => pfm_to_disparity(path, pfm::read_pfm(path)?),
        DisparityFormat::KittiPng => read_kitti_disparity(path),
    }
}

/// Writes a disparity map in the format its extension names (PFM little-endian, or KITTI PNG).
pub fn write_disparity(path: impl AsRef<Path>, map: &DisparityMap) -> Result<()> {
    let path = path.as_ref();
    match DisparityFormat::from_path(path)? {
        DisparityFormat::Pfm => pfm::write_pfm(
            path,
            &PfmImage {
                width: map.width,
                height: map.height,
                channels: 1,
                data: map.data.clone(),
            },
        ),
        DisparityFormat::KittiPng => write_kitti_disparity(path, map),
    }
}

fn pfm_to_disparity(path: &Path, image: PfmImage) -> Result<DisparityMap> {
    if image.channels != 1 {
        return Err(DataError::format(
            path,
            "a disparity PFM must have one channel (`Pf`), this one has three (`PF`)",
        ));
    }
    Ok(DisparityMap {
        width: image.width,
        height: image.height,
        data: image.data,
    })
}

/// Reads a KITTI 16-bit PNG disparity map (`value / 256`, 0 = invalid).
pub fn read_kitti_disparity(path: impl AsRef<Path>) -> Result<DisparityMap> {
    let path = path.as_ref();
    let bytes = read_file(path)?;
    decode_kitti_disparity(&bytes).map_err(|reason| DataError::format(path, reason))
}

/// Decodes KITTI 16-bit PNG bytes. The error is a reason in words.
pub fn decode_kitti_disparity(bytes: &[u8]) -> Result<DisparityMap, String> {
    let image = image::load_from_memory_with_format(bytes, ImageFormat::Png)
        .map_err(|e| format!("not a readable PNG: {e}"))?;
    let (width, height) = (image.width() as usize, image.height() as usize);
    let DynamicImage::ImageLuma16(gray) = image else {
        return Err(format!(
            "expected a 16-bit greyscale KITTI disparity PNG, found {:?}",
            image.color()
        ));
    };
    let data = gray
        .into_raw()
        .into_iter()
        .map(|v| if v == 0 { 0.0 } else { f32::from(v) / 256.0 })
        .collect();
    Ok(DisparityMap {
        width,
        height,
        data,
    })
}

/// The devkit's 16-bit encoding of one disparity value: invalid (non-finite, zero or
/// negative, so that a decoded KITTI map, whose holes are 0, is written back unchanged)
/// becomes 0, a valid value `min(max(trunc(d * 256), 1), 65535)`, so that a positive value
/// below 1/256 stays valid. Writers of predictions, where 0 is a valid answer, lift it to
/// 1/256 first (see `ednet-eval`).
pub fn kitti_encode_value(d: f32) -> u16 {
    if !d.is_finite() || d <= 0.0 {
        return 0;
    }
    let scaled = (f64::from(d) * 256.0).trunc();
    scaled.clamp(1.0, 65535.0) as u16
}

/// Encodes a disparity map as KITTI 16-bit PNG bytes.
pub fn encode_kitti_disparity(map: &DisparityMap) -> Result<Vec<u8>, String> {
    let values: Vec<u16> = map.data.iter().map(|&d| kitti_encode_value(d)).collect();
    let buffer: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(map.width as u32, map.height as u32, values)
            .ok_or_else(|| "disparity map size does not match its data".to_string())?;
    let mut bytes = Vec::new();
    buffer
        .write_to(&mut Cursor::new(&mut bytes), ImageFormat::Png)
        .map_err(|e| format!("PNG encoding failed: {e}"))?;
    Ok(bytes)
}

/// Writes a KITTI 16-bit PNG disparity map atomically.
pub fn write_kitti_disparity(path: impl AsRef<Path>, map: &DisparityMap) -> Result<()> {
    let path = path.as_ref();
    let bytes = encode_kitti_disparity(map).map_err(|r| DataError::format(path, r))?;
    write_file_atomically(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png16(width: u32, height: u32, values: Vec<u16>) -> Vec<u8> {
        let buffer: ImageBuffer<Luma<u16>, Vec<u16>> =
            ImageBuffer::from_raw(width, height, values).unwrap();
        let mut bytes = Vec::new();
        buffer
            .write_to(&mut Cursor::new(&mut bytes), ImageFormat::Png)
            .unwrap();
        bytes
    }

    #[test]
    fn kitti_values_decode_as_value_over_256_and_zero_is_invalid() {
        let bytes = png16(4, 1, vec![0, 1, 256, 65535]);
        let map = decode_kitti_disparity(&bytes).unwrap();
        assert_eq!(map.data, vec![0.0, 1.0 / 256.0, 1.0, 65535.0 / 256.0]);
    }

    #[test]
    fn kitti_encoding_follows_the_devkit() {
        assert_eq!(kitti_encode_value(f32::NAN), 0);
        assert_eq!(kitti_encode_value(f32::INFINITY), 0);
        assert_eq!(kitti_encode_value(-0.5), 0);
        // Zero is KITTI's hole marker; a tiny positive disparity is written as 1 so that
        // it stays valid.
        assert_eq!(kitti_encode_value(0.0), 0);
        assert_eq!(kitti_encode_value(0.001), 1);
        // The 1/256 boundary: truncation, not rounding.
        assert_eq!(kitti_encode_value(1.0 / 256.0), 1);
        assert_eq!(kitti_encode_value(2.0 / 256.0 - 1e-6), 1);
        assert_eq!(kitti_encode_value(2.0 / 256.0), 2);
        assert_eq!(kitti_encode_value(10.999), 2815);
        // The clamp at 65535.
        assert_eq!(kitti_encode_value(255.996), 65534);
        assert_eq!(kitti_encode_value(65535.0 / 256.0), 65535);
        assert_eq!(kitti_encode_value(300.0), 65535);
    }

    #[test]
    fn kitti_round_trip_is_exact_on_the_1_256_grid() {
        let map = DisparityMap {
            width: 3,
            height: 2,
            data: vec![0.0, 12.5, 100.25, 3.0 / 256.0, 255.0, 42.0],
        };
        let decoded = decode_kitti_disparity(&encode_kitti_disparity(&map).unwrap()).unwrap();
        // Holes (0) stay holes, every other value is exact.
        assert_eq!(decoded.data, map.data);
    }

    #[test]
    fn an_8_bit_png_is_refused_with_a_clear_reason() {
        let buffer: ImageBuffer<Luma<u8>, Vec<u8>> =
            ImageBuffer::from_raw(2, 1, vec![1, 2]).unwrap();
        let mut bytes = Vec::new();
        buffer
            .write_to(&mut Cursor::new(&mut bytes), ImageFormat::Png)
            .unwrap();
        let err = decode_kitti_disparity(&bytes).unwrap_err();
        assert!(
            err.contains("16-bit greyscale") && err.contains("L8"),
            "{err}"
        );
    }

    #[test]
    fn truncated_png_is_an_error() {
        let bytes = png16(8, 8, vec![500; 64]);
        // Cuts inside the signature, the header and the pixel data (a file that only lacks
        // its closing IEND chunk still holds every pixel, and decodes).
        for cut in [0, 8, 20, bytes.len() / 2] {
            assert!(
                decode_kitti_disparity(&bytes[..cut]).is_err(),
                "cut at {cut}"
            );
        }
        let mut flipped = bytes.clone();
        let mid = bytes.len() / 2;
        flipped[mid] ^= 0xFF;
        assert!(
            decode_kitti_disparity(&flipped).is_err(),
            "a corrupt byte went unnoticed"
        );
    }

    #[test]
    fn format_follows_the_extension() {
        assert_eq!(
            DisparityFormat::from_path(Path::new("a/b/0006.PFM")).unwrap(),
            DisparityFormat::Pfm
        );
        assert_eq!(
            DisparityFormat::from_path(Path::new("000001_10.png")).unwrap(),
            DisparityFormat::KittiPng
        );
        let err = DisparityFormat::from_path(Path::new("x.exr"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("x.exr"), "{err}");
    }

    #[test]
    fn write_then_read_both_formats() {
        let dir = tempfile::tempdir().unwrap();
        let map = DisparityMap {
            width: 2,
            height: 2,
            data: vec![1.5, 2.0, 0.0, 7.25],
        };
        let pfm_path = dir.path().join("d.pfm");
        write_disparity(&pfm_path, &map).unwrap();
        assert_eq!(read_disparity(&pfm_path).unwrap(), map);
        let png_path = dir.path().join("sub/d.png");
        write_disparity(&png_path, &map).unwrap();
        let back = read_disparity(&png_path).unwrap();
        assert_eq!(back, map);
    }
}
