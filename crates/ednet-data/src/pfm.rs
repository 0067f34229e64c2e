//! PFM (Portable Float Map) decoding and encoding.
//!
//! The format, as Scene Flow, Middlebury and ETH3D use it: a text header of four
//! whitespace-separated tokens (`PF` for 3 channels or `Pf` for 1, width, height, scale),
//! exactly one whitespace byte after the scale, then float32 samples with rows stored
//! bottom-to-top. A negative scale means little-endian samples, a positive one big-endian.
//!
//! [`PfmImage`] always holds rows top-to-bottom, channels interleaved, like every other
//! image in this crate.

use std::path::Path;

use crate::error::{DataError, Result};
use crate::fs::{read_file, write_file_atomically};

/// A decoded PFM image: `channels` float samples per pixel, rows top-to-bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct PfmImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// 1 (`Pf`) or 3 (`PF`).
    pub channels: usize,
    /// `height * width * channels` samples, row-major from the top row, channels interleaved.
    pub data: Vec<f32>,
}

/// Byte order of the float samples of a PFM file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endian {
    /// Little-endian (negative scale), what Scene Flow ships and what we write by default.
    Little,
    /// Big-endian (positive scale).
    Big,
}

/// Reads a PFM file; errors name the file.
pub fn read_pfm(path: impl AsRef<Path>) -> Result<PfmImage> {
    let path = path.as_ref();
    let bytes = read_file(path)?;
    decode_pfm(&bytes).map_err(|reason| DataError::format(path, reason))
}

/// Writes `image` as a little-endian PFM file, atomically.
pub fn write_pfm(path: impl AsRef<Path>, image: &PfmImage) -> Result<()> {
    let path = path.as_ref();
    let bytes = encode_pfm(image, Endian::Little).map_err(|r| DataError::format(path, r))?;
    write_file_atomically(path, &bytes)
}

/// Splits the header token that starts at or after `pos`; returns the token and the index
/// just past it.
fn next_token(bytes: &[u8], mut pos: usize) -> Option<(&[u8], usize)> {
    while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
        pos += 1;
    }
    let start = pos;
    while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
        pos += 1;
    }
    (pos > start).then(|| (&bytes[start..pos], pos))
}

fn parse_dimension(token: &[u8], what: &str) -> Result<usize, String> {
    let text = std::str::from_utf8(token).map_err(|_| format!("{what} is not ASCII text"))?;
    let value: usize = text
        .parse()
        .map_err(|_| format!("{what} {text:?} is not a positive integer"))?;
    if value == 0 {
        return Err(format!("{what} is 0"));
    }
    Ok(value)
}

