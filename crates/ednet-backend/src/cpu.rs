//! CPU execution settings: the worker threads of the CPU backends, subnormal floats, and the
//! allocator ([`allocator`]).
//!
//! An untrained or partly trained network produces subnormal floats (|x| < 1.2e-38) in
//! some layers; on x86-64 every arithmetic operation on one takes a slow microcode path, which
//! made inference with some random initialisations several times slower. Like PyTorch's
//! `torch.set_flush_denormal(True)`, [`flush_denormals`] turns them into zeros (FTZ and DAZ
//! flags), which changes results by less than 1.2e-38 per value.

pub mod allocator;

pub use allocator::{keep_freed_memory, restart_without_thread_cache};

/// Makes the calling thread flush subnormal floats to zero (x86-64: the MXCSR FTZ and DAZ
/// bits; a no-op on other architectures).
pub fn flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    {
        const FLUSH_TO_ZERO: u32 = 1 << 15;
        const DENORMALS_ARE_ZERO: u32 = 1 << 6;
        let mut csr: u32 = 0;
        // SAFETY: SSE is part of x86-64. `stmxcsr` stores the register into `csr` and `ldmxcsr`
        // loads it back with FTZ and DAZ set, which changes only how this thread's arithmetic
        // treats subnormal floats (inline assembly, as the docs of the deprecated
        // `_mm_setcsr` advise).
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack, preserves_flags));
            csr |= FLUSH_TO_ZERO | DENORMALS_ARE_ZERO;
            std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, preserves_flags));
        }
    }
}

/// Why the CPU runtime could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum CpuSetupError {
    /// `EDNET_SIMD` names no level, or one this CPU lacks.
    #[error(transparent)]
    Simd(#[from] crate::kernels::simd::SimdError),
    /// The global thread pool could not be started (it may have been started already).
    #[error("starting the CPU thread pool: {0}")]
    ThreadPool(#[from] rayon::ThreadPoolBuildError),
}

/// Starts the global thread pool of the CPU backends with `threads` workers (0 = one per
/// core), each flushing subnormal floats to zero, and sets the calling thread likewise.
/// Also applies [`keep_freed_memory`] and checks `EDNET_SIMD`
/// ([`crate::kernels::simd`]). Call it once, before any tensor work.
pub fn configure_cpu_threads(threads: usize) -> Result<(), CpuSetupError> {
    crate::kernels::simd::SimdLevel::from_env()?;
    flush_denormals();
    keep_freed_memory();
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .start_handler(|_| flush_denormals())
        .build_global()?;
    Ok(())
}

/// Runs `f` on a worker thread of the global thread pool while the caller waits. The parallel
/// operations inside `f` then share their work with the other workers directly; called from
/// a thread outside the pool, each of them instead wakes the pool and puts the caller to sleep
/// until it is done (thousands of such round trips per training step).
/// Inside [`crate::kernels::with_burn_ops`], `f` runs inside it too.
pub fn on_worker<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    #[cfg(any(test, feature = "testing"))]
    {
        let burn_ops = crate::kernels::burn_ops_only();
        rayon::scope(|_| {
            if burn_ops {
                crate::kernels::with_burn_ops(f)
            } else {
                f()
            }
        })
    }
    #[cfg(not(any(test, feature = "testing")))]
    {
        rayon::scope(|_| f())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn subnormals_become_zero_on_the_calling_thread() {
        let result = std::thread::spawn(|| {
            let tiny = std::hint::black_box(1.0e-39f32);
            let before = std::hint::black_box(tiny * 1.0);
            flush_denormals();
            let after = std::hint::black_box(tiny) * std::hint::black_box(1.0f32);
            (before, after)
        })
        .join()
        .unwrap();
        assert_eq!(result.0, 1.0e-39);
        assert_eq!(result.1, 0.0);
    }

    #[test]
    fn on_worker_runs_on_the_pool_and_keeps_the_burn_ops_setting() {
        assert_eq!(rayon::current_thread_index(), None);
        assert!(on_worker(|| rayon::current_thread_index().is_some()));
        assert!(!on_worker(crate::kernels::burn_ops_only));
        assert!(crate::kernels::with_burn_ops(|| on_worker(
            crate::kernels::burn_ops_only
        )));
        // Nested calls run where they are.
        assert_eq!(on_worker(|| on_worker(|| 7)), 7);
    }
}
