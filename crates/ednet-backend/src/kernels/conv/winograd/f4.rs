//! F(4 x 4, 3 x 3): 36 multiplications per 4 x 4 output tile and channel pair instead of 144
//! (4x fewer; F(2 x 2, 3 x 3) saves 2.25x), for the forward pass and the weight gradient. With `d` a 6 x 6 input patch
//! and `g` a 3 x 3 kernel, the 4 x 4 output is `Aᵀ [(G g Gᵀ) ⊙ (Bᵀ d B)] A`, with the matrices
//! of the interpolation points 0, ±1, ±2 and ∞ (Lavin and Gray):
//!
//! ```text
//! Bᵀ = | 4  0 -5  0  1  0 |   G = |  1/4     0     0   |   Aᵀ = | 1  1  1  1  1  0 |
//!      | 0 -4 -4  1  1  0 |       | -1/6  -1/6  -1/6   |        | 0  1 -1  2 -2  0 |
//!      | 0  4 -4 -1  1  0 |       | -1/6   1/6  -1/6   |        | 0  1  1  4  4  0 |
//!      | 0 -2 -1  2  1  0 |       |  1/24  1/12  1/6   |        | 0  1 -1  8 -8  1 |
//!      | 0  2 -1 -2  1  0 |       |  1/24 -1/12  1/6   |
//!      | 0  4  0 -5  0  1 |       |  0     0     1     |
//! ```
//!
//! Its entries are larger than F(2 x 2, 3 x 3)'s, so its rounding error is larger (measured
//! against the f64 definition in the tests: about 3-10x that of im2col + GEMM, ~1e-6 relative).
//! The transforms work on chunks of [`CHUNK`] horizontally adjacent tiles of one channel, one
//! vector lane per tile, as the F(2 x 2) ones do.

use rayon::prelude::*;

use super::algorithm::{Algorithm, KernelTile, kernel_rows_by_lane, kernels_by_rows};
use super::chunks::{CHUNK, multiversioned};
use super::{Block, DisjointOut, Tiling, sweeps};
use crate::kernels::conv::geometry::ConvGeometry;

/// Output tile side.
const SIDE: usize = 4;

/// Values of a transformed 6 x 6 tile.
const TAPS: usize = 36;

/// Input columns a chunk's patches cover: four per tile and the last tile's two extra.
const SPAN: usize = SIDE * CHUNK + 2;

/// Output columns of a chunk: four per tile.
const WIDTH: usize = SIDE * CHUNK;

/// F(4 x 4, 3 x 3) as a [`super::forward`] algorithm.
pub(super) struct F4;

impl Algorithm for F4 {
    const SIDE: usize = SIDE;
    const TAPS: usize = TAPS;

    fn transform_kernels(g: &ConvGeometry, w: &[f32]) -> Vec<f32> {
        // SAFETY: `kernel_rows` writes row `co` of each of the 36 U[ξ], and only that.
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
        unsafe { outputs(g, tiling, block, range, products, out) }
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
        unsafe { transform_grads(g, tiling, dy, block, range, grads) }
    }

    fn kernel_grads(g: &ConvGeometry, du: &[f32]) -> Vec<f32> {
        let (ci_len, co_len) = (g.in_channels, g.out_channels);
        let mut dw = vec![0.0f32; g.weight_len()];
        dw.par_chunks_mut(ci_len * 9)
            .enumerate()
            .for_each(|(co, row)| {
                for (ci, kernel) in row.chunks_exact_mut(9).enumerate() {
                    let tile = std::array::from_fn(|xi| du[(xi * co_len + co) * ci_len + ci]);
                    kernel.copy_from_slice(&kernel_grad_tile(&tile));
                }
            });
        dw
    }
}

impl sweeps::PatchChunk<6, SPAN, TAPS> for F4 {
    #[inline(always)]
    fn patch_chunk(rows: [&[f32; SPAN]; 6], v: &mut [[f32; CHUNK]; TAPS]) {
        patch_chunk(rows, v)
    }
}

impl sweeps::OutputChunk<4, WIDTH, TAPS> for F4 {
    #[inline(always)]
    fn output_chunk(m: [&[f32; CHUNK]; TAPS]) -> [[f32; WIDTH]; 4] {
        output_chunk(m)
    }
}

