//! Reading and writing the RGB images of a stereo pair.

use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, ImageFormat};

use crate::error::{DataError, Result};
use crate::fs::{read_file, write_file_atomically};

/// An 8-bit RGB image, rows top-to-bottom, channels interleaved (`R G B R G B ...`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `height * width * 3` bytes.
    pub data: Vec<u8>,
}

/// Reads a PNG or JPEG image as 8-bit RGB.
///
/// Greyscale images are expanded to three equal channels, an alpha channel is dropped, and
/// 16-bit images are converted to 8 bits per channel (`round(v / 257)`), so that every
/// input reaches the network with the same `[0, 255]` range.
pub fn read_rgb(path: impl AsRef<Path>) -> Result<RgbImage> {
    let path = path.as_ref();
    let bytes = read_file(path)?;
    decode_rgb(&bytes).map_err(|reason| DataError::format(path, reason))
}

/// Decodes PNG or JPEG bytes to 8-bit RGB (see [`read_rgb`]).
pub fn decode_rgb(bytes: &[u8]) -> Result<RgbImage, String> {
    let format = image::guess_format(bytes)
        .map_err(|_| "not a PNG or JPEG image (unrecognised signature)".to_string())?;
    if !matches!(format, ImageFormat::Png | ImageFormat::Jpeg) {
        return Err(format!(
            "unsupported image format {format:?}: use PNG or JPEG"
        ));
    }
    let image = image::load_from_memory_with_format(bytes, format)
        .map_err(|e| format!("cannot decode {format:?} image: {e}"))?;
    let rgb = match image {
        DynamicImage::ImageRgb8(rgb) => rgb,
        other => other.to_rgb8(),
    };
    Ok(RgbImage {
        width: rgb.width() as usize,
        height: rgb.height() as usize,
        data: rgb.into_raw(),
    })
}

/// Reads an 8-bit single-channel PNG (e.g. KITTI 2015's `obj_map`) as `(width, height,
/// values)`, row-major. Other PNG kinds are refused, naming the file.
pub fn read_gray8_png(path: impl AsRef<Path>) -> Result<(usize, usize, Vec<u8>)> {
    let path = path.as_ref();
    let bytes = read_file(path)?;
    let image = image::load_from_memory_with_format(&bytes, ImageFormat::Png)
        .map_err(|e| DataError::format(path, format!("cannot decode PNG: {e}")))?;
    match image {
        DynamicImage::ImageLuma8(gray) => Ok((
            gray.width() as usize,
            gray.height() as usize,
            gray.into_raw(),
        )),
        other => Err(DataError::format(
            path,
            format!("expected an 8-bit greyscale PNG, found {:?}", other.color()),
        )),
    }
}

/// Writes an 8-bit RGB image as PNG, atomically.
pub fn write_rgb_png(path: impl AsRef<Path>, image: &RgbImage) -> Result<()> {
    let path = path.as_ref();
    let buffer =
        image::RgbImage::from_raw(image.width as u32, image.height as u32, image.data.clone())
            .ok_or_else(|| DataError::format(path, "image size does not match its data"))?;
    let mut bytes = Vec::new();
    buffer
        .write_to(&mut Cursor::new(&mut bytes), ImageFormat::Png)
        .map_err(|e| DataError::format(path, format!("PNG encoding failed: {e}")))?;
    write_file_atomically(path, &bytes)
}

/// Writes a `width x height` single-channel PNG of 8 or 16 bits (`P` = `u8` or `u16`),
/// row-major values, atomically.
fn write_gray_png<P>(path: &Path, width: usize, height: usize, values: &[P]) -> Result<()>
where
    P: image::Primitive + 'static,
    image::Luma<P>: image::PixelWithColorType<Subpixel = P>,
    [P]: image::EncodableLayout,
{
    let buffer: image::ImageBuffer<image::Luma<P>, Vec<P>> =
        image::ImageBuffer::from_raw(width as u32, height as u32, values.to_vec())
            .ok_or_else(|| DataError::format(path, "image size does not match its data"))?;
    let mut bytes = Vec::new();
    buffer
        .write_to(&mut Cursor::new(&mut bytes), ImageFormat::Png)
        .map_err(|e| DataError::format(path, format!("PNG encoding failed: {e}")))?;
    write_file_atomically(path, &bytes)
}

