//! Initialisation as the reference implementation does it: Kaiming-normal (fan-in, gain
//! sqrt 2) for every 2-D (transposed) convolution, zero biases.

use burn::module::Param;
use burn::nn::Initializer;
use burn::tensor::{Device, Tensor};

/// Kaiming-normal initialiser for a layer with the given fan-in (`std = sqrt(2 / fan_in)`).
pub fn kaiming_normal(fan_in: usize) -> Initializer {
    Initializer::Normal {
        mean: 0.0,
        std: (2.0 / fan_in as f64).sqrt(),
    }
}

/// A zero bias of `channels` values.
pub fn zero_bias(channels: usize, device: &Device) -> Param<Tensor<1>> {
    Param::from_tensor(Tensor::zeros([channels], device))
}
