//! Output buffers that kernels write completely, so they are never zero-filled first.

use std::mem::MaybeUninit;

/// A vector of `len` values written by `write`, which gets them as uninitialised memory (the
/// vector's spare capacity): no value is zeroed before `write` writes it.
///
/// # Safety
/// `write` must have written every one of the `len` values when it returns.
pub(super) unsafe fn written_by(
    len: usize,
    write: impl FnOnce(&mut [MaybeUninit<f32>]),
) -> Vec<f32> {
    let mut out: Vec<f32> = Vec::with_capacity(len);
    write(&mut out.spare_capacity_mut()[..len]);
    // SAFETY: the capacity is at least `len`, and the caller guarantees that `write`
    // initialised the first `len` values.
    unsafe { out.set_len(len) };
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_vector_holds_what_was_written() {
        // SAFETY: the closure writes all 1000 values.
        let v = unsafe {
            written_by(1000, |out| {
                for (i, value) in out.iter_mut().enumerate() {
                    value.write(i as f32 * 0.5);
                }
            })
        };
        assert_eq!(v.len(), 1000);
        assert!(v.iter().enumerate().all(|(i, &x)| x == i as f32 * 0.5));
        // SAFETY: nothing to write.
        assert!(unsafe { written_by(0, |_| {}) }.is_empty());
    }
}
