//! Dataset indexing: from a dataset root in its published layout to a sorted list of
//! [`StereoSample`]s.
//!
//! Indexers only look at folder listings; they do not open images. Use
//! [`missing_files`] (or `ednet-data check`) to find samples whose files are absent.

mod file_list;
mod kitti;
mod middlebury;
mod sceneflow;
mod spec;
mod walk;

pub use file_list::index_file_list;
pub use kitti::{KittiGroundTruth, KittiSplit, KittiYear, index_kitti, is_kitti_validation_id};
pub use middlebury::{MiddleburyResolution, index_eth3d, index_middlebury, middlebury_resolution};
pub use sceneflow::{Pass, SceneFlowSplit, SceneFlowSubset, index_sceneflow, read_exclusion_list};
pub use spec::{DatasetSpec, Split};

use std::path::PathBuf;

use crate::sample::StereoSample;

/// The files of `samples` that do not exist, in sample order.
pub fn missing_files(samples: &[StereoSample]) -> Vec<PathBuf> {
    samples
        .iter()
        .flat_map(StereoSample::files)
        .filter(|p| !p.is_file())
        .cloned()
        .collect()
}
