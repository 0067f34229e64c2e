//! The two Winograd algorithms behind one interface ([`Algorithm`]): the transforms that the
//! forward pass and the weight gradient run for F(2 x 2, 3 x 3) ([`F2`], its transforms in
//! the parent module) and F(4 x 4, 3 x 3) ([`super::f4::F4`]).

use rayon::prelude::*;

use super::chunks::{CHUNK, store};
use super::{Block, DisjointOut, TAPS, Tiling, kernel_grad_rows, kernel_rows, transform_patches};
use crate::kernels::buffers::uninit::written_by;
use crate::kernels::conv::geometry::ConvGeometry;

/// The output tiles of a Winograd kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TileSize {
    /// F(2 x 2, 3 x 3): 16 products per tile, transforms of 0, ±1 and ±1/2.
    Two,
    /// F(4 x 4, 3 x 3): 36 products per tile (4x fewer multiplications than the definition,
    /// against 2.25x), larger rounding error.
    Four,
}

/// The transforms of one Winograd algorithm F(m x m, 3 x 3), which the forward pass and the
/// weight gradient run block by block.
pub(super) trait Algorithm {
    /// The output tile's side `m`.
    const SIDE: usize;
    /// Values of a transformed tile, `(m + 2)²`.
    const TAPS: usize;

    /// The transformed kernels `U[ξ] = (G g Gᵀ)[ξ]` as row-major `Co x Ci` matrices:
    /// `u[(ξ * Co + co) * Ci + ci]`.
    fn transform_kernels(g: &ConvGeometry, w: &[f32]) -> Vec<f32>;

    /// Writes the transformed input patches of tiles `range` of `block`:
    /// `patches[(ξ * Ci + ci) * block.len + j]`. `x` is the whole input.
    ///
    /// # Safety
    /// `patches` must hold `TAPS * Ci * block.len` values, and no other thread may write the
    /// patches of these tiles meanwhile.
    unsafe fn transform_patches(
        g: &ConvGeometry,
        tiling: Tiling,
        x: &[f32],
        block: Block,
        range: (usize, usize),
        patches: &DisjointOut,
    );

    /// Transforms the products of the block's tiles `range` into their output positions.
    ///
    /// # Safety
    /// `products` must hold the block's products, `out` the whole output, and no other
    /// thread may write these tiles' positions meanwhile.
    unsafe fn outputs(
        g: &ConvGeometry,
        tiling: Tiling,
        block: Block,
        range: (usize, usize),
        products: &DisjointOut,
        out: &DisjointOut,
    );

    /// Writes `dM = A dY Aᵀ` of the block's tiles `range`:
    /// `grads[(ξ * Co + co) * block.len + j]` (an overhanging tile's positions past the output
    /// have no gradient). `dy` is the whole output gradient.
    ///
    /// # Safety
    /// `grads` must hold `TAPS * Co * block.len` values, and no other thread may write the
    /// gradients of these tiles meanwhile.
    unsafe fn transform_grads(
        g: &ConvGeometry,
        tiling: Tiling,
        dy: &[f32],
        block: Block,
        range: (usize, usize),
        grads: &DisjointOut,
    );

    /// The kernels' gradient `[Co][Ci][3][3]` from the transformed kernels' gradients `dU[ξ]`
    /// (row-major `Co x Ci`, `du[(ξ * Co + co) * Ci + ci]`): `Gᵀ dU G` per kernel.
    fn kernel_grads(g: &ConvGeometry, du: &[f32]) -> Vec<f32>;
}

/// A tile size's kernel transform `G g Gᵀ` of one 3 x 3 kernel (row-major) into its `TAPS`
/// values, called directly (and so inlined) by [`kernel_rows_by_lane`].
pub(super) trait KernelTile<const TAPS: usize> {
    /// Transforms one kernel.
    fn kernel_tile(k: [f32; 9]) -> [f32; TAPS];
}

