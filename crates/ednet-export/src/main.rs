//! `ednet-export`: an EDNet checkpoint as a standard ONNX model, weights embedded, for
//! ONNX Runtime, OpenVINO or TensorRT.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use ednet_backend::device::BackendKind;
use ednet_data::fs::write_file_atomically;
use ednet_eval::predictor::{NetworkChoice, Predictor};
use ednet_export::{DEFAULT_OPSET, ExportOptions, export_onnx};
use ednet_model::Variant;

/// Export the eval-mode EDNet of a checkpoint (or a bare weights file) as an ONNX model.
///
/// Inputs `left` and `right`: float32 [1, 3, H, W], the views ImageNet-normalised exactly as
/// ednet-infer feeds the network (RGB / 255, minus the mean (0.485, 0.456, 0.406), divided
/// by the deviation (0.229, 0.224, 0.225)). Output `disparity`: float32 [1, H, W], the
/// full-resolution disparity of the left view in pixels. The size is fixed at export; H and
/// W are multiples of 64 (pad other sizes as ednet-infer does: zeros at the top and on the
/// right, after normalisation).
#[derive(Parser)]
#[command(name = "ednet-export", version)]
struct Args {
    /// Weights: a checkpoint directory (its config.toml gives the network), a .safetensors
    /// in the public layout or a PyTorch .pth (`--checkpoint` is the same argument).
    #[arg(long, visible_alias = "checkpoint")]
    weights: PathBuf,
    /// The ONNX file to write.
    #[arg(long)]
    out: PathBuf,
    /// Input height in pixels, a multiple of 64.
    #[arg(long)]
    height: usize,
    /// Input width in pixels, a multiple of 64.
    #[arg(long)]
    width: usize,
    /// ONNX operator set, 16 to 20.
    #[arg(long, default_value_t = DEFAULT_OPSET)]
    opset: i64,
    /// EDNet variant of the weights (default: a checkpoint directory's own, else F).
    #[arg(long, value_enum, ignore_case = true)]
    variant: Option<Variant>,
    /// Maximum disparity the network was built for (default: a checkpoint directory's own,
    /// else 192).
    #[arg(long)]
    max_disp: Option<usize>,
}

fn main() -> ExitCode {
    ednet_backend::cli::main_of("ednet-export", || run(Args::parse()))
}

fn run(args: Args) -> Result<ExitCode> {
    let options = ExportOptions {
        height: args.height,
        width: args.width,
        opset: args.opset,
    };
    options.validate()?;
    let choice = NetworkChoice {
        variant: args.variant,
        max_disp: args.max_disp,
    };
    let config = choice.resolve(&args.weights)?;
    let predictor = Predictor::load_network(&args.weights, &config, BackendKind::Flex)?;
    let bytes = export_onnx(predictor.model(), &options)
        .with_context(|| format!("exporting EDNet-{}", config.variant.name()))?;
    write_file_atomically(&args.out, &bytes)?;
    eprintln!(
        "wrote {} ({:.1} MB): EDNet-{}, max_disp {}, inputs left/right [1, 3, {h}, {w}], \
         output disparity [1, {h}, {w}], opset {}",
        args.out.display(),
        bytes.len() as f64 / 1e6,
        config.variant.name(),
        config.max_disp,
        options.opset,
        h = options.height,
        w = options.width,
    );
    Ok(ExitCode::SUCCESS)
}
