//! The optimiser of the paper: Adam with PyTorch's epsilon, with the fused update of
//! [`ednet_backend::kernels::pointwise::adam`] on burn-flex.
//!
//! Same hyper-parameters, same arithmetic and the same state as Burn's Adam (so checkpointed
//! optimiser state is interchangeable); with weight decay, or on other backends, each step is
//! Burn's Adam's.

use burn::optim::{
    Adam, AdamConfig, AdamState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer,
};
use burn::tensor::{Device, Tensor};
use ednet_backend::kernels::pointwise::adam::{AdamStep, Unfused, fused_adam};

/// Adam with PyTorch's epsilon (1e-8) and no weight decay, as the paper trains (beta1 0.9,
/// beta2 0.999).
pub fn adam(beta1: f32, beta2: f32) -> ModuleOptimizer {
    adam_with_decay(beta1, beta2, 0.0)
}

/// Adam with PyTorch's epsilon and an L2 `weight_decay` added to the gradients (PyTorch's
/// `Adam(weight_decay=...)`; 0 = none).
pub fn adam_with_decay(beta1: f32, beta2: f32, weight_decay: f32) -> ModuleOptimizer {
    FusedAdam::new(beta1, beta2, 1e-8, weight_decay).init()
}

/// Adam whose update is one fused pass on burn-flex.
#[derive(Clone)]
pub struct FusedAdam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    fused: bool,
    burn: Adam,
}

impl FusedAdam {
    /// Adam with decays `beta_1`, `beta_2`, denominator `epsilon` and L2 `weight_decay` added to
    /// the gradients (0 = none; Burn's update then).
    pub fn new(beta_1: f32, beta_2: f32, epsilon: f32, weight_decay: f32) -> Self {
        let config = AdamConfig::new()
            .with_beta_1(beta_1)
            .with_beta_2(beta_2)
            .with_epsilon(epsilon);
        let config = if weight_decay > 0.0 {
            config.with_weight_decay(Some(burn::optim::decay::WeightDecayConfig::new(
                weight_decay,
            )))
        } else {
            config
        };
        FusedAdam {
            beta_1,
            beta_2,
            epsilon,
            fused: weight_decay == 0.0,
            burn: config.build(),
        }
    }

    /// The optimiser over a whole module.
    pub fn init(self) -> ModuleOptimizer {
        ModuleOptimizer::from(self)
    }
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let amsgrad = state
            .as_ref()
            .is_some_and(|s| s.momentum.max_moment_2.is_some());
        if !self.fused || amsgrad {
            return self.burn.step(lr, tensor, grad, state);
        }
        let previous = state.as_ref().map_or(0, |s| s.momentum.time);
        let step = AdamStep {
            lr,
            beta_1: self.beta_1,
            beta_2: self.beta_2,
            epsilon: self.epsilon,
            time: previous + 1,
        };
        let moments = state.map(|s| (s.momentum.moment_1, s.momentum.moment_2));
        match fused_adam(tensor, grad, moments, &step) {
            Ok((tensor, moment_1, moment_2)) => {
                let momentum = AdaptiveMomentumState::new(step.time, moment_1, moment_2);
                (tensor, Some(AdamState::new(momentum)))
            }
            Err(Unfused {
                param,
                grad,
                moments,
            }) => {
                let state = moments
                    .map(|(m, v)| AdamState::new(AdaptiveMomentumState::new(previous, m, v)));
                self.burn.step(lr, param, grad, state)
            }
        }
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        Adam::to_device(state, device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    /// Several steps of the fused update against Burn's Adam on the same gradients.
    #[test]
    fn fused_steps_equal_burns_adam() {
        let device = Device::flex();
        let shape = [3, 70_001];
        let ours = FusedAdam::new(0.9, 0.999, 1e-8, 0.0);
        let burn = AdamConfig::new().with_epsilon(1e-8).build();
        let start = Tensor::<2>::random(shape, Distribution::Normal(0.0, 1.0), &device);
        let probe = || Tensor::<2>::zeros(shape, &device);
        let step = AdamStep {
            lr: 1e-3,
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon: 1e-8,
            time: 1,
        };
        assert!(
            fused_adam(probe(), probe(), None, &step).is_ok(),
            "the fused update applies to burn-flex tensors"
        );
        let (mut a, mut b) = (start.clone(), start);
        let (mut sa, mut sb) = (None, None);
        for step in 0..4 {
            let grad = Tensor::<2>::random(shape, Distribution::Normal(0.0, 0.5), &device)
                .mul_scalar(1.0 + step as f64);
            (a, sa) = ours.step(1e-3, a, grad.clone(), sa);
            (b, sb) = burn.step(1e-3, b, grad, sb);
            let (sa, sb) = (sa.as_ref().unwrap(), sb.as_ref().unwrap());
            assert_eq!(sa.momentum.time, sb.momentum.time);
            for (x, y) in [
                (&a, &b),
                (&sa.momentum.moment_1, &sb.momentum.moment_1),
                (&sa.momentum.moment_2, &sb.momentum.moment_2),
            ] {
                let diff = (x.clone() - y.clone()).abs().max().into_scalar::<f32>();
                let scale = y.clone().abs().max().into_scalar::<f32>();
                assert!(
                    diff <= 1e-6 * scale,
                    "step {step}: difference {diff} (scale {scale})"
                );
            }
        }
        assert!(sa.unwrap().momentum.max_moment_2.is_none());
    }

    #[test]
    fn weight_decay_uses_burns_update() {
        let device = Device::flex();
        let ours = FusedAdam::new(0.9, 0.999, 1e-8, 0.01);
        let burn = AdamConfig::new()
            .with_epsilon(1e-8)
            .with_weight_decay(Some(burn::optim::decay::WeightDecayConfig::new(0.01)))
            .build();
        let start = Tensor::<1>::random([100], Distribution::Default, &device);
        let grad = Tensor::<1>::random([100], Distribution::Default, &device);
        let (a, _) = ours.step(1e-2, start.clone(), grad.clone(), None);
        let (b, _) = burn.step(1e-2, start, grad, None);
        assert_eq!(a.into_data(), b.into_data());
    }
}
