//! The forward pass: transformed patches times transformed kernels, transformed back, for
//! either tile size ([`Algorithm`]: F(2 x 2, 3 x 3) here, F(4 x 4, 3 x 3) in [`super::f4`]).

use rayon::prelude::*;

use super::algorithm::{Algorithm, F2, TileSize};
use super::chunks::{WIDTH, multiversioned};
use super::f4::F4;
use super::{
    Block, DisjointOut, TAPS, Tiling, blocks, for_tile_ranges, grow, sweeps, tiles_per_block,
};
use crate::kernels::buffers::uninit::written_by;
use crate::kernels::conv::geometry::ConvGeometry;
use crate::kernels::conv::product::{Strided, Update, multiply};

/// The output `[batch, out_channels, oh, ow]` of convolving `x` (`[batch, in_channels, ih,
/// iw]`) with the 3 x 3 kernels `w` (`[out_channels, in_channels, 3, 3]`) at stride 1 and the
/// geometry's padding, no bias; all contiguous. Any channel count and size: [`super::use_for_forward`]
/// says when this is faster than im2col. Runs the tiles of [`super::forward_tiles`]
/// (F(2 x 2, 3 x 3) where it names none).
pub fn conv3x3(g: &ConvGeometry, x: &[f32], w: &[f32]) -> Vec<f32> {
    conv3x3_with(g, x, w, super::forward_tiles(g).unwrap_or(TileSize::Two))
}

/// [`conv3x3`] with the given tiles.
pub fn conv3x3_with(g: &ConvGeometry, x: &[f32], w: &[f32], tiles: TileSize) -> Vec<f32> {
    match tiles {
        TileSize::Two => conv3x3_blocked::<F2>(g, x, w, tiles_per_block(g, F2::SIDE, F2::TAPS)),
        TileSize::Four => conv3x3_blocked::<F4>(g, x, w, tiles_per_block(g, F4::SIDE, F4::TAPS)),
    }
}

/// [`conv3x3`] with algorithm `A` and blocks of at most `per_block` tiles.
fn conv3x3_blocked<A: Algorithm>(
    g: &ConvGeometry,
    x: &[f32],
    w: &[f32],
    per_block: usize,
) -> Vec<f32> {
    assert_eq!(x.len(), g.batch * g.in_channels * g.input_len(), "x size");
    assert_eq!(w.len(), g.weight_len(), "weight size");
    assert_eq!(g.kernel, [1, 3, 3], "3 x 3 kernels");
    assert_eq!(g.stride, [1, 1, 1], "stride 1");
    assert_eq!(g.dilation, [1, 1, 1], "dilation 1");
    let tiling = Tiling::of(g, A::SIDE);
    let u = A::transform_kernels(g, w);
    let blocks = blocks(g, tiling, per_block);
    let workers = rayon::current_num_threads().max(1);
    let len = g.batch * g.out_channels * g.output_len();
    let write = |y: &mut [std::mem::MaybeUninit<f32>]| {
        let conv = Forward::<A> {
            g,
            tiling,
            x,
            u: &u,
            out: DisjointOut::uninit(y),
            algorithm: std::marker::PhantomData,
        };
        if blocks.len() >= 2 * workers {
            // Many blocks: each runs whole on one worker, taken as workers come free (fixed
            // shares can leave a worker idle for up to a share of blocks); a workspace per
            // rayon job, reused by the blocks it runs.
            blocks
                .par_iter()
                .for_each_init(Workspace::default, |ws, block| {
                    conv.block(*block, ws, false)
                });
        } else {
            // Few blocks: each block's transforms and products run on all workers.
            let mut ws = Workspace::default();
            for block in &blocks {
                conv.block(*block, &mut ws, true);
            }
        }
    };
    // SAFETY: the blocks cover every tile of every batch item, and each tile writes every
    // output position it covers, in every output channel.
    unsafe { written_by(len, write) }
}

/// A block's transformed input patches (`[ξ][ci][tile]`) and products (`[ξ][co][tile]`),
/// reused from block to block of one convolution. (Not kept between convolutions: a buffer
/// kept per thread would add to the peak memory of every later layer.)
#[derive(Default)]
struct Workspace {
    patches: Vec<std::mem::MaybeUninit<f32>>,
    products: Vec<std::mem::MaybeUninit<f32>>,
}

/// One convolution's operands and output.
struct Forward<'a, A> {
    g: &'a ConvGeometry,
    tiling: Tiling,
    x: &'a [f32],
    u: &'a [f32],
    out: DisjointOut<'a>,
    algorithm: std::marker::PhantomData<fn() -> A>,
}