impl sweeps::OutputGradChunk<4, WIDTH, TAPS> for F4 {
    #[inline(always)]
    fn output_grad_chunk(dy: [&[f32; WIDTH]; 4], m: &mut [[f32; CHUNK]; TAPS]) {
        output_grad_chunk(dy, m)
    }
}

/// `Bᵀ c` of six values of a patch's row or column.
#[inline(always)]
fn input_1d([c0, c1, c2, c3, c4, c5]: [f32; 6]) -> [f32; 6] {
    let (sum12, diff12) = (c1 + c2, c1 - c2);
    [
        4.0 * c0 - 5.0 * c2 + c4,
        (c3 + c4) - 4.0 * sum12,
        (c4 - c3) + 4.0 * diff12,
        (c4 - c2) + 2.0 * (c3 - c1),
        (c4 - c2) - 2.0 * (c3 - c1),
        4.0 * c1 - 5.0 * c3 + c5,
    ]
}

/// `Aᵀ m` of six values of a product tile's row or column.
#[inline(always)]
fn output_1d([m0, m1, m2, m3, m4, m5]: [f32; 6]) -> [f32; 4] {
    let (sum12, diff12, sum34, diff34) = (m1 + m2, m1 - m2, m3 + m4, m3 - m4);
    [
        m0 + sum12 + sum34,
        diff12 + 2.0 * diff34,
        sum12 + 4.0 * sum34,
        diff12 + 8.0 * diff34 + m5,
    ]
}

/// `G g` of a kernel's three values along one axis. `G`'s sixths and twenty-fourths are
/// multiplications by their rounded reciprocals, not divisions (the kernel transform's
/// slowest instructions).
#[inline(always)]
fn kernel_1d([g0, g1, g2]: [f32; 3]) -> [f32; 6] {
    const SIXTH: f32 = 1.0 / 6.0;
    const TWENTY_FOURTH: f32 = 1.0 / 24.0;
    let (outer, middle) = (g0 + g2, g1);
    [
        0.25 * g0,
        -(outer + middle) * SIXTH,
        -(outer - middle) * SIXTH,
        (g0 + 2.0 * g1 + 4.0 * g2) * TWENTY_FOURTH,
        (g0 - 2.0 * g1 + 4.0 * g2) * TWENTY_FOURTH,
        g2,
    ]
}

/// `G g Gᵀ` of one 3 x 3 kernel (row-major): row-major 6 x 6.
#[inline(always)]
fn kernel_tile(k: [f32; 9]) -> [f32; TAPS] {
    let columns: [[f32; 6]; 3] = std::array::from_fn(|c| kernel_1d([k[c], k[3 + c], k[6 + c]]));
    let mut u = [0.0f32; TAPS];
    for r in 0..6 {
        let row = kernel_1d([columns[0][r], columns[1][r], columns[2][r]]);
        u[6 * r..6 * r + 6].copy_from_slice(&row);
    }
    u
}

/// `A y` of four values of an output gradient's row or column: the adjoint of [`output_1d`].
#[inline(always)]
fn output_grad_1d([y0, y1, y2, y3]: [f32; 4]) -> [f32; 6] {
    let (even, odd) = (y0 + y2, y1 + y3);
    let (even4, odd2) = (y0 + 4.0 * y2, 2.0 * y1 + 8.0 * y3);
    [y0, even + odd, even - odd, even4 + odd2, even4 - odd2, y3]
}

/// `Gᵀ u` of six values of a transformed kernel gradient's row or column: the adjoint of
/// [`kernel_1d`].
#[inline(always)]
fn kernel_grad_1d([u0, u1, u2, u3, u4, u5]: [f32; 6]) -> [f32; 3] {
    let (sum12, sum34) = (u1 + u2, u3 + u4);
    [
        0.25 * u0 - sum12 / 6.0 + sum34 / 24.0,
        (u2 - u1) / 6.0 + (u3 - u4) / 12.0,
        (sum34 - sum12) / 6.0 + u5,
    ]
}

