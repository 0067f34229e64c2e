//! Inference's 3-D convolutions with `3 x 3 x 3` kernels as F(4 x 4, 3 x 3) in each depth
//! slice's plane ([`conv3x3x3`]).
//!
//! Split by the kernel's depth tap `a`, output depth `d` is `Σ_a conv2d(x[d - pd + a],
//! w[:, :, a])`; in the Winograd domain that is, per transformed value ξ, `M[ξ] = Σ_a
//! U_a[ξ] · V[d - pd + a][ξ]`: one matrix product over `3·Ci` when the three slices'
//! transformed patches lie one above the other. Per block of a plane's tiles, the output
//! depths run in order and keep the last three slices' transformed patches in a ring (slice
//! `s` in slot `s mod 3`; a slice outside the input as zeros), and the kernels are stacked in
//! the slots' order for each of the ring's three rotations. So every slice is transformed
//! once per block, and every output once, over `Co` channels. Each output value is one
//! product of fixed operands in a fixed order, whatever the tasks and the thread count.
//!
//! Only inference runs this (its rounding is F(4 x 4, 3 x 3)'s, like the 2-D layers' there);
//! training steps keep [`crate::kernels::conv::depth_slices`].

use rayon::prelude::*;

use super::algorithm::{Algorithm, TileSize};
use super::f4::F4;
use super::{Block, DisjointOut, Tiling, blocks, forward_tiles, grow, tiles_per_block};
use crate::kernels::buffers::uninit::written_by;
use crate::kernels::conv::depth_slices;
use crate::kernels::conv::geometry::ConvGeometry;
use crate::kernels::conv::product::{Strided, Update, multiply};

/// The depth taps of the kernels (and the ring's slots).
const DEPTH_TAPS: usize = 3;

/// Output depths per task: a task transforms two slices more than it has depths, and enough
/// tasks keep the workers busy on planes of few blocks.
const DEPTH_RUN: usize = 8;

/// Whether this convolution runs here: a `3 x 3 x 3` kernel that
/// [`depth_slices::fits`] in depth (stride and dilation 1), whose plane is one that the 2-D
/// forward runs as F(4 x 4, 3 x 3) ([`forward_tiles`]: stride and dilation 1, enough channels
/// and positions).
pub fn applies(g: &ConvGeometry) -> bool {
    g.kernel[0] == DEPTH_TAPS
        && depth_slices::fits(g)
        && forward_tiles(&plane_geometry(g, 1)) == Some(TileSize::Four)
}

/// The 2-D convolution of one depth slice's plane, over `items` slices as a batch.
fn plane_geometry(g: &ConvGeometry, items: usize) -> ConvGeometry {
    ConvGeometry {
        batch: items,
        input: [1, g.input[1], g.input[2]],
        output: [1, g.output[1], g.output[2]],
        kernel: [1, g.kernel[1], g.kernel[2]],
        stride: [1, g.stride[1], g.stride[2]],
        padding: [0, g.padding[1], g.padding[2]],
        dilation: [1, g.dilation[1], g.dilation[2]],
        ..g.clone()
    }
}

