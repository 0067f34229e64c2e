//! Times one CPU kernel on one 3 x 3 layer shape (padding 1), for comparing two builds of the
//! kernels (check out each commit, build this example, alternate the two binaries):
//!
//! ```sh
//! cargo build --release --workspace --features wgpu-untuned --example kernel_time
//! target/release/examples/kernel_time KERNEL CI CO H W CALLS
//! ```
//!
//! (Built with `-p ednet-backend` instead, Burn's crates compile again in that package's
//! feature set.)
//!
//! `KERNEL` is `winograd-forward` (the tiles the dispatch picks), `winograd4-forward`
//! (F(4 x 4, 3 x 3)), `winograd2-forward` (F(2 x 2, 3 x 3)), the same three of the weight
//! gradient (`winograd-weight-grad`, `winograd4-weight-grad`, `winograd2-weight-grad`),
//! `im2col-forward` or `im2col-weight-grad` (the latter two are also what small maps run as,
//! split by channel), all of a stride-1 convolution of an `H x W` input; or `stride2-adjoint`,
//! the adjoint of a stride-2 convolution of an `H x W` input (the transposed convolution
//! `CO -> CI` of an `H/2 x W/2` map, as the hourglass's; a stride-2 convolution's input
//! gradient). Prints the mean milliseconds per call after one warm-up call.

use std::time::Instant;

use ednet_backend::kernels::conv::ConvGeometry;
use ednet_backend::kernels::conv::{adjoint, forward as conv_forward, weight_grad, winograd};

const USAGE: &str = "usage: kernel_time KERNEL CI CO H W CALLS (KERNEL: winograd-forward, \
                     winograd4-forward, winograd2-forward, winograd-weight-grad, \
                     winograd4-weight-grad, winograd2-weight-grad, im2col-forward, \
                     im2col-weight-grad or stride2-adjoint)";

/// The kernel's name and the five numbers, or what is wrong with the command line.
fn arguments() -> Result<(String, [usize; 5]), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [kernel, numbers @ ..] = &args[..] else {
        return Err("no kernel named".into());
    };
    let numbers = numbers
        .iter()
        .map(|a| a.parse().map_err(|_| format!("{a:?} is not a count")))
        .collect::<Result<Vec<usize>, _>>()?;
    let numbers: [usize; 5] = numbers
        .try_into()
        .map_err(|n: Vec<usize>| format!("{} numbers, not 5", n.len()))?;
    Ok((kernel.clone(), numbers))
}

fn main() {
    let (kernel, [ci, co, h, w, calls]) = arguments().unwrap_or_else(|error| {
        eprintln!("kernel_time: {error}\n{USAGE}");
        std::process::exit(2);
    });
    ednet_backend::cpu::configure_cpu_threads(0).expect("thread pool");
    let stride = if kernel == "stride2-adjoint" { 2 } else { 1 };
    let (oh, ow) = ((h - 1) / stride + 1, (w - 1) / stride + 1);
    let g = ConvGeometry {
        batch: 1,
        in_channels: ci,
        out_channels: co,
        input: [1, h, w],
        output: [1, oh, ow],
        kernel: [1, 3, 3],
        stride: [1, stride, stride],
        padding: [0, 1, 1],
        dilation: [1; 3],
    };
    let x: Vec<f32> = (0..ci * h * w).map(|i| (i % 13) as f32 * 0.1).collect();
    let dy: Vec<f32> = (0..co * oh * ow).map(|i| (i % 11) as f32 * 0.1).collect();
    let weights: Vec<f32> = (0..g.weight_len()).map(|i| (i % 7) as f32 * 0.1).collect();
    let run: Box<dyn Fn() -> Vec<f32>> = match kernel.as_str() {
        "winograd-forward" => Box::new(|| winograd::conv3x3(&g, &x, &weights)),
        "winograd4-forward" => {
            Box::new(|| winograd::conv3x3_with(&g, &x, &weights, winograd::TileSize::Four))
        }
        "winograd2-forward" => {
            Box::new(|| winograd::conv3x3_with(&g, &x, &weights, winograd::TileSize::Two))
        }
        "winograd-weight-grad" => Box::new(|| winograd::conv3x3_weight_grad(&g, &x, &dy)),
        "winograd4-weight-grad" => {
            Box::new(|| winograd::weight_grad_with(&g, &x, &dy, winograd::TileSize::Four))
        }
        "winograd2-weight-grad" => {
            Box::new(|| winograd::weight_grad_with(&g, &x, &dy, winograd::TileSize::Two))
        }
        "im2col-forward" => Box::new(|| conv_forward::im2col_forward(&g, &x, &weights)),
        "im2col-weight-grad" => Box::new(|| weight_grad::im2col_weight_grad(&g, &x, &dy)),
        "stride2-adjoint" => Box::new(|| adjoint::conv_adjoint(&g, &dy, &weights)),
        other => {
            eprintln!("kernel_time: unknown kernel {other:?}\n{USAGE}");
            std::process::exit(2);
        }
    };
    std::hint::black_box(run());
    let start = Instant::now();
    for _ in 0..calls {
        std::hint::black_box(run());
    }
    println!(
        "{:.3} ms per call",
        start.elapsed().as_secs_f64() * 1e3 / calls.max(1) as f64
    );
}
