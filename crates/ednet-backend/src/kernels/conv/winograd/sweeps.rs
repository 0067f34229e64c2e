//! The loops over a block's chunks that both tile sizes share: reading a chunk's input rows
//! (zeros in the padding), its output-gradient rows, and writing its output rows, around a
//! tile size's own chunk transforms. Always inlined, so that each multiversioned caller
//! compiles them with its transform and its instructions.
//!
//! The transforms are the associated functions of [`PatchChunk`], [`OutputChunk`] and
//! [`OutputGradChunk`], called directly: a function passed as a value was called through a
//! separately compiled shim, with the baseline instructions (SSE on x86-64) whatever its
//! caller's.

use super::chunks::{CHUNK, copy_short, store};
use super::{Block, DisjointOut, Tiling, chunks};
use crate::kernels::conv::geometry::ConvGeometry;

/// A tile size's input transform of a chunk: `ROWS` input rows of `SPAN` columns under the
/// chunk, from its first tile's first column, into `TAPS` values per tile (`v[ξ][t]`).
pub(super) trait PatchChunk<const ROWS: usize, const SPAN: usize, const TAPS: usize> {
    /// Transforms the chunk's rows.
    fn patch_chunk(rows: [&[f32; SPAN]; ROWS], v: &mut [[f32; CHUNK]; TAPS]);
}

/// A tile size's output transform of a chunk: `TAPS` products per tile (`m[ξ][t]`) into the
/// chunk's `ROWS` output rows of `WIDTH` columns.
pub(super) trait OutputChunk<const ROWS: usize, const WIDTH: usize, const TAPS: usize> {
    /// Transforms the chunk's products.
    fn output_chunk(m: [&[f32; CHUNK]; TAPS]) -> [[f32; WIDTH]; ROWS];
}

/// The adjoint of an [`OutputChunk`]: the chunk's `ROWS` output-gradient rows of `WIDTH`
/// columns into the gradients of its `TAPS` products per tile.
pub(super) trait OutputGradChunk<const ROWS: usize, const WIDTH: usize, const TAPS: usize> {
    /// Transforms the chunk's output gradients.
    fn output_grad_chunk(dy: [&[f32; WIDTH]; ROWS], m: &mut [[f32; CHUNK]; TAPS]);
}

/// Copies `src` into `dst` (equal lengths): as [`copy_short`] when the arrays are short
/// enough for it (`N < 64`, known when compiling), by `copy_from_slice` otherwise.
#[inline(always)]
fn copy_run<const N: usize>(src: &[f32], dst: &mut [f32]) {
    if N < 64 {
        assert_eq!(src.len(), dst.len(), "copied lengths");
        // SAFETY: both hold `src.len() <= N < 64` values.
        unsafe { copy_short(src.as_ptr(), dst.as_mut_ptr(), src.len()) };
    } else {
        dst.copy_from_slice(src);
    }
}

/// Writes the transformed input patches of tiles `range` of `block` with tiles of
/// `ROWS - 2` outputs, `ROWS` input rows of `SPAN` columns per chunk: `T`'s [`PatchChunk`]
/// turns them into `TAPS` values per tile, stored at `patches[(ξ * Ci + ci) * block.len + j]`.
///
/// # Safety
/// `patches` must hold `TAPS * Ci * block.len` values, and no other thread may write the
/// patches of these tiles meanwhile.
#[inline(always)]
pub(super) unsafe fn patches_by_chunk<
    const ROWS: usize,
    const SPAN: usize,
    const TAPS: usize,
    T: PatchChunk<ROWS, SPAN, TAPS>,
>(
    g: &ConvGeometry,
    tiling: Tiling,
    x: &[f32],
    block: Block,
    range: (usize, usize),
    patches: &DisjointOut,
) {
    let ci_len = g.in_channels;
    let nb = block.len;
    let [_, ih, iw] = g.input;
    let plane = ih * iw;
    let item = &x[block.n * ci_len * plane..][..ci_len * plane];
    let (ph, pw) = (g.padding[1] as isize, g.padding[2] as isize);
    let (ih, iw) = (ih as isize, iw as isize);
    let mut edge = [[0.0f32; SPAN]; ROWS];
    let mut v = [[0.0f32; CHUNK]; TAPS];
    for chunk in chunks(tiling, block, range) {
        let side = ROWS as isize - 2;
        let (r0, c0) = (side * chunk.ty as isize - ph, side * chunk.tx as isize - pw);
        let inside = r0 >= 0 && c0 >= 0 && r0 + ROWS as isize <= ih && c0 + SPAN as isize <= iw;
        // The columns of the chunk's span inside the input (for chunks at an edge).
        let (first, last) = (c0.max(0), (c0 + SPAN as isize).min(iw));
        for ci in 0..ci_len {
            let channel = &item[ci * plane..][..plane];
            if inside {
                let base = (r0 * iw + c0) as usize;
                let rows = std::array::from_fn(|r| {
                    let at = base + r * iw as usize;
                    <&[f32; SPAN]>::try_from(&channel[at..at + SPAN]).expect("a span")
                });
                T::patch_chunk(rows, &mut v);
            } else {
                // Positions in the padding read zeros.
                for (r, row) in edge.iter_mut().enumerate() {
                    *row = [0.0; SPAN];
                    let y = r0 + r as isize;
                    if (0..ih).contains(&y) && first < last {
                        let src = &channel[(y * iw + first) as usize..(y * iw + last) as usize];
                        let dst = &mut row[(first - c0) as usize..(last - c0) as usize];
                        copy_run::<SPAN>(src, dst);
                    }
                }
                T::patch_chunk(std::array::from_fn(|r| &edge[r]), &mut v);
            }
            for (xi, values) in v.iter().enumerate() {
                // SAFETY: `(ξ * Ci + ci) * nb + j ..` + len is inside the patches, and these
                // tiles are ours.
                unsafe {
                    store(
                        values,
                        patches.span((xi * ci_len + ci) * nb + chunk.j, chunk.len),
                        chunk.len,
                    )
                };
            }
        }
    }
}

