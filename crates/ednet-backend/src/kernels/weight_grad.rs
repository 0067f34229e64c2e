//! Convolution weight gradients as one matrix product per tile of output positions.
//!
//! For a convolution `y = conv(x, w)` (no groups) the weight gradient is
//! `dw[co, ci, k] = sum over n and output positions p of dy[n, co, p] * x[n, ci, src(p, k)]`,
//! where `src(p, k) = p * stride - padding + k * dilation` per spatial axis. Written as matrices,
//! `dw (Co x Ci*K) = dy (Co x P) * cols (P x Ci*K)` with `cols` the unfolded input ("im2col").
//! The output positions are cut into tiles (ranges of positions, which may start and end inside
//! a row); each tile's columns are unfolded into a small buffer and multiplied into an
//! accumulator. Tiles run in parallel on the rayon pool, one
//! accumulator per worker, summed at the end.
//!
//! Every spatial shape is handled as 3-D (depth, height, width): 2-D convolutions have depth 1.

use rayon::prelude::*;

use super::shared::multiversioned;
use super::uninit::written_by;

/// Largest unfolded tile, in floats (256 KB; a tile is at least one output row, up to about
/// 1.5 MB for EDNet's full-resolution layers). Tiles that stay in a core's L2 cache between
/// being unfolded and being packed by the matrix product measured 5-15 % faster per training
/// step and inference than 8 MB tiles, with 5-15 % less peak memory.
pub(super) const TILE_FLOATS: usize = 1 << 16;

/// Shape and hyper-parameters of one convolution, spatial axes as (depth, height, width).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConvGeometry {
    /// Batch size.
    pub batch: usize,
    /// Channels of the unfolded tensor (`x` for a convolution).
    pub in_channels: usize,
    /// Channels of the gradient tensor (`dy` for a convolution).
    pub out_channels: usize,
    /// Spatial size of the unfolded tensor.
    pub input: [usize; 3],
    /// Spatial size of the gradient tensor.
    pub output: [usize; 3],
    /// Kernel size.
    pub kernel: [usize; 3],
    /// Stride.
    pub stride: [usize; 3],
    /// Padding before the first element on each axis (trailing padding needs no special case:
    /// positions past the end read zeros).
    pub padding: [usize; 3],
    /// Dilation.
    pub dilation: [usize; 3],
}

impl ConvGeometry {
    pub(super) fn kernel_len(&self) -> usize {
        self.kernel.iter().product()
    }

    pub(super) fn input_len(&self) -> usize {
        self.input.iter().product()
    }

    pub(super) fn output_len(&self) -> usize {
        self.output.iter().product()
    }

    /// Number of elements of the weight gradient: `out_channels * in_channels * kernel`.
    pub fn weight_len(&self) -> usize {
        self.out_channels * self.in_channels * self.kernel_len()
    }
}

