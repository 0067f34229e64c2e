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

use super::columns::{columns, with_columns};
use super::geometry::{ConvGeometry, TILE_FLOATS, Tile, tiles};
use super::product::{Strided, Update, multiply};
use crate::kernels::buffers::uninit::written_by;
use crate::kernels::buffers::{Scratch, sum_in_order};

/// The weight gradient `dw` (layout `[out_channels, in_channels, kd, kh, kw]`) of a convolution
/// whose input is `x` (`[batch, in_channels, input...]`) and whose output gradient is `dy`
/// (`[batch, out_channels, output...]`), both contiguous.
/// 3 x 3 convolutions at stride 1 where Winograd's F(2 x 2, 3 x 3) runs faster
/// ([`crate::kernels::conv::winograd::small_grad_tiles_fit`]) run as it (training steps keep
/// F(2 x 2, 3 x 3); see [`crate::kernels::conv::forward::conv_forward_with`]), 3-D ones that
/// unfold each depth slice once ([`crate::kernels::conv::depth_slices::applies`]) as
/// [`crate::kernels::conv::depth_slices::weight_grad`].
pub fn conv_weight_grad(geometry: &ConvGeometry, x: &[f32], dy: &[f32]) -> Vec<f32> {
    use crate::kernels::conv::winograd::{TileSize, small_grad_tiles_fit, weight_grad_with};
    if small_grad_tiles_fit(geometry) {
        return weight_grad_with(geometry, x, dy, TileSize::Two);
    }
    if crate::kernels::conv::depth_slices::applies(geometry) {
        return crate::kernels::conv::depth_slices::weight_grad(geometry, x, dy);
    }
    im2col_weight_grad(geometry, x, dy)
}

/// [`conv_weight_grad`] as im2col + GEMM, whatever the geometry.
pub fn im2col_weight_grad(geometry: &ConvGeometry, x: &[f32], dy: &[f32]) -> Vec<f32> {
    weight_grad_tiled(geometry, x, dy, TILE_FLOATS)
}

/// [`conv_weight_grad`] with unfolded tiles of at most about `tile_floats` values.
pub(in crate::kernels) fn weight_grad_tiled(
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
    if crate::kernels::conv::few_tiles::applies_to_weight_grad(g, &tiles) {
        return crate::kernels::conv::few_tiles::weight_grad(g, x, dy, &tiles);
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
                accumulate_tile(g, x, dy, *first, cols, out, Update::Overwrite, parallelism);
                for tile in rest {
                    accumulate_tile(g, x, dy, *tile, cols, out, Update::Add, parallelism);
                }
            }
        });
    };
    // SAFETY: every value is written by the first tile's product.
    unsafe { written_by(len, write) }
}

/// Adds one tile's contribution `dy[:, tile] * cols(tile)` to `acc` (`Co x Ci*K`, row-major),
/// or writes it there ([`Update::Overwrite`]).
///
/// # Safety
/// `acc` must point to `g.weight_len()` writable values, initialised for [`Update::Add`], that
/// no other thread uses meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn accumulate_tile(
    g: &ConvGeometry,
    x: &[f32],
    dy: &[f32],
    tile: Tile,
    cols: &mut Scratch,
    acc: *mut f32,
    update: Update,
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
        multiply(
            (g.out_channels, columns, positions),
            Strided::rows(acc, columns),
            update,
            Strided::rows(dy_tile.as_ptr(), out_len),
            Strided::transposed(cols, cols_stride),
            parallelism,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_support::{
        assert_matches, at_thread_counts, geometry_2d, geometry_3d, naive_weight_grad as naive,
        values,
    };

    fn check(g: ConvGeometry) {
        check_tiled(g, TILE_FLOATS)
    }

    fn check_tiled(g: ConvGeometry, tile_floats: usize) {
        let x = values(g.batch * g.in_channels * g.input_len(), 1);
        let dy = values(g.batch * g.out_channels * g.output_len(), 2);
        let slow = naive(&g, &x, &dy);
        at_thread_counts(|threads| {
            let fast = weight_grad_tiled(&g, &x, &dy, tile_floats);
            assert_matches(&format!("{g:?} on {threads} threads"), &fast, &slow);
        });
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
}
