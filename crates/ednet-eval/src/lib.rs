//! `ednet-eval`: metrics, evaluation and inference on top of `ednet-model` and `ednet-data`.
//!
//! - [`metrics`]: EPE, >1px, >3px, D1-all (and >2/4/5px), pooled and per image.
//! - [`colormap`]: KITTI-style disparity colouring.
//! - [`predictions`]: writing a prediction as PFM, KITTI 16-bit PNG and colour PNG.

pub mod colormap;
pub mod metrics;
pub mod predictions;