impl<A: Algorithm> Forward<'_, A> {
    /// Transforms, multiplies and transforms back one block; `parallel`: its transforms and
    /// products run on all workers, otherwise on this thread.
    fn block(&self, block: Block, ws: &mut Workspace, parallel: bool) {
        let g = self.g;
        let (ci_len, co_len) = (g.in_channels, g.out_channels);
        let nb = block.len;
        let taps = A::TAPS;
        grow(&mut ws.patches, taps * nb * ci_len);
        grow(&mut ws.products, taps * nb * co_len);
        let patches = DisjointOut::uninit(&mut ws.patches[..taps * nb * ci_len]);
        let products = DisjointOut::uninit(&mut ws.products[..taps * nb * co_len]);
        // SAFETY: each call covers its own tiles of the block's patches.
        let transform_in = |j0, j1| unsafe {
            A::transform_patches(g, self.tiling, self.x, block, (j0, j1), &patches)
        };
        // SAFETY: each call covers its own tiles, hence its own output positions.
        let transform_out =
            |j0, j1| unsafe { A::outputs(g, self.tiling, block, (j0, j1), &products, &self.out) };
        // `M[ξ] (Co x nb) = U[ξ] (Co x Ci) · V[ξ] (Ci x nb)`, all row-major.
        let multiply_at = |xi: usize, parallelism: gemm::Parallelism| {
            // SAFETY: ξ's product reads U[ξ] and V[ξ] and writes only M[ξ], all in bounds.
            unsafe {
                multiply(
                    (co_len, nb, ci_len),
                    Strided::rows(products.span(xi * co_len * nb, co_len * nb), nb),
                    Update::Overwrite,
                    Strided::rows(self.u.as_ptr().add(xi * co_len * ci_len), ci_len),
                    Strided::rows(patches.span(xi * ci_len * nb, ci_len * nb).cast_const(), nb),
                    parallelism,
                )
            }
        };
        if parallel {
            for_tile_ranges(nb, transform_in);
            patches.next_region();
            (0..taps)
                .into_par_iter()
                .for_each(|xi| multiply_at(xi, gemm::Parallelism::None));
            products.next_region();
            for_tile_ranges(nb, transform_out);
        } else {
            transform_in(0, nb);
            for xi in 0..taps {
                multiply_at(xi, gemm::Parallelism::None);
            }
            transform_out(0, nb);
        }
    }
}

multiversioned! {
    /// Transforms the products of the block's tiles `j0..j1` into their output positions (F(2 x 2, 3 x 3))
    /// (an overhanging tile's positions past the output are dropped).
    ///
    /// # Safety
    /// `products` must hold the block's products, `out` the whole output, and no other
    /// thread may write these tiles.
    pub(super) unsafe fn outputs(
        g: &ConvGeometry,
        tiling: Tiling,
        block: Block,
        range: (usize, usize),
        products: &DisjointOut,
        out: &DisjointOut,
    ) / outputs_plain {
        // SAFETY: the caller's contract, passed on.
        unsafe {
            sweeps::outputs_by_chunk::<2, WIDTH, TAPS, F2>(g, tiling, block, range, (products, out))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{
        LARGE_TILE_ERROR_FACTOR, assert_as_accurate, assert_close, assert_error_within, cases,
    };
    use super::*;
    use crate::kernels::test_support::{geometry_2d, values};

    /// The convolution by its definition, in f64.
    pub(in super::super) fn naive(g: &ConvGeometry, x: &[f32], w: &[f32]) -> Vec<f64> {
        let [_, ih, iw] = g.input;
        let [_, oh, ow] = g.output;
        let (ph, pw) = (g.padding[1] as isize, g.padding[2] as isize);
        let mut y = vec![0.0f64; g.batch * g.out_channels * oh * ow];
        for n in 0..g.batch {
            for co in 0..g.out_channels {
                for oy in 0..oh {
                    for ox in 0..ow {
                        let mut sum = 0.0f64;
                        for ci in 0..g.in_channels {
                            for tap in 0..9 {
                                let sy = (oy + tap / 3) as isize - ph;
                                let sx = (ox + tap % 3) as isize - pw;
                                if sy < 0 || sx < 0 || sy >= ih as isize || sx >= iw as isize {
                                    continue;
                                }
                                let at = ((n * g.in_channels + ci) * ih + sy as usize) * iw;
                                let wv = w[(co * g.in_channels + ci) * 9 + tap];
                                sum += x[at + sx as usize] as f64 * wv as f64;
                            }
                        }
                        y[((n * g.out_channels + co) * oh + oy) * ow + ox] = sum;
                    }
                }
            }
        }
        y
    }

    fn check(g: ConvGeometry, per_block: usize) {
        let x = values(g.batch * g.in_channels * g.input_len(), 5);
        let w = values(g.weight_len(), 6);
        let slow = naive(&g, &x, &w);
        let im2col = crate::kernels::conv::forward::im2col_forward(&g, &x, &w);
        crate::kernels::test_support::at_thread_counts(|_| {
            let two = conv3x3_blocked::<F2>(&g, &x, &w, per_block);
            assert_close("F(2 x 2) forward", &g, &two, &slow);
            assert_as_accurate(&g, &two, &im2col, &slow);
            let four = conv3x3_blocked::<F4>(&g, &x, &w, per_block);
            assert_close("F(4 x 4) forward", &g, &four, &slow);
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
        // Wide enough for several default blocks of a 16-channel input.
        let g = geometry_2d(1, 16, 24, (70, 130), 3, 1, 1, 1);
        let x = values(g.batch * g.in_channels * g.input_len(), 9);
        let w = values(g.weight_len(), 10);
        let slow = naive(&g, &x, &w);
        for tiles in [TileSize::Two, TileSize::Four] {
            let (side, taps) = match tiles {
                TileSize::Two => (F2::SIDE, F2::TAPS),
                TileSize::Four => (F4::SIDE, F4::TAPS),
            };
            assert!(Tiling::of(&g, side).per_item > 2 * tiles_per_block(&g, side, taps));
            assert_close("forward", &g, &conv3x3_with(&g, &x, &w, tiles), &slow);
        }
    }
}
