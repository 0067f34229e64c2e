//! Spatial attention of the residual module (Section III-C).

use burn::module::Module;
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor};

use super::conv::ConvBn;
use super::layers::{Conv2d, ConvSpec, relu};

/// Conv1x1(10, 16) + BN + ReLU, Conv3x3(16, 16) + BN + ReLU, Conv1x1(16, 1), Sigmoid; no
/// biases (`attention.attention_value.{0,1,3,4,6}` in PyTorch).
#[derive(Module, Debug)]
pub struct SpatialAttention {
    /// 1x1 convolution + BN.
    pub reduce: ConvBn,
    /// 3x3 convolution + BN.
    pub mix: ConvBn,
    /// 1x1 projection to one channel.
    pub project: Conv2d,
}

impl SpatialAttention {
    /// Attention over a query of `query_channels` channels (10 in EDNet).
    pub fn new(query_channels: usize, device: &Device) -> Self {
        SpatialAttention {
            reduce: ConvBn::new(query_channels, 16, 1, 1, device),
            mix: ConvBn::new(16, 16, 3, 1, device),
            project: ConvSpec::new(16, 1, 1).without_bias().init(device),
        }
    }

    /// `[N, 10, H, W] -> [N, 1, H, W]`, values in (0, 1).
    pub fn forward(&self, query: Tensor<4>) -> Tensor<4> {
        let x = relu(self.reduce.forward(query));
        let x = relu(self.mix.forward(x));
        sigmoid(self.project.forward(x))
    }
}
