//! The strided transposed maps of an EDNet-F training step (the decoder's and refinement's
//! transposed convolutions, the input gradients of stride-2 convolutions): burn-flex's
//! `conv_transpose2d` against [`conv_adjoint`], alternating run by run. Prints a Markdown
//! table of medians and of the median ratio (ours / burn-flex) with its range over rounds.
//!
//! `cargo bench --workspace --bench strided [-- ROUNDS [HEIGHT WIDTH] [NAME...]]` (defaults: 5
//! rounds, the training size 320 x 640, every map; a NAME keeps the maps whose name contains
//! it).

mod support;

use burn::backend::Flex;
use burn::backend::ops::ModuleOps;
use burn::tensor::TensorData;
use burn::tensor::ops::ConvTransposeOptions;
use burn_flex::FlexTensor;
use ednet_backend::kernels::conv::ConvGeometry;
use ednet_backend::kernels::conv::adjoint::conv_adjoint;
use support::{Args, compare, values};

/// A map as the adjoint of a stride-2 convolution: name, the convolution's input and output
/// channels, its kernel size, and the scale of its input (1 / 2^scale of the image).
const MAPS: [(&str, usize, usize, usize, u32); 17] = [
    ("upconv5 (transposed)", 512, 1024, 4, 5),
    ("upconv4 (transposed)", 256, 512, 4, 4),
    ("upconv3 (transposed)", 128, 256, 4, 3),
    ("upconv2 (transposed)", 64, 128, 4, 2),
    ("upconv1 (transposed)", 32, 64, 4, 1),
    ("upconv0 (transposed)", 16, 32, 4, 0),
    ("hourglass deconv (transposed)", 64, 128, 3, 2),
    ("hourglass deconv (transposed)", 32, 64, 3, 1),
    ("conv1 (input gradient)", 42, 32, 3, 0),
    ("conv2 (input gradient)", 64, 128, 3, 1),
    ("conv2 shortcut (input gradient)", 64, 128, 1, 1),
    ("conv3 (input gradient)", 128, 256, 3, 2),
    ("conv3 shortcut (input gradient)", 128, 256, 1, 2),
    ("conv4 (input gradient)", 256, 512, 3, 3),
    ("conv5 (input gradient)", 512, 512, 3, 4),
    ("conv6 (input gradient)", 512, 1024, 3, 5),
    ("hourglass conv (input gradient)", 74, 32, 3, 2),
];

fn main() {
    let args = Args::from_command_line((320, 640));
    let (rounds, height, width) = (args.rounds, args.height, args.width);
    println!(
        "Strided transposed maps of an EDNet-F training step at {height} x {width}, batch 1, {} threads, {rounds} rounds",
        rayon::current_num_threads()
    );
    println!("| map | Ci <- Co, k @ size | burn-flex ms | ours ms | ratio (range) |");
    println!("| --- | --- | --- | --- | --- |");
    for (name, ci, co, k, scale) in MAPS {
        if !args.wants(name) {
            continue;
        }
        let (h, w) = (height >> scale, width >> scale);
        let padding = (k - 1).div_ceil(2);
        let out = |size: usize| (size + 2 * padding - k) / 2 + 1;
        let g = ConvGeometry {
            batch: 1,
            in_channels: ci,
            out_channels: co,
            input: [1, h, w],
            output: [1, out(h), out(w)],
            kernel: [1, k, k],
            stride: [1, 2, 2],
            padding: [0, padding, padding],
            dilation: [1; 3],
        };
        let dy = values(co * g.output[1] * g.output[2], 1);
        let wt = values(g.weight_len(), 2);
        let reached = |o: usize| (o - 1) * 2 + k - 2 * padding;
        let options = ConvTransposeOptions::new(
            [2, 2],
            [padding, padding],
            [h - reached(g.output[1]), w - reached(g.output[2])],
            [1, 1],
            1,
        );
        let burn_flex = || {
            let x = FlexTensor::from_data(TensorData::new(
                dy.clone(),
                [1, co, g.output[1], g.output[2]],
            ));
            let weight = FlexTensor::from_data(TensorData::new(wt.clone(), [co, ci, k, k]));
            Flex::conv_transpose2d(x, weight, None, options.clone())
        };
        let ours = || conv_adjoint(&g, &dy, &wt);
        println!(
            "| {name} | {ci} <- {co}, {k} x {k} @ {h} x {w} | {} |",
            compare(rounds, burn_flex, ours)
        );
    }
}
