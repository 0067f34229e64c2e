//! The unfolded input ("im2col") of a tile of output positions: for each output position,
//! the input values each kernel tap reads, zeros where the kernel falls into the padding.

use super::geometry::{ConvGeometry, Tile};
use crate::kernels::buffers::Scratch;
use crate::kernels::simd::multiversioned;

thread_local! {
    /// Each thread's unfolding buffer, kept between calls so that it is neither remapped nor
    /// zero-filled again for every tile, and mapped outside the heap so that it splits no
    /// freed tensors' space ([`Scratch`]).
    static COLUMNS: std::cell::RefCell<Scratch> = const { std::cell::RefCell::new(Scratch::new()) };
}

/// Runs `f` with this thread's unfolding buffer (a fresh one if it is already in use, as when
/// a thread waiting inside a parallel matrix product picks up another layer's work).
pub(in crate::kernels) fn with_columns<R>(f: impl FnOnce(&mut Scratch) -> R) -> R {
    COLUMNS.with(|cell| match cell.try_borrow_mut() {
        Ok(mut cols) => f(&mut cols),
        Err(_) => f(&mut Scratch::new()),
    })
}

/// Where unfolded columns are written: a thread's [`Scratch`] buffer, or a vector of a task's
/// own.
pub(in crate::kernels) trait ColumnStorage:
    std::ops::DerefMut<Target = [f32]>
{
    /// Makes the storage hold `len` values, which need not be cleared: each is overwritten.
    fn resize_for_overwrite(&mut self, len: usize);
}

impl ColumnStorage for Vec<f32> {
    fn resize_for_overwrite(&mut self, len: usize) {
        self.resize(len, 0.0);
    }
}

impl ColumnStorage for Scratch {
    fn resize_for_overwrite(&mut self, len: usize) {
        self.resize(len);
    }
}

/// The tile's unfolded columns as a matrix of `Ci*K` rows of the tile's positions: a pointer
/// to its first value and its row stride. A 1 x 1 convolution at stride 1 without padding reads
/// `x` where it lies (each channel's positions are contiguous); others are unfolded into `cols`.
/// The pointer is valid while `x` and `cols` are.
pub(in crate::kernels) fn columns(
    g: &ConvGeometry,
    x: &[f32],
    tile: Tile,
    cols: &mut impl ColumnStorage,
) -> (*const f32, usize) {
    let pointwise = g.kernel == [1, 1, 1] && g.stride == [1, 1, 1] && g.padding == [0, 0, 0];
    if pointwise && g.input == g.output {
        let start = tile.n * g.in_channels * g.input_len() + tile.first(g);
        return (x[start..].as_ptr(), g.input_len());
    }
    unfold_tile(g, x, tile, cols);
    (cols.as_ptr(), tile.positions())
}

/// Fills `cols` (resized to `Ci*K` rows of the tile's positions) with the input values each
/// output position of the tile reads, zeros where the kernel falls into the padding.
pub(in crate::kernels) fn unfold_tile(
    g: &ConvGeometry,
    x: &[f32],
    tile: Tile,
    cols: &mut impl ColumnStorage,
) {
    // Every element is written by `unfold_into`, so a reused buffer needs no clearing.
    cols.resize_for_overwrite(g.in_channels * g.kernel_len() * tile.positions());
    // SAFETY: no contract beyond the slices' bounds, which are checked.
    unsafe { unfold_into(g, x, tile, &mut cols[..]) }
}

multiversioned! {
    /// The copies of [`unfold_tile`] into `cols`, which holds exactly the tile's rows. Compiled
    /// for the widest vector unit: a strided convolution's rows are deinterleaved and short
    /// rows moved a vector at a time (as SSE2 the copies were a visible share of a step).
    ///
    /// # Safety
    /// None beyond the slices' bounds (a multiversioned function is `unsafe`).
    unsafe fn unfold_into(
        g: &ConvGeometry,
        x: &[f32],
        tile: Tile,
        cols: &mut [f32],
    ) / unfold_into_plain {
        let positions = tile.positions();
        let [in_d, in_h, in_w] = g.input;
        let [kd, kh, kw] = g.kernel;
        let [sd, sh, sw] = g.stride;
        let [pd, ph, pw] = g.padding;
        let [dd, dh, dw] = g.dilation;
        let out_w = g.output[2];
        let plane = in_h * in_w;
        let mut row = 0;
        for ci in 0..g.in_channels {
            let channel = &x[(tile.n * g.in_channels + ci) * g.input_len()..][..g.input_len()];
            for a in 0..kd {
                let id = (tile.depth * sd + a * dd) as isize - pd as isize;
                for b in 0..kh {
                    for c in 0..kw {
                        let dst = &mut cols[row * positions..][..positions];
                        row += 1;
                        if id < 0 || id >= in_d as isize {
                            zero(dst);
                            continue;
                        }
                        let depth_plane = &channel[id as usize * plane..][..plane];
                        let col_offset = (c * dw) as isize - pw as isize;
                        let mut out_start = 0;
                        for (oh, ow) in row_spans(tile.range, out_w) {
                            let ih = (oh * sh + b * dh) as isize - ph as isize;
                            let out = &mut dst[out_start..][..ow.1 - ow.0];
                            out_start += out.len();
                            if ih < 0 || ih >= in_h as isize {
                                zero(out);
                                continue;
                            }
                            let src = &depth_plane[ih as usize * in_w..][..in_w];
                            let offset = col_offset + (ow.0 * sw) as isize;
                            copy_row(src, out, sw, offset);
                        }
                    }
                }
            }
        }
    }
}

