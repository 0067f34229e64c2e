//! Test helpers shared by the kernel tests.

use super::weight_grad::ConvGeometry;

/// Deterministic pseudo-random values in [-1, 1].
pub(super) fn values(len: usize, seed: u32) -> Vec<f32> {
    let mut state = seed.wrapping_mul(2_654_435_761).wrapping_add(12345);
    (0..len)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state % 2001) as f32 / 1000.0 - 1.0
        })
        .collect()
}

/// Output length of a convolution along one axis with symmetric padding.
fn output_size(input: usize, k: usize, s: usize, p: usize, d: usize) -> usize {
    (input + 2 * p - d * (k - 1) - 1) / s + 1
}

/// A square-kernel 2-D convolution's geometry (depth 1).
#[allow(clippy::too_many_arguments)]
pub(super) fn geometry_2d(
    batch: usize,
    cin: usize,
    cout: usize,
    (h, w): (usize, usize),
    k: usize,
    s: usize,
    p: usize,
    d: usize,
) -> ConvGeometry {
    ConvGeometry {
        batch,
        in_channels: cin,
        out_channels: cout,
        input: [1, h, w],
        output: [1, output_size(h, k, s, p, d), output_size(w, k, s, p, d)],
        kernel: [1, k, k],
        stride: [1, s, s],
        padding: [0, p, p],
        dilation: [1, d, d],
    }
}

/// Asserts that `fast` equals the reference `slow` element by element, to 1e-4 relative.
pub(super) fn assert_matches(what: &str, fast: &[f32], slow: &[f32]) {
    assert_eq!(fast.len(), slow.len(), "{what}: lengths");
    for (i, (a, b)) in fast.iter().zip(slow).enumerate() {
        assert!(
            (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
            "{what} [{i}]: {a} vs {b}"
        );
    }
}

/// A 3x3x3 convolution over a 5 x 6 x 7 volume (stride 1, padding 1), 3 -> 4 channels.
pub(super) fn geometry_3d() -> ConvGeometry {
    ConvGeometry {
        batch: 2,
        in_channels: 3,
        out_channels: 4,
        input: [5, 6, 7],
        output: [5, 6, 7],
        kernel: [3, 3, 3],
        stride: [1, 1, 1],
        padding: [1, 1, 1],
        dilation: [1, 1, 1],
    }
}
