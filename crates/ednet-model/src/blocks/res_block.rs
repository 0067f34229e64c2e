//! `ResBlock(in, out, stride)`: the residual block of the encoder and the aggregation.

use burn::module::Module;
use burn::tensor::{Device, Tensor};

use super::batch_norm::{BatchNorm, BatchNormConfig};
use super::layers::{Conv2d, ConvSpec, relu};

/// The projection shortcut: Conv2d 1x1 (stride, bias) + BN (`shortcut.0`, `shortcut.1`).
#[derive(Module, Debug)]
pub struct Shortcut {
    /// 1x1 convolution with bias.
    pub conv: Conv2d,
    /// Batch normalisation.
    pub bn: BatchNorm,
}

/// Conv3x3(stride) + BN + ReLU, Conv3x3 + BN, plus the shortcut, then ReLU.
#[derive(Module, Debug)]
pub struct ResBlock {
    /// First 3x3 convolution (stride, bias).
    pub conv1: Conv2d,
    /// BN after `conv1`.
    pub bn1: BatchNorm,
    /// Second 3x3 convolution (bias).
    pub conv2: Conv2d,
    /// BN after `conv2`.
    pub bn2: BatchNorm,
    /// Projection when the stride or the width changes; identity otherwise.
    pub shortcut: Option<Shortcut>,
}

impl ResBlock {
    /// A block from `in_channels` to `out_channels` with the given stride.
    pub fn new(in_channels: usize, out_channels: usize, stride: usize, device: &Device) -> Self {
        let shortcut = (stride != 1 || in_channels != out_channels).then(|| Shortcut {
            conv: ConvSpec::new(in_channels, out_channels, 1)
                .with_stride(stride)
                .init(device),
            bn: BatchNormConfig::new(out_channels).init(device),
        });
        ResBlock {
            conv1: ConvSpec::new(in_channels, out_channels, 3)
                .with_stride(stride)
                .init(device),
            bn1: BatchNormConfig::new(out_channels).init(device),
            conv2: ConvSpec::new(out_channels, out_channels, 3).init(device),
            bn2: BatchNormConfig::new(out_channels).init(device),
            shortcut,
        }
    }

    /// `[N, in, H, W] -> [N, out, H / stride, W / stride]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let main = relu(self.bn1.forward(self.conv1.forward(x.clone())));
        let main = self.bn2.forward(self.conv2.forward(main));
        let skip = match &self.shortcut {
            Some(s) => s.bn.forward(s.conv.forward(x)),
            None => x,
        };
        relu(main + skip)
    }
}
