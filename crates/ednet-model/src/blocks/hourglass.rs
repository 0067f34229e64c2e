//! The hourglass of the residual modules (PSMNet-style, 2-D, no biases).

use burn::module::Module;
use burn::tensor::{Device, Tensor};

use super::conv::{ConvBn, ConvTransposeBn};
use super::layers::{Conv2d, ConvSpec, relu};

/// Width `P` of the hourglass.
pub const HOURGLASS_WIDTH: usize = 32;

/// c1..c6 and the 1x1 output of the hourglass; the field names are PyTorch's.
#[derive(Module, Debug)]
pub struct Hourglass {
    /// Conv3x3(C+10, P, s2) + BN (`2P` wide in the normal module).
    pub conv1: ConvBn,
    /// Conv3x3(P, 2P) + BN (input `2P` in the normal module).
    pub conv2: ConvBn,
    /// Conv3x3(2P, 4P, s2) + BN.
    pub conv3: ConvBn,
    /// Conv3x3(4P, 4P) + BN.
    pub conv4: ConvBn,
    /// ConvT3x3(4P, 2P, s2) + BN.
    pub conv5: ConvTransposeBn,
    /// ConvT3x3(2P, P, s2) + BN.
    pub conv6: ConvTransposeBn,
    /// Conv1x1(C+10, P): skip from the input to c6.
    pub redir1: Conv2d,
    /// Conv1x1(2P, 2P): skip from c2 to c5.
    pub redir2: Conv2d,
    /// Conv1x1(P, 1): the residual.
    pub res: Conv2d,
}

impl Hourglass {
    /// An hourglass over `in_channels` input channels whose first layer is `first_width`
    /// wide (`P` in the attention-based module, `2P` in the normal one).
    pub fn new(in_channels: usize, first_width: usize, device: &Device) -> Self {
        let p = HOURGLASS_WIDTH;
        Hourglass {
            conv1: ConvBn::new(in_channels, first_width, 3, 2, device),
            conv2: ConvBn::new(first_width, 2 * p, 3, 1, device),
            conv3: ConvBn::new(2 * p, 4 * p, 3, 2, device),
            conv4: ConvBn::new(4 * p, 4 * p, 3, 1, device),
            conv5: ConvTransposeBn::new(4 * p, 2 * p, device),
            conv6: ConvTransposeBn::new(2 * p, p, device),
            redir1: ConvSpec::new(in_channels, p, 1).without_bias().init(device),
            redir2: ConvSpec::new(2 * p, 2 * p, 1).without_bias().init(device),
            res: ConvSpec::new(p, 1, 1).without_bias().init(device),
        }
    }

    /// `[N, C+10, H, W] -> [N, 1, H, W]` (H and W multiples of 4).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let c1 = relu(self.conv1.forward(x.clone()));
        let c2 = relu(self.conv2.forward(c1));
        let c3 = relu(self.conv3.forward(c2.clone()));
        let c4 = relu(self.conv4.forward(c3));
        let c5 = relu(self.conv5.forward(c4) + self.redir2.forward(c2));
        let c6 = relu(self.conv6.forward(c5) + self.redir1.forward(x));
        self.res.forward(c6)
    }
}
