//! `ednet-backend`: what runs below the EDNet network, knowing nothing of it.
//!
//! - [`device`]: run-time choice of a Burn backend and its devices (CPU or GPU), with clear
//!   errors for backends that are not compiled in, have no device, or cannot train.
//! - [`cpu`]: the CPU runtime: worker threads, flushing of subnormal floats, allocator
//!   settings.
//! - [`kernels`]: burn-flex kernels for convolutions (forward and both gradients), batch
//!   normalisation, rectifiers, bias and Adam. Each entry point takes Burn tensors and falls
//!   back to Burn's own operation on every other backend.
//! - [`ops`]: operations rewritten so that they run forward and backward on every backend
//!   (workarounds for the GPU backends' gaps).
//! - [`resources`]: peak memory of the process.
//! - [`random`]: one thread at a time on the CPU backends' shared random generator.
//! - `autotune` (GPU builds): how hard CubeCL autotunes (less on software devices).
//! - [`cli`]: the command-line arguments every binary shares (backend, threads).
//! - [`testing`]: the GPU device for test suites, or a clear skip.

#[cfg(feature = "wgpu-untuned")]
pub mod autotune;
pub mod cli;
pub mod cpu;
pub mod device;
pub mod kernels;
pub mod ops;
pub mod random;
pub mod resources;
#[cfg(any(test, feature = "testing"))]
pub mod testing;

pub use device::{BackendError, BackendKind};
