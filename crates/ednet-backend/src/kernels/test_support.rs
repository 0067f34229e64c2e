//! Test helpers shared by the kernel tests.

use super::conv::geometry::ConvGeometry;

/// Runs `f` on rayon pools of 1, 2 and 3 threads in turn, with the count: the kernels choose
/// their parallel branches by `rayon::current_num_threads()`, so each test reaches the
/// one-worker branches, an even split and an uneven one, whatever the host's core count.
pub(super) fn at_thread_counts(f: impl Fn(usize) + Send + Sync) {
    for threads in [1, 2, 3] {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a thread pool")
            .install(|| f(threads));
    }
}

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

/// The convolution by its definition, as nested loops in f64 (any geometry).
pub(super) fn naive_forward(g: &ConvGeometry, x: &[f32], w: &[f32]) -> Vec<f32> {
    let [od, oh, ow] = g.output;
    let k = g.kernel_len();
    let mut y = vec![0.0f64; g.batch * g.out_channels * g.output_len()];
    for n in 0..g.batch {
        for co in 0..g.out_channels {
            for (o, out) in y[(n * g.out_channels + co) * g.output_len()..][..g.output_len()]
                .iter_mut()
                .enumerate()
            {
                let pos = [o / (oh * ow), (o / ow) % oh, o % ow];
                debug_assert!(pos[0] < od);
                for ci in 0..g.in_channels {
                    for kk in 0..k {
                        let kpos = [
                            kk / (g.kernel[1] * g.kernel[2]),
                            (kk / g.kernel[2]) % g.kernel[1],
                            kk % g.kernel[2],
                        ];
                        let src: Vec<isize> = (0..3)
                            .map(|i| {
                                (pos[i] * g.stride[i] + kpos[i] * g.dilation[i]) as isize
                                    - g.padding[i] as isize
                            })
                            .collect();
                        if (0..3).any(|i| src[i] < 0 || src[i] >= g.input[i] as isize) {
                            continue;
                        }
                        let xi = (((n * g.in_channels + ci) * g.input[0] + src[0] as usize)
                            * g.input[1]
                            + src[1] as usize)
                            * g.input[2]
                            + src[2] as usize;
                        *out += x[xi] as f64 * w[(co * g.in_channels + ci) * k + kk] as f64;
                    }
                }
            }
        }
    }
    y.into_iter().map(|v| v as f32).collect()
}

/// The weight gradient by its definition, as nested loops in f64 (any geometry).
pub(super) fn naive_weight_grad(g: &ConvGeometry, x: &[f32], dy: &[f32]) -> Vec<f32> {
    let mut dw = vec![0.0f64; g.weight_len()];
    let k = g.kernel_len();
    for n in 0..g.batch {
        for co in 0..g.out_channels {
            for od in 0..g.output[0] {
                for oh in 0..g.output[1] {
                    for ow in 0..g.output[2] {
                        let o = (((n * g.out_channels + co) * g.output[0] + od) * g.output[1] + oh)
                            * g.output[2]
                            + ow;
                        for ci in 0..g.in_channels {
                            for a in 0..g.kernel[0] {
                                for b in 0..g.kernel[1] {
                                    for c in 0..g.kernel[2] {
                                        let src = [
                                            (od * g.stride[0] + a * g.dilation[0]) as isize
                                                - g.padding[0] as isize,
                                            (oh * g.stride[1] + b * g.dilation[1]) as isize
                                                - g.padding[1] as isize,
                                            (ow * g.stride[2] + c * g.dilation[2]) as isize
                                                - g.padding[2] as isize,
                                        ];
                                        if (0..3)
                                            .any(|i| src[i] < 0 || src[i] >= g.input[i] as isize)
                                        {
                                            continue;
                                        }
                                        let xi = (((n * g.in_channels + ci) * g.input[0]
                                            + src[0] as usize)
                                            * g.input[1]
                                            + src[1] as usize)
                                            * g.input[2]
                                            + src[2] as usize;
                                        let wi = (co * g.in_channels + ci) * k
                                            + (a * g.kernel[1] + b) * g.kernel[2]
                                            + c;
                                        dw[wi] += dy[o] as f64 * x[xi] as f64;
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    dw.into_iter().map(|v| v as f32).collect()
}
