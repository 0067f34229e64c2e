//! `ednet-eval`: metrics, evaluation and inference on top of `ednet-model` and `ednet-data`.
//!
//! - [`colormap`]: KITTI-style disparity colouring.
//! - [`predictions`]: writing a prediction as PFM, KITTI 16-bit PNG and colour PNG.

pub mod colormap;
pub mod predictions;
