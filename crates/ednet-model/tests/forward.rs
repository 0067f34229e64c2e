//! Forward shapes of every variant, and gradients of the training-mode forward.

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor, TensorData};
use ednet_model::{EdNet, EdNetConfig, Variant};

fn input(h: usize, w: usize, seed: usize, device: &Device) -> Tensor<4> {
    let n = 3 * h * w;
    let v: Vec<f32> = (0..n)
        .map(|i| (((i + seed) * 2654435761usize) % 2000) as f32 / 1000.0 - 1.0)
        .collect();
    Tensor::from_data(TensorData::new(v, [1, 3, h, w]), device)
}

fn check_shapes(variant: Variant, h: usize, w: usize) {
    let device = Device::flex();
    let model = EdNet::new(&EdNetConfig::with_variant(variant), &device);
    let out = model.forward_multiscale(input(h, w, 1, &device), input(h, w, 2, &device));
    assert_eq!(out.full.dims(), [1, 1, h, w], "{variant:?}");
    assert_eq!(out.half.dims(), [1, 1, h / 2, w / 2]);
    assert_eq!(out.quarter.dims(), [1, 1, h / 4, w / 4]);
    assert_eq!(out.eighth.dims(), [1, 1, h / 8, w / 8]);
    let full = out
        .full
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap();
    assert!(
        full.iter().all(|v| v.is_finite() && *v >= 0.0),
        "{variant:?}: disparities are finite and >= 0"
    );
}

#[test]
fn every_variant_has_the_right_output_shapes_at_64x128() {
    for variant in Variant::ALL {
        check_shapes(variant, 64, 128);
    }
}

#[test]
#[ignore = "large inputs (about two minutes on 2 cores): cargo test -p ednet-model --test forward -- --ignored"]
fn every_variant_has_the_right_output_shapes_at_320x640_and_384x1280() {
    for variant in Variant::ALL {
        check_shapes(variant, 320, 640);
        check_shapes(variant, 384, 1280);
    }
}

/// Counts float parameters with a finite gradient, and those without one.
struct GradientCheck<'a> {
    grads: &'a burn::tensor::Gradients,
    finite: usize,
    missing: Vec<usize>,
    non_finite: usize,
    index: usize,
}

impl ModuleVisitor for GradientCheck<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.index += 1;
        match param.val().grad(self.grads) {
            Some(g) => {
                let values = g.into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
                if values.iter().all(|v| v.is_finite()) {
                    self.finite += 1;
                } else {
                    self.non_finite += 1;
                }
            }
            None => self.missing.push(self.index),
        }
    }
}

#[test]
fn the_training_forward_gives_every_parameter_a_finite_gradient() {
    let device = Device::flex().autodiff();
    let model = EdNet::new(&EdNetConfig::default(), &device);
    let out = model.forward_multiscale(input(64, 128, 3, &device), input(64, 128, 4, &device));
    let loss = out.full.mean() + out.half.mean() + out.quarter.mean() + out.eighth.mean();
    let grads = loss.backward();
    let mut check = GradientCheck {
        grads: &grads,
        finite: 0,
        missing: Vec::new(),
        non_finite: 0,
        index: 0,
    };
    model.visit(&mut check);
    assert_eq!(check.non_finite, 0);
    // 232 trainable tensors; the 112 BN running statistics carry no gradient.
    assert_eq!(
        check.finite, 232,
        "missing gradients at visit indices {:?}",
        check.missing
    );
    assert_eq!(check.missing.len(), 112);
}
