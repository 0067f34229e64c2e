//! `ednet-eval`: metrics, evaluation and inference on top of `ednet-model` and `ednet-data`.
//!
//! - [`metrics`]: EPE, >1px, >3px, D1-all (and >2/4/5px), pooled and per image.
//! - [`devkit`]: the KITTI 2012 / 2015 devkits' protocols (hole filling, D1-bg/fg, Out-Noc/All).
//! - [`evaluate`]: a network on a split, saved predictions against ground truth.
//! - [`report`]: the result as a table, JSON and CSV.
//! - [`submission`]: KITTI 2012 / 2015 submission layouts.
//! - [`visualize`]: KITTI devkit error colours and error panels.
//! - [`colormap`]: KITTI-style disparity colouring.
//! - [`predictions`]: writing a prediction as PFM, KITTI 16-bit PNG and colour PNG.
//! - [`config`]: the `[dataset]` and `[model]` of a training configuration.
//! - [`predictor`]: the entry point for Rust programs: [`Predictor::load`] a network, then
//!   [`Predictor::predict`] pairs; [`Disparity::depth`] and [`Disparity::point_cloud`].
//! - [`inference`]: a stereo pair of any size through the network (normalise, pad to 64,
//!   predict, crop back).
//! - [`progress`]: the binaries' progress bar.
//! - [`camera`]: a user's own camera: calibration files, depth maps and point clouds.
//! - [`consistency`]: the right view's disparity and the left-right consistency check.
//! - [`rectification`]: the vertical offset between a pair's views.

pub use ednet_data::colormap;
pub mod camera;
pub mod config;
pub mod consistency;
pub mod devkit;
pub mod evaluate;
pub mod inference;
pub mod metrics;
pub mod pairs;
pub mod predictions;
pub mod predictor;
pub mod progress;
pub mod rectification;
pub mod report;
pub mod submission;
pub mod visualize;

pub use predictor::{Disparity, Predictor, PredictorError};
