//! `ednet-backend`: what runs below the EDNet network, knowing nothing of it.
//!
//! - [`device`]: run-time choice of a Burn backend and its devices (CPU or GPU), with clear
//!   errors for backends that are not compiled in, have no device, or cannot train.
//! - [`cpu`]: the CPU runtime: worker threads, flushing of subnormal floats, allocator
//!   settings.
//! - [`kernels`]: burn-flex kernels for convolutions (forward and both gradients), batch
//!   normalisation, rectifiers, bias and Adam. Each entry point takes Burn tensors and falls
//!   back to Burn's own operation on every other backend.
//! - [`resources`]: peak memory of the process.
//! - [`cli`]: the command-line arguments every binary shares (backend, threads).

pub mod cli;
pub mod cpu;
pub mod device;
pub mod kernels;
pub mod resources;

pub use device::{BackendError, BackendKind};
