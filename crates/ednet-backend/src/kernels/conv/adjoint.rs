//! The adjoint of a strided convolution (a transposed convolution) as one matrix product per
//! tile of rows followed by a scatter-add (col2im) while the product is still in cache.
//!
//! For the convolution `y = conv(x, w)` of a [`ConvGeometry`] (weight `[Co, Ci, k...]`), the
//! adjoint maps a tensor `dy` shaped like `y` to one shaped like `x`:
//! `dx[ci, src(p, k)] += sum over co of w[co, ci, k] * dy[co, p]`, with
//! `src(p, k) = p * stride - padding + k * dilation` per spatial axis. It is a convolution's
//! input gradient, and a transposed convolution's forward (whose weight `[in, out, k...]` is
//! the adjoint convolution's `[Co, Ci, k...]`).
//!
//! As matrices, a tile's `cols (Ci*K x P) = w^T (Ci*K x Co) * dy_tile (Co x P)`, and each row
//! `(ci, k)` of `cols` is added to the `dx` positions its `P` positions reach. Tiles are whole
//! rows of `dy`; two tiles two apart never reach the same `dx` row (each tile holds enough
//! rows), so the even tiles run in parallel, then the odd ones.
//!
//! Burn-flex's own transposed convolution does the same with 8 MB column buffers that leave the
//! cache between the product and the scatter; these tiles hold about 256 KB.

use rayon::prelude::*;

use crate::kernels::buffers::{DisjointOut, Scratch};
use crate::kernels::conv::columns::with_columns;
use crate::kernels::conv::geometry::{ConvGeometry, TILE_FLOATS};
use crate::kernels::conv::product::{Strided, Update, multiply};
use crate::kernels::simd::multiversioned;

/// Whether [`conv_adjoint`] computes this geometry's adjoint: 2-D convolutions (lifted to 3-D
/// with depth 1), or 3-D ones whose kernel spans one depth slice without stride or padding,
/// so that depth slices are independent.
pub fn applies(g: &ConvGeometry) -> bool {
    g.kernel[0] == 1 && g.stride[0] == 1 && g.padding[0] == 0 && g.input[0] == g.output[0]
}

/// The adjoint of the convolution `g` applied to `dy` (`[batch, out_channels, output...]`)
/// with the convolution's weight `w` (`[out_channels, in_channels, k...]`): a tensor
/// `[batch, in_channels, input...]`. Positions no output position reaches are zero.
///
/// # Panics
/// When `g` is not one [`applies`] accepts, or a slice's length does not match `g`.
pub fn conv_adjoint(g: &ConvGeometry, dy: &[f32], w: &[f32]) -> Vec<f32> {
    conv_adjoint_tiled(g, dy, w, TILE_FLOATS, MIN_POSITIONS)
}

/// [`conv_adjoint`] with bands whose products hold about `tile_floats` values, of at least
/// `min_positions` positions.
fn conv_adjoint_tiled(
    g: &ConvGeometry,
    dy: &[f32],
    w: &[f32],
    tile_floats: usize,
    min_positions: usize,
) -> Vec<f32> {
    assert!(applies(g), "conv_adjoint: unsupported geometry {g:?}");
    assert_eq!(
        dy.len(),
        g.batch * g.out_channels * g.output_len(),
        "dy size"
    );
    assert_eq!(w.len(), g.weight_len(), "weight size");
    let mut dx = vec![0.0f32; g.batch * g.in_channels * g.input_len()];
    let bands = bands(g, tile_floats, min_positions);
    let workers = rayon::current_num_threads().max(1);
    {
        let out = DisjointOut::new(&mut dx);
        if bands.len() < 2 * workers {
            with_columns(|cols| {
                for band in &bands {
                    // SAFETY: one band at a time.
                    unsafe { band_product(g, dy, w, *band, cols, &out, true) };
                    out.next_region();
                }
            });
        } else {
            for parity in [0, 1] {
                bands
                    .par_iter()
                    .filter(|band| band.index % 2 == parity)
                    .for_each(|band| {
                        // SAFETY: bands of one parity reach disjoint rows of `dx` ([`bands`]).
                        with_columns(|cols| unsafe {
                            band_product(g, dy, w, *band, cols, &out, false)
                        });
                    });
                out.next_region();
            }
        }
    }
    dx
}

