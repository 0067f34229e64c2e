//! `ednet-eval`: the numbers that go into papers.
//!
//! - `ednet-eval --checkpoint PATH [--config FILE] [--split val|test|train|train_all]
//!   [--json OUT|-] [--csv OUT|-] [--visualize N --vis-dir DIR]`: a network on a dataset
//!   split (`--weights` is another name for `--checkpoint`).
//! - `ednet-eval --pred DIR --gt DIR [--max-disp 192] [--allow-missing] [--json OUT]`:
//!   saved predictions of any method.
//! - `ednet-eval --pred DIR --dataset kitti2015|kitti2012|middlebury|eth3d --root ROOT
//!   [--split train_all] [--resolution Q|H|F]`: saved predictions (`DIR/NNNNNN_10.png|pfm`,
//!   `DIR/<Scene>.pfm`) under the benchmark's official protocol.
//! - `ednet-eval --submit kitti2015|kitti2012 --checkpoint PATH --root DIR --out DIR`: a
//!   KITTI submission of the test images.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Parser;
use ednet_backend::cli::BackendArgs;

use ednet_backend::device::BackendKind;
use ednet_data::dataset::{MiddleburyResolution, Split};
use ednet_data::fs::write_output;
use ednet_eval::Predictor;
use ednet_eval::config::EvalConfig;
use ednet_eval::devkit::{Benchmark, benchmark_of};
use ednet_eval::evaluate::{
    ModelEvalOptions, evaluate_benchmark_predictions, evaluate_model, evaluate_predictions,
};
use ednet_eval::progress::bar;
use ednet_eval::report::EvalReport;
use ednet_eval::submission::{SubmissionKind, submission_samples, write_submission};
use ednet_model::{DEFAULT_MAX_DISP, EdNetConfig};

/// Evaluate EDNet checkpoints or saved predictions with the Scene Flow metrics (EPE,
/// bad 1 px, bad 3 px, D1-all on valid pixels 0 < gt < max_disp, pooled over images) and,
/// on KITTI, the devkits' official values (no cap, holes filled, D1-bg/fg or Out-Noc/All).
#[derive(Parser)]
#[command(name = "ednet-eval", version)]
struct Args {
    /// Weights: a checkpoint directory of ours, a .safetensors or a PyTorch .pth
    /// (`--weights` is the same argument).
    #[arg(long, visible_alias = "weights")]
    checkpoint: Option<PathBuf>,
    /// Configuration naming the dataset and model (default: the checkpoint directory's
    /// config.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Split to evaluate (default: val with --checkpoint, train_all with --dataset).
    #[arg(long, value_enum)]
    split: Option<Split>,
    /// Evaluate at most this many images (0 = all).
    #[arg(long, default_value_t = 0)]
    max_images: usize,
    /// Folder of predictions (.pfm or KITTI .png), matched to --gt by relative path, or with
    /// --dataset named after the dataset's samples.
    #[arg(long, conflicts_with_all = ["checkpoint", "config", "submit"])]
    pred: Option<PathBuf>,
    /// Folder of ground truth (.pfm or KITTI .png).
    #[arg(long, requires = "pred", conflicts_with = "dataset")]
    gt: Option<PathBuf>,
    /// With --pred: evaluate under this benchmark's official protocol (no ground-truth cap;
    /// on KITTI, holes filled as the devkit does), the ground truth found under --root.
    #[arg(long, requires_all = ["pred", "root"], value_enum)]
    dataset: Option<Benchmark>,
    /// With --dataset middlebury: Q, H or F (default: the one present under --root, else H).
    #[arg(long, requires = "dataset", value_enum, ignore_case = true)]
    resolution: Option<MiddleburyResolution>,
    /// With --pred: count ground truth without prediction instead of failing.
    #[arg(long, requires = "pred")]
    allow_missing: bool,
    /// Dense ground truth at or above this is invalid (default: the model's max_disp, 192);
    /// sparse KITTI ground truth has no cap.
    #[arg(long)]
    max_disp: Option<usize>,
    /// Write a KITTI submission of the test images.
    #[arg(long, requires_all = ["checkpoint", "root", "out"], value_enum)]
    submit: Option<SubmissionKind>,
    /// With --submit or --dataset: the dataset root (KITTI: holding training/ and testing/).
    #[arg(long)]
    root: Option<PathBuf>,
    /// With --submit: the submission folder.
    #[arg(long, requires = "submit")]
    out: Option<PathBuf>,
    /// Write the metrics as one JSON object to this file (`-`: standard output).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the per-image metrics as CSV to this file (`-`: standard output).
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Write error panels (left, prediction, ground truth, error) of the first N images.
    #[arg(long, default_value_t = 0)]
    visualize: usize,
    /// Folder of the error panels.
    #[arg(long, default_value = "eval-visualize")]
    vis_dir: PathBuf,
    /// Backend (default flex) and CPU threads (default one per core).
    #[command(flatten)]
    run_on: BackendArgs,
}

