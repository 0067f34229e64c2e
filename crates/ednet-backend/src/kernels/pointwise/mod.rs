//! Batch normalisation and rectifiers on f32 slices, each a single multi-threaded pass (or two)
//! instead of the chain of single-threaded whole-tensor operations that Burn composes them from
//! on burn-flex.
//!
//! Tensors are laid out as `[batch, channels, plane]` ([`Planes`]): every axis after the channel
//! axis is flattened into one plane.

pub mod adam;

use std::mem::MaybeUninit;

use rayon::prelude::*;

use crate::kernels::buffers::uninit::written_by;

/// Elements handled by one parallel task at least.
const TASK_ELEMENTS: usize = 1 << 15;

/// Elements summed in f32 before the partial sum joins the f64 total.
const BLOCK: usize = 1 << 10;

/// The layout `[batch, channels, plane]` of a tensor normalised per channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Planes {
    /// Axis 0.
    pub batch: usize,
    /// Axis 1, the normalised axis.
    pub channels: usize,
    /// The product of every axis after the channels.
    pub plane: usize,
}

impl Planes {
    /// Elements per channel (over the batch and the plane).
    pub fn per_channel(&self) -> usize {
        self.batch * self.plane
    }

    /// Total elements.
    pub fn len(&self) -> usize {
        self.batch * self.channels * self.plane
    }

    /// Whether there are no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The slices of channel `c`, one per batch item.
    fn channel<'a>(&self, data: &'a [f32], c: usize) -> impl Iterator<Item = &'a [f32]> {
        let (channels, plane) = (self.channels, self.plane);
        (0..self.batch).map(move |n| &data[(n * channels + c) * plane..][..plane])
    }

    /// Planes per parallel task so that each task has at least [`TASK_ELEMENTS`].
    fn planes_per_task(&self) -> usize {
        TASK_ELEMENTS.div_ceil(self.plane.max(1))
    }
}

/// `sum(f(a[i]))`, in f32 lanes over blocks of [`BLOCK`] accumulated in f64.
fn sum_of(a: &[f32], f: impl Fn(f32) -> f32) -> f64 {
    a.chunks(BLOCK)
        .map(|block| {
            let mut lanes = [0.0f32; 16];
            let mut tail = block.chunks_exact(16);
            for chunk in &mut tail {
                for (slot, v) in lanes.iter_mut().zip(chunk) {
                    *slot += f(*v);
                }
            }
            let rest: f32 = tail.remainder().iter().map(|v| f(*v)).sum();
            (lanes.iter().sum::<f32>() + rest) as f64
        })
        .sum()
}

/// `sum(f(a[i], b[i]))` over two slices of one length, as [`sum_of`].
fn sum_of_pairs(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32) -> f64 {
    a.chunks(BLOCK)
        .zip(b.chunks(BLOCK))
        .map(|(a, b)| {
            let mut lanes = [0.0f32; 16];
            let (mut ta, mut tb) = (a.chunks_exact(16), b.chunks_exact(16));
            for (ca, cb) in (&mut ta).zip(&mut tb) {
                for ((slot, x), y) in lanes.iter_mut().zip(ca).zip(cb) {
                    *slot += f(*x, *y);
                }
            }
            let rest: f32 = ta
                .remainder()
                .iter()
                .zip(tb.remainder())
                .map(|(x, y)| f(*x, *y))
                .sum();
            (lanes.iter().sum::<f32>() + rest) as f64
        })
        .sum()
}

/// A vector of `len` values written in parallel, `chunk` values at a time (at least
/// `min_chunks` chunks per task), by `fill(chunk_index, chunk)`.
///
/// # Safety
/// `fill` must write every value of every chunk it is given.
pub(in crate::kernels) unsafe fn build(
    len: usize,
    chunk: usize,
    min_chunks: usize,
    fill: impl Fn(usize, &mut [MaybeUninit<f32>]) + Sync + Send,
) -> Vec<f32> {
    let write = |out: &mut [MaybeUninit<f32>]| {
        if len > 0 {
            out.par_chunks_mut(chunk.max(1))
                .enumerate()
                .with_min_len(min_chunks.max(1))
                .for_each(|(index, part)| fill(index, part));
        }
    };
    // SAFETY: the chunks cover the `len` values, and the caller's `fill` writes each chunk whole.
    unsafe { written_by(len, write) }
}

