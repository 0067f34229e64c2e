//! For test suites of the GPU path: the GPU device to test on, or a clear skip.

use std::io::Write;

use burn::tensor::Device;

use crate::device::{BackendKind, inference_device, training_device};

/// How to get a GPU device on a machine without a GPU.
pub const HOW_TO_GET_A_GPU_DEVICE: &str = "To run it without a GPU, install Mesa's software \
    Vulkan device (Debian / Ubuntu: apt-get install mesa-vulkan-drivers libvulkan1) and build \
    with --features wgpu-untuned (the test command's) or wgpu.";

/// The GPU backend the GPU suites test: `EDNET_GPU_BACKEND` (`wgpu`, `vulkan` or `cuda`),
/// `wgpu` by default.
pub fn gpu_backend_under_test() -> BackendKind {
    std::env::var("EDNET_GPU_BACKEND")
        .ok()
        .and_then(|name| name.parse().ok())
        .unwrap_or(BackendKind::Wgpu)
}

/// Whether a GPU suite that finds no device must fail rather than skip:
/// `EDNET_REQUIRE_GPU` (`1`, `true`, `yes` or `on` require it; `0`, `false`, `no`, `off`
/// or empty do not), and without it whether `CI` is set (to anything but empty, `0` or
/// `false`), so that a CI run never passes with its GPU suite skipped.
///
/// # Panics
/// On any other value of `EDNET_REQUIRE_GPU`, naming it.
pub fn gpu_required() -> bool {
    let var = |name| std::env::var(name).ok();
    required_by(var("EDNET_REQUIRE_GPU").as_deref(), var("CI").as_deref())
}

fn required_by(require_gpu: Option<&str>, ci: Option<&str>) -> bool {
    let flag = |value: &str| match value.trim().to_ascii_lowercase().as_str() {
        "1" | "true" | "yes" | "on" => Some(true),
        "" | "0" | "false" | "no" | "off" => Some(false),
        _ => None,
    };
    match require_gpu {
        Some(value) => flag(value).unwrap_or_else(|| {
            panic!("EDNET_REQUIRE_GPU={value:?}: expected 1 or 0 (true / false, yes / no)")
        }),
        None => ci.is_some_and(|ci| flag(ci) != Some(false)),
    }
}

/// The device of the GPU backend under test ([`gpu_backend_under_test`]; autodiff when
/// `training`), or `None` after saying on stderr, past the test harness's capture, that the
/// GPU suite is skipped and why. When [`gpu_required`] (CI) a missing device is a panic
/// instead.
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
            if gpu_required() {
                panic!(
                    "a GPU is required here (EDNET_REQUIRE_GPU, or CI without \
                     EDNET_REQUIRE_GPU=0) but {kind} has no device: {e}. \
                     {HOW_TO_GET_A_GPU_DEVICE}"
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

#[cfg(test)]
mod tests {
    use super::required_by;

    #[test]
    fn the_require_switch_reads_its_value_and_ci_decides_without_it() {
        assert!(required_by(Some("1"), None));
        assert!(required_by(Some("true"), None));
        assert!(!required_by(Some("0"), None));
        assert!(
            !required_by(Some("0"), Some("true")),
            "an explicit 0 wins over CI"
        );
        assert!(!required_by(Some(""), Some("1")));
        assert!(required_by(None, Some("true")));
        assert!(required_by(None, Some("1")));
        assert!(!required_by(None, Some("false")));
        assert!(!required_by(None, None));
    }

    #[test]
    #[should_panic(expected = "EDNET_REQUIRE_GPU=\"maybe\"")]
    fn an_unknown_require_value_is_refused() {
        required_by(Some("maybe"), None);
    }
}
