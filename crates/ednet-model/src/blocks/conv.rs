//! The convolution blocks of the architecture: `conv`, `upconv`, `iconv`, and the no-bias
//! convolution + BN pairs of the residual modules.

use burn::module::Module;
use burn::tensor::{Device, Tensor};

use super::batch_norm::{BatchNorm, BatchNormConfig};
use super::layers::{Conv2d, ConvSpec, ConvTranspose2d, ConvTransposeSpec, leaky_relu};

/// `conv(in, out, k, s)`: Conv2d (bias, padding (k-1)/2) + LeakyReLU(0.1).
#[derive(Module, Debug)]
pub struct ConvLeaky {
    /// The convolution.
    pub conv: Conv2d,
}

impl ConvLeaky {
    /// A `k x k` convolution with stride `s`.
    pub fn new(
        in_channels: usize,
        out_channels: usize,
        kernel: usize,
        stride: usize,
        device: &Device,
    ) -> Self {
        ConvLeaky {
            conv: ConvSpec::new(in_channels, out_channels, kernel)
                .with_stride(stride)
                .init(device),
        }
    }

    /// `[N, in, H, W] -> [N, out, H / s, W / s]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        leaky_relu(self.conv.forward(x))
    }
}

/// `upconv(in, out)`: ConvTranspose2d(k4, s2, p1, no bias) + LeakyReLU(0.1).
#[derive(Module, Debug)]
pub struct UpConv {
    /// The transposed convolution.
    pub conv: ConvTranspose2d,
}

impl UpConv {
    /// A x2 upsampling layer.
    pub fn new(in_channels: usize, out_channels: usize, device: &Device) -> Self {
        UpConv {
            conv: ConvTransposeSpec {
                in_channels,
                out_channels,
                kernel: 4,
                stride: 2,
                padding: 1,
                output_padding: 0,
                bias: false,
            }
            .init(device),
        }
    }

    /// `[N, in, H, W] -> [N, out, 2H, 2W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        leaky_relu(self.conv.forward(x))
    }
}

/// `iconv(in, out)`: ConvTranspose2d(k3, s1, p1, bias), a 3x3 "same" layer kept transposed
/// so that PyTorch weights load unchanged.
pub fn iconv(in_channels: usize, out_channels: usize, device: &Device) -> ConvTranspose2d {
    ConvTransposeSpec {
        in_channels,
        out_channels,
        kernel: 3,
        stride: 1,
        padding: 1,
        output_padding: 0,
        bias: true,
    }
    .init(device)
}

/// A no-bias Conv2d followed by BN (the `convK.0` / `convK.1` pairs of the hourglass and
/// the attention branch).
#[derive(Module, Debug)]
pub struct ConvBn {
    /// The convolution (no bias).
    pub conv: Conv2d,
    /// The batch normalisation.
    pub bn: BatchNorm,
}

impl ConvBn {
    /// A `k x k` convolution with stride `s` and padding `(k-1)/2`, then BN.
    pub fn new(
        in_channels: usize,
        out_channels: usize,
        kernel: usize,
        stride: usize,
        device: &Device,
    ) -> Self {
        ConvBn {
            conv: ConvSpec::new(in_channels, out_channels, kernel)
                .with_stride(stride)
                .without_bias()
                .init(device),
            bn: BatchNormConfig::new(out_channels).init(device),
        }
    }

    /// Convolution then BN (no activation).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.bn.forward(self.conv.forward(x))
    }
}

/// A no-bias transposed convolution followed by BN (the hourglass's x2 upsampling).
#[derive(Module, Debug)]
pub struct ConvTransposeBn {
    /// ConvTranspose2d(k3, s2, p1, output padding 1, no bias).
    pub conv: ConvTranspose2d,
    /// The batch normalisation.
    pub bn: BatchNorm,
}

impl ConvTransposeBn {
    /// A x2 upsampling 3x3 transposed convolution, then BN.
    pub fn new(in_channels: usize, out_channels: usize, device: &Device) -> Self {
        ConvTransposeBn {
            conv: ConvTransposeSpec {
                in_channels,
                out_channels,
                kernel: 3,
                stride: 2,
                padding: 1,
                output_padding: 1,
                bias: false,
            }
            .init(device),
            bn: BatchNormConfig::new(out_channels).init(device),
        }
    }

    /// `[N, in, H, W] -> [N, out, 2H, 2W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.bn.forward(self.conv.forward(x))
    }
}
