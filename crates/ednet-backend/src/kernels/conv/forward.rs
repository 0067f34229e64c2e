//! Convolution forward as tiled im2col + one matrix product per tile (no layout conversion):
//! `y[n, :, tile] = w (Co x Ci*K) * cols(tile) (Ci*K x positions)`, written straight into the
//! output. Tiles run in parallel on the rayon pool when there are enough of them; otherwise the
//! matrix product itself is parallel. The same geometry conventions as
//! [`weight_grad`](crate::kernels::conv::weight_grad).

use rayon::prelude::*;

use crate::kernels::buffers::uninit::written_by;
use crate::kernels::buffers::{DisjointOut, Scratch};

use crate::kernels::conv::columns::with_columns;
use crate::kernels::conv::geometry::{ConvGeometry, TILE_FLOATS, Tile, tiles};
use crate::kernels::conv::product::{Strided, Update, multiply};

/// The output `[batch, out_channels, output...]` of convolving `x` (`[batch, in_channels,
/// input...]`) with `w` (`[out_channels, in_channels, kernel...]`), no bias; all contiguous.
/// 3 x 3 convolutions at stride 1 where Winograd's F(2 x 2, 3 x 3) runs faster
/// ([`crate::kernels::conv::winograd::use_for_forward`]) run as [`crate::kernels::conv::winograd::conv3x3`], 3-D ones that
/// unfold each depth slice once ([`crate::kernels::conv::depth_slices::applies`]) as
/// [`crate::kernels::conv::depth_slices::forward`].
pub fn conv_forward(geometry: &ConvGeometry, x: &[f32], w: &[f32]) -> Vec<f32> {
    conv_forward_with(geometry, x, w, true)
}

/// [`conv_forward`], with Winograd's F(4 x 4, 3 x 3) (2-D, and per depth slice for 3-D
/// kernels) only where `large_tiles`: training steps run F(2 x 2, 3 x 3) alone (its rounding,
/// not F(4 x 4)'s, is what the GPU step test's bound was measured with), inference the
/// faster large tiles.
pub fn conv_forward_with(
    geometry: &ConvGeometry,
    x: &[f32],
    w: &[f32],
    large_tiles: bool,
) -> Vec<f32> {
    use crate::kernels::conv::winograd::conv3x3_with;
    match forward_kernel(geometry, large_tiles) {
        ForwardKernel::Winograd(tiles) => conv3x3_with(geometry, x, w, tiles),
        ForwardKernel::DepthSlices => crate::kernels::conv::depth_slices::forward(geometry, x, w),
        ForwardKernel::DepthWinograd => {
            crate::kernels::conv::winograd::depth::conv3x3x3(geometry, x, w)
        }
        ForwardKernel::Im2col => im2col_forward(geometry, x, w),
    }
}

/// The kernel that computes a convolution's forward pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ForwardKernel {
    /// Winograd's minimal filtering with these tiles ([`crate::kernels::conv::winograd`]).
    Winograd(crate::kernels::conv::winograd::TileSize),
    /// 3-D kernels by depth slice ([`crate::kernels::conv::depth_slices`]).
    DepthSlices,
    /// 3-D kernels as F(4 x 4, 3 x 3) per depth slice, inference only
    /// ([`crate::kernels::conv::winograd::depth`]).
    DepthWinograd,
    /// im2col + matrix products by tile ([`im2col_forward`]; small maps split by channel).
    Im2col,
}

/// The kernel [`conv_forward_with`] runs on this geometry.
pub fn forward_kernel(geometry: &ConvGeometry, large_tiles: bool) -> ForwardKernel {
    use crate::kernels::conv::winograd::{TileSize, forward_tiles, small_tiles_fit};
    match forward_tiles(geometry) {
        Some(TileSize::Four) if large_tiles => ForwardKernel::Winograd(TileSize::Four),
        Some(TileSize::Four) if small_tiles_fit(geometry) => ForwardKernel::Winograd(TileSize::Two),
        Some(TileSize::Two) => ForwardKernel::Winograd(TileSize::Two),
        _ if large_tiles && crate::kernels::conv::winograd::depth::applies(geometry) => {
            ForwardKernel::DepthWinograd
        }
        _ if crate::kernels::conv::depth_slices::applies(geometry) => ForwardKernel::DepthSlices,
        _ => ForwardKernel::Im2col,
    }
}

/// [`conv_forward`] as im2col + GEMM, whatever the geometry.
pub fn im2col_forward(geometry: &ConvGeometry, x: &[f32], w: &[f32]) -> Vec<f32> {
    forward_tiled(geometry, x, w, TILE_FLOATS)
}

