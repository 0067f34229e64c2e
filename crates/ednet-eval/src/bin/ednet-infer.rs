//! `ednet-infer`: the disparity of stereo pairs, at the inputs' exact sizes. One pair
//! (`--left L.png --right R.png --out PREFIX`), folders (`--left DIR --right DIR --out DIR`)
//! or globs (`--left 'left/*.png' --right 'right/*.png' --out DIR`), matched by file name.
//! With a camera's calibration, also depth maps and point clouds; with `--lr-check`, the
//! right view's disparity and a confidence mask; always a rectification check.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use ednet_backend::cli::BackendArgs;

use ednet_backend::device::BackendKind;
use ednet_data::image_io::{RgbImage, read_rgb};
use ednet_eval::camera::depth::PointSelection;
use ednet_eval::camera::outputs::{CameraOutputs, write_camera_outputs};
use ednet_eval::camera::{Calibration, LengthUnit, read_calibration};
use ednet_eval::pairs::{StereoPairPaths, stereo_pairs};
use ednet_eval::predictions::write_prediction;
use ednet_eval::predictor::{Disparity, NetworkChoice, Predictor};
use ednet_eval::progress::bar;
use ednet_eval::rectification::{WARN_ABOVE_PX, vertical_offset};
use ednet_model::Variant;

/// Predict the left disparity of rectified stereo pairs with EDNet.
///
/// Writes PREFIX.pfm (float disparities in pixels, at the input's size), PREFIX.png (KITTI
/// 16-bit encoding) and PREFIX-color.png (KITTI-style colours, white = --max-disp). With
/// folders or globs, PREFIX is OUT/<left file stem>. With --calib (or --focal and --baseline):
/// --depth writes PREFIX-depth.pfm (the baseline's unit) and PREFIX-depth.png (16-bit mm),
/// --ply writes PREFIX.ply. --lr-check writes PREFIX-right.pfm and PREFIX-confidence.png.
/// Every pair's vertical offset is checked: above 1 px, a warning.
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
    #[arg(long, value_enum, ignore_case = true)]
    variant: Option<Variant>,
    /// Maximum disparity the network was built for, a multiple of 8 (default: a checkpoint
    /// directory's own, else 192).
    #[arg(long)]
    max_disp: Option<usize>,
    /// Backend (default flex) and CPU threads (default one per core).
    #[command(flatten)]
    run_on: BackendArgs,
    /// The camera, depth and point-cloud options.
    #[command(flatten)]
    camera: CameraArgs,
    /// Writes a JSON report (per pair: files, timing, `vertical_offset_px`, `points`) to
    /// this path (`-`: standard output).
    #[arg(long)]
    json: Option<PathBuf>,
}

/// A user's camera and what to make of it.
#[derive(clap::Args)]
struct CameraArgs {
    /// Calibration file: a Middlebury calib.txt, a KITTI calib_cam_to_cam.txt or a KITTI
    /// object / scene-flow calibration (P2:, P3:), detected from the content.
    #[arg(long, conflicts_with_all = ["focal", "baseline"])]
    calib: Option<PathBuf>,
    /// Focal length in pixels (instead of --calib; needs --baseline).
    #[arg(long, requires = "baseline")]
    focal: Option<f64>,
    /// Baseline, in --baseline-unit (instead of --calib; needs --focal).
    #[arg(long, requires = "focal")]
    baseline: Option<f64>,
    /// The unit of --baseline, and so of the depths: m or mm.
    #[arg(long, default_value = "m", value_parser = ["m", "mm"], requires = "baseline")]
    baseline_unit: String,
    /// Principal point's column in pixels (default: the image centre, (width - 1) / 2).
    #[arg(long, requires = "focal")]
    cx: Option<f64>,
    /// Principal point's row in pixels (default: (height - 1) / 2).
    #[arg(long, requires = "focal")]
    cy: Option<f64>,
    /// Added to every disparity before depth (Middlebury's doffs; default 0).
    #[arg(long, requires = "focal")]
    doffs: Option<f64>,
    /// Write PREFIX-depth.pfm and PREFIX-depth.png (needs a calibration).
    #[arg(long)]
    depth: bool,
    /// Write PREFIX.ply, the points coloured from the left view (needs a calibration).
    #[arg(long)]
    ply: bool,
    /// Leave points deeper than this (the baseline's unit) out of the cloud.
    #[arg(long, requires = "ply")]
    max_depth: Option<f64>,
    /// Every N-th row and column become points.
    #[arg(long, default_value_t = 1, requires = "ply")]
    ply_step: usize,
    /// Left-right check: run the mirrored pair too and mark left pixels whose disparities
    /// differ by more than T pixels inconsistent (left out of depth and points).
    #[arg(long, value_name = "T")]
    lr_check: Option<f32>,
    /// Fill inconsistent pixels from their background neighbour on the row (PREFIX-filled.pfm,
    /// which depth and points then use).
    #[arg(long, requires = "lr_check")]
    lr_fill: bool,
}

