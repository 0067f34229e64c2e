//! `ednet-data`: everything between stereo dataset files on disk and batches of tensors.
//!
//! - [`pfm`] and [`disparity`]: PFM and KITTI 16-bit PNG disparity maps, exactly as the
//!   datasets and the KITTI devkit define them; [`image_io`]: RGB views.
//! - [`dataset`]: Scene Flow, KITTI 2012 / 2015 (and their validation split and mixed set)
//!   and file lists, indexed from their published layouts.
//! - [`transforms`]: validity masks, random crops, ImageNet normalisation, padding to a
//!   multiple of 64 and back.
//! - [`augment`]: training-time augmentation (AANet's colour jitter with Pillow's 8-bit
//!   arithmetic and vertical flip; scale, eraser, vertical jitter, horizontal flip).
//! - [`loader`]: a deterministic, multi-threaded batch loader.
//! - [`synth`] and [`synth_tree`]: synthetic stereo scenes with exact ground truth, written
//!   as Scene Flow or KITTI trees.
//! - [`fs`]: whole-file reads and atomic writes.
//! - [`check`]: dataset verification and disparity statistics (`ednet-data check|stats`).

pub mod augment;
pub mod check;
pub mod colormap;
pub mod dataset;
pub mod disparity;
pub mod error;
pub mod fs;
pub mod image_io;
pub mod loader;
pub mod pfm;
pub mod sample;
pub mod seed;
pub mod synth;
pub mod synth_tree;
pub mod transforms;

pub use error::{DataError, Result};
pub use sample::{EvaluationFiles, GroundTruthDensity, StereoSample};
