//! The tile transforms on chunks of [`CHUNK`] horizontally adjacent tiles of one channel, written
//! as loops over the chunk's tiles so that the compiler turns each into vector instructions
//! (one lane per tile), and compiled for the widest vector unit the CPU has
//! ([`multiversioned!`]). The per-tile definitions they must equal are
//! [`super::tests::patch_tile`], [`super::tests::output_tile`] and
//! [`super::tests::output_grad_tile`].

use super::TAPS;
use super::algorithm::F2;
pub(super) use crate::kernels::simd::short_copy::copy_short;

/// Tiles per chunk: one AVX-512 vector of floats, two AVX2 vectors.
pub(super) const CHUNK: usize = 16;

/// Input columns a chunk's patches cover: two per tile and the last tile's two extra.
pub(super) const SPAN: usize = 2 * CHUNK + 2;

/// Output (or output-gradient) columns of a chunk: two per tile.
pub(super) const WIDTH: usize = 2 * CHUNK;

pub(super) use crate::kernels::simd::multiversioned;

/// Copies the first `len` values of `values` to `dst`: a whole array as one fixed-size copy,
/// a shorter run as [`copy_short`].
///
/// # Safety
/// `dst` must be valid for `len <= N` writes.
#[inline(always)]
pub(super) unsafe fn store<const N: usize>(values: &[f32; N], dst: *mut f32, len: usize) {
    // SAFETY: the caller's contract.
    unsafe {
        if len == N {
            dst.cast::<[f32; N]>().write_unaligned(*values);
        } else {
            copy_short(values.as_ptr(), dst, len);
        }
    }
}

/// `Bᵀ d B` of the chunk's tiles: `rows` are the four input rows under the chunk, from the
/// first tile's left column (tile `t`'s patch is columns `2t..2t + 4`); `v[ξ][t]` is value `ξ`
/// of tile `t`'s transformed patch.
#[inline(always)]
pub(super) fn patch_chunk(rows: [&[f32; SPAN]; 4], v: &mut [[f32; CHUNK]; TAPS]) {
    // W = d B per row: w[r][c][t].
    let mut w = [[[0.0f32; CHUNK]; 4]; 4];
    for (r, row) in rows.into_iter().enumerate() {
        let (mut even, mut odd) = ([0.0f32; CHUNK + 1], [0.0f32; CHUNK + 1]);
        for t in 0..CHUNK + 1 {
            even[t] = row[2 * t];
            odd[t] = row[2 * t + 1];
        }
        // Tile t's row is (even[t], odd[t], even[t + 1], odd[t + 1]).
        for t in 0..CHUNK {
            w[r][0][t] = even[t] - even[t + 1];
            w[r][1][t] = odd[t] + even[t + 1];
            w[r][2][t] = even[t + 1] - odd[t];
            w[r][3][t] = odd[t] - odd[t + 1];
        }
    }
    // Bᵀ W per column.
    for c in 0..4 {
        for t in 0..CHUNK {
            v[c][t] = w[0][c][t] - w[2][c][t];
            v[4 + c][t] = w[1][c][t] + w[2][c][t];
            v[8 + c][t] = w[2][c][t] - w[1][c][t];
            v[12 + c][t] = w[1][c][t] - w[3][c][t];
        }
    }
}

/// `Aᵀ m A` of the chunk's tiles (`m[ξ][t]`): the two output rows under the chunk, tile `t`'s
/// outputs at columns `2t` and `2t + 1`.
#[inline(always)]
pub(super) fn output_chunk(m: [&[f32; CHUNK]; TAPS]) -> [[f32; WIDTH]; 2] {
    let mut y = [[0.0f32; WIDTH]; 2];
    for t in 0..CHUNK {
        // T = Aᵀ m (2 x 4), then T A (2 x 2), in the per-tile order of additions.
        let top = |c: usize| m[c][t] + m[4 + c][t] + m[8 + c][t];
        let bottom = |c: usize| m[4 + c][t] - m[8 + c][t] - m[12 + c][t];
        let (t0, t1, t2, t3) = (top(0), top(1), top(2), top(3));
        let (b0, b1, b2, b3) = (bottom(0), bottom(1), bottom(2), bottom(3));
        y[0][2 * t] = t0 + t1 + t2;
        y[0][2 * t + 1] = t1 - t2 - t3;
        y[1][2 * t] = b0 + b1 + b2;
        y[1][2 * t + 1] = b1 - b2 - b3;
    }
    y
}

/// `A dy Aᵀ` of the chunk's tiles: `dy` the two output-gradient rows under the chunk (tile
/// `t`'s at columns `2t` and `2t + 1`); `m[ξ][t]` the gradient of tile `t`'s product value `ξ`.
/// The adjoint of [`output_chunk`].
#[inline(always)]
pub(super) fn output_grad_chunk(dy: [&[f32; WIDTH]; 2], m: &mut [[f32; CHUNK]; TAPS]) {
    for t in 0..CHUNK {
        let (d0, d1, d2, d3) = (
            dy[0][2 * t],
            dy[0][2 * t + 1],
            dy[1][2 * t],
            dy[1][2 * t + 1],
        );
        // T = A dy (4 x 2), then T Aᵀ (4 x 4).
        let rows = [(d0, d1), (d0 + d2, d1 + d3), (d0 - d2, d1 - d3), (-d2, -d3)];
        for (r, (a, b)) in rows.into_iter().enumerate() {
            m[r * 4][t] = a;
            m[r * 4 + 1][t] = a + b;
            m[r * 4 + 2][t] = a - b;
            m[r * 4 + 3][t] = -b;
        }
    }
}

impl super::sweeps::PatchChunk<4, SPAN, TAPS> for F2 {
    #[inline(always)]
    fn patch_chunk(rows: [&[f32; SPAN]; 4], v: &mut [[f32; CHUNK]; TAPS]) {
        patch_chunk(rows, v)
    }
}

impl super::sweeps::OutputChunk<2, WIDTH, TAPS> for F2 {
    #[inline(always)]
    fn output_chunk(m: [&[f32; CHUNK]; TAPS]) -> [[f32; WIDTH]; 2] {
        output_chunk(m)
    }
}

impl super::sweeps::OutputGradChunk<2, WIDTH, TAPS> for F2 {
    #[inline(always)]
    fn output_grad_chunk(dy: [&[f32; WIDTH]; 2], m: &mut [[f32; CHUNK]; TAPS]) {
        output_grad_chunk(dy, m)
    }
}