/// Fewest `dy` positions per band: narrower matrix products use the multiply units poorly.
const MIN_POSITIONS: usize = 256;

/// A tile of whole `dy` rows: batch item, depth slice, rows `[rows.0, rows.1)`, and its index
/// among its slice's tiles.
#[derive(Debug, Clone, Copy)]
struct Band {
    n: usize,
    depth: usize,
    rows: (usize, usize),
    index: usize,
}

/// The `dy` rows cut into bands whose products hold about `tile_floats` values, of at least
/// `min_positions` positions, and each at least as tall as keeps two bands two apart from
/// reaching the same `dx` row: band `b` reaches `dx`
/// rows `[b.0 * s - p, (b.1 - 1) * s - p + (k - 1) * d]`, so with `R` rows between two bands
/// they are disjoint when `(R + 1) * s > (k - 1) * d`.
fn bands(g: &ConvGeometry, tile_floats: usize, min_positions: usize) -> Vec<Band> {
    let [_, oh, ow] = g.output;
    let columns = g.in_channels * g.kernel_len();
    let reach = (g.kernel[1] - 1) * g.dilation[1];
    let min_rows = (reach / g.stride[1]).max(1);
    let fewest = min_positions.div_ceil(ow.max(1)).max(min_rows);
    let rows = (tile_floats / (columns * ow).max(1))
        .max(fewest)
        .min(oh.max(1));
    let mut bands = Vec::new();
    for n in 0..g.batch {
        for depth in 0..g.output[0] {
            for (index, start) in (0..oh).step_by(rows).enumerate() {
                bands.push(Band {
                    n,
                    depth,
                    rows: (start, (start + rows).min(oh)),
                    index,
                });
            }
        }
    }
    bands
}

/// Adds the band's contribution to `dx`: its product `w^T * dy[band]` in `cols`, then each
/// row of it scattered to the positions it reaches; `by_channel`: split into ranges of input
/// channels, each multiplied and scattered by one task (all workers on one band), otherwise
/// on this thread.
///
/// # Safety
/// `out` must point to the `dx` buffer of `g`, and no other thread may write the `dx` rows this
/// band reaches meanwhile.
unsafe fn band_product(
    g: &ConvGeometry,
    dy: &[f32],
    w: &[f32],
    band: Band,
    cols: &mut Scratch,
    out: &DisjointOut,
    by_channel: bool,
) {
    let positions = (band.rows.1 - band.rows.0) * g.output[2];
    let rows_per_channel = g.kernel_len() * positions;
    // Every value is written by the product (no read), so a reused buffer needs no clearing.
    cols.resize(g.in_channels * rows_per_channel);
    if !by_channel {
        let channels = 0..g.in_channels;
        channel_product(g, dy, w, band, channels.clone(), cols);
        // SAFETY: forwarded from the caller.
        unsafe { scatter(g, band, cols, out, channels) };
        return;
    }
    let workers = rayon::current_num_threads().max(1);
    let parts = (TASKS_PER_WORKER * workers).min(g.in_channels);
    let at = DisjointOut::new(cols);
    crate::kernels::conv::few_tiles::channel_ranges(g.in_channels, parts)
        .into_par_iter()
        .for_each(|(c0, c1)| {
            // SAFETY: these channels' rows of the product, which only this task uses.
            let rows = unsafe { at.slice(c0 * rows_per_channel, (c1 - c0) * rows_per_channel) };
            channel_product(g, dy, w, band, c0..c1, rows);
            // SAFETY: forwarded from the caller; channels write disjoint parts of `dx`.
            unsafe { scatter(g, band, rows, out, c0..c1) };
        });
}

/// Tasks per worker when one band's channels are shared out (the products of small maps'
/// layers are few and wide: split finely, they still share out evenly).
const TASKS_PER_WORKER: usize = 8;

