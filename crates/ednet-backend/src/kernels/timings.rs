//! Opt-in wall-clock timings of the burn-flex kernels (convolutions, batch norm, rectifiers,
//! biases, cost volumes), one record per call, for finding where an inference's time goes
//! (`ednet-bench layers`). Off by default; when off, a kernel call pays one relaxed atomic
//! load. Recording changes no computation.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

static RECORDING: AtomicBool = AtomicBool::new(false);
static RECORDS: Mutex<Vec<KernelTiming>> = Mutex::new(Vec::new());

/// One kernel call: what it computed and how long it took.
#[derive(Debug, Clone, PartialEq)]
pub struct KernelTiming {
    /// The operation, its shape and the kernel that ran, e.g. `conv 64->128 3x3 stride 2 at
    /// 96x320: im2col`.
    pub label: String,
    /// Wall-clock milliseconds of the call.
    pub ms: f64,
}

/// Starts (`true`) or stops recording the kernels' calls, process-wide.
pub fn record_kernel_timings(on: bool) {
    RECORDING.store(on, Ordering::Relaxed);
}

/// The calls recorded since the last `take`, in call order; clears them.
pub fn take_kernel_timings() -> Vec<KernelTiming> {
    std::mem::take(
        &mut *RECORDS
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner()),
    )
}

/// Runs `f`, recording its time under `label()` while recording is on.
#[cfg_attr(not(feature = "flex"), allow(dead_code))]
pub(in crate::kernels) fn timed<R>(label: impl FnOnce() -> String, f: impl FnOnce() -> R) -> R {
    if !RECORDING.load(Ordering::Relaxed) {
        return f();
    }
    let start = Instant::now();
    let result = f();
    let ms = start.elapsed().as_secs_f64() * 1e3;
    let record = KernelTiming { label: label(), ms };
    RECORDS
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
        .push(record);
    result
}