/// Decodes PFM bytes. The error is a reason in words (the caller adds the file name).
///
/// The sample count declared by the header is checked against the bytes present before
/// anything is allocated, so a corrupt header cannot cause a huge allocation.
pub fn decode_pfm(bytes: &[u8]) -> Result<PfmImage, String> {
    let channels = match bytes.get(..2) {
        Some(b"PF") => 3,
        Some(b"Pf") => 1,
        _ => return Err("not a PFM file: it does not start with `PF` or `Pf`".into()),
    };
    if bytes.get(2).is_some_and(|b| !b.is_ascii_whitespace()) {
        return Err("not a PFM file: the magic `PF`/`Pf` is not followed by whitespace".into());
    }
    let truncated = || "truncated PFM header (expected magic, width, height, scale)".to_string();
    let (w, pos) = next_token(bytes, 2).ok_or_else(truncated)?;
    let (h, pos) = next_token(bytes, pos).ok_or_else(truncated)?;
    let (s, pos) = next_token(bytes, pos).ok_or_else(truncated)?;
    let width = parse_dimension(w, "width")?;
    let height = parse_dimension(h, "height")?;
    let scale_text = std::str::from_utf8(s).map_err(|_| "scale is not ASCII text".to_string())?;
    let scale: f32 = scale_text
        .parse()
        .map_err(|_| format!("scale {scale_text:?} is not a number"))?;
    if scale == 0.0 || !scale.is_finite() {
        return Err(format!(
            "scale {scale_text:?} must be a non-zero finite number"
        ));
    }
    let endian = if scale < 0.0 {
        Endian::Little
    } else {
        Endian::Big
    };
    // Exactly one whitespace byte separates the scale from the samples.
    if bytes.get(pos).is_none_or(|b| !b.is_ascii_whitespace()) {
        return Err(truncated());
    }
    let data_start = pos + 1;
    let available = bytes.len() - data_start;
    let samples = width
        .checked_mul(height)
        .and_then(|n| n.checked_mul(channels))
        .filter(|n| n.checked_mul(4).is_some())
        .ok_or_else(|| format!("header declares an absurd size {width} x {height}"))?;
    let needed = samples * 4;
    if available < needed {
        return Err(format!(
            "header declares {width} x {height} x {channels} float32 samples ({needed} bytes) \
             but only {available} bytes of data follow: the file is truncated or corrupt"
        ));
    }
    let row_len = width * channels;
    let mut data = vec![0f32; samples];
    let payload = &bytes[data_start..data_start + needed];
    for (file_row, chunk) in payload.chunks_exact(row_len * 4).enumerate() {
        let out_row = height - 1 - file_row;
        let out = &mut data[out_row * row_len..(out_row + 1) * row_len];
        for (value, raw) in out.iter_mut().zip(chunk.chunks_exact(4)) {
            let raw = [raw[0], raw[1], raw[2], raw[3]];
            *value = match endian {
                Endian::Little => f32::from_le_bytes(raw),
                Endian::Big => f32::from_be_bytes(raw),
            };
        }
    }
    Ok(PfmImage {
        width,
        height,
        channels,
        data,
    })
}

