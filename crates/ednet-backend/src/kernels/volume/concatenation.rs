//! The first 3-D convolution of EDNet's squeezed volume (k3, padding 1, stride 1, no bias)
//! without building the concatenation volume it convolves.
//!
//! The volume is `V[c, d, y, x] = L[c, y, x]` (left half) and `V[C + c, d, y, x] = R[c, y,
//! x - d]` (right half) for `x >= d`, zero for `x < d`. Its left half does not depend on the
//! level, and its right half depends on `x - d` only, so a tap `(kd, ky, kx)` of the 3-D kernel
//! reads, at output `(d, y, x)` with `x' = x + kx - 1` and `d' = d + kd - 1`,
//! `L[y + ky - 1, x']` and `R[y + ky - 1, x' - d']`, whenever `0 <= x' < W`, `0 <= d' < D` and
//! `x' >= d'`. Summing over `ky` first gives nine maps per half, `P[kd, kx] = sum_ky
//! W[kd, ky, kx] * L` and `Q[kd, kx]` likewise of `R`: one 2-D convolution with a 3 x 1 kernel
//! per half, `9 x out` channels wide. Each output value is then a sum of at most 18 of their
//! values. At EDNet's 24 levels that is 24x fewer multiply-adds than the dense convolution
//! (10.2 G at 384 x 1280 down to 0.42 G), and the volume is never stored.

use rayon::prelude::*;

/// The sizes of the convolution: both views' features `[batch, channels, height, width]`,
/// the volume's `levels`, and the output channels of the `[out, 2 * channels, 3, 3, 3]`
/// kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VolumeConvShape {
    /// Batch size.
    pub batch: usize,
    /// Channels of one view's features (the volume has twice as many).
    pub channels: usize,
    /// Feature height.
    pub height: usize,
    /// Feature width.
    pub width: usize,
    /// Disparity levels of the volume.
    pub levels: usize,
    /// Output channels.
    pub out_channels: usize,
}

impl VolumeConvShape {
    /// Values in one view's features.
    pub fn features_len(&self) -> usize {
        self.batch * self.channels * self.height * self.width
    }

    /// Values in the kernel `[out, 2 * channels, 3, 3, 3]`.
    pub fn weight_len(&self) -> usize {
        self.out_channels * 2 * self.channels * 27
    }

    /// Values in the output `[batch, out, levels, height, width]`.
    pub fn output_len(&self) -> usize {
        self.batch * self.out_channels * self.levels * self.height * self.width
    }
}

/// Where tap `(kd, kx)` reaches at output level `d`: the volume level `d' = d + kd - 1`
/// (`None` outside the volume) and the output columns `[lo, lo + len)`, whose input
/// columns `x' = x + kx - 1` start at `first` and satisfy `max(d', 0) <= x' < width`.
struct Reach {
    dp: usize,
    lo: usize,
    first: usize,
    len: usize,
}

fn reach(s: &VolumeConvShape, d: usize, kd: usize, kx: usize) -> Option<Reach> {
    let dp = (d + kd).checked_sub(1).filter(|&dp| dp < s.levels)?;
    let lo = (dp + 1).saturating_sub(kx);
    let hi = (s.width + 1 - kx).min(s.width);
    (lo < hi).then(|| Reach {
        dp,
        lo,
        first: lo + kx - 1,
        len: hi - lo,
    })
}

/// The output `[batch, out, levels, height, width]` from the partial maps `p` and `q`
/// (`[batch, 9 * out, height, width]` each): `out[o, d, y, x] = sum over taps (kd, kx) in
/// reach of P[kd, kx][o, y, x'] + Q[kd, kx][o, y, x' - d']`.
pub fn combine(s: &VolumeConvShape, p: &[f32], q: &[f32]) -> Vec<f32> {
    let maps_len = s.batch * 9 * s.out_channels * s.height * s.width;
    assert_eq!(p.len(), maps_len, "left partial maps size");
    assert_eq!(q.len(), maps_len, "right partial maps size");
    let (h, w, o) = (s.height, s.width, s.out_channels);
    let plane = h * w;
    let mut out = vec![0.0f32; s.output_len()];
    if out.is_empty() {
        return out;
    }
    out.par_chunks_mut(plane)
        .enumerate()
        .for_each(|(index, out)| {
            let (n, oc, d) = (
                index / (o * s.levels),
                (index / s.levels) % o,
                index % s.levels,
            );
            for (kd, kx) in TAPS {
                let Some(r) = reach(s, d, kd, kx) else {
                    continue;
                };
                let map = ((n * 9 + kd * 3 + kx) * o + oc) * plane;
                for y in 0..h {
                    let row = map + y * w;
                    let pv = &p[row + r.first..][..r.len];
                    let qv = &q[row + r.first - r.dp..][..r.len];
                    let dst = &mut out[y * w + r.lo..][..r.len];
                    for ((v, a), b) in dst.iter_mut().zip(pv).zip(qv) {
                        *v += a + b;
                    }
                }
            }
        });
    out
}

