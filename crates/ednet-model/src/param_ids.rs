//! Parameter ids derived from module paths, and forcing lazily initialised parameters.
//!
//! Burn gives each parameter a random id, and optimiser state is keyed by id. Deriving the
//! id from the parameter's dotted module path (`conv1.conv.weight`, ...) makes ids, and with
//! them saved optimiser states, the same in every process.

use burn::module::{ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::tensor::Tensor;

/// Forces every lazily initialised parameter to take its value, in module order.
pub(crate) struct Materialise;

impl ModuleVisitor for Materialise {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let _ = param.val();
    }
}

/// Gives every parameter an id derived from its module path ([`path_id`]).
pub(crate) struct PathDerivedIds {
    /// The module path being visited.
    pub(crate) path: Vec<String>,
}

impl ModuleMapper for PathDerivedIds {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (_, tensor, mapper) = param.consume();
        Param::from_mapped_value(path_id(&self.path.join(".")), tensor, mapper)
    }
}

/// The id of the parameter at dotted module path `path`: FNV-1a (64 bits) of the path.
pub fn path_id(path: &str) -> ParamId {
    ParamId::from(path.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_fnv1a_of_the_path() {
        // FNV-1a 64 of the empty string is its offset basis; of "a", the published value.
        assert_eq!(path_id(""), ParamId::from(0xcbf2_9ce4_8422_2325));
        assert_eq!(path_id("a"), ParamId::from(0xaf63_dc4c_8601_ec8c));
        assert_ne!(path_id("conv1.conv.weight"), path_id("conv1.conv.bias"));
    }
}
