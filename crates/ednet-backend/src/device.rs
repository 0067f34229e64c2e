//! Run-time backend selection: one model code, any Burn backend compiled in.
//!
//! `flex` (burn-flex, pure Rust, multi-threaded) is the default CPU backend and the only CPU
//! backend that trains EDNet; `ndarray` runs inference only (it lacks a bilinear
//! interpolation backward); `wgpu` (Vulkan / Metal / DX12), `vulkan` (wgpu pinned to Vulkan
//! with SPIR-V shaders) and `cuda` are cargo features.

use std::fmt;
use std::str::FromStr;

use burn::tensor::{Device, Tensor};

/// A Burn backend this project can run on.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    /// burn-flex: the default CPU backend (training and inference).
    #[default]
    Flex,
    /// burn-ndarray: CPU, inference only.
    Ndarray,
    /// burn-wgpu: GPUs through Vulkan, Metal or DX12 (cargo feature `wgpu`).
    Wgpu,
    /// burn-wgpu pinned to Vulkan, with CubeCL's SPIR-V compiler (cargo feature `vulkan`).
    Vulkan,
    /// burn-cuda: NVIDIA GPUs (cargo feature `cuda`).
    Cuda,
}

impl BackendKind {
    /// Every backend, compiled in or not.
    pub const ALL: [BackendKind; 5] = [
        BackendKind::Flex,
        BackendKind::Ndarray,
        BackendKind::Wgpu,
        BackendKind::Vulkan,
        BackendKind::Cuda,
    ];

    /// The name used on command lines and in configs.
    pub fn name(self) -> &'static str {
        match self {
            BackendKind::Flex => "flex",
            BackendKind::Ndarray => "ndarray",
            BackendKind::Wgpu => "wgpu",
            BackendKind::Vulkan => "vulkan",
            BackendKind::Cuda => "cuda",
        }
    }

    /// The cargo feature that compiles this backend in.
    pub fn feature(self) -> &'static str {
        self.name()
    }

    /// Whether this binary was built with the backend.
    pub fn is_compiled(self) -> bool {
        match self {
            BackendKind::Flex => cfg!(feature = "flex"),
            BackendKind::Ndarray => cfg!(feature = "ndarray"),
            BackendKind::Wgpu => cfg!(feature = "wgpu-untuned"),
            BackendKind::Vulkan => cfg!(feature = "vulkan"),
            BackendKind::Cuda => cfg!(feature = "cuda"),
        }
    }

    /// Whether the backend can train EDNet (has every backward op EDNet needs).
    pub fn can_train(self) -> bool {
        !matches!(self, BackendKind::Ndarray)
    }
}

impl fmt::Display for BackendKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for BackendKind {
    type Err = BackendError;
    fn from_str(s: &str) -> Result<Self, BackendError> {
        BackendKind::ALL
            .into_iter()
            .find(|b| b.name() == s)
            .ok_or_else(|| BackendError::Unknown(s.to_string()))
    }
}

/// Why a backend cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    /// Not one of the backend names.
    #[error("unknown backend {0:?}: expected one of flex, ndarray, wgpu, vulkan, cuda")]
    Unknown(String),
    /// Known but not compiled into this binary.
    #[error(
        "backend {0} is not compiled into this binary: rebuild with `--features {feature}` \
         (compiled in: {compiled})",
        feature = .0.feature(),
        compiled = compiled_backends().iter().map(|b| b.name()).collect::<Vec<_>>().join(", ")
    )]
    NotCompiled(BackendKind),
    /// Compiled in, but no usable device (for example no GPU adapter).
    #[error("backend {backend} has no usable device: {reason}")]
    NoDevice {
        /// The backend.
        backend: BackendKind,
        /// What went wrong.
        reason: String,
    },
    /// The backend cannot run training.
    #[error(
        "backend {0} cannot train EDNet (it has no backward for bilinear interpolation); \
         train on flex (CPU) or wgpu/cuda (GPU) and use {0} for inference"
    )]
    CannotTrain(BackendKind),
}

/// The backends compiled into this binary.
pub fn compiled_backends() -> Vec<BackendKind> {
    BackendKind::ALL
        .into_iter()
        .filter(|b| b.is_compiled())
        .collect()
}

#[allow(unreachable_code, unused_variables)]
fn raw_device(kind: BackendKind) -> Result<Device, BackendError> {
    match kind {
        #[cfg(feature = "flex")]
        BackendKind::Flex => return Ok(Device::flex()),
        #[cfg(feature = "ndarray")]
        #[allow(deprecated)]
        BackendKind::Ndarray => return Ok(Device::ndarray()),
        #[cfg(feature = "wgpu-untuned")]
        BackendKind::Wgpu => return Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
        #[cfg(feature = "vulkan")]
        BackendKind::Vulkan => {
            return Ok(Device::vulkan(burn::tensor::DeviceKind::DefaultDevice));
        }
        #[cfg(feature = "cuda")]
        BackendKind::Cuda => return Ok(Device::cuda(0usize)),
        _ => {}
    }
    Err(BackendError::NotCompiled(kind))
}

