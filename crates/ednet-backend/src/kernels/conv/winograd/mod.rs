//! 3 x 3 convolutions at stride 1 by Winograd's minimal filtering F(2 x 2, 3 x 3): 16
//! multiplications per 2 x 2 output tile and channel pair instead of 36 (2.25x fewer), for the
//! forward pass ([`conv3x3`]) and the weight gradient ([`conv3x3_weight_grad`]). Tested and
//! used by [`super::forward::conv_forward`] and [`super::weight_grad::conv_weight_grad`]
//! on the layers where the benchmarks chose it ([`use_for_forward`],
//! [`use_for_weight_grad`]).
//!
//! With `d` a 4 x 4 input patch and `g` a 3 x 3 kernel, the 2 x 2 output of correlating them is
//! `Aᵀ [(G g Gᵀ) ⊙ (Bᵀ d B)] A`, where (Lavin and Gray's matrices)
//!
//! ```text
//! Bᵀ = | 1  0 -1  0 |    G = | 1    0    0   |    Aᵀ = | 1  1  1  0 |
//!      | 0  1  1  0 |        | 1/2  1/2  1/2 |         | 0  1 -1 -1 |
//!      | 0 -1  1  0 |        | 1/2 -1/2  1/2 |
//!      | 0  1  0 -1 |        | 0    0    1   |
//! ```
//!
//! Every entry is 0, ±1 or ±1/2, so the transforms round only in their sums. Summed over
//! input channels, each of the 16 positions `ξ` of a transformed tile is one matrix product:
//! `M[ξ] (Co x tiles) = U[ξ] (Co x Ci) · V[ξ] (Ci x tiles)`, with `U` the transformed kernels
//! and `V` the transformed input patches. The weight gradient runs the same algebra backwards:
//! `dU[ξ] = dM[ξ] · V[ξ]ᵀ` with `dM = A dY Aᵀ` per output tile, and `dg = Gᵀ dU G`.
//!
//! The output's 2 x 2 tiles (the last row and column of tiles overhang an odd output) are cut
//! into blocks of consecutive tiles whose transformed patches fit in a core's cache.

mod algorithm;
mod chunks;
pub mod depth;
mod f4;
mod forward;
mod sweeps;
mod weight_grad;

pub use algorithm::TileSize;
pub use forward::{conv3x3, conv3x3_with};
pub use weight_grad::{conv3x3_weight_grad, weight_grad_with};

use std::mem::MaybeUninit;

use crate::kernels::buffers::DisjointOut;
use crate::kernels::conv::geometry::ConvGeometry;
use chunks::{CHUNK, SPAN, multiversioned};

/// Values of a transformed 4 x 4 tile.
const TAPS: usize = 16;

/// Fewest input and output channels for Winograd: with fewer, the transforms cost more than
/// the saved multiplications.
const MIN_CHANNELS: usize = 32;

/// Least `Ci·Co / (Ci + Co)` for the forward pass: the saved multiplications grow with
/// `Ci·Co` per tile, the transforms with `Ci + Co`. The floor is where the forward is faster
/// at the training sizes as well as at the inference size (`cargo bench --bench conv3x3`;
/// the measurements are in `docs/benchmarks/runs/`).
const MIN_CHANNEL_BALANCE: usize = 25;

/// Fewest input channels for the weight gradient: below, transforming the output gradients
/// costs more than the saved multiplications (`examples/kernel_time`, Winograd against
/// im2col at the training sizes).
const MIN_GRAD_IN_CHANNELS: usize = 80;

/// Fewest output positions per batch item for the forward pass: on smaller maps the
/// transformed kernels (up to 32 MB) cost more than the saved multiplications (the 12 x 40
/// maps of a 384 x 1280 input gain, 10 x 20 did not). Per item, so that a batch computes
/// each item exactly as a batch of one does.
const MIN_POSITIONS: usize = 480;

/// Fewest output positions per batch item for the weight gradient (the kernel transform is
/// paid once per call there, so smaller maps than the forward's still gain).
const MIN_GRAD_POSITIONS: usize = 200;

/// Largest transformed input of one of a block's 16 products (`V[ξ]`), in floats (32 KB: a
/// block's transformed inputs and products stay in a core's L2 cache between the transforms
/// and the products; 4x and 8x that were slower).
const PRODUCT_FLOATS: usize = 1 << 13;

/// Fewest input and output channels for F(4 x 4, 3 x 3)'s forward pass.
const MIN_LARGE_TILE_CHANNELS: usize = 16;

/// Least `Ci·Co / (Ci + Co)` for F(4 x 4, 3 x 3)'s forward pass: it saves more multiplications
/// per transform than F(2 x 2, 3 x 3), so thinner layers gain (19 -> 32 and 32 -> 32 did,
/// 16 -> 16 did not; `examples/kernel_time`).
const MIN_LARGE_TILE_BALANCE: usize = 10;