thread_local! {
    /// Each thread's unfolding buffer, kept between calls so that it is neither reallocated
    /// nor zero-filled again for every layer.
    static COLUMNS: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Runs `f` with this thread's unfolding buffer (a fresh one if it is already in use, as when
/// a thread waiting inside a parallel matrix product picks up another layer's work).
pub(super) fn with_columns<R>(f: impl FnOnce(&mut Vec<f32>) -> R) -> R {
    COLUMNS.with(|cell| match cell.try_borrow_mut() {
        Ok(mut cols) => f(&mut cols),
        Err(_) => f(&mut Vec::new()),
    })
}

/// One tile: batch item, output depth index and a range of positions in that depth's output
/// plane (row-major, so a range may start and end inside a row).
#[derive(Debug, Clone, Copy)]
pub(super) struct Tile {
    pub(super) n: usize,
    pub(super) depth: usize,
    pub(super) range: (usize, usize),
}

impl Tile {
    /// Number of output positions in the tile.
    pub(super) fn positions(&self) -> usize {
        self.range.1 - self.range.0
    }

    /// Index of the tile's first output position within one output channel.
    pub(super) fn first(&self, g: &ConvGeometry) -> usize {
        self.depth * g.output[1] * g.output[2] + self.range.0
    }
}

/// Positions per tile are a multiple of this (the matrix product's widest register block, so
/// that no tile ends in a narrow, slower block), except for a plane's last tile.
const POSITION_BLOCK: usize = 64;

/// The output positions cut into tiles whose unfolded columns hold at most about `tile_floats`
/// values, or one output row when a row holds more (shorter rows are slower to unfold), rounded
/// up to whole [`POSITION_BLOCK`]s.
pub(super) fn tiles(g: &ConvGeometry, tile_floats: usize) -> Vec<Tile> {
    let columns = g.in_channels * g.kernel_len();
    let plane = g.output[1] * g.output[2];
    let budget = (tile_floats / columns.max(1)).max(g.output[2]);
    let per_tile = budget
        .div_ceil(POSITION_BLOCK)
        .saturating_mul(POSITION_BLOCK)
        .min(plane.max(1));
    let mut tiles = Vec::new();
    for n in 0..g.batch {
        for depth in 0..g.output[0] {
            for start in (0..plane).step_by(per_tile) {
                tiles.push(Tile {
                    n,
                    depth,
                    range: (start, (start + per_tile).min(plane)),
                });
            }
        }
    }
    tiles
}

/// The weight gradient `dw` (layout `[out_channels, in_channels, kd, kh, kw]`) of a convolution
/// whose input is `x` (`[batch, in_channels, input...]`) and whose output gradient is `dy`
/// (`[batch, out_channels, output...]`), both contiguous.
/// 3 x 3 convolutions at stride 1 where Winograd's F(2 x 2, 3 x 3) measured faster
/// ([`super::winograd::use_for_weight_grad`]) run as
/// [`super::winograd::conv3x3_weight_grad`], 3-D ones that unfold each depth slice once
/// ([`super::depth_slices::applies`]) as [`super::depth_slices::weight_grad`].
pub fn conv_weight_grad(geometry: &ConvGeometry, x: &[f32], dy: &[f32]) -> Vec<f32> {
    if super::winograd::use_for_weight_grad(geometry) {
        return super::winograd::conv3x3_weight_grad(geometry, x, dy);
    }
    if super::depth_slices::applies(geometry) {
        return super::depth_slices::weight_grad(geometry, x, dy);
    }
    im2col_weight_grad(geometry, x, dy)
}

/// [`conv_weight_grad`] as im2col + GEMM, whatever the geometry.
pub fn im2col_weight_grad(geometry: &ConvGeometry, x: &[f32], dy: &[f32]) -> Vec<f32> {
    weight_grad_tiled(geometry, x, dy, TILE_FLOATS)
}

/// [`conv_weight_grad`] with unfolded tiles of at most about `tile_floats` values.
pub(super) fn weight_grad_tiled(
    g: &ConvGeometry,
    x: &[f32],
    dy: &[f32],
    tile_floats: usize,
) -> Vec<f32> {
    assert_eq!(x.len(), g.batch * g.in_channels * g.input_len(), "x size");
    assert_eq!(
        dy.len(),
        g.batch * g.out_channels * g.output_len(),
        "dy size"
    );
    let tiles = tiles(g, tile_floats);
    let workers = rayon::current_num_threads().max(1);
    if super::few_tiles::applies_to_weight_grad(g, &tiles) {
        return super::few_tiles::weight_grad(g, x, dy, &tiles);
    }
    if tiles.len() < 2 * workers {
        // Few, large tiles (low resolution, many channels): one accumulator, and the matrix
        // product itself runs on all workers.
        return sum_of_tiles(g, x, dy, &tiles, gemm::Parallelism::Rayon(0));
    }
    let per_worker = tiles.len().div_ceil(workers);
    let partial: Vec<Vec<f32>> = tiles
        .par_chunks(per_worker)
        .map(|chunk| sum_of_tiles(g, x, dy, chunk, gemm::Parallelism::None))
        .collect();
    sum_in_order(partial, g.weight_len())
}

/// The partial sums added up in their order (so that the result does not depend on which
/// worker finished first), each addition in parallel; zeros of `len` when there are none.
pub(super) fn sum_in_order(partial: Vec<Vec<f32>>, len: usize) -> Vec<f32> {
    let mut partial = partial.into_iter();
    let mut total = partial.next().unwrap_or_else(|| vec![0.0; len]);
    for part in partial {
        total
            .par_chunks_mut(SUM_CHUNK)
            .zip(part.par_chunks(SUM_CHUNK))
            .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(a, b)| *a += b));
    }
    total
}

/// Values per parallel task when partial gradients are summed.
const SUM_CHUNK: usize = 1 << 16;

