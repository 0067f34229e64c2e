//! Copies and zero fills of short runs of floats (under 64) as a few fixed-size moves: a copy
//! or fill of a run-time length is a call to `memcpy` or `memset`, which for a few values costs
//! more than the work around it (the Winograd transforms' edge chunks, im2col's rows of small
//! feature maps).

/// Copies `len < 64` values from `src` to `dst` as at most six fixed-size moves (32, 16, 8, 4,
/// 2 and 1 values; inlined vector moves, where a copy of a run-time length is a call to
/// `memcpy`, which costs more than the transform of a chunk's short rows).
///
/// # Safety
/// `src` must be valid for `len` reads and `dst` for `len` writes, not overlapping.
#[inline(always)]
pub(crate) unsafe fn copy_short(src: *const f32, dst: *mut f32, len: usize) {
    debug_assert!(len < 64, "{len} values");
    let mut at = 0;
    macro_rules! piece {
        ($n:literal) => {
            if len & $n != 0 {
                // SAFETY: `at + $n <= len` values of both, by the caller's contract.
                unsafe {
                    let values = src.add(at).cast::<[f32; $n]>().read_unaligned();
                    dst.add(at).cast::<[f32; $n]>().write_unaligned(values);
                }
                at += $n;
            }
        };
    }
    piece!(32);
    piece!(16);
    piece!(8);
    piece!(4);
    piece!(2);
    piece!(1);
    debug_assert_eq!(at, len);
}

/// Zero values for [`zero_short`].
static ZEROS: [f32; 64] = [0.0; 64];

/// Writes `len < 64` zeros to `dst`, as [`copy_short`] does.
///
/// # Safety
/// `dst` must be valid for `len` writes.
#[inline(always)]
pub(crate) unsafe fn zero_short(dst: *mut f32, len: usize) {
    // SAFETY: `ZEROS` holds 64 values; the rest is the caller's contract.
    unsafe { copy_short(ZEROS.as_ptr(), dst, len) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_length_copies_exactly_its_values() {
        let src: Vec<f32> = (0..64).map(|i| i as f32 + 1.0).collect();
        for len in 0..64 {
            let mut dst = vec![-1.0f32; 64];
            // SAFETY: both hold 64 values.
            unsafe { copy_short(src.as_ptr(), dst.as_mut_ptr(), len) };
            assert_eq!(&dst[..len], &src[..len], "length {len}");
            assert!(
                dst[len..].iter().all(|&v| v == -1.0),
                "length {len}: wrote past the end"
            );
            // SAFETY: as above.
            unsafe { zero_short(dst.as_mut_ptr(), len) };
            assert!(dst[..len].iter().all(|&v| v == 0.0), "length {len}: zeros");
            assert!(
                dst[len..].iter().all(|&v| v == -1.0),
                "length {len}: zeroed past the end"
            );
        }
    }
}