/// `T`'s [`KernelTile`] of the kernels `(co, ci)` of one output channel `co`, [`CHUNK`] input
/// channels at a time (a vector lane per kernel): `kernels` holds their nine taps each
/// (`[ci][3][3]`), and `U[ξ][co][ci]` is written at `u[(ξ * Co + co) * Ci + ci]`. Always
/// inlined, so that each multiversioned caller compiles it with its instructions.
///
/// # Safety
/// `u` must hold `TAPS * Co * Ci` values, and no other thread may write row `co` of any
/// `U[ξ]` meanwhile.
#[inline(always)]
pub(super) unsafe fn kernel_rows_by_lane<const TAPS: usize, T: KernelTile<TAPS>>(
    kernels: &[f32],
    ci_len: usize,
    co: usize,
    co_len: usize,
    u: &DisjointOut,
) {
    // The kernels' taps by lane (`k[tap][lane]`), so that the transform runs across lanes.
    let mut k = [[0.0f32; CHUNK]; 9];
    let mut out = [[0.0f32; CHUNK]; TAPS];
    for ci in (0..ci_len).step_by(CHUNK) {
        let len = CHUNK.min(ci_len - ci);
        for (lane, taps) in kernels[9 * ci..][..9 * len].chunks_exact(9).enumerate() {
            for (t, value) in taps.iter().enumerate() {
                k[t][lane] = *value;
            }
        }
        for lane in 0..CHUNK {
            let tile = T::kernel_tile(std::array::from_fn(|t| k[t][lane]));
            for (row, value) in out.iter_mut().zip(tile) {
                row[lane] = value;
            }
        }
        for (xi, values) in out.iter().enumerate() {
            // SAFETY: `len` values from `(ξ * Co + co) * Ci + ci` are inside row `co` of
            // U[ξ], which the caller lets us write.
            unsafe { store(values, u.span((xi * co_len + co) * ci_len + ci, len), len) };
        }
    }
}

/// A transform of one output channel's kernels: `(kernels, Ci, co, Co, u)` writes row `co`
/// of every `U[ξ]` (`u[(ξ * Co + co) * Ci + ci]`) from the channel's `[Ci][3][3]` taps.
pub(super) type KernelRows = unsafe fn(&[f32], usize, usize, usize, &DisjointOut);

/// The transformed kernels `U[ξ]` (`taps` row-major `Co x Ci` matrices), one task per output
/// channel, each running `rows` on its kernels.
///
/// # Safety
/// `rows` must write row `co` of each of the `taps` matrices and nothing else, given a `u` of
/// `taps * Co * Ci` values.
pub(super) unsafe fn kernels_by_rows(
    g: &ConvGeometry,
    w: &[f32],
    taps: usize,
    rows: KernelRows,
) -> Vec<f32> {
    let (ci_len, co_len) = (g.in_channels, g.out_channels);
    let write = |u: &mut [std::mem::MaybeUninit<f32>]| {
        let out = DisjointOut::uninit(u);
        (0..co_len).into_par_iter().for_each(|co| {
            // SAFETY: `u` holds `taps * Co * Ci` values, and only task `co` writes row `co`
            // (the caller's contract on `rows`).
            unsafe {
                rows(
                    &w[co * ci_len * 9..][..ci_len * 9],
                    ci_len,
                    co,
                    co_len,
                    &out,
                )
            };
        });
    };
    // SAFETY: the tasks write row `co` of every U[ξ], for every `co`: all of `u`.
    unsafe { written_by(taps * ci_len * co_len, write) }
}

/// F(2 x 2, 3 x 3) as an [`Algorithm`].
pub(super) struct F2;

impl Algorithm for F2 {
    const SIDE: usize = 2;
    const TAPS: usize = TAPS;

    fn transform_kernels(g: &ConvGeometry, w: &[f32]) -> Vec<f32> {
        // SAFETY: `kernel_rows` writes row `co` of each of the 16 U[ξ], and only that.
        unsafe { kernels_by_rows(g, w, TAPS, kernel_rows) }
    }

    unsafe fn transform_patches(
        g: &ConvGeometry,
        tiling: Tiling,
        x: &[f32],
        block: Block,
        range: (usize, usize),
        patches: &DisjointOut,
    ) {
        // SAFETY: the caller's contract, passed on.
        unsafe { transform_patches(g, tiling, x, block, range, patches) }
    }

    unsafe fn outputs(
        g: &ConvGeometry,
        tiling: Tiling,
        block: Block,
        range: (usize, usize),
        products: &DisjointOut,
        out: &DisjointOut,
    ) {
        // SAFETY: the caller's contract, passed on.
        unsafe { super::forward::outputs(g, tiling, block, range, products, out) }
    }

    unsafe fn transform_grads(
        g: &ConvGeometry,
        tiling: Tiling,
        dy: &[f32],
        block: Block,
        range: (usize, usize),
        grads: &DisjointOut,
    ) {
        // SAFETY: the caller's contract, passed on.
        unsafe { super::weight_grad::transform_grads(g, tiling, dy, block, range, grads) }
    }

    fn kernel_grads(g: &ConvGeometry, du: &[f32]) -> Vec<f32> {
        let (ci_len, co_len) = (g.in_channels, g.out_channels);
        let mut dw = vec![0.0f32; g.weight_len()];
        dw.par_chunks_mut(ci_len * 9)
            .enumerate()
            .for_each(|(co, row)| {
                // SAFETY: no contract beyond the slices' bounds.
                unsafe { kernel_grad_rows(du, ci_len, co, co_len, row) };
            });
        dw
    }
}
