//! The convolution helpers of the architecture: `conv`, `upconv`, `iconv`, and the
//! no-bias convolution + BN pairs of the residual modules.

use crate::kernels;
use crate::kernels::leaky_relu;
use burn::module::Module;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::tensor::{Device, Tensor};

use super::batch_norm::{BatchNorm, BatchNormConfig};
use super::init::{kaiming_normal, zero_bias};

/// Slope of every LeakyReLU of EDNet.
pub const LEAKY_SLOPE: f64 = 0.1;

/// A Conv2d with "same" padding `(k - 1) / 2`, Kaiming-normal weights and (optionally) a
/// zero bias.
pub fn conv2d(
    in_channels: usize,
    out_channels: usize,
    kernel: usize,
    stride: usize,
    bias: bool,
    device: &Device,
) -> Conv2d {
    let pad = (kernel - 1) / 2;
    let mut conv = Conv2dConfig::new([in_channels, out_channels], [kernel, kernel])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
        .with_bias(bias)
        .with_initializer(kaiming_normal(in_channels * kernel * kernel))
        .init(device);
    if bias {
        conv.bias = Some(zero_bias(out_channels, device));
    }
    conv
}

/// A ConvTranspose2d (weight `[in, out, k, k]`, as PyTorch stores it) with Kaiming-normal
/// weights (PyTorch's fan-in of a transposed weight: `out * k * k`) and optional zero bias.
pub fn conv_transpose2d(
    [in_channels, out_channels]: [usize; 2],
    kernel: usize,
    stride: usize,
    padding: usize,
    output_padding: usize,
    bias: bool,
    device: &Device,
) -> ConvTranspose2d {
    let mut conv = ConvTranspose2dConfig::new([in_channels, out_channels], [kernel, kernel])
        .with_stride([stride, stride])
        .with_padding([padding, padding])
        .with_padding_out([output_padding, output_padding])
        .with_bias(bias)
        .with_initializer(kaiming_normal(out_channels * kernel * kernel))
        .init(device);
    if bias {
        conv.bias = Some(zero_bias(out_channels, device));
    }
    conv
}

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
            conv: conv2d(in_channels, out_channels, kernel, stride, true, device),
        }
    }

    /// `[N, in, H, W] -> [N, out, H / s, W / s]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        leaky_relu(kernels::conv2d(&self.conv, x), LEAKY_SLOPE)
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
            conv: conv_transpose2d([in_channels, out_channels], 4, 2, 1, 0, false, device),
        }
    }

    /// `[N, in, H, W] -> [N, out, 2H, 2W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        leaky_relu(kernels::conv_transpose2d(&self.conv, x), LEAKY_SLOPE)
    }
}

/// `iconv(in, out)`: ConvTranspose2d(k3, s1, p1, bias), a 3x3 "same" layer kept transposed
/// so that PyTorch weights load unchanged.
pub fn iconv(in_channels: usize, out_channels: usize, device: &Device) -> ConvTranspose2d {
    conv_transpose2d([in_channels, out_channels], 3, 1, 1, 0, true, device)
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
            conv: conv2d(in_channels, out_channels, kernel, stride, false, device),
            bn: BatchNormConfig::new(out_channels).init(device),
        }
    }

    /// Convolution then BN (no activation).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.bn.forward(kernels::conv2d(&self.conv, x))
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
            conv: conv_transpose2d([in_channels, out_channels], 3, 2, 1, 1, false, device),
            bn: BatchNormConfig::new(out_channels).init(device),
        }
    }

    /// `[N, in, H, W] -> [N, out, 2H, 2W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.bn.forward(kernels::conv_transpose2d(&self.conv, x))
    }
}
