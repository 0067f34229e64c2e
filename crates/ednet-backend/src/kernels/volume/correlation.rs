//! The correlation cost volume as one pass over the features, and its gradient as another:
//! `corr[n, d, y, x] = mean_c(left[n, c, y, x] * right[n, c, y, x - d])` for `x >= d`, 0 for
//! `x < d`, `d = 0 .. levels - 1`, on contiguous NCHW f32 values.
//!
//! Built from tensor operations, each level is a shifted copy of `right`, a product and a
//! channel mean: three passes over a feature-sized tensor per level (72 at EDNet's 24 levels),
//! and as many again for the gradient. Here every image row is one task that reads its row
//! of each channel once and keeps the row's `levels x width` sums in the L1 cache.

use rayon::prelude::*;

/// The sizes of a correlation: `[batch, channels, height, width]` features of both views and
/// the number of disparity levels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CorrelationShape {
    /// Batch size.
    pub batch: usize,
    /// Feature channels (the mean runs over them).
    pub channels: usize,
    /// Feature height.
    pub height: usize,
    /// Feature width.
    pub width: usize,
    /// Disparity levels `d = 0 .. levels - 1`.
    pub levels: usize,
}

impl CorrelationShape {
    /// Values in one view's features.
    pub fn features_len(&self) -> usize {
        self.batch * self.channels * self.height * self.width
    }

    /// Values in the volume `[batch, levels, height, width]`.
    pub fn volume_len(&self) -> usize {
        self.batch * self.levels * self.height * self.width
    }

    /// The levels that have any column `x >= d`.
    fn reachable_levels(&self) -> usize {
        self.levels.min(self.width)
    }

    /// Row `y` of channel `c` of image `n` in a `[batch, channels, height, width]` tensor.
    fn feature_row<'a>(&self, t: &'a [f32], n: usize, c: usize, y: usize) -> &'a [f32] {
        let start = ((n * self.channels + c) * self.height + y) * self.width;
        &t[start..start + self.width]
    }
}

/// The correlation volume `[batch, levels, height, width]` of `left` and `right`
/// (`[batch, channels, height, width]` each).
pub fn correlation_forward(s: &CorrelationShape, left: &[f32], right: &[f32]) -> Vec<f32> {
    assert_eq!(left.len(), s.features_len(), "left features size");
    assert_eq!(right.len(), s.features_len(), "right features size");
    let (w, reach) = (s.width, s.reachable_levels());
    // One chunk per image row: that row's sums for every level, `[batch, height, levels, w]`.
    let mut rows = vec![0.0f32; s.volume_len()];
    if w > 0 {
        rows.par_chunks_mut(s.levels * w)
            .enumerate()
            .for_each(|(row, sums)| {
                let (n, y) = (row / s.height, row % s.height);
                for c in 0..s.channels {
                    let (l, r) = (s.feature_row(left, n, c, y), s.feature_row(right, n, c, y));
                    for d in 0..reach {
                        let sum = &mut sums[d * w + d..(d + 1) * w];
                        for ((acc, lv), rv) in sum.iter_mut().zip(&l[d..]).zip(r) {
                            *acc += lv * rv;
                        }
                    }
                }
                // A mean as `mean_dim` takes it: the sum divided by the count.
                for v in sums.iter_mut() {
                    *v /= s.channels as f32;
                }
            });
    }
    swap_middle_axes(&rows, s.height, s.levels, w)
}

/// The gradients `(d left, d right)` of the correlation volume for the volume's gradient
/// `grad` (`[batch, levels, height, width]`):
/// `dl[c, y, x] = sum_d g[d, y, x] r[c, y, x - d] / C` and
/// `dr[c, y, x] = sum_d g[d, y, x + d] l[c, y, x + d] / C`.
pub fn correlation_backward(
    s: &CorrelationShape,
    left: &[f32],
    right: &[f32],
    grad: &[f32],
) -> (Vec<f32>, Vec<f32>) {
    assert_eq!(left.len(), s.features_len(), "left features size");
    assert_eq!(right.len(), s.features_len(), "right features size");
    assert_eq!(grad.len(), s.volume_len(), "volume gradient size");
    let (w, reach) = (s.width, s.reachable_levels());
    let channels = s.channels as f32;
    // One chunk per image row: that row of every channel, `[batch, height, channels, w]`.
    let mut dl_rows = vec![0.0f32; s.features_len()];
    let mut dr_rows = vec![0.0f32; s.features_len()];
    if w > 0 {
        dl_rows
            .par_chunks_mut(s.channels * w)
            .zip(dr_rows.par_chunks_mut(s.channels * w))
            .enumerate()
            .for_each(|(row, (dl, dr))| {
                let (n, y) = (row / s.height, row % s.height);
                let g = |d: usize| {
                    let start = ((n * s.levels + d) * s.height + y) * w;
                    &grad[start..start + w]
                };
                for c in 0..s.channels {
                    let (l, r) = (s.feature_row(left, n, c, y), s.feature_row(right, n, c, y));
                    let (dl, dr) = (&mut dl[c * w..(c + 1) * w], &mut dr[c * w..(c + 1) * w]);
                    for d in 0..reach {
                        let g = &g(d)[d..];
                        for ((acc, gv), rv) in dl[d..].iter_mut().zip(g).zip(r) {
                            *acc += gv * rv;
                        }
                        for ((acc, gv), lv) in dr.iter_mut().zip(g).zip(&l[d..]) {
                            *acc += gv * lv;
                        }
                    }
                    for v in dl.iter_mut().chain(dr.iter_mut()) {
                        *v /= channels;
                    }
                }
            });
    }
    (
        swap_middle_axes(&dl_rows, s.height, s.channels, w),
        swap_middle_axes(&dr_rows, s.height, s.channels, w),
    )
}

