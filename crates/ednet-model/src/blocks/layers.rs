//! The layers of EDNet: 2-D, 3-D and transposed convolutions, and the rectifiers.
//!
//! Each layer has Burn's parameter names (`weight`, `bias`), so module paths, checkpoints and
//! the PyTorch key map are those of `burn::nn`'s layers. Their `forward` runs the fast
//! kernels of [`ednet_backend::kernels`] on burn-flex and Burn's own operation on every other
//! backend, so blocks just call `layer.forward(x)`.
//!
//! Layers are built from small specs ([`ConvSpec`], [`ConvTransposeSpec`], [`Conv3dSpec`]);
//! the 2-D ones are initialised as the reference implementation does (Kaiming-normal with
//! PyTorch's fan-in, zero biases), the 3-D ones with Burn's default initialiser.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2dConfig, Conv3dConfig, ConvTranspose2dConfig};
use burn::nn::{PaddingConfig2d, PaddingConfig3d};
use burn::tensor::ops::{ConvOptions, ConvTransposeOptions};
use burn::tensor::{Device, Tensor};
use ednet_backend::kernels;

use super::init::{kaiming_normal, zero_bias};

/// Slope of every LeakyReLU of EDNet.
pub const LEAKY_SLOPE: f64 = 0.1;

/// `max(x, 0)`.
pub fn relu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    kernels::relu(x)
}

/// LeakyReLU with EDNet's slope, [`LEAKY_SLOPE`].
pub fn leaky_relu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    kernels::leaky_relu(x, LEAKY_SLOPE)
}

/// A 2-D convolution (one group, symmetric padding).
#[derive(Module, Debug)]
pub struct Conv2d {
    /// `[out, in, k, k]`.
    pub weight: Param<Tensor<4>>,
    /// `[out]`, when the layer has a bias.
    pub bias: Option<Param<Tensor<1>>>,
    /// Stride (height, width).
    pub stride: [usize; 2],
    /// Zero padding on each side (height, width).
    pub padding: [usize; 2],
}

impl Conv2d {
    /// `[N, in, H, W] -> [N, out, H', W']`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let options = ConvOptions::new(self.stride, self.padding, [1, 1], 1);
        kernels::conv2d(x, self.weight.val(), bias(&self.bias), options)
    }
}

/// A 2-D transposed convolution (one group), weight `[in, out, k, k]` as PyTorch stores it.
#[derive(Module, Debug)]
pub struct ConvTranspose2d {
    /// `[in, out, k, k]`.
    pub weight: Param<Tensor<4>>,
    /// `[out]`, when the layer has a bias.
    pub bias: Option<Param<Tensor<1>>>,
    /// Stride (height, width).
    pub stride: [usize; 2],
    /// Padding removed from each side (height, width).
    pub padding: [usize; 2],
    /// Extra rows and columns added at the bottom and right.
    pub padding_out: [usize; 2],
}

impl ConvTranspose2d {
    /// `[N, in, H, W] -> [N, out, H', W']`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let options =
            ConvTransposeOptions::new(self.stride, self.padding, self.padding_out, [1, 1], 1);
        kernels::conv_transpose2d(x, self.weight.val(), bias(&self.bias), options)
    }
}

/// A 3-D convolution (one group, stride 1, symmetric padding).
#[derive(Module, Debug)]
pub struct Conv3d {
    /// `[out, in, k, k, k]`.
    pub weight: Param<Tensor<5>>,
    /// `[out]`, when the layer has a bias.
    pub bias: Option<Param<Tensor<1>>>,
    /// Zero padding on each side (depth, height, width).
    pub padding: [usize; 3],
}

impl Conv3d {
    /// `[N, in, D, H, W] -> [N, out, D', H', W']`.
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        let options = ConvOptions::new([1, 1, 1], self.padding, [1, 1, 1], 1);
        kernels::conv3d(x, self.weight.val(), bias(&self.bias), options)
    }
}

fn bias(bias: &Option<Param<Tensor<1>>>) -> Option<Tensor<1>> {
    bias.as_ref().map(|b| b.val())
}

/// How a [`Conv2d`] is built: a `k x k` kernel with "same" padding `(k - 1) / 2`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvSpec {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Kernel size.
    pub kernel: usize,
    /// Stride (1 by default).
    pub stride: usize,
    /// Whether the layer has a bias (yes by default).
    pub bias: bool,
}

impl ConvSpec {
    /// A stride-1 `kernel x kernel` convolution with a bias.
    pub fn new(in_channels: usize, out_channels: usize, kernel: usize) -> Self {
        ConvSpec {
            in_channels,
            out_channels,
            kernel,
            stride: 1,
            bias: true,
        }
    }

    /// The same with stride `stride`.
    pub fn with_stride(self, stride: usize) -> Self {
        ConvSpec { stride, ..self }
    }

    /// The same without a bias.
    pub fn without_bias(self) -> Self {
        ConvSpec {
            bias: false,
            ..self
        }
    }

    /// The layer, Kaiming-normal (fan-in `in * k * k`), zero bias.
    pub fn init(&self, device: &Device) -> Conv2d {
        let (k, pad) = (self.kernel, (self.kernel - 1) / 2);
        let burn = Conv2dConfig::new([self.in_channels, self.out_channels], [k, k])
            .with_stride([self.stride, self.stride])
            .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
            .with_bias(self.bias)
            .with_initializer(kaiming_normal(self.in_channels * k * k))
            .init(device);
        Conv2d {
            weight: burn.weight,
            bias: self.bias.then(|| zero_bias(self.out_channels, device)),
            stride: burn.stride,
            padding: [pad, pad],
        }
    }
}

