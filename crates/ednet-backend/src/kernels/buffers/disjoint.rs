//! An output buffer that parallel tasks write in disjoint parts.
//!
//! The kernels hand raw pointers into one output buffer to many tasks (the matrix products
//! they call take raw pointers and strides). [`DisjointOut`] borrows the buffer for as long
//! as the tasks run; in debug builds it checks every part a task takes against the buffer's
//! bounds, and in the kernels' own tests it records which thread took each value: two threads
//! taking the same value within one parallel region fail the test, naming the value. Release
//! builds check nothing (a part is taken in the kernels' innermost loops).

use std::marker::PhantomData;
use std::mem::MaybeUninit;

/// A mutably borrowed f32 buffer whose disjoint parts parallel tasks write through raw
/// pointers ([`DisjointOut::rows`]).
pub(in crate::kernels) struct DisjointOut<'a> {
    start: *mut f32,
    /// The number of values (read by the debug builds' checks).
    len: usize,
    #[cfg(test)]
    takers: takers::Takers,
    _buffer: PhantomData<&'a mut [f32]>,
}

// SAFETY: the buffer is borrowed mutably for `'a`, so only the tasks given this value reach it,
// and they do so through `rows` alone, whose contract keeps the values that different threads
// use at the same time disjoint.
unsafe impl Send for DisjointOut<'_> {}
// SAFETY: as for `Send`.
unsafe impl Sync for DisjointOut<'_> {}

impl<'a> DisjointOut<'a> {
    /// The buffer `values`, borrowed while the tasks write it.
    pub(in crate::kernels) fn new(values: &'a mut [f32]) -> Self {
        Self::from_raw(values.as_mut_ptr(), values.len())
    }

    /// A buffer of not yet initialised values, borrowed while the tasks write it.
    pub(in crate::kernels) fn uninit(values: &'a mut [MaybeUninit<f32>]) -> Self {
        Self::from_raw(values.as_mut_ptr().cast(), values.len())
    }

    fn from_raw(start: *mut f32, len: usize) -> Self {
        Self {
            start,
            len,
            #[cfg(test)]
            takers: takers::Takers::new(len),
            _buffer: PhantomData,
        }
    }

    /// A pointer to value `offset`, from which the caller uses `rows` rows of `columns` values,
    /// `stride` apart (a matrix product's output block). Debug builds panic when that part
    /// reaches past the buffer.
    ///
    /// # Safety
    /// The part must lie in the buffer. While the pointer is in use, no other thread may read
    /// or write any value of that part; the caller writes only values of it, and reads only
    /// initialised ones.
    #[inline]
    pub(in crate::kernels) unsafe fn rows(
        &self,
        offset: usize,
        rows: usize,
        columns: usize,
        stride: usize,
    ) -> *mut f32 {
        if cfg!(debug_assertions) && rows > 0 && columns > 0 {
            let end = offset + (rows - 1) * stride + columns;
            assert!(
                end <= self.len && (rows == 1 || columns <= stride),
                "output part at {offset}: {rows} rows of {columns} values {stride} apart \
                 do not fit in {} values",
                self.len
            );
            #[cfg(test)]
            self.takers.take(offset, rows, columns, stride);
        }
        // SAFETY: the caller's part lies in the buffer (checked above in debug builds), so
        // `offset` is at most its length.
        unsafe { self.start.add(offset) }
    }

    /// A pointer to `len` contiguous values from `offset` ([`DisjointOut::rows`] with one
    /// row).
    ///
    /// # Safety
    /// As [`DisjointOut::rows`].
    #[inline]
    pub(in crate::kernels) unsafe fn span(&self, offset: usize, len: usize) -> *mut f32 {
        // SAFETY: the caller's contract.
        unsafe { self.rows(offset, 1, len, len) }
    }