/// Fewest output positions per batch item for F(4 x 4, 3 x 3)'s forward pass: on smaller maps
/// its transformed kernels (36 values per kernel, against 16) cost more than it saves over
/// F(2 x 2, 3 x 3).
const MIN_LARGE_TILE_POSITIONS: usize = 960;

/// Whether this convolution's forward pass runs faster as Winograd than as im2col: the tile
/// size of [`forward_tiles`]. [`super::forward::conv_forward`] dispatches on it.
pub fn use_for_forward(g: &ConvGeometry) -> bool {
    forward_tiles(g).is_some()
}

/// The Winograd tiles this convolution's forward pass runs fastest with, or `None` where
/// im2col is faster (`examples/kernel_time` and `cargo bench --workspace --bench conv3x3` on
/// EDNet-F's layers): 2-D, a 3 x 3 kernel, stride and dilation 1; F(4 x 4, 3 x 3) from
/// [`MIN_LARGE_TILE_POSITIONS`] positions, F(2 x 2, 3 x 3) on smaller maps of enough
/// channels.
pub fn forward_tiles(g: &ConvGeometry) -> Option<TileSize> {
    if !shape_fits(g) {
        return None;
    }
    let (ci, co) = (g.in_channels, g.out_channels);
    let large = ci.min(co) >= MIN_LARGE_TILE_CHANNELS
        && ci * co >= MIN_LARGE_TILE_BALANCE * (ci + co)
        && g.output_len() >= MIN_LARGE_TILE_POSITIONS;
    if large {
        Some(TileSize::Four)
    } else if channels_fit(g) && g.output_len() >= MIN_POSITIONS {
        Some(TileSize::Two)
    } else {
        None
    }
}

/// Whether F(2 x 2, 3 x 3) is faster than im2col on this convolution (its channel and
/// position rule): where [`forward_tiles`] picks the large tiles, the forward of a training
/// step falls back to this.
pub fn small_tiles_fit(g: &ConvGeometry) -> bool {
    shape_fits(g) && channels_fit(g) && g.output_len() >= MIN_POSITIONS
}

/// The shape conditions of every Winograd kernel: 2-D, a 3 x 3 kernel, stride and dilation 1.
fn shape_fits(g: &ConvGeometry) -> bool {
    g.input[0] == 1
        && g.output[0] == 1
        && g.kernel == [1, 3, 3]
        && g.stride == [1, 1, 1]
        && g.dilation == [1, 1, 1]
        && g.padding[0] == 0
}

/// The channel conditions of F(2 x 2, 3 x 3).
fn channels_fit(g: &ConvGeometry) -> bool {
    g.in_channels >= MIN_CHANNELS
        && g.out_channels >= MIN_CHANNELS
        && g.in_channels * g.out_channels >= MIN_CHANNEL_BALANCE * (g.in_channels + g.out_channels)
}

/// Whether this convolution's weight gradient runs faster as Winograd than as im2col: the
/// tile size of [`weight_grad_tiles`]. [`super::weight_grad::conv_weight_grad`] dispatches on
/// it.
pub fn use_for_weight_grad(g: &ConvGeometry) -> bool {
    weight_grad_tiles(g).is_some()
}

/// Fewest output channels for F(4 x 4, 3 x 3)'s weight gradient (96 -> 32 and 32 -> 64 ran
/// as fast as im2col; `examples/kernel_time`).
const MIN_LARGE_TILE_GRAD_OUT_CHANNELS: usize = 64;

/// Fewest output positions per batch item for F(4 x 4, 3 x 3)'s weight gradient: 512 -> 512
/// at 20 x 40 ran faster as F(2 x 2, 3 x 3).
const MIN_LARGE_TILE_GRAD_POSITIONS: usize = 3200;

/// The Winograd tiles this convolution's weight gradient runs fastest with, or `None` where
/// im2col is faster: F(4 x 4, 3 x 3) on the layers of its forward pass with at least
/// [`MIN_GRAD_IN_CHANNELS`] input channels, [`MIN_LARGE_TILE_GRAD_OUT_CHANNELS`] output
/// channels and [`MIN_LARGE_TILE_GRAD_POSITIONS`] positions; F(2 x 2, 3 x 3) with the
/// channels of its forward pass, at least [`MIN_GRAD_IN_CHANNELS`] input channels and
/// [`MIN_GRAD_POSITIONS`] output positions.
pub fn weight_grad_tiles(g: &ConvGeometry) -> Option<TileSize> {
    let large = forward_tiles(g) == Some(TileSize::Four)
        && g.in_channels >= MIN_GRAD_IN_CHANNELS
        && g.out_channels >= MIN_LARGE_TILE_GRAD_OUT_CHANNELS
        && g.output_len() >= MIN_LARGE_TILE_GRAD_POSITIONS;
    if large {
        Some(TileSize::Four)
    } else {
        small_grad_tiles_fit(g).then_some(TileSize::Two)
    }
}

