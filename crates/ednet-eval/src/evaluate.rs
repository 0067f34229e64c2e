//! Evaluations: a network on indexed samples (also used by training-time validation), and
//! saved predictions against ground truth, matched by file name.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::inference::{InferenceError, predict_pair};
use burn::tensor::Device;
use ednet_data::disparity::{DisparityMap, read_disparity};
use ednet_data::image_io::read_gray8_png;
use ednet_data::image_io::{read_rgb, write_rgb_png};
use ednet_data::sample::{GroundTruthDensity, StereoSample};
use ednet_model::EdNet;

use crate::devkit::{
    Benchmark, BenchmarkImage, BenchmarkReport, PredictionSource, RegionCounts, fill_holes,
    mark_holes,
};
use crate::metrics::{ErrorCounts, SizeMismatch};
use crate::report::{EvalReport, ImageResult};
use crate::visualize::error_panel;
use ednet_backend::resources::peak_rss_mb;

/// Why an evaluation cannot proceed.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A file could not be read or written.
    #[error(transparent)]
    Data(#[from] ednet_data::DataError),
    /// A sample to evaluate has no ground truth.
    #[error("{0}: no ground truth to evaluate against")]
    NoGroundTruth(String),
    /// The views of a pair cannot be run.
    #[error("{name}: {source}")]
    Inference {
        /// The sample.
        name: String,
        /// Why.
        source: InferenceError,
    },
    /// Prediction and ground truth differ in size.
    #[error(
        "{prediction}: prediction is {pred_size:?} (w x h) but ground truth {ground_truth} is {gt_size:?}"
    )]
    SizeMismatch {
        /// The prediction file (or sample name).
        prediction: String,
        /// Its size.
        pred_size: (usize, usize),
        /// The ground-truth file.
        ground_truth: PathBuf,
        /// Its size.
        gt_size: (usize, usize),
    },
    /// A ground-truth file has no prediction (without `--allow-missing`).
    #[error(
        "{ground_truth}: no prediction {expected}.pfm or {expected}.png (use --allow-missing to count and skip)"
    )]
    MissingPrediction {
        /// The ground-truth file.
        ground_truth: PathBuf,
        /// The prediction path expected, without extension.
        expected: PathBuf,
    },
    /// Nothing to evaluate.
    #[error("{0}")]
    Empty(String),
}

/// Options of a network evaluation.
pub struct ModelEvalOptions<'a> {
    /// Dense ground truth (Scene Flow) at or above this is invalid; sparse (KITTI) ground
    /// truth has no cap: every pixel > 0 counts, as in the devkits.
    pub max_disp: f32,
    /// The benchmark protocol to report as well (KITTI configs).
    pub benchmark: Option<Benchmark>,
    /// Write the error panel of the first `n` images into the folder.
    pub visualize: Option<(&'a Path, usize)>,
}

fn check_sizes(
    prediction: &DisparityMap,
    what: &str,
    gt: &DisparityMap,
    gt_path: &Path,
) -> Result<(), EvalError> {
    if (prediction.width, prediction.height) != (gt.width, gt.height) {
        return Err(EvalError::SizeMismatch {
            prediction: what.to_string(),
            pred_size: (prediction.width, prediction.height),
            ground_truth: gt_path.to_path_buf(),
            gt_size: (gt.width, gt.height),
        });
    }
    Ok(())
}

fn image_result(
    name: &str,
    prediction: &DisparityMap,
    gt: &DisparityMap,
    max_disp: f32,
    time_ms: Option<f64>,
    total: &mut ErrorCounts,
) -> ImageResult {
    let counts = ErrorCounts::of_image(&prediction.data, &gt.data, max_disp)
        .unwrap_or_else(|SizeMismatch { .. }| unreachable!("sizes were checked"));
    total.add(&counts);
    ImageResult {
        name: name.to_string(),
        metrics: counts.metrics(),
        time_ms,
    }
}

/// The file name of a sample's error panel.
fn panel_file(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{}.png", name.replace(['/', '\\'], "_")))
}