/// The sum of the tiles' contributions in a fresh accumulator (`Co x Ci*K`, row-major): the
/// first tile's product initialises it (no zero-filling), the others add to it.
fn sum_of_tiles(
    g: &ConvGeometry,
    x: &[f32],
    dy: &[f32],
    tiles: &[Tile],
    parallelism: gemm::Parallelism,
) -> Vec<f32> {
    let len = g.weight_len();
    let Some((first, rest)) = tiles.split_first() else {
        return vec![0.0; len];
    };
    let write = |acc: &mut [std::mem::MaybeUninit<f32>]| {
        let out = acc.as_mut_ptr().cast::<f32>();
        with_columns(|cols| {
            // SAFETY: `out` holds `len` values; the first product writes every one of them
            // without reading any, the later ones read what the first wrote.
            unsafe {
                accumulate_tile(g, x, dy, *first, cols, out, false, parallelism);
                for tile in rest {
                    accumulate_tile(g, x, dy, *tile, cols, out, true, parallelism);
                }
            }
        });
    };
    // SAFETY: every value is written by the first tile's product.
    unsafe { written_by(len, write) }
}

/// Adds one tile's contribution `dy[:, tile] * cols(tile)` to `acc` (`Co x Ci*K`, row-major),
/// or writes it there when `add` is false.
///
/// # Safety
/// `acc` must point to `g.weight_len()` writable values, initialised when `add` is true, that
/// no other thread uses meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn accumulate_tile(
    g: &ConvGeometry,
    x: &[f32],
    dy: &[f32],
    tile: Tile,
    cols: &mut Vec<f32>,
    acc: *mut f32,
    add: bool,
    parallelism: gemm::Parallelism,
) {
    let positions = tile.positions();
    let columns = g.in_channels * g.kernel_len();
    let (cols, cols_stride) = self::columns(g, x, tile, cols);
    let out_len = g.output_len();
    let first = tile.first(g);
    let dy_tile = &dy[tile.n * g.out_channels * out_len + first..];
    // SAFETY: dimensions and strides describe in-bounds views: `acc` is Co x columns row-major,
    // `dy_tile` holds Co rows of `positions` values `out_len` apart, `cols` holds columns rows
    // of `positions` values `cols_stride` apart (read transposed).
    unsafe {
        gemm::gemm(
            g.out_channels,
            columns,
            positions,
            acc,
            1,
            columns as isize,
            add,
            dy_tile.as_ptr(),
            1,
            out_len as isize,
            cols,
            cols_stride,
            1,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// The tile's unfolded columns as a matrix of `Ci*K` rows of the tile's positions: a pointer
/// to its first value and its row stride. A 1 x 1 convolution at stride 1 without padding reads
/// `x` where it lies (each channel's positions are contiguous); others are unfolded into `cols`.
/// The pointer is valid while `x` and `cols` are.
pub(super) fn columns(
    g: &ConvGeometry,
    x: &[f32],
    tile: Tile,
    cols: &mut Vec<f32>,
) -> (*const f32, isize) {
    let pointwise = g.kernel == [1, 1, 1] && g.stride == [1, 1, 1] && g.padding == [0, 0, 0];
    if pointwise && g.input == g.output {
        let start = tile.n * g.in_channels * g.input_len() + tile.first(g);
        return (x[start..].as_ptr(), g.input_len() as isize);
    }
    unfold_tile(g, x, tile, cols);
    (cols.as_ptr(), tile.positions() as isize)
}

/// Fills `cols` (resized to `Ci*K` rows of the tile's positions) with the input values each
/// output position of the tile reads, zeros where the kernel falls into the padding.
pub(super) fn unfold_tile(g: &ConvGeometry, x: &[f32], tile: Tile, cols: &mut Vec<f32>) {
    // Every element is written by `unfold_into`, so a reused buffer needs no clearing.
    cols.resize(g.in_channels * g.kernel_len() * tile.positions(), 0.0);
    // SAFETY: no contract beyond the slices' bounds, which are checked.
    unsafe { unfold_into(g, x, tile, cols) }
}

multiversioned! {
    /// The copies of [`unfold_tile`] into `cols`, which holds exactly the tile's rows. Compiled
    /// for the widest vector unit: a strided convolution's rows are deinterleaved and short
    /// rows moved a vector at a time (the copies took about 4 % of a training step as SSE2).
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
        unsafe { super::short_copy::zero_short(out.as_mut_ptr(), out.len()) }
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
        unsafe { super::short_copy::copy_short(src.as_ptr(), out.as_mut_ptr(), out.len()) }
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
    use crate::kernels::test_support::{
        assert_matches, geometry_2d, geometry_3d, naive_weight_grad as naive, values,
    };

    fn check(g: ConvGeometry) {
        check_tiled(g, TILE_FLOATS)
    }

    fn check_tiled(g: ConvGeometry, tile_floats: usize) {
        let x = values(g.batch * g.in_channels * g.input_len(), 1);
        let dy = values(g.batch * g.out_channels * g.output_len(), 2);
        let fast = weight_grad_tiled(&g, &x, &dy, tile_floats);
        let slow = naive(&g, &x, &dy);
        assert_matches(&format!("{g:?}"), &fast, &slow);
    }

    #[test]
    fn matches_the_definition_for_2d_convolutions() {
        check(geometry_2d(1, 3, 4, (9, 11), 3, 1, 1, 1));
        check(geometry_2d(2, 5, 3, (12, 10), 3, 2, 1, 1));
        check(geometry_2d(1, 4, 6, (13, 17), 7, 2, 3, 1));
        check(geometry_2d(2, 3, 2, (10, 12), 3, 1, 2, 2));
        check(geometry_2d(1, 6, 5, (8, 8), 1, 1, 0, 1));
        check(geometry_2d(2, 2, 3, (11, 9), 4, 2, 1, 1));
    }

    #[test]
    fn matches_the_definition_for_3d_convolutions() {
        let g = geometry_3d();
        check(g.clone());
        check(ConvGeometry {
            output: [3, 3, 4],
            stride: [2, 2, 2],
            ..g
        });
    }

    #[test]
    fn row_spans_cover_a_range_row_by_row() {
        let spans: Vec<_> = row_spans((7, 23), 5).collect();
        assert_eq!(spans, [(1, (2, 5)), (2, (0, 5)), (3, (0, 5)), (4, (0, 3))]);
        assert_eq!(row_spans((5, 10), 5).collect::<Vec<_>>(), [(1, (0, 5))]);
        assert_eq!(row_spans((3, 3), 5).count(), 0);
    }

    #[test]
    fn tiles_are_whole_position_blocks_covering_every_plane() {
        // 36 columns, a budget of 150 positions (more than a row of 30).
        let g = geometry_2d(2, 4, 3, (20, 30), 3, 1, 1, 1);
        let tiles = tiles(&g, 36 * 150);
        let plane = 20 * 30;
        for (n, depth) in [(0, 0), (1, 0)] {
            let mut mine: Vec<_> = tiles
                .iter()
                .filter(|t| (t.n, t.depth) == (n, depth))
                .collect();
            mine.sort_by_key(|t| t.range.0);
            assert_eq!(mine.first().unwrap().range.0, 0);
            assert_eq!(mine.last().unwrap().range.1, plane);
            for pair in mine.windows(2) {
                assert_eq!(pair[0].range.1, pair[1].range.0, "contiguous");
                assert_eq!(pair[0].positions(), 192, "150 rounded up to whole blocks");
            }
        }
    }

    #[test]
    fn many_tiles_and_workers_sum_to_the_same_result() {
        // Tiles of 64-128 positions that start and end inside rows, summed by several workers,
        // including a last tile shorter than the others; strided too.
        check_tiled(geometry_2d(3, 2, 3, (40, 33), 3, 1, 1, 1), 18 * 33 * 3);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        pool.install(|| check_tiled(geometry_2d(2, 3, 2, (31, 20), 3, 2, 1, 1), 27 * 10));
        check_tiled(geometry_2d(1, 2, 2, (9, 9), 3, 1, 1, 1), 1);
        // 1 x 1 kernels, read in place, by many tiles over three workers.
        pool.install(|| check_tiled(geometry_2d(2, 6, 5, (11, 8), 1, 1, 0, 1), 6 * 8 * 2));
        check_tiled(geometry_2d(1, 3, 4, (9, 7), 1, 2, 0, 1), 1);
    }

    #[test]
    fn the_result_is_the_same_bits_every_time() {
        let g = geometry_2d(4, 3, 5, (30, 17), 3, 1, 1, 1);
        let x = values(g.batch * g.in_channels * g.input_len(), 5);
        let dy = values(g.batch * g.out_channels * g.output_len(), 6);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let run = || pool.install(|| weight_grad_tiled(&g, &x, &dy, 27 * 17));
        let first = run();
        for _ in 0..5 {
            assert!(
                run()
                    .iter()
                    .zip(&first)
                    .all(|(a, b)| a.to_bits() == b.to_bits())
            );
        }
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
