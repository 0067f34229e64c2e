//! A few Adam steps on one batch of the shipped dataset: the loss must fall.

use burn::tensor::Device;
use ednet_model::{EdNet, EdNetConfig};
use ednet_train::loss::SCENEFLOW_WEIGHTS;
use ednet_train::optim::adam;
use ednet_train::step::{StepError, train_step};

use crate::common;

fn one_batch() -> ednet_data::loader::Batch {
    common::tiny_batch(2, (64, 128), 1)
}

#[test]
fn the_loss_falls_when_overfitting_one_batch() {
    let device = Device::flex().autodiff();
    let batch = one_batch();
    let mut model = EdNet::new_seeded(&EdNetConfig::default(), &device, 1);
    let mut optimizer = adam(0.9, 0.999);
    let mut losses = Vec::new();
    for _ in 0..8 {
        // A fresh network at the paper's 1e-3 overshoots on a batch of two; 1e-4 descends.
        let (next, loss) = train_step(
            model,
            &mut optimizer,
            &batch,
            SCENEFLOW_WEIGHTS,
            192.0,
            1e-4,
            &device,
        );
        model = next;
        losses.push(loss.unwrap());
    }
    println!("losses: {losses:?}");
    let first = losses[0];
    let best_late = losses[5..].iter().copied().fold(f64::INFINITY, f64::min);
    assert!(best_late < 0.7 * first, "loss did not fall: {losses:?}");
}

#[test]
fn a_batch_without_ground_truth_is_refused() {
    let device = Device::flex().autodiff();
    let mut batch = one_batch();
    batch.disparity = None;
    let model = EdNet::new_seeded(&EdNetConfig::default(), &device, 0);
    let (_, result) = train_step(
        model,
        &mut adam(0.9, 0.999),
        &batch,
        SCENEFLOW_WEIGHTS,
        192.0,
        1e-3,
        &device,
    );
    assert!(matches!(result, Err(StepError::NoGroundTruth { .. })));
}

#[test]
fn a_non_finite_loss_stops_the_step_and_names_the_batch() {
    let device = Device::flex().autodiff();
    let mut batch = one_batch();
    batch.left[0] = f32::NAN;
    let model = EdNet::new_seeded(&EdNetConfig::default(), &device, 0);
    let (_, result) = train_step(
        model,
        &mut adam(0.9, 0.999),
        &batch,
        SCENEFLOW_WEIGHTS,
        192.0,
        1e-3,
        &device,
    );
    let err = result.unwrap_err().to_string();
    assert!(
        err.contains("non-finite loss") && err.contains(&batch.names[0]),
        "{err}"
    );
}
