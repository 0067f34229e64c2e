//! How hard CubeCL autotunes on the GPU backends. Autotuning compiles and times every
//! candidate kernel of each new operation shape (13 for a forward convolution). On a software
//! Vulkan device (Mesa's lavapipe, an adapter of type CPU) each candidate takes up to seconds
//! and its timing says nothing about a GPU, while tuning with CubeCL's defaults dominates a
//! test run's time (docs/gpu.md). So on a software device tuning is cut to its minimum; on a real GPU nothing changes.

use cubecl_runtime::config::autotune::AutotuneLevel;
use cubecl_runtime::config::{CubeClRuntimeConfig, RuntimeConfig};

/// Set to keep CubeCL's own autotune settings on a software device too.
pub const FULL_AUTOTUNE_VARIABLE: &str = "EDNET_FULL_AUTOTUNE";

/// `config` with the least tuning CubeCL offers: the minimal level and one timed sample per
/// candidate kernel (CubeCL's defaults: the balanced level, 3 to 10 samples).
pub fn light_autotune(mut config: CubeClRuntimeConfig) -> CubeClRuntimeConfig {
    config.autotune.level = AutotuneLevel::Minimal;
    config.autotune.bench.min_samples = 1;
    config.autotune.bench.max_samples = 1;
    config.autotune.bench.short_circuit_samples = 1;
    config
}

/// Whether the process's CubeCL configuration is [`light_autotune`]'s (reads, and so fixes,
/// the configuration).
pub fn is_light() -> bool {
    let bench = &CubeClRuntimeConfig::get().autotune.bench;
    bench.max_samples == 1 && bench.min_samples == 1
}

/// Before the first GPU operation: on a software device (`software`), installs
/// [`light_autotune`] on top of what CubeCL would load itself (its `cubecl.toml` and
/// `CUBECL_*` variables), unless [`FULL_AUTOTUNE_VARIABLE`] is set. Does nothing once CubeCL's
/// configuration has been read. Returns whether the light settings were installed.
pub fn configure(software: bool) -> bool {
    if !software || std::env::var_os(FULL_AUTOTUNE_VARIABLE).is_some() {
        return false;
    }
    let own = CubeClRuntimeConfig::from_current_dir().override_from_env();
    CubeClRuntimeConfig::try_set(light_autotune(own))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn light_tuning_times_each_candidate_once_at_the_minimal_level() {
        let default = CubeClRuntimeConfig::default();
        assert!(default.autotune.bench.max_samples > 1);
        let light = light_autotune(default);
        assert!(matches!(light.autotune.level, AutotuneLevel::Minimal));
        assert_eq!(light.autotune.bench.samples(), (1, 1));
        assert_eq!(light.autotune.bench.short_circuit_samples(), 1);
    }

    #[test]
    fn a_real_gpu_keeps_cubecl_s_settings() {
        assert!(!configure(false));
    }
}