/// The gradients `(d p, d q)` of [`combine`] for the output's gradient `grad`: each partial
/// map's value gets the sum of the output gradients it was added to.
pub fn combine_backward(s: &VolumeConvShape, grad: &[f32]) -> (Vec<f32>, Vec<f32>) {
    assert_eq!(grad.len(), s.output_len(), "output gradient size");
    let (h, w, o, levels) = (s.height, s.width, s.out_channels, s.levels);
    let plane = h * w;
    let maps_len = s.batch * 9 * o * plane;
    let mut dp = vec![0.0f32; maps_len];
    let mut dq = vec![0.0f32; maps_len];
    if maps_len == 0 {
        return (dp, dq);
    }
    dp.par_chunks_mut(plane)
        .zip(dq.par_chunks_mut(plane))
        .enumerate()
        .for_each(|(index, (dp, dq))| {
            // Map `(n, tap, oc)` of `[batch, (kd, kx), out]`.
            let (n, tap, oc) = (index / (9 * o), (index / o) % 9, index % o);
            let (kd, kx) = (tap / 3, tap % 3);
            for d in 0..levels {
                let Some(r) = reach(s, d, kd, kx) else {
                    continue;
                };
                let g_plane = ((n * o + oc) * levels + d) * plane;
                for y in 0..h {
                    let g = &grad[g_plane + y * w + r.lo..][..r.len];
                    let p_row = &mut dp[y * w + r.first..][..r.len];
                    for (acc, gv) in p_row.iter_mut().zip(g) {
                        *acc += gv;
                    }
                    let q_row = &mut dq[y * w + r.first - r.dp..][..r.len];
                    for (acc, gv) in q_row.iter_mut().zip(g) {
                        *acc += gv;
                    }
                }
            }
        });
    (dp, dq)
}

