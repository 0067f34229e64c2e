//! What `ednet-infer` writes for a user's camera beyond the disparity: the right view's
//! disparity and the confidence of the left-right check, depth maps and a point cloud.

use std::path::{Path, PathBuf};

use ednet_data::disparity::{DisparityMap, write_disparity};
use ednet_data::image_io::{RgbImage, write_gray8_png};

use super::calibration::Calibration;
use super::depth::{PointSelection, depth_map, point_cloud, write_depth, write_ply};
use crate::consistency::{confidence_values, consistency_mask, fill_inconsistent};

/// The outputs asked for beyond the disparity itself.
#[derive(Debug, Clone, Default)]
pub struct CameraOutputs {
    /// The camera, needed for depth and points.
    pub calibration: Option<Calibration>,
    /// Write `PREFIX-depth.pfm` and `PREFIX-depth.png`.
    pub depth: bool,
    /// Write `PREFIX.ply`.
    pub ply: bool,
    /// Which pixels become points.
    pub selection: PointSelection,
    /// The left-right check's threshold in pixels (`None`: no check).
    pub lr_threshold: Option<f32>,
    /// Fill inconsistent pixels (`PREFIX-filled.pfm`, which depth and points then use).
    pub lr_fill: bool,
}

/// What was written for one pair beyond the disparity.
#[derive(Debug, Clone, Default)]
pub struct CameraReport {
    /// Files written, in order.
    pub files: Vec<PathBuf>,
    /// Points in `PREFIX.ply`, when written.
    pub points: Option<usize>,
    /// The fraction of left pixels the left-right check found consistent, when run.
    pub consistent_fraction: Option<f64>,
}

/// `prefix` followed by `suffix`, as a path.
pub fn with_suffix(prefix: &Path, suffix: &str) -> PathBuf {
    let mut name = prefix.as_os_str().to_os_string();
    name.push(suffix);
    PathBuf::from(name)
}

/// Writes `outputs`' files for the pair whose left view is `left` and left disparity
/// `disparity`; `right_disparity` is the right view's, needed when `outputs.lr_threshold` is
/// set. Without filling, inconsistent pixels are invalid in the depth maps and left out of
/// the cloud.
pub fn write_camera_outputs(
    prefix: &Path,
    left: &RgbImage,
    disparity: &DisparityMap,
    right_disparity: Option<&DisparityMap>,
    outputs: &CameraOutputs,
) -> ednet_data::Result<CameraReport> {
    let mut report = CameraReport::default();
    let mut mask = None;
    let mut used = disparity;
    let filled;
    if let (Some(threshold), Some(right)) = (outputs.lr_threshold, right_disparity) {
        let right_path = with_suffix(prefix, "-right.pfm");
        write_disparity(&right_path, right)?;
        report.files.push(right_path);
        let consistent = consistency_mask(disparity, right, threshold);
        let confidence = with_suffix(prefix, "-confidence.png");
        write_gray8_png(
            &confidence,
            disparity.width,
            disparity.height,
            &confidence_values(&consistent),
        )?;
        report.files.push(confidence);
        let count = consistent.iter().filter(|&&c| c).count();
        report.consistent_fraction = Some(count as f64 / consistent.len().max(1) as f64);
        if outputs.lr_fill {
            filled = fill_inconsistent(disparity, &consistent);
            let path = with_suffix(prefix, "-filled.pfm");
            write_disparity(&path, &filled)?;
            report.files.push(path);
            used = &filled;
        } else {
            mask = Some(consistent);
        }
    }
    let Some(calibration) = &outputs.calibration else {
        return Ok(report);
    };
    let depth = depth_map(used, calibration, mask.as_deref());
    if outputs.depth {
        let (pfm, png) = (
            with_suffix(prefix, "-depth.pfm"),
            with_suffix(prefix, "-depth.png"),
        );
        write_depth(&pfm, &png, &depth, calibration)?;
        report.files.extend([pfm, png]);
    }
    if outputs.ply {
        let points = point_cloud(&depth, left, calibration, outputs.selection);
        let path = with_suffix(prefix, ".ply");
        write_ply(&path, &points)?;
        report.points = Some(points.len());
        report.files.push(path);
    }
    Ok(report)
}