/// The product rows of input channels `channels`: `rows = w^T[channels] * dy[band]`
/// (`|channels|·K` rows of the band's positions).
fn channel_product(
    g: &ConvGeometry,
    dy: &[f32],
    w: &[f32],
    band: Band,
    channels: std::ops::Range<usize>,
    rows: &mut [f32],
) {
    let [_, _, ow] = g.output;
    let positions = (band.rows.1 - band.rows.0) * ow;
    let columns = g.in_channels * g.kernel_len();
    let first_row = channels.start * g.kernel_len();
    let row_count = channels.len() * g.kernel_len();
    assert_eq!(rows.len(), row_count * positions, "product rows");
    let out_len = g.output_len();
    let first = band.depth * g.output[1] * ow + band.rows.0 * ow;
    let dy_band = &dy[band.n * g.out_channels * out_len + first..];
    // SAFETY: `rows` is `row_count` rows of `positions` values; `w` read transposed from row
    // `first_row` is `row_count x Co` with column stride `columns`; `dy_band` holds Co rows of
    // `positions` values `out_len` apart.
    unsafe {
        multiply(
            (row_count, positions, g.out_channels),
            Strided::rows(rows.as_mut_ptr(), positions),
            Update::Overwrite,
            Strided::transposed(w.as_ptr().add(first_row), columns),
            Strided::rows(dy_band.as_ptr(), out_len),
            gemm::Parallelism::None,
        );
    }
}

multiversioned! {
    /// Adds each row `(ci, k)` of the band's product, for the channels `ci` in `channels` (`cols`
    /// holds their rows, from `channels.start`'s), to the `dx` positions it reaches. Compiled for
    /// the widest vector unit (a stride-2 row's additions interleave vector lanes).
    ///
    /// # Safety
    /// As [`band_product`], for these channels.
    unsafe fn scatter(
        g: &ConvGeometry,
        band: Band,
        cols: &[f32],
        out: &DisjointOut,
        channels: std::ops::Range<usize>,
    ) / scatter_plain {
        let [_, ih, iw] = g.input;
        let [_, _, ow] = g.output;
        let [_, kh, kw] = g.kernel;
        let [_, sh, sw] = g.stride;
        let [_, ph, pw] = g.padding;
        let [_, dh, dw] = g.dilation;
        let positions = (band.rows.1 - band.rows.0) * ow;
        let plane = ih * iw;
        for ci in channels.clone() {
            let channel = ((band.n * g.in_channels + ci) * g.input[0] + band.depth) * plane;
            for ky in 0..kh {
                for kx in 0..kw {
                    let k = ky * kw + kx;
                    let row = (ci - channels.start) * g.kernel_len() + k;
                    let product = &cols[row * positions..][..positions];
                    let shift = (kx * dw) as isize - pw as isize;
                    let (lo, hi) = reached(shift, sw, ow, iw);
                    if lo >= hi {
                        continue;
                    }
                    for oy in band.rows.0..band.rows.1 {
                        let iy = (oy * sh + ky * dh) as isize - ph as isize;
                        if iy < 0 || iy >= ih as isize {
                            continue;
                        }
                        let src = &product[(oy - band.rows.0) * ow..][lo..hi];
                        let start = (lo * sw) as isize + shift;
                        let len = (hi - lo - 1) * sw + 1;
                        // SAFETY: `start .. start + len` lies in row `iy` of this channel (from
                        // `reached`), which the caller lets this band write.
                        let dst = unsafe { out.slice(channel + iy as usize * iw + start as usize, len) };
                        add_strided(dst, src, sw);
                    }
                }
            }
        }
    }
}

/// The output columns `[lo, hi)` whose input column `ox * stride + shift` lies in `[0, iw)`.
fn reached(shift: isize, stride: usize, ow: usize, iw: usize) -> (usize, usize) {
    let s = stride as isize;
    let lo = if shift >= 0 { 0 } else { (-shift + s - 1) / s };
    let last = iw as isize - 1 - shift;
    let hi = if last < 0 {
        0
    } else {
        (last / s + 1).min(ow as isize)
    };
    (lo as usize, (hi as usize).max(lo as usize))
}

/// `dst[i * stride] += src[i]`, with the common strides as their own loops.
#[inline(always)]
fn add_strided(dst: &mut [f32], src: &[f32], stride: usize) {
    match stride {
        1 => dst.iter_mut().zip(src).for_each(|(d, s)| *d += s),
        2 => add_every_second(dst, src),
        _ => dst
            .iter_mut()
            .step_by(stride)
            .zip(src)
            .for_each(|(d, s)| *d += s),
    }
}

