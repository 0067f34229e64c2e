//! Output buffers that kernels write completely, so they are never zero-filled first.

use std::mem::MaybeUninit;

/// A vector of `len` values written by `write`, which gets them as uninitialised memory (the
/// vector's spare capacity): no value is zeroed before `write` writes it.
///
/// # Safety
/// `write` must have written every one of the `len` values when it returns.
pub(in crate::kernels) unsafe fn written_by(
    len: usize,
    write: impl FnOnce(&mut [MaybeUninit<f32>]),
) -> Vec<f32> {
    let mut out: Vec<f32> = Vec::with_capacity(len);
    #[cfg(test)]
    coverage::mark_unwritten(&mut out.spare_capacity_mut()[..len]);
    write(&mut out.spare_capacity_mut()[..len]);
    #[cfg(test)]
    coverage::assert_written(&out.spare_capacity_mut()[..len]);
    // SAFETY: the capacity is at least `len`, and the caller guarantees that `write`
    // initialised the first `len` values.
    unsafe { out.set_len(len) };
    out
}

/// The kernels' tests check the contract of [`written_by`]: the values start as a marker
/// (a NaN no kernel computes from finite inputs), and one still holding it after `write`
/// fails the test, naming its index.
#[cfg(test)]
mod coverage {
    use std::mem::MaybeUninit;

    const UNWRITTEN: u32 = 0x7fb0_dead;

    pub(super) fn mark_unwritten(values: &mut [MaybeUninit<f32>]) {
        values
            .iter_mut()
            .for_each(|v| _ = v.write(f32::from_bits(UNWRITTEN)));
    }

    pub(super) fn assert_written(values: &[MaybeUninit<f32>]) {
        // SAFETY: every value was initialised by `mark_unwritten`, if not since by `write`.
        let unwritten = values
            .iter()
            .position(|v| unsafe { v.assume_init() }.to_bits() == UNWRITTEN);
        if let Some(i) = unwritten {
            panic!("output value {i} of {} was never written", values.len());
        }
    }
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

    #[test]
    #[should_panic(expected = "output value 7 of 10 was never written")]
    fn a_value_left_unwritten_fails_the_kernel_tests() {
        // SAFETY (broken on purpose): the closure leaves value 7 out, which the test build
        // catches before the vector is made.
        let _ = unsafe {
            written_by(10, |out| {
                for (i, value) in out.iter_mut().enumerate().filter(|(i, _)| *i != 7) {
                    value.write(i as f32);
                }
            })
        };
    }
}
