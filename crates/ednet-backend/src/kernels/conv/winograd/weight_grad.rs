//! The weight gradient: `dU[ξ] = dM[ξ] · V[ξ]ᵀ` summed over every tile, then `dg = Gᵀ dU G`,
//! with `dM = A dY Aᵀ` the gradient of each output tile's products.

use rayon::prelude::*;

use super::algorithm::{Algorithm, F2, TileSize};
use super::chunks::{WIDTH, multiversioned};
use super::f4::F4;
use super::{
    Block, DisjointOut, PRODUCT_FLOATS, TAPS, Tiling, blocks, for_tile_ranges, sweeps,
    whole_item_block,
};
use crate::kernels::conv::geometry::ConvGeometry;
use crate::kernels::conv::product::{Strided, Update, multiply};

/// The weight gradient (`[out_channels, in_channels, 3, 3]`) of the 3 x 3, stride-1
/// convolution of `x` (`[batch, in_channels, ih, iw]`) whose output gradient is `dy`
/// (`[batch, out_channels, oh, ow]`), both contiguous. Any channel count and size:
/// [`super::use_for_weight_grad`] says when this is faster than im2col. Runs the tiles of
/// [`super::weight_grad_tiles`] (F(2 x 2, 3 x 3) where it names none).
pub fn conv3x3_weight_grad(g: &ConvGeometry, x: &[f32], dy: &[f32]) -> Vec<f32> {
    weight_grad_with(
        g,
        x,
        dy,
        super::weight_grad_tiles(g).unwrap_or(TileSize::Two),
    )
}

/// [`conv3x3_weight_grad`] with the given tiles.
pub fn weight_grad_with(g: &ConvGeometry, x: &[f32], dy: &[f32], tiles: TileSize) -> Vec<f32> {
    match tiles {
        TileSize::Two => weight_grad_blocked::<F2>(g, x, dy, tiles_per_block::<F2>(g)),
        TileSize::Four => weight_grad_blocked::<F4>(g, x, dy, tiles_per_block::<F4>(g)),
    }
}

/// The weight gradient's blocks: the products' depth is the block's tiles, so blocks are
/// wider than the forward's, and each pass over the accumulator does more work.
fn tiles_per_block<A: Algorithm>(g: &ConvGeometry) -> usize {
    let channels = g.in_channels.max(g.out_channels);
    let floats = 4 * PRODUCT_FLOATS * TAPS / A::TAPS;
    whole_item_block(g, A::SIDE).unwrap_or((floats / channels).clamp(64, 1024))
}

/// [`conv3x3_weight_grad`] with algorithm `A` and blocks of at most `per_block` tiles.
fn weight_grad_blocked<A: Algorithm>(
    g: &ConvGeometry,
    x: &[f32],
    dy: &[f32],
    per_block: usize,
) -> Vec<f32> {
    assert_eq!(x.len(), g.batch * g.in_channels * g.input_len(), "x size");
    assert_eq!(
        dy.len(),
        g.batch * g.out_channels * g.output_len(),
        "dy size"
    );
    assert_eq!(g.kernel, [1, 3, 3], "3 x 3 kernels");
    assert_eq!(g.stride, [1, 1, 1], "stride 1");
    assert_eq!(g.dilation, [1, 1, 1], "dilation 1");
    let (ci_len, co_len, taps) = (g.in_channels, g.out_channels, A::TAPS);
    let tiling = Tiling::of(g, A::SIDE);
    let blocks = blocks(g, tiling, per_block);
    if blocks.is_empty() {
        return vec![0.0; g.weight_len()];
    }
    let widest = blocks.iter().map(|b| b.len).max().unwrap_or(0);
    // Not initialised: each block's transforms write what its products read.
    let mut patches = Vec::new();
    let mut grads = Vec::new();
    super::grow(&mut patches, taps * widest * ci_len);
    super::grow(&mut grads, taps * widest * co_len);
    let (patches_at, grads_at) = (
        DisjointOut::uninit(&mut patches),
        DisjointOut::uninit(&mut grads),
    );
    // dU[ξ] as row-major Co x Ci matrices: `du[(ξ * Co + co) * Ci + ci]`.
    let write_du = |du: &mut [std::mem::MaybeUninit<f32>]| {
        let du_at = DisjointOut::uninit(du);
        for (b, block) in blocks.iter().enumerate() {
            let block = *block;
            let nb = block.len;
            for_tile_ranges(nb, |j0, j1| {
                // SAFETY: each call writes its own tiles of the block's patches and gradients.
                unsafe {
                    A::transform_patches(g, tiling, x, block, (j0, j1), &patches_at);
                    A::transform_grads(g, tiling, dy, block, (j0, j1), &grads_at);
                }
            });
            patches_at.next_region();
            grads_at.next_region();
            (0..taps).into_par_iter().for_each(|xi| {
                // SAFETY: ξ's product reads dM[ξ] (row-major Co x nb) and V[ξ] (row-major Ci x nb,
                // read as its transpose) and writes only dU[ξ], in bounds; the first block
                // overwrites dU, later ones add to it.
                unsafe {
                    multiply(
                        (co_len, ci_len, nb),
                        Strided::rows(du_at.span(xi * co_len * ci_len, co_len * ci_len), ci_len),
                        Update::for_term(b),
                        Strided::rows(
                            grads_at.span(xi * co_len * nb, co_len * nb).cast_const(),
                            nb,
                        ),
                        Strided::transposed(
                            patches_at.span(xi * ci_len * nb, ci_len * nb).cast_const(),
                            nb,
                        ),
                        gemm::Parallelism::None,
                    )
                }
            });
            patches_at.next_region();
            grads_at.next_region();
            du_at.next_region();
        }
    };
    // SAFETY: the first block's products write every dU[ξ] whole.
    let du =
        unsafe { crate::kernels::buffers::uninit::written_by(taps * ci_len * co_len, write_du) };
    A::kernel_grads(g, &du)
}

