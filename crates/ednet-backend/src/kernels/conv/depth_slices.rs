//! 3-D convolutions (stride and dilation 1 in depth) with each input depth slice unfolded once.
//!
//! A `kd x kh x kw` kernel's output depth `d` reads input depths `d - pd .. d - pd + kd`, so
//! plain im2col unfolds every input slice `kd` times, once for each output depth that reads it.
//! Split by the kernel's depth tap `a`, the convolution is a sum of 2-D products:
//! `y[:, d] = Σ_a W_a · S[d - pd + a]`, with `W_a = w[:, :, a]` (`Co x Ci·kh·kw`) and `S[i]` the
//! 2-D unfolding of input slice `i` (`Ci·kh·kw x positions`). Per tile of output positions, the
//! output depths run in order and keep the last `kd` unfolded slices in a ring (slice `i` in
//! slot `i mod kd`): each slice is unfolded once. The weight gradient is the same sum the other
//! way: `dW_a += dy[:, d] · S[d - pd + a]ᵀ`.
//!
//! For the squeezed volume's `3 x 3 x 3` convolutions this unfolds a third as much as
//! [`super::forward::im2col_forward`] and [`super::weight_grad::im2col_weight_grad`]
//! (`cargo bench --workspace --bench volume`); the products are the same.

use rayon::prelude::*;

use crate::kernels::buffers::DisjointOut;
use crate::kernels::buffers::sum_in_order;
use crate::kernels::buffers::uninit::written_by;
use crate::kernels::conv::columns::unfold_tile;
use crate::kernels::conv::geometry::{ConvGeometry, TILE_FLOATS, Tile, tiles};
use crate::kernels::conv::product::{Strided, Update, multiply};

/// Fewest input channels for which unfolding once pays (`cargo bench --bench volume`; see
/// docs/kernels.md): with one input channel the unfolding is small, and the products are
/// three times as many.
const MIN_IN_CHANNELS: usize = 16;

/// Whether this convolution runs here: enough input channels ([`MIN_IN_CHANNELS`]) and a
/// shape that [`fits`].
pub fn applies(g: &ConvGeometry) -> bool {
    g.in_channels >= MIN_IN_CHANNELS && fits(g)
}

/// Whether [`forward`] and [`weight_grad`] compute this convolution: a kernel deeper than 1
/// with depth stride and dilation 1, and paddings before and after smaller than the kernel (so
/// that every output depth reads an input slice).
pub fn fits(g: &ConvGeometry) -> bool {
    g.kernel[0] > 1
        && g.stride[0] == 1
        && g.dilation[0] == 1
        && g.padding[0] < g.kernel[0]
        && g.output[0] <= g.input[0] + g.padding[0]
}

/// The geometry of one depth slice: the 2-D convolution of input slices by one depth tap,
/// over the full 3-D tensors (a tile's `depth` then names the input slice it unfolds).
fn slice_geometry(g: &ConvGeometry) -> ConvGeometry {
    ConvGeometry {
        output: [g.input[0], g.output[1], g.output[2]],
        kernel: [1, g.kernel[1], g.kernel[2]],
        stride: [1, g.stride[1], g.stride[2]],
        padding: [0, g.padding[1], g.padding[2]],
        dilation: [1, g.dilation[1], g.dilation[2]],
        ..g.clone()
    }
}

/// The tiles of one output plane per batch item (depth 0 stands for every output depth).
fn plane_tiles(g: &ConvGeometry, tile_floats: usize) -> Vec<Tile> {
    let plane = ConvGeometry {
        output: [1, g.output[1], g.output[2]],
        ..slice_geometry(g)
    };
    tiles(&plane, tile_floats)
}

/// `w` (`[Co, Ci, kd, kh, kw]`) regrouped by depth tap: `kd` row-major `Co x Ci·kh·kw`
/// matrices.
fn by_depth_tap(g: &ConvGeometry, w: &[f32]) -> Vec<f32> {
    regroup(g, w, true)
}

/// The inverse of [`by_depth_tap`].
fn from_depth_taps(g: &ConvGeometry, by_tap: &[f32]) -> Vec<f32> {
    regroup(g, by_tap, false)
}

/// Moves each `kh·kw` run of taps between the `[Co, Ci, kd]` order (`w`) and the `[kd, Co,
/// Ci]` order: to the latter when `to_taps`, back otherwise.
fn regroup(g: &ConvGeometry, values: &[f32], to_taps: bool) -> Vec<f32> {
    let kd = g.kernel[0];
    let taps = g.kernel[1] * g.kernel[2];
    let rows = g.out_channels * g.in_channels;
    let mut out = vec![0.0; values.len()];
    for a in 0..kd {
        for row in 0..rows {
            let (by_row, by_tap) = ((row * kd + a) * taps, (a * rows + row) * taps);
            let (from, to) = if to_taps {
                (by_row, by_tap)
            } else {
                (by_tap, by_row)
            };
            out[to..][..taps].copy_from_slice(&values[from..][..taps]);
        }
    }
    out
}

