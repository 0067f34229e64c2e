//! One optimisation step: batch to tensors, multi-scale forward, loss, backward, Adam.

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer, MultiGradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use ednet_data::loader::Batch;
use ednet_data::transforms::is_valid_disparity;
use ednet_model::EdNet;

use crate::loss::{MaskedTarget, ScaleWeights, multiscale_loss};
use crate::photometric::{PhotometricConstants, photometric_loss, unit_range};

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

/// The left and right views of a batch as `[N, 3, H, W]` tensors.
pub fn batch_views(batch: &Batch, device: &Device) -> (Tensor<4>, Tensor<4>) {
    let shape = [batch.len(), 3, batch.height, batch.width];
    (
        Tensor::from_data(TensorData::new(batch.left.clone(), shape), device),
        Tensor::from_data(TensorData::new(batch.right.clone(), shape), device),
    )
}

/// The training loss of `batch` on `model` (multi-scale forward, masked smooth-L1), scaled
/// by `share`, and its gradients; no backward when the loss is not finite. `None` when the
/// batch has no ground truth. The one loss-and-backward path of every step.
fn loss_and_gradients(
    model: &EdNet,
    batch: &Batch,
    weights: ScaleWeights,
    max_disp: f32,
    share: f64,
    device: &Device,
) -> Option<(f64, Option<GradientsParams>)> {
    let gt = batch.disparity.as_ref()?;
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
    let loss = if share == 1.0 { loss } else { loss * share };
    let value = f64::from(loss.clone().into_scalar::<f32>());
    let grads = value
        .is_finite()
        .then(|| GradientsParams::from_grads(loss.backward(), model));
    Some((value, grads))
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
    match loss_and_gradients(&model, batch, weights, max_disp, 1.0, device) {
        Some((value, Some(grads))) => (optimizer.step(lr, model, grads), Ok(value)),
        outcome => {
            let error = step_error(batch, outcome.map(|(value, _)| value));
            (model, Err(error))
        }
    }
}

/// Takes one step on `batch` with the photometric loss ([`crate::photometric`]): no ground
/// truth is read. Returns the model (unchanged when the loss is not finite) and the loss.
pub fn train_step_photometric(
    model: EdNet,
    optimizer: &mut ModuleOptimizer,
    batch: &Batch,
    weights: ScaleWeights,
    constants: &PhotometricConstants,
    lr: f64,
    device: &Device,
) -> (EdNet, Result<f64, StepError>) {
    let (left, right) = batch_views(batch, device);
    let (left_unit, right_unit) = (unit_range(left.clone()), unit_range(right.clone()));
    let out = model.forward_multiscale(left, right);
    let loss = photometric_loss(
        [out.full, out.half, out.quarter, out.eighth],
        &left_unit,
        &right_unit,
        weights,
        constants,
    );
    let value = f64::from(loss.clone().into_scalar::<f32>());
    if !value.is_finite() {
        return (model, Err(step_error(batch, Some(value))));
    }
    let grads = GradientsParams::from_grads(loss.backward(), &model);
    (optimizer.step(lr, model, grads), Ok(value))
}

/// The error of a step whose batch had no ground truth (`loss` `None`) or a non-finite loss.
fn step_error(batch: &Batch, loss: Option<f64>) -> StepError {
    let names = batch.names.join(", ");
    match loss {
        None => StepError::NoGroundTruth {
            index: batch.index,
            names,
        },
        Some(loss) => StepError::NonFiniteLoss {
            loss,
            index: batch.index,
            names,
        },
    }
}

/// The samples `range` of `batch` as a batch of their own.
fn sub_batch(batch: &Batch, range: std::ops::Range<usize>) -> Batch {
    let view = batch.height * batch.width * 3;
    let map = batch.height * batch.width;
    Batch {
        index: batch.index,
        names: batch.names[range.clone()].to_vec(),
        height: batch.height,
        width: batch.width,
        left: batch.left[range.start * view..range.end * view].to_vec(),
        right: batch.right[range.start * view..range.end * view].to_vec(),
        disparity: batch
            .disparity
            .as_ref()
            .map(|d| d[range.start * map..range.end * map].to_vec()),
    }
}