/// Device `index` of backend `kind` (GPU backends number their devices; CPU backends have
/// one device, returned for every index).
#[allow(unreachable_code, unused_variables)]
fn raw_device_at(kind: BackendKind, index: usize) -> Result<Device, BackendError> {
    match kind {
        #[cfg(feature = "wgpu-untuned")]
        BackendKind::Wgpu if index > 0 => {
            return Ok(Device::wgpu(burn::tensor::DeviceKind::DiscreteGpu(index)));
        }
        #[cfg(feature = "vulkan")]
        BackendKind::Vulkan if index > 0 => {
            return Ok(Device::vulkan(burn::tensor::DeviceKind::DiscreteGpu(index)));
        }
        #[cfg(feature = "cuda")]
        BackendKind::Cuda => return Ok(Device::cuda(index)),
        _ => {}
    }
    raw_device(kind)
}

/// The message of a caught panic, when it has one (Burn's GPU backends report device
/// failures, such as running out of memory or losing the device, as panics).
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> Option<String> {
    payload
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
}

/// One panic-hook swap at a time: two probes swapping the hook concurrently would leave the
/// silent hook installed for good, and every later panic message (a failing test's included)
/// would be lost.
static HOOK_SWAP: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Runs a one-element computation on `device` to find out whether it works. GPU backends
/// without an adapter panic on their device thread; the panic is caught (and silenced) here
/// and turned into an error.
fn probe(kind: BackendKind, device: &Device) -> Result<(), BackendError> {
    let _swap = HOOK_SWAP.lock().unwrap_or_else(|e| e.into_inner());
    let previous_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let device_for_probe = device.clone();
    let outcome = std::panic::catch_unwind(move || {
        let t = Tensor::<1>::ones([2], &device_for_probe) * 2.0;
        t.sum().into_scalar::<f32>()
    });
    std::panic::set_hook(previous_hook);
    match outcome {
        Ok(v) if (v - 4.0).abs() < 1e-6 => Ok(()),
        Ok(v) => Err(BackendError::NoDevice {
            backend: kind,
            reason: format!("self-test computed {v} instead of 4"),
        }),
        Err(payload) => Err(BackendError::NoDevice {
            backend: kind,
            reason: panic_message(payload.as_ref())
                .unwrap_or_else(|| "the backend panicked while starting".into()),
        }),
    }
}

/// The CPU device on which seeded initial weights are drawn, so that a seed means one network
/// whatever the device it runs on (the backends' random generators differ): burn-flex, or
/// `None` in a build without it.
pub fn initialisation_device() -> Option<Device> {
    #[cfg(feature = "flex")]
    return Some(Device::flex());
    #[cfg(not(feature = "flex"))]
    None
}

/// The adapter that wgpu's default choice (high performance) picks for `kind` (`Vulkan`: among
/// the Vulkan adapters only), or `None` when there is none.
#[cfg(feature = "wgpu-untuned")]
fn adapter_info(kind: BackendKind) -> Option<burn::tensor::wgpu::wgpu::AdapterInfo> {
    use burn::tensor::wgpu::wgpu;
    let backends = if kind == BackendKind::Vulkan {
        wgpu::Backends::VULKAN
    } else {
        wgpu::Backends::all()
    };
    let mut descriptor = wgpu::InstanceDescriptor::new_without_display_handle();
    descriptor.backends = backends;
    let instance = wgpu::Instance::new(descriptor);
    let options = wgpu::RequestAdapterOptions {
        power_preference: wgpu::PowerPreference::HighPerformance,
        ..wgpu::RequestAdapterOptions::default()
    };
    let adapter = futures_lite::future::block_on(instance.request_adapter(&options)).ok()?;
    Some(adapter.get_info())
}

/// What a GPU backend runs on, for users to see: the adapter wgpu picks, with its type and
/// graphics API. `None` for the CPU backends.
pub fn describe_gpu(kind: BackendKind) -> Option<String> {
    match kind {
        #[cfg(feature = "wgpu-untuned")]
        BackendKind::Wgpu | BackendKind::Vulkan => {
            let info = adapter_info(kind)?;
            Some(format!(
                "{} ({:?}, {:?}, driver {} {})",
                info.name, info.device_type, info.backend, info.driver, info.driver_info
            ))
        }
        BackendKind::Cuda => Some("CUDA device 0 (see nvidia-smi for its name)".into()),
        _ => None,
    }
}

/// Once per process, before a wgpu backend's first operation: on a software device (an
/// adapter of type CPU, such as Mesa's lavapipe) CubeCL's autotuning is cut to its minimum
/// (see [`crate::autotune`]), and the user is told so on stderr. (A `wgpu-untuned` build
/// does not autotune: nothing to do.)
#[allow(unused_variables)]
fn prepare_gpu(kind: BackendKind) {
    #[cfg(feature = "wgpu")]
    if matches!(kind, BackendKind::Wgpu | BackendKind::Vulkan) {
        static PREPARED: std::sync::Once = std::sync::Once::new();
        PREPARED.call_once(|| {
            use burn::tensor::wgpu::wgpu::DeviceType;
            let software = adapter_info(kind).is_some_and(|i| i.device_type == DeviceType::Cpu);
            if crate::autotune::configure(software) {
                eprintln!(
                    "{kind}: software device: CubeCL's autotuning cut to one timed sample per \
                     candidate kernel (set {}=1 to keep CubeCL's settings)",
                    crate::autotune::FULL_AUTOTUNE_VARIABLE
                );
            }
        });
    }
}

