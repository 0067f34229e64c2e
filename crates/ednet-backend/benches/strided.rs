//! The strided transposed maps of an EDNet-F training step (the decoder's and refinement's
//! transposed convolutions, the input gradients of stride-2 convolutions): burn-flex's
//! `conv_transpose2d` against [`conv_adjoint`], alternating run by run. Prints a Markdown
//! table of medians and of the median ratio (ours / burn-flex) with its range over rounds.
//!
//! `cargo bench --workspace --bench strided [-- ROUNDS [HEIGHT WIDTH] [NAME...]]` (defaults: 5
//! rounds, the training size 320 x 640, every map; a NAME keeps the maps whose name contains
//! it).

use std::time::Instant;

use burn::backend::Flex;
use burn::backend::ops::ModuleOps;
use burn::tensor::TensorData;
use burn::tensor::ops::ConvTransposeOptions;
use burn_flex::FlexTensor;
use ednet_backend::kernels::conv_adjoint::conv_adjoint;
use ednet_backend::kernels::weight_grad::ConvGeometry;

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

fn values(len: usize, seed: usize) -> Vec<f32> {
    (0..len)
        .map(|i| (((i + seed) * 2_654_435_761) % 2000) as f32 / 1000.0 - 1.0)
        .collect()
}

fn seconds<T>(f: impl FnOnce() -> T) -> f64 {
    let start = Instant::now();
    std::hint::black_box(f());
    start.elapsed().as_secs_f64()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    // As the binaries run: freed memory kept for reuse, subnormals flushed, one worker per core.
    ednet_backend::cpu::configure_cpu_threads(0).expect("thread pool");
    let (numbers, names): (Vec<String>, Vec<String>) = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .partition(|a| a.parse::<usize>().is_ok());
    let args: Vec<usize> = numbers.iter().filter_map(|a| a.parse().ok()).collect();
    let rounds = args.first().copied().unwrap_or(5);
    let (height, width) = match args[..] {
        [_, h, w, ..] => (h, w),
        _ => (320, 640),
    };
    println!(
        "Strided transposed maps of an EDNet-F training step at {height} x {width}, batch 1, {} threads, {rounds} rounds",
        rayon::current_num_threads()
    );
    println!("| map | Ci <- Co, k @ size | burn-flex ms | ours ms | ratio (range) |");
    println!("| --- | --- | --- | --- | --- |");
    for (name, ci, co, k, scale) in MAPS {
        if !names.is_empty() && !names.iter().any(|n| name.contains(n.as_str())) {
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
        let (_, _) = (burn_flex(), ours()); // warm-up: buffers, pages, caches
        let (mut ta, mut tb, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..rounds {
            let (a, b) = (seconds(burn_flex), seconds(ours));
            ta.push(a);
            tb.push(b);
            ratios.push(b / a);
        }
        let (lo, hi) = ratios
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), r| (l.min(*r), h.max(*r)));
        println!(
            "| {name} | {ci} <- {co}, {k} x {k} @ {h} x {w} | {:.1} | {:.1} | {:.2} ({lo:.2}-{hi:.2}) |",
            1e3 * median(ta),
            1e3 * median(tb),
            median(ratios)
        );
    }
}