/// `[n, a, b, w]` values (any `n`) laid out as `[n, b, a, w]`.
fn swap_middle_axes(t: &[f32], a: usize, b: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; t.len()];
    if w == 0 {
        return out;
    }
    // Each output plane `(image, j)` gathers row `j` of the `a` input blocks.
    out.par_chunks_mut(a * w)
        .enumerate()
        .for_each(|(plane, rows)| {
            let (image, j) = (plane / b, plane % b);
            for (i, row) in rows.chunks_mut(w).enumerate() {
                let start = ((image * a + i) * b + j) * w;
                row.copy_from_slice(&t[start..start + w]);
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_support::{assert_matches, values};

    fn at(s: &CorrelationShape, n: usize, c: usize, y: usize, x: usize) -> usize {
        ((n * s.channels + c) * s.height + y) * s.width + x
    }

    /// The definition, in f64.
    fn naive_forward(s: &CorrelationShape, l: &[f32], r: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0f32; s.volume_len()];
        for n in 0..s.batch {
            for d in 0..s.levels {
                for y in 0..s.height {
                    for x in d..s.width {
                        let sum: f64 = (0..s.channels)
                            .map(|c| l[at(s, n, c, y, x)] as f64 * r[at(s, n, c, y, x - d)] as f64)
                            .sum();
                        out[((n * s.levels + d) * s.height + y) * s.width + x] =
                            (sum / s.channels as f64) as f32;
                    }
                }
            }
        }
        out
    }

    /// The gradient of `sum(grad * corr)`, term by term of the definition, in f64.
    fn naive_backward(
        s: &CorrelationShape,
        l: &[f32],
        r: &[f32],
        g: &[f32],
    ) -> (Vec<f32>, Vec<f32>) {
        let mut dl = vec![0.0f64; s.features_len()];
        let mut dr = vec![0.0f64; s.features_len()];
        for n in 0..s.batch {
            for d in 0..s.levels {
                for y in 0..s.height {
                    for x in d..s.width {
                        let gv = g[((n * s.levels + d) * s.height + y) * s.width + x] as f64
                            / s.channels as f64;
                        for c in 0..s.channels {
                            let (li, ri) = (at(s, n, c, y, x), at(s, n, c, y, x - d));
                            dl[li] += gv * r[ri] as f64;
                            dr[ri] += gv * l[li] as f64;
                        }
                    }
                }
            }
        }
        let narrow = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect();
        (narrow(dl), narrow(dr))
    }

    fn check(s: CorrelationShape) {
        let (l, r) = (values(s.features_len(), 1), values(s.features_len(), 2));
        let g = values(s.volume_len(), 3);
        let what = format!("{s:?}");
        assert_matches(
            &what,
            &correlation_forward(&s, &l, &r),
            &naive_forward(&s, &l, &r),
        );
        let (dl, dr) = correlation_backward(&s, &l, &r, &g);
        let (dl_ref, dr_ref) = naive_backward(&s, &l, &r, &g);
        assert_matches(&format!("{what} d left"), &dl, &dl_ref);
        assert_matches(&format!("{what} d right"), &dr, &dr_ref);
    }

    fn shape(
        batch: usize,
        channels: usize,
        height: usize,
        width: usize,
        levels: usize,
    ) -> CorrelationShape {
        CorrelationShape {
            batch,
            channels,
            height,
            width,
            levels,
        }
    }

    #[test]
    fn matches_the_definition_and_its_gradient() {
        check(shape(2, 5, 3, 11, 4));
        check(shape(1, 16, 4, 24, 24));
        // More levels than columns: the unreachable levels are zero, and so is their gradient.
        check(shape(1, 3, 2, 5, 8));
        check(shape(3, 1, 1, 1, 1));
    }

    #[test]
    fn columns_left_of_the_level_are_zero_whatever_the_features() {
        let s = shape(1, 2, 2, 6, 3);
        let ones = vec![1.0f32; s.features_len()];
        let v = correlation_forward(&s, &ones, &ones);
        for d in 0..3 {
            for y in 0..2 {
                let row = &v[(d * 2 + y) * 6..][..6];
                let expected: Vec<f32> = (0..6).map(|x| if x >= d { 1.0 } else { 0.0 }).collect();
                assert_eq!(row, &expected[..], "level {d} row {y}");
            }
        }
    }

    #[test]
    fn empty_rows_give_empty_results() {
        let s = shape(1, 2, 3, 0, 4);
        assert!(correlation_forward(&s, &[], &[]).is_empty());
        let (dl, dr) = correlation_backward(&s, &[], &[], &[]);
        assert!(dl.is_empty() && dr.is_empty());
    }
}
