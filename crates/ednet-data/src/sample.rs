//! A stereo sample: where its two views and its ground truth live.

use std::path::PathBuf;

/// Whether a ground-truth map covers every pixel or only some.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum GroundTruthDensity {
    /// Every pixel has a value (Scene Flow PFM).
    Dense,
    /// Invalid pixels are marked 0 (KITTI 16-bit PNG).
    Sparse,
}

/// One stereo pair and, when known, its left disparity ground truth.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StereoSample {
    /// A stable, unique name (used for per-image metrics and prediction file names), e.g.
    /// `FlyingThings3D/TRAIN/A/0000/0006` or `000012_10`.
    pub name: String,
    /// Left view (PNG or JPEG).
    pub left: PathBuf,
    /// Right view (PNG or JPEG).
    pub right: PathBuf,
    /// Left disparity (PFM or KITTI PNG); `None` for test sets without ground truth.
    pub disparity: Option<PathBuf>,
    /// Right disparity (Scene Flow's `disparity/.../right/*.pfm`), where the dataset has
    /// it; read only by the horizontal-flip augmentation.
    pub right_disparity: Option<PathBuf>,
    /// Dense or sparse ground truth (meaningless without `disparity`).
    pub density: GroundTruthDensity,
    /// Benchmark extras for the official evaluation protocols, where the dataset has them.
    pub evaluation: EvaluationFiles,
}

/// The files a benchmark's evaluation reads besides the disparity ground truth (KITTI's
/// non-occluded map and object map, Middlebury's and ETH3D's non-occlusion mask); each
/// `None` where the dataset has none or the file is absent.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct EvaluationFiles {
    /// Ground truth of the non-occluded pixels only (KITTI `disp_noc*`).
    pub noc_disparity: Option<PathBuf>,
    /// 8-bit map whose pixels > 0 are foreground objects (KITTI 2015 `obj_map`).
    pub object_map: Option<PathBuf>,
    /// 8-bit map that is 255 on non-occluded pixels (Middlebury / ETH3D `mask0nocc.png`).
    pub noc_mask: Option<PathBuf>,
}

impl StereoSample {
    /// Every file this sample refers to.
    pub fn files(&self) -> impl Iterator<Item = &PathBuf> {
        [&self.left, &self.right]
            .into_iter()
            .chain(self.disparity.as_ref())
            .chain(self.right_disparity.as_ref())
    }
}