/// The output `[batch, Co, output...]` of convolving `x` (`[batch, Ci, input...]`) with `w`
/// (`[Co, Ci, 3, 3, 3]`), no bias, for a geometry where [`applies`] holds.
pub fn conv3x3x3(g: &ConvGeometry, x: &[f32], w: &[f32]) -> Vec<f32> {
    assert!(applies(g), "3-D Winograd does not apply to {g:?}");
    assert_eq!(x.len(), g.batch * g.in_channels * g.input_len(), "x size");
    assert_eq!(w.len(), g.weight_len(), "weight size");
    let [in_depth, out_depth] = [g.input[0], g.output[0]];
    let slices = swap_axes(x, [g.in_channels, in_depth], g.input[1] * g.input[2]);
    let plane = plane_geometry(g, 1);
    let tiling = Tiling::of(&plane, F4::SIDE);
    // Blocks sized for the products' `3·Ci` rows.
    let stacked = ConvGeometry {
        in_channels: DEPTH_TAPS * g.in_channels,
        ..plane.clone()
    };
    let plane_blocks = blocks(
        &plane,
        tiling,
        tiles_per_block(&stacked, F4::SIDE, F4::TAPS),
    );
    let tasks: Vec<Task> = (0..g.batch)
        .flat_map(|n| {
            plane_blocks.iter().flat_map(move |block| {
                (0..out_depth).step_by(DEPTH_RUN).map(move |d| Task {
                    n,
                    block: *block,
                    depths: d..(d + DEPTH_RUN).min(out_depth),
                })
            })
        })
        .collect();
    let conv = DepthConv {
        inputs: plane_geometry(g, g.batch * in_depth),
        outputs: plane_geometry(g, g.batch * out_depth),
        in_depth,
        out_depth,
        pad: g.padding[0],
        tiling,
        slices: &slices,
        u: rotated_kernels(g, w),
    };
    let positions = g.output[1] * g.output[2];
    let by_depth_len = g.batch * out_depth * g.out_channels * positions;
    let write = |y: &mut [std::mem::MaybeUninit<f32>]| {
        let out = DisjointOut::uninit(y);
        tasks
            .par_iter()
            .for_each_init(Workspace::default, |ws, task| conv.task(task, ws, &out));
    };
    // SAFETY: the tasks cover every (item, block, output depth), and each writes every
    // position of its block's tiles, in every output channel.
    let by_depth = unsafe { written_by(by_depth_len, write) };
    swap_axes(&by_depth, [out_depth, g.out_channels], positions)
}

/// `values` laid out `[batch, outer, inner, plane]` rewritten as `[batch, inner, outer,
/// plane]`: the input `[batch, Ci, depth, h, w]` as `[batch · depth]` 2-D images `[Ci, h, w]`,
/// and the output planes `[batch, depth, Co, h, w]` back as `[batch, Co, depth, h, w]`.
fn swap_axes(values: &[f32], [outer, inner]: [usize; 2], plane: usize) -> Vec<f32> {
    let write = |out: &mut [std::mem::MaybeUninit<f32>]| {
        out.par_chunks_mut(plane)
            .enumerate()
            .for_each(|(row, dst)| {
                // Output plane `row` is `[n][i][o]`; it comes from input plane `[n][o][i]`.
                let (n, i, o) = (row / (inner * outer), (row / outer) % inner, row % outer);
                let from = ((n * outer + o) * inner + i) * plane;
                for (d, v) in dst.iter_mut().zip(&values[from..from + plane]) {
                    d.write(*v);
                }
            });
    };
    // SAFETY: the chunks cover the buffer, and each is written whole.
    unsafe { written_by(values.len(), write) }
}

/// The transformed kernels for each rotation `r` of the ring (`r = (d - pd) mod 3` for output
/// depth `d`): `[r][ξ][co][slot · Ci + ci]`, slot `slot` holding depth tap `(slot - r) mod 3`.
fn rotated_kernels(g: &ConvGeometry, w: &[f32]) -> Vec<f32> {
    let (ci_len, co_len) = (g.in_channels, g.out_channels);
    let by_tap: Vec<Vec<f32>> = (0..DEPTH_TAPS)
        .map(|a| {
            let mut taps = Vec::with_capacity(co_len * ci_len * 9);
            for kernel in w.chunks_exact(DEPTH_TAPS * 9) {
                taps.extend_from_slice(&kernel[a * 9..][..9]);
            }
            F4::transform_kernels(&plane_geometry(g, 1), &taps)
        })
        .collect();
    let row = DEPTH_TAPS * ci_len;
    let mut u = vec![0.0f32; DEPTH_TAPS * F4::TAPS * co_len * row];
    for (r, rotation) in u.chunks_exact_mut(F4::TAPS * co_len * row).enumerate() {
        for (xi_co, stacked) in rotation.chunks_exact_mut(row).enumerate() {
            for (slot, part) in stacked.chunks_exact_mut(ci_len).enumerate() {
                let a = (slot + DEPTH_TAPS - r) % DEPTH_TAPS;
                part.copy_from_slice(&by_tap[a][xi_co * ci_len..][..ci_len]);
            }
        }
    }
    u
}

/// One task: a block of plane tiles of batch item `n`, at output depths `depths`.
struct Task {
    n: usize,
    block: Block,
    depths: std::ops::Range<usize>,
}

