//! Data-parallel steps on two (CPU) devices against one step on the whole batch.

use crate::common;

use burn::optim::GradientsParams;
use burn::tensor::Device;
use ednet_model::{EdNet, EdNetConfig};
use ednet_train::loss::SCENEFLOW_WEIGHTS;
use ednet_train::loss::{MaskedTarget, multiscale_loss};
use ednet_train::optim::adam;
use ednet_train::step::{batch_views, data_parallel_gradients, split_ranges, train_step_parallel};

#[test]
fn ranges_split_evenly() {
    assert_eq!(split_ranges(5, 2), [0..3, 3..5]);
    assert_eq!(split_ranges(4, 4), [0..1, 1..2, 2..3, 3..4]);
    assert_eq!(split_ranges(1, 3).len(), 1);
    assert_eq!(split_ranges(1, 3)[0], 0..1);
}

fn to_vec(t: burn::tensor::Tensor<4>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

fn relative_l2(a: &[f32], b: &[f32]) -> f64 {
    let diff: f64 = a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum();
    let norm: f64 = b.iter().map(|y| f64::from(*y).powi(2)).sum();
    (diff / norm).sqrt()
}

/// One sample, [`common::twice`]. The crop is 128 x 256 because at 64 x 128 the 1/64 features of one
/// sample are 1 x 2 pixels, where batch norm is degenerate (its output does not depend on its
/// input) and gradients through it are rounding noise.
fn doubled_batch() -> ednet_data::loader::Batch {
    common::twice(&common::tiny_batch(1, (128, 256), 2))
}

#[test]
fn two_devices_give_the_loss_and_gradients_of_one() {
    let device = Device::flex().autodiff();
    let batch = doubled_batch();
    let model = EdNet::new_seeded(&EdNetConfig::default(), &device, 3);

    // The whole batch on one device.
    let gt = batch.disparity.as_ref().unwrap();
    let target = MaskedTarget::new(gt, [2, batch.height, batch.width], 192.0, &device);
    let (left, right) = batch_views(&batch, &device);
    let out = model.forward_multiscale(left, right);
    let loss = multiscale_loss(
        [out.full, out.half, out.quarter, out.eighth],
        &target,
        SCENEFLOW_WEIGHTS,
    );
    let whole = f64::from(loss.clone().into_scalar::<f32>());
    let single = GradientsParams::from_grads(loss.backward(), &model);

    let (split, mut summed) = data_parallel_gradients(
        &model,
        &batch,
        SCENEFLOW_WEIGHTS,
        192.0,
        &[device.clone(), device.clone()],
    )
    .unwrap();
    assert!((whole - split).abs() <= 1e-4 * whole, "{whole} vs {split}");
    // Gradients of layers at the start, the middle and the end of the network.
    let weights = [
        ("conv1", model.conv1.conv.weight.id),
        ("conv4_1.conv1", model.conv4_1.conv1.weight.id),
        ("iconv0", model.iconv0.weight.id),
        ("disp3", model.disp3.weight.id),
    ];
    // Splitting changes only rounding, but rounding is amplified through the batch norms of
    // the 1/64 features (2 x 4 pixels per sample here): measured 1.3-1.7 % in the encoder
    // and 2e-4 in the decoder. A gradient that was not summed, or summed twice, is 50 % off.
    for (name, id) in weights {
        let a = to_vec(single.get::<4>(id).unwrap());
        let (b, _) = summed.remove::<4>(id).unwrap();
        let err = relative_l2(&to_vec(b), &a);
        assert!(err < 0.05, "{name}: relative L2 {err}");
    }
    // On one device the data-parallel path is the plain computation, exactly.
    let (_, mut one) = data_parallel_gradients(
        &model,
        &batch,
        SCENEFLOW_WEIGHTS,
        192.0,
        std::slice::from_ref(&device),
    )
    .unwrap();
    for (name, id) in weights {
        let a = to_vec(single.get::<4>(id).unwrap());
        let (b, _) = one.remove::<4>(id).unwrap();
        assert_eq!(to_vec(b), a, "{name}");
    }
}

#[test]
fn a_data_parallel_step_updates_the_network() {
    let device = Device::flex().autodiff();
    let batch = doubled_batch();
    let mut model = EdNet::new_seeded(&EdNetConfig::default(), &device, 4);
    let mut optimizer = adam(0.9, 0.999);
    let mut losses = Vec::new();
    for _ in 0..2 {
        let (next, loss) = train_step_parallel(
            model,
            &mut optimizer,
            &batch,
            SCENEFLOW_WEIGHTS,
            192.0,
            1e-4,
            &[device.clone(), device.clone()],
        );
        model = next;
        losses.push(loss.unwrap());
    }
    assert!(losses[1] < losses[0], "{losses:?}");
}