/// `dst[2 * i] += src[i]`, where `dst` holds `2 * src.len() - 1` values: as whole pairs
/// `[a + s, b + 0.0]`, which the compiler turns into vector shuffles, additions and
/// full-width stores. (Written back unchanged, `b` is a store the compiler leaves out, and the
/// stores to every second value become a scatter, one value at a time. Adding `+0.0` changes
/// nothing but a `-0.0` into `0.0`.)
#[inline(always)]
fn add_every_second(dst: &mut [f32], src: &[f32]) {
    let Some((last, body)) = src.split_last() else {
        return;
    };
    let (pairs, _) = dst.as_chunks_mut::<2>();
    for (pair, s) in pairs.iter_mut().zip(body) {
        *pair = [pair[0] + s, pair[1] + 0.0];
    }
    dst[2 * body.len()] += last;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_support::{assert_matches, at_thread_counts, geometry_2d, values};

    /// The definition, one term at a time in f64.
    fn naive(g: &ConvGeometry, dy: &[f32], w: &[f32]) -> Vec<f32> {
        let [_, ih, iw] = g.input;
        let [od, oh, ow] = g.output;
        let [_, kh, kw] = g.kernel;
        let mut dx = vec![0.0f64; g.batch * g.in_channels * g.input_len()];
        for n in 0..g.batch {
            for co in 0..g.out_channels {
                for z in 0..od {
                    for oy in 0..oh {
                        for ox in 0..ow {
                            let d = dy[(((n * g.out_channels + co) * od + z) * oh + oy) * ow + ox];
                            for ci in 0..g.in_channels {
                                for ky in 0..kh {
                                    for kx in 0..kw {
                                        let iy = (oy * g.stride[1] + ky * g.dilation[1]) as isize
                                            - g.padding[1] as isize;
                                        let ix = (ox * g.stride[2] + kx * g.dilation[2]) as isize
                                            - g.padding[2] as isize;
                                        if iy < 0
                                            || ix < 0
                                            || iy >= ih as isize
                                            || ix >= iw as isize
                                        {
                                            continue;
                                        }
                                        let wv = w[((co * g.in_channels + ci) * kh + ky) * kw + kx];
                                        let at = (((n * g.in_channels + ci) * od + z) * ih
                                            + iy as usize)
                                            * iw
                                            + ix as usize;
                                        dx[at] += d as f64 * wv as f64;
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        dx.into_iter().map(|v| v as f32).collect()
    }

    fn check(g: ConvGeometry, tile_floats: usize, min_positions: usize) {
        let dy = values(g.batch * g.out_channels * g.output_len(), 5);
        let w = values(g.weight_len(), 6);
        let slow = naive(&g, &dy, &w);
        at_thread_counts(|threads| {
            let fast = conv_adjoint_tiled(&g, &dy, &w, tile_floats, min_positions);
            let what = format!("{g:?} tiles of {tile_floats} on {threads} threads");
            assert_matches(&what, &fast, &slow);
        });
    }

    #[test]
    fn matches_the_definition() {
        for g in [
            // EDNet's strided layers: 3 x 3 and 1 x 1 convolutions at stride 2, 4 x 4
            // transposed convolutions at stride 2 (padding 1).
            geometry_2d(2, 3, 4, (16, 20), 3, 2, 1, 1),
            geometry_2d(1, 5, 3, (17, 21), 3, 2, 1, 1),
            geometry_2d(2, 4, 6, (16, 20), 1, 2, 0, 1),
            geometry_2d(1, 3, 5, (14, 18), 4, 2, 1, 1),
            // Odd strides, large kernels, dilation, and stride 1.
            geometry_2d(1, 2, 3, (19, 23), 7, 3, 3, 1),
            geometry_2d(2, 3, 2, (15, 16), 3, 2, 2, 2),
            geometry_2d(1, 3, 4, (9, 11), 3, 1, 1, 1),
        ] {
            // One band per image (a parallel product), bands of the fewest rows allowed (run
            // in parallel, two waves), and in between.
            for tile_floats in [TILE_FLOATS, 1, 200] {
                check(g.clone(), tile_floats, 1);
            }
        }
        // The default bands: six rows of 48 positions, run in parallel in two waves.
        let g = geometry_2d(1, 64, 8, (64, 96), 3, 2, 1, 1);
        assert_eq!(bands(&g, TILE_FLOATS, MIN_POSITIONS).len(), 6);
        check(g, TILE_FLOATS, MIN_POSITIONS);
    }

    #[test]
    fn depth_slices_are_independent() {
        let mut g = geometry_2d(2, 3, 4, (10, 12), 3, 2, 1, 1);
        g.input[0] = 3;
        g.output[0] = 3;
        assert!(applies(&g));
        let dy = values(g.batch * g.out_channels * g.output_len(), 7);
        let w = values(g.weight_len(), 8);
        let slow = naive(&g, &dy, &w);
        assert_matches("depth 3", &conv_adjoint_tiled(&g, &dy, &w, 1, 1), &slow);
    }

    #[test]
    fn is_the_adjoint_of_the_forward_convolution() {
        // <conv(x), dy> = <x, adjoint(dy)> for the forward kernel of this crate.
        let g = geometry_2d(2, 6, 5, (21, 26), 3, 2, 1, 1);
        let x = values(g.batch * g.in_channels * g.input_len(), 9);
        let dy = values(g.batch * g.out_channels * g.output_len(), 10);
        let w = values(g.weight_len(), 11);
        let y = crate::kernels::conv::forward::conv_forward(&g, &x, &w);
        let dx = conv_adjoint(&g, &dy, &w);
        let dot = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(p, q)| *p as f64 * *q as f64)
                .sum::<f64>()
        };
        let (left, right) = (dot(&y, &dy), dot(&x, &dx));
        assert!(
            (left - right).abs() <= 1e-4 * left.abs().max(1.0),
            "{left} vs {right}"
        );
    }

    #[test]
    fn bands_two_apart_reach_disjoint_rows() {
        for (k, s, p, d) in [
            (3, 2, 1, 1),
            (4, 2, 1, 1),
            (7, 3, 3, 1),
            (3, 2, 2, 2),
            (3, 1, 1, 1),
        ] {
            let g = geometry_2d(1, 4, 4, (40, 8), k, s, p, d);
            let bands = bands(&g, 1, 1);
            assert!(bands.len() > 2, "{k} {s} {p} {d}");
            let reach = |b: &Band| {
                let first = (b.rows.0 * s) as isize - p as isize;
                (
                    first,
                    first + ((b.rows.1 - b.rows.0 - 1) * s + (k - 1) * d) as isize,
                )
            };
            for pair in bands.windows(3) {
                let (a, c) = (reach(&pair[0]), reach(&pair[2]));
                assert!(a.1 < c.0, "{k} {s} {p} {d}: {a:?} and {c:?}");
            }
        }
    }

    #[test]
    fn reached_columns_stay_in_the_row() {
        for shift in -4isize..4 {
            for stride in 1..4 {
                for (ow, iw) in [(5, 10), (8, 8), (3, 1), (6, 20)] {
                    let (lo, hi) = reached(shift, stride, ow, iw);
                    for ox in 0..ow {
                        let ix = (ox * stride) as isize + shift;
                        let inside = ix >= 0 && ix < iw as isize;
                        assert_eq!(inside, (lo..hi).contains(&ox), "{shift} {stride} {ox}");
                    }
                }
            }
        }
    }

    #[test]
    fn strided_additions_match_a_loop() {
        for stride in 1..4 {
            for n in 1..40 {
                let src: Vec<f32> = (0..n).map(|i| i as f32 + 0.5).collect();
                let len = (n - 1) * stride + 1;
                let start: Vec<f32> = (0..len).map(|i| -(i as f32)).collect();
                let mut dst = start.clone();
                add_strided(&mut dst, &src, stride);
                for (i, (d, s)) in dst.iter().zip(&start).enumerate() {
                    let added = if i % stride == 0 {
                        src[i / stride]
                    } else {
                        0.0
                    };
                    assert_eq!(*d, s + added, "stride {stride}, {n} values, index {i}");
                }
            }
        }
    }
}