    /// The part `[offset, offset + len)` as a slice.
    ///
    /// # Safety
    /// As [`DisjointOut::rows`], for as long as the slice lives; every value of it must have been
    /// initialised (or the slice only written).
    // A mutable slice from a shared reference is this type's purpose: the caller's contract
    // makes it exclusive.
    #[allow(clippy::mut_from_ref)]
    #[inline]
    pub(in crate::kernels) unsafe fn slice(&self, offset: usize, len: usize) -> &mut [f32] {
        // SAFETY: in bounds (checked by `span`); exclusive by the caller's contract.
        unsafe { std::slice::from_raw_parts_mut(self.span(offset, len), len) }
    }

    /// Marks the end of one parallel region and the start of the next: values taken in the
    /// next may be taken again by other threads (test builds forget who took what).
    #[inline]
    pub(in crate::kernels) fn next_region(&self) {
        #[cfg(test)]
        self.takers.clear();
    }
}

/// Which thread took each value within the current region (the kernels' tests only).
#[cfg(test)]
mod takers {
    use std::sync::atomic::{AtomicU64, Ordering};

    /// A tag per value: 0 when no thread took it in this region, else the taking thread's.
    pub(super) struct Takers(Vec<AtomicU64>);

    thread_local! {
        static TAG: u64 = {
            static NEXT: AtomicU64 = AtomicU64::new(1);
            NEXT.fetch_add(1, Ordering::Relaxed)
        };
    }

    impl Takers {
        pub(super) fn new(len: usize) -> Self {
            Self((0..len).map(|_| AtomicU64::new(0)).collect())
        }

        /// Records that this thread takes the part; panics when another thread took one of
        /// its values in this region.
        pub(super) fn take(&self, offset: usize, rows: usize, columns: usize, stride: usize) {
            let tag = TAG.with(|t| *t);
            for row in 0..rows {
                for i in offset + row * stride..offset + row * stride + columns {
                    let taker = self.0[i]
                        .compare_exchange(0, tag, Ordering::Relaxed, Ordering::Relaxed)
                        .unwrap_or_else(|taker| taker);
                    assert!(
                        taker == 0 || taker == tag,
                        "output value {i} taken by two threads in one parallel region"
                    );
                }
            }
        }

        pub(super) fn clear(&self) {
            self.0.iter().for_each(|t| t.store(0, Ordering::Relaxed));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    #[test]
    fn disjoint_parts_from_many_threads_are_accepted() {
        let mut values = vec![0.0f32; 64];
        let out = DisjointOut::new(&mut values);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        pool.install(|| {
            (0..8).into_par_iter().for_each(|row| {
                // SAFETY: each task takes its own row of 8.
                let part = unsafe { out.slice(row * 8, 8) };
                part.fill(row as f32);
            })
        });
        assert!(values.iter().enumerate().all(|(i, &v)| v == (i / 8) as f32));
    }

    #[test]
    #[cfg_attr(not(debug_assertions), ignore = "the checks run in debug builds only")]
    fn a_value_taken_by_two_threads_in_one_region_is_caught() {
        let mut values = vec![0.0f32; 16];
        let out = DisjointOut::new(&mut values);
        // SAFETY: nothing is written through the pointers.
        unsafe { out.rows(0, 2, 3, 8) };
        let caught = std::thread::scope(|s| {
            s.spawn(|| {
                // Value 9 is in the second row taken above.
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| unsafe { out.span(9, 1) }))
                    .is_err()
            })
            .join()
            .unwrap()
        });
        assert!(caught);
        out.next_region();
        std::thread::scope(|s| {
            // SAFETY: nothing is written; a new region lets another thread take value 9.
            s.spawn(|| {
                unsafe { out.span(9, 1) };
            });
        });
    }

    #[test]
    #[cfg_attr(not(debug_assertions), ignore = "the checks run in debug builds only")]
    fn a_part_past_the_end_is_refused() {
        let mut values = vec![0.0f32; 16];
        let out = DisjointOut::new(&mut values);
        // SAFETY: refused before any pointer is made.
        let past = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| unsafe {
            out.rows(4, 2, 4, 10)
        }));
        assert!(past.is_err());
        // SAFETY: the last value alone fits.
        let _ = unsafe { out.span(15, 1) };
    }
}
