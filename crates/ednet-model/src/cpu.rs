//! CPU execution settings: the worker threads of the CPU backends, and subnormal floats.
//!
//! An untrained or partly trained network produces subnormal floats (|x| < 1.2e-38) in
//! some layers; on x86-64 every arithmetic operation on one takes a slow microcode path, which
//! made inference with some random initialisations 4-5 times slower here. Like PyTorch's
//! `torch.set_flush_denormal(True)`, [`flush_denormals`] turns them into zeros (FTZ and DAZ
//! flags), which changes results by less than 1.2e-38 per value.

/// Makes the calling thread flush subnormal floats to zero (x86-64: the MXCSR FTZ and DAZ
/// bits; a no-op on other architectures).
#[allow(deprecated)]
pub fn flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
        const FLUSH_TO_ZERO: u32 = 1 << 15;
        const DENORMALS_ARE_ZERO: u32 = 1 << 6;
        // SAFETY: SSE is part of x86-64; setting FTZ and DAZ only changes how subnormal
        // floats are rounded on this thread.
        unsafe { _mm_setcsr(_mm_getcsr() | FLUSH_TO_ZERO | DENORMALS_ARE_ZERO) };
    }
}

/// Starts the global thread pool of the CPU backends with `threads` workers (0 = one per
/// core), each flushing subnormal floats to zero, and sets the calling thread likewise.
/// Call it once, before any tensor work.
pub fn configure_cpu_threads(threads: usize) -> Result<(), rayon::ThreadPoolBuildError> {
    flush_denormals();
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .start_handler(|_| flush_denormals())
        .build_global()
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
}