/// The last `kd` unfolded input slices of one tile, slice `i` in slot `i mod kd`; reused
/// from tile to tile of one task.
struct SliceRing<'a> {
    slice: ConvGeometry,
    x: &'a [f32],
    tile: Tile,
    slots: Vec<Vec<f32>>,
    held: Vec<Option<usize>>,
}

impl<'a> SliceRing<'a> {
    fn new(g: &ConvGeometry, x: &'a [f32]) -> Self {
        let kd = g.kernel[0];
        SliceRing {
            slice: slice_geometry(g),
            x,
            tile: Tile {
                n: 0,
                depth: 0,
                range: (0, 0),
            },
            slots: vec![Vec::new(); kd],
            held: vec![None; kd],
        }
    }

    /// Rows of an unfolded slice: `Ci·kh·kw`.
    fn rows(&self) -> usize {
        self.slice.in_channels * self.slice.kernel_len()
    }

    /// Starts on `tile`: no slice is held.
    fn start(&mut self, tile: Tile) {
        self.tile = tile;
        self.held.fill(None);
    }

    /// Input slice `i` of the tile unfolded (`rows x positions`, row-major), unfolded now if
    /// it is not held.
    fn get(&mut self, i: usize) -> *const f32 {
        let slot = i % self.slots.len();
        if self.held[slot] != Some(i) {
            let tile = Tile {
                depth: i,
                ..self.tile
            };
            unfold_tile(&self.slice, self.x, tile, &mut self.slots[slot]);
            self.held[slot] = Some(i);
        }
        self.slots[slot].as_ptr()
    }
}

/// The input slices output depth `d` reads, as (depth tap, input slice).
fn taps_of(g: &ConvGeometry, d: usize) -> impl Iterator<Item = (usize, usize)> {
    let (pd, in_d) = (g.padding[0], g.input[0]);
    (0..g.kernel[0]).filter_map(move |a| {
        let i = (d + a).checked_sub(pd)?;
        (i < in_d).then_some((a, i))
    })
}

/// The forward output `[batch, Co, output...]` of convolving `x` with `w` (`[Co, Ci, kd, kh,
/// kw]`), no bias, for a geometry that [`fits`].
pub fn forward(g: &ConvGeometry, x: &[f32], w: &[f32]) -> Vec<f32> {
    forward_tiled(g, x, w, TILE_FLOATS)
}

/// [`forward`] with a ring of unfolded slices of at most about `tile_floats` values.
fn forward_tiled(g: &ConvGeometry, x: &[f32], w: &[f32], tile_floats: usize) -> Vec<f32> {
    assert!(fits(g), "depth slices do not fit {g:?}");
    assert_eq!(x.len(), g.batch * g.in_channels * g.input_len(), "x size");
    assert_eq!(w.len(), g.weight_len(), "weight size");
    let w = by_depth_tap(g, w);
    let tiles = plane_tiles(g, tile_floats / g.kernel[0]);
    let workers = rayon::current_num_threads().max(1);
    let len = g.batch * g.out_channels * g.output_len();
    let write = |y: &mut [std::mem::MaybeUninit<f32>]| {
        let out = DisjointOut::uninit(y);
        let run = |share: &[Tile], parallelism| {
            let mut ring = SliceRing::new(g, x);
            for tile in share {
                // SAFETY: each tile writes its own positions of every output depth and channel.
                unsafe { tile_forward(g, &w, *tile, &mut ring, &out, parallelism) };
            }
        };
        if tiles.len() < 2 * workers {
            run(&tiles, gemm::Parallelism::Rayon(0));
        } else {
            // Two shares per worker, for balance; one ring of slices per share.
            tiles
                .par_chunks(tiles.len().div_ceil(2 * workers))
                .for_each(|share| run(share, gemm::Parallelism::None));
        }
    };
    // SAFETY: the tiles cover every position of the output plane, and every output depth reads
    // at least one input slice ([`fits`]), whose product writes every channel.
    unsafe { written_by(len, write) }
}

