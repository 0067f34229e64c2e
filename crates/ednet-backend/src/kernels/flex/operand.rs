//! Which tensors the burn-flex kernels apply to: f32 tensors of burn-flex itself (plain) or of
//! `Autodiff<Flex>` with the default checkpointing (tracked). Every other backend and dtype
//! falls back to Burn's own operations.

use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Flex};
use burn::tensor::{DType, Tensor};
use burn_flex::FlexTensor;

/// The autodiff backend the kernels record their operations on.
pub(in crate::kernels) type Ad = Autodiff<Flex>;
/// A float primitive of [`Ad`].
pub(in crate::kernels) type AdTensor = FloatTensor<Ad>;

/// A tensor as a plain or an autodiff burn-flex tensor of f32.
pub(in crate::kernels) enum Operand {
    /// A burn-flex tensor.
    Plain(FlexTensor),
    /// An autodiff burn-flex tensor.
    Tracked(AdTensor),
}

/// `t` as an [`Operand`], or `None` when it is on another backend, not f32, or the calling
/// thread is inside [`super::with_burn_ops`].
pub(in crate::kernels) fn operand<const D: usize>(t: &Tensor<D>) -> Option<Operand> {
    if crate::kernels::burn_ops_only() {
        return None;
    }
    let is_f32 = |t: &FlexTensor| t.dtype() == DType::F32;
    if let Ok(p) = t.clone().try_into_primitive::<Flex>() {
        return is_f32(&p).then_some(Operand::Plain(p));
    }
    match t.clone().try_into_primitive::<Ad>() {
        Ok(p) if is_f32(p.primitive()) => Some(Operand::Tracked(p)),
        _ => None,
    }
}

/// Whether `t` is a tracked (`Some(true)`) or plain (`Some(false)`) burn-flex f32 tensor,
/// without keeping a second reference to it; `None` when it is not an [`Operand`].
pub(in crate::kernels) fn kind<const D: usize>(t: &Tensor<D>) -> Option<bool> {
    operand(t).map(|o| matches!(o, Operand::Tracked(_)))
}

/// `t`'s burn-flex primitive when it is a plain burn-flex f32 tensor.
pub(in crate::kernels) fn plain<const D: usize>(t: &Tensor<D>) -> Option<FlexTensor> {
    match operand(t)? {
        Operand::Plain(p) => Some(p),
        Operand::Tracked(_) => None,
    }
}

/// `t`'s autodiff primitive when it is an autodiff burn-flex f32 tensor.
pub(in crate::kernels) fn tracked<const D: usize>(t: &Tensor<D>) -> Option<AdTensor> {
    match operand(t)? {
        Operand::Tracked(p) => Some(p),
        Operand::Plain(_) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    #[test]
    fn f32_tensors_are_plain_or_tracked_and_others_are_not_operands() {
        let device = Device::flex();
        let x = Tensor::<2>::ones([2, 3], &device);
        assert!(plain(&x).is_some() && tracked(&x).is_none());
        let y = Tensor::<2>::ones([2, 3], &device.clone().autodiff());
        assert!(tracked(&y).is_some() && plain(&y).is_none());
        let as_f64 = x.cast(DType::F64);
        assert!(operand(&as_f64).is_none());
        assert!(operand(&y.cast(DType::F64)).is_none());
    }

    #[test]
    fn inside_with_burn_ops_nothing_is_an_operand_and_the_setting_is_restored() {
        let device = Device::flex();
        let x = Tensor::<2>::ones([2, 3], &device);
        crate::kernels::with_burn_ops(|| {
            assert!(operand(&x).is_none());
            crate::kernels::with_burn_ops(|| assert!(operand(&x).is_none()));
            // Still off after the nested call ends.
            assert!(operand(&x).is_none());
            // Another thread keeps the kernels.
            let y = x.clone();
            std::thread::spawn(move || assert!(plain(&y).is_some()))
                .join()
                .unwrap();
        });
        assert!(plain(&x).is_some());
        let panicked =
            std::panic::catch_unwind(|| crate::kernels::with_burn_ops(|| panic!("inside")));
        assert!(panicked.is_err());
        assert!(plain(&x).is_some(), "a panic inside restores the kernels");
    }
}