fn main() -> ExitCode {
    ednet_backend::cli::main_of("ednet-eval", || {
        run(Args::parse()).map(|()| ExitCode::SUCCESS)
    })
}

fn write_outputs(report: &EvalReport, args: &Args) -> Result<()> {
    let to_stdout = |p: &Option<PathBuf>| p.as_ref().is_some_and(|p| p.as_os_str() == "-");
    if !to_stdout(&args.json) && !to_stdout(&args.csv) {
        print!("{}", report.table());
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report.to_json()).expect("JSON serialises");
        write_output(path, &(text + "\n"))?;
    }
    if let Some(path) = &args.csv {
        write_output(path, &report.to_csv())?;
    }
    Ok(())
}

/// The dataset and model of an evaluation: --config, else the checkpoint's config.toml.
fn eval_config(args: &Args, checkpoint: &Path) -> Result<EvalConfig> {
    let path = match &args.config {
        Some(p) => p.clone(),
        None if checkpoint.join("config.toml").is_file() => checkpoint.join("config.toml"),
        None => bail!(
            "--config FILE is needed: {} holds no config.toml",
            checkpoint.display()
        ),
    };
    Ok(EvalConfig::load(&path)?)
}

/// The network of `checkpoint` as `config` describes it, on `backend`.
fn load_predictor(
    checkpoint: &Path,
    config: &EdNetConfig,
    backend: BackendKind,
) -> Result<Predictor> {
    Predictor::load_network(checkpoint, config, backend)
        .with_context(|| format!("--checkpoint {}", checkpoint.display()))
}

fn run(args: Args) -> Result<()> {
    args.run_on
        .configure_cpu(0)
        .context("setting the number of threads")?;
    let backend = args.run_on.backend_or(BackendKind::Flex);
    if let (Some(pred), Some(gt)) = (&args.pred, &args.gt) {
        let max_disp = args.max_disp.unwrap_or(DEFAULT_MAX_DISP) as f32;
        let report = evaluate_predictions(pred, gt, max_disp, args.allow_missing)?;
        return write_outputs(&report, &args);
    }
    if let (Some(pred), Some(benchmark)) = (&args.pred, args.dataset) {
        let root = args.root.clone().expect("clap requires --root");
        let split = args.split.unwrap_or(Split::TrainAll);
        let mut samples = benchmark.dataset(root, args.resolution).index(split)?;
        if args.max_images > 0 {
            samples.truncate(args.max_images);
        }
        let report = evaluate_benchmark_predictions(pred, &samples, benchmark, args.allow_missing)?;
        return write_outputs(&report, &args);
    }
    if args.pred.is_some() {
        bail!(
            "--pred needs --gt DIR, or --dataset kitti2015|kitti2012|middlebury|eth3d --root ROOT"
        );
    }
    let Some(checkpoint) = args.checkpoint.clone() else {
        bail!(
            "give --checkpoint PATH (with --config or --submit), or --pred DIR with --gt DIR or --dataset NAME --root ROOT"
        );
    };
    if let Some(kind) = args.submit {
        let root = args.root.clone().expect("clap requires --root");
        let out = args.out.clone().expect("clap requires --out");
        let model_config = match &args.config {
            Some(path) => EvalConfig::load(path)?.model,
            None if checkpoint.join("config.toml").is_file() => {
                EvalConfig::load(&checkpoint.join("config.toml"))?.model
            }
            None => EdNetConfig::default(),
        };
        let predictor = load_predictor(&checkpoint, &model_config, backend)?;
        let samples = submission_samples(kind, &root)?;
        let progress = bar(samples.len(), "images");
        let written = write_submission(
            predictor.model(),
            &samples,
            kind.benchmark(),
            &out,
            predictor.device(),
            |_| progress.inc(1),
        )?;
        progress.finish_and_clear();
        println!(
            "wrote {} predictions under {} (zip its contents for the benchmark)",
            written.len(),
            out.display()
        );
        return Ok(());
    }
    let config = eval_config(&args, &checkpoint)?;
    let mut samples = config.dataset.index(args.split.unwrap_or(Split::Val))?;
    if args.max_images > 0 {
        samples.truncate(args.max_images);
    }
    let predictor = load_predictor(&checkpoint, &config.model, backend)?;
    let max_disp = args.max_disp.unwrap_or(config.model.max_disp) as f32;
    if args.visualize > 0 {
        std::fs::create_dir_all(&args.vis_dir)
            .with_context(|| format!("{}", args.vis_dir.display()))?;
    }
    let progress = bar(samples.len(), "images");
    let options = ModelEvalOptions {
        max_disp,
        benchmark: benchmark_of(&config.dataset),
        visualize: (args.visualize > 0).then_some((args.vis_dir.as_path(), args.visualize)),
    };
    let report = evaluate_model(
        predictor.model(),
        &samples,
        predictor.device(),
        &options,
        |r| {
            progress.set_message(r.name.clone());
            progress.inc(1);
        },
    )?;
    progress.finish_and_clear();
    write_outputs(&report, &args)
}
