//! The photometric loss against PyTorch (`scripts/photometric_reference.py`, the same
//! definition written independently): the loss and its gradient with respect to each of the
//! four predictions, with the default constants and with others, within 1e-4 (relative).

use std::collections::HashMap;

use burn::tensor::{Device, Tensor, TensorData};
use ednet_train::photometric::{PhotometricConstants, photometric_loss, unit_range};

/// The fixture's tensors by name: shape and values.
fn fixture() -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/photometric.safetensors"
    );
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let tensors = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    tensors
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            let values = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            (name, (view.shape().to_vec(), values))
        })
        .collect()
}

fn tensor(
    fixture: &HashMap<String, (Vec<usize>, Vec<f32>)>,
    name: &str,
    device: &Device,
) -> Tensor<4> {
    let (shape, values) = &fixture[name];
    Tensor::from_data(TensorData::new(values.clone(), shape.clone()), device)
}

fn relative_l2(got: &[f32], expected: &[f32]) -> f64 {
    let diff: f64 = got
        .iter()
        .zip(expected)
        .map(|(a, b)| f64::from(a - b).powi(2))
        .sum();
    let norm: f64 = expected.iter().map(|b| f64::from(*b).powi(2)).sum();
    (diff / norm).sqrt()
}

#[test]
fn the_photometric_loss_and_its_gradients_equal_pytorch_s() {
    let fixture = fixture();
    let device = Device::flex().autodiff();
    let custom = &fixture["custom_constants"].1;
    let constants = [
        ("default", PhotometricConstants::default()),
        (
            "custom",
            PhotometricConstants {
                alpha: f64::from(custom[0]),
                smoothness: f64::from(custom[1]),
                ssim_c1: f64::from(custom[2]),
                ssim_c2: f64::from(custom[3]),
            },
        ),
    ];
    let left = unit_range(tensor(&fixture, "left", &device));
    let right = unit_range(tensor(&fixture, "right", &device));
    for (name, constants) in constants {
        let predictions: [Tensor<4>; 4] =
            std::array::from_fn(|k| tensor(&fixture, &format!("pr{k}"), &device).require_grad());
        let loss = photometric_loss(
            predictions.clone(),
            &left,
            &right,
            [1.0, 0.8, 0.8, 0.6],
            &constants,
        );
        let value = f64::from(loss.clone().into_scalar::<f32>());
        let expected = f64::from(fixture[&format!("loss_{name}")].1[0]);
        assert!(
            (value - expected).abs() <= 1e-4 * expected.abs(),
            "{name}: loss {value} vs PyTorch's {expected}"
        );
        let grads = loss.backward();
        for (k, prediction) in predictions.iter().enumerate() {
            let got = prediction
                .grad(&grads)
                .unwrap()
                .into_data()
                .convert::<f32>()
                .try_to_vec::<f32>()
                .unwrap();
            let expected = &fixture[&format!("grad_{name}{k}")].1;
            let error = relative_l2(&got, expected);
            assert!(
                error <= 1e-4,
                "{name}: gradient of output {k}: relative L2 {error:e}"
            );
        }
    }
}