/// Splits `n` samples into `parts` contiguous ranges of sizes differing by at most one.
pub fn split_ranges(n: usize, parts: usize) -> Vec<std::ops::Range<usize>> {
    let parts = parts.clamp(1, n.max(1));
    let (base, extra) = (n / parts, n % parts);
    let mut start = 0;
    (0..parts)
        .map(|i| {
            let len = base + usize::from(i < extra);
            start += len;
            start - len..start
        })
        .collect()
}

/// The loss of `batch` and its gradients computed data-parallel: the batch is split across
/// `devices` (as PyTorch's DataParallel splits it across GPUs) and each part runs forward and
/// backward on its own replica of `model`, in its own thread. Each part's loss is weighted by
/// its share of the batch's valid pixels, so the summed loss, and the gradients that
/// [`MultiGradientsParams`] sums, are those of the whole batch. Batch normalisation uses each
/// part's own statistics, as unsynchronised batch norm in PyTorch does, and the running
/// statistics take the first part's update only, as PyTorch's DataParallel keeps those of
/// its first replica: the first part runs on `model` itself (which lives on `devices[0]`),
/// the others on replicas with statistics of their own, which are dropped. `None` when the
/// batch has no ground truth. When a part's loss is not finite the summed loss is not
/// either, and no part runs its backward.
pub fn data_parallel_gradients(
    model: &EdNet,
    batch: &Batch,
    weights: ScaleWeights,
    max_disp: f32,
    devices: &[Device],
) -> Option<(f64, MultiGradientsParams)> {
    let gt = batch.disparity.as_ref()?;
    let map = batch.height * batch.width;
    let valid = |r: &std::ops::Range<usize>| {
        gt[r.start * map..r.end * map]
            .iter()
            .filter(|&&g| is_valid_disparity(g, max_disp))
            .count()
    };
    let ranges = split_ranges(batch.len(), devices.len());
    let total: usize = ranges.iter().map(valid).sum();
    let run_part = |part: usize, range: &std::ops::Range<usize>, device: &Device| {
        let share = if total == 0 {
            1.0 / ranges.len() as f64
        } else {
            valid(range) as f64 / total as f64
        };
        let replica = if part == 0 {
            model.clone()
        } else {
            model.clone().fork(device)
        };
        let (value, grads) = loss_and_gradients(
            &replica,
            &sub_batch(batch, range.clone()),
            weights,
            max_disp,
            share,
            device,
        )
        .expect("every part has ground truth");
        (value, grads, device.clone())
    };
    // Distinct devices run concurrently, one thread each; parts that share a device (the
    // CPU) run one after another.
    let distinct = devices
        .iter()
        .enumerate()
        .all(|(i, d)| devices[..i].iter().all(|e| e != d));
    let parts: Vec<(f64, Option<GradientsParams>, Device)> = if distinct {
        std::thread::scope(|scope| {
            let handles: Vec<_> = ranges
                .iter()
                .zip(devices)
                .enumerate()
                .map(|(part, (range, device))| scope.spawn(move || run_part(part, range, device)))
                .collect();
            handles
                .into_iter()
                // A replica's panic (a GPU out of memory, a lost device) reaches the caller
                // with its own message.
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
                })
                .collect()
        })
    } else {
        ranges
            .iter()
            .zip(devices)
            .enumerate()
            .map(|(part, (range, device))| run_part(part, range, device))
            .collect()
    };
    let value: f64 = parts.iter().map(|p| p.0).sum();
    let grads = parts
        .into_iter()
        .filter_map(|(_, g, d)| g.map(|g| (g, d)))
        .collect();
    Some((value, MultiGradientsParams { grads }))
}

/// One data-parallel step ([`data_parallel_gradients`], then one Adam update). With one
/// device this is [`train_step`].
#[allow(clippy::too_many_arguments)]
pub fn train_step_parallel(
    model: EdNet,
    optimizer: &mut ModuleOptimizer,
    batch: &Batch,
    weights: ScaleWeights,
    max_disp: f32,
    lr: f64,
    devices: &[Device],
) -> (EdNet, Result<f64, StepError>) {
    if devices.len() <= 1 || batch.len() <= 1 {
        return train_step(model, optimizer, batch, weights, max_disp, lr, &devices[0]);
    }
    match data_parallel_gradients(&model, batch, weights, max_disp, devices) {
        Some((value, grads)) if value.is_finite() => {
            (optimizer.step_multi(lr, model, grads), Ok(value))
        }
        outcome => {
            let error = step_error(batch, outcome.map(|(value, _)| value));
            (model, Err(error))
        }
    }
}
