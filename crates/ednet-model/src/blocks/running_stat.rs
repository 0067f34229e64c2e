//! A batch-norm running statistic whose value does not depend on which thread updates it.
//!
//! Burn's `RunningState` keeps one pending value per thread and averages the pending values
//! when some later call synchronises them; a read on a thread without a pending value sees
//! the value from before the last update. Training steps that run on whichever pool worker
//! is free therefore read stale statistics and average partial updates. [`RunningStat`]
//! holds one value: each update reads it and replaces it under one lock, so consecutive
//! steps apply their updates in turn, on any thread.

use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use burn::module::{
    Content, Devices, Module, ModuleDisplay, ModuleDisplayDefault, ModuleMapper, ModuleVisitor,
    Param, ParamId,
};
use burn::tensor::{Device, Tensor};

/// A non-trained tensor (a running mean or variance) that training updates in place.
///
/// Clones share the value, as the layers of one model do across `Clone`; a module moved to
/// a device ([`Module::to_device`], [`Module::fork`]) or switched between training and
/// evaluation ([`Module::valid`], [`Module::train`]) gets a value of its own, so that a
/// replica's updates never reach the model it was made from.
#[derive(Clone, Debug)]
pub struct RunningStat {
    id: ParamId,
    value: Arc<Mutex<Tensor<1>>>,
}

impl RunningStat {
    /// A statistic with initial `value`.
    pub fn new(value: Tensor<1>) -> Self {
        Self::with_id(ParamId::new(), value)
    }

    fn with_id(id: ParamId, value: Tensor<1>) -> Self {
        Self {
            id,
            value: Arc::new(Mutex::new(value)),
        }
    }

    /// A lock poisoned by a panic elsewhere still holds a whole tensor: a value is replaced
    /// only after it has been computed.
    fn lock(&self) -> MutexGuard<'_, Tensor<1>> {
        self.value.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The current value.
    pub fn value(&self) -> Tensor<1> {
        self.lock().clone()
    }

    /// Replaces the value by `next(current)`, both under one lock.
    pub fn update(&self, next: impl FnOnce(Tensor<1>) -> Tensor<1>) {
        let mut value = self.lock();
        *value = next(value.clone());
    }
}

impl ModuleDisplayDefault for RunningStat {
    fn content(&self, content: Content) -> Option<Content> {
        content.add_formatted(&"RunningStat".to_string()).optional()
    }
}

impl ModuleDisplay for RunningStat {}

impl Module for RunningStat {
    fn collect_devices(&self, mut devices: Devices) -> Devices {
        let device = self.lock().device();
        if !devices.contains(&device) {
            devices.push(device);
        }
        devices
    }

    fn fork(self, device: &Device) -> Self {
        self.to_device(device)
    }

    fn to_device(self, device: &Device) -> Self {
        let moved = self.value().to_device(device);
        Self::with_id(self.id, moved)
    }

    fn train(self) -> Self {
        let value = self.value();
        Self::with_id(self.id, Tensor::from_inner(value))
    }

    fn valid(&self) -> Self {
        Self::with_id(self.id, self.value().without_autodiff())
    }

    fn materialize(self) -> Self {
        self
    }

    fn visit<V: ModuleVisitor>(&self, visitor: &mut V) {
        visitor.visit_float(&Param::initialized(self.id, self.value()));
    }

    fn map<M: ModuleMapper>(mut self, mapper: &mut M) -> Self {
        let mapped = mapper.map_float(Param::initialized(self.id, self.value()));
        let (id, tensor, _) = mapped.consume();
        // A buffer, not an optimiser target: mappers may change its value, never make it
        // require gradients.
        *self.lock() = tensor.set_require_grad(false);
        self.id = id;
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(stat: &RunningStat) -> Vec<f32> {
        stat.value().into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn clones_share_updates_and_moved_copies_do_not() {
        let device = Device::flex();
        let stat = RunningStat::new(Tensor::from_floats([1.0, 2.0], &device));
        let clone = stat.clone();
        clone.update(|v| v.mul_scalar(2.0));
        assert_eq!(values(&stat), [2.0, 4.0]);
        let forked = stat.clone().fork(&device);
        forked.update(|v| v.add_scalar(1.0));
        assert_eq!(values(&stat), [2.0, 4.0]);
        assert_eq!(values(&forked), [3.0, 5.0]);
        let evaluated = stat.valid();
        stat.update(|v| v.mul_scalar(0.0));
        assert_eq!(values(&evaluated), [2.0, 4.0]);
    }

    #[test]
    fn updates_from_other_threads_apply_in_turn() {
        let device = Device::flex();
        let stat = RunningStat::new(Tensor::from_floats([0.0], &device));
        for step in 1..=4 {
            let stat = stat.clone();
            std::thread::spawn(move || stat.update(|v| v.mul_scalar(0.5).add_scalar(step)))
                .join()
                .unwrap();
        }
        // 0 -> 1 -> 2.5 -> 4.25 -> 6.125.
        assert_eq!(values(&stat), [6.125]);
    }
}
