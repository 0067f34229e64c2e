//! The squeezed volume's 3-D convolutions, im2col against depth slices unfolded once
//! (`kernels::conv::depth_slices`), and for inference's forward the depth slices against
//! F(4 x 4, 3 x 3) in each slice's plane (`kernels::conv::winograd::depth`), where it applies;
//! alternating round by round.
//!
//! `cargo bench --workspace --bench volume -- [ROUNDS [HEIGHT WIDTH]] [NAME...]`: the layers
//! at an image of HEIGHT x WIDTH (default 320 x 640, the training crop), batch 1.

mod support;

use ednet_backend::kernels::conv::ConvGeometry;
use ednet_backend::kernels::conv::{depth_slices, forward as conv_forward, weight_grad, winograd};
use support::{Args, compare, values};

/// Disparity levels of the squeezed volume (at 1/8 resolution).
const LEVELS: usize = 24;

/// (name, input channels, output channels): the 3 x 3 x 3 layers after the first, which
/// `kernels::volume::concatenation` computes without the volume; the last one's input gradient is a
/// 1 -> 32 convolution.
const LAYERS: [(&str, usize, usize); 3] = [
    ("conv3d.block2", 32, 32),
    ("conv3d.project", 32, 1),
    ("conv3d.project input gradient", 1, 32),
];

fn main() {
    let args = Args::from_command_line((320, 640));
    let (rounds, height, width) = (args.rounds, args.height, args.width);
    let (h, w) = (height / 8, width / 8);
    println!(
        "3 x 3 x 3 layers of the squeezed volume ({LEVELS} x {h} x {w}) at {height} x {width}, batch 1, {} threads, {rounds} rounds",
        rayon::current_num_threads()
    );
    println!(
        "| layer | Ci -> Co | forward im2col ms | depth slices ms | ratio (range) | weight grad im2col ms | depth slices ms | ratio (range) |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    for (name, ci, co) in LAYERS {
        if !args.wants(name) {
            continue;
        }
        let g = layer_geometry(ci, co, h, w);
        let x = values(ci * g.input.iter().product::<usize>(), 1);
        let wt = values(g.weight_len(), 2);
        let dy = values(co * g.output.iter().product::<usize>(), 3);
        let forward = compare(
            rounds,
            || conv_forward::im2col_forward(&g, &x, &wt),
            || depth_slices::forward(&g, &x, &wt),
        );
        let backward = compare(
            rounds,
            || weight_grad::im2col_weight_grad(&g, &x, &dy),
            || depth_slices::weight_grad(&g, &x, &dy),
        );
        println!("| {name} | {ci} -> {co} | {forward} | {backward} |");
    }
    println!("\nInference's forward, where F(4 x 4, 3 x 3) per depth slice applies:");
    println!("| layer | Ci -> Co | depth slices ms | Winograd ms | ratio (range) |");
    println!("| --- | --- | --- | --- | --- |");
    for (name, ci, co) in LAYERS {
        let g = layer_geometry(ci, co, h, w);
        if !args.wants(name) || !winograd::depth::applies(&g) {
            continue;
        }
        let x = values(ci * g.input.iter().product::<usize>(), 1);
        let wt = values(g.weight_len(), 2);
        let forward = compare(
            rounds,
            || depth_slices::forward(&g, &x, &wt),
            || winograd::depth::conv3x3x3(&g, &x, &wt),
        );
        println!("| {name} | {ci} -> {co} | {forward} |");
    }
}

/// A `3 x 3 x 3` layer of `ci -> co` channels on the volume at `h x w` ("same" padding).
fn layer_geometry(ci: usize, co: usize, h: usize, w: usize) -> ConvGeometry {
    ConvGeometry {
        batch: 1,
        in_channels: ci,
        out_channels: co,
        input: [LEVELS, h, w],
        output: [LEVELS, h, w],
        kernel: [3; 3],
        stride: [1; 3],
        padding: [1; 3],
        dilation: [1; 3],
    }
}
