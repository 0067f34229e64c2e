//! One fused, multi-threaded Adam update of a parameter on burn-flex: a single pass over the
//! parameter, its gradient and both moments instead of Burn's dozen whole-tensor operations
//! (about 0.4 s per step for EDNet-F's 73 M parameters here). The arithmetic is Burn's Adam's,
//! operation for operation, in f32.

use burn::tensor::Tensor;

/// Elements per parallel chunk.
const CHUNK: usize = 1 << 16;

/// Hyper-parameters of one Adam step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamStep {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta_1: f32,
    /// Second-moment decay.
    pub beta_2: f32,
    /// Denominator epsilon.
    pub epsilon: f32,
    /// Step number, counting this one (1 for the first).
    pub time: usize,
}

/// The updated parameter and moments `(param, moment_1, moment_2)` after one step with `grad`
/// (moments `None` on the first step), or `None` when the tensors are not f32 burn-flex tensors
/// (the caller then uses Burn's Adam).
pub fn fused_adam<const D: usize>(
    param: &Tensor<D>,
    grad: &Tensor<D>,
    moments: Option<(&Tensor<D>, &Tensor<D>)>,
    step: &AdamStep,
) -> Option<(Tensor<D>, Tensor<D>, Tensor<D>)> {
    #[cfg(feature = "flex")]
    {
        flex::fused_adam(param, grad, moments, step)
    }
    #[cfg(not(feature = "flex"))]
    {
        let _ = (param, grad, moments, step);
        None
    }
}

#[cfg(feature = "flex")]
mod flex {
    use super::{AdamStep, CHUNK};
    use burn::backend::{Flex, TensorMetadata};
    use burn::tensor::{DType, Tensor, TensorData};
    use burn_flex::FlexTensor;
    use rayon::prelude::*;

    pub(super) fn fused_adam<const D: usize>(
        param: &Tensor<D>,
        grad: &Tensor<D>,
        moments: Option<(&Tensor<D>, &Tensor<D>)>,
        step: &AdamStep,
    ) -> Option<(Tensor<D>, Tensor<D>, Tensor<D>)> {
        let flex = |t: &Tensor<D>| -> Option<FlexTensor> {
            let t = t.clone().try_into_primitive::<Flex>().ok()?;
            (t.dtype() == DType::F32).then(|| t.to_contiguous())
        };
        let (p, g) = (flex(param)?, flex(grad)?);
        let (m, v) = match moments {
            Some((m, v)) => (flex(m)?, flex(v)?),
            None => {
                let zeros = || FlexTensor::zeros(p.shape(), DType::F32);
                (zeros(), zeros())
            }
        };
        let dims = param.dims();
        let (mut p, mut m, mut v) = (owned(p), owned(m), owned(v));
        let g = g.as_slice::<f32>()?;
        if [p.len(), m.len(), v.len()] != [g.len(); 3] {
            return None;
        }
        update(&mut p, &mut m, &mut v, g, step);
        let tensor = |values: Vec<f32>| {
            Tensor::from_primitive::<Flex>(FlexTensor::from_data(TensorData::new(values, dims)))
        };
        Some((tensor(p), tensor(m), tensor(v)))
    }

    /// The values of a contiguous f32 tensor as an owned vector.
    fn owned(t: FlexTensor) -> Vec<f32> {
        t.as_slice::<f32>().map(<[f32]>::to_vec).unwrap_or_default()
    }

    /// The update itself, in place, in parallel chunks.
    fn update(p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], s: &AdamStep) {
        let time = s.time as i32;
        let bias_correction_2_sqrt = (1.0 - s.beta_2.powi(time)).sqrt();
        let factor = bias_correction_2_sqrt / (1.0 - s.beta_1.powi(time));
        let epsilon = s.epsilon * bias_correction_2_sqrt;
        let (decay_1, decay_2) = (1.0 - s.beta_1, 1.0 - s.beta_2);
        let lr = s.lr as f32;
        p.par_chunks_mut(CHUNK)
            .zip(m.par_chunks_mut(CHUNK))
            .zip(v.par_chunks_mut(CHUNK))
            .zip(g.par_chunks(CHUNK))
            .for_each(|(((p, m), v), g)| {
                for i in 0..p.len() {
                    let grad = g[i];
                    m[i] = m[i] * s.beta_1 + grad * decay_1;
                    v[i] = v[i] * s.beta_2 + grad * grad * decay_2;
                    let step = m[i] * factor / (v[i].sqrt() + epsilon);
                    p[i] -= step * lr;
                }
            });
    }
}
