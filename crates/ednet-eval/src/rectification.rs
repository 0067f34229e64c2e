//! A check that a stereo pair is rectified: the vertical offset between its views.
//!
//! In a rectified pair a scene point lies on the same row of both views, so only horizontal
//! shifts differ between them. Each view's row profile (per row, the mean absolute horizontal
//! gradient of its grey values) does not change under horizontal shifts, so the vertical
//! offset is the shift of the right view's profile that best matches the left view's: the
//! highest normalised cross-correlation over whole-row shifts within +-[`MAX_OFFSET`] rows,
//! refined to a fraction of a row by a parabola through the best shift and its neighbours.

use ednet_data::image_io::RgbImage;

/// The largest vertical offset the check looks for, in rows.
pub const MAX_OFFSET: usize = 8;

/// An offset above this many rows means that the pair is not rectified.
pub const WARN_ABOVE_PX: f64 = 1.0;

/// Per row, the mean absolute difference of horizontally adjacent grey values
/// (grey = mean of R, G, B).
fn row_profile(image: &RgbImage) -> Vec<f64> {
    let grey = |row: &[u8], u: usize| {
        let p = &row[u * 3..u * 3 + 3];
        (f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2])) / 3.0
    };
    image
        .data
        .chunks_exact(image.width * 3)
        .map(|row| {
            let sum: f64 = (1..image.width)
                .map(|u| (grey(row, u) - grey(row, u - 1)).abs())
                .sum();
            sum / (image.width - 1) as f64
        })
        .collect()
}

/// The normalised cross-correlation of `a[v]` and `b[v + shift]` over the rows where both
/// exist; `None` where either is constant there.
fn correlation(a: &[f64], b: &[f64], shift: isize) -> Option<f64> {
    let rows: Vec<(f64, f64)> = (0..a.len() as isize)
        .filter_map(|v| {
            let w = v + shift;
            (0..b.len() as isize)
                .contains(&w)
                .then(|| (a[v as usize], b[w as usize]))
        })
        .collect();
    let n = rows.len() as f64;
    let (mean_a, mean_b) = rows
        .iter()
        .fold((0.0, 0.0), |(x, y), (a, b)| (x + a / n, y + b / n));
    let (mut cov, mut var_a, mut var_b) = (0.0, 0.0, 0.0);
    for (a, b) in &rows {
        cov += (a - mean_a) * (b - mean_b);
        var_a += (a - mean_a).powi(2);
        var_b += (b - mean_b).powi(2);
    }
    (var_a > 0.0 && var_b > 0.0).then(|| cov / (var_a * var_b).sqrt())
}

/// How far down the right view's content lies from the left view's, in rows (negative: up),
/// or `None` where the pair cannot tell: views of different sizes, fewer than
/// `4 * MAX_OFFSET` rows or 2 columns, or rows without texture.
pub fn vertical_offset(left: &RgbImage, right: &RgbImage) -> Option<f64> {
    if (left.width, left.height) != (right.width, right.height)
        || left.height < 4 * MAX_OFFSET
        || left.width < 2
    {
        return None;
    }
    let (a, b) = (row_profile(left), row_profile(right));
    let max = MAX_OFFSET as isize;
    let scores: Vec<Option<f64>> = (-max..=max).map(|s| correlation(&a, &b, s)).collect();
    let (best, score) = scores
        .iter()
        .enumerate()
        .filter_map(|(i, s)| s.map(|s| (i, s)))
        .max_by(|x, y| x.1.total_cmp(&y.1))?;
    let shift = best as f64 - max as f64;
    let neighbours = (
        best.checked_sub(1).and_then(|i| scores[i]),
        scores.get(best + 1).copied().flatten(),
    );
    let refinement = match neighbours {
        (Some(before), Some(after)) => {
            let curvature = before - 2.0 * score + after;
            if curvature < 0.0 {
                0.5 * (before - after) / curvature
            } else {
                0.0
            }
        }
        _ => 0.0,
    };
    Some(shift + refinement)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ednet_data::augment::geometry::shift_rows;

    /// A view with horizontal texture that changes from row to row: stripes whose density
    /// follows a fixed pseudo-random sequence of rows.
    fn textured(width: usize, height: usize, phase: usize) -> RgbImage {
        let mut data = Vec::with_capacity(width * height * 3);
        for v in 0..height {
            let period = 2 + (v * 7919 % 13);
            for u in 0..width {
                let value = if ((u + phase) / period).is_multiple_of(2) {
                    30
                } else {
                    220
                };
                data.extend([value, value, value]);
            }
        }
        RgbImage {
            width,
            height,
            data,
        }
    }

    #[test]
    fn a_shift_of_whole_rows_is_found_and_a_horizontal_one_is_not_counted() {
        let left = textured(96, 64, 0);
        // The right view: the same rows seen 5 columns further left (a disparity).
        let right = textured(96, 64, 5);
        let offset = vertical_offset(&left, &right).unwrap();
        assert!(offset.abs() < 0.5, "{offset}");
        for rows in [-3isize, 3, 6] {
            let mut shifted = right.clone();
            shift_rows(&mut shifted, rows);
            let offset = vertical_offset(&left, &shifted).unwrap();
            assert!((offset - rows as f64).abs() < 0.5, "{rows}: {offset}");
        }
    }

    #[test]
    fn a_pair_too_small_or_without_texture_cannot_tell() {
        let small = textured(96, 20, 0);
        assert_eq!(vertical_offset(&small, &small), None);
        let flat = RgbImage {
            width: 40,
            height: 40,
            data: vec![128; 40 * 40 * 3],
        };
        assert_eq!(vertical_offset(&flat, &flat), None);
    }
}
