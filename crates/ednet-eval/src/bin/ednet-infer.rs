//! `ednet-infer`: the disparity of stereo pairs, at the inputs' exact sizes. One pair
//! (`--left L.png --right R.png --out PREFIX`), folders (`--left DIR --right DIR --out DIR`)
//! or globs (`--left 'left/*.png' --right 'right/*.png' --out DIR`), matched by file name.

use std::collections::HashMap;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Parser;
use ednet_backend::cli::{BackendArgs, one_of};

use ednet_backend::device::{BackendKind, inference_device};
use ednet_data::image_io::read_rgb;
use ednet_eval::config::EvalConfig;
use ednet_eval::inference::predict_pair;
use ednet_eval::predictions::write_prediction;
use ednet_model::weights::load_weights;
use ednet_model::{EdNet, EdNetConfig, Variant};

/// Predict the left disparity of rectified stereo pairs with EDNet.
///
/// Writes PREFIX.pfm (float disparities in pixels, at the input's size), PREFIX.png (KITTI
/// 16-bit encoding) and PREFIX-color.png (KITTI-style colours, white = --max-disp). With
/// folders or globs, PREFIX is OUT/<left file stem>.
#[derive(Parser)]
#[command(name = "ednet-infer", version)]
struct Args {
    /// Weights: a PyTorch .pth/.pt (optionally nested under `state_dict`, optionally with
    /// `module.` prefixes), a .safetensors in the public layout, or a checkpoint directory
    /// (`--checkpoint` is the same argument).
    #[arg(long, visible_alias = "checkpoint")]
    weights: PathBuf,
    /// Left view (PNG or JPEG), a folder of left views, or a quoted glob.
    #[arg(long)]
    left: String,
    /// Right view, a folder of right views, or a quoted glob (matched by file name).
    #[arg(long)]
    right: String,
    /// Output prefix for one pair; output folder for folders and globs.
    #[arg(long)]
    out: PathBuf,
    /// EDNet variant of the weights (default: a checkpoint directory's own, else F).
    #[arg(long, value_parser = one_of::<Variant>(&Variant::NAMES))]
    variant: Option<Variant>,
    /// Maximum disparity the network was built for, a multiple of 8 (default: a checkpoint
    /// directory's own, else 192).
    #[arg(long)]
    max_disp: Option<usize>,
    /// Backend (default flex) and CPU threads (default one per core).
    #[command(flatten)]
    run_on: BackendArgs,
}

fn main() -> ExitCode {
    // RUST_LOG=info (or debug, or e.g. wgpu_core=warn) shows Burn's, wgpu's and CubeCL's logs.
    env_logger::init();
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ednet-infer: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> Result<()> {
    args.run_on
        .configure_cpu(0)
        .context("setting the number of threads")?;
    let backend = args.run_on.backend_or(BackendKind::Flex);
    let config = network_config(&args)?;
    config.validate().map_err(anyhow::Error::msg)?;
    let pairs = stereo_pairs(&args.left, &args.right, &args.out)?;
    let device = inference_device(backend)?;
    let model = load_weights(EdNet::new(&config, &device), &args.weights)?;
    for (left_path, right_path, prefix) in &pairs {
        let left = read_rgb(left_path)?;
        let right = read_rgb(right_path)?;
        let start = Instant::now();
        let disparity = predict_pair(&model, &left, &right, &device)
            .with_context(|| format!("{} and {}", left_path.display(), right_path.display()))?;
        let elapsed = start.elapsed();
        let files = write_prediction(prefix, &disparity, config.max_disp as f32)?;
        eprintln!(
            "{} x {} pair in {:.0} ms on {backend}; wrote {}, {}, {}",
            disparity.width,
            disparity.height,
            elapsed.as_secs_f64() * 1000.0,
            files.pfm.display(),
            files.png.display(),
            files.color.display()
        );
    }
    Ok(())
}

/// The network to build: a checkpoint directory's recorded `[model]` (variant, `max_disp`,
/// `error_maps_at`), else the defaults; `--variant` / `--max-disp` override the defaults but
/// must agree with a checkpoint's own values.
fn network_config(args: &Args) -> Result<EdNetConfig> {
    let recorded = args.weights.join("config.toml");
    if !(args.weights.is_dir() && recorded.is_file()) {
        return Ok(EdNetConfig {
            variant: args.variant.unwrap_or_default(),
            max_disp: args.max_disp.unwrap_or(192),
            ..EdNetConfig::default()
        });
    }
    let config = EvalConfig::load(&recorded)?.model;
    if let Some(v) = args.variant.filter(|&v| v != config.variant) {
        bail!(
            "--variant {} contradicts the checkpoint: {} records model.variant = {:?}",
            v.name(),
            recorded.display(),
            config.variant.name()
        );
    }
    if let Some(m) = args.max_disp.filter(|&m| m != config.max_disp) {
        bail!(
            "--max-disp {m} contradicts the checkpoint: {} records model.max_disp = {}",
            recorded.display(),
            config.max_disp
        );
    }
    Ok(config)
}

fn is_glob(pattern: &str) -> bool {
    pattern.contains(['*', '?', '['])
}

/// Image files named by `spec`: a folder's PNG / JPEG files, a glob's matches, or one file.
fn image_files(spec: &str) -> Result<Vec<PathBuf>> {
    let path = Path::new(spec);
    let mut files: Vec<PathBuf> = if path.is_dir() {
        std::fs::read_dir(path)
            .with_context(|| spec.to_string())?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.is_file()
                    && p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                        matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg")
                    })
            })
            .collect()
    } else if is_glob(spec) {
        glob::glob(spec)
            .with_context(|| format!("bad glob {spec:?}"))?
            .filter_map(|p| p.ok())
            .filter(|p| p.is_file())
            .collect()
    } else {
        return Ok(vec![path.to_path_buf()]);
    };
    files.sort();
    if files.is_empty() {
        bail!("{spec}: no PNG or JPEG images");
    }
    Ok(files)
}

/// `(left, right, output prefix)` of every pair to run.
fn stereo_pairs(left: &str, right: &str, out: &Path) -> Result<Vec<(PathBuf, PathBuf, PathBuf)>> {
    let single = !Path::new(left).is_dir() && !is_glob(left);
    if single {
        return Ok(vec![(left.into(), right.into(), out.to_path_buf())]);
    }
    let rights: HashMap<OsString, PathBuf> = image_files(right)?
        .into_iter()
        .filter_map(|p| Some((p.file_name()?.to_os_string(), p)))
        .collect();
    image_files(left)?
        .into_iter()
        .map(|l| {
            let name = l.file_name().context("a file name")?.to_os_string();
            let r = rights.get(&name).with_context(|| {
                format!("{}: no right view of the same name in {right}", l.display())
            })?;
            let stem = l.file_stem().context("a file stem")?;
            Ok((l.clone(), r.clone(), out.join(stem)))
        })
        .collect()
}
