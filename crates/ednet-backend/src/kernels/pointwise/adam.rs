//! One fused, multi-threaded Adam update of a parameter on burn-flex: a single pass over the
//! parameter, its gradient and both moments instead of Burn's dozen whole-tensor operations
//! (about 0.4 s per step for EDNet-F's 73 M parameters here). The arithmetic is Burn's Adam's,
//! operation for operation, in f32.
//!
//! When it does not apply, the inputs come back in `Err` (moved, not boxed) for Burn's Adam.
#![allow(clippy::result_large_err)]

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

/// What [`fused_adam`] hands back when it does not apply: its inputs, untouched.
pub struct Unfused<const D: usize> {
    /// The parameter.
    pub param: Tensor<D>,
    /// Its gradient.
    pub grad: Tensor<D>,
    /// The moments, if any.
    pub moments: Option<(Tensor<D>, Tensor<D>)>,
}

/// The updated parameter and moments `(param, moment_1, moment_2)` after one step with `grad`
/// (moments `None` on the first step), computed in place where the buffers are not shared; the
/// inputs back in `Err` when they are not f32 burn-flex tensors of one shape (the caller then
/// uses Burn's Adam).
pub fn fused_adam<const D: usize>(
    param: Tensor<D>,
    grad: Tensor<D>,
    moments: Option<(Tensor<D>, Tensor<D>)>,
    step: &AdamStep,
) -> Result<(Tensor<D>, Tensor<D>, Tensor<D>), Unfused<D>> {
    #[cfg(feature = "flex")]
    {
        flex::fused_adam(param, grad, moments, step)
    }
    #[cfg(not(feature = "flex"))]
    {
        let _ = step;
        Err(Unfused {
            param,
            grad,
            moments,
        })
    }
}

#[cfg(feature = "flex")]
mod flex {
    use super::{AdamStep, CHUNK, Unfused};
    use crate::kernels::flex::operand::plain;
    use burn::backend::{Flex, TensorMetadata};
    use burn::tensor::{DType, Tensor};
    use burn_flex::FlexTensor;
    use rayon::prelude::*;

    pub(in crate::kernels) fn fused_adam<const D: usize>(
        param: Tensor<D>,
        grad: Tensor<D>,
        moments: Option<(Tensor<D>, Tensor<D>)>,
        step: &AdamStep,
    ) -> Result<(Tensor<D>, Tensor<D>, Tensor<D>), Unfused<D>> {
        let dims = param.dims();
        let applies = |t: &Tensor<D>| t.dims() == dims && plain(t).is_some();
        let moments_apply = moments
            .as_ref()
            .is_none_or(|(m, v)| applies(m) && applies(v));
        if !(applies(&param) && applies(&grad) && moments_apply) {
            return Err(Unfused {
                param,
                grad,
                moments,
            });
        }
        let mut p = flex(param);
        let g = flex(grad);
        let (mut m, mut v) = match moments {
            Some((m, v)) => (flex(m), flex(v)),
            None => {
                let zeros = || FlexTensor::zeros(p.shape(), DType::F32);
                (zeros(), zeros())
            }
        };
        update(
            p.storage_mut::<f32>(),
            m.storage_mut::<f32>(),
            v.storage_mut::<f32>(),
            g.storage::<f32>(),
            step,
        );
        let tensor = Tensor::from_primitive::<Flex>;
        Ok((tensor(p), tensor(m), tensor(v)))
    }

    /// The contiguous burn-flex primitive of a tensor checked to be one, sharing its buffer
    /// with nothing it did not share before.
    fn flex<const D: usize>(t: Tensor<D>) -> FlexTensor {
        let t = t.try_into_primitive::<Flex>().expect("checked above");
        t.to_contiguous()
    }

    /// The update itself, in place, in parallel chunks.
    fn update(p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], s: &AdamStep) {
        let time = s.time as i32;
        let bias_correction_2_sqrt = (1.0 - s.beta_2.powi(time)).sqrt();
        let factor = bias_correction_2_sqrt / (1.0 - s.beta_1.powi(time));
        let epsilon = s.epsilon * bias_correction_2_sqrt;
        let (decay_1, decay_2) = (1.0 - s.beta_1, 1.0 - s.beta_2);
        let lr = s.lr as f32;
        let (beta_1, beta_2) = (s.beta_1, s.beta_2);
        p.par_chunks_mut(CHUNK)
            .zip(m.par_chunks_mut(CHUNK))
            .zip(v.par_chunks_mut(CHUNK))
            .zip(g.par_chunks(CHUNK))
            .for_each(move |(((p, m), v), g)| {
                // Zipped, with every factor by value: the loop then runs in vector lanes
                // (indexing four slices and reading `s` through a reference kept it scalar).
                for (((p, m), v), grad) in p.iter_mut().zip(m).zip(v).zip(g) {
                    *m = *m * beta_1 + grad * decay_1;
                    *v = *v * beta_2 + grad * grad * decay_2;
                    let step = *m * factor / (v.sqrt() + epsilon);
                    *p -= step * lr;
                }
            });
    }
}
