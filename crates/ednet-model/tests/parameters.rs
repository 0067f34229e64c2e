//! Parameter counts and tensor layout against the spec's reference numbers.

use burn::tensor::Device;
use ednet_model::summary::{ParameterSummary, tensors};
use ednet_model::{EdNet, EdNetConfig, Variant};

#[test]
fn ednet_f_has_the_reference_parameter_count() {
    let model = EdNet::new(&EdNetConfig::default(), &Device::flex());
    let summary = ParameterSummary::of(&model);
    println!("{summary}");
    assert_eq!(summary.trainable, 73_223_600);
    assert_eq!(summary.trainable_tensors, 232);
    assert_eq!(summary.running_statistics, 27_712);
    for t in tensors(&model).iter().take(400) {
        println!("{} {:?}", t.path, t.shape);
    }
}

#[test]
fn ednet_ns_drops_the_squeezed_volume() {
    let model = EdNet::new(&EdNetConfig::with_variant(Variant::Ns), &Device::flex());
    assert_eq!(ParameterSummary::of(&model).trainable, 72_986_800);
}

/// Collects `(path, id)` of every float parameter.
#[derive(Default)]
struct Ids {
    path: Vec<String>,
    ids: Vec<(String, u64)>,
}

impl burn::module::ModuleVisitor for Ids {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(
        &mut self,
        param: &burn::module::Param<burn::tensor::Tensor<D>>,
    ) {
        // Batch-norm running statistics are visited as temporary parameters with fresh ids;
        // only the trainable tensors carry optimiser state.
        if !self.path.last().is_some_and(|p| p.starts_with("running_")) {
            self.ids.push((self.path.join("."), param.id.val()));
        }
    }
}

#[test]
fn parameter_ids_depend_only_on_module_paths() {
    use burn::module::Module;
    let device = Device::flex();
    let collect = |model: &EdNet| {
        let mut ids = Ids::default();
        model.visit(&mut ids);
        ids.ids
    };
    let a = collect(&EdNet::new_seeded(&EdNetConfig::default(), &device, 1));
    let b = collect(&EdNet::new_seeded(&EdNetConfig::default(), &device, 2));
    assert_eq!(a.len(), 232);
    assert!(a == b, "ids differ between two networks");
    let unique: std::collections::HashSet<u64> = a.iter().map(|(_, id)| *id).collect();
    assert_eq!(unique.len(), a.len(), "ids collide");
    // A fresh, unmapped network draws other ids.
    let fresh = collect(&EdNet::new(&EdNetConfig::default(), &device));
    assert!(fresh != a, "a fresh network has path-derived ids");
}