/// Whether F(2 x 2, 3 x 3)'s weight gradient is faster than im2col on this convolution: the
/// channels of its forward pass, at least [`MIN_GRAD_IN_CHANNELS`] input channels and
/// [`MIN_GRAD_POSITIONS`] output positions. Training steps use this rule alone (see
/// [`super::forward::conv_forward_with`]).
pub fn small_grad_tiles_fit(g: &ConvGeometry) -> bool {
    shape_fits(g)
        && channels_fit(g)
        && g.in_channels >= MIN_GRAD_IN_CHANNELS
        && g.output_len() >= MIN_GRAD_POSITIONS
}

/// Output tiles per block of the forward pass with tiles of `side x side` outputs and `taps`
/// products: as many as keep the block's transformed inputs within those of
/// [`PRODUCT_FLOATS`] per product of F(2 x 2, 3 x 3), within bounds that keep the matrix
/// products wide enough.
fn tiles_per_block(g: &ConvGeometry, side: usize, taps: usize) -> usize {
    let floats = PRODUCT_FLOATS * TAPS / taps;
    whole_item_block(g, side).unwrap_or((floats / g.in_channels).clamp(64, 1024))
}

/// The tiles of one batch item, where it has at most [`SMALL_PLANE_TILES`]: then one block
/// holds them all, in the forward pass and the weight gradient alike.
fn whole_item_block(g: &ConvGeometry, side: usize) -> Option<usize> {
    Some(Tiling::of(g, side).per_item).filter(|&tiles| tiles <= SMALL_PLANE_TILES)
}

/// Most tiles per batch item for which one block holds them all: the transformed kernels
/// (up to 32 MB) are then read once per item rather than once per block.
const SMALL_PLANE_TILES: usize = 256;

/// The tiling of one convolution's output into square tiles.
#[derive(Debug, Clone, Copy)]
struct Tiling {
    /// Tiles per row of the output.
    across: usize,
    /// Tiles per batch item.
    per_item: usize,
}

impl Tiling {
    /// Tiles of `side x side` outputs.
    fn of(g: &ConvGeometry, side: usize) -> Self {
        let across = g.output[2].div_ceil(side);
        Tiling {
            across,
            per_item: g.output[1].div_ceil(side) * across,
        }
    }
}

/// A run of consecutive tiles (row-major over the tile grid) of one batch item.
#[derive(Debug, Clone, Copy)]
struct Block {
    n: usize,
    start: usize,
    len: usize,
}

/// Every batch item's tiles cut into blocks of at most `per_block` tiles.
fn blocks(g: &ConvGeometry, tiling: Tiling, per_block: usize) -> Vec<Block> {
    (0..g.batch)
        .flat_map(|n| {
            (0..tiling.per_item)
                .step_by(per_block)
                .map(move |start| Block {
                    n,
                    start,
                    len: per_block.min(tiling.per_item - start),
                })
        })
        .collect()
}

/// Tiles per parallel task when one block's transforms are split across workers.
const TILES_PER_TASK: usize = 2 * CHUNK;

/// Runs `f(j0, j1)` on the tile ranges of a block of `len` tiles, on all workers.
fn for_tile_ranges(len: usize, f: impl Fn(usize, usize) + Sync) {
    use rayon::prelude::*;
    (0..len.div_ceil(TILES_PER_TASK))
        .into_par_iter()
        .for_each(|task| {
            f(
                task * TILES_PER_TASK,
                ((task + 1) * TILES_PER_TASK).min(len),
            )
        });
}

/// `G g Gᵀ` of one 3 x 3 kernel (row-major), row-major 4 x 4.
#[inline(always)]
fn kernel_tile(k: [f32; 9]) -> [f32; TAPS] {
    // T = G g (4 x 3), then T Gᵀ (4 x 4).
    let mut t = [[0.0f32; 3]; 4];
    for c in 0..3 {
        let (g0, g1, g2) = (k[c], k[3 + c], k[6 + c]);
        t[0][c] = g0;
        t[1][c] = 0.5 * (g0 + g1 + g2);
        t[2][c] = 0.5 * (g0 - g1 + g2);
        t[3][c] = g2;
    }
    let mut u = [0.0f32; TAPS];
    for (r, row) in t.iter().enumerate() {
        let [g0, g1, g2] = *row;
        u[r * 4] = g0;
        u[r * 4 + 1] = 0.5 * (g0 + g1 + g2);
        u[r * 4 + 2] = 0.5 * (g0 - g1 + g2);
        u[r * 4 + 3] = g2;
    }
    u
}