/// The nine `(kd, kx)` taps of a partial map.
const TAPS: [(usize, usize); 9] = [
    (0, 0),
    (0, 1),
    (0, 2),
    (1, 0),
    (1, 1),
    (1, 2),
    (2, 0),
    (2, 1),
    (2, 2),
];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::conv::forward::conv_forward;
    use crate::kernels::conv::geometry::ConvGeometry;
    use crate::kernels::test_support::{assert_matches, values};

    /// The whole convolution on slices, as the burn-flex operation composes it: the partial maps
    /// (with [`partial_kernel`]'s kernel), then [`combine`].
    fn concatenation_volume_conv3d(
        s: &VolumeConvShape,
        left: &[f32],
        right: &[f32],
        weight: &[f32],
    ) -> Vec<f32> {
        assert_eq!(left.len(), s.features_len(), "left features size");
        assert_eq!(right.len(), s.features_len(), "right features size");
        assert_eq!(weight.len(), s.weight_len(), "weight size");
        let geometry = ConvGeometry {
            batch: s.batch,
            in_channels: s.channels,
            out_channels: 9 * s.out_channels,
            input: [1, s.height, s.width],
            output: [1, s.height, s.width],
            kernel: [1, 3, 1],
            stride: [1, 1, 1],
            padding: [0, 1, 0],
            dilation: [1, 1, 1],
        };
        let p = conv_forward(&geometry, left, &partial_kernel(s, weight, 0));
        let q = conv_forward(&geometry, right, &partial_kernel(s, weight, 1));
        combine(s, &p, &q)
    }

    /// The `[9 * out, channels, 3, 1]` kernel of one half's partial maps (the burn-flex
    /// operation builds it with Burn's operations on the weight, so that autodiff carries its
    /// gradient) (`half` 0: left, 1:
    /// right), output channels ordered `(kd, kx, out)`: `kernel[(kd * 3 + kx) * out + o, c, ky] =
    /// weight[o, half * channels + c, kd, ky, kx]`. Convolved with that half's features (padding
    /// 1 along `y` only), it gives the maps `P[kd, kx]` (or `Q`), unshifted along `x`.
    fn partial_kernel(s: &VolumeConvShape, weight: &[f32], half: usize) -> Vec<f32> {
        let (c, o) = (s.channels, s.out_channels);
        let mut kernel = vec![0.0f32; 9 * o * c * 3];
        for kd in 0..3 {
            for kx in 0..3 {
                for oc in 0..o {
                    for ci in 0..c {
                        for ky in 0..3 {
                            let src = (((oc * 2 * c + half * c + ci) * 3 + kd) * 3 + ky) * 3 + kx;
                            let dst = (((kd * 3 + kx) * o + oc) * c + ci) * 3 + ky;
                            kernel[dst] = weight[src];
                        }
                    }
                }
            }
        }
        kernel
    }

    /// The concatenation volume, built explicitly: `[batch, 2C, levels, height, width]`.
    fn volume(s: &VolumeConvShape, l: &[f32], r: &[f32]) -> Vec<f32> {
        let (c, h, w, levels) = (s.channels, s.height, s.width, s.levels);
        let mut v = vec![0.0f32; s.batch * 2 * c * levels * h * w];
        for n in 0..s.batch {
            for ch in 0..2 * c {
                for d in 0..levels {
                    for y in 0..h {
                        for x in d..w {
                            let src = |ci: usize, xi: usize| ((n * c + ci) * h + y) * w + xi;
                            v[((((n * 2 * c + ch) * levels) + d) * h + y) * w + x] = if ch < c {
                                l[src(ch, x)]
                            } else {
                                r[src(ch - c, x - d)]
                            };
                        }
                    }
                }
            }
        }
        v
    }

    /// A dense 3x3x3 convolution with padding 1 of `v`, in f64.
    fn naive_conv3d(s: &VolumeConvShape, v: &[f32], weight: &[f32]) -> Vec<f32> {
        let (cin, h, w, levels) = (2 * s.channels, s.height, s.width, s.levels);
        let at = |n: usize, ch: usize, d: isize, y: isize, x: isize| -> f64 {
            if d < 0 || y < 0 || x < 0 || d >= levels as isize || y >= h as isize || x >= w as isize
            {
                return 0.0;
            }
            let i = (((n * cin + ch) * levels + d as usize) * h + y as usize) * w + x as usize;
            v[i] as f64
        };
        let mut out = vec![0.0f32; s.output_len()];
        for n in 0..s.batch {
            for o in 0..s.out_channels {
                for d in 0..levels {
                    for y in 0..h {
                        for x in 0..w {
                            let mut sum = 0.0f64;
                            for ch in 0..cin {
                                for k in 0..27 {
                                    let (kd, ky, kx) = (k / 9, (k / 3) % 3, k % 3);
                                    sum += weight[(o * cin + ch) * 27 + k] as f64
                                        * at(
                                            n,
                                            ch,
                                            (d + kd) as isize - 1,
                                            (y + ky) as isize - 1,
                                            (x + kx) as isize - 1,
                                        );
                                }
                            }
                            out[(((n * s.out_channels + o) * levels + d) * h + y) * w + x] =
                                sum as f32;
                        }
                    }
                }
            }
        }
        out
    }

    fn check(s: VolumeConvShape) {
        let (l, r) = (values(s.features_len(), 1), values(s.features_len(), 2));
        let weight = values(s.weight_len(), 3);
        let expected = naive_conv3d(&s, &volume(&s, &l, &r), &weight);
        let got = concatenation_volume_conv3d(&s, &l, &r, &weight);
        assert_matches(&format!("{s:?}"), &got, &expected);
    }

    /// `combine_backward` is the adjoint of `combine`: `<combine(p, q), g> = <p, dp> + <q, dq>`
    /// for random maps and gradients, and each of its values is a sum of output gradients.
    #[test]
    fn the_combine_backward_is_the_adjoint_of_combine() {
        for s in [
            shape(1, 2, 3, 7, 4, 2),
            shape(2, 1, 2, 4, 6, 3),
            shape(1, 1, 1, 1, 1, 1),
        ] {
            let maps = s.batch * 9 * s.out_channels * s.height * s.width;
            let (p, q) = (values(maps, 4), values(maps, 5));
            let g = values(s.output_len(), 6);
            let out = combine(&s, &p, &q);
            let (dp, dq) = combine_backward(&s, &g);
            let dot = |a: &[f32], b: &[f32]| {
                a.iter()
                    .zip(b)
                    .map(|(x, y)| *x as f64 * *y as f64)
                    .sum::<f64>()
            };
            let lhs = dot(&out, &g);
            let rhs = dot(&p, &dp) + dot(&q, &dq);
            assert!(
                (lhs - rhs).abs() <= 1e-4 * (1.0 + lhs.abs()),
                "{s:?}: {lhs} vs {rhs}"
            );
        }
    }

    fn shape(
        batch: usize,
        channels: usize,
        height: usize,
        width: usize,
        levels: usize,
        out_channels: usize,
    ) -> VolumeConvShape {
        VolumeConvShape {
            batch,
            channels,
            height,
            width,
            levels,
            out_channels,
        }
    }

    #[test]
    fn equals_the_dense_convolution_of_the_built_volume() {
        check(shape(1, 3, 4, 9, 5, 2));
        check(shape(2, 2, 3, 7, 4, 3));
        // As many levels as columns, and more: the last levels are zero but for the halo
        // of the level before them.
        check(shape(1, 2, 2, 4, 4, 2));
        check(shape(1, 1, 3, 3, 6, 1));
        // One level: the depth axis is all padding but the middle tap.
        check(shape(1, 2, 3, 5, 1, 2));
        // One column.
        check(shape(1, 2, 3, 1, 3, 2));
    }
}