/// Evaluates `model` (eval mode) on `samples` at their full size (padded to 64 and cropped
/// back). `on_image` is called after each image (for progress).
pub fn evaluate_model(
    model: &EdNet,
    samples: &[StereoSample],
    device: &Device,
    options: &ModelEvalOptions,
    mut on_image: impl FnMut(&ImageResult),
) -> Result<EvalReport, EvalError> {
    if samples.is_empty() {
        return Err(EvalError::Empty("the split has no samples".into()));
    }
    let mut total = ErrorCounts::default();
    let mut per_image = Vec::with_capacity(samples.len());
    let mut benchmark = options.benchmark.map(BenchmarkReport::new);
    for (i, sample) in samples.iter().enumerate() {
        let gt_path = sample
            .disparity
            .as_ref()
            .ok_or_else(|| EvalError::NoGroundTruth(sample.name.clone()))?;
        let gt = read_disparity(gt_path)?;
        let (left, right) = (read_rgb(&sample.left)?, read_rgb(&sample.right)?);
        let start = Instant::now();
        let prediction =
            predict_pair(model, &left, &right, device).map_err(|source| EvalError::Inference {
                name: sample.name.clone(),
                source,
            })?;
        let mut prediction = prediction;
        // A network's output has no holes: a non-finite value is an infinite error.
        for v in prediction.data.iter_mut().filter(|v| !v.is_finite()) {
            *v = f32::INFINITY;
        }
        let time_ms = start.elapsed().as_secs_f64() * 1000.0;
        check_sizes(&prediction, &sample.name, &gt, gt_path)?;
        if let Some(report) = &mut benchmark {
            let image = benchmark_image(report.benchmark, sample, &prediction, &gt, gt_path)?;
            report.images.push(image);
        }
        if let Some((dir, n)) = options.visualize
            && i < n
        {
            let panel = error_panel(&left, &prediction.data, &gt.data, options.max_disp);
            write_rgb_png(panel_file(dir, &sample.name), &panel)?;
        }
        let result = image_result(
            &sample.name,
            &prediction,
            &gt,
            ground_truth_cap(sample, options.max_disp, options.benchmark.is_some()),
            Some(time_ms),
            &mut total,
        );
        on_image(&result);
        per_image.push(result);
    }
    Ok(EvalReport {
        pooled: total.metrics(),
        per_image,
        missing: Vec::new(),
        peak_rss_mb: peak_rss_mb(),
        benchmark,
    })
}

/// The ground-truth cap of a sample: `max_disp` for dense ground truth (the Scene Flow
/// papers' `0 < gt < max_disp`), none for sparse (KITTI) ground truth or under a benchmark's
/// official protocol (`official`).
pub fn ground_truth_cap(sample: &StereoSample, max_disp: f32, official: bool) -> f32 {
    match sample.density {
        GroundTruthDensity::Dense if !official => max_disp,
        _ => f32::INFINITY,
    }
}

/// One image under a benchmark's protocol: `prediction` (NaN = hole) against the sample's
/// ground truth `gt` (read from `gt_path`), its noc map (or non-occlusion mask) and its
/// object map when it has them.
fn benchmark_image(
    benchmark: Benchmark,
    sample: &StereoSample,
    prediction: &DisparityMap,
    gt: &DisparityMap,
    gt_path: &Path,
) -> Result<BenchmarkImage, EvalError> {
    let foreground = match &sample.evaluation.object_map {
        Some(path) => {
            let (width, height, values) = read_gray8_png(path)?;
            if (width, height) != (gt.width, gt.height) {
                return Err(EvalError::SizeMismatch {
                    prediction: path.display().to_string(),
                    pred_size: (width, height),
                    ground_truth: gt_path.to_path_buf(),
                    gt_size: (gt.width, gt.height),
                });
            }
            Some(values.into_iter().map(|v| v > 0).collect::<Vec<bool>>())
        }
        None => None,
    };
    let region = |map: &DisparityMap| {
        RegionCounts::of_image(
            &prediction.data,
            &map.data,
            foreground.as_deref(),
            gt.width,
            benchmark.fills_holes(),
        )
        .unwrap_or_else(|SizeMismatch { .. }| unreachable!("sizes were checked"))
    };
    let noc = match (
        &sample.evaluation.noc_disparity,
        &sample.evaluation.noc_mask,
    ) {
        (Some(path), _) => {
            let noc = read_disparity(path)?;
            check_sizes(&noc, &path.display().to_string(), gt, gt_path)?;
            Some(region(&noc))
        }
        (None, Some(path)) => {
            let (width, height, mask) = read_gray8_png(path)?;
            let noc = DisparityMap {
                width,
                height,
                data: mask
                    .iter()
                    .zip(&gt.data)
                    .map(|(&m, &d)| if m == 255 { d } else { f32::NAN })
                    .collect(),
            };
            check_sizes(&noc, &path.display().to_string(), gt, gt_path)?;
            Some(region(&noc))
        }
        (None, None) => None,
    };
    Ok(BenchmarkImage {
        name: sample.name.clone(),
        all: region(gt),
        noc,
    })
}

/// A prediction file whose holes are marked NaN (see [`mark_holes`]).
fn read_prediction_with_holes(path: &Path) -> Result<DisparityMap, EvalError> {
    let mut map = read_disparity(path)?;
    let source = if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        PredictionSource::KittiPng
    } else {
        PredictionSource::Pfm
    };
    mark_holes(&mut map.data, source);
    Ok(map)
}