/// Writes an 8-bit greyscale PNG (`width x height` values, row-major), atomically.
pub fn write_gray8_png(
    path: impl AsRef<Path>,
    width: usize,
    height: usize,
    values: &[u8],
) -> Result<()> {
    write_gray_png(path.as_ref(), width, height, values)
}

/// Writes a 16-bit greyscale PNG (`width x height` values, row-major), atomically.
pub fn write_gray16_png(
    path: impl AsRef<Path>,
    width: usize,
    height: usize,
    values: &[u16],
) -> Result<()> {
    write_gray_png(path.as_ref(), width, height, values)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{ImageBuffer, Luma, Rgb, Rgba};

    fn encode<P: image::PixelWithColorType>(
        buffer: ImageBuffer<P, Vec<P::Subpixel>>,
        f: ImageFormat,
    ) -> Vec<u8>
    where
        [P::Subpixel]: image::EncodableLayout,
    {
        let mut bytes = Vec::new();
        buffer.write_to(&mut Cursor::new(&mut bytes), f).unwrap();
        bytes
    }

    #[test]
    fn rgb_png_reads_exactly() {
        let data = vec![1, 2, 3, 4, 5, 6];
        let bytes = encode(
            ImageBuffer::<Rgb<u8>, _>::from_raw(2, 1, data.clone()).unwrap(),
            ImageFormat::Png,
        );
        let img = decode_rgb(&bytes).unwrap();
        assert_eq!((img.width, img.height), (2, 1));
        assert_eq!(img.data, data);
    }

    #[test]
    fn grey_is_expanded_and_alpha_dropped() {
        let grey = encode(
            ImageBuffer::<Luma<u8>, _>::from_raw(2, 1, vec![10, 200]).unwrap(),
            ImageFormat::Png,
        );
        assert_eq!(
            decode_rgb(&grey).unwrap().data,
            vec![10, 10, 10, 200, 200, 200]
        );
        let rgba = encode(
            ImageBuffer::<Rgba<u8>, _>::from_raw(1, 1, vec![9, 8, 7, 0]).unwrap(),
            ImageFormat::Png,
        );
        assert_eq!(decode_rgb(&rgba).unwrap().data, vec![9, 8, 7]);
    }

    #[test]
    fn sixteen_bit_rgb_is_converted_to_eight_bits() {
        let bytes = encode(
            ImageBuffer::<Rgb<u16>, _>::from_raw(1, 1, vec![0, 65535, 257 * 100]).unwrap(),
            ImageFormat::Png,
        );
        assert_eq!(decode_rgb(&bytes).unwrap().data, vec![0, 255, 100]);
    }

    #[test]
    fn jpeg_is_read() {
        let bytes = encode(
            ImageBuffer::<Rgb<u8>, _>::from_raw(8, 8, vec![128; 192]).unwrap(),
            ImageFormat::Jpeg,
        );
        let img = decode_rgb(&bytes).unwrap();
        assert_eq!((img.width, img.height), (8, 8));
        assert!(img.data.iter().all(|&v| (v as i32 - 128).abs() <= 2));
    }

    #[test]
    fn garbage_and_truncation_are_errors() {
        assert!(
            decode_rgb(b"hello")
                .unwrap_err()
                .contains("not a PNG or JPEG")
        );
        let bytes = encode(
            ImageBuffer::<Rgb<u8>, _>::from_raw(4, 4, vec![7; 48]).unwrap(),
            ImageFormat::Png,
        );
        assert!(decode_rgb(&bytes[..bytes.len() / 2]).is_err());
    }
}
