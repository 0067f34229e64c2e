//! `ednet-infer`: the disparity of a stereo pair, at the input's exact size.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;

use ednet_data::image_io::read_rgb;
use ednet_eval::predictions::write_prediction;
use ednet_model::backend::{BackendKind, inference_device};
use ednet_model::inference::predict_pair;
use ednet_model::weights::load_weights;
use ednet_model::{EdNet, EdNetConfig, Variant};

/// Predict the left disparity of a rectified stereo pair with EDNet.
///
/// Writes PREFIX.pfm (float disparities in pixels, at the input's size), PREFIX.png (KITTI
/// 16-bit encoding) and PREFIX-color.png (KITTI-style colours, white = --max-disp).
#[derive(Parser)]
#[command(name = "ednet-infer", version)]
struct Args {
    /// Weights: a PyTorch .pth/.pt (optionally nested under `state_dict`, optionally with
    /// `module.` prefixes), a .safetensors in the public layout, or a checkpoint directory.
    #[arg(long)]
    weights: PathBuf,
    /// Left view (PNG or JPEG).
    #[arg(long)]
    left: PathBuf,
    /// Right view (PNG or JPEG).
    #[arg(long)]
    right: PathBuf,
    /// Output prefix.
    #[arg(long)]
    out: PathBuf,
    /// Backend: flex (CPU, default), ndarray (CPU), wgpu or cuda (if compiled in).
    #[arg(long, default_value = "flex")]
    backend: String,
    /// EDNet variant of the weights (NRS, NRCo, NR, NA, NS, F).
    #[arg(long, default_value = "F")]
    variant: String,
    /// Maximum disparity the network was built for (a multiple of 8).
    #[arg(long, default_value_t = 192)]
    max_disp: usize,
    /// CPU threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ednet-infer: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> Result<()> {
    if args.threads > 0 {
        rayon::ThreadPoolBuilder::new()
            .num_threads(args.threads)
            .build_global()
            .context("setting the number of threads")?;
    }
    let backend: BackendKind = args.backend.parse()?;
    let variant: Variant = args.variant.parse().map_err(anyhow::Error::msg)?;
    let config = EdNetConfig {
        variant,
        max_disp: args.max_disp,
        ..EdNetConfig::default()
    };
    config.validate().map_err(anyhow::Error::msg)?;
    let device = inference_device(backend)?;
    let left = read_rgb(&args.left)?;
    let right = read_rgb(&args.right)?;
    let model = load_weights(EdNet::new(&config, &device), &args.weights)?;
    let start = Instant::now();
    let disparity = predict_pair(&model, &left, &right, &device)
        .with_context(|| format!("{} and {}", args.left.display(), args.right.display()))?;
    let elapsed = start.elapsed();
    let files = write_prediction(&args.out, &disparity, args.max_disp as f32)?;
    eprintln!(
        "{} x {} pair in {:.0} ms on {backend}; wrote {}, {}, {}",
        disparity.width,
        disparity.height,
        elapsed.as_secs_f64() * 1000.0,
        files.pfm.display(),
        files.png.display(),
        files.color.display()
    );
    Ok(())
}