/// How a [`ConvTranspose2d`] is built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvTransposeSpec {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Kernel size.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Padding removed from each side.
    pub padding: usize,
    /// Extra rows and columns at the bottom and right.
    pub output_padding: usize,
    /// Whether the layer has a bias.
    pub bias: bool,
}

impl ConvTransposeSpec {
    /// The layer, Kaiming-normal (PyTorch's fan-in of a transposed weight: `out * k * k`),
    /// zero bias.
    pub fn init(&self, device: &Device) -> ConvTranspose2d {
        let k = self.kernel;
        let burn = ConvTranspose2dConfig::new([self.in_channels, self.out_channels], [k, k])
            .with_stride([self.stride, self.stride])
            .with_padding([self.padding, self.padding])
            .with_padding_out([self.output_padding, self.output_padding])
            .with_bias(self.bias)
            .with_initializer(kaiming_normal(self.out_channels * k * k))
            .init(device);
        ConvTranspose2d {
            weight: burn.weight,
            bias: self.bias.then(|| zero_bias(self.out_channels, device)),
            stride: burn.stride,
            padding: burn.padding,
            padding_out: burn.padding_out,
        }
    }
}

/// How a [`Conv3d`] is built: a `3 x 3 x 3` kernel, padding 1, no bias, Burn's default
/// initialiser.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Conv3dSpec {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
}

impl Conv3dSpec {
    /// The layer.
    pub fn init(&self, device: &Device) -> Conv3d {
        let burn = Conv3dConfig::new([self.in_channels, self.out_channels], [3, 3, 3])
            .with_padding(PaddingConfig3d::Explicit(1, 1, 1))
            .with_bias(false)
            .init(device);
        Conv3d {
            weight: burn.weight,
            bias: burn.bias,
            padding: [1, 1, 1],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    fn close<const D: usize>(a: Tensor<D>, b: Tensor<D>) {
        let (a, b) = (a.into_data(), b.into_data());
        assert_eq!(a.shape(), b.shape());
        for (p, q) in a.iter::<f32>().zip(b.iter::<f32>()) {
            assert!((p - q).abs() <= 1e-5 * (1.0 + q.abs()), "{p} vs {q}");
        }
    }

    /// Our layers compute what `burn::nn`'s layers with the same weights compute, on the
    /// fast path (burn-flex) and on Burn's (ndarray).
    #[test]
    fn layers_equal_burns_layers_on_every_cpu_backend() {
        #[allow(deprecated)]
        for device in [Device::flex(), Device::ndarray()] {
            let x = Tensor::<4>::random([2, 4, 12, 10], Distribution::Default, &device);
            let ours = ConvSpec::new(4, 6, 3).with_stride(2).init(&device);
            let burns = burn::nn::conv::Conv2d {
                weight: ours.weight.clone(),
                bias: ours.bias.clone(),
                stride: [2, 2],
                kernel_size: [3, 3],
                dilation: [1, 1],
                groups: 1,
                padding: PaddingConfig2d::Explicit(1, 1, 1, 1),
            };
            close(ours.forward(x.clone()), burns.forward(x.clone()));

            let spec = ConvTransposeSpec {
                in_channels: 4,
                out_channels: 3,
                kernel: 3,
                stride: 2,
                padding: 1,
                output_padding: 1,
                bias: true,
            };
            let ours = spec.init(&device);
            let burns = burn::nn::conv::ConvTranspose2d {
                weight: ours.weight.clone(),
                bias: ours.bias.clone(),
                stride: [2, 2],
                kernel_size: [3, 3],
                dilation: [1, 1],
                groups: 1,
                padding: [1, 1],
                padding_out: [1, 1],
                channels: [4, 3],
            };
            close(ours.forward(x.clone()), burns.forward(x));

            let v = Tensor::<5>::random([1, 2, 4, 6, 5], Distribution::Default, &device);
            let ours = Conv3dSpec {
                in_channels: 2,
                out_channels: 3,
            }
            .init(&device);
            let burns = burn::nn::conv::Conv3d {
                weight: ours.weight.clone(),
                bias: None,
                stride: [1, 1, 1],
                kernel_size: [3, 3, 3],
                dilation: [1, 1, 1],
                groups: 1,
                padding: PaddingConfig3d::Explicit(1, 1, 1),
            };
            close(ours.forward(v.clone()), burns.forward(v));
        }
    }

    #[test]
    fn specs_give_same_padding_zero_biases_and_kaiming_scale() {
        let device = Device::flex();
        let conv = ConvSpec::new(16, 32, 7).with_stride(2).init(&device);
        assert_eq!((conv.stride, conv.padding), ([2, 2], [3, 3]));
        let bias = conv.bias.as_ref().unwrap().val();
        assert_eq!(bias.abs().max().into_scalar::<f32>(), 0.0);
        let w = conv.weight.val();
        let std = w
            .clone()
            .powf_scalar(2.0)
            .mean()
            .sqrt()
            .into_scalar::<f32>();
        let expected = (2.0f32 / (16.0 * 49.0)).sqrt();
        assert!((std / expected - 1.0).abs() < 0.05, "{std} vs {expected}");
        assert!(
            ConvSpec::new(3, 3, 1)
                .without_bias()
                .init(&device)
                .bias
                .is_none()
        );
    }
}
