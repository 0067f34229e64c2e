//! The 3 x 3, stride-1 convolutions of EDNet-F: im2col + GEMM against Winograd F(2 x 2, 3 x 3),
//! forward and weight gradient, alternating run by run. Prints a Markdown table of medians and
//! of the median ratio (Winograd / im2col) with its range over rounds.
//!
//! `cargo bench --workspace --bench conv3x3 [-- ROUNDS [HEIGHT WIDTH] [NAME...]]` (defaults: 5
//! rounds, the inference size 384 x 1280, every layer; a NAME keeps the layers whose name
//! contains it; `--workspace` builds with the workspace's features, so it reuses the release
//! build).

use std::time::Instant;

use ednet_backend::kernels::weight_grad::ConvGeometry;
use ednet_backend::kernels::{conv_forward, weight_grad, winograd};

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

fn values(len: usize, seed: usize) -> Vec<f32> {
    (0..len)
        .map(|i| (((i + seed) * 2_654_435_761) % 2000) as f32 / 1000.0 - 1.0)
        .collect()
}

fn seconds(f: impl FnOnce() -> Vec<f32>) -> f64 {
    let start = Instant::now();
    std::hint::black_box(f());
    start.elapsed().as_secs_f64()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median ms of each side and the median ratio with its range, `a` and `b` alternating.
fn compare(rounds: usize, a: impl Fn() -> Vec<f32>, b: impl Fn() -> Vec<f32>) -> String {
    let (_, _) = (a(), b()); // warm-up: buffers, pages, caches
    let (mut ta, mut tb, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..rounds {
        let (x, y) = (seconds(&a), seconds(&b));
        ta.push(x);
        tb.push(y);
        ratios.push(y / x);
    }
    let (lo, hi) = ratios
        .iter()
        .fold((f64::MAX, f64::MIN), |(l, h), r| (l.min(*r), h.max(*r)));
    format!(
        "{:.1} | {:.1} | {:.2} ({lo:.2}-{hi:.2})",
        1e3 * median(ta),
        1e3 * median(tb),
        median(ratios)
    )
}

fn main() {
    // As the binaries run: freed memory kept for reuse, subnormals flushed, one worker per core.
    ednet_backend::cpu::configure_cpu_threads(0).expect("thread pool");
    let (numbers, names): (Vec<String>, Vec<String>) = std::env::args()
        .skip(1)
        .partition(|a| a.parse::<usize>().is_ok());
    let args: Vec<usize> = numbers.iter().filter_map(|a| a.parse().ok()).collect();
    let rounds = args.first().copied().unwrap_or(5);
    let (height, width) = match args[..] {
        [_, h, w, ..] => (h, w),
        _ => (384, 1280),
    };
    println!(
        "3 x 3 stride-1 layers of EDNet-F at {height} x {width}, batch 1, {} threads, {rounds} rounds",
        rayon::current_num_threads()
    );
    println!(
        "| layer | Ci -> Co @ size | forward im2col ms | Winograd ms | ratio (range) | weight grad im2col ms | Winograd ms | ratio (range) |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    for (name, ci, co, scale) in LAYERS {
        if !names.is_empty() && !names.iter().any(|n| name.contains(n.as_str())) {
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
        let used = if winograd::measured_faster(&g) {
            " (Winograd faster)"
        } else {
            ""
        };
        println!("| {name}{used} | {ci} -> {co} @ {h} x {w} | {forward} | {backward} |");
    }
}