multiversioned! {
    /// Writes `dM = A dY Aᵀ` of tiles `j0..j1` of `block`: `grads[(ξ * Co + co) * block.len + j]`
    /// (an overhanging tile's positions past the output have no gradient). `dy` is the whole
    /// output gradient `[batch, Co, oh, ow]`.
    ///
    /// # Safety
    /// `grads` must hold `16 * Co * block.len` values, and no other thread may write the
    /// gradients of tiles `j0..j1` meanwhile.
    pub(super) unsafe fn transform_grads(
        g: &ConvGeometry,
        tiling: Tiling,
        dy: &[f32],
        block: Block,
        range: (usize, usize),
        grads: &DisjointOut,
    ) / transform_grads_plain {
        // SAFETY: the caller's contract, passed on.
        unsafe {
            sweeps::grads_by_chunk::<2, WIDTH, TAPS, F2>(g, tiling, dy, block, range, grads)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{
        assert_as_accurate, assert_close, assert_error_within, cases,
    };
    use super::*;
    use crate::kernels::test_support::{geometry_2d, values};

    /// The weight gradient by its definition, in f64.
    fn naive(g: &ConvGeometry, x: &[f32], dy: &[f32]) -> Vec<f64> {
        let [_, ih, iw] = g.input;
        let [_, oh, ow] = g.output;
        let (ph, pw) = (g.padding[1] as isize, g.padding[2] as isize);
        let mut dw = vec![0.0f64; g.weight_len()];
        for n in 0..g.batch {
            for co in 0..g.out_channels {
                for ci in 0..g.in_channels {
                    for tap in 0..9 {
                        let mut sum = 0.0f64;
                        for oy in 0..oh {
                            for ox in 0..ow {
                                let sy = (oy + tap / 3) as isize - ph;
                                let sx = (ox + tap % 3) as isize - pw;
                                if sy < 0 || sx < 0 || sy >= ih as isize || sx >= iw as isize {
                                    continue;
                                }
                                let xv = x[((n * g.in_channels + ci) * ih + sy as usize) * iw
                                    + sx as usize];
                                let gv = dy[((n * g.out_channels + co) * oh + oy) * ow + ox];
                                sum += xv as f64 * gv as f64;
                            }
                        }
                        dw[(co * g.in_channels + ci) * 9 + tap] += sum;
                    }
                }
            }
        }
        dw
    }

    /// Most relative L2 error of F(4 x 4, 3 x 3)'s weight gradient against the definition, as
    /// a multiple of im2col's.
    const LARGE_TILE_ERROR_FACTOR: f64 = 20.0;

    fn check(g: ConvGeometry, per_block: usize) {
        let x = values(g.batch * g.in_channels * g.input_len(), 11);
        let dy = values(g.batch * g.out_channels * g.output_len(), 12);
        let slow = naive(&g, &x, &dy);
        let im2col = crate::kernels::conv::weight_grad::im2col_weight_grad(&g, &x, &dy);
        crate::kernels::test_support::at_thread_counts(|_| {
            let two = weight_grad_blocked::<F2>(&g, &x, &dy, per_block);
            assert_close("F(2 x 2) weight gradient", &g, &two, &slow);
            assert_as_accurate(&g, &two, &im2col, &slow);
            let four = weight_grad_blocked::<F4>(&g, &x, &dy, per_block);
            assert_close("F(4 x 4) weight gradient", &g, &four, &slow);
            // F(4 x 4, 3 x 3)'s larger transform entries: 2-13x im2col's error measured.
            assert_error_within(&g, LARGE_TILE_ERROR_FACTOR, &four, &im2col, &slow);
        });
    }

    #[test]
    fn matches_the_definition() {
        for (per_block, g) in cases() {
            check(g, per_block);
        }
    }

    #[test]
    fn the_default_blocks_match_the_definition() {
        let g = geometry_2d(2, 16, 24, (30, 70), 3, 1, 1, 1);
        let x = values(g.batch * g.in_channels * g.input_len(), 13);
        let dy = values(g.batch * g.out_channels * g.output_len(), 14);
        let slow = naive(&g, &x, &dy);
        for tiles in [TileSize::Two, TileSize::Four] {
            let fast = weight_grad_with(&g, &x, &dy, tiles);
            assert_close("weight gradient", &g, &fast, &slow);
        }
    }
}