/// `Gᵀ du G` of one transformed kernel gradient (row-major 4 x 4): the 3 x 3 kernel's
/// gradient, row-major. The adjoint of [`kernel_tile`].
#[inline(always)]
fn kernel_grad_tile(du: &[f32; TAPS]) -> [f32; 9] {
    // T = Gᵀ du (3 x 4), then T G (3 x 3).
    let mut t = [[0.0f32; 4]; 3];
    for c in 0..4 {
        let (d0, d1, d2, d3) = (du[c], du[4 + c], du[8 + c], du[12 + c]);
        t[0][c] = d0 + 0.5 * (d1 + d2);
        t[1][c] = 0.5 * (d1 - d2);
        t[2][c] = 0.5 * (d1 + d2) + d3;
    }
    let mut k = [0.0f32; 9];
    for (r, row) in t.iter().enumerate() {
        let [d0, d1, d2, d3] = *row;
        k[r * 3] = d0 + 0.5 * (d1 + d2);
        k[r * 3 + 1] = 0.5 * (d1 - d2);
        k[r * 3 + 2] = 0.5 * (d1 + d2) + d3;
    }
    k
}

multiversioned! {
    /// [`kernel_tile`] of the kernels `(co, ci)` of one output channel `co`, [`CHUNK`] input
    /// channels at a time (a vector lane per kernel): `kernels` holds their nine taps each
    /// (`[ci][3][3]`), and `U[ξ][co][ci]` is written at `u[(ξ * Co + co) * Ci + ci]`.
    ///
    /// # Safety
    /// `u` must hold `16 * Co * Ci` values, and no other thread may write row `co` of any
    /// `U[ξ]` meanwhile.
    unsafe fn kernel_rows(
        kernels: &[f32],
        ci_len: usize,
        co: usize,
        co_len: usize,
        u: &DisjointOut,
    ) / kernel_rows_plain {
        // SAFETY: the caller's contract, passed on.
        unsafe { algorithm::kernel_rows_by_lane::<TAPS, algorithm::F2>(kernels, ci_len, co, co_len, u) }
    }
}

impl algorithm::KernelTile<TAPS> for algorithm::F2 {
    #[inline(always)]
    fn kernel_tile(k: [f32; 9]) -> [f32; TAPS] {
        kernel_tile(k)
    }
}

multiversioned! {
    /// [`kernel_grad_tile`] of the transformed gradients `dU[ξ][co][ci]` of one output
    /// channel `co`, [`CHUNK`] input channels at a time: `du` holds every `dU[ξ]` (row-major
    /// `Co x Ci`), and the nine taps of each are written to `kernels` (`[ci][3][3]`).
    ///
    /// # Safety
    /// None beyond the slices' bounds (a multiversioned function is `unsafe`).
    unsafe fn kernel_grad_rows(
        du: &[f32],
        ci_len: usize,
        co: usize,
        co_len: usize,
        kernels: &mut [f32],
    ) / kernel_grad_rows_plain {
        let mut d = [[0.0f32; CHUNK]; TAPS];
        let mut out = [[0.0f32; CHUNK]; 9];
        for ci in (0..ci_len).step_by(CHUNK) {
            let len = CHUNK.min(ci_len - ci);
            for (xi, lanes) in d.iter_mut().enumerate() {
                let row = &du[(xi * co_len + co) * ci_len + ci..][..len];
                match <&[f32; CHUNK]>::try_from(row) {
                    Ok(whole) => *lanes = *whole,
                    Err(_) => lanes[..len].copy_from_slice(row),
                }
            }
            for lane in 0..CHUNK {
                let k = kernel_grad_tile(&std::array::from_fn(|xi| d[xi][lane]));
                for (row, value) in out.iter_mut().zip(k) {
                    row[lane] = value;
                }
            }
            for (lane, taps) in kernels[9 * ci..][..9 * len].chunks_exact_mut(9).enumerate() {
                for (t, value) in taps.iter_mut().enumerate() {
                    *value = out[t][lane];
                }
            }
        }
    }
}

/// A run of at most [`CHUNK`] consecutive tiles of one tile row, inside one block.
#[derive(Debug, Clone, Copy)]
struct Chunk {
    /// The first tile's index within its block.
    j: usize,
    /// Its tile row and column.
    ty: usize,
    tx: usize,
    /// Tiles in the chunk.
    len: usize,
}

/// The chunks of tiles `j0..j1` of `block`, in order: each ends at the end of its tile row,
/// after [`CHUNK`] tiles or at `j1`.
fn chunks(tiling: Tiling, block: Block, (j0, j1): (usize, usize)) -> impl Iterator<Item = Chunk> {
    let mut j = j0;
    std::iter::from_fn(move || {
        (j < j1).then(|| {
            let tile = block.start + j;
            let (ty, tx) = (tile / tiling.across, tile % tiling.across);
            let len = CHUNK.min(tiling.across - tx).min(j1 - j);
            let chunk = Chunk { j, ty, tx, len };
            j += len;
            chunk
        })
    })
}

multiversioned! {
    /// Writes the transformed input patches of tiles `j0..j1` of `block`:
    /// `patches[(ξ * Ci + ci) * block.len + j]`. `x` is the whole input `[batch, Ci, ih, iw]`.
    ///
    /// # Safety
    /// `patches` must hold `16 * Ci * block.len` values, and no other thread may write the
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
            sweeps::patches_by_chunk::<4, SPAN, TAPS, algorithm::F2>(g, tiling, x, block, range, patches)
        }
    }
}