/// `Gᵀ du G` of one transformed kernel gradient (row-major 6 x 6): the 3 x 3 kernel's
/// gradient, row-major. The adjoint of [`kernel_tile`].
#[inline(always)]
fn kernel_grad_tile(du: &[f32; TAPS]) -> [f32; 9] {
    let columns: [[f32; 3]; 6] =
        std::array::from_fn(|c| kernel_grad_1d(std::array::from_fn(|r| du[6 * r + c])));
    let mut k = [0.0f32; 9];
    for r in 0..3 {
        k[3 * r..3 * r + 3]
            .copy_from_slice(&kernel_grad_1d(std::array::from_fn(|c| columns[c][r])));
    }
    k
}

/// `A dy Aᵀ` of the chunk's tiles: `dy` the four output-gradient rows under the chunk (tile
/// `t`'s at columns `4t..4t + 4`); `m[ξ][t]` the gradient of tile `t`'s product value `ξ`.
/// The adjoint of [`output_chunk`].
#[inline(always)]
fn output_grad_chunk(dy: [&[f32; WIDTH]; 4], m: &mut [[f32; CHUNK]; TAPS]) {
    // T = dy Aᵀ per row: rows[r][c][t].
    let mut rows = [[[0.0f32; CHUNK]; 6]; 4];
    for (r, row) in dy.into_iter().enumerate() {
        for t in 0..CHUNK {
            let values = output_grad_1d(std::array::from_fn(|c| row[SIDE * t + c]));
            for (c, value) in values.into_iter().enumerate() {
                rows[r][c][t] = value;
            }
        }
    }
    // A T per column.
    for c in 0..6 {
        for t in 0..CHUNK {
            let values = output_grad_1d(std::array::from_fn(|r| rows[r][c][t]));
            for (r, value) in values.into_iter().enumerate() {
                m[6 * r + c][t] = value;
            }
        }
    }
}

/// `Bᵀ d B` of the chunk's tiles: `rows` are the six input rows under the chunk, from the
/// first tile's left column (tile `t`'s patch is columns `4t..4t + 6`); `v[ξ][t]` is value `ξ`
/// of tile `t`'s transformed patch.
#[inline(always)]
fn patch_chunk(rows: [&[f32; SPAN]; 6], v: &mut [[f32; CHUNK]; TAPS]) {
    // W = d B per row: w[r][c][t].
    let mut w = [[[0.0f32; CHUNK]; 6]; 6];
    for (r, row) in rows.into_iter().enumerate() {
        // The row's columns by phase: tile t's are phase[0..4][t], then phase[0..2][t + 1].
        let mut phase = [[0.0f32; CHUNK + 1]; 4];
        for t in 0..CHUNK {
            for (p, column) in phase.iter_mut().enumerate() {
                column[t] = row[SIDE * t + p];
            }
        }
        phase[0][CHUNK] = row[SIDE * CHUNK];
        phase[1][CHUNK] = row[SIDE * CHUNK + 1];
        for t in 0..CHUNK {
            let values = input_1d([
                phase[0][t],
                phase[1][t],
                phase[2][t],
                phase[3][t],
                phase[0][t + 1],
                phase[1][t + 1],
            ]);
            for (c, value) in values.into_iter().enumerate() {
                w[r][c][t] = value;
            }
        }
    }
    // Bᵀ W per column.
    for c in 0..6 {
        for t in 0..CHUNK {
            let values = input_1d(std::array::from_fn(|r| w[r][c][t]));
            for (r, value) in values.into_iter().enumerate() {
                v[6 * r + c][t] = value;
            }
        }
    }
}