/// The rows a range of plane positions covers, each as (row, (first column, end column)).
fn row_spans(range: (usize, usize), width: usize) -> impl Iterator<Item = (usize, (usize, usize))> {
    let rows = if range.0 < range.1 {
        range.0 / width..range.1.div_ceil(width)
    } else {
        0..0
    };
    rows.map(move |row| {
        let begin = range.0.max(row * width) - row * width;
        let end = range.1.min((row + 1) * width) - row * width;
        (row, (begin, end))
    })
}

/// `out[ow] = src[ow * stride + offset]` where that index is inside `src`, 0 elsewhere.
#[inline(always)]
fn copy_row(src: &[f32], out: &mut [f32], stride: usize, offset: isize) {
    let len = src.len() as isize;
    // First and one-past-last output index whose source is in range.
    let first = if offset < 0 {
        ((-offset) as usize).div_ceil(stride)
    } else {
        0
    };
    let last = if len - 1 - offset < 0 {
        0
    } else {
        (((len - 1 - offset) as usize) / stride + 1).min(out.len())
    };
    if first >= last {
        zero(out);
        return;
    }
    zero(&mut out[..first]);
    zero(&mut out[last..]);
    let start = (first as isize * stride as isize + offset) as usize;
    let out = &mut out[first..last];
    match stride {
        1 => copy(&src[start..start + out.len()], out),
        2 => every_second(&src[start..], out),
        _ => {
            for (i, value) in out.iter_mut().enumerate() {
                *value = src[start + i * stride];
            }
        }
    }
}

/// Zeros `out` (short runs, as padding mostly is, without a call to `memset`).
#[inline(always)]
fn zero(out: &mut [f32]) {
    if out.len() < 64 {
        // SAFETY: `out` holds `out.len()` values.
        unsafe { crate::kernels::simd::short_copy::zero_short(out.as_mut_ptr(), out.len()) }
    } else {
        out.fill(0.0);
    }
}

/// Copies `src` into `out`, of the same length (short rows, as those of small feature maps,
/// without a call to `memcpy`).
#[inline(always)]
fn copy(src: &[f32], out: &mut [f32]) {
    assert_eq!(src.len(), out.len(), "copy lengths");
    if out.len() < 64 {
        // SAFETY: both hold `out.len()` values, in different buffers.
        unsafe {
            crate::kernels::simd::short_copy::copy_short(src.as_ptr(), out.as_mut_ptr(), out.len())
        }
    } else {
        out.copy_from_slice(src);
    }
}

/// `out[i] = src[2 * i]`, as pairs (which the compiler turns into vector shuffles); `src` holds
/// at least `2 * out.len() - 1` values.
#[inline(always)]
fn every_second(src: &[f32], out: &mut [f32]) {
    let Some((last, body)) = out.split_last_mut() else {
        return;
    };
    let (pairs, _) = src.as_chunks::<2>();
    for (value, pair) in body.iter_mut().zip(pairs) {
        *value = pair[0];
    }
    *last = src[2 * body.len()];
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_spans_cover_a_range_row_by_row() {
        let spans: Vec<_> = row_spans((7, 23), 5).collect();
        assert_eq!(spans, [(1, (2, 5)), (2, (0, 5)), (3, (0, 5)), (4, (0, 3))]);
        assert_eq!(row_spans((5, 10), 5).collect::<Vec<_>>(), [(1, (0, 5))]);
        assert_eq!(row_spans((3, 3), 5).count(), 0);
    }

    #[test]
    fn copy_row_handles_offsets_and_strides() {
        let src = [1.0, 2.0, 3.0, 4.0, 5.0];
        let mut out = [9.0; 5];
        copy_row(&src, &mut out, 1, -1);
        assert_eq!(out, [0.0, 1.0, 2.0, 3.0, 4.0]);
        let mut out = [9.0; 5];
        copy_row(&src, &mut out, 1, 2);
        assert_eq!(out, [3.0, 4.0, 5.0, 0.0, 0.0]);
        let mut out = [9.0; 3];
        copy_row(&src, &mut out, 2, -1);
        assert_eq!(out, [0.0, 2.0, 4.0]);
        let mut out = [9.0; 2];
        copy_row(&src, &mut out, 3, 7);
        assert_eq!(out, [0.0, 0.0]);
    }

    #[test]
    fn copy_row_matches_its_definition_for_every_stride_and_offset() {
        for len in 1..12 {
            let src: Vec<f32> = (0..len).map(|i| i as f32 + 1.0).collect();
            for out_len in 1..12 {
                for stride in 1..=3 {
                    for offset in -5..=5isize {
                        let mut out = vec![f32::NAN; out_len];
                        copy_row(&src, &mut out, stride, offset);
                        let expected: Vec<f32> = (0..out_len)
                            .map(|ow| {
                                let i = ow as isize * stride as isize + offset;
                                if (0..len as isize).contains(&i) {
                                    src[i as usize]
                                } else {
                                    0.0
                                }
                            })
                            .collect();
                        assert_eq!(out, expected, "len {len} stride {stride} offset {offset}");
                    }
                }
            }
        }
    }
}
