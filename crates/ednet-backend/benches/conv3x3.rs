//! The 3 x 3, stride-1 convolutions of EDNet-F: im2col + GEMM against Winograd F(2 x 2, 3 x 3),
//! forward and weight gradient, alternating run by run. Prints a Markdown table of medians and
//! of the median ratio (Winograd / im2col) with its range over rounds.
//!
//! `cargo bench --workspace --bench conv3x3 [-- ROUNDS [HEIGHT WIDTH] [NAME...]]` (defaults: 5
//! rounds, the inference size 384 x 1280, every layer; a NAME keeps the layers whose name
//! contains it; `--workspace` builds with the workspace's features, so it reuses the release
//! build).

mod support;

use ednet_backend::kernels::conv::ConvGeometry;
use ednet_backend::kernels::conv::{forward as conv_forward, weight_grad, winograd};
use support::{Args, compare, values};

/// A layer: name, input and output channels, and its scale (1 / 2^scale of the input).
const LAYERS: [(&str, usize, usize, u32); 16] = [
    ("conv2.conv2", 128, 128, 2),
    ("conv3.conv2", 256, 256, 3),
    ("conv_redir.conv1", 256, 32, 3),
    ("conv_redir.conv2", 32, 32, 3),
    ("conv3_1.conv1", 80, 256, 3),
    ("conv4_1.conv1", 512, 512, 4),
    ("conv5_1.conv1", 512, 512, 5),
    ("iconv5", 1024, 512, 5),
    ("iconv4", 768, 256, 4),
    ("iconv3", 384, 128, 3),
    ("iconv2", 192, 64, 2),
    ("iconv1", 96, 32, 1),
    ("iconv0", 19, 32, 0),
    ("attention 3x3 (s = 0)", 16, 16, 0),
    ("hourglass c2 (s = 0)", 32, 64, 1),
    ("hourglass c4 (s = 0)", 128, 128, 2),
];

fn main() {
    let args = Args::from_command_line((384, 1280));
    let (rounds, height, width) = (args.rounds, args.height, args.width);
    println!(
        "3 x 3 stride-1 layers of EDNet-F at {height} x {width}, batch 1, {} threads, {rounds} rounds",
        rayon::current_num_threads()
    );
    println!(
        "| layer | Ci -> Co @ size | forward im2col ms | Winograd ms | ratio (range) | weight grad im2col ms | Winograd ms | ratio (range) |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    for (name, ci, co, scale) in LAYERS {
        if !args.wants(name) {
            continue;
        }
        let (h, w) = (height >> scale, width >> scale);
        let g = ConvGeometry {
            batch: 1,
            in_channels: ci,
            out_channels: co,
            input: [1, h, w],
            output: [1, h, w],
            kernel: [1, 3, 3],
            stride: [1; 3],
            padding: [0, 1, 1],
            dilation: [1; 3],
        };
        let x = values(ci * h * w, 1);
        let wt = values(g.weight_len(), 2);
        let dy = values(co * h * w, 3);
        let forward = compare(
            rounds,
            || conv_forward::im2col_forward(&g, &x, &wt),
            || winograd::conv3x3(&g, &x, &wt),
        );
        let backward = compare(
            rounds,
            || weight_grad::im2col_weight_grad(&g, &x, &dy),
            || winograd::conv3x3_weight_grad(&g, &x, &dy),
        );
        let used = if winograd::use_for_forward(&g) {
            " (Winograd faster)"
        } else {
            ""
        };
        println!("| {name}{used} | {ci} -> {co} @ {h} x {w} | {forward} | {backward} |");
    }
}