/// `Aᵀ m A` of the chunk's tiles (`m[ξ][t]`): the four output rows under the chunk, tile `t`'s
/// outputs at columns `4t..4t + 4`.
#[inline(always)]
fn output_chunk(m: [&[f32; CHUNK]; TAPS]) -> [[f32; WIDTH]; 4] {
    // T = Aᵀ m per column: t[r][c][tile].
    let mut columns = [[[0.0f32; CHUNK]; 6]; 4];
    for c in 0..6 {
        for t in 0..CHUNK {
            let values = output_1d(std::array::from_fn(|r| m[6 * r + c][t]));
            for (r, value) in values.into_iter().enumerate() {
                columns[r][c][t] = value;
            }
        }
    }
    // T A per row.
    let mut y = [[0.0f32; WIDTH]; 4];
    for (r, row) in y.iter_mut().enumerate() {
        for t in 0..CHUNK {
            let values = output_1d(std::array::from_fn(|c| columns[r][c][t]));
            row[SIDE * t..SIDE * t + SIDE].copy_from_slice(&values);
        }
    }
    y
}

multiversioned! {
    /// [`kernel_tile`] of the kernels `(co, ci)` of one output channel `co`, [`CHUNK`] input
    /// channels at a time (a vector lane per kernel): `kernels` holds their nine taps each
    /// (`[ci][3][3]`), and `U[ξ][co][ci]` is written at `u[(ξ * Co + co) * Ci + ci]`.
    ///
    /// # Safety
    /// `u` must hold `36 * Co * Ci` values, and no other thread may write row `co` of any
    /// `U[ξ]` meanwhile.
    unsafe fn kernel_rows(
        kernels: &[f32],
        ci_len: usize,
        co: usize,
        co_len: usize,
        u: &DisjointOut,
    ) / kernel_rows_plain {
        // SAFETY: the caller's contract, passed on.
        unsafe { kernel_rows_by_lane::<TAPS, F4>(kernels, ci_len, co, co_len, u) }
    }
}

impl KernelTile<TAPS> for F4 {
    #[inline(always)]
    fn kernel_tile(k: [f32; 9]) -> [f32; TAPS] {
        kernel_tile(k)
    }
}

multiversioned! {
    /// Writes the transformed input patches of tiles `j0..j1` of `block`:
    /// `patches[(ξ * Ci + ci) * block.len + j]`. `x` is the whole input `[batch, Ci, ih, iw]`.
    ///
    /// # Safety
    /// `patches` must hold `36 * Ci * block.len` values, and no other thread may write the
    /// patches of tiles `j0..j1` meanwhile.
    unsafe fn transform_patches(
        g: &ConvGeometry,
        tiling: Tiling,
        x: &[f32],
        block: Block,
        range: (usize, usize),
        patches: &DisjointOut,
    ) / transform_patches_plain {
        // SAFETY: the caller's contract, passed on.
        unsafe {
            sweeps::patches_by_chunk::<6, SPAN, TAPS, F4>(g, tiling, x, block, range, patches)
        }
    }
}

multiversioned! {
    /// Transforms the products of the block's tiles `j0..j1` into their output positions
    /// (an overhanging tile's positions past the output are dropped).
    ///
    /// # Safety
    /// `products` must hold the block's products, `out` the whole output, and no other
    /// thread may write these tiles.
    unsafe fn outputs(
        g: &ConvGeometry,
        tiling: Tiling,
        block: Block,
        range: (usize, usize),
        products: &DisjointOut,
        out: &DisjointOut,
    ) / outputs_plain {
        // SAFETY: the caller's contract, passed on.
        unsafe {
            sweeps::outputs_by_chunk::<4, WIDTH, TAPS, F4>(g, tiling, block, range, (products, out))
        }
    }
}

