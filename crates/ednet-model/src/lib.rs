//! `ednet-model`: the EDNet stereo network (Efficient Disparity estimation with cost
//! volume combination and attention-based spatial residual) as Burn modules that run on
//! every Burn backend, with every ablation variant of the paper as a config switch.
//!
//! - [`config`]: [`EdNetConfig`] and the [`Variant`]s of Table I.
//! - [`blocks`]: the layers (convolutions whose `forward` takes the fast CPU path where it
//!   exists), ResBlock, cost volumes, warp, attention, hourglass, residual module,
//!   PyTorch-semantics batch norm.
//! - [`model`]: [`EdNet`] itself, its forward as five named stages.
//! - [`param_ids`]: parameter ids derived from module paths.
//! - [`weights`]: the PyTorch key map, import and export.
//! - [`summary`]: parameter counts.
//!
//! Backends, devices, the CPU runtime and the kernels live in `ednet-backend`.

pub mod blocks;
pub mod config;
pub mod model;
pub mod param_ids;
pub mod summary;
pub mod weights;

pub use config::{DEFAULT_MAX_DISP, EdNetConfig, Variant};
pub use model::{EdNet, MultiScale};