/// Makes `buffer` hold at least `len` values, not initialised: every value a kernel reads from
/// it, it has written first.
fn grow(buffer: &mut Vec<MaybeUninit<f32>>, len: usize) {
    if buffer.len() < len {
        buffer.resize(len, MaybeUninit::uninit());
    }
}

#[cfg(test)]
mod test_support {
    use crate::kernels::conv::geometry::ConvGeometry;

    /// Geometries of the forward and weight-gradient tests, with blocks of at most this many
    /// tiles: even and odd sizes, padding 1 ("same"), 0 and 2 (a stride-1 input gradient), a
    /// one-pixel input; many blocks (run in parallel, or accumulated), blocks that end inside a
    /// tile row and a short last one; one block per item.
    pub(in crate::kernels) fn cases() -> Vec<(usize, ConvGeometry)> {
        use crate::kernels::test_support::geometry_2d;
        vec![
            (1024, geometry_2d(1, 3, 4, (8, 10), 3, 1, 1, 1)),
            (1024, geometry_2d(2, 5, 3, (9, 11), 3, 1, 1, 1)),
            (1024, geometry_2d(1, 4, 6, (7, 12), 3, 1, 0, 1)),
            (1024, geometry_2d(2, 3, 2, (6, 5), 3, 1, 2, 1)),
            (1024, geometry_2d(1, 2, 3, (3, 3), 3, 1, 1, 1)),
            (1024, geometry_2d(1, 2, 3, (1, 1), 3, 1, 1, 1)),
            (3, geometry_2d(3, 17, 18, (13, 15), 3, 1, 1, 1)),
            (7, geometry_2d(1, 6, 5, (21, 9), 3, 1, 1, 1)),
            (1024, geometry_2d(1, 20, 33, (24, 40), 3, 1, 1, 1)),
        ]
    }

    /// Most relative L2 error of F(4 x 4, 3 x 3) against the definition, as a multiple of
    /// im2col's (its larger transform entries: 2-8x im2col's error measured).
    pub(in crate::kernels) const LARGE_TILE_ERROR_FACTOR: f64 = 12.0;

    /// Relative L2 distance of `a` from the reference `b`.
    pub(in crate::kernels) fn relative_l2(a: &[f32], b: &[f64]) -> f64 {
        let num: f64 = a.iter().zip(b).map(|(a, b)| (*a as f64 - b).powi(2)).sum();
        let den: f64 = b.iter().map(|b| b * b).sum();
        (num / den).sqrt()
    }

    /// Asserts that `fast` (F(2 x 2, 3 x 3)) is about as accurate against the f64 reference
    /// `slow` as `im2col` (the im2col + GEMM result): relative L2 errors within 3x (plus 1e-7).
    pub(in crate::kernels) fn assert_as_accurate(
        g: &ConvGeometry,
        fast: &[f32],
        im2col: &[f32],
        slow: &[f64],
    ) {
        assert_error_within(g, 3.0, fast, im2col, slow);
    }

    /// Asserts that `fast`'s relative L2 error against the f64 reference `slow` is at most
    /// `factor` times `im2col`'s (plus 1e-7).
    pub(in crate::kernels) fn assert_error_within(
        g: &ConvGeometry,
        factor: f64,
        fast: &[f32],
        im2col: &[f32],
        slow: &[f64],
    ) {
        let (e_fast, e_im2col) = (relative_l2(fast, slow), relative_l2(im2col, slow));
        assert!(
            e_fast <= factor * e_im2col + 1e-7,
            "{g:?}: Winograd error {e_fast:e}, im2col {e_im2col:e}"
        );
    }