/// A task's ring of transformed patches (`[ξ][slot][ci][tile]`), one slice's fresh patches
/// (`[ξ][ci][tile]`) and the products (`[ξ][co][tile]`), reused from task to task.
#[derive(Default)]
struct Workspace {
    ring: Vec<f32>,
    fresh: Vec<std::mem::MaybeUninit<f32>>,
    products: Vec<std::mem::MaybeUninit<f32>>,
}

/// One convolution's operands: the slices as 2-D images and the rotated kernels.
struct DepthConv<'a> {
    /// The slices' 2-D geometry (`batch · in_depth` items) and the output planes'.
    inputs: ConvGeometry,
    outputs: ConvGeometry,
    in_depth: usize,
    out_depth: usize,
    /// Depth padding before the first slice.
    pad: usize,
    tiling: Tiling,
    slices: &'a [f32],
    u: Vec<f32>,
}

impl DepthConv<'_> {
    /// Runs `task`, writing its output planes (`[batch · depth][Co][positions]`) into `out`.
    fn task(&self, task: &Task, ws: &mut Workspace, out: &DisjointOut) {
        let (ci_len, co_len) = (self.inputs.in_channels, self.inputs.out_channels);
        let nb = task.block.len;
        let rows = DEPTH_TAPS * ci_len;
        let taps = F4::TAPS;
        ws.ring.resize(taps * rows * nb, 0.0);
        grow(&mut ws.fresh, taps * ci_len * nb);
        grow(&mut ws.products, taps * co_len * nb);
        // Slice `s` of the item, or zeros where `s` is outside the input, into slot `s mod 3`.
        let load = |s: isize, ws: &mut Workspace| {
            let slot = s.rem_euclid(DEPTH_TAPS as isize) as usize;
            let inside = (0..self.in_depth as isize).contains(&s);
            if inside {
                let fresh = DisjointOut::uninit(&mut ws.fresh[..taps * ci_len * nb]);
                let block = Block {
                    n: task.n * self.in_depth + s as usize,
                    ..task.block
                };
                // SAFETY: `fresh` holds the block's patches, and only this thread writes it.
                unsafe {
                    F4::transform_patches(
                        &self.inputs,
                        self.tiling,
                        self.slices,
                        block,
                        (0, nb),
                        &fresh,
                    )
                };
            }
            let part = ci_len * nb;
            for xi in 0..taps {
                let to = &mut ws.ring[(xi * DEPTH_TAPS + slot) * part..][..part];
                if inside {
                    let from = &ws.fresh[xi * part..][..part];
                    for (t, f) in to.iter_mut().zip(from) {
                        // SAFETY: `transform_patches` wrote every patch of the block.
                        *t = unsafe { f.assume_init() };
                    }
                } else {
                    to.fill(0.0);
                }
            }
        };
        let first = task.depths.start as isize - self.pad as isize;
        for s in first..first + DEPTH_TAPS as isize - 1 {
            load(s, ws);
        }
        for d in task.depths.clone() {
            load(d as isize - self.pad as isize + DEPTH_TAPS as isize - 1, ws);
            let r = (d as isize - self.pad as isize).rem_euclid(DEPTH_TAPS as isize) as usize;
            let u = &self.u[r * taps * co_len * rows..][..taps * co_len * rows];
            let products = DisjointOut::uninit(&mut ws.products[..taps * co_len * nb]);
            for xi in 0..taps {
                // `M[ξ] (Co x nb) = U_r[ξ] (Co x 3·Ci) · ring[ξ] (3·Ci x nb)`, all row-major.
                // SAFETY: the product reads U_r[ξ] and ring[ξ] and writes only M[ξ], all in
                // bounds, and only this thread uses `products`.
                unsafe {
                    multiply(
                        (co_len, nb, rows),
                        Strided::rows(products.span(xi * co_len * nb, co_len * nb), nb),
                        Update::Overwrite,
                        Strided::rows(u.as_ptr().add(xi * co_len * rows), rows),
                        Strided::rows(ws.ring.as_ptr().add(xi * rows * nb), nb),
                        gemm::Parallelism::None,
                    )
                }
            }
            let block = Block {
                n: task.n * self.out_depth + d,
                ..task.block
            };
            // SAFETY: `products` holds the block's products; only this task writes these
            // tiles of output plane (n, d).
            unsafe { F4::outputs(&self.outputs, self.tiling, block, (0, nb), &products, out) };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::conv::winograd::test_support::{
        LARGE_TILE_ERROR_FACTOR, assert_error_within,
    };
    use crate::kernels::test_support::{at_thread_counts, naive_forward, values};

    fn geometry(
        batch: usize,
        (ci, co): (usize, usize),
        input: [usize; 3],
        padding: [usize; 3],
    ) -> ConvGeometry {
        let size = |i: usize| input[i] + 2 * padding[i] - 2;
        ConvGeometry {
            batch,
            in_channels: ci,
            out_channels: co,
            input,
            output: [size(0), size(1), size(2)],
            kernel: [3, 3, 3],
            stride: [1, 1, 1],
            padding,
            dilation: [1, 1, 1],
        }
    }

    #[test]
    fn the_forward_matches_the_definition() {
        // The squeezed volume's layer, small (planes of 960 and more positions, the large
        // tiles' floor): "same" padding with more depths than a task's run; no padding
        // (fewer output depths, an uneven plane) with a batch of 2; depth padding 2 (output
        // depths that read one slice).
        let cases = [
            geometry(1, (16, 32), [11, 24, 40], [1, 1, 1]),
            geometry(2, (24, 24), [4, 26, 42], [0, 0, 0]),
            geometry(1, (32, 16), [3, 24, 41], [2, 1, 1]),
        ];
        for g in cases {
            assert!(applies(&g), "{g:?}");
            let x = values(g.batch * g.in_channels * g.input_len(), 11);
            let w = values(g.weight_len(), 12);
            let slow: Vec<f64> = naive_forward(&g, &x, &w)
                .into_iter()
                .map(f64::from)
                .collect();
            let im2col = crate::kernels::conv::forward::im2col_forward(&g, &x, &w);
            let first = conv3x3x3(&g, &x, &w);
            assert_error_within(&g, LARGE_TILE_ERROR_FACTOR, &first, &im2col, &slow);
            at_thread_counts(|threads| {
                let again = conv3x3x3(&g, &x, &w);
                assert!(
                    again == first,
                    "{g:?} on {threads} threads: not bit-identical"
                );
            });
        }
    }

    #[test]
    fn swapping_axes_moves_each_plane() {
        // One item, 2 x 3 planes of one value: `[o][i]` read as `[i][o]`.
        let small: Vec<f32> = (0..6).map(|v| v as f32).collect();
        assert_eq!(swap_axes(&small, [2, 3], 1), [0.0, 3.0, 1.0, 4.0, 2.0, 5.0]);
        // Two items, planes of 5 values, against the index definition.
        let (batch, outer, inner, plane) = (2, 3, 4, 5);
        let x: Vec<f32> = (0..batch * outer * inner * plane)
            .map(|v| v as f32)
            .collect();
        let swapped = swap_axes(&x, [outer, inner], plane);
        for n in 0..batch {
            for o in 0..outer {
                for i in 0..inner {
                    for p in 0..plane {
                        let from = ((n * outer + o) * inner + i) * plane + p;
                        let to = ((n * inner + i) * outer + o) * plane + p;
                        assert_eq!(swapped[to], x[from], "item {n}, ({o}, {i}), value {p}");
                    }
                }
            }
        }
    }

    #[test]
    fn only_the_large_tiles_layers_apply() {
        let g = geometry(1, (32, 32), [24, 48, 160], [1, 1, 1]);
        assert!(applies(&g));
        // One output channel (the volume's last layer): too few for the large tiles.
        assert!(!applies(&ConvGeometry {
            out_channels: 1,
            ..g.clone()
        }));
        // A strided plane, a 2-D layer, a depth stride and a deeper kernel do not apply.
        assert!(!applies(&ConvGeometry {
            stride: [1, 2, 2],
            output: [24, 24, 80],
            ..g.clone()
        }));
        assert!(!applies(&ConvGeometry {
            input: [1, 48, 160],
            output: [1, 48, 160],
            kernel: [1, 3, 3],
            padding: [0, 1, 1],
            ..g.clone()
        }));
        assert!(!applies(&ConvGeometry {
            stride: [2, 1, 1],
            output: [12, 48, 160],
            ..g.clone()
        }));
        assert!(!applies(&ConvGeometry {
            kernel: [5, 3, 3],
            padding: [2, 1, 1],
            ..g
        }));
    }
}
