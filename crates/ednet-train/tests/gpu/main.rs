//! The GPU suite: the network and its training on a GPU backend (wgpu; `EDNET_GPU_BACKEND`
//! picks another) against burn-flex. Runs when built with `--features wgpu-untuned` (the
//! test command's: Burn's fixed kernels, the same on every run) or `wgpu` (autotuned) and a
//! Vulkan device exists (lavapipe in CI); says why it skipped otherwise.
//!
//! One test binary, so one process: CubeCL compiles (and in the `wgpu` build tunes) each
//! kernel and shape once for every test that meets it. The step test ([`gradients`]) meets
//! the training shapes (64 x 128, batch 2) first; the tests of [`training`] and [`variants`]
//! (batches of one 64 x 128 pair, where one suffices: on lavapipe the time goes with the
//! pixels) take their turns after it ([`training::SERIAL`]), while the network's other tests
//! ([`network`]), on small shapes of their own, take theirs beside it.

#[path = "../common/mod.rs"]
mod common;

mod gradients;
mod network;
mod training;
mod variants;

use burn::tensor::Tensor;

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

fn relative_l2(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let diff: f64 = a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum();
    let norm: f64 = b.iter().map(|y| f64::from(*y).powi(2)).sum();
    (diff / norm.max(1e-30)).sqrt()
}
