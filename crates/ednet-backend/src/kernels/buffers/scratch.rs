//! Scratch space that a thread keeps from call to call, mapped from the system outside the
//! allocator's heap.
//!
//! A buffer kept on the heap stays where it was allocated, which is wherever a layer of the
//! first pass needed it: between the tensors, whose freed space it then splits for every
//! later pass (measured in `docs/benchmarks/runs/`: a large input's inference, pass after
//! pass). A mapping of its own splits nothing, and once its pages are touched it costs no
//! more than the heap's memory.

use std::ops::{Deref, DerefMut};
use std::ptr::NonNull;

/// Floats a mapping grows by at least: 2 MiB, so that growing a little at a time maps rarely.
const GRANULE_FLOATS: usize = (2 << 20) / size_of::<f32>();

/// A buffer of floats in its own anonymous memory mapping (on Unix; a vector elsewhere).
/// Its values are unspecified after [`Scratch::resize`]: zeros or what an earlier use wrote.
pub(in crate::kernels) struct Scratch {
    /// The mapping's start (dangling while `capacity` is 0).
    start: NonNull<f32>,
    /// Floats the mapping holds, all of them initialised (zero-filled by the system, or
    /// written since).
    capacity: usize,
    /// Floats in use.
    len: usize,
}

// SAFETY: a `Scratch` owns its mapping alone, as a `Vec<f32>` owns its allocation.
unsafe impl Send for Scratch {}

impl Scratch {
    /// An empty buffer (no mapping yet).
    pub(in crate::kernels) const fn new() -> Self {
        Scratch {
            start: NonNull::dangling(),
            capacity: 0,
            len: 0,
        }
    }

    /// Makes the buffer hold `len` floats, of unspecified values (see [`Scratch`]); growing
    /// past its mapping replaces the mapping.
    pub(in crate::kernels) fn resize(&mut self, len: usize) {
        if len > self.capacity {
            let capacity = len.div_ceil(GRANULE_FLOATS) * GRANULE_FLOATS;
            self.unmap();
            self.start = map(capacity);
            self.capacity = capacity;
        }
        self.len = len;
    }

    fn unmap(&mut self) {
        if self.capacity > 0 {
            // SAFETY: `start` and `capacity` describe a mapping made by `map`, used by nothing
            // after this (`&mut self`).
            unsafe { unmap(self.start, self.capacity) };
            self.start = NonNull::dangling();
            self.capacity = 0;
            self.len = 0;
        }
    }
}

impl Default for Scratch {
    fn default() -> Self {
        Scratch::new()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        self.unmap();
    }
}

impl Deref for Scratch {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        // SAFETY: the first `len <= capacity` floats of the mapping are initialised and owned
        // by `self` (a dangling, aligned pointer for `len` 0).
        unsafe { std::slice::from_raw_parts(self.start.as_ptr(), self.len) }
    }
}

impl DerefMut for Scratch {
    fn deref_mut(&mut self) -> &mut [f32] {
        // SAFETY: as for `deref`, borrowed mutably through `&mut self`.
        unsafe { std::slice::from_raw_parts_mut(self.start.as_ptr(), self.len) }
    }
}

/// A fresh zero-filled mapping of `floats` (> 0) floats; aborts as an allocation failure
/// would if the system refuses it.
#[cfg(unix)]
fn map(floats: usize) -> NonNull<f32> {
    let bytes = floats * size_of::<f32>();
    // SAFETY: an anonymous private mapping at an address of the system's choice touches no
    // existing memory.
    let at = unsafe {
        libc::mmap(
            std::ptr::null_mut(),
            bytes,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
            -1,
            0,
        )
    };
    if at == libc::MAP_FAILED {
        let layout = std::alloc::Layout::array::<f32>(floats).expect("a scratch buffer's size");
        std::alloc::handle_alloc_error(layout);
    }
    NonNull::new(at.cast()).expect("mmap returns no null mapping")
}

/// Unmaps what [`map`] mapped.
///
/// # Safety
/// `start` and `floats` must be a mapping returned by [`map`] and not yet unmapped, with no
/// reference into it left.
#[cfg(unix)]
unsafe fn unmap(start: NonNull<f32>, floats: usize) {
    // SAFETY: forwarded from the caller. A failure (only for invalid arguments) would leave
    // the mapping in place, a leak and no unsoundness.
    unsafe { libc::munmap(start.as_ptr().cast(), floats * size_of::<f32>()) };
}

/// Elsewhere, a leaked boxed slice stands in for the mapping.
#[cfg(not(unix))]
fn map(floats: usize) -> NonNull<f32> {
    let values: &mut [f32] = Box::leak(vec![0.0f32; floats].into_boxed_slice());
    NonNull::new(values.as_mut_ptr()).expect("a slice's pointer is not null")
}

/// # Safety
/// As for the Unix `unmap`, for a slice leaked by `map`.
#[cfg(not(unix))]
unsafe fn unmap(start: NonNull<f32>, floats: usize) {
    let values = std::ptr::slice_from_raw_parts_mut(start.as_ptr(), floats);
    // SAFETY: `map` leaked a boxed slice of exactly `floats` values at `start`.
    drop(unsafe { Box::from_raw(values) });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holds_what_is_written_and_grows_in_granules() {
        let mut s = Scratch::new();
        assert!(s.is_empty());
        s.resize(1000);
        assert_eq!(s.len(), 1000);
        // A fresh mapping is zero-filled.
        assert!(s.iter().all(|&v| v == 0.0));
        s.iter_mut().enumerate().for_each(|(i, v)| *v = i as f32);
        let first = s.as_ptr();
        // Within the mapping: the same memory, the values kept.
        s.resize(GRANULE_FLOATS);
        assert_eq!(s.as_ptr(), first);
        assert_eq!(s[999], 999.0);
        s.resize(10);
        assert_eq!(&s[..], &(0..10).map(|i| i as f32).collect::<Vec<_>>()[..]);
        // Past it: a new mapping of the next whole number of granules.
        s.resize(GRANULE_FLOATS + 1);
        assert_eq!(s.capacity, 2 * GRANULE_FLOATS);
        assert_eq!(s.len(), GRANULE_FLOATS + 1);
        s.iter_mut().for_each(|v| *v = 1.5);
        assert_eq!(s.iter().sum::<f32>(), 1.5 * (GRANULE_FLOATS + 1) as f32);
        s.resize(0);
        assert!(s.is_empty());
    }

    #[test]
    fn buffers_on_several_threads_are_their_own() {
        let sums: Vec<f32> = std::thread::scope(|scope| {
            let handles: Vec<_> = (1..=4)
                .map(|t| {
                    scope.spawn(move || {
                        let mut s = Scratch::new();
                        s.resize(100_000 * t);
                        s.iter_mut().for_each(|v| *v = t as f32);
                        s.iter().map(|&v| v as f64).sum::<f64>() as f32
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert_eq!(sums, [1e5, 4e5, 9e5, 16e5]);
    }
}