/// Transforms the products of the block's tiles `range` (tiles of `side = ROWS` outputs)
/// into their output positions with `T`'s [`OutputChunk`], which gives a chunk's `ROWS`
/// output rows of `WIDTH` columns (an overhanging tile's positions past the output are
/// dropped).
///
/// # Safety
/// `products` must hold the block's products, `out` the whole output, and no other thread
/// may write these tiles' positions meanwhile.
#[inline(always)]
pub(super) unsafe fn outputs_by_chunk<
    const ROWS: usize,
    const WIDTH: usize,
    const TAPS: usize,
    T: OutputChunk<ROWS, WIDTH, TAPS>,
>(
    g: &ConvGeometry,
    tiling: Tiling,
    block: Block,
    range: (usize, usize),
    (products, out): (&DisjointOut, &DisjointOut),
) {
    let co_len = g.out_channels;
    let nb = block.len;
    let [_, oh, ow] = g.output;
    let plane = oh * ow;
    let item = block.n * co_len * plane;
    let mut short = [[0.0f32; CHUNK]; TAPS];
    for chunk in chunks(tiling, block, range) {
        let (y0, x0) = (ROWS * chunk.ty, ROWS * chunk.tx);
        let (rows, cols) = ((oh - y0).min(ROWS), (ow - x0).min(ROWS * chunk.len));
        for co in 0..co_len {
            // SAFETY: row `ξ * Co + co` of the products holds the block's tiles, these among
            // them; a short chunk's values are copied into a whole one.
            let y = unsafe {
                let at = |xi: usize| products.span((xi * co_len + co) * nb + chunk.j, chunk.len);
                if chunk.len == CHUNK {
                    T::output_chunk(std::array::from_fn(|xi| &*at(xi).cast::<[f32; CHUNK]>()))
                } else {
                    for (xi, values) in short.iter_mut().enumerate() {
                        copy_short(at(xi), values.as_mut_ptr(), chunk.len);
                    }
                    T::output_chunk(std::array::from_fn(|xi| &short[xi]))
                }
            };
            let at = item + co * plane + y0 * ow + x0;
            for (r, values) in y.iter().enumerate().take(rows) {
                // SAFETY: `cols` positions of output row `y0 + r` from `x0`: this chunk's, in
                // the output.
                unsafe { store(values, out.span(at + r * ow, cols), cols) };
            }
        }
    }
}

/// Writes `dM = A dY Aᵀ` of the block's tiles `range` (tiles of `side = ROWS` outputs) with
/// `T`'s [`OutputGradChunk`], which takes a chunk's `ROWS` output-gradient rows of `WIDTH`
/// columns:
/// `grads[(ξ * Co + co) * block.len + j]` (positions past the output have no gradient).
///
/// # Safety
/// `grads` must hold `TAPS * Co * block.len` values, and no other thread may write the
/// gradients of these tiles meanwhile.
#[inline(always)]
pub(super) unsafe fn grads_by_chunk<
    const ROWS: usize,
    const WIDTH: usize,
    const TAPS: usize,
    T: OutputGradChunk<ROWS, WIDTH, TAPS>,
>(
    g: &ConvGeometry,
    tiling: Tiling,
    dy: &[f32],
    block: Block,
    range: (usize, usize),
    grads: &DisjointOut,
) {
    let co_len = g.out_channels;
    let nb = block.len;
    let [_, oh, ow] = g.output;
    let plane = oh * ow;
    let item = &dy[block.n * co_len * plane..][..co_len * plane];
    let mut edge = [[0.0f32; WIDTH]; ROWS];
    let mut m = [[0.0f32; CHUNK]; TAPS];
    for chunk in chunks(tiling, block, range) {
        let (y0, x0) = (ROWS * chunk.ty, ROWS * chunk.tx);
        let (rows, cols) = ((oh - y0).min(ROWS), (ow - x0).min(ROWS * chunk.len));
        let whole = rows == ROWS && cols == WIDTH;
        for co in 0..co_len {
            let at = co * plane + y0 * ow + x0;
            if whole {
                let rows = std::array::from_fn(|r| {
                    let start = at + r * ow;
                    <&[f32; WIDTH]>::try_from(&item[start..start + WIDTH]).expect("a chunk")
                });
                T::output_grad_chunk(rows, &mut m);
            } else {
                for (r, row) in edge.iter_mut().enumerate() {
                    *row = [0.0; WIDTH];
                    if r < rows {
                        copy_run::<WIDTH>(&item[at + r * ow..][..cols], &mut row[..cols]);
                    }
                }
                T::output_grad_chunk(std::array::from_fn(|r| &edge[r]), &mut m);
            }
            for (xi, values) in m.iter().enumerate() {
                // SAFETY: `(ξ * Co + co) * nb + j ..` + len is inside the gradients, and these
                // tiles are ours.
                unsafe {
                    store(
                        values,
                        grads.span((xi * co_len + co) * nb + chunk.j, chunk.len),
                        chunk.len,
                    )
                };
            }
        }
    }
}
