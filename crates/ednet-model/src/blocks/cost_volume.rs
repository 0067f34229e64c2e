//! The two cost volumes of Section III-B, built at 1/8 resolution from the conv3 features,
//! and the 3-D aggregation that squeezes the concatenation volume.
//!
//! Disparity convention: a left pixel at column `x` matches the right pixel at `x - d`.

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use ednet_backend::kernels;

use super::batch_norm::{BatchNorm, BatchNormConfig};
use super::layers::{Conv3d, Conv3dSpec, relu};

/// Zeros in columns `x < d`, and in columns `x >= d` the `w - d` columns of `t` that start
/// at column `from` (`from = 0`: shift right by `d`; `from = d`: keep in place).
fn zero_fill_left(t: Tensor<4>, d: usize, from: usize) -> Tensor<4> {
    if d == 0 {
        return t;
    }
    let [n, c, h, w] = t.dims();
    let zeros = Tensor::zeros([n, c, h, d.min(w)], &t.device());
    if d >= w {
        return zeros;
    }
    Tensor::cat(vec![zeros, t.narrow(3, from, w - d)], 3)
}

/// `out[.., x] = t[.., x - d]` for `x >= d`, 0 for `x < d`.
fn shift_right(t: Tensor<4>, d: usize) -> Tensor<4> {
    zero_fill_left(t, d, 0)
}

/// `t` with columns `x < d` set to zero.
fn zero_left_columns(t: Tensor<4>, d: usize) -> Tensor<4> {
    zero_fill_left(t, d, d)
}

/// Correlation volume: `corr[n, d, y, x] = mean_c(left[n, c, y, x] * right[n, c, y, x - d])`
/// for `x >= d`, 0 for `x < d`, `d = 0 .. levels - 1`.
///
/// `[N, C, H, W] x 2 -> [N, levels, H, W]`. One operation with its own backward on burn-flex
/// ([`kernels::correlation_volume`]); built from Burn's operations elsewhere.
pub fn correlation_volume(left: Tensor<4>, right: Tensor<4>, levels: usize) -> Tensor<4> {
    match kernels::correlation_volume(left, right, levels) {
        Ok(volume) => volume,
        Err((left, right)) => correlation_from_tensor_ops(left, right, levels),
    }
}

/// [`correlation_volume`] from Burn's tensor operations: a shifted copy, a product and a
/// channel mean per level.
fn correlation_from_tensor_ops(left: Tensor<4>, right: Tensor<4>, levels: usize) -> Tensor<4> {
    let slices = (0..levels)
        .map(|d| (left.clone() * shift_right(right.clone(), d)).mean_dim(1))
        .collect();
    Tensor::cat(slices, 1)
}

/// Concatenation volume: `V[:, :C, d, :, x] = left[.., x]` and `V[:, C:, d, :, x] =
/// right[.., x - d]` for `x >= d`, both halves zero for `x < d`.
///
/// `[N, C, H, W] x 2 -> [N, 2C, levels, H, W]`.
pub fn concatenation_volume(left: Tensor<4>, right: Tensor<4>, levels: usize) -> Tensor<5> {
    let slices = (0..levels)
        .map(|d| {
            Tensor::cat(
                vec![
                    zero_left_columns(left.clone(), d),
                    shift_right(right.clone(), d),
                ],
                1,
            )
        })
        .collect();
    Tensor::stack(slices, 2)
}

/// A no-bias Conv3d(k3, p1) followed by BN3d (`conv3d.0.*` / `conv3d.2.*`).
#[derive(Module, Debug)]
pub struct Conv3dBn {
    /// The 3-D convolution (no bias, framework-default uniform initialisation).
    pub conv: Conv3d,
    /// The batch normalisation over the channel axis of a 5-D tensor.
    pub bn: BatchNorm,
}

impl Conv3dBn {
    /// Convolution, BN, ReLU.
    pub fn forward(&self, v: Tensor<5>) -> Tensor<5> {
        self.normalise(self.conv.forward(v))
    }

    /// BN and ReLU of the convolution's output `y`.
    fn normalise(&self, y: Tensor<5>) -> Tensor<5> {
        relu(self.bn.forward(y))
    }

    /// [`Self::forward`] of the concatenation volume of `left` and `right`: on burn-flex
    /// without building the volume
    /// ([`ednet_backend::kernels::concatenation_volume_conv3d`]), which gives the same
    /// output to f32 rounding.
    fn forward_concatenation(&self, left: Tensor<4>, right: Tensor<4>, levels: usize) -> Tensor<5> {
        let (left, right) = if self.conv.bias.is_none() && self.conv.padding == [1, 1, 1] {
            let weight = self.conv.weight.val();
            match kernels::concatenation_volume_conv3d(left, right, &weight, levels) {
                Ok(y) => return self.normalise(y),
                Err(inputs) => inputs,
            }
        } else {
            (left, right)
        };
        self.forward(concatenation_volume(left, right, levels))
    }

    fn new(in_channels: usize, out_channels: usize, device: &Device) -> Self {
        Conv3dBn {
            conv: conv3d_k3(in_channels, out_channels, device),
            bn: BatchNormConfig::new(out_channels).init(device),
        }
    }
}

fn conv3d_k3(in_channels: usize, out_channels: usize, device: &Device) -> Conv3d {
    Conv3dSpec {
        in_channels,
        out_channels,
    }
    .init(device)
}

/// The squeezed concatenation volume's aggregation: Conv3d(2C, 32) + BN + ReLU,
/// Conv3d(32, 32) + BN + ReLU, Conv3d(32, 1), channel axis squeezed.
#[derive(Module, Debug)]
pub struct SqueezedConcatenation {
    /// First 3-D convolution + BN (`conv3d.0`).
    pub block1: Conv3dBn,
    /// Second 3-D convolution + BN (`conv3d.2`).
    pub block2: Conv3dBn,
    /// Final 3-D convolution to one channel (`conv3d.4`).
    pub project: Conv3d,
}

impl SqueezedConcatenation {
    /// The aggregation of a volume with `in_channels` channels (64 in EDNet).
    pub fn new(in_channels: usize, device: &Device) -> Self {
        SqueezedConcatenation {
            block1: Conv3dBn::new(in_channels, 32, device),
            block2: Conv3dBn::new(32, 32, device),
            project: conv3d_k3(32, 1, device),
        }
    }

    /// Builds the concatenation volume of the compressed features and squeezes it:
    /// `[N, C, H, W] x 2 -> [N, levels, H, W]`.
    pub fn forward(&self, left: Tensor<4>, right: Tensor<4>, levels: usize) -> Tensor<4> {
        let v = self.block1.forward_concatenation(left, right, levels);
        let v = self.block2.forward(v);
        self.project.forward(v).squeeze_dim(1)
    }
}