impl CameraArgs {
    /// The outputs asked for, checked before any network runs; `first_size` is the first
    /// pair's size (for --focal's default principal point).
    fn outputs(&self, first_size: (usize, usize)) -> Result<CameraOutputs> {
        let calibration = match (&self.calib, self.focal, self.baseline) {
            (Some(path), _, _) => Some(read_calibration(path)?),
            (None, Some(focal), Some(baseline)) => Some(Calibration::given(
                focal,
                baseline,
                LengthUnit::from_symbol(&self.baseline_unit).context("--baseline-unit")?,
                (self.cx, self.cy),
                self.doffs,
                first_size,
            )?),
            _ => None,
        };
        if (self.depth || self.ply) && calibration.is_none() {
            bail!("--depth and --ply need the camera: --calib FILE, or --focal F --baseline B");
        }
        if let Some(t) = self.lr_check.filter(|t| !(t.is_finite() && *t > 0.0)) {
            bail!("--lr-check {t}: the threshold must be a positive number of pixels");
        }
        if self.ply_step == 0 {
            bail!("--ply-step 0: the step must be at least 1");
        }
        if let Some(z) = self.max_depth.filter(|z| !(z.is_finite() && *z > 0.0)) {
            bail!("--max-depth {z}: the depth must be positive");
        }
        Ok(CameraOutputs {
            calibration,
            depth: self.depth,
            ply: self.ply,
            selection: PointSelection {
                step: self.ply_step,
                max_depth: self.max_depth,
            },
            lr_threshold: self.lr_check,
            lr_fill: self.lr_fill,
        })
    }
}

fn main() -> ExitCode {
    ednet_backend::cli::main_of("ednet-infer", || {
        run(Args::parse()).map(|()| ExitCode::SUCCESS)
    })
}

fn run(args: Args) -> Result<()> {
    args.run_on
        .configure_cpu(0)
        .context("setting the number of threads")?;
    let backend = args.run_on.backend_or(BackendKind::Flex);
    let choice = NetworkChoice {
        variant: args.variant,
        max_disp: args.max_disp,
    };
    let config = choice.resolve(&args.weights)?;
    config.validate().map_err(anyhow::Error::msg)?;
    let pairs = stereo_pairs(&args.left, &args.right, &args.out)?;
    let first_size = match pairs.first() {
        Some(pair) if args.camera.focal.is_some() => {
            let image = read_rgb(&pair.left)?;
            (image.width, image.height)
        }
        _ => (0, 0),
    };
    let outputs = args.camera.outputs(first_size)?;
    let predictor = Predictor::load_network(&args.weights, &config, backend)?;
    let progress = bar(pairs.len(), "pairs");
    let started = Instant::now();
    let mut reports = Vec::with_capacity(pairs.len());
    let mut network = Duration::ZERO;
    // The next pair is read and decoded on its own thread while the network runs.
    let outcome = std::thread::scope(|scope| -> Result<()> {
        for (pair, views) in pairs.iter().zip(read_ahead(scope, &pairs)) {
            let (left, right) = views?;
            let done = run_pair(&predictor, pair, &left, &right, &outputs, backend)?;
            network += done.network;
            progress.suspend(|| done.lines.iter().for_each(|line| eprintln!("{line}")));
            progress.inc(1);
            reports.push(done.report);
        }
        Ok(())
    });
    progress.finish_and_clear();
    let throughput = Throughput::of(reports.len(), started.elapsed(), network);
    if outcome.is_ok() {
        eprintln!("{}", throughput.line(backend));
    }
    // A run stopped by a bad pair still reports the pairs it wrote, and why it stopped.
    if let Some(path) = &args.json {
        let mut report = serde_json::json!({ "pairs": reports, "summary": throughput.to_json() });
        if let Err(e) = &outcome {
            report["error"] = serde_json::json!(format!("{e:#}"));
        }
        let text = serde_json::to_string_pretty(&report)?;
        ednet_data::fs::write_output(path, &format!("{text}\n"))?;
    }
    outcome
}