/// Writes the tile's positions of every output depth.
///
/// # Safety
/// `out` must point to the output buffer of `g`; no other thread may write this tile.
unsafe fn tile_forward(
    g: &ConvGeometry,
    w: &[f32],
    tile: Tile,
    ring: &mut SliceRing<'_>,
    out: &DisjointOut,
    parallelism: gemm::Parallelism,
) {
    ring.start(tile);
    let (rows, positions) = (ring.rows(), tile.positions());
    let plane = g.output[1] * g.output[2];
    let tap_len = g.out_channels * rows;
    for d in 0..g.output[0] {
        let offset = (tile.n * g.out_channels * g.output[0] + d) * plane + tile.range.0;
        for (k, (a, i)) in taps_of(g, d).enumerate() {
            let s = ring.get(i);
            // SAFETY: `out + offset` starts Co rows of `positions` values `output_len` apart in
            // the output; `w` holds W_a (Co x rows, row-major); `s` is rows x positions.
            unsafe {
                multiply(
                    (g.out_channels, positions, rows),
                    Strided::rows(
                        out.rows(offset, g.out_channels, positions, g.output_len()),
                        g.output_len(),
                    ),
                    Update::for_term(k),
                    Strided::rows(w.as_ptr().add(a * tap_len), rows),
                    Strided::rows(s, positions),
                    parallelism,
                );
            }
        }
    }
}

/// The weight gradient (`[Co, Ci, kd, kh, kw]`) of a convolution with input `x` and output
/// gradient `dy`, for a geometry that [`fits`].
pub fn weight_grad(g: &ConvGeometry, x: &[f32], dy: &[f32]) -> Vec<f32> {
    weight_grad_tiled(g, x, dy, TILE_FLOATS)
}

/// [`weight_grad`] with a ring of unfolded slices of at most about `tile_floats` values.
fn weight_grad_tiled(g: &ConvGeometry, x: &[f32], dy: &[f32], tile_floats: usize) -> Vec<f32> {
    assert!(fits(g), "depth slices do not fit {g:?}");
    assert_eq!(x.len(), g.batch * g.in_channels * g.input_len(), "x size");
    assert_eq!(
        dy.len(),
        g.batch * g.out_channels * g.output_len(),
        "dy size"
    );
    let tiles = plane_tiles(g, tile_floats / g.kernel[0]);
    let workers = rayon::current_num_threads().max(1);
    let by_tap = if tiles.len() < 2 * workers {
        sum_of_tiles(g, x, dy, &tiles, gemm::Parallelism::Rayon(0))
    } else {
        let per_worker = tiles.len().div_ceil(workers);
        let partial: Vec<Vec<f32>> = tiles
            .par_chunks(per_worker)
            .map(|chunk| sum_of_tiles(g, x, dy, chunk, gemm::Parallelism::None))
            .collect();
        sum_in_order(partial, g.weight_len())
    };
    from_depth_taps(g, &by_tap)
}

/// The tiles' contributions summed, grouped by depth tap ([`by_depth_tap`]'s layout).
fn sum_of_tiles(
    g: &ConvGeometry,
    x: &[f32],
    dy: &[f32],
    tiles: &[Tile],
    parallelism: gemm::Parallelism,
) -> Vec<f32> {
    let mut acc = vec![0.0; g.weight_len()];
    let mut ring = SliceRing::new(g, x);
    for tile in tiles {
        tile_weight_grad(g, dy, *tile, &mut ring, &mut acc, parallelism);
    }
    acc
}