    /// Asserts `fast` within 1e-5 of `slow` at every element, relative to the largest
    /// reference value (at least 1): a weight gradient's sums cancel, so single elements can be
    /// far smaller than the terms they add up.
    pub(in crate::kernels) fn assert_close(
        what: &str,
        g: &ConvGeometry,
        fast: &[f32],
        slow: &[f64],
    ) {
        assert_eq!(fast.len(), slow.len(), "{what}: lengths");
        let scale = slow.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        for (i, (a, b)) in fast.iter().zip(slow).enumerate() {
            assert!(
                (*a as f64 - b).abs() <= 1e-5 * scale,
                "{what} {g:?} [{i}]: {a} vs {b}"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_support::{geometry_2d, geometry_3d};

    // The per-tile transforms: the definitions that the chunk transforms must equal.

    /// `Bᵀ d B` of one 4 x 4 input patch, row-major.
    pub(in crate::kernels) fn patch_tile(d: &[[f32; 4]; 4]) -> [f32; TAPS] {
        // W = d B (per row), then Bᵀ W (per column).
        let mut w = [[0.0f32; 4]; 4];
        for (r, row) in d.iter().enumerate() {
            w[r] = [
                row[0] - row[2],
                row[1] + row[2],
                row[2] - row[1],
                row[1] - row[3],
            ];
        }
        let mut v = [0.0f32; TAPS];
        for c in 0..4 {
            v[c] = w[0][c] - w[2][c];
            v[4 + c] = w[1][c] + w[2][c];
            v[8 + c] = w[2][c] - w[1][c];
            v[12 + c] = w[1][c] - w[3][c];
        }
        v
    }

    /// `Aᵀ m A` of one 4 x 4 product tile: the 2 x 2 output, row-major.
    pub(in crate::kernels) fn output_tile(m: &[f32; TAPS]) -> [f32; 4] {
        // T = Aᵀ m (2 x 4), then T A (2 x 2).
        let mut t = [[0.0f32; 4]; 2];
        for c in 0..4 {
            t[0][c] = m[c] + m[4 + c] + m[8 + c];
            t[1][c] = m[4 + c] - m[8 + c] - m[12 + c];
        }
        [
            t[0][0] + t[0][1] + t[0][2],
            t[0][1] - t[0][2] - t[0][3],
            t[1][0] + t[1][1] + t[1][2],
            t[1][1] - t[1][2] - t[1][3],
        ]
    }

    /// `A dy Aᵀ` of one 2 x 2 output gradient (row-major): the gradient of the 4 x 4 product
    /// tile, row-major. The adjoint of [`output_tile`].
    pub(in crate::kernels) fn output_grad_tile(dy: [f32; 4]) -> [f32; TAPS] {
        // T = A dy (4 x 2), then T Aᵀ (4 x 4).
        let t = [
            [dy[0], dy[1]],
            [dy[0] + dy[2], dy[1] + dy[3]],
            [dy[0] - dy[2], dy[1] - dy[3]],
            [-dy[2], -dy[3]],
        ];
        let mut m = [0.0f32; TAPS];
        for (r, [a, b]) in t.into_iter().enumerate() {
            m[r * 4] = a;
            m[r * 4 + 1] = a + b;
            m[r * 4 + 2] = a - b;
            m[r * 4 + 3] = -b;
        }
        m
    }

    /// A 4 x 4 patch of 1..16 and the kernel 1..9.
    fn example() -> ([[f32; 4]; 4], [f32; 9]) {
        let d = std::array::from_fn(|r| std::array::from_fn(|c| (r * 4 + c + 1) as f32));
        let k = std::array::from_fn(|i| (i + 1) as f32);
        (d, k)
    }

    /// Sum of `d[oy + r][ox + c] * k[r][c]` over the 3 x 3 window.
    fn window(d: &[[f32; 4]; 4], k: &[f32; 9], oy: usize, ox: usize) -> f32 {
        (0..9).map(|i| d[oy + i / 3][ox + i % 3] * k[i]).sum()
    }

    #[test]
    fn one_tile_is_the_correlation_of_its_patch() {
        let (d, k) = example();
        let (u, v) = (kernel_tile(k), patch_tile(&d));
        let y = output_tile(&std::array::from_fn(|i| u[i] * v[i]));
        // By hand: (1,2,3)·(1,2,3) + (5,6,7)·(4,5,6) + (9,10,11)·(7,8,9) = 14 + 92 + 242.
        assert_eq!(window(&d, &k, 0, 0), 348.0);
        assert_eq!(
            y,
            [
                window(&d, &k, 0, 0),
                window(&d, &k, 0, 1),
                window(&d, &k, 1, 0),
                window(&d, &k, 1, 1),
            ]
        );
    }

    #[test]
    fn the_chunk_transforms_are_the_per_tile_ones() {
        use super::chunks::{WIDTH, output_chunk, output_grad_chunk, patch_chunk};
        use crate::kernels::test_support::values;
        let seq = values(4 * SPAN + TAPS * CHUNK + 2 * WIDTH, 21);
        let rows: [[f32; SPAN]; 4] =
            std::array::from_fn(|r| std::array::from_fn(|c| seq[r * SPAN + c]));
        let m: [[f32; CHUNK]; TAPS] =
            std::array::from_fn(|xi| std::array::from_fn(|t| seq[4 * SPAN + xi * CHUNK + t]));
        let dy: [[f32; WIDTH]; 2] = std::array::from_fn(|r| {
            std::array::from_fn(|c| seq[4 * SPAN + TAPS * CHUNK + r * WIDTH + c])
        });
        let mut v = [[0.0f32; CHUNK]; TAPS];
        patch_chunk(std::array::from_fn(|r| &rows[r]), &mut v);
        let y = output_chunk(std::array::from_fn(|xi| &m[xi]));
        let mut dm = [[0.0f32; CHUNK]; TAPS];
        output_grad_chunk(std::array::from_fn(|r| &dy[r]), &mut dm);
        for t in 0..CHUNK {
            let d = std::array::from_fn(|r| std::array::from_fn(|c| rows[r][2 * t + c]));
            let patch = patch_tile(&d);
            let out = output_tile(&std::array::from_fn(|xi| m[xi][t]));
            let grad = output_grad_tile([
                dy[0][2 * t],
                dy[0][2 * t + 1],
                dy[1][2 * t],
                dy[1][2 * t + 1],
            ]);
            for xi in 0..TAPS {
                assert_eq!(v[xi][t], patch[xi], "patch value {xi} of tile {t}");
                assert_eq!(dm[xi][t], grad[xi], "gradient value {xi} of tile {t}");
            }
            assert_eq!(
                [y[0][2 * t], y[0][2 * t + 1], y[1][2 * t], y[1][2 * t + 1]],
                out,
                "tile {t}"
            );
        }
    }

    #[test]
    fn the_vector_build_of_the_patch_transform_equals_the_plain_one() {
        use crate::kernels::test_support::values;
        // Padding on every side, a tile row longer than a chunk, a block ending mid-row.
        let g = geometry_2d(1, 3, 2, (7, 2 * CHUNK + 9), 3, 1, 1, 1);
        let tiling = Tiling::of(&g, 2);
        let x = values(g.in_channels * g.input_len(), 22);
        let block = Block {
            n: 0,
            start: 1,
            len: tiling.per_item - 2,
        };
        let mut dispatched = vec![f32::NAN; TAPS * g.in_channels * block.len];
        let mut plain = vec![0.0f32; dispatched.len()];
        // SAFETY: both buffers hold the block's patches; one thread writes each.
        unsafe {
            transform_patches(
                &g,
                tiling,
                &x,
                block,
                (0, block.len),
                &DisjointOut::new(&mut dispatched),
            );
            transform_patches_plain(
                &g,
                tiling,
                &x,
                block,
                (0, block.len),
                &DisjointOut::new(&mut plain),
            );
        }
        assert_eq!(dispatched, plain);
    }

    #[test]
    fn chunks_cover_the_range_in_order_within_tile_rows() {
        let tiling = Tiling {
            across: CHUNK + 5,
            per_item: 3 * (CHUNK + 5),
        };
        let block = Block {
            n: 0,
            start: 3,
            len: 2 * CHUNK + 7,
        };
        let mut next = 1;
        for chunk in chunks(tiling, block, (1, block.len)) {
            assert_eq!(chunk.j, next);
            let tile = block.start + chunk.j;
            assert_eq!(
                (chunk.ty, chunk.tx),
                (tile / tiling.across, tile % tiling.across)
            );
            assert!(chunk.len >= 1 && chunk.len <= CHUNK && chunk.tx + chunk.len <= tiling.across);
            next += chunk.len;
        }
        assert_eq!(next, block.len);
    }

    #[test]
    fn the_gradient_transforms_are_the_adjoints() {
        // <output_tile(m), dy> = <m, output_grad_tile(dy)> and <kernel_tile(k), du> =
        // <k, kernel_grad_tile(du)> for every m, dy, k, du: checked on basis vectors.
        for e in 0..TAPS {
            let m: [f32; TAPS] = std::array::from_fn(|i| (i == e) as u8 as f32);
            for f in 0..4 {
                let dy: [f32; 4] = std::array::from_fn(|i| (i == f) as u8 as f32);
                assert_eq!(output_tile(&m)[f], output_grad_tile(dy)[e], "m {e}, dy {f}");
            }
            for f in 0..9 {
                let k: [f32; 9] = std::array::from_fn(|i| (i == f) as u8 as f32);
                assert_eq!(kernel_tile(k)[e], kernel_grad_tile(&m)[f], "du {e}, k {f}");
            }
        }
    }

    #[test]
    fn the_row_kernel_transforms_are_the_per_kernel_ones() {
        // 37 input channels: two whole chunks of lanes and a short one.
        let (ci_len, co_len) = (37, 3);
        let w = crate::kernels::test_support::values(co_len * ci_len * 9, 21);
        let mut u = vec![0.0f32; TAPS * co_len * ci_len];
        let du = crate::kernels::test_support::values(TAPS * co_len * ci_len, 22);
        let mut dw = vec![0.0f32; co_len * ci_len * 9];
        for co in 0..co_len {
            let kernels = &w[co * ci_len * 9..][..ci_len * 9];
            // SAFETY: `u` holds 16 * Co * Ci values; one thread.
            unsafe { kernel_rows(kernels, ci_len, co, co_len, &DisjointOut::new(&mut u)) };
            let row = &mut dw[co * ci_len * 9..][..ci_len * 9];
            // SAFETY: no contract beyond the bounds.
            unsafe { kernel_grad_rows(&du, ci_len, co, co_len, row) };
        }
        for co in 0..co_len {
            for ci in 0..ci_len {
                let k = &w[(co * ci_len + ci) * 9..][..9];
                let tile = kernel_tile(k.try_into().unwrap());
                let dtile: [f32; TAPS] =
                    std::array::from_fn(|xi| du[(xi * co_len + co) * ci_len + ci]);
                for xi in 0..TAPS {
                    assert_eq!(
                        u[(xi * co_len + co) * ci_len + ci],
                        tile[xi],
                        "U {co} {ci} {xi}"
                    );
                }
                assert_eq!(
                    &dw[(co * ci_len + ci) * 9..][..9],
                    &kernel_grad_tile(&dtile)
                );
            }
        }
    }

    #[test]
    fn faster_only_for_unit_stride_3x3_with_enough_work() {
        // (in, out channels), input size, kernel, stride, padding, dilation.
        let g = |(ci, co), size, k, s, p, d| geometry_2d(1, ci, co, size, k, s, p, d);
        let forward = |(ci, co), size, k, s, p, d| use_for_forward(&g((ci, co), size, k, s, p, d));
        let grad = |(ci, co), size, k, s, p, d| use_for_weight_grad(&g((ci, co), size, k, s, p, d));
        assert!(forward((128, 128), (32, 32), 3, 1, 1, 1));
        assert!(forward((256, 128), (34, 34), 3, 1, 0, 1));
        assert!(forward((256, 32), (32, 32), 3, 1, 1, 1));
        assert!(grad((256, 32), (32, 32), 3, 1, 1, 1));
        assert!(grad((128, 128), (32, 32), 3, 1, 1, 1));
        // 64 input channels: too few for the gradient, 80 enough.
        assert!(forward((80, 256), (32, 32), 3, 1, 1, 1));
        assert!(grad((80, 256), (32, 32), 3, 1, 1, 1));
        assert!(forward((64, 192), (32, 32), 3, 1, 1, 1));
        assert!(!grad((64, 192), (32, 32), 3, 1, 1, 1));
        assert!(!forward((15, 512), (32, 32), 3, 1, 1, 1));
        assert!(!forward((128, 128), (32, 32), 3, 2, 1, 1));
        assert!(!forward((128, 128), (32, 32), 3, 1, 2, 2));
        assert!(!forward((128, 128), (32, 32), 5, 1, 2, 1));
        assert!(!forward((128, 1), (32, 32), 3, 1, 1, 1));
        // 480 output positions and more (12 x 40, padding 1: the 1/32 maps of 384 x 1280), not
        // fewer.
        assert!(forward((512, 512), (12, 40), 3, 1, 1, 1));
        assert!(grad((512, 512), (16, 32), 3, 1, 1, 1));
        assert!(!forward((512, 512), (16, 29), 3, 1, 1, 1));
        // The weight gradient from 200 positions.
        assert!(grad((512, 512), (10, 20), 3, 1, 1, 1));
        assert!(!grad((512, 512), (10, 19), 3, 1, 1, 1));
        assert!(!forward((512, 512), (10, 20), 3, 1, 1, 1));
        assert!(!forward((128, 128), (16, 16), 3, 1, 1, 1));
        assert!(grad((128, 128), (16, 16), 3, 1, 1, 1));
        assert!(!grad((128, 128), (14, 14), 3, 1, 1, 1));
        assert!(!use_for_forward(&geometry_3d()));
        assert!(!use_for_weight_grad(&geometry_3d()));
    }

    #[test]
    fn large_tiles_on_large_maps_of_enough_channels() {
        let tiles = |(ci, co), size| forward_tiles(&geometry_2d(1, ci, co, size, 3, 1, 1, 1));
        // From 960 positions: F(4 x 4, 3 x 3), down to balance 10 and 16 channels.
        assert_eq!(tiles((512, 512), (24, 40)), Some(TileSize::Four));
        assert_eq!(tiles((32, 32), (32, 32)), Some(TileSize::Four));
        assert_eq!(tiles((96, 32), (32, 32)), Some(TileSize::Four));
        assert_eq!(tiles((19, 32), (32, 30)), Some(TileSize::Four));
        // 16 x 16 channels: balance 8; 15 input channels: too few.
        assert_eq!(tiles((16, 16), (64, 64)), None);
        assert_eq!(tiles((15, 512), (64, 64)), None);
        // Smaller maps: F(2 x 2, 3 x 3) where its channel rule holds, from 480 positions.
        assert_eq!(tiles((512, 512), (24, 39)), Some(TileSize::Two));
        assert_eq!(tiles((512, 512), (12, 40)), Some(TileSize::Two));
        assert_eq!(tiles((32, 32), (24, 39)), None);
        assert_eq!(tiles((512, 512), (16, 29)), None);
        // The weight gradient: F(4 x 4, 3 x 3) from 80 input and 64 output channels and 3200
        // positions, F(2 x 2, 3 x 3) below.
        let grad = |(ci, co), size| weight_grad_tiles(&geometry_2d(1, ci, co, size, 3, 1, 1, 1));
        assert_eq!(grad((128, 128), (40, 80)), Some(TileSize::Four));
        assert_eq!(grad((192, 64), (40, 80)), Some(TileSize::Four));
        assert_eq!(grad((512, 512), (20, 40)), Some(TileSize::Two));
        assert_eq!(grad((96, 32), (40, 80)), None);
        assert_eq!(grad((64, 128), (40, 80)), None);
    }
}
