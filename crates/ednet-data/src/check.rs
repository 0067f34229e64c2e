//! Dataset verification (`ednet-data check`) and disparity statistics (`ednet-data stats`).

use std::path::{Path, PathBuf};
use std::sync::{Mutex, PoisonError};

use serde::Serialize;

use crate::disparity::{DisparityFormat, decode_kitti_disparity};
use crate::error::{DataError, Result};
use crate::fs::read_file;
use crate::loader::read_sample;
use crate::pfm::decode_pfm;
use crate::sample::StereoSample;

/// Running min / max / mean over valid values.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ValueStats {
    /// Number of valid values.
    pub valid: u64,
    /// Smallest valid value (`None` when there is none).
    pub min: Option<f64>,
    /// Largest valid value.
    pub max: Option<f64>,
    /// Mean of the valid values.
    pub mean: Option<f64>,
    #[serde(skip)]
    sum: f64,
}

impl ValueStats {
    /// Adds one valid value.
    pub fn push(&mut self, v: f64) {
        self.valid += 1;
        self.sum += v;
        self.min = Some(self.min.map_or(v, |m| m.min(v)));
        self.max = Some(self.max.map_or(v, |m| m.max(v)));
        self.mean = Some(self.sum / self.valid as f64);
    }
}

/// What `ednet-data stats FILE` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FileStats {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Channels (1 for disparity maps, 3 for a `PF` file).
    pub channels: usize,
    /// Count of valid values (PFM: finite; KITTI PNG: non-zero).
    pub valid: u64,
    /// Smallest valid value.
    pub min: Option<f64>,
    /// Largest valid value.
    pub max: Option<f64>,
    /// Mean of the valid values.
    pub mean: Option<f64>,
}

/// Statistics of a PFM or KITTI PNG disparity file. Invalid values, as the format defines
/// them, are not counted: non-finite samples in PFM, 0 in KITTI PNG.
pub fn file_stats(path: &Path) -> Result<FileStats> {
    let bytes = read_file(path)?;
    let format = DisparityFormat::from_path(path)?;
    let (width, height, channels, values) = match format {
        DisparityFormat::Pfm => {
            let img = decode_pfm(&bytes).map_err(|r| DataError::format(path, r))?;
            (img.width, img.height, img.channels, img.data)
        }
        DisparityFormat::KittiPng => {
            let map = decode_kitti_disparity(&bytes).map_err(|r| DataError::format(path, r))?;
            (map.width, map.height, 1, map.data)
        }
    };
    let mut stats = ValueStats::default();
    for v in values {
        let valid = match format {
            DisparityFormat::Pfm => v.is_finite(),
            DisparityFormat::KittiPng => v != 0.0,
        };
        if valid {
            stats.push(f64::from(v));
        }
    }
    Ok(FileStats {
        width,
        height,
        channels,
        valid: stats.valid,
        min: stats.min,
        max: stats.max,
        mean: stats.mean,
    })
}

/// The findings of checking one split.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SplitReport {
    /// Samples indexed.
    pub samples: usize,
    /// Samples whose files all exist and decode with matching sizes.
    pub readable: usize,
    /// Samples with ground truth.
    pub with_ground_truth: usize,
    /// Files that do not exist.
    pub missing: Vec<PathBuf>,
    /// Files that exist but cannot be decoded, with the reason.
    pub corrupt: Vec<String>,
    /// Left/right/disparity size disagreements.
    pub size_mismatches: Vec<String>,
    /// Statistics over valid ground-truth pixels (finite and `0 < d`).
    pub disparity: ValueStats,
    /// Ground-truth pixels counted (valid or not).
    pub disparity_pixels: u64,
    /// Valid ground-truth pixels at or above `max_disp` (excluded by the metrics).
    pub above_max_disp: u64,
}

impl SplitReport {
    /// Whether anything is wrong.
    pub fn has_problems(&self) -> bool {
        !self.missing.is_empty() || !self.corrupt.is_empty() || !self.size_mismatches.is_empty()
    }
}

/// Opens every file of every sample (on `threads` threads) and reports what is missing,
/// corrupt or inconsistent, with statistics of the ground truth.
pub fn check_samples(samples: &[StereoSample], max_disp: f32, threads: usize) -> SplitReport {
    let report = Mutex::new(SplitReport {
        samples: samples.len(),
        ..SplitReport::default()
    });
    let next = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(sample) = samples.get(i) else { break };
                    check_one(sample, max_disp, &report);
                }
            });
        }
    });
    // A lock is poisoned only by a panic while it is held, which the scope has already passed
    // on; each update under it is one push or count, so what is there is whole.
    let mut report = report.into_inner().unwrap_or_else(PoisonError::into_inner);
    report.missing.sort();
    report.corrupt.sort();
    report.size_mismatches.sort();
    report
}

/// The report, whole even after another thread's panic (see [`check_samples`]).
fn lock(report: &Mutex<SplitReport>) -> std::sync::MutexGuard<'_, SplitReport> {
    report.lock().unwrap_or_else(PoisonError::into_inner)
}

fn check_one(sample: &StereoSample, max_disp: f32, report: &Mutex<SplitReport>) {
    let missing: Vec<PathBuf> = sample.files().filter(|p| !p.is_file()).cloned().collect();
    if !missing.is_empty() {
        lock(report).missing.extend(missing);
        return;
    }
    let outcome = read_sample(sample);
    let mut r = lock(report);
    match outcome {
        Ok((_, _, disparity)) => {
            r.readable += 1;
            if let Some(d) = disparity {
                r.with_ground_truth += 1;
                r.disparity_pixels += d.data.len() as u64;
                for &v in &d.data {
                    if v.is_finite() && v > 0.0 {
                        r.disparity.push(f64::from(v));
                        if v >= max_disp {
                            r.above_max_disp += 1;
                        }
                    }
                }
            }
        }
        Err(e @ DataError::SizeMismatch { .. }) => r.size_mismatches.push(e.to_string()),
        Err(e) => r.corrupt.push(e.to_string()),
    }
}