/// Per-channel mean and biased variance (the mean of squared deviations from the mean).
pub fn channel_moments(x: &[f32], p: &Planes) -> (Vec<f32>, Vec<f32>) {
    let count = p.per_channel().max(1) as f64;
    (0..p.channels)
        .into_par_iter()
        .map(|c| {
            let total: f64 = p.channel(x, c).map(|s| sum_of(s, |v| v)).sum();
            let mean = (total / count) as f32;
            let squares: f64 = p
                .channel(x, c)
                .map(|s| sum_of(s, |v| (v - mean) * (v - mean)))
                .sum();
            (mean, (squares / count) as f32)
        })
        .unzip()
}

/// `x * scale[c] + shift[c]` for every element of channel `c`.
pub fn scale_shift(x: &[f32], p: &Planes, scale: &[f32], shift: &[f32]) -> Vec<f32> {
    // SAFETY: each chunk is one plane, written whole (`x` holds every plane).
    unsafe {
        build(x.len(), p.plane, p.planes_per_task(), |index, out| {
            let c = index % p.channels;
            let (a, b) = (scale[c], shift[c]);
            for (o, v) in out.iter_mut().zip(&x[index * p.plane..]) {
                o.write(v * a + b);
            }
        })
    }
}

/// [`scale_shift`] in place.
pub fn scale_shift_in_place(x: &mut [f32], p: &Planes, scale: &[f32], shift: &[f32]) {
    for_each_plane(x, p, |c, plane| {
        let (a, b) = (scale[c], shift[c]);
        plane.iter_mut().for_each(|v| *v = *v * a + b);
    });
}

/// Runs `f(channel, plane)` on every plane of `x`, in parallel.
fn for_each_plane(x: &mut [f32], p: &Planes, f: impl Fn(usize, &mut [f32]) + Sync + Send) {
    if p.is_empty() {
        return;
    }
    x.par_chunks_mut(p.plane)
        .enumerate()
        .with_min_len(p.planes_per_task())
        .for_each(|(index, plane)| f(index % p.channels, plane));
}

/// The per-channel `(scale, shift)` of batch normalisation, `gamma / sqrt(var + eps)` and
/// `beta - mean * scale`.
pub fn normalising_affine(
    gamma: &[f32],
    beta: &[f32],
    mean: &[f32],
    variance: &[f32],
    epsilon: f64,
) -> (Vec<f32>, Vec<f32>) {
    (0..gamma.len())
        .map(|c| {
            let scale = gamma[c] * inv_std(variance[c], epsilon);
            (scale, beta[c] - mean[c] * scale)
        })
        .unzip()
}

/// `1 / sqrt(variance + epsilon)`.
pub fn inv_std(variance: f32, epsilon: f64) -> f32 {
    1.0 / (variance + epsilon as f32).sqrt()
}

