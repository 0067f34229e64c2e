//! One optimisation step: batch to tensors, multi-scale forward, loss, backward, Adam.

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use ednet_data::loader::Batch;
use ednet_model::EdNet;

use crate::loss::{MaskedTarget, ScaleWeights, multiscale_loss};

/// Why a step could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum StepError {
    /// A batch without ground truth cannot be trained on.
    #[error("batch {index} ({names}) has no ground truth")]
    NoGroundTruth {
        /// Batch index in its epoch.
        index: usize,
        /// Sample names.
        names: String,
    },
    /// The loss is NaN or infinite: the parameters were not updated.
    #[error(
        "non-finite loss {loss} at batch {index} ({names}); the parameters were left unchanged"
    )]
    NonFiniteLoss {
        /// The loss value.
        loss: f64,
        /// Batch index in its epoch.
        index: usize,
        /// Sample names.
        names: String,
    },
}

/// Adam with PyTorch's defaults (beta1 0.9, beta2 0.999, eps 1e-8), as the paper trains.
pub fn adam(beta1: f32, beta2: f32) -> ModuleOptimizer {
    AdamConfig::new()
        .with_beta_1(beta1)
        .with_beta_2(beta2)
        .with_epsilon(1e-8)
        .init()
}

/// The left and right views of a batch as `[N, 3, H, W]` tensors.
pub fn batch_views(batch: &Batch, device: &Device) -> (Tensor<4>, Tensor<4>) {
    let shape = [batch.len(), 3, batch.height, batch.width];
    (
        Tensor::from_data(TensorData::new(batch.left.clone(), shape), device),
        Tensor::from_data(TensorData::new(batch.right.clone(), shape), device),
    )
}

/// Takes one step on `batch` at learning rate `lr`. Returns the model (unchanged when the
/// step fails) and the loss.
pub fn train_step(
    model: EdNet,
    optimizer: &mut ModuleOptimizer,
    batch: &Batch,
    weights: ScaleWeights,
    max_disp: f32,
    lr: f64,
    device: &Device,
) -> (EdNet, Result<f64, StepError>) {
    let names = || batch.names.join(", ");
    let Some(gt) = &batch.disparity else {
        return (
            model,
            Err(StepError::NoGroundTruth {
                index: batch.index,
                names: names(),
            }),
        );
    };
    let target = MaskedTarget::new(
        gt,
        [batch.len(), batch.height, batch.width],
        max_disp,
        device,
    );
    let (left, right) = batch_views(batch, device);
    let out = model.forward_multiscale(left, right);
    let loss = multiscale_loss(
        [out.full, out.half, out.quarter, out.eighth],
        &target,
        weights,
    );
    let value = f64::from(loss.clone().into_scalar::<f32>());
    if !value.is_finite() {
        return (
            model,
            Err(StepError::NonFiniteLoss {
                loss: value,
                index: batch.index,
                names: names(),
            }),
        );
    }
    let grads = GradientsParams::from_grads(loss.backward(), &model);
    let model = optimizer.step(lr, model, grads);
    (model, Ok(value))
}