multiversioned! {
    /// Writes `dM = A dY Aᵀ` of tiles `j0..j1` of `block`: `grads[(ξ * Co + co) * block.len + j]`
    /// (an overhanging tile's positions past the output have no gradient). `dy` is the whole
    /// output gradient `[batch, Co, oh, ow]`.
    ///
    /// # Safety
    /// `grads` must hold `36 * Co * block.len` values, and no other thread may write the
    /// gradients of tiles `j0..j1` meanwhile.
    unsafe fn transform_grads(
        g: &ConvGeometry,
        tiling: Tiling,
        dy: &[f32],
        block: Block,
        range: (usize, usize),
        grads: &DisjointOut,
    ) / transform_grads_plain {
        // SAFETY: the caller's contract, passed on.
        unsafe {
            sweeps::grads_by_chunk::<4, WIDTH, TAPS, F4>(g, tiling, dy, block, range, grads)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_support::values;

    /// `Bᵀ d B` of one 6 x 6 patch, row-major.
    fn patch_tile(d: &[[f32; 6]; 6]) -> [f32; TAPS] {
        let rows: [[f32; 6]; 6] = std::array::from_fn(|r| input_1d(d[r]));
        let mut v = [0.0f32; TAPS];
        for c in 0..6 {
            let column = input_1d(std::array::from_fn(|r| rows[r][c]));
            for r in 0..6 {
                v[6 * r + c] = column[r];
            }
        }
        v
    }

    /// `Aᵀ m A` of one 6 x 6 product tile: the 4 x 4 output, row-major.
    fn output_tile(m: &[f32; TAPS]) -> [f32; 16] {
        let columns: [[f32; 4]; 6] =
            std::array::from_fn(|c| output_1d(std::array::from_fn(|r| m[6 * r + c])));
        let mut y = [0.0f32; 16];
        for r in 0..4 {
            let row = output_1d(std::array::from_fn(|c| columns[c][r]));
            y[4 * r..4 * r + 4].copy_from_slice(&row);
        }
        y
    }

    #[test]
    fn one_tile_is_the_correlation_of_its_patch() {
        // Small integers: every value of the transforms is exact in f32 but for G's sixths,
        // so the result is within a few ulps of the definition.
        let d: [[f32; 6]; 6] = std::array::from_fn(|r| std::array::from_fn(|c| (r * 6 + c) as f32));
        let k: [f32; 9] = std::array::from_fn(|i| i as f32 - 4.0);
        let (u, v) = (kernel_tile(k), patch_tile(&d));
        let y = output_tile(&std::array::from_fn(|i| u[i] * v[i]));
        for oy in 0..4 {
            for ox in 0..4 {
                let direct: f32 = (0..9).map(|i| d[oy + i / 3][ox + i % 3] * k[i]).sum();
                let got = y[4 * oy + ox];
                assert!(
                    (got - direct).abs() <= 1e-4 * direct.abs().max(1.0),
                    "({oy}, {ox}): {got} vs {direct}"
                );
            }
        }
        // By hand at (0, 0): rows 0, 1, 2 of the window give (0·-4 + 1·-3 + 2·-2) +
        // (6·-1 + 7·0 + 8·1) + (12·2 + 13·3 + 14·4) = -7 + 2 + 119.
        assert!((y[0] - 114.0).abs() <= 1e-4 * 114.0, "{}", y[0]);
    }

    /// `A dy Aᵀ` of one 4 x 4 output gradient (row-major): the gradient of the 6 x 6 product
    /// tile, row-major.
    fn output_grad_tile(dy: &[f32; 16]) -> [f32; TAPS] {
        let rows: [[f32; 6]; 4] =
            std::array::from_fn(|r| output_grad_1d(std::array::from_fn(|c| dy[4 * r + c])));
        let mut m = [0.0f32; TAPS];
        for c in 0..6 {
            let column = output_grad_1d(std::array::from_fn(|r| rows[r][c]));
            for r in 0..6 {
                m[6 * r + c] = column[r];
            }
        }
        m
    }

    #[test]
    fn the_gradient_transforms_are_the_adjoints() {
        // <output_tile(m), dy> = <m, output_grad_tile(dy)> and <kernel_tile(k), du> =
        // <k, kernel_grad_tile(du)>: on basis vectors each side is one matrix entry (exact
        // but for G's sixths and twenty-fourths, which round).
        for e in 0..TAPS {
            let m: [f32; TAPS] = std::array::from_fn(|i| (i == e) as u8 as f32);
            for f in 0..16 {
                let dy: [f32; 16] = std::array::from_fn(|i| (i == f) as u8 as f32);
                assert_eq!(
                    output_tile(&m)[f],
                    output_grad_tile(&dy)[e],
                    "m {e}, dy {f}"
                );
            }
            for f in 0..9 {
                let k: [f32; 9] = std::array::from_fn(|i| (i == f) as u8 as f32);
                let (forward, adjoint) = (kernel_tile(k)[e], kernel_grad_tile(&m)[f]);
                assert!(
                    (forward - adjoint).abs() <= 1e-7,
                    "du {e}, k {f}: {forward} vs {adjoint}"
                );
            }
        }
    }

    #[test]
    fn the_chunk_transforms_are_the_per_tile_ones() {
        let seq = values(6 * SPAN + TAPS * CHUNK, 31);
        let rows: [[f32; SPAN]; 6] =
            std::array::from_fn(|r| std::array::from_fn(|c| seq[r * SPAN + c]));
        let m: [[f32; CHUNK]; TAPS] =
            std::array::from_fn(|xi| std::array::from_fn(|t| seq[6 * SPAN + xi * CHUNK + t]));
        let mut v = [[0.0f32; CHUNK]; TAPS];
        patch_chunk(std::array::from_fn(|r| &rows[r]), &mut v);
        let y = output_chunk(std::array::from_fn(|xi| &m[xi]));
        for t in 0..CHUNK {
            let d = std::array::from_fn(|r| std::array::from_fn(|c| rows[r][SIDE * t + c]));
            let patch = patch_tile(&d);
            let out = output_tile(&std::array::from_fn(|xi| m[xi][t]));
            for xi in 0..TAPS {
                assert_eq!(v[xi][t], patch[xi], "patch value {xi} of tile {t}");
            }
            for r in 0..4 {
                assert_eq!(
                    &y[r][SIDE * t..SIDE * t + 4],
                    &out[4 * r..4 * r + 4],
                    "tile {t}"
                );
            }
        }
        // The output gradients: four rows of WIDTH values.
        let dy: [[f32; WIDTH]; 4] =
            std::array::from_fn(|r| std::array::from_fn(|c| seq[r * WIDTH + c] - 0.5));
        let mut dm = [[0.0f32; CHUNK]; TAPS];
        output_grad_chunk(std::array::from_fn(|r| &dy[r]), &mut dm);
        for t in 0..CHUNK {
            let tile = output_grad_tile(&std::array::from_fn(|i| dy[i / 4][SIDE * t + i % 4]));
            for xi in 0..TAPS {
                assert_eq!(dm[xi][t], tile[xi], "gradient value {xi} of tile {t}");
            }
        }
    }

    #[test]
    fn the_vector_build_of_the_patch_transform_equals_the_plain_one() {
        // Padding on every side, a tile row longer than a chunk, a block ending mid-row.
        let g = crate::kernels::test_support::geometry_2d(1, 3, 2, (13, 4 * CHUNK + 9), 3, 1, 1, 1);
        let tiling = Tiling::of(&g, SIDE);
        let x = values(g.in_channels * g.input_len(), 33);
        let block = Block {
            n: 0,
            start: 1,
            len: tiling.per_item - 2,
        };
        let mut dispatched = vec![f32::NAN; TAPS * g.in_channels * block.len];
        let mut plain = vec![0.0f32; dispatched.len()];
        // SAFETY: both buffers hold the block's patches; one thread writes each.
        unsafe {
            let range = (0, block.len);
            transform_patches(
                &g,
                tiling,
                &x,
                block,
                range,
                &DisjointOut::new(&mut dispatched),
            );
            transform_patches_plain(&g, tiling, &x, block, range, &DisjointOut::new(&mut plain));
        }
        assert_eq!(dispatched, plain);
    }

    #[test]
    fn the_row_kernel_transform_is_the_per_kernel_one() {
        // 37 input channels: two whole chunks of lanes and a short one.
        let (ci_len, co_len) = (37, 3);
        let w = values(co_len * ci_len * 9, 32);
        let g = crate::kernels::test_support::geometry_2d(1, ci_len, co_len, (4, 4), 3, 1, 1, 1);
        let u = F4::transform_kernels(&g, &w);
        for co in 0..co_len {
            for ci in 0..ci_len {
                let k = &w[(co * ci_len + ci) * 9..][..9];
                let tile = kernel_tile(k.try_into().unwrap());
                for xi in 0..TAPS {
                    assert_eq!(
                        u[(xi * co_len + co) * ci_len + ci],
                        tile[xi],
                        "U {co} {ci} {xi}"
                    );
                }
            }
        }
    }
}
