//! For test suites of the GPU path: the GPU device to test on, or a clear skip.

use std::io::Write;

use burn::tensor::Device;

use crate::device::{BackendKind, inference_device, training_device};

/// How to get a GPU device on a machine without a GPU.
pub const HOW_TO_GET_A_GPU_DEVICE: &str = "To run it without a GPU, install Mesa's software \
    Vulkan device (Debian / Ubuntu: apt-get install mesa-vulkan-drivers libvulkan1) and build \
    with --features wgpu.";

/// The GPU backend the GPU suites test: `EDNET_GPU_BACKEND` (`wgpu`, `vulkan` or `cuda`),
/// `wgpu` by default.
pub fn gpu_backend_under_test() -> BackendKind {
    std::env::var("EDNET_GPU_BACKEND")
        .ok()
        .and_then(|name| name.parse().ok())
        .unwrap_or(BackendKind::Wgpu)
}

/// The device of the GPU backend under test ([`gpu_backend_under_test`]; autodiff when
/// `training`), or `None` after saying on stderr, past the test harness's capture, that the
/// GPU suite is skipped and why. With `EDNET_REQUIRE_GPU` set (as CI sets it) a missing
/// device is a panic instead.
pub fn gpu_or_skip(training: bool) -> Option<Device> {
    let kind = gpu_backend_under_test();
    let device = if training {
        training_device(kind)
    } else {
        inference_device(kind)
    };
    match device {
        Ok(device) => Some(device),
        Err(e) => {
            if std::env::var_os("EDNET_REQUIRE_GPU").is_some() {
                panic!(
                    "EDNET_REQUIRE_GPU is set but {kind} has no device: {e}. {HOW_TO_GET_A_GPU_DEVICE}"
                );
            }
            let _ = writeln!(
                std::io::stderr(),
                "GPU suite skipped: {e}. {HOW_TO_GET_A_GPU_DEVICE}"
            );
            None
        }
    }
}