/// [`conv_forward`] with unfolded tiles of at most about `tile_floats` values.
pub(in crate::kernels) fn forward_tiled(
    g: &ConvGeometry,
    x: &[f32],
    w: &[f32],
    tile_floats: usize,
) -> Vec<f32> {
    assert_eq!(x.len(), g.batch * g.in_channels * g.input_len(), "x size");
    assert_eq!(w.len(), g.weight_len(), "weight size");
    let len = g.batch * g.out_channels * g.output_len();
    let tiles = tiles(g, tile_floats);
    let workers = rayon::current_num_threads().max(1);
    // Not zeroed: the tiles cover every output position, and each product overwrites its part.
    let write = |y: &mut [std::mem::MaybeUninit<f32>]| {
        let out = DisjointOut::uninit(y);
        if crate::kernels::conv::few_tiles::applies(g, &tiles) {
            // SAFETY: `out` is the output of `g`, written only here.
            unsafe { crate::kernels::conv::few_tiles::forward(g, x, w, &tiles, &out) };
        } else if tiles.len() < 2 * workers {
            with_columns(|cols| {
                for tile in &tiles {
                    // SAFETY: one tile at a time writes its own part of `y`.
                    unsafe {
                        tile_product(g, x, w, *tile, cols, &out, gemm::Parallelism::Rayon(0))
                    };
                }
            });
        } else {
            tiles.par_iter().for_each(|tile| {
                // SAFETY: tiles cover disjoint output positions, so each writes a disjoint part.
                with_columns(|cols| unsafe {
                    tile_product(g, x, w, *tile, cols, &out, gemm::Parallelism::None)
                });
            });
        }
    };
    // SAFETY: every element is written by exactly one tile's product.
    unsafe { written_by(len, write) }
}

/// Writes `w * cols(tile)` into the tile's output positions of every output channel.
///
/// # Safety
/// `out` must point to the output buffer of `g`, and no other thread may write the same tile.
unsafe fn tile_product(
    g: &ConvGeometry,
    x: &[f32],
    w: &[f32],
    tile: Tile,
    cols: &mut Scratch,
    out: &DisjointOut,
    parallelism: gemm::Parallelism,
) {
    let positions = tile.positions();
    let columns = g.in_channels * g.kernel_len();
    let (cols, cols_stride) = crate::kernels::conv::columns::columns(g, x, tile, cols);
    let out_len = g.output_len();
    let offset = tile.n * g.out_channels * out_len + tile.first(g);
    // SAFETY: `out + offset` starts Co rows of `positions` values `out_len` apart inside the
    // output; `w` is Co x columns row-major; `cols` holds columns rows of
    // `positions` values `cols_stride` apart.
    unsafe {
        multiply(
            (g.out_channels, positions, columns),
            Strided::rows(
                out.rows(offset, g.out_channels, positions, out_len),
                out_len,
            ),
            Update::Overwrite,
            Strided::rows(w.as_ptr(), columns),
            Strided::rows(cols, cols_stride),
            parallelism,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_support::{
        assert_matches, at_thread_counts, geometry_2d, geometry_3d, naive_forward as naive, values,
    };

    fn check(g: ConvGeometry, tile_floats: usize) {
        let x = values(g.batch * g.in_channels * g.input_len(), 3);
        let w = values(g.weight_len(), 4);
        let slow = naive(&g, &x, &w);
        at_thread_counts(|threads| {
            let fast = forward_tiled(&g, &x, &w, tile_floats);
            assert_matches(&format!("{g:?} on {threads} threads"), &fast, &slow);
        });
    }

    #[test]
    fn matches_the_definition() {
        for (tile_floats, g) in [
            (TILE_FLOATS, geometry_2d(2, 3, 4, (9, 11), 3, 1, 1, 1)),
            (TILE_FLOATS, geometry_2d(1, 5, 3, (12, 10), 3, 2, 1, 1)),
            (TILE_FLOATS, geometry_2d(2, 3, 6, (19, 23), 7, 2, 3, 1)),
            (TILE_FLOATS, geometry_2d(1, 4, 2, (11, 14), 3, 1, 2, 2)),
            (TILE_FLOATS, geometry_2d(2, 6, 5, (8, 8), 1, 1, 0, 1)),
            // Many small tiles, run in parallel, with a short last one.
            (27 * 13, geometry_2d(3, 3, 4, (40, 13), 3, 1, 1, 1)),
            (1, geometry_2d(1, 2, 3, (9, 9), 3, 2, 1, 1)),
            // 1 x 1 kernels read the input in place, also by tiles of a few rows; strided or
            // padded ones are unfolded.
            (6 * 8 * 2, geometry_2d(2, 6, 5, (8, 8), 1, 1, 0, 1)),
            (TILE_FLOATS, geometry_2d(1, 3, 4, (9, 7), 1, 2, 0, 1)),
            (TILE_FLOATS, geometry_2d(1, 3, 4, (5, 6), 1, 1, 1, 1)),
        ] {
            check(g, tile_floats);
        }
        check(geometry_3d(), TILE_FLOATS);
    }
}
