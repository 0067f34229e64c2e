//! The shape of one convolution and the tiles its output positions are cut into, shared by
//! every convolution kernel. Every spatial shape is handled as 3-D (depth, height, width):
//! 2-D convolutions have depth 1.

/// Largest unfolded tile, in floats (256 KB; a tile is at least one output row, up to about
/// 1.5 MB for EDNet's full-resolution layers). Tiles that stay in a core's L2 cache between
/// being unfolded and being packed by the matrix product are faster than large ones and take
/// less peak memory (docs/kernels.md).
pub(in crate::kernels) const TILE_FLOATS: usize = 1 << 16;

/// Shape and hyper-parameters of one convolution, spatial axes as (depth, height, width).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConvGeometry {
    /// Batch size.
    pub batch: usize,
    /// Channels of the unfolded tensor (`x` for a convolution).
    pub in_channels: usize,
    /// Channels of the gradient tensor (`dy` for a convolution).
    pub out_channels: usize,
    /// Spatial size of the unfolded tensor.
    pub input: [usize; 3],
    /// Spatial size of the gradient tensor.
    pub output: [usize; 3],
    /// Kernel size.
    pub kernel: [usize; 3],
    /// Stride.
    pub stride: [usize; 3],
    /// Padding before the first element on each axis (trailing padding needs no special case:
    /// positions past the end read zeros).
    pub padding: [usize; 3],
    /// Dilation.
    pub dilation: [usize; 3],
}

impl ConvGeometry {
    pub(in crate::kernels) fn kernel_len(&self) -> usize {
        self.kernel.iter().product()
    }

    pub(in crate::kernels) fn input_len(&self) -> usize {
        self.input.iter().product()
    }

    pub(in crate::kernels) fn output_len(&self) -> usize {
        self.output.iter().product()
    }

    /// Number of elements of the weight gradient: `out_channels * in_channels * kernel`.
    pub fn weight_len(&self) -> usize {
        self.out_channels * self.in_channels * self.kernel_len()
    }
}

/// One tile: batch item, output depth index and a range of positions in that depth's output
/// plane (row-major, so a range may start and end inside a row).
#[derive(Debug, Clone, Copy)]
pub(in crate::kernels) struct Tile {
    pub(in crate::kernels) n: usize,
    pub(in crate::kernels) depth: usize,
    pub(in crate::kernels) range: (usize, usize),
}

impl Tile {
    /// Number of output positions in the tile.
    pub(in crate::kernels) fn positions(&self) -> usize {
        self.range.1 - self.range.0
    }

    /// Index of the tile's first output position within one output channel.
    pub(in crate::kernels) fn first(&self, g: &ConvGeometry) -> usize {
        self.depth * g.output[1] * g.output[2] + self.range.0
    }
}

/// Positions per tile are a multiple of this (the matrix product's widest register block, so
/// that no tile ends in a narrow, slower block), except for a plane's last tile.
const POSITION_BLOCK: usize = 64;

/// The output positions cut into tiles whose unfolded columns hold at most about `tile_floats`
/// values, or one output row when a row holds more (shorter rows are slower to unfold), rounded
/// up to whole [`POSITION_BLOCK`]s.
pub(in crate::kernels) fn tiles(g: &ConvGeometry, tile_floats: usize) -> Vec<Tile> {
    let columns = g.in_channels * g.kernel_len();
    let plane = g.output[1] * g.output[2];
    let budget = (tile_floats / columns.max(1)).max(g.output[2]);
    let per_tile = budget
        .div_ceil(POSITION_BLOCK)
        .saturating_mul(POSITION_BLOCK)
        .min(plane.max(1));
    let mut tiles = Vec::new();
    for n in 0..g.batch {
        for depth in 0..g.output[0] {
            for start in (0..plane).step_by(per_tile) {
                tiles.push(Tile {
                    n,
                    depth,
                    range: (start, (start + per_tile).min(plane)),
                });
            }
        }
    }
    tiles
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_support::geometry_2d;

    #[test]
    fn tiles_are_whole_position_blocks_covering_every_plane() {
        // 36 columns, a budget of 150 positions (more than a row of 30).
        let g = geometry_2d(2, 4, 3, (20, 30), 3, 1, 1, 1);
        let tiles = tiles(&g, 36 * 150);
        let plane = 20 * 30;
        for (n, depth) in [(0, 0), (1, 0)] {
            let mut mine: Vec<_> = tiles
                .iter()
                .filter(|t| (t.n, t.depth) == (n, depth))
                .collect();
            mine.sort_by_key(|t| t.range.0);
            assert_eq!(mine.first().unwrap().range.0, 0);
            assert_eq!(mine.last().unwrap().range.1, plane);
            for pair in mine.windows(2) {
                assert_eq!(pair[0].range.1, pair[1].range.0, "contiguous");
                assert_eq!(pair[0].positions(), 192, "150 rounded up to whole blocks");
            }
        }
    }
}
