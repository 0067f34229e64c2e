//! One f32 matrix product through `gemm`, its three matrices given as strided views.
//!
//! Every kernel here multiplies row-major matrices, some read transposed; [`multiply`] names
//! that once instead of spelling out `gemm`'s nineteen arguments at each call.

/// A matrix in memory: its first value and the distances, in values, from one row to the
/// next and from one column to the next.
#[derive(Clone, Copy)]
pub(in crate::kernels) struct Strided<P> {
    first: P,
    row_stride: isize,
    column_stride: isize,
}

impl<P> Strided<P> {
    /// A row-major matrix whose rows start `row_stride` values apart.
    pub(in crate::kernels) fn rows(first: P, row_stride: usize) -> Self {
        Strided {
            first,
            row_stride: to_stride(row_stride),
            column_stride: 1,
        }
    }

    /// The transpose of a row-major matrix whose rows start `row_stride` values apart.
    pub(in crate::kernels) fn transposed(first: P, row_stride: usize) -> Self {
        Strided {
            first,
            row_stride: 1,
            column_stride: to_stride(row_stride),
        }
    }
}

fn to_stride(values: usize) -> isize {
    isize::try_from(values).expect("a matrix stride fits in isize")
}

/// What a product does with its destination.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(in crate::kernels) enum Update {
    /// `dst = lhs · rhs`: `dst`'s old values are never read (they may be uninitialised).
    Overwrite,
    /// `dst += lhs · rhs`.
    Add,
}

impl Update {
    /// Term `index` of a sum of products: the first overwrites, later ones add.
    pub(in crate::kernels) fn for_term(index: usize) -> Self {
        if index == 0 {
            Update::Overwrite
        } else {
            Update::Add
        }
    }
}

/// `dst (m x n) = lhs (m x k) · rhs (k x n)`, or `dst += lhs · rhs`, for `shape = (m, n, k)`.
///
/// # Safety
/// Each view must lie in bounds of one allocation for its whole matrix; `dst`'s values must be
/// initialised when `update` is [`Update::Add`]; `dst` must not overlap `lhs` or `rhs`, and no
/// other thread may use `dst`'s values during the call.
pub(in crate::kernels) unsafe fn multiply(
    (m, n, k): (usize, usize, usize),
    dst: Strided<*mut f32>,
    update: Update,
    lhs: Strided<*const f32>,
    rhs: Strided<*const f32>,
    parallelism: gemm::Parallelism,
) {
    // `gemm` computes `dst = alpha·dst + beta·lhs·rhs`, ignoring `alpha` when it does not read
    // `dst`.
    let read_dst = update == Update::Add;
    // SAFETY: the caller's contract is `gemm`'s for these views.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.first,
            dst.column_stride,
            dst.row_stride,
            read_dst,
            lhs.first,
            lhs.column_stride,
            lhs.row_stride,
            rhs.first,
            rhs.column_stride,
            rhs.row_stride,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_support::values;

    /// `a (m x k) · b (k x n)` in f64 from the definition, all row-major.
    fn product_f64(a: &[f32], b: &[f32], (m, n, k): (usize, usize, usize)) -> Vec<f64> {
        let mut out = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                out[i * n + j] = (0..k)
                    .map(|p| f64::from(a[i * k + p]) * f64::from(b[p * n + j]))
                    .sum();
            }
        }
        out
    }

    fn transpose(a: &[f32], rows: usize, columns: usize) -> Vec<f32> {
        let mut t = vec![0.0; a.len()];
        for r in 0..rows {
            for c in 0..columns {
                t[c * rows + r] = a[r * columns + c];
            }
        }
        t
    }

    fn assert_close(got: &[f32], want: &[f64]) {
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (f64::from(*g) - w).abs() <= 1e-4 * (1.0 + w.abs()),
                "{i}: {g} vs {w}"
            );
        }
    }

    #[test]
    fn overwrites_and_adds_with_every_layout() {
        let shape @ (m, n, k) = (5, 7, 9);
        let (a, b) = (values(m * k, 1), values(k * n, 2));
        let want = product_f64(&a, &b, shape);
        // `a` stored transposed, `b` row-major with padded rows, `dst` with padded rows.
        let at = transpose(&a, m, k);
        let pad = 3;
        let mut b_padded = vec![f32::NAN; k * (n + pad)];
        for p in 0..k {
            b_padded[p * (n + pad)..][..n].copy_from_slice(&b[p * n..][..n]);
        }
        let mut dst = vec![f32::NAN; m * (n + pad)];
        let views = |dst: &mut Vec<f32>| {
            (
                Strided::rows(dst.as_mut_ptr(), n + pad),
                Strided::transposed(at.as_ptr(), m),
                Strided::rows(b_padded.as_ptr(), n + pad),
            )
        };
        let (d, l, r) = views(&mut dst);
        // SAFETY: every view covers its matrix inside its vector; `dst` is its own vector.
        unsafe { multiply(shape, d, Update::Overwrite, l, r, gemm::Parallelism::None) };
        let rows_of = |dst: &[f32]| -> Vec<f32> {
            (0..m)
                .flat_map(|i| dst[i * (n + pad)..][..n].to_vec())
                .collect()
        };
        assert_close(&rows_of(&dst), &want);
        let (d, l, r) = views(&mut dst);
        // SAFETY: as above; `dst` is initialised now.
        unsafe { multiply(shape, d, Update::Add, l, r, gemm::Parallelism::None) };
        let twice: Vec<f64> = want.iter().map(|w| 2.0 * w).collect();
        assert_close(&rows_of(&dst), &twice);
    }

    #[test]
    fn the_first_term_overwrites_and_later_ones_add() {
        assert_eq!(Update::for_term(0), Update::Overwrite);
        assert_eq!(Update::for_term(1), Update::Add);
        assert_eq!(Update::for_term(7), Update::Add);
    }
}