/// Evaluates the predictions under `pred_dir`, named after the samples (`NAME.pfm` or
/// `NAME.png`; the PFM where both exist), under `benchmark`'s protocol: no ground-truth cap,
/// holes filled as the KITTI devkits do (on KITTI only). A sample without prediction is an error, or with
/// `allow_missing` is listed in [`EvalReport::missing`] and left out.
pub fn evaluate_benchmark_predictions(
    pred_dir: &Path,
    samples: &[StereoSample],
    benchmark: Benchmark,
    allow_missing: bool,
) -> Result<EvalReport, EvalError> {
    let mut total = ErrorCounts::default();
    let mut report = EvalReport {
        benchmark: Some(BenchmarkReport::new(benchmark)),
        ..EvalReport::default()
    };
    for sample in samples {
        let gt_path = sample
            .disparity
            .as_ref()
            .ok_or_else(|| EvalError::NoGroundTruth(sample.name.clone()))?;
        let stem = pred_dir.join(&sample.name);
        let Some(pred_path) = ["pfm", "png"]
            .into_iter()
            .map(|ext| stem.with_extension(ext))
            .find(|p| p.is_file())
        else {
            if allow_missing {
                report.missing.push(sample.name.clone());
                continue;
            }
            return Err(EvalError::MissingPrediction {
                ground_truth: gt_path.clone(),
                expected: stem,
            });
        };
        let gt = read_disparity(gt_path)?;
        let prediction = read_prediction_with_holes(&pred_path)?;
        check_sizes(&prediction, &pred_path.display().to_string(), &gt, gt_path)?;
        let image = benchmark_image(benchmark, sample, &prediction, &gt, gt_path)?;
        let mut filled = prediction;
        if benchmark.fills_holes() {
            fill_holes(&mut filled.data, gt.width, gt.height);
        }
        report.per_image.push(image_result(
            &sample.name,
            &filled,
            &gt,
            f32::INFINITY,
            None,
            &mut total,
        ));
        if let Some(b) = &mut report.benchmark {
            b.images.push(image);
        }
    }
    if report.per_image.is_empty() {
        return Err(EvalError::Empty(format!(
            "{}: none of the {} samples has a prediction",
            pred_dir.display(),
            samples.len()
        )));
    }
    report.pooled = total.metrics();
    report.peak_rss_mb = peak_rss_mb();
    Ok(report)
}

/// Disparity files (`.pfm`, `.png`) under `root`, keyed by relative path without extension.
/// Where both exist, the PFM (full precision) is taken; `-color.png` images are skipped.
fn disparity_files(root: &Path) -> Result<BTreeMap<PathBuf, PathBuf>, EvalError> {
    let mut found = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let entries = std::fs::read_dir(&dir).map_err(|e| ednet_data::DataError::io(&dir, e))?;
        for entry in entries {
            let path = entry
                .map_err(|e| ednet_data::DataError::io(&dir, e))?
                .path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
            let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
            if !matches!(ext, "pfm" | "png") || stem.ends_with("-color") {
                continue;
            }
            let key = path.strip_prefix(root).unwrap_or(&path).with_extension("");
            match found.get(&key) {
                Some(existing) if Path::new(existing).extension().is_some_and(|e| e == "pfm") => {}
                _ => {
                    found.insert(key, path);
                }
            }
        }
    }
    Ok(found)
}

/// Evaluates the predictions under `pred_dir` against the ground truth under `gt_dir`,
/// matching files by relative path without extension (each side PFM or KITTI 16-bit PNG).
/// A ground-truth file without prediction is an error, or with `allow_missing` is listed in
/// [`EvalReport::missing`] and left out of the metrics.
pub fn evaluate_predictions(
    pred_dir: &Path,
    gt_dir: &Path,
    max_disp: f32,
    allow_missing: bool,
) -> Result<EvalReport, EvalError> {
    let ground_truth = disparity_files(gt_dir)?;
    if ground_truth.is_empty() {
        return Err(EvalError::Empty(format!(
            "{}: no .pfm or .png ground truth",
            gt_dir.display()
        )));
    }
    let predictions = disparity_files(pred_dir)?;
    let mut total = ErrorCounts::default();
    let mut report = EvalReport::default();
    for (key, gt_path) in &ground_truth {
        let name = key.to_string_lossy().replace('\\', "/");
        let Some(pred_path) = predictions.get(key) else {
            if allow_missing {
                report.missing.push(name);
                continue;
            }
            return Err(EvalError::MissingPrediction {
                ground_truth: gt_path.clone(),
                expected: pred_dir.join(key),
            });
        };
        let gt = read_disparity(gt_path)?;
        let prediction = read_disparity(pred_path)?;
        check_sizes(&prediction, &pred_path.display().to_string(), &gt, gt_path)?;
        report.per_image.push(image_result(
            &name,
            &prediction,
            &gt,
            max_disp,
            None,
            &mut total,
        ));
    }
    if report.per_image.is_empty() {
        return Err(EvalError::Empty(format!(
            "{}: none of the {} ground-truth files has a prediction",
            pred_dir.display(),
            ground_truth.len()
        )));
    }
    report.pooled = total.metrics();
    report.peak_rss_mb = peak_rss_mb();
    Ok(report)
}
