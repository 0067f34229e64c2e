//! `ednet-model`: the EDNet stereo network (Efficient Disparity estimation with cost
//! volume combination and attention-based spatial residual) as Burn modules that run on
//! every Burn backend, with every ablation variant of the paper as a config switch.
//!
//! - [`config`]: [`EdNetConfig`] and the [`Variant`]s of Table I.
//! - [`blocks`]: ResBlock, conv helpers, cost volumes, warp, attention, hourglass, residual
//!   module, PyTorch-semantics batch norm.
//! - [`model`]: [`EdNet`] itself.
//! - [`backend`]: run-time backend selection.
//! - [`cpu`]: CPU worker threads and flushing of subnormal floats.

pub mod backend;
pub mod blocks;
pub mod config;
pub mod cpu;
pub mod inference;
pub mod kernels;
pub mod model;
pub mod summary;
pub mod weights;

pub use config::{EdNetConfig, Variant};
pub use model::{EdNet, MultiScale};
