//! Batch normalisation with PyTorch's semantics.
//!
//! Burn's own `BatchNorm` updates the running variance with the biased batch variance;
//! PyTorch uses the unbiased one. This layer normalises with the biased variance and updates
//! `running_var` with the unbiased one (`momentum` 0.1: `running = 0.9 running + 0.1 batch`),
//! so that checkpoints imported from PyTorch and trained further behave the same. Its fields
//! carry PyTorch's names (`weight`, `bias`, `running_mean`, `running_var`).
//!
//! Each training-mode forward applies `running = (1 - momentum) running + momentum batch`
//! once, to the value the previous forward left, whichever thread runs it
//! ([`RunningStat`]).

use burn::config::Config;
use burn::module::{Flag, Module, Param};
use burn::tensor::{Device, Tensor};

use super::running_stat::RunningStat;

/// Configuration of a [`BatchNorm`].
#[derive(Config, Debug)]
pub struct BatchNormConfig {
    /// Number of channels (axis 1 of the input).
    pub num_features: usize,
    /// Added to the variance for numerical stability.
    #[config(default = 1e-5)]
    pub epsilon: f64,
    /// Weight of the batch statistic in the running averages.
    #[config(default = 0.1)]
    pub momentum: f64,
}

/// Batch normalisation over axis 1 of a tensor of any rank >= 2 (2-D and 3-D convolutions).
#[derive(Module, Debug)]
pub struct BatchNorm {
    /// Scale (PyTorch `weight`, Burn's `gamma`).
    pub weight: Param<Tensor<1>>,
    /// Shift (PyTorch `bias`, Burn's `beta`).
    pub bias: Param<Tensor<1>>,
    /// Running mean of the batch means.
    pub running_mean: RunningStat,
    /// Running mean of the unbiased batch variances.
    pub running_var: RunningStat,
    /// Whether the layer uses batch statistics on an autodiff device (off after `valid()`).
    pub training: Param<Flag>,
    /// Momentum of the running averages.
    pub momentum: f64,
    /// Epsilon.
    pub epsilon: f64,
}

impl BatchNormConfig {
    /// A layer with weight 1, bias 0, running mean 0 and running variance 1.
    pub fn init(&self, device: &Device) -> BatchNorm {
        let n = self.num_features;
        BatchNorm {
            weight: Param::from_tensor(Tensor::ones([n], device)),
            bias: Param::from_tensor(Tensor::zeros([n], device)),
            running_mean: RunningStat::new(Tensor::zeros([n], device)),
            running_var: RunningStat::new(Tensor::ones([n], device)),
            training: Param::from_bool(true),
            momentum: self.momentum,
            epsilon: self.epsilon,
        }
    }
}

impl BatchNorm {
    /// Normalises `input` (`[N, C, ...]`): with batch statistics (updating the running ones)
    /// when training on an autodiff device, with the running statistics otherwise.
    pub fn forward<const D: usize>(&self, input: Tensor<D>) -> Tensor<D> {
        let device = input.device();
        if !(device.is_autodiff() && self.training.is_enabled()) {
            return ednet_backend::kernels::batch_norm(
                input,
                self.weight.val(),
                self.bias.val(),
                self.running_mean.value().to_device(&device),
                self.running_var.value().to_device(&device),
                self.epsilon,
            );
        }
        let dims = input.dims();
        let per_channel = dims.iter().product::<usize>() / dims[1];
        let result = ednet_backend::kernels::batch_norm_train(
            input,
            self.weight.val(),
            self.bias.val(),
            self.epsilon,
        );
        let unbiased = if per_channel > 1 {
            per_channel as f64 / (per_channel - 1) as f64
        } else {
            1.0
        };
        let m = self.momentum;
        let blend = |running: Tensor<1>, batch: Tensor<1>| {
            running
                .to_device(&device)
                .mul_scalar(1.0 - m)
                .add(batch.detach().mul_scalar(m))
                .detach()
        };
        self.running_mean.update(|r| blend(r, result.mean));
        self.running_var
            .update(|r| blend(r, result.variance.mul_scalar(unbiased)));
        result.output
    }
}