/// The gradients of training-mode batch normalisation `y = gamma * x_hat + beta`,
/// `x_hat = (x - mean) * inv_std` with the batch's own statistics: `(dx, dgamma, dbeta)`.
pub fn batch_norm_backward(
    x: &[f32],
    dy: &[f32],
    p: &Planes,
    gamma: &[f32],
    mean: &[f32],
    inv_std: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (dgamma, dbeta): (Vec<f32>, Vec<f32>) = (0..p.channels)
        .into_par_iter()
        .map(|c| {
            let (m, s) = (mean[c], inv_std[c]);
            let mut dg = 0.0f64;
            let mut db = 0.0f64;
            for (xs, gs) in p.channel(x, c).zip(p.channel(dy, c)) {
                db += sum_of(gs, |g| g);
                dg += sum_of_pairs(xs, gs, |x, g| g * (x - m) * s);
            }
            (dg as f32, db as f32)
        })
        .unzip();
    let count = p.per_channel().max(1) as f32;
    // SAFETY: each chunk is one plane, written whole.
    let dx = unsafe {
        build(x.len(), p.plane, p.planes_per_task(), |index, dx| {
            let c = index % p.channels;
            let (m, s) = (mean[c], inv_std[c]);
            let (mean_dy, mean_dy_xhat) = (dbeta[c] / count, dgamma[c] / count);
            let scale = gamma[c] * s;
            let start = index * p.plane;
            for ((out, x), dy) in dx.iter_mut().zip(&x[start..]).zip(&dy[start..]) {
                let x_hat = (x - m) * s;
                out.write(scale * (dy - mean_dy - x_hat * mean_dy_xhat));
            }
        })
    };
    (dx, dgamma, dbeta)
}

/// Adds `bias[c]` to every element of channel `c`, in place.
pub fn add_channel_bias(x: &mut [f32], p: &Planes, bias: &[f32]) {
    for_each_plane(x, p, |c, plane| {
        let b = bias[c];
        plane.iter_mut().for_each(|v| *v += b);
    });
}

/// The sum of each channel's elements (a bias's gradient), accumulated as [`sum_of`].
pub fn channel_sums(x: &[f32], p: &Planes) -> Vec<f32> {
    (0..p.channels)
        .into_par_iter()
        .map(|c| p.channel(x, c).map(|s| sum_of(s, |v| v)).sum::<f64>() as f32)
        .collect()
}

/// `x` where `x >= 0`, `slope * x` where `x < 0` (a ReLU for slope 0), in place; NaN stays
/// NaN.
pub fn rectify(x: &mut [f32], slope: f32) {
    x.par_chunks_mut(TASK_ELEMENTS).for_each(move |part| {
        // A select rather than a conditional store, so that the loop runs in vector lanes
        // without a branch per element (a rectifier's input is negative about half the time).
        for v in part {
            *v = if *v < 0.0 { *v * slope } else { *v };
        }
    });
}

