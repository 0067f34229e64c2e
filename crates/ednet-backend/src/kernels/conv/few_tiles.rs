//! Convolutions of small feature maps, whose positions make fewer tiles than the workers can
//! share evenly (`5 x 10` or `10 x 20` maps of 512-1024 channels: one to four tiles, often of
//! unequal size). Every tile is unfolded once, up front, and the matrix products are split by
//! output channel as well: each task multiplies one tile by one range of output channels.
//! The forward tasks write disjoint parts of the output; the weight-gradient tasks own disjoint
//! rows of the gradient and add the tiles up in order, so no partial sums are needed.

use std::marker::PhantomData;

use rayon::prelude::*;

use crate::kernels::buffers::DisjointOut;
use crate::kernels::conv::columns::columns;
use crate::kernels::conv::geometry::{ConvGeometry, Tile};
use crate::kernels::conv::product::{Strided, Update, multiply};

/// Tasks per worker to aim for, so that unequal tiles still share out evenly.
const TASKS_PER_WORKER: usize = 4;

/// Fewest output channels per task (narrower products run slower per multiply).
const MIN_CHANNELS_PER_TASK: usize = 32;

/// Tiles per worker below which the tiles alone do not share out evenly.
const FEW_TILES_PER_WORKER: usize = 4;

/// Whether the weight gradient of `tiles` runs here: as [`applies`], and more than one tile
/// (a single tile's product runs faster as one parallel product than split by columns; see
/// docs/kernels.md).
pub(in crate::kernels) fn applies_to_weight_grad(g: &ConvGeometry, tiles: &[Tile]) -> bool {
    tiles.len() > 1 && applies(g, tiles)
}

/// Whether `tiles` are too few to share out by tile alone and the channels can be split.
pub(in crate::kernels) fn applies(g: &ConvGeometry, tiles: &[Tile]) -> bool {
    let workers = rayon::current_num_threads().max(1);
    workers > 1
        && tiles.len() < FEW_TILES_PER_WORKER * workers
        && g.out_channels >= 2 * MIN_CHANNELS_PER_TASK
}

/// One tile's unfolded columns (`Ci·K` rows of the tile's positions, `stride` apart): in
/// `buffer`, or in the input itself, borrowed for `'x`, for a 1 x 1 convolution ([`columns`]).
struct Unfolded<'x> {
    tile: Tile,
    _buffer: Vec<f32>,
    at: *const f32,
    stride: usize,
    _input: PhantomData<&'x [f32]>,
}

// SAFETY: `at` points into `_buffer` (owned, never changed after construction: moving the
// vector does not move its values) or into the input, borrowed for `'x`; the columns are only
// read once built.
unsafe impl Send for Unfolded<'_> {}
// SAFETY: as for `Send`.
unsafe impl Sync for Unfolded<'_> {}

/// Every tile unfolded, in parallel.
fn unfold_all<'x>(g: &ConvGeometry, x: &'x [f32], tiles: &[Tile]) -> Vec<Unfolded<'x>> {
    tiles
        .par_iter()
        .map(|tile| {
            let mut buffer = Vec::new();
            let (at, stride) = columns(g, x, *tile, &mut buffer);
            Unfolded {
                tile: *tile,
                _buffer: buffer,
                at,
                stride,
                _input: PhantomData,
            }
        })
        .collect()
}

/// Channels cut into at most `parts` ranges of near-equal size.
pub(in crate::kernels) fn channel_ranges(channels: usize, parts: usize) -> Vec<(usize, usize)> {
    let per = channels.div_ceil(parts.max(1));
    (0..channels)
        .step_by(per.max(1))
        .map(|c0| (c0, (c0 + per).min(channels)))
        .collect()
}

/// How many channel ranges to cut for `tasks_per_range` tasks per range.
fn parts(g: &ConvGeometry, tasks_per_range: usize) -> usize {
    let workers = rayon::current_num_threads().max(1);
    (TASKS_PER_WORKER * workers)
        .div_ceil(tasks_per_range.max(1))
        .min(g.out_channels / MIN_CHANNELS_PER_TASK)
        .max(1)
}

