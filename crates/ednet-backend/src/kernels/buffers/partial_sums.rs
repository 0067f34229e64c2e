//! Partial results of parallel tasks added up in a fixed order, so that a result never
//! depends on which task finished first.

use rayon::prelude::*;

/// The partial sums added up in their order (so that the result does not depend on which
/// worker finished first), each addition in parallel; zeros of `len` when there are none.
pub(in crate::kernels) fn sum_in_order(partial: Vec<Vec<f32>>, len: usize) -> Vec<f32> {
    let mut partial = partial.into_iter();
    let mut total = partial.next().unwrap_or_else(|| vec![0.0; len]);
    for part in partial {
        total
            .par_chunks_mut(SUM_CHUNK)
            .zip(part.par_chunks(SUM_CHUNK))
            .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(a, b)| *a += b));
    }
    total
}

/// Values per parallel task when partial gradients are summed.
const SUM_CHUNK: usize = 1 << 16;