/// Encodes a PFM image with the given byte order (scale -1 or 1, rows bottom-to-top).
pub fn encode_pfm(image: &PfmImage, endian: Endian) -> Result<Vec<u8>, String> {
    let magic = match image.channels {
        1 => "Pf",
        3 => "PF",
        c => return Err(format!("PFM holds 1 or 3 channels, not {c}")),
    };
    let row_len = image.width * image.channels;
    if image.width == 0 || image.height == 0 || image.data.len() != row_len * image.height {
        return Err(format!(
            "image of {} x {} x {} needs {} samples but holds {}",
            image.width,
            image.height,
            image.channels,
            row_len * image.height,
            image.data.len()
        ));
    }
    let scale = match endian {
        Endian::Little => "-1.0",
        Endian::Big => "1.0",
    };
    let header = format!("{magic}\n{} {}\n{scale}\n", image.width, image.height);
    let mut bytes = Vec::with_capacity(header.len() + image.data.len() * 4);
    bytes.extend_from_slice(header.as_bytes());
    for row in image.data.chunks_exact(row_len).rev() {
        for &v in row {
            match endian {
                Endian::Little => bytes.extend_from_slice(&v.to_le_bytes()),
                Endian::Big => bytes.extend_from_slice(&v.to_be_bytes()),
            }
        }
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Builds a PFM file by hand: header text, then the given rows in file order.
    fn hand_built(header: &str, file_rows: &[&[f32]], big_endian: bool) -> Vec<u8> {
        let mut bytes = header.as_bytes().to_vec();
        for row in file_rows {
            for v in *row {
                let b = if big_endian {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                };
                bytes.extend_from_slice(&b);
            }
        }
        bytes
    }

    #[test]
    fn little_endian_rows_are_stored_bottom_to_top() {
        // File order: bottom row first.
        let bytes = hand_built(
            "Pf\n3 2\n-1.0\n",
            &[&[4.0, 5.0, 6.0], &[1.0, 2.0, 3.0]],
            false,
        );
        let img = decode_pfm(&bytes).unwrap();
        assert_eq!((img.width, img.height, img.channels), (3, 2, 1));
        assert_eq!(img.data, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn big_endian_with_positive_scale() {
        let bytes = hand_built("Pf\n2 2\n1.0\n", &[&[0.5, -0.25], &[7.0, 1e6]], true);
        let img = decode_pfm(&bytes).unwrap();
        assert_eq!(img.data, vec![7.0, 1e6, 0.5, -0.25]);
    }

    #[test]
    fn any_header_whitespace_is_accepted() {
        let bytes = hand_built("Pf \t\r\n 2   \n\n1\t-3.5\n", &[&[1.0, 2.0]], false);
        let img = decode_pfm(&bytes).unwrap();
        assert_eq!((img.width, img.height), (2, 1));
        assert_eq!(img.data, vec![1.0, 2.0]);
    }

    #[test]
    fn exactly_one_byte_follows_the_scale() {
        // The first sample's first byte is 0x20 (a space) in little endian: 32.0 is
        // 0x42000000, so use a value whose low byte is whitespace: f32::from_bits(0x3f80_0020).
        let tricky = f32::from_bits(0x3f80_0020);
        let bytes = hand_built("Pf\n1 1\n-1\n", &[&[tricky]], false);
        let img = decode_pfm(&bytes).unwrap();
        assert_eq!(img.data[0].to_bits(), tricky.to_bits());
    }

    #[test]
    fn three_channel_pixels_are_interleaved() {
        let bytes = hand_built("PF\n2 1\n-1\n", &[&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]], false);
        let img = decode_pfm(&bytes).unwrap();
        assert_eq!(img.channels, 3);
        assert_eq!(img.data, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn infinity_survives_decoding() {
        let bytes = hand_built("Pf\n2 1\n-1\n", &[&[f32::INFINITY, 3.0]], false);
        let img = decode_pfm(&bytes).unwrap();
        assert!(img.data[0].is_infinite());
    }

    #[test]
    fn round_trip_in_both_byte_orders() {
        let img = PfmImage {
            width: 3,
            height: 4,
            channels: 1,
            data: (0..12).map(|i| i as f32 * 1.25 - 3.0).collect(),
        };
        for endian in [Endian::Little, Endian::Big] {
            let bytes = encode_pfm(&img, endian).unwrap();
            assert_eq!(decode_pfm(&bytes).unwrap(), img);
        }
        // The little-endian header is what Scene Flow's files carry.
        let bytes = encode_pfm(&img, Endian::Little).unwrap();
        assert!(bytes.starts_with(b"Pf\n3 4\n-1.0\n"));
        // First stored sample is the bottom-left pixel.
        let first = f32::from_le_bytes(bytes[12..16].try_into().unwrap());
        assert_eq!(first, img.data[9]);
    }

    #[test]
    fn bad_inputs_are_errors_not_panics() {
        let cases: Vec<(&[u8], &str)> = vec![
            (b"", "does not start"),
            (b"P6\n1 1\n255\n", "does not start"),
            (b"Pf", "truncated"),
            (b"Pf\n3", "truncated"),
            (b"Pf\n3 2\n-1.0", "truncated"),
            (b"Pf\n0 2\n-1.0\n", "width is 0"),
            (b"Pf\nx 2\n-1.0\n", "width"),
            (b"Pf\n2 2\nabc\n", "scale"),
            (b"Pf\n2 2\n0\n", "non-zero"),
            (b"Pf\n2 2\nnan\n", "non-zero"),
            (b"Pf\n2 2\n-1\n\0\0\0\0", "truncated or corrupt"),
            (
                b"Pf\n18446744073709551615 18446744073709551615\n-1\n",
                "absurd",
            ),
            (b"Pf\n100000 100000\n-1\n\0\0\0\0", "truncated or corrupt"),
            (b"Pfx\n1 1\n-1\n", "not followed by whitespace"),
        ];
        for (bytes, expected) in cases {
            let err = decode_pfm(bytes).unwrap_err();
            assert!(
                err.contains(expected),
                "{:?}: error {err:?} lacks {expected:?}",
                String::from_utf8_lossy(bytes)
            );
        }
    }

    #[test]
    fn read_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("broken.pfm");
        std::fs::write(&path, b"Pf\n4 4\n-1\n\0\0").unwrap();
        let msg = read_pfm(&path).unwrap_err().to_string();
        assert!(
            msg.contains("broken.pfm") && msg.contains("truncated"),
            "{msg}"
        );
        let missing = read_pfm(dir.path().join("nope.pfm"))
            .unwrap_err()
            .to_string();
        assert!(missing.contains("nope.pfm"), "{missing}");
    }
}