/// The input gradient of [`rectify`] from its output `y` (`y > 0` exactly where `x > 0`):
/// `dy` where `y > 0`, `slope * dy` elsewhere.
pub fn rectify_backward(y: &[f32], dy: &[f32], slope: f32) -> Vec<f32> {
    // SAFETY: each chunk's values are written whole from `y` and `dy` of the same length.
    unsafe {
        build(y.len(), TASK_ELEMENTS, 1, move |index, out| {
            let start = index * TASK_ELEMENTS;
            let (y, dy) = (&y[start..][..out.len()], &dy[start..][..out.len()]);
            // `slope` by value in the loop: read through the closure's reference, it was loaded
            // again for every element and the select became a branch.
            for ((o, y), dy) in out.iter_mut().zip(y).zip(dy) {
                o.write(if *y > 0.0 { *dy } else { *dy * slope });
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_support::values;

    const P: Planes = Planes {
        batch: 2,
        channels: 3,
        plane: 37,
    };

    /// Index of element `i` of channel `c` (batch and plane flattened as `n * plane + j`).
    fn at(p: &Planes, c: usize, i: usize) -> usize {
        let (n, j) = (i / p.plane, i % p.plane);
        (n * p.channels + c) * p.plane + j
    }

    fn naive_moments(x: &[f32], p: &Planes) -> Vec<(f64, f64)> {
        (0..p.channels)
            .map(|c| {
                let vals: Vec<f64> = (0..p.per_channel())
                    .map(|i| x[at(p, c, i)] as f64)
                    .collect();
                let mean = vals.iter().sum::<f64>() / vals.len() as f64;
                let var = vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / vals.len() as f64;
                (mean, var)
            })
            .collect()
    }

    #[test]
    fn moments_match_a_naive_loop() {
        let x: Vec<f32> = values(P.len(), 1).iter().map(|v| v * 3.0 + 1.5).collect();
        let (mean, var) = channel_moments(&x, &P);
        for (c, (m, v)) in naive_moments(&x, &P).into_iter().enumerate() {
            assert!(
                (mean[c] as f64 - m).abs() < 1e-6,
                "mean {c}: {} vs {m}",
                mean[c]
            );
            assert!(
                (var[c] as f64 - v).abs() < 1e-5,
                "var {c}: {} vs {v}",
                var[c]
            );
        }
    }

    #[test]
    fn long_sums_keep_f64_accuracy() {
        // 3 million copies of 0.1 summed in plain f32 drift by about 1 %.
        let p = Planes {
            batch: 1,
            channels: 1,
            plane: 3_000_000,
        };
        let x = vec![0.1f32; p.len()];
        let (mean, var) = channel_moments(&x, &p);
        assert!((mean[0] - 0.1).abs() < 1e-7, "{}", mean[0]);
        assert!(var[0].abs() < 1e-10, "{}", var[0]);
    }

    #[test]
    fn scale_shift_applies_each_channels_affine() {
        let x = values(P.len(), 2);
        let (scale, shift) = ([2.0, -1.0, 0.5], [0.25, 3.0, -4.0]);
        let y = scale_shift(&x, &P, &scale, &shift);
        for c in 0..P.channels {
            for i in 0..P.per_channel() {
                let k = at(&P, c, i);
                assert_eq!(y[k], x[k] * scale[c] + shift[c]);
            }
        }
    }

    #[test]
    fn normalised_channels_have_zero_mean_and_unit_variance() {
        let x: Vec<f32> = values(P.len(), 3).iter().map(|v| v * 5.0 - 2.0).collect();
        let (mean, var) = channel_moments(&x, &P);
        let (scale, shift) = normalising_affine(&[1.0; 3], &[0.0; 3], &mean, &var, 0.0);
        let y = scale_shift(&x, &P, &scale, &shift);
        for (m, v) in naive_moments(&y, &P) {
            assert!(m.abs() < 1e-5 && (v - 1.0).abs() < 1e-4, "{m} {v}");
        }
    }

    /// The loss `sum(w * batch_norm(x))` by a naive loop, for finite differences.
    fn loss(x: &[f32], p: &Planes, gamma: &[f32], beta: &[f32], w: &[f32], eps: f64) -> f64 {
        let moments = naive_moments(x, p);
        let mut total = 0.0;
        for (c, (m, v)) in moments.into_iter().enumerate() {
            for i in 0..p.per_channel() {
                let k = at(p, c, i);
                let x_hat = (x[k] as f64 - m) / (v + eps).sqrt();
                total += w[k] as f64 * (gamma[c] as f64 * x_hat + beta[c] as f64);
            }
        }
        total
    }

    #[test]
    fn batch_norm_gradients_match_finite_differences() {
        let p = Planes {
            batch: 2,
            channels: 2,
            plane: 5,
        };
        let x: Vec<f32> = values(p.len(), 4).iter().map(|v| v * 2.0).collect();
        let w = values(p.len(), 5);
        let (gamma, beta, eps) = ([1.5f32, -0.7], [0.3f32, 0.1], 1e-5);
        let (mean, var) = channel_moments(&x, &p);
        let inv: Vec<f32> = var.iter().map(|v| inv_std(*v, eps)).collect();
        let (dx, dgamma, dbeta) = batch_norm_backward(&x, &w, &p, &gamma, &mean, &inv);
        let h = 1e-3f32;
        let numeric = |f: &dyn Fn(f32) -> f64| (f(h) - f(-h)) / (2.0 * h as f64);
        for k in 0..p.len() {
            let d = numeric(&|e| {
                let mut x = x.clone();
                x[k] += e;
                loss(&x, &p, &gamma, &beta, &w, eps)
            });
            assert!((dx[k] as f64 - d).abs() < 2e-3, "dx[{k}] {} vs {d}", dx[k]);
        }
        for c in 0..2 {
            let dg = numeric(&|e| {
                let mut g = gamma;
                g[c] += e;
                loss(&x, &p, &g, &beta, &w, eps)
            });
            let db = numeric(&|e| {
                let mut b = beta;
                b[c] += e;
                loss(&x, &p, &gamma, &b, &w, eps)
            });
            assert!((dgamma[c] as f64 - dg).abs() < 1e-3, "dgamma {c}");
            assert!((dbeta[c] as f64 - db).abs() < 1e-3, "dbeta {c}");
        }
    }

    #[test]
    fn channel_bias_and_its_gradient() {
        let mut x = values(P.len(), 7);
        let before = x.clone();
        let bias = [0.5f32, -2.0, 4.0];
        add_channel_bias(&mut x, &P, &bias);
        for (c, b) in bias.iter().enumerate() {
            for i in 0..P.per_channel() {
                let k = at(&P, c, i);
                assert_eq!(x[k], before[k] + b);
            }
        }
        let sums = channel_sums(&before, &P);
        for c in 0..P.channels {
            let naive: f64 = (0..P.per_channel())
                .map(|i| before[at(&P, c, i)] as f64)
                .sum();
            assert!(
                (sums[c] as f64 - naive).abs() < 1e-5,
                "{c}: {} vs {naive}",
                sums[c]
            );
        }
    }

    #[test]
    fn rectifiers_and_their_gradients() {
        let x = [-2.0f32, -0.5, 0.0, 0.5, 3.0, f32::NAN];
        let mut leaky = x;
        rectify(&mut leaky, 0.1);
        assert_eq!(&leaky[..5], &[-0.2, -0.05, 0.0, 0.5, 3.0]);
        assert!(leaky[5].is_nan(), "NaN must propagate");
        let mut relu = x;
        rectify(&mut relu, 0.0);
        assert_eq!(&relu[..5], &[0.0, 0.0, 0.0, 0.5, 3.0]);
        assert!(relu[5].is_nan(), "NaN must propagate");
        let dy = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0];
        let grad = rectify_backward(&leaky[..5], &dy[..5], 0.1);
        let expected = [0.1f32, 0.2, 0.3, 4.0, 5.0];
        for (g, e) in grad.iter().zip(expected) {
            assert!((g - e).abs() < 1e-7, "{g} vs {e}");
        }
    }

    #[test]
    fn large_inputs_split_into_tasks_give_the_same_values() {
        let p = Planes {
            batch: 2,
            channels: 5,
            plane: 20_000,
        };
        let x = values(p.len(), 6);
        let mut y = x.clone();
        rectify(&mut y, 0.25);
        for (o, v) in y.iter().zip(&x) {
            assert_eq!(*o, if *v < 0.0 { v * 0.25 } else { *v });
        }
        let dy = values(p.len(), 7);
        let dx = rectify_backward(&y, &dy, 0.25);
        assert_eq!(dx.len(), dy.len());
        for ((d, y), g) in dx.iter().zip(&y).zip(&dy) {
            assert_eq!(*d, if *y > 0.0 { *g } else { g * 0.25 });
        }
        let scale = [1.0, 2.0, 3.0, 4.0, 5.0];
        let shift = [-1.0, 0.5, 0.0, 2.0, -3.0];
        let s = scale_shift(&x, &p, &scale, &shift);
        for k in [0, 19_999, 20_000, 99_999, 100_000, 199_999] {
            let c = (k / p.plane) % 5;
            assert_eq!(s[k], x[k] * scale[c] + shift[c]);
        }
        let mut in_place = x.clone();
        scale_shift_in_place(&mut in_place, &p, &scale, &shift);
        assert_eq!(in_place, s);
    }
}