/// Adds the tile's contribution of every output depth to `acc` (grouped by depth tap).
fn tile_weight_grad(
    g: &ConvGeometry,
    dy: &[f32],
    tile: Tile,
    ring: &mut SliceRing<'_>,
    acc: &mut [f32],
    parallelism: gemm::Parallelism,
) {
    ring.start(tile);
    let (rows, positions) = (ring.rows(), tile.positions());
    let plane = g.output[1] * g.output[2];
    let tap_len = g.out_channels * rows;
    assert_eq!(acc.len(), g.kernel[0] * tap_len, "accumulator size");
    for d in 0..g.output[0] {
        let offset = (tile.n * g.out_channels * g.output[0] + d) * plane + tile.range.0;
        let dy_tile = &dy[offset..];
        for (a, i) in taps_of(g, d) {
            let s = ring.get(i);
            let dw = &mut acc[a * tap_len..][..tap_len];
            // SAFETY: `dw` is Co x rows row-major; `dy_tile` holds Co rows of `positions`
            // values `output_len` apart; `s` is rows x positions, read transposed.
            unsafe {
                multiply(
                    (g.out_channels, rows, positions),
                    Strided::rows(dw.as_mut_ptr(), rows),
                    Update::Add,
                    Strided::rows(dy_tile.as_ptr(), g.output_len()),
                    Strided::transposed(s, positions),
                    parallelism,
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_support::{
        assert_matches, at_thread_counts, naive_forward, naive_weight_grad, values,
    };

    fn geometry(
        batch: usize,
        (ci, co): (usize, usize),
        input: [usize; 3],
        kernel: [usize; 3],
        padding: [usize; 3],
        stride_hw: usize,
    ) -> ConvGeometry {
        let size = |i: usize, s: usize| (input[i] + 2 * padding[i] - kernel[i]) / s + 1;
        ConvGeometry {
            batch,
            in_channels: ci,
            out_channels: co,
            input,
            output: [size(0, 1), size(1, stride_hw), size(2, stride_hw)],
            kernel,
            stride: [1, stride_hw, stride_hw],
            padding,
            dilation: [1, 1, 1],
        }
    }

    fn cases() -> Vec<(usize, ConvGeometry)> {
        vec![
            // The squeezed volume's shape, small; one ring for the whole plane.
            (
                TILE_FLOATS,
                geometry(1, (4, 3), [6, 5, 7], [3, 3, 3], [1, 1, 1], 1),
            ),
            // Batch 2, no depth padding (fewer output depths), strided in the plane.
            (
                TILE_FLOATS,
                geometry(2, (3, 2), [5, 9, 8], [3, 3, 3], [0, 1, 1], 2),
            ),
            // A deeper kernel, uneven, with padding 2 and a one-channel output.
            (
                TILE_FLOATS,
                geometry(1, (2, 1), [7, 6, 6], [5, 3, 1], [2, 1, 0], 1),
            ),
            // Many small tiles (run in parallel), a short last one.
            (
                3 * 36 * 64,
                geometry(2, (4, 5), [4, 20, 13], [3, 3, 3], [1, 1, 1], 1),
            ),
            // A one-channel input (the last layer's input gradient).
            (
                TILE_FLOATS,
                geometry(1, (1, 6), [6, 5, 7], [3, 3, 3], [1, 1, 1], 1),
            ),
        ]
    }

    #[test]
    fn the_forward_matches_the_definition_and_im2col() {
        for (tile_floats, g) in cases() {
            assert!(fits(&g));
            let x = values(g.batch * g.in_channels * g.input_len(), 3);
            let w = values(g.weight_len(), 4);
            let slow = naive_forward(&g, &x, &w);
            let im2col = crate::kernels::conv::forward::im2col_forward(&g, &x, &w);
            at_thread_counts(|threads| {
                let fast = forward_tiled(&g, &x, &w, tile_floats);
                assert_matches(&format!("forward {g:?} on {threads} threads"), &fast, &slow);
                assert_matches(&format!("forward vs im2col {g:?}"), &fast, &im2col);
            });
        }
    }

    #[test]
    fn the_weight_gradient_matches_the_definition_and_im2col() {
        for (tile_floats, g) in cases() {
            let x = values(g.batch * g.in_channels * g.input_len(), 5);
            let dy = values(g.batch * g.out_channels * g.output_len(), 6);
            let slow = naive_weight_grad(&g, &x, &dy);
            let im2col = crate::kernels::conv::weight_grad::im2col_weight_grad(&g, &x, &dy);
            at_thread_counts(|threads| {
                let fast = weight_grad_tiled(&g, &x, &dy, tile_floats);
                let what = format!("weight grad {g:?} on {threads} threads");
                assert_matches(&what, &fast, &slow);
                assert_matches(&format!("weight grad vs im2col {g:?}"), &fast, &im2col);
            });
        }
    }

    #[test]
    fn tap_regrouping_round_trips() {
        let g = geometry(1, (3, 2), [4, 4, 4], [3, 2, 2], [1, 0, 0], 1);
        let w = values(g.weight_len(), 7);
        let by_tap = by_depth_tap(&g, &w);
        // W_a[co][ci][b][c] = w[co][ci][a][b][c]: co 1, ci 2, a 2, (b, c) = (1, 0).
        let (kd, taps, rows) = (3, 4, 6);
        assert_eq!(
            by_tap[(2 * rows + 3 + 2) * taps + 2],
            w[((3 + 2) * kd + 2) * taps + 2]
        );
        assert_eq!(from_depth_taps(&g, &by_tap), w);
    }

    #[test]
    fn only_depth_stride_and_dilation_one_fit() {
        let g = geometry(1, (2, 2), [5, 5, 5], [3, 3, 3], [1, 1, 1], 1);
        assert!(fits(&g));
        let variants = [
            ConvGeometry {
                stride: [2, 1, 1],
                ..g.clone()
            },
            ConvGeometry {
                dilation: [2, 1, 1],
                ..g.clone()
            },
            ConvGeometry {
                kernel: [1, 3, 3],
                ..g.clone()
            },
            ConvGeometry {
                padding: [3, 1, 1],
                ..g.clone()
            },
            // Trailing padding of the whole kernel: the last output depth reads no slice.
            ConvGeometry {
                output: [7, 5, 5],
                ..g.clone()
            },
        ];
        for variant in variants {
            assert!(!fits(&variant), "{variant:?}");
        }
        // The squeezed volume's layers: 32 input channels run here, one does not.
        let volume = geometry(1, (32, 32), [24, 5, 10], [3, 3, 3], [1, 1, 1], 1);
        assert!(applies(&volume));
        assert!(!applies(&ConvGeometry {
            in_channels: 1,
            ..volume
        }));
    }
}