/// Writes the forward output of `tiles` (which cover it) into `out`: `w` (`Co x Ci·K`) times
/// each tile's columns, by tile and channel range.
///
/// # Safety
/// `out` must point to the output buffer of `g` (`[batch, Co, output...]`), which no other
/// thread writes meanwhile.
pub(in crate::kernels) unsafe fn forward(
    g: &ConvGeometry,
    x: &[f32],
    w: &[f32],
    tiles: &[Tile],
    out: &DisjointOut,
) {
    let unfolded = unfold_all(g, x, tiles);
    let ranges = channel_ranges(g.out_channels, parts(g, tiles.len()));
    let columns = g.in_channels * g.kernel_len();
    let out_len = g.output_len();
    let tasks: Vec<(&Unfolded, (usize, usize))> = unfolded
        .iter()
        .flat_map(|u| ranges.iter().map(move |r| (u, *r)))
        .collect();
    tasks.par_iter().for_each(|(u, (c0, c1))| {
        let offset = (u.tile.n * g.out_channels + c0) * out_len + u.tile.first(g);
        // SAFETY: `out + offset` starts rows c0..c1 of the tile's output positions (`out_len`
        // apart), written by this task alone; `w + c0 * columns` starts those rows of `w`
        // (row-major); `u.at` holds `columns` rows of the tile's positions, `u.stride` apart.
        unsafe {
            multiply(
                (c1 - c0, u.tile.positions(), columns),
                Strided::rows(
                    out.rows(offset, c1 - c0, u.tile.positions(), out_len),
                    out_len,
                ),
                Update::Overwrite,
                Strided::rows(w.as_ptr().add(c0 * columns), columns),
                Strided::rows(u.at, u.stride),
                gemm::Parallelism::None,
            );
        }
    });
}

/// The weight gradient (`Co x Ci·K`, row-major) of `tiles` (which cover the output): each
/// range of its columns (unfolded rows `Ci·K`) summed over the tiles in order, so that each
/// task reads only its own rows of the unfolded tiles.
pub(in crate::kernels) fn weight_grad(
    g: &ConvGeometry,
    x: &[f32],
    dy: &[f32],
    tiles: &[Tile],
) -> Vec<f32> {
    let unfolded = unfold_all(g, x, tiles);
    let columns = g.in_channels * g.kernel_len();
    let out_len = g.output_len();
    let workers = rayon::current_num_threads().max(1);
    let parts = (TASKS_PER_WORKER * workers).min(columns.div_ceil(MIN_COLUMNS_PER_TASK));
    let mut dw = vec![0.0f32; g.weight_len()];
    {
        let at = DisjointOut::new(&mut dw);
        channel_ranges(columns, parts)
            .into_par_iter()
            .for_each(|(c0, c1)| {
                for (i, u) in unfolded.iter().enumerate() {
                    let dy_tile = &dy[u.tile.n * g.out_channels * out_len + u.tile.first(g)..];
                    // SAFETY: `at + c0` starts columns c0..c1 of every row of `dw` (Co x columns,
                    // row-major), which only this task writes; `dy_tile` holds Co rows of the tile's
                    // positions `out_len` apart; `u.at` holds `columns` rows of the tile's positions,
                    // `u.stride` apart, these rows c0..c1 read transposed.
                    unsafe {
                        multiply(
                            (g.out_channels, c1 - c0, u.tile.positions()),
                            Strided::rows(at.rows(c0, g.out_channels, c1 - c0, columns), columns),
                            Update::for_term(i),
                            Strided::rows(dy_tile.as_ptr(), out_len),
                            Strided::transposed(u.at.add(c0 * u.stride), u.stride),
                            gemm::Parallelism::None,
                        );
                    }
                }
            });
    }
    dw
}

