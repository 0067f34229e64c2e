//! Forward shapes of every variant, and gradients of the training-mode forward.

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor, TensorData};
use ednet_model::{EdNet, EdNetConfig, Variant};

use crate::common;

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
#[ignore = "large inputs (about two minutes on 2 cores): cargo test -p ednet-model --test integration forward:: -- --ignored"]
fn every_variant_has_the_right_output_shapes_at_320x640_and_384x1280() {
    for variant in Variant::ALL {
        check_shapes(variant, 320, 640);
        check_shapes(variant, 384, 1280);
    }
}

/// Sorts float parameters by module path into those with a finite gradient, a non-finite
/// one and none.
#[derive(Default)]
struct GradientCheck {
    path: Vec<String>,
    finite: Vec<String>,
    non_finite: Vec<String>,
    missing: Vec<String>,
}

impl GradientCheck {
    fn of(model: &EdNet, grads: &burn::tensor::Gradients) -> Self {
        let mut check = Visit {
            grads,
            result: GradientCheck::default(),
        };
        model.visit(&mut check);
        check.result
    }
}

struct Visit<'a> {
    grads: &'a burn::tensor::Gradients,
    result: GradientCheck,
}

impl ModuleVisitor for Visit<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.result.path.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.result.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let path = self.result.path.join(".");
        match param.val().grad(self.grads) {
            Some(g) => {
                let values = g.into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
                if values.iter().all(|v| v.is_finite()) {
                    self.result.finite.push(path);
                } else {
                    self.result.non_finite.push(path);
                }
            }
            None => self.result.missing.push(path),
        }
    }
}

#[test]
fn every_variants_training_forward_gives_every_parameter_a_finite_gradient() {
    let device = Device::flex().autodiff();
    for variant in Variant::ALL {
        let model = EdNet::new(&EdNetConfig::with_variant(variant), &device);
        let out = model.forward_multiscale(input(64, 128, 3, &device), input(64, 128, 4, &device));
        let loss = out.full.mean() + out.half.mean() + out.quarter.mean() + out.eighth.mean();
        let check = GradientCheck::of(&model, &loss.backward());
        let name = variant.name();
        assert!(
            check.non_finite.is_empty(),
            "{name}: {:?}",
            check.non_finite
        );
        // Only the BN running statistics (visited as parameters) carry no gradient.
        let trainable_missing: Vec<&String> = check
            .missing
            .iter()
            .filter(|p| !p.ends_with("running_mean") && !p.ends_with("running_var"))
            .collect();
        assert!(
            trainable_missing.is_empty(),
            "EDNet-{name}: parameters without a gradient: {trainable_missing:?}"
        );
        // As many trainable tensors as the public layout has.
        let reference = common::reference_keys(variant);
        let trainable = reference
            .keys()
            .filter(|k| !common::is_running_statistic(k))
            .count();
        assert_eq!(check.finite.len(), trainable, "EDNet-{name}");
        if variant == Variant::F {
            assert_eq!(trainable, 232);
        }
    }
}