/// Says once per process, on stderr, which GPU a GPU backend runs on.
fn announce(kind: BackendKind) {
    static ANNOUNCED: std::sync::Once = std::sync::Once::new();
    if matches!(kind, BackendKind::Flex | BackendKind::Ndarray) {
        return;
    }
    ANNOUNCED.call_once(|| {
        let what = describe_gpu(kind).unwrap_or_else(|| "an adapter wgpu did not describe".into());
        eprintln!("{kind}: running on {what}");
    });
}

/// A working device of backend `kind` for inference.
pub fn inference_device(kind: BackendKind) -> Result<Device, BackendError> {
    prepare_gpu(kind);
    let device = raw_device(kind)?;
    probe(kind, &device)?;
    announce(kind);
    Ok(device)
}

/// A working, autodiff-enabled device of backend `kind` for training.
pub fn training_device(kind: BackendKind) -> Result<Device, BackendError> {
    if !kind.can_train() {
        return Err(BackendError::CannotTrain(kind));
    }
    Ok(inference_device(kind)?.autodiff())
}

/// `count` working autodiff devices for data-parallel training: devices `0..count` of a
/// GPU backend (wgpu: the discrete GPUs when `count > 1`), or `count` handles of the one CPU
/// device on a CPU backend (the parts of a batch then run one after another: useful to test
/// the data-parallel path, not for speed).
pub fn training_devices(kind: BackendKind, count: usize) -> Result<Vec<Device>, BackendError> {
    if !kind.can_train() {
        return Err(BackendError::CannotTrain(kind));
    }
    prepare_gpu(kind);
    (0..count.max(1))
        .map(|i| {
            let device = if count > 1 {
                raw_device_at(kind, i)?
            } else {
                raw_device(kind)?
            };
            probe(kind, &device)?;
            announce(kind);
            Ok(device.autodiff())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Probes swap the panic hook; concurrent probes (parallel tests, data-parallel devices)
    /// once left the silent hook installed, so a failing test's panic message was lost.
    #[cfg(feature = "flex")]
    #[test]
    fn concurrent_probes_leave_the_panic_hook_as_they_found_it() {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static REPORTED: AtomicUsize = AtomicUsize::new(0);
        let swap = HOOK_SWAP.lock().unwrap();
        let original = std::panic::take_hook();
        std::panic::set_hook(Box::new(|_| {
            REPORTED.fetch_add(1, Ordering::SeqCst);
        }));
        drop(swap);
        std::thread::scope(|scope| {
            for _ in 0..8 {
                scope.spawn(|| {
                    for _ in 0..50 {
                        probe(BackendKind::Flex, &Device::flex()).unwrap();
                    }
                });
            }
        });
        let _swap = HOOK_SWAP.lock().unwrap();
        let _ = std::panic::catch_unwind(|| panic!("a panic after the probes"));
        let reported = REPORTED.load(Ordering::SeqCst);
        let _ = std::panic::take_hook();
        std::panic::set_hook(original);
        assert!(reported >= 1, "the panic hook was left silent");
    }

    #[test]
    fn names_parse_and_unknown_names_are_refused() {
        for b in BackendKind::ALL {
            assert_eq!(b.name().parse::<BackendKind>().unwrap(), b);
        }
        let err = "tpu".parse::<BackendKind>().unwrap_err().to_string();
        assert!(err.contains("tpu") && err.contains("flex"), "{err}");
    }

    #[test]
    fn the_default_cpu_backend_works_and_trains() {
        assert!(BackendKind::Flex.is_compiled());
        let device = training_device(BackendKind::Flex).unwrap();
        let x = Tensor::<1>::from_floats([1.0, 2.0, 3.0], &device).require_grad();
        let grads = (x.clone() * x.clone()).sum().backward();
        let g = x
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert_eq!(g, vec![2.0, 4.0, 6.0]);
    }

    #[test]
    fn ndarray_is_for_inference_only() {
        assert!(inference_device(BackendKind::Ndarray).is_ok());
        let err = training_device(BackendKind::Ndarray)
            .unwrap_err()
            .to_string();
        assert!(err.contains("cannot train"), "{err}");
    }

    #[test]
    fn a_backend_missing_from_the_build_is_a_clear_error() {
        for b in BackendKind::ALL.into_iter().filter(|b| !b.is_compiled()) {
            let err = inference_device(b).unwrap_err().to_string();
            assert!(
                err.contains("not compiled") && err.contains(&format!("--features {}", b.name())),
                "{err}"
            );
        }
    }
}