/// The decoded views of every pair in order, each read on a thread of `scope` while the
/// caller works on the one before (one pair ahead). The reader stops when the receiver is
/// dropped.
fn read_ahead<'scope>(
    scope: &'scope std::thread::Scope<'scope, '_>,
    pairs: &'scope [StereoPairPaths],
) -> mpsc::IntoIter<Result<(RgbImage, RgbImage)>> {
    let (sender, receiver) = mpsc::sync_channel(1);
    scope.spawn(move || {
        for pair in pairs {
            let views = read_rgb(&pair.left)
                .and_then(|left| Ok((left, read_rgb(&pair.right)?)))
                .map_err(anyhow::Error::from);
            if sender.send(views).is_err() {
                break;
            }
        }
    });
    receiver.into_iter()
}

/// What running one pair gave.
struct PairDone {
    /// The pair's entry of the JSON report.
    report: serde_json::Value,
    /// The pair's lines for stderr (a rectification warning, then what was written).
    lines: Vec<String>,
    /// Time in the network (both directions with --lr-check).
    network: Duration,
}

/// Predicts one pair and writes its outputs.
fn run_pair(
    predictor: &Predictor,
    pair: &StereoPairPaths,
    left: &RgbImage,
    right: &RgbImage,
    outputs: &CameraOutputs,
    backend: BackendKind,
) -> Result<PairDone> {
    let name = format!("{} and {}", pair.left.display(), pair.right.display());
    let offset = vertical_offset(left, right);
    let warning = offset.filter(|o| o.abs() > WARN_ABOVE_PX).map(|rows| {
        format!(
            "ednet-infer: warning: {name}: the views are {rows:+.1} rows apart vertically \
             (above {WARN_ABOVE_PX} px): the pair does not look rectified, and the \
             disparities will be wrong"
        )
    });
    let start = Instant::now();
    let disparity = predictor.predict(left, right).context(name.clone())?;
    let elapsed = start.elapsed();
    let right_disparity = match outputs.lr_threshold {
        Some(_) => Some(predictor.predict_right(left, right).context(name)?),
        None => None,
    };
    let network = start.elapsed();
    let max_disp = predictor.config().max_disp as f32;
    let files = write_prediction(&pair.prefix, disparity.map(), max_disp)?;
    let camera = write_camera_outputs(
        &pair.prefix,
        left,
        disparity.map(),
        right_disparity.as_ref().map(Disparity::map),
        outputs,
    )?;
    let mut written = vec![files.pfm, files.png, files.color];
    written.extend(camera.files);
    let names: Vec<String> = written.iter().map(|p| p.display().to_string()).collect();
    let done = format!(
        "{} x {} pair in {:.0} ms on {backend}; wrote {}",
        disparity.width(),
        disparity.height(),
        elapsed.as_secs_f64() * 1000.0,
        names.join(", ")
    );
    let report = serde_json::json!({
        "left": pair.left.display().to_string(),
        "right": pair.right.display().to_string(),
        "width": disparity.width(),
        "height": disparity.height(),
        "ms": elapsed.as_secs_f64() * 1000.0,
        "vertical_offset_px": offset,
        "points": camera.points,
        "consistent_fraction": camera.consistent_fraction,
        "files": names,
    });
    let lines = warning.into_iter().chain([done]).collect();
    Ok(PairDone {
        report,
        lines,
        network,
    })
}

/// A run's speed: pairs per second from the first read to the last write, and the mean time
/// per pair, all of it and the network's part.
struct Throughput {
    pairs: usize,
    seconds: f64,
    network_seconds: f64,
}

impl Throughput {
    fn of(pairs: usize, wall: Duration, network: Duration) -> Self {
        Self {
            pairs,
            seconds: wall.as_secs_f64(),
            network_seconds: network.as_secs_f64(),
        }
    }

    fn mean_ms(&self, seconds: f64) -> f64 {
        1000.0 * seconds / self.pairs.max(1) as f64
    }

    fn pairs_per_second(&self) -> f64 {
        self.pairs as f64 / self.seconds.max(f64::MIN_POSITIVE)
    }

    fn line(&self, backend: BackendKind) -> String {
        let plural = if self.pairs == 1 { "" } else { "s" };
        format!(
            "{} pair{plural} in {:.2} s on {backend}: {:.2} pairs per second, {:.0} ms per pair \
             ({:.0} ms in the network)",
            self.pairs,
            self.seconds,
            self.pairs_per_second(),
            self.mean_ms(self.seconds),
            self.mean_ms(self.network_seconds)
        )
    }

    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "pairs": self.pairs,
            "seconds": self.seconds,
            "pairs_per_second": self.pairs_per_second(),
            "mean_ms_per_pair": self.mean_ms(self.seconds),
            "mean_network_ms_per_pair": self.mean_ms(self.network_seconds),
        })
    }
}