/// Fewest gradient columns per weight-gradient task.
const MIN_COLUMNS_PER_TASK: usize = 64;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::conv::forward::forward_tiled;
    use crate::kernels::conv::geometry::{TILE_FLOATS, tiles};
    use crate::kernels::conv::weight_grad::weight_grad_tiled;
    use crate::kernels::test_support::{
        assert_matches, geometry_2d, naive_forward, naive_weight_grad, values,
    };

    /// Runs `f` on a pool of `threads` workers.
    fn on_workers<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
            .install(f)
    }

    /// Runs `f` on a pool of three workers (an uneven share for four tiles).
    fn on_three_workers<R: Send>(f: impl FnOnce() -> R + Send) -> R {
        on_workers(3, f)
    }

    /// Small maps of many channels, with the tile size each is cut by: one tile; four of
    /// 64, 64, 64 and 8 positions; a 1 x 1 convolution read in place (two batch items); a
    /// strided one.
    fn cases() -> Vec<(usize, ConvGeometry)> {
        vec![
            (TILE_FLOATS, geometry_2d(1, 40, 96, (5, 10), 3, 1, 1, 1)),
            (24 * 9 * 64, geometry_2d(1, 24, 70, (10, 20), 3, 1, 1, 1)),
            (TILE_FLOATS, geometry_2d(2, 16, 64, (6, 7), 1, 1, 0, 1)),
            (20 * 9 * 64, geometry_2d(1, 20, 65, (12, 18), 3, 2, 1, 1)),
        ]
    }

    #[test]
    fn the_test_tiles_are_as_described() {
        let sizes = |(tile_floats, g): &(usize, ConvGeometry)| -> Vec<usize> {
            tiles(g, *tile_floats).iter().map(Tile::positions).collect()
        };
        let cases = cases();
        assert_eq!(sizes(&cases[0]), [50]);
        assert_eq!(sizes(&cases[1]), [64, 64, 64, 8]);
        assert_eq!(sizes(&cases[2]), [42, 42]);
    }

    #[test]
    fn the_forward_matches_the_definition() {
        for (tile_floats, g) in cases() {
            let x = values(g.batch * g.in_channels * g.input_len(), 11);
            let w = values(g.weight_len(), 12);
            let slow = naive_forward(&g, &x, &w);
            // Two and three workers (one worker never splits by channel).
            for threads in [2, 3] {
                let y = on_workers(threads, || {
                    let tiles = tiles(&g, tile_floats);
                    assert!(applies(&g, &tiles), "{g:?}: {} tiles", tiles.len());
                    forward_tiled(&g, &x, &w, tile_floats)
                });
                assert_matches(&format!("{g:?} on {threads} threads"), &y, &slow);
            }
        }
    }

    #[test]
    fn the_weight_gradient_matches_the_definition() {
        for (tile_floats, g) in cases() {
            let x = values(g.batch * g.in_channels * g.input_len(), 13);
            let dy = values(g.batch * g.out_channels * g.output_len(), 14);
            let slow = naive_weight_grad(&g, &x, &dy);
            for threads in [2, 3] {
                let dw = on_workers(threads, || {
                    let tiles = tiles(&g, tile_floats);
                    assert_eq!(applies_to_weight_grad(&g, &tiles), tiles.len() > 1, "{g:?}");
                    weight_grad_tiled(&g, &x, &dy, tile_floats)
                });
                assert_matches(&format!("{g:?} on {threads} threads"), &dw, &slow);
            }
        }
    }

    #[test]
    fn one_worker_or_few_channels_keep_the_tile_split() {
        let g = geometry_2d(1, 8, 32, (5, 10), 3, 1, 1, 1);
        let tiles = tiles(&g, TILE_FLOATS);
        assert!(!on_three_workers(|| applies(&g, &tiles)), "32 channels");
        let wide = ConvGeometry {
            out_channels: 64,
            ..g
        };
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        assert!(!one.install(|| applies(&wide, &tiles)), "one worker");
        assert!(on_three_workers(|| applies(&wide, &tiles)));
    }

    #[test]
    fn channel_ranges_cover_every_channel_once() {
        assert_eq!(channel_ranges(10, 3), [(0, 4), (4, 8), (8, 10)]);
        assert_eq!(channel_ranges(64, 2), [(0, 32), (32, 64)]);
        assert_eq!(channel_ranges(5, 1), [(0, 5)]);
        assert!(channel_ranges(0, 4).is_empty());
    }
}
